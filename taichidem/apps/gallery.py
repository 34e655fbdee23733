"""``python -m taichidem.apps.gallery``: the samples side by side after consolidation, with force
chains, in one PNG.

Composes library calls only: each sample (taichidem.protocol.preparation) is consolidated isotropically by the
biaxial protocol (taichidem.protocol, sigma_0 = 0.8 MPa), captured (taichidem.show.snapshot) and drawn
(taichidem.show); the panels share one view (the preset's box) and one force scale (the
largest chain force over all panels), so widths and colours compare across shapes.

The committed assets are re-made with:

    python -m taichidem.apps.gallery --preset quick --out assets/gallery.png --height 600
    python -m taichidem.apps.biaxial --preset quick --edges 6 --gif --frames 24 --fps 8 \\
        --out taichidem-out/asset-quick --quiet && \\
        cp taichidem-out/asset-quick/S-2/S-2.gif assets/biaxial_quick.gif
    python -m taichidem.apps.biaxial --preset paper --edges 6 --gif --frames 8 --fps 4 \\
        --out taichidem-out/asset-paper --quiet && \\
        cp taichidem-out/asset-paper/S-2/S-2.gif assets/biaxial_paper.gif

(the first two take about a minute each on 2 CPU cores, the paper one several minutes).
The PNG is written atomically after its path is checked up front; each consolidation runs under
the run guard (``taichidem.record.guard.run_guard``); failures are one line
(``taichidem.apps.cli.app_main``).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from taichidem import paper, show
from taichidem.apps.cli import Parser, add_runtime_flags, add_sample_flags, app_main, check_output, edge_count, ranged
from taichidem.engine import runtime
from taichidem.presets import PRESETS, sample_id
from taichidem.record.guard import run_guard
from taichidem.show import snapshot_of
from taichidem.show.capture import frame_view

DEFAULT_OUT = "./taichidem-out/gallery.png"


def consolidated_snapshots(edges_list, *, preset: str, seed: int, element_size: float = paper.ELEMENT_SIZE,
                           log=print) -> list:
    """Per edge count: (snapshot after consolidation, sample, consolidation result)."""
    from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
    from taichidem.protocol.preparation import make_sample
    from taichidem.sample.packing import SampleSpec
    out = []
    for edges in edges_list:
        t0 = time.perf_counter()
        sample = make_sample(SampleSpec(edges=edges, seed=seed, element_size=element_size,
                                        **PRESETS[preset]))
        run = BiaxialRun(sample, BiaxialSpec())
        try:
            result = run.consolidate(on_event=run_guard(run))
            label = "discs" if edges == 0 else f"n = {edges}"
            caption = (f"{sample_id(edges)} ({label}): consolidated at "
                       f"{run.spec.confining_stress / 1e6:g} MPa, porosity {result.porosity:.3f}")
            snapshot = snapshot_of(run.simulation, caption=caption)
        finally:
            run.destroy()
        out.append((snapshot, sample, result))
        log(f"{sample_id(edges):5} n={edges}: {sample.particle_count} particles, {sample.disc_count} discs, "
            f"{result.steps} consolidation steps, {snapshot.contact_count} chains, "
            f"{time.perf_counter() - t0:.1f} s")
    return out


def gallery_image(snapshots, *, view, height: int = 800, gap: int = 8) -> np.ndarray:
    """The snapshots drawn side by side (RGB uint8), one force scale for all, ``gap`` px apart."""
    forces = [s.contact_force.max() for s in snapshots if s.contact_force.size]
    scale = float(max(forces)) if forces and max(forces) > 0 else None
    panels = [show.render_frame(s, height=height, view=view, force_scale=scale) for s in snapshots]
    strip = np.full((height, gap, 3), 255, np.uint8)
    parts = []
    for k, p in enumerate(panels):
        parts += [p] if k == 0 else [strip, p]
    return np.concatenate(parts, axis=1)


def build_parser() -> Parser:
    p = Parser(
        prog="python -m taichidem.apps.gallery",
        description="Render the samples side by side after isotropic consolidation (0.8 MPa), with "
                    "force chains on one shared force scale, into one PNG.")
    p.add_argument("--edges", type=edge_count, nargs="+", default=[4, 6, 8, 0], metavar="N",
                   help="edge counts, 0 meaning discs (default 4 6 8 0 = S-1..S-4)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="quick",
                   help="box: quick (100 x 200 mm, about half a minute for four samples), tiny, or "
                        "paper (300 x 600 mm, minutes) (default quick)")
    add_sample_flags(p)
    p.add_argument("--height", type=ranged("--height", 100, 4000, low_open=False, kind=int), default=800,
                   help="image height [px] (default 800)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"PNG to write (default {DEFAULT_OUT})")
    add_runtime_flags(p)
    return p


def main(argv=None) -> int:
    return app_main(_run, argv)


def _run(argv) -> int:
    args = build_parser().parse_args(argv)
    check_output(args.out, folder=False, suffix=".png")
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    runtime.init(arch=args.arch, threads=args.threads)
    t0 = time.perf_counter()
    shots = consolidated_snapshots(args.edges, preset=args.preset, seed=args.seed,
                                   element_size=args.element_size)
    box = PRESETS[args.preset]
    image = gallery_image([s for s, _, _ in shots], height=args.height,
                          view=frame_view((0.0, box["width"], 0.0, box["height"]), 0.0))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    show.write_png(out, image)
    print(f"gallery: {out} ({image.shape[1]} x {image.shape[0]} px, {out.stat().st_size / 1e3:.0f} kB, "
          f"{time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
