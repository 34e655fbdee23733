"""The Taichi rasteriser: ``render_frame`` draws a ``Snapshot`` into an RGB image.

Owns: ``render_frame`` (argument checks, the weak-contact rule, chain order, the palette of a
frame), the Taichi kernels that scan-convert polygons, discs and chains into the shared sample
buffer and resolve it into pixels, and the polygon edge lines the polygon kernel reads.
Rendering never reads Taichi fields; the kernels compile on first use (taichidem.engine.runtime
starts Taichi if nobody has).

Backend: a Taichi rasteriser (kernels in this file over numpy arrays passed as
``ti.types.ndarray``, so no Taichi field is allocated and nothing is read element by element).
Polygons, discs, chains and segment walls (capsules) are scan-converted row by row into one
int32 sample buffer at 2 x 2 samples per pixel; each sample keeps ``atomic_max`` of (layer,
index), so the image is bit-identical for any thread count (checked: 1 and 2 threads); a resolve
pass colours, box-filters (anti-aliasing) and clears the buffer. Text (caption, colour-bar
labels) is drawn with Pillow's ImageDraw (DejaVu Sans from matplotlib) by taichidem.show.legend,
as the rasteriser draws no glyphs.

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
import functools

import numpy as np

from taichidem.engine.runtime import ensure_init
from taichidem.show.colours import BACKGROUND, OUTLINE, WALL, body_fill_colours, chain_colour, chain_width, value_colour
from taichidem.show.layout import frame_layout_of
from taichidem.show.legend import draw_legend, format_force
from taichidem.show.snapshot import Snapshot, chain_lines

__all__ = ["render_frame"]


def _chain_threshold(force: np.ndarray, rule) -> tuple[float, str]:
    """Force below which a chain is hidden [N], and how to say so in the legend."""
    if isinstance(rule, str):
        if rule != "mean":
            raise ValueError(f"force_threshold={rule!r}: use 'mean' or a force in N")
        mean = float(force.mean()) if len(force) else 0.0
        return mean, f"chains shown:\nF \u2265 mean\n(mean = {format_force(mean)})"
    value = float(rule)
    if value < 0:
        raise ValueError(f"force_threshold={rule!r} must be >= 0 N")
    return value, ("chains shown:\nall F > 0" if value == 0
                   else f"chains shown:\nF \u2265 {format_force(value)}")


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
    chains: draw force chains: a segment between the centroids of two bodies in contact, and
        from a body's centroid to its contact point on a segment wall (``Snapshot.segments``).
    force_threshold: weak-contact rule. "mean" (default, the usual "strong network" cut of
        Radjai et al. 1998): pairs with normal force below the frame's mean pair force are hidden;
        a number: pairs below that force [N] are hidden (0 shows every pair with F > 0).
    force_scale: force [N] that gets the widest, darkest line and tops the colour bar; default
        the frame's largest chain force (``Snapshot.max_chain_force``). Fix it to compare frames
        (a GIF) on one scale.
    Chain width [px] = max(chain_width_min, chain_width_max * F / force_scale), defaults 1 and 7
    px at 800 px height (scaled with height); colour by F / force_scale on a YlOrRd ramp.
    view: world rectangle (x0, x1, y0, y1) [m] to show; default the walls padded by
        ``view_pad`` x the larger box side. Fix it for a GIF so the walls move inside a still frame.
    supersample: samples per pixel along each axis (anti-aliasing; 1 = none).
    The frame width follows from the view's aspect ratio (``frame_layout``).
    Segment walls (``Snapshot.segments``) are drawn as dark lines as thick as the box walls,
    centred on the segments, over the particles and under the chains.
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
        fill_colour = body_fill_colours(body_count)
        vmin = vmax = None
    else:
        value = np.asarray(snapshot.body_value, dtype=np.float64)
        vmin, vmax = ((float(value.min()), float(value.max())) if value_range is None
                      else (float(value_range[0]), float(value_range[1])))
        span = vmax - vmin if vmax > vmin else 1.0
        fill_colour = value_colour((value - vmin) / span)
    edge_colour = np.broadcast_to(np.array(OUTLINE, np.float64), (body_count, 3))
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

    # Force chains (body pairs, then segment-wall chains), sorted by force so the strongest is
    # drawn on top.
    chain_a, chain_b, force = chain_lines(snapshot)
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
    segments = (np.zeros((0, 2, 2)) if snapshot.segments is None
                else np.asarray(snapshot.segments, dtype=np.float64).reshape(-1, 2, 2))
    if len(segments) >= _INDEX_LIMIT:
        raise ValueError(f"{len(segments)} segments: the rasteriser draws at most "
                         f"{_INDEX_LIMIT - 1}")
    wall_width = max(2.0, 4.0 * unit)  # box wall bands and segment wall lines [px]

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
        if len(segments):
            ends = layout.world_to_pixel(segments)
            kernels["segments"](_f32(ends[:, 0]), _f32(ends[:, 1]),
                                _f32(np.full(len(segments), 0.5 * wall_width)), code, sub,
                                _LAYER_SEGMENT_WALL)
        if len(shown):
            end_a = layout.world_to_pixel(chain_a[shown])
            end_b = layout.world_to_pixel(chain_b[shown])
            half_width = 0.5 * chain_width(chain_t, height=height, width_max=chain_width_max,
                                           width_min=chain_width_min)
            kernels["segments"](_f32(end_a), _f32(end_b), _f32(half_width), code, sub,
                                _LAYER_LINE)

        # Walls: thick dark bands just outside the inner faces, so they hide no particle.
        x_left, x_right, y_bottom, y_top = snapshot.walls
        (j_in0, i_in0), (j_in1, i_in1) = layout.world_to_pixel(
            np.array([[x_left, y_top], [x_right, y_bottom]]))
        t = wall_width
        faces = np.array([j_in0 - t, j_in0, j_in1, j_in1 + t, i_in0 - t, i_in0, i_in1, i_in1 + t])
        # First sample whose centre lies at or beyond each face.
        wall_box = np.ceil(faces * sub - 0.5).astype(np.int32)

        palette = np.concatenate([[BACKGROUND, WALL], fill_colour, edge_colour,
                                  chain_colour(chain_t).reshape(-1, 3),
                                  np.broadcast_to(np.array(WALL, np.float64),
                                                  (len(segments), 3))])
        palette_start = np.array([0, 2, 2 + body_count, 2 + 2 * body_count + len(shown),
                                  2 + 2 * body_count], np.int32)
        image = np.empty((layout.height, layout.width, 3), np.uint8)
        kernels["resolve"](code, _f32(palette), palette_start, wall_box, sub, image)
    except BaseException:
        code[...] = 0  # the buffer is shared between frames: leave it clean
        raise

    draw_legend(image, layout, unit, force_scale=force_scale, threshold=threshold,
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


# ---------------------------------------------------------------------------------------------
# Kernels (compiled on first use)
# ---------------------------------------------------------------------------------------------
# Every sample holds one int32 code = layer << _LAYER_SHIFT | index; primitives write it with
# atomic_max, so a higher layer always covers a lower one, and within a layer the larger index
# wins whatever the thread schedule: the image is the same for any thread count.
_LAYER_SHIFT = 24
# Box walls are decided in the resolve pass; segment walls (3) are lines over the particles
# and under the chains (4).
_LAYER_FILL, _LAYER_EDGE, _LAYER_SEGMENT_WALL, _LAYER_LINE = 1, 2, 3, 4
_INDEX_LIMIT = 1 << _LAYER_SHIFT


@functools.lru_cache(maxsize=1)
def _kernels():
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
    def raster_segments(end_a: nd_f2, end_b: nd_f2, half_width: nd_f1, code: nd_i2, sub: i32,
                        layer: i32):
        # Thick lines as capsules (round caps): the points within half_width of the segment.
        # Line k has index k in ``layer`` and chains come sorted by force, so where chains
        # cross, the stronger one is on top.
        rows, cols = code.shape[0], code.shape[1]
        for k in range(half_width.shape[0]):
            ax, ay, bx, by = end_a[k, 0], end_a[k, 1], end_b[k, 0], end_b[k, 1]
            h = half_width[k]
            length = ti.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
            ux, uy = (bx - ax) / (length + 1e-30), (by - ay) / (length + 1e-30)
            i0, i1 = row_range(ti.min(ay, by) - h, ti.max(ay, by) + h, sub, rows)
            tag = (layer << shift) | k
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
