"""Colours of a frame: fixed colours, the force-chain and value ramps, chain widths, body fills.

Owns: the fixed colours (background, walls, outlines, text), the force-chain ramp (light orange
to dark red, ``chain_colour``) and its widths (``chain_width``), the pale value ramp
(``value_colour``, for ``color_by="value"``) and the pale per-body fills (``body_fill_colours``).
Colours are RGB floats on 0-255, shape (..., 3).

The ramps are matplotlib colormaps (``LinearSegmentedColormap.from_list``) through fixed anchors,
not named colormaps: the chain anchors are ColorBrewer YlOrRd's 254,178,76 and 253,141,60 then
darker reds (the best sub-range of matplotlib's "YlOrRd" is 18/255 off them), and the value
anchors are viridis at t = 0, 0.25, ..., 1 mixed half with white (matplotlib's "viridis" is
curved between them: 13.5/255 off). Through the anchors the colormap is the piecewise-linear ramp
to within 0.08/255 (its 4096-entry lookup table). Matplotlib is imported on the first colour
asked for, not with this module.
"""
import functools

import numpy as np

__all__ = [
    "BACKGROUND",
    "CHAIN_ANCHORS",
    "OUTLINE",
    "TEXT",
    "VALUE_ANCHORS",
    "WALL",
    "body_fill_colours",
    "chain_colour",
    "chain_width",
    "value_colour",
]

BACKGROUND = (255, 255, 255)
WALL = (40, 40, 48)
OUTLINE = (70, 74, 84)
TEXT = (20, 20, 24)
# Force chains: light orange (weakest shown) to dark red (largest); dark enough to read on the
# pale particle fills. Anchors at t = force / force_scale = 0, 0.25, ..., 1.
CHAIN_ANCHORS = np.array([[254, 178, 76], [253, 141, 60], [240, 59, 32],
                          [189, 0, 38], [110, 0, 30]], dtype=np.float64)
# Values: pale viridis (mixed half with white) so chains stay readable over it.
VALUE_ANCHORS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140],
                          [94, 201, 98], [253, 231, 37]], dtype=np.float64) * 0.5 + 127.5
# Lookup-table size of the ramps: a step of at most 0.08/255 between entries.
_RAMP_ENTRIES = 4096


@functools.cache
def _colormap(name: str):
    from matplotlib.colors import LinearSegmentedColormap
    anchors = {"chain": CHAIN_ANCHORS, "value": VALUE_ANCHORS}[name]
    return LinearSegmentedColormap.from_list(f"taichidem-{name}", anchors / 255.0,
                                             N=_RAMP_ENTRIES)


def _ramp_colour(name: str, t) -> np.ndarray:
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    return np.asarray(_colormap(name)(t), dtype=np.float64)[..., :3] * 255.0


def chain_colour(force_ratio) -> np.ndarray:
    """RGB colour [0-255] of a force chain with force / force_scale = ``force_ratio``
    (clipped to [0, 1]), shape (..., 3), float; light orange (weak) to dark red (largest)."""
    return _ramp_colour("chain", force_ratio)


def value_colour(level) -> np.ndarray:
    """RGB colour [0-255] of a body value at ``level`` = (value - vmin) / (vmax - vmin)
    (clipped to [0, 1]), shape (..., 3), float; pale viridis."""
    return _ramp_colour("value", level)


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


def body_fill_colours(body_count: int) -> np.ndarray:
    """Pale, distinct colours per body [0-255], shape (body_count, 3): hue by golden-ratio steps
    so neighbours (consecutive indices) differ, low saturation so force chains stand out."""
    from matplotlib.colors import hsv_to_rgb
    hue = (np.arange(body_count) * 0.618033988749895) % 1.0
    hsv = np.stack([hue, np.full(body_count, 0.22), np.full(body_count, 0.96)], axis=-1)
    return hsv_to_rgb(hsv) * 255.0
