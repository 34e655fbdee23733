"""The legend and text of a frame: colour bars, their ticks and titles, the caption, fonts.

Owns: ``draw_legend`` (the force colour bar, faded below the cut-off, and the value colour bar,
drawn in numpy, with their tick labels, titles, chain rule and the caption drawn through Pillow's
ImageDraw, as the rasteriser draws no glyphs), ``font`` (DejaVu Sans from matplotlib, so captions
can hold Greek letters and sub/superscripts), the force units of labels (``force_unit``,
``format_force``: N, kN or MN) and the tick values (``nice_ticks``, matplotlib's MaxNLocator).
"""
import functools
import importlib.util
import os

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from taichidem.show.colours import TEXT, chain_colour, value_colour
from taichidem.show.layout import LEGEND_BAND, FrameLayout

__all__ = ["draw_legend", "font", "force_unit", "format_force", "nice_ticks"]


@functools.lru_cache(maxsize=8)
def font(size: int):
    """A Pillow font of ``size`` px: DejaVu Sans, or Pillow's default where matplotlib's copy is
    missing."""
    # DejaVu Sans (shipped with matplotlib) has Greek letters and sub/superscripts for captions
    # such as "ε_a" and "σ₃"; Pillow's own default font is the fallback.
    spec = importlib.util.find_spec("matplotlib")
    if spec is not None and spec.origin:
        path = os.path.join(os.path.dirname(spec.origin), "mpl-data", "fonts", "ttf",
                            "DejaVuSans.ttf")
        if os.path.exists(path):
            return ImageFont.truetype(path, size)
    return ImageFont.load_default(size=size)


def force_unit(force: float) -> tuple[str, float]:
    """Unit name and size [N] for labelling forces up to ``force``."""
    for unit, factor in (("MN", 1e6), ("kN", 1e3)):
        if abs(force) >= factor:
            return unit, factor
    return "N", 1.0


def format_force(force: float) -> str:
    """A force [N] as a short label in N, kN or MN."""
    unit, factor = force_unit(force)
    return f"{force / factor:.3g} {unit}"


def nice_ticks(lo: float, hi: float, count: int = 5) -> np.ndarray:
    """Round tick values (steps of 1, 2, 2.5 or 5 x 10^k) from lo up to at most hi: the smallest
    step that covers [lo, hi] in ``count`` - 1 steps, as matplotlib's ``MaxNLocator`` picks it
    (``axes.autolimit_mode`` "data", whatever the user's rcParams), and a finer one where that
    step would leave fewer than two ticks inside [lo, hi]. [lo] when hi <= lo."""
    if not hi > lo:
        return np.array([lo])
    import matplotlib
    from matplotlib.ticker import MaxNLocator
    locator = MaxNLocator(nbins=max(1, count - 1), steps=[1, 2, 2.5, 5, 10])
    with matplotlib.rc_context({"axes.autolimit_mode": "data"}):
        values = locator.tick_values(lo, hi)
    slack = 1e-9 * (hi - lo)
    return values[(values >= lo - slack) & (values <= hi + slack)]


def draw_legend(image: np.ndarray, layout: FrameLayout, unit: float, *, force_scale: float,
                threshold: float, rule_text: str, caption: str, chains: bool,
                value_range, value_label: str) -> None:
    """Draw the colour bar(s) in numpy, their labels and the caption through Pillow, in place.

    image: the frame, RGB uint8 (height, width, 3); unit: frame height / 800. The force bar
    (``chains``) runs from 0 to ``force_scale`` [N], faded below ``threshold`` [N], with
    ``rule_text`` under it; the value bar (``value_range`` = (vmin, vmax), or None for none) is
    titled ``value_label``; ``caption`` goes above the plot, smaller where it would not fit.
    """

    top = int(layout.plot_top + 34 * unit)
    bottom = int(layout.height - 92 * unit)
    bar_width = max(8, round(16 * unit))
    band = round(LEGEND_BAND * unit)
    bars = (["force"] if chains else []) + (["value"] if value_range is not None else [])
    level = np.linspace(1.0, 0.0, bottom - top)  # the top of a bar is its largest value
    labels = []  # (x, y, text, anchor)
    for n, kind in enumerate(bars):
        x0 = layout.legend_left + n * band + round(6 * unit)
        tick_x = x0 + bar_width + round(4 * unit)
        if kind == "force":
            colour = chain_colour(level)
            # Forces below the cut-off are drawn nowhere: that part of the bar is faded.
            hidden = level * force_scale < threshold
            colour[hidden] = colour[hidden] * 0.25 + 255 * 0.75
            lo, hi = 0.0, force_scale
            name, factor = force_unit(force_scale)
            title = f"chain force\n[{name}]"
        else:
            colour = value_colour(level)
            lo, hi = value_range
            factor = 1.0
            title = value_label
        image[top:bottom, x0:x0 + bar_width] = np.round(colour[:, None, :]).astype(np.uint8)
        image[top:bottom, [x0, x0 + bar_width - 1]] = TEXT
        image[[top, bottom - 1], x0:x0 + bar_width] = TEXT
        span = hi - lo if hi > lo else 1.0
        for tick in nice_ticks(lo / factor, hi / factor):
            y = int(round(bottom - 1 - (tick * factor - lo) / span * (bottom - 1 - top)))
            image[y, x0 + bar_width:tick_x] = TEXT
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
    draw.text((layout.plot_left, round(10 * unit)), caption, fill=TEXT, font=font(size))
    for x, y, text, anchor in labels:
        if "\n" in text:
            draw.multiline_text((x, y), text, fill=TEXT, font=small, anchor=anchor,
                                spacing=round(3 * unit))
        else:
            draw.text((x, y), text, fill=TEXT, font=small, anchor=anchor)
    image[...] = np.asarray(pil)
