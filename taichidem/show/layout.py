"""Frame layout: where the world goes in a frame, in pixels.

Owns: ``FrameLayout`` (frame size, pixels per metre, the world-to-pixel map), the bands around
the plot (caption on top, margins, colour-bar band on the right), ``frame_layout`` (the layout of
a view at a frame height), ``default_view`` (the box walls padded) and ``frame_layout_of`` (the
layout ``render_frame`` uses for a snapshot and its arguments).
"""
import dataclasses
import math

import numpy as np

from taichidem.show.snapshot import Snapshot

__all__ = [
    "CAPTION_BAND",
    "LEGEND_BAND",
    "MARGIN",
    "FrameLayout",
    "default_view",
    "frame_layout",
    "frame_layout_of",
]

# Bands around the plot, in units of frame height / 800 (so a larger frame looks the same).
CAPTION_BAND = 44.0
MARGIN = 14.0
LEGEND_BAND = 140.0  # one colour bar with its ticks and title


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
    top = round(CAPTION_BAND * unit)
    margin = round(MARGIN * unit)
    scale = (height - top - margin) / (y1 - y0)
    plot_width = (x1 - x0) * scale
    legend_left = int(math.ceil(margin + plot_width + margin))
    width = legend_left + legend_count * round(LEGEND_BAND * unit)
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


def frame_layout_of(snapshot: Snapshot, *, height: int = 800, color_by: str = "body",
                    view=None, view_pad: float = 0.02) -> FrameLayout:
    """The layout ``render_frame`` uses for these arguments (for its world-to-pixel map)."""
    view = default_view(snapshot.walls, view_pad) if view is None else tuple(view)
    return frame_layout(view, height=height, legend_count=2 if color_by == "value" else 1)
