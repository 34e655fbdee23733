"""Off-screen frames of a DEM sample: particles, walls, force chains, colour bar and caption.

Owns: the ``Snapshot`` a frame is drawn from (numpy arrays only, filled by the engine), the
world-to-pixel transform (``FrameLayout``), the rasteriser (``render_frame``), and the image files
(``write_png``, ``GifWriter``, ``frame_count_of``). Rendering never reads Taichi fields.

Backend: a Taichi rasteriser (kernels in this file over numpy arrays passed as
``ti.types.ndarray``, so no Taichi field is allocated and nothing is read element by element).
Polygons, discs and chains (capsules) are scan-converted row by row into one int32 sample buffer
at 2 x 2 samples per pixel; each sample keeps ``atomic_max`` of (layer, index), so the image is
bit-identical for any thread count (checked: 1 and 2 threads); a resolve pass colours, box-filters
(anti-aliasing) and clears the buffer. Text (caption, colour-bar labels) is drawn with Pillow's
ImageDraw (DejaVu Sans from matplotlib), as the rasteriser draws no glyphs.

Why this one (measured on this machine, 2 CPU cores shared with other jobs, taichi 1.7.4 CPU,
800 px high frames, median of 5 frames after one warm-up, synthetic snapshots from
``synthetic_snapshot``):

    sample                                        mode      Taichi raster   ti.GUI(show_gui=False)
    1000 8-gons, 34,000 discs, 2500 pairs         outline   30 ms           28 ms
                                                  discs     29 ms           23 ms
    1500 4-gons, 51,000 discs, 3750 pairs         outline   25 ms           27 ms
                                                  discs     29 ms           24 ms

(load average 1-2.5 from other jobs; with both cores busy elsewhere (load 3.2) both backends
took 25-68 ms. Both with the same Pillow legend and caption. The first frame in a process
takes about 0.4 s more: kernel compilation, Taichi's offline cache warm.) Speed is a tie, well
under the 1 s target; the Taichi rasteriser draws what it is told and the GUI canvas does not:
a ``gui.lines`` line of radius r covers 2r - 1 px (the 1 px weakest chain, r = 0.5, came out at
30 % coverage, nearly invisible), a circle of radius 10 px covered 283 px^2 instead of 314 (a
half pixel short all round, which loses about half the area of the ~2 px discs of a clump), and
outline strokes straddle the edges so neighbouring polygons seem to touch. Here chains of width
1.75, 3.5 and 7 px measured 1.79, 3.48 and 7.03 px (coverage, as in tests/test_render.py),
outlines lie inside their polygons, and overlaps resolve by rule (the stronger chain on top),
not by drawing order.
"""
import dataclasses
import functools
import importlib.util
import io
import math
import os
import struct

import numpy as np

__all__ = [
    "Snapshot", "FrameLayout", "frame_layout", "frame_layout_of", "default_view", "render_frame",
    "chain_colour", "chain_width", "write_png", "GifWriter", "frame_count_of",
    "synthetic_snapshot",
]


# ---------------------------------------------------------------------------------------------
# Snapshot: what a frame is drawn from
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Snapshot:
    """The state of a sample at one instant, as plain numpy arrays.

    disc_position: disc centres [m], shape (disc_count, 2).
    disc_radius: disc radii [m], shape (disc_count,).
    disc_body: body index of each disc, shape (disc_count,), int.
    body_position: body centroids [m], shape (body_count, 2); chains join these points.
    body_edges: polygon edge count of each body, shape (body_count,), int; 0 = disc particle.
    body_outline: tuple of length body_count; per body its convex polygon outline in world
        coordinates [m], shape (k, 2) with vertices in order (either orientation), or None for
        a disc body (drawn from its discs). The rasteriser fills the polygon as convex.
    walls: box inner faces (x_left, x_right, y_bottom, y_top) [m].
    contact_body: body pairs in contact, shape (contact_count, 2), int, one row per pair.
    contact_force: normal force of each pair [N], shape (contact_count,) (the engine sums the
        normal forces of all disc pairs between the two bodies).
    caption: text written above the sample.
    body_value: optional per-body value, shape (body_count,), used by ``color_by="value"``.
    wall_contact: optional, reserved for disc-wall contacts (not drawn yet).
    """

    disc_position: np.ndarray
    disc_radius: np.ndarray
    disc_body: np.ndarray
    body_position: np.ndarray
    body_edges: np.ndarray
    body_outline: tuple
    walls: tuple
    contact_body: np.ndarray
    contact_force: np.ndarray
    caption: str = ""
    body_value: np.ndarray | None = None
    wall_contact: np.ndarray | None = None

    @property
    def body_count(self) -> int:
        return int(len(self.body_position))

    @property
    def disc_count(self) -> int:
        return int(len(self.disc_position))

    @property
    def contact_count(self) -> int:
        return int(len(self.contact_force))


# ---------------------------------------------------------------------------------------------
# Layout: metres to pixels
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FrameLayout:
    """Where the world goes in the frame.

    height, width: frame size [px]. scale: pixels per metre (one value for x and y, so the
    aspect ratio is exact). view: world rectangle (x0, x1, y0, y1) [m] mapped to the plot area.
    plot_left, plot_top: pixel coordinates of the view's top-left corner. legend_left: first
    column of the band on the right that holds the colour bar(s).
    Pixel coordinates are continuous: pixel (row i, column j) covers [j, j+1) x [i, i+1), so its
    centre is (j + 0.5, i + 0.5); rows grow downwards.
    """

    height: int
    width: int
    scale: float
    view: tuple
    plot_left: float
    plot_top: float
    legend_left: int

    def world_to_pixel(self, xy) -> np.ndarray:
        """World points [m], shape (..., 2) -> pixel coordinates (column, row) [px], same shape."""
        xy = np.asarray(xy, dtype=np.float64)
        col = self.plot_left + (xy[..., 0] - self.view[0]) * self.scale
        row = self.plot_top + (self.view[3] - xy[..., 1]) * self.scale
        return np.stack([col, row], axis=-1)


# Bands around the plot, in units of frame height / 800 (so a larger frame looks the same).
_CAPTION_BAND = 44.0
_MARGIN = 14.0
_LEGEND_BAND = 140.0


def frame_layout(view, *, height: int = 800, legend_count: int = 1) -> FrameLayout:
    """Layout of a frame showing the world rectangle ``view`` = (x0, x1, y0, y1) [m].

    height: frame height [px] (>= 100). The plot keeps the view's aspect ratio; the width is the
    plot's plus the margins and ``legend_count`` colour-bar bands, rounded up to an even number
    (video encoders want even sizes).
    """
    x0, x1, y0, y1 = (float(v) for v in view)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"view={view!r} must have x1 > x0 and y1 > y0")
    if height < 100:
        raise ValueError(f"height={height} px is too small (>= 100)")
    unit = height / 800.0
    top = round(_CAPTION_BAND * unit)
    margin = round(_MARGIN * unit)
    scale = (height - top - margin) / (y1 - y0)
    plot_width = (x1 - x0) * scale
    legend_left = int(math.ceil(margin + plot_width + margin))
    width = legend_left + legend_count * round(_LEGEND_BAND * unit)
    width += width % 2
    return FrameLayout(height=int(height), width=int(width), scale=float(scale),
                       view=(x0, x1, y0, y1), plot_left=float(margin), plot_top=float(top),
                       legend_left=legend_left)


def default_view(walls, pad: float = 0.02) -> tuple:
    """World rectangle (x0, x1, y0, y1) [m] around the box ``walls`` = (x_left, x_right,
    y_bottom, y_top) [m], padded on each side by ``pad`` x the larger box side."""
    x0, x1, y0, y1 = (float(v) for v in walls)
    p = pad * max(x1 - x0, y1 - y0)
    return (x0 - p, x1 + p, y0 - p, y1 + p)


def frame_layout_of(snapshot: "Snapshot", *, height: int = 800, color_by: str = "body",
                    view=None, view_pad: float = 0.02) -> FrameLayout:
    """The layout ``render_frame`` uses for these arguments (for its world-to-pixel map)."""
    view = default_view(snapshot.walls, view_pad) if view is None else tuple(view)
    return frame_layout(view, height=height, legend_count=2 if color_by == "value" else 1)


# ---------------------------------------------------------------------------------------------
# Colours
# ---------------------------------------------------------------------------------------------
_BACKGROUND = (255, 255, 255)
_WALL = (40, 40, 48)
_OUTLINE = (70, 74, 84)
_TEXT = (20, 20, 24)
# Force chains: light orange (weakest shown) to dark red (largest); dark enough to read on the
# pale particle fills. Anchors at t = force / force_scale = 0, 0.25, ..., 1 (ColorBrewer YlOrRd).
_CHAIN_ANCHORS = np.array([[254, 178, 76], [253, 141, 60], [240, 59, 32],
                           [189, 0, 38], [110, 0, 30]], dtype=np.float64)
# Values: pale viridis (mixed half with white) so chains stay readable over it.
_VALUE_ANCHORS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140],
                           [94, 201, 98], [253, 231, 37]], dtype=np.float64) * 0.5 + 127.5


def _ramp(anchors: np.ndarray, t) -> np.ndarray:
    """Colours [0-255] of the piecewise-linear ramp through ``anchors`` at t in [0, 1]."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0) * (len(anchors) - 1)
    k = np.minimum(t.astype(np.int64), len(anchors) - 2)
    w = (t - k)[..., None]
    return anchors[k] * (1.0 - w) + anchors[k + 1] * w


def chain_colour(force_ratio) -> np.ndarray:
    """RGB colour [0-255] of a force chain with force / force_scale = ``force_ratio``
    (clipped to [0, 1]), shape (..., 3), float; light orange (weak) to dark red (largest)."""
    return _ramp(_CHAIN_ANCHORS, force_ratio)


def chain_width(force_ratio, *, height: int = 800, width_max: float | None = None,
                width_min: float | None = None) -> np.ndarray:
    """Width [px] of a force chain with force / force_scale = ``force_ratio``:
    max(width_min, width_max * min(ratio, 1)); defaults 7 px and 1 px at 800 px frame height,
    scaled with height."""
    unit = height / 800.0
    width_max = 7.0 * unit if width_max is None else float(width_max)
    width_min = 1.0 * unit if width_min is None else float(width_min)
    ratio = np.minimum(np.asarray(force_ratio, dtype=np.float64), 1.0)
    return np.maximum(width_min, width_max * ratio)


def _body_fill_colours(body_count: int) -> np.ndarray:
    """Pale, distinct colours per body [0-255], shape (body_count, 3): hue by golden-ratio steps
    so neighbours (consecutive indices) differ, low saturation so force chains stand out."""
    hue = (np.arange(body_count) * 0.618033988749895) % 1.0
    sat, val = 0.22, 0.96
    k = (hue[:, None] * 6.0 + np.array([5.0, 3.0, 1.0])) % 6.0
    rgb = val - val * sat * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return rgb * 255.0


# ---------------------------------------------------------------------------------------------
# Taichi rasteriser (kernels compile on first use; taichidem.init must have been called)
# ---------------------------------------------------------------------------------------------
# Every sample holds one int32 code = layer << _LAYER_SHIFT | index; primitives write it with
# atomic_max, so a higher layer always covers a lower one, and within a layer the larger index
# wins whatever the thread schedule: the image is the same for any thread count.
_LAYER_SHIFT = 24
_LAYER_FILL, _LAYER_EDGE, _LAYER_LINE = 1, 2, 4  # walls (3) are decided in the resolve pass
_INDEX_LIMIT = 1 << _LAYER_SHIFT


@functools.lru_cache(maxsize=1)
def _kernels():
    from taichidem.engine.runtime import ensure_init
    ensure_init()
    import taichi as ti

    i32 = ti.i32
    nd_f1 = ti.types.ndarray(dtype=ti.f32, ndim=1)
    nd_f2 = ti.types.ndarray(dtype=ti.f32, ndim=2)
    nd_i1 = ti.types.ndarray(dtype=i32, ndim=1)
    nd_i2 = ti.types.ndarray(dtype=i32, ndim=2)
    shift = _LAYER_SHIFT
    big = 1e30

    # Primitives are scan-converted row by row: each sample row crosses a convex shape in one
    # interval, found from the shape's half-planes (or circles) in O(edges), so the work is per
    # row plus per covered sample, not per sample of the bounding box times edges.
    @ti.func
    def clip(lo, hi, kx, rest):
        # Intersect [lo, hi] with {x : kx * x + rest >= 0}.
        if ti.abs(kx) < 1e-12:
            if rest < 0.0:
                lo, hi = big, -big
        elif kx > 0.0:
            lo = ti.max(lo, -rest / kx)
        else:
            hi = ti.min(hi, -rest / kx)
        return lo, hi

    @ti.func
    def disc_span(lo, hi, dy, cx, r):
        # Union of [lo, hi] with the chord of a circle (centre cx, radius r) at height dy.
        if dy * dy <= r * r:
            half = ti.sqrt(r * r - dy * dy)
            lo, hi = ti.min(lo, cx - half), ti.max(hi, cx + half)
        return lo, hi

    @ti.func
    def column_range(lo, hi, sub, cols):
        # Samples whose centres (j + 0.5) / sub lie in [lo, hi] [px].
        j0 = ti.max(0, ti.cast(ti.ceil(lo * sub - 0.5), i32))
        j1 = ti.min(cols - 1, ti.cast(ti.floor(hi * sub - 0.5), i32))
        return j0, j1

    @ti.func
    def row_range(lo, hi, sub, rows):
        i0 = ti.max(0, ti.cast(ti.ceil(lo * sub - 0.5), i32))
        i1 = ti.min(rows - 1, ti.cast(ti.floor(hi * sub - 0.5), i32))
        return i0, i1

    @ti.kernel
    def raster_polygons(edge_line: nd_f2, box: nd_f2, vertex_start: nd_i1, polygon_body: nd_i1,
                        code: nd_i2, sub: i32, outline_width: ti.f32):
        # edge_line[v] = (nx, ny, c): inward unit normal and offset of edge v, so that
        # nx*x + ny*y - c is the distance inside that edge [px]; box[p] = (x0, x1, y0, y1).
        # The outline is the band within outline_width of the boundary, inside the polygon.
        rows, cols = code.shape[0], code.shape[1]
        for p in range(polygon_body.shape[0]):
            v0, v1 = vertex_start[p], vertex_start[p + 1]
            i0, i1 = row_range(box[p, 2], box[p, 3], sub, rows)
            fill_tag = (_LAYER_FILL << shift) | polygon_body[p]
            edge_tag = (_LAYER_EDGE << shift) | polygon_body[p]
            for i in range(i0, i1 + 1):
                y = (i + 0.5) / sub
                lo, hi, lo_in, hi_in = -big, big, -big, big
                for v in range(v0, v1):
                    rest = edge_line[v, 1] * y - edge_line[v, 2]
                    lo, hi = clip(lo, hi, edge_line[v, 0], rest)
                    lo_in, hi_in = clip(lo_in, hi_in, edge_line[v, 0], rest - outline_width)
                j0, j1 = column_range(lo, hi, sub, cols)
                k0, k1 = column_range(lo_in, hi_in, sub, cols)
                for j in range(j0, j1 + 1):
                    ti.atomic_max(code[i, j], fill_tag if k0 <= j and j <= k1 else edge_tag)

    @ti.kernel
    def raster_discs(centre: nd_f2, radius: nd_f1, disc_body: nd_i1, code: nd_i2, sub: i32,
                     ring_width: ti.f32):
        rows, cols = code.shape[0], code.shape[1]
        for d in range(radius.shape[0]):
            cx, cy, r = centre[d, 0], centre[d, 1], radius[d]
            # Discs under 4 ring widths in radius get no ring: on them a ring would be most of
            # the disc, and a clump of such discs would read as dark noise.
            r_in = r - ring_width if r >= 4.0 * ring_width else r
            i0, i1 = row_range(cy - r, cy + r, sub, rows)
            fill_tag = (_LAYER_FILL << shift) | disc_body[d]
            edge_tag = (_LAYER_EDGE << shift) | disc_body[d]
            for i in range(i0, i1 + 1):
                dy = (i + 0.5) / sub - cy
                lo, hi = disc_span(big, -big, dy, cx, r)
                lo_in, hi_in = disc_span(big, -big, dy, cx, r_in)
                j0, j1 = column_range(lo, hi, sub, cols)
                k0, k1 = column_range(lo_in, hi_in, sub, cols)
                for j in range(j0, j1 + 1):
                    ti.atomic_max(code[i, j], fill_tag if k0 <= j and j <= k1 else edge_tag)

    @ti.kernel
    def raster_segments(end_a: nd_f2, end_b: nd_f2, half_width: nd_f1, code: nd_i2, sub: i32):
        # Thick lines as capsules (round caps): the points within half_width of the segment.
        # Line k has index k and lines come sorted by force, so where chains cross, the
        # stronger one is on top.
        rows, cols = code.shape[0], code.shape[1]
        for k in range(half_width.shape[0]):
            ax, ay, bx, by = end_a[k, 0], end_a[k, 1], end_b[k, 0], end_b[k, 1]
            h = half_width[k]
            length = ti.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
            ux, uy = (bx - ax) / (length + 1e-30), (by - ay) / (length + 1e-30)
            i0, i1 = row_range(ti.min(ay, by) - h, ti.max(ay, by) + h, sub, rows)
            tag = (_LAYER_LINE << shift) | k
            for i in range(i0, i1 + 1):
                y = (i + 0.5) / sub
                # The row crosses the capsule in one interval: the union of the crossings of
                # its two end discs and of the rectangle between them.
                lo, hi = disc_span(big, -big, y - ay, ax, h)
                lo, hi = disc_span(lo, hi, y - by, bx, h)
                if length > 1e-9:
                    r_lo, r_hi = -big, big
                    r_lo, r_hi = clip(r_lo, r_hi, ux, uy * (y - ay) - ux * ax)
                    r_lo, r_hi = clip(r_lo, r_hi, -ux, -uy * (y - by) + ux * bx)
                    # |(-uy, ux) . (p - a)| <= h as two half-planes.
                    r_lo, r_hi = clip(r_lo, r_hi, uy, h - uy * ax - ux * (y - ay))
                    r_lo, r_hi = clip(r_lo, r_hi, -uy, h + uy * ax + ux * (y - ay))
                    if r_lo <= r_hi:
                        lo, hi = ti.min(lo, r_lo), ti.max(hi, r_hi)
                j0, j1 = column_range(lo, hi, sub, cols)
                for j in range(j0, j1 + 1):
                    ti.atomic_max(code[i, j], tag)

    @ti.kernel
    def resolve(code: nd_i2, palette: nd_f2, palette_start: nd_i1, wall_box: nd_i1,
                sub: i32, image: ti.types.ndarray(dtype=ti.u8, ndim=3)):
        # Box filter over sub x sub samples per pixel (the anti-aliasing); the code buffer is
        # cleared on the way, ready for the next frame. palette rows: background, walls, then
        # the colours of layer L from row palette_start[L]. wall_box = first samples at or
        # beyond the outer (o) and inner (n) wall faces: (o_j0, n_j0, n_j1, o_j1, o_i0, n_i0,
        # n_i1, o_i1).
        mask = (1 << shift) - 1
        for i, j in ti.ndrange(image.shape[0], image.shape[1]):
            acc = ti.Vector([0.0, 0.0, 0.0])
            for a, b in ti.ndrange(sub, sub):
                si, sj = i * sub + a, j * sub + b
                c = code[si, sj]
                code[si, sj] = 0
                layer = c >> shift
                row = 0
                if layer > 0:
                    row = palette_start[layer] + (c & mask)
                if layer < _LAYER_LINE:
                    in_frame = (sj >= wall_box[0] and sj < wall_box[3]
                                and si >= wall_box[4] and si < wall_box[7])
                    inside = (sj >= wall_box[1] and sj < wall_box[2]
                              and si >= wall_box[5] and si < wall_box[6])
                    if in_frame and not inside:
                        row = 1
                acc += ti.Vector([palette[row, 0], palette[row, 1], palette[row, 2]])
            acc = acc / (sub * sub) + 0.5
            for ch in ti.static(range(3)):
                image[i, j, ch] = ti.cast(ti.min(255.0, acc[ch]), ti.u8)

    return dict(polygons=raster_polygons, discs=raster_discs, segments=raster_segments,
                resolve=resolve)


@functools.lru_cache(maxsize=2)
def _code_buffer(rows: int, cols: int) -> np.ndarray:
    # Kept between frames of one size and cleared by the resolve pass: a GIF's frames reuse it.
    return np.zeros((rows, cols), np.int32)


# ---------------------------------------------------------------------------------------------
# Text (the rasteriser draws no glyphs: captions and labels go through Pillow)
# ---------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def font(size: int):
    from PIL import ImageFont
    # DejaVu Sans (shipped with matplotlib) has Greek letters and sub/superscripts for captions
    # such as "ε_a" and "σ₃"; Pillow's own default font is the fallback.
    spec = importlib.util.find_spec("matplotlib")
    if spec is not None and spec.origin:
        path = os.path.join(os.path.dirname(spec.origin), "mpl-data", "fonts", "ttf",
                            "DejaVuSans.ttf")
        if os.path.exists(path):
            return ImageFont.truetype(path, size)
    return ImageFont.load_default(size=size)


def _force_unit(force: float) -> tuple[str, float]:
    """Unit name and size [N] for labelling forces up to ``force``."""
    for unit, factor in (("MN", 1e6), ("kN", 1e3)):
        if abs(force) >= factor:
            return unit, factor
    return "N", 1.0


def _format_force(force: float) -> str:
    """A force [N] as a short label in N, kN or MN."""
    unit, factor = _force_unit(force)
    return f"{force / factor:.3g} {unit}"


def _nice_ticks(lo: float, hi: float, count: int = 5) -> np.ndarray:
    """Round tick values (1, 2, 2.5, 5 x 10^k steps) from lo up to at most hi."""
    if not hi > lo:
        return np.array([lo])
    raw = (hi - lo) / max(1, count - 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    return np.arange(first, hi + 1e-9 * step, step)


# ---------------------------------------------------------------------------------------------
# render_frame
# ---------------------------------------------------------------------------------------------
def _chain_threshold(force: np.ndarray, rule) -> tuple[float, str]:
    """Force below which a chain is hidden [N], and how to say so in the legend."""
    if isinstance(rule, str):
        if rule != "mean":
            raise ValueError(f"force_threshold={rule!r}: use 'mean' or a force in N")
        mean = float(force.mean()) if len(force) else 0.0
        return mean, f"chains shown:\nF \u2265 mean\n(mean = {_format_force(mean)})"
    value = float(rule)
    if value < 0:
        raise ValueError(f"force_threshold={rule!r} must be >= 0 N")
    return value, ("chains shown:\nall F > 0" if value == 0
                   else f"chains shown:\nF \u2265 {_format_force(value)}")


def render_frame(snapshot: Snapshot, *, height: int = 800, mode: str = "outline",
                 color_by: str = "body", chains: bool = True, force_threshold="mean",
                 force_scale: float | None = None, value_range: tuple | None = None,
                 value_label: str = "value", view=None, view_pad: float = 0.02,
                 chain_width_max: float | None = None, chain_width_min: float | None = None,
                 supersample: int = 2) -> np.ndarray:
    """Draw one frame of ``snapshot``; returns an RGB image, shape (height, width, 3), uint8.

    mode: "outline" (each clump as its filled polygon with a dark outline; disc bodies as discs)
        or "discs" (every disc of every clump, filled by its body's colour, with a thin ring).
    color_by: "body" (pale colour per body) or "value" (``snapshot.body_value`` on a pale
        viridis ramp over ``value_range`` (default: min, max), with its own colour bar labelled
        ``value_label``).
    chains: draw force chains: a segment between the centroids of two bodies in contact.
    force_threshold: weak-contact rule. "mean" (default, the usual "strong network" cut of
        Radjai et al. 1998): pairs with normal force below the frame's mean pair force are hidden;
        a number: pairs below that force [N] are hidden (0 shows every pair with F > 0).
    force_scale: force [N] that gets the widest, darkest line and tops the colour bar; default
        the frame's largest pair force. Fix it to compare frames (a GIF) on one scale.
    Chain width [px] = max(chain_width_min, chain_width_max * F / force_scale), defaults 1 and 7
    px at 800 px height (scaled with height); colour by F / force_scale on a YlOrRd ramp.
    view: world rectangle (x0, x1, y0, y1) [m] to show; default the walls padded by
        ``view_pad`` x the larger box side. Fix it for a GIF so the walls move inside a still frame.
    supersample: samples per pixel along each axis (anti-aliasing; 1 = none).
    The frame width follows from the view's aspect ratio (``frame_layout``).
    """
    if mode not in ("outline", "discs"):
        raise ValueError(f"mode={mode!r}: use 'outline' or 'discs'")
    if color_by not in ("body", "value"):
        raise ValueError(f"color_by={color_by!r}: use 'body' or 'value'")
    if color_by == "value" and snapshot.body_value is None:
        raise ValueError("color_by='value' needs snapshot.body_value")
    sub = int(supersample)
    if sub < 1:
        raise ValueError(f"supersample={supersample!r} must be >= 1")
    kernels = _kernels()
    layout = frame_layout_of(snapshot, height=height, color_by=color_by, view=view,
                             view_pad=view_pad)
    unit = height / 800.0
    outline_width = max(1.0, 1.2 * unit)

    body_count = snapshot.body_count
    if color_by == "body":
        fill_colour = _body_fill_colours(body_count)
        vmin = vmax = None
    else:
        value = np.asarray(snapshot.body_value, dtype=np.float64)
        vmin, vmax = ((float(value.min()), float(value.max())) if value_range is None
                      else (float(value_range[0]), float(value_range[1])))
        span = vmax - vmin if vmax > vmin else 1.0
        fill_colour = _ramp(_VALUE_ANCHORS, (value - vmin) / span)
    edge_colour = np.broadcast_to(np.array(_OUTLINE, np.float64), (body_count, 3))
    if mode == "discs":
        # Rings in a slightly darker tone of the fill: a clump's discs read as one body.
        edge_colour = fill_colour * 0.62

    if body_count >= _INDEX_LIMIT:
        raise ValueError(f"{body_count} bodies: the rasteriser draws at most {_INDEX_LIMIT - 1}")
    code = _code_buffer(layout.height * sub, layout.width * sub)

    # Bodies drawn as polygons, and the discs of the others.
    outline = snapshot.body_outline
    polygon_body = np.array([b for b in range(body_count) if outline[b] is not None]
                            if mode == "outline" else [], dtype=np.int32)
    disc_body = np.asarray(snapshot.disc_body, dtype=np.int32)
    if mode == "outline":
        has_polygon = np.zeros(body_count, bool)
        has_polygon[polygon_body] = True
        chosen = ~has_polygon[disc_body]
    else:
        chosen = np.ones(len(disc_body), bool)

    # Force chains, sorted by force so the strongest is drawn on top.
    force = np.asarray(snapshot.contact_force, dtype=np.float64).reshape(-1)
    threshold, rule_text = _chain_threshold(force, force_threshold)
    if force_scale is None:
        force_scale = float(force.max()) if len(force) and force.max() > 0 else 1.0
    force_scale = float(force_scale)
    if not force_scale > 0:
        raise ValueError(f"force_scale={force_scale!r} must be > 0 N")
    shown = np.zeros(0, np.int64)
    if chains and len(force):
        shown = np.flatnonzero((force >= threshold) & (force > 0))
        shown = shown[np.argsort(force[shown], kind="stable")]
    if len(shown) >= _INDEX_LIMIT:
        raise ValueError(f"{len(shown)} chains: the rasteriser draws at most {_INDEX_LIMIT - 1}")
    chain_t = force[shown] / force_scale

    try:
        if len(polygon_body):
            counts = np.array([len(outline[b]) for b in polygon_body], np.int64)
            vertex = layout.world_to_pixel(np.concatenate([outline[b] for b in polygon_body]))
            edge_line, box, start = _polygon_edge_lines(vertex, counts)
            kernels["polygons"](edge_line, box, start, polygon_body, code, sub,
                                np.float32(outline_width))
        if chosen.any():
            centre = layout.world_to_pixel(np.asarray(snapshot.disc_position)[chosen])
            radius = np.asarray(snapshot.disc_radius, np.float64)[chosen] * layout.scale
            ring = outline_width if mode == "outline" else 0.7 * unit
            kernels["discs"](_f32(centre), _f32(radius), np.ascontiguousarray(disc_body[chosen]),
                             code, sub, np.float32(ring))
        if len(shown):
            pair = np.asarray(snapshot.contact_body, dtype=np.int64)[shown]
            ends = layout.world_to_pixel(np.asarray(snapshot.body_position)[pair])
            half_width = 0.5 * chain_width(chain_t, height=height, width_max=chain_width_max,
                                           width_min=chain_width_min)
            kernels["segments"](_f32(ends[:, 0]), _f32(ends[:, 1]), _f32(half_width), code, sub)

        # Walls: thick dark bands just outside the inner faces, so they hide no particle.
        x_left, x_right, y_bottom, y_top = snapshot.walls
        (j_in0, i_in0), (j_in1, i_in1) = layout.world_to_pixel(
            np.array([[x_left, y_top], [x_right, y_bottom]]))
        t = max(2.0, 4.0 * unit)
        faces = np.array([j_in0 - t, j_in0, j_in1, j_in1 + t, i_in0 - t, i_in0, i_in1, i_in1 + t])
        # First sample whose centre lies at or beyond each face.
        wall_box = np.ceil(faces * sub - 0.5).astype(np.int32)

        palette = np.concatenate([[_BACKGROUND, _WALL], fill_colour, edge_colour,
                                  chain_colour(chain_t)])
        palette_start = np.array([0, 2, 2 + body_count, 0, 2 + 2 * body_count], np.int32)
        image = np.empty((layout.height, layout.width, 3), np.uint8)
        kernels["resolve"](code, _f32(palette), palette_start, wall_box, sub, image)
    except BaseException:
        code[...] = 0  # the buffer is shared between frames: leave it clean
        raise

    _draw_legend(image, layout, unit, force_scale=force_scale, threshold=threshold,
                 rule_text=rule_text, caption=snapshot.caption, chains=chains,
                 value_range=(vmin, vmax) if color_by == "value" else None,
                 value_label=value_label)
    return image


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def _polygon_edge_lines(vertex: np.ndarray, counts: np.ndarray) -> tuple:
    """Edge lines of convex polygons: ``vertex`` (V, 2) [px], polygon p owning the next
    ``counts[p]`` rows, in order.

    Returns edge_line (V, 3) float32 rows (nx, ny, c) with (nx, ny) the inward unit normal, so
    nx*x + ny*y - c is the distance inside the edge [px]; box (P, 4) float32 (x0, x1, y0, y1)
    [px]; start (P + 1,) int32, polygon p owning edges start[p]:start[p+1].
    """
    start = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    nxt = np.arange(1, len(vertex) + 1)
    nxt[start[1:] - 1] = start[:-1]
    e = vertex[nxt] - vertex
    cross = vertex[:, 0] * vertex[nxt, 1] - vertex[nxt, 0] * vertex[:, 1]
    orient = np.where(np.add.reduceat(cross, start[:-1]) >= 0.0, 1.0, -1.0)
    orient = np.repeat(orient, counts)
    length = np.hypot(e[:, 0], e[:, 1])
    safe = np.where(length > 0.0, length, 1.0)
    edge_line = np.stack([-orient * e[:, 1] / safe, orient * e[:, 0] / safe,
                          orient * (e[:, 0] * vertex[:, 1] - e[:, 1] * vertex[:, 0]) / safe],
                         axis=1)
    # A zero-length edge constrains nothing.
    edge_line[length == 0.0] = (0.0, 0.0, -1e30)
    box = np.stack([np.minimum.reduceat(vertex[:, 0], start[:-1]),
                    np.maximum.reduceat(vertex[:, 0], start[:-1]),
                    np.minimum.reduceat(vertex[:, 1], start[:-1]),
                    np.maximum.reduceat(vertex[:, 1], start[:-1])], axis=1)
    return _f32(edge_line), _f32(box), start.astype(np.int32)


def _draw_legend(image: np.ndarray, layout: FrameLayout, unit: float, *, force_scale: float,
                 threshold: float, rule_text: str, caption: str, chains: bool,
                 value_range, value_label: str) -> None:
    """Colour bar(s) drawn in numpy, their labels and the caption through Pillow (in place)."""
    from PIL import Image, ImageDraw

    top = int(layout.plot_top + 34 * unit)
    bottom = int(layout.height - 92 * unit)
    bar_width = max(8, round(16 * unit))
    band = round(_LEGEND_BAND * unit)
    bars = (["force"] if chains else []) + (["value"] if value_range is not None else [])
    level = np.linspace(1.0, 0.0, bottom - top)  # the top of a bar is its largest value
    labels = []  # (x, y, text, anchor)
    for n, kind in enumerate(bars):
        x0 = layout.legend_left + n * band + round(6 * unit)
        tick_x = x0 + bar_width + round(4 * unit)
        if kind == "force":
            colour = _ramp(_CHAIN_ANCHORS, level)
            # Forces below the cut-off are drawn nowhere: that part of the bar is faded.
            hidden = level * force_scale < threshold
            colour[hidden] = colour[hidden] * 0.25 + 255 * 0.75
            lo, hi = 0.0, force_scale
            name, factor = _force_unit(force_scale)
            title = f"chain force\n[{name}]"
        else:
            colour = _ramp(_VALUE_ANCHORS, level)
            lo, hi = value_range
            factor = 1.0
            title = value_label
        image[top:bottom, x0:x0 + bar_width] = np.round(colour[:, None, :]).astype(np.uint8)
        image[top:bottom, [x0, x0 + bar_width - 1]] = _TEXT
        image[[top, bottom - 1], x0:x0 + bar_width] = _TEXT
        span = hi - lo if hi > lo else 1.0
        for tick in _nice_ticks(lo / factor, hi / factor):
            y = int(round(bottom - 1 - (tick * factor - lo) / span * (bottom - 1 - top)))
            image[y, x0 + bar_width:tick_x] = _TEXT
            labels.append((tick_x + 2, y, f"{tick:.4g}", "lm"))
        labels.append((x0, top - round(8 * unit), title, "ld"))
        if kind == "force":
            labels.append((x0, bottom + round(10 * unit),
                           rule_text + "\nwidth, colour \u221d F", "la"))

    pil = Image.fromarray(image)
    draw = ImageDraw.Draw(pil)
    small = font(max(9, round(13 * unit)))
    # A long caption gets a smaller font rather than running off the frame.
    size = max(10, round(20 * unit))
    room = layout.width - 2 * layout.plot_left
    while size > 10 and draw.textlength(caption, font=font(size)) > room:
        size -= 1
    draw.text((layout.plot_left, round(10 * unit)), caption, fill=_TEXT, font=font(size))
    for x, y, text, anchor in labels:
        if "\n" in text:
            draw.multiline_text((x, y), text, fill=_TEXT, font=small, anchor=anchor,
                                spacing=round(3 * unit))
        else:
            draw.text((x, y), text, fill=_TEXT, font=small, anchor=anchor)
    image[...] = np.asarray(pil)


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------
def write_png(path, image: np.ndarray) -> None:
    """Write an RGB image, shape (H, W, 3), uint8, to ``path`` as PNG."""
    import imageio.v2 as imageio
    imageio.imwrite(os.fspath(path), np.asarray(image, dtype=np.uint8), format="PNG")


class GifWriter:
    """Animated GIF written one frame at a time, looping forever; memory stays about one frame.

    with GifWriter("shear.gif", fps=10) as gif:
        for snapshot in snapshots:
            gif.append(render_frame(snapshot, view=view, force_scale=force_max))

    Every frame must have the same size (fix ``view`` and ``height`` in ``render_frame``).
    Colours: one 256-entry palette for the whole file, so colours do not flicker between frames:
    ``reserved_colours`` (default: the force-chain ramp, walls, outlines, text, background) plus
    the most used colours of the first frame (median cut); frames map to it without dithering.
    fps: frames per second; GIF delays are whole hundredths of a second, so the delay is
    round(100 / fps) cs, at least 2 (browsers slow shorter delays down to 10 cs).

    Why not imageio's GIF writers (imageio 2.38 + Pillow 13): the Pillow plugin keeps every
    frame until the file is closed and merges identical consecutive frames (5 appended, 1
    written); the legacy "GIF-PIL" writer streams, but writes a colour-table size that its
    palette does not match, so Pillow reads the file back wrong. Here Pillow encodes each frame
    (LZW) and this class writes the GIF blocks around it.
    """

    def __init__(self, path, *, fps: float = 10.0, reserved_colours=None):
        if not fps > 0:
            raise ValueError(f"fps={fps!r} must be > 0")
        self.path = os.fspath(path)
        self.fps = float(fps)
        self.delay_cs = max(2, round(100.0 / self.fps))
        self.frame_count = 0
        self._reserved = (_default_reserved_colours() if reserved_colours is None
                          else np.asarray(reserved_colours, dtype=np.uint8).reshape(-1, 3))
        if len(self._reserved) > 255:
            raise ValueError("at most 255 reserved colours (a GIF palette has 256)")
        self._file = None
        self._palette = None
        self._shape = None

    def __enter__(self):
        self._open()
        return self

    def _open(self):
        if self._file is None:
            if self.frame_count:
                raise RuntimeError(f"GifWriter({self.path!r}) was closed; make a new one")
            self._file = open(self.path, "wb")

    def append(self, image: np.ndarray) -> None:
        """Add one RGB frame, shape (H, W, 3), uint8 (the file is opened by the first frame
        when the writer is not used in a ``with`` block; then call ``close()``)."""
        from PIL import Image
        self._open()
        image = np.ascontiguousarray(image, dtype=np.uint8)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"frame shape {image.shape}: expected (H, W, 3)")
        rgb = Image.fromarray(image, "RGB")
        if self._palette is None:
            self._shape = image.shape
            self._palette = self._make_palette(rgb)
            self._write_header(image.shape[1], image.shape[0])
        elif image.shape != self._shape:
            raise ValueError(f"frame shape {image.shape} differs from the first {self._shape}")
        index = np.array(rgb.quantize(palette=self._palette, dither=Image.Dither.NONE))
        # Pillow's palette lookup is approximate (it searches coarse colour boxes), so a
        # reserved colour could come out as a near neighbour (white as 250 grey): map exact
        # matches of reserved colours to their own entries.
        key = (image[..., 0].astype(np.int32) << 16) | (image[..., 1].astype(np.int32) << 8) \
            | image[..., 2]
        at = np.minimum(np.searchsorted(self._reserved_key, key), len(self._reserved_key) - 1)
        exact = self._reserved_key[at] == key
        index[exact] = self._reserved_entry[at[exact]]
        indexed = Image.fromarray(index.astype(np.uint8), "P")
        indexed.putpalette(self._palette.getpalette())
        encoded = io.BytesIO()
        indexed.save(encoded, format="GIF", interlace=False, optimize=False)
        table, descriptor, pixels = _gif_single_frame_parts(encoded.getvalue())
        # Graphics control extension: no disposal, the frame's delay, no transparency.
        self._file.write(b"\x21\xf9\x04\x04" + struct.pack("<H", self.delay_cs) + b"\x00\x00")
        size_bits = int(round(math.log2(len(table) // 3))) - 1
        packed = 0x80 | (descriptor[8] & 0x40) | size_bits  # local colour table, interlace kept
        self._file.write(b"\x2c" + descriptor[:8] + bytes([packed]) + table + pixels)
        self.frame_count += 1

    def _make_palette(self, rgb):
        from PIL import Image
        free = 256 - len(self._reserved)
        adaptive = rgb.quantize(colors=free, method=Image.Quantize.MEDIANCUT)
        colours = np.asarray(adaptive.getpalette()[:3 * free], np.uint8).reshape(-1, 3)
        table = np.zeros((256, 3), np.uint8)
        table[:len(self._reserved)] = self._reserved
        table[len(self._reserved):len(self._reserved) + len(colours)] = colours
        palette = Image.new("P", (1, 1))
        palette.putpalette(table.reshape(-1).tolist())
        reserved = self._reserved.astype(np.int32)
        key = (reserved[:, 0] << 16) | (reserved[:, 1] << 8) | reserved[:, 2]
        order = np.argsort(key, kind="stable")
        self._reserved_key, self._reserved_entry = key[order], order.astype(np.uint8)
        return palette

    def _write_header(self, width: int, height: int) -> None:
        # Logical screen without a global colour table (every frame brings its own), then the
        # NETSCAPE2.0 extension with loop count 0 = forever.
        self._file.write(b"GIF89a" + struct.pack("<HH", width, height) + b"\x70\x00\x00")
        self._file.write(b"\x21\xff\x0bNETSCAPE2.0\x03\x01\x00\x00\x00")

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Finish the file (the GIF trailer) and close it; a no-op when already closed."""
        if self._file is not None:
            if self.frame_count:
                self._file.write(b"\x3b")
            self._file.close()
            self._file = None


def _default_reserved_colours() -> np.ndarray:
    ramp = _ramp(_CHAIN_ANCHORS, np.linspace(0.0, 1.0, 48))
    fixed = np.array([_BACKGROUND, _WALL, _OUTLINE, _TEXT], np.float64)
    return np.round(np.concatenate([fixed, ramp])).astype(np.uint8)


def _gif_single_frame_parts(data: bytes) -> tuple:
    """Split a one-frame GIF into (colour table, image descriptor fields, LZW data).

    colour table: bytes, 3 x 2^k; descriptor: the 9 bytes after the 0x2C separator (left, top,
    width, height, packed); LZW data: minimum code size, sub-blocks and the 0 terminator.
    """
    if data[:6] not in (b"GIF87a", b"GIF89a"):
        raise ValueError("not a GIF")
    pos = 13
    table = b""
    if data[10] & 0x80:
        size = 3 * (2 << (data[10] & 0x07))
        table = data[pos:pos + size]
        pos += size
    while pos < len(data):
        block = data[pos]
        if block == 0x21:  # extension: label, then sub-blocks
            pos += 2
            while data[pos]:
                pos += data[pos] + 1
            pos += 1
        elif block == 0x2C:
            descriptor = data[pos + 1:pos + 10]
            pos += 10
            if descriptor[8] & 0x80:
                size = 3 * (2 << (descriptor[8] & 0x07))
                table = data[pos:pos + size]
                pos += size
            start = pos
            pos += 1  # LZW minimum code size
            while data[pos]:
                pos += data[pos] + 1
            pos += 1
            if not table:
                raise ValueError("GIF frame without a colour table")
            return table, descriptor, data[start:pos]
        else:
            break
    raise ValueError("GIF without an image")


def frame_count_of(path) -> int:
    """Number of frames in an image file (1 for a PNG)."""
    from PIL import Image
    with Image.open(os.fspath(path)) as im:
        return int(getattr(im, "n_frames", 1))


# ---------------------------------------------------------------------------------------------
# Synthetic snapshot (tests and benchmarks only: not a packing, no physics)
# ---------------------------------------------------------------------------------------------
def synthetic_snapshot(body_count: int, edges: int, seed: int = 0, box=(0.3, 0.6), *,
                       discs_per_body: int = 34, contacts_per_body: float = 2.5,
                       mean_force: float = 2.0e3) -> Snapshot:
    """Random polygons (docs/physics.md vertex angles) on a jittered grid in a box of size ``box``
    = (width, height) [m], ``discs_per_body`` discs scattered inside each polygon, and about
    ``contacts_per_body`` x body_count contacts between grid neighbours with exponentially
    distributed forces of mean ``mean_force`` [N]. edges = 0 gives disc bodies."""
    rng = np.random.default_rng(seed)
    width, height = float(box[0]), float(box[1])
    cols = max(1, round(math.sqrt(body_count * width / height)))
    rows = math.ceil(body_count / cols)
    dx, dy = width / cols, height / rows
    slot = np.arange(body_count)
    grid = np.stack([slot % cols, slot // cols], axis=1)
    centre = (grid + 0.5) * [dx, dy] + rng.uniform(-0.04, 0.04, (body_count, 2)) * [dx, dy]
    radius = 0.5 * min(dx, dy) * rng.uniform(0.85, 1.08, body_count)

    outlines, disc_pos, disc_rad, disc_body = [], [], [], []
    for b in range(body_count):
        if edges == 0:
            outlines.append(None)
            disc_pos.append(centre[b][None])
            disc_rad.append([radius[b]])
            disc_body.append([b])
            continue
        delta = rng.uniform()
        theta = 2 * np.pi * (1 + (2 * rng.uniform(size=edges) - 1) * delta) / edges
        theta *= 2 * np.pi / theta.sum()
        angle = 0.5 * np.pi * rng.uniform() + np.cumsum(theta)
        poly = centre[b] + radius[b] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        outlines.append(poly)
        # Discs at random points of the fan triangles, weighted by area (a stand-in for the
        # clump mesh: right count and sizes, not the right layout).
        a, c = poly - centre[b], np.roll(poly, -1, axis=0) - centre[b]
        tri_area = 0.5 * np.abs(a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0])
        tri = rng.choice(edges, size=discs_per_body, p=tri_area / tri_area.sum())
        u, v = rng.uniform(size=(2, discs_per_body))
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        disc_pos.append(centre[b] + 0.85 * (u[:, None] * a[tri] + v[:, None] * c[tri]))
        disc_rad.append(np.full(discs_per_body, math.sqrt(tri_area.sum() / discs_per_body / np.pi)))
        disc_body.append(np.full(discs_per_body, b))

    index = {tuple(g): b for b, g in enumerate(grid)}
    pairs = [(b, index[(g[0] + sx, g[1] + sy)]) for b, g in enumerate(grid)
             for sx, sy in ((1, 0), (0, 1), (1, 1), (-1, 1))
             if (g[0] + sx, g[1] + sy) in index]
    pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    keep = rng.permutation(len(pairs))[:min(len(pairs), round(contacts_per_body * body_count))]
    pairs = pairs[np.sort(keep)]
    force = rng.exponential(mean_force, len(pairs))
    return Snapshot(
        disc_position=np.concatenate(disc_pos), disc_radius=np.concatenate(disc_rad),
        disc_body=np.concatenate(disc_body).astype(np.int64), body_position=centre,
        body_edges=np.full(body_count, edges, dtype=np.int64), body_outline=tuple(outlines),
        walls=(0.0, width, 0.0, height), contact_body=pairs, contact_force=force,
        caption=f"synthetic (n={edges}, {body_count} bodies)  seed {seed}",
        body_value=centre[:, 1] / height)
