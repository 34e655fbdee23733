"""``python -m taichidem.apps.view RUN_FOLDER``: the frames a run saved, in a window or as PNGs.

Plays every ParaView series (``*.pvd``, searched under the folder: the biaxial app writes them
with ``--vtk``, a script with ``td.VtkSeries``) in a ``ti.GUI`` window: keys c (colour mode:
force chains, speed, spin, body, shape), space (pause), Right / Left (one frame on / back), n
(the next series), s (PNG), Esc (quit); a left click prints and shows the body under it (id,
radius, velocity, spin, contacts). ``--png DIR`` writes the frames of the series as PNGs
without a window instead. Owns only the flags: the viewer is ``taichidem.show.viewer``, the
window ``taichidem.show.window``. Without a display: one line saying so, exit code 2; a folder
with no series, or a damaged frame: one line naming it, exit code 2.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from taichidem.apps.cli import Parser, app_main, check_output, ranged
from taichidem.engine import runtime
from taichidem.show.gif import write_png
from taichidem.show.viewer import COLOUR_MODES, Viewer
from taichidem.show.window import PlaybackSource, display_problem, window_loop


def build_parser() -> Parser:
    p = Parser(prog="python -m taichidem.apps.view", description=__doc__.split("\n\n")[0])
    p.add_argument("folder", help="a run folder (or any folder holding .pvd series)")
    p.add_argument("--series", default=None, help="the series to start with (its path under the folder, "
                   "without .pvd; default the first)")
    p.add_argument("--colour", choices=COLOUR_MODES, default="force", help="colour mode (default force)")
    p.add_argument("--height", type=ranged("--height", 200, 4000, kind=int), default=700,
                   help="frame height [px] (default 700)")
    p.add_argument("--fps", type=ranged("--fps", 0, 120), default=10.0, help="frames per second (default 10)")
    p.add_argument("--frames", type=ranged("--frames", 0, 10**9, kind=int), default=None,
                   help="close the window after this many frames (default: at Esc)")
    p.add_argument("--png", default=None, metavar="DIR",
                   help="write the series' frames as PNGs into DIR, with no window")
    return p


def _run(argv) -> int:
    args = build_parser().parse_args(argv)
    if args.png is not None:
        check_output(args.png, folder=True, flag="--png")
    source = PlaybackSource(args.folder, args.series)
    viewer = Viewer(colour=args.colour, height=args.height)
    count = sum(len(v) for v in source.all.values())
    print(f"series: {len(source.all)} ({', '.join(source.names)}), {count} frames", flush=True)
    if args.png is not None:
        out = Path(args.png)
        out.mkdir(parents=True, exist_ok=True)
        for name in source.names:
            for k in range(len(source.all[name])):
                frame = source.frame_at(name, k)
                write_png(out / f"{name.replace('/', '_')}_{k:04d}.png", viewer.image(frame))
        print(f"wrote {count} PNGs to {out}", flush=True)
        return 0
    problem = display_problem()
    if problem:
        print(f"error: {problem}: the viewer needs a window; use --png DIR to write the frames instead",
              file=sys.stderr)
        return 2
    runtime.init()
    window_loop(source, viewer, title=f"taichidem view {Path(args.folder).name} (pid {os.getpid()})",
                fps=args.fps, frames=args.frames, log=lambda line: print(line, flush=True))
    return 0


def main(argv=None) -> int:
    return app_main(_run, argv)


if __name__ == "__main__":
    sys.exit(main())
