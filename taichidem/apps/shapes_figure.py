"""Fig. 3 of the paper: random polygons with n = 4, 6, 8 edges and a disc, each drawn with
the clump of discs that stands in for it in the simulation.

    python -m taichidem.apps.shapes_figure [--out PATH] [--seed S] [--diameter D] [--element-size H]

Composes ``taichidem.sample`` calls only; matplotlib with the Agg backend (no display needed).
The PNG is written atomically (``taichidem.show.plots.save_figure``) after its path is checked;
failures are one line (``taichidem.apps.cli.app_main``).
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from taichidem.apps.cli import Parser, app_main, check_output

DEFAULT_OUT = os.path.join("assets", "fig3_shapes.png")


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def _parser() -> Parser:
    p = Parser(
        prog="python -m taichidem.apps.shapes_figure",
        description="Draw the paper's Fig. 3: random convex polygons (n = 4, 6, 8) and a disc, "
                    "each with its clump of overlapping discs (one disc per mesh element).")
    p.add_argument("--out", default=DEFAULT_OUT,
                   help=f"PNG file to write (default: {DEFAULT_OUT}); folders are created")
    p.add_argument("--seed", type=int, default=1,
                   help="seed of the numpy random generator that draws the polygons (default: 1)")
    p.add_argument("--diameter", type=_positive, default=0.015,
                   help="circumscribed circle diameter of every particle [m] (default: 0.015)")
    p.add_argument("--element-size", type=_positive, default=None,
                   help="target mesh element size h [m] (default: the paper's 0.003)")
    return p


def draw(out: str, *, seed: int = 1, diameter: float = 0.015,
         element_size: float | None = None) -> str:
    """Draw the figure to ``out`` (PNG, about 1000 x 300 px) and return the path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle, Polygon

    from taichidem.sample import DEFAULT_ELEMENT_SIZE, make_particle
    from taichidem.show.plots import save_figure

    h = DEFAULT_ELEMENT_SIZE if element_size is None else element_size
    radius = 0.5 * diameter
    rng = np.random.default_rng(seed)
    fig, axes = plt.subplots(1, 4, figsize=(10.0, 3.0), dpi=100)
    for ax, edges in zip(axes, (4, 6, 8, 0)):
        clump = make_particle(edges, radius, rng, h)
        # circle centre in the clump frame: the polygon was drawn about the origin
        centre = -clump.centroid
        mm = 1e3   # drawn in millimetres, so the scale bar reads in mm
        ax.add_patch(Circle(centre * mm, radius * mm, fill=False, ls=(0, (3, 3)), lw=0.8,
                            color="0.55"))
        discs = [Circle(o * mm, r * mm) for o, r in zip(clump.disc_offset, clump.disc_radius)]
        ax.add_collection(PatchCollection(discs, facecolor=(0.25, 0.5, 0.85, 0.35),
                                          edgecolor=(0.1, 0.25, 0.6), linewidth=0.6))
        if clump.polygon is not None:
            ax.add_patch(Polygon(clump.polygon * mm, closed=True, fill=False, lw=1.4,
                                 color="black"))
            title = f"n = {edges}: {clump.disc_count} discs"
        else:
            title = "disc"
        ax.set_title(title, fontsize=10)
        lim = radius * mm * 1.12
        ax.set_xlim(centre[0] * mm - lim, centre[0] * mm + lim)
        ax.set_ylim(centre[1] * mm - lim, centre[1] * mm + lim)
        ax.set_aspect("equal")
        ax.axis("off")
        if edges == 0:
            x0, y0 = centre[0] * mm + lim - 5.5, centre[1] * mm - lim + 0.6
            ax.plot([x0, x0 + 5.0], [y0, y0], color="black", lw=2)
            ax.text(x0 + 2.5, y0 + 0.5, "5 mm", ha="center", va="bottom", fontsize=8)
    fig.suptitle(f"Random polygons and their clumps (d = {diameter * 1e3:g} mm, "
                 f"h = {h * 1e3:g} mm, seed {seed}); dashed: circumscribed circle",
                 fontsize=9, y=0.04)
    fig.subplots_adjust(left=0.01, right=0.99, top=0.9, bottom=0.08, wspace=0.05)
    folder = os.path.dirname(os.path.abspath(out))
    os.makedirs(folder, exist_ok=True)
    try:
        save_figure(fig, out, dpi=100, metadata={"Software": None})
    finally:
        plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    """Parse the command line, draw the figure, return the exit status."""
    return app_main(_run, argv)


def _run(argv) -> int:
    args = _parser().parse_args(argv)
    check_output(args.out, folder=False, suffix=".png")
    # a ValueError (e.g. an element size larger than the particle) is one line, exit code 2
    draw(args.out, seed=args.seed, diameter=args.diameter, element_size=args.element_size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
