"""``python -m taichidem.apps.interactive``: the biaxial test live in a window, with force chains.

Also started as ``python -m taichidem.apps.biaxial --interactive``. Keys:

    4 6 8 0     the paper's samples: squares, hexagons, octagons, discs (S-1, S-2, S-3, S-4)
    3 5 7 9     other polygon edge counts
    space       pause / resume          r   restart the test with the same sample
    s           save the frame as PNG   g   start / stop recording a GIF
    Esc         quit (closing the window too)

A key that changes the edge count rebuilds the sample and the world: the old world gives its
field slot back to the engine's pool (``destroy()``), a sample is generated for the new edge
count and seed (kept in a per-process cache, so coming back to an edge count skips the
generation), and the test restarts with consolidation. Every rebuild also prints a line
``sample: S-2 n=6 ...`` to stdout. The new world takes a pooled slot whose kernels are already
compiled, so a switch back to an edge count already shown takes milliseconds; the first world of
a kind (the first polygon sample, the first disc sample) compiles its kernels once
(docs/performance.md has the measured times and memory).

Box: the quick preset (100 x 200 mm, about 90-160 particles) unless ``--preset`` is given; the
paper's box (300 x 600 mm, 850-1500 particles, several minutes per test) is too slow to watch
live, tiny (60 x 120 mm) is faster still. Frames: ``taichidem.show.render_frame`` (800 px high
by default) in a fixed view, with a force scale that only grows during a test (the largest chain
force seen so far, reset at every restart), so chains do not flicker; below the frame a line
lists the keys and one shows sample, phase, axial strain and q. PNGs and GIFs go to ``--out``.

Owns: ``run_window``, the thin ``ti.GUI`` loop around ``taichidem.show.live.Controller`` (the
window-free logic: sample cache, world lifetime, the test advanced one chunk at a time under
the run guard, frames, recording). With no display it prints one line saying so (suggesting ``--gif``) and exits
with code 2; ``--out`` is checked before that. Esc ends it with code 0, Ctrl-C or SIGTERM with
130 (a GIF being recorded is finished first); failures are one line
(``taichidem.apps.cli.app_main``).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import taichi as ti

from taichidem.apps.cli import Parser, add_runtime_flags, add_sample_flags, app_main, check_output, edge_count, ranged
from taichidem.engine import runtime
from taichidem.presets import PRESETS
from taichidem.show.live import DEFAULT_OUT, DEFAULT_PRESET, Controller
from taichidem.show.window import display_problem, quiet_stderr, to_gui

NO_DISPLAY_HINT = "use --gif (python -m taichidem.apps.biaxial --gif) to write the animation off-screen"


def run_window(settings, *, preset_given: bool = True) -> int:
    """Open the window and run the live test until Esc. ``settings``: parsed flags (preset,
    edges (a list: its first value), seed, max_strain, strain_rate, element_size, out, arch,
    threads, height). Returns the exit code (2 with no display, 130 after Ctrl-C or SIGTERM)."""
    check_output(settings.out, folder=True)
    problem = display_problem()
    if problem:
        print(f"error: {problem}: the interactive app needs a window; {NO_DISPLAY_HINT}", file=sys.stderr)
        return 2
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    runtime.init(arch=settings.arch, threads=settings.threads)

    preset = settings.preset if preset_given else DEFAULT_PRESET
    edges = settings.edges[0] if isinstance(settings.edges, (list, tuple)) else settings.edges
    out = settings.out
    controller = Controller(preset, settings.seed, edges, max_strain=settings.max_strain,
                            strain_rate=settings.strain_rate, element_size=settings.element_size,
                            height=getattr(settings, "height", 800), out=out,
                            fps=getattr(settings, "fps", 12.0),
                            log=lambda line: print(line, flush=True))
    image = controller.window_image()
    title = f"taichidem biaxial live (pid {os.getpid()})"
    try:
        with quiet_stderr():
            gui = ti.GUI(title, res=(image.shape[1], image.shape[0]), background_color=0xFFFFFF)
    except RuntimeError as exc:
        controller.destroy()
        print(f"error: no display ({str(exc).split('.')[0].split(']')[-1].strip()}): {NO_DISPLAY_HINT}",
              file=sys.stderr)
        return 2
    print(f"window: {image.shape[1]} x {image.shape[0]} px, '{title}'", flush=True)
    code = 0
    try:
        while gui.running:
            quit_now = False
            for event in gui.get_events(ti.GUI.PRESS):
                if controller.handle_key(event.key) == "quit":
                    quit_now = True
                    break
            if quit_now:
                break
            idle = controller.paused or controller.done
            image = controller.tick()
            gui.set_image(to_gui(image))
            gui.show()
            if idle:
                time.sleep(0.03)
    except KeyboardInterrupt:
        code = 130
    finally:
        controller.destroy()
        gui.close()
    return code


def build_parser() -> Parser:
    p = Parser(
        prog="python -m taichidem.apps.interactive",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="The biaxial test live in a window, with force chains (needs a display; "
                    "without one, use python -m taichidem.apps.biaxial --gif).\n\n"
                    "keys: 4 6 8 0 switch to squares, hexagons, octagons, discs; 3 5 7 9 other edge "
                    "counts;\n      m the discs whose rolling friction matches the n-gons shown "
                    "(docs/rolling.md);\n      space pause; r restart; s save a PNG; g start/stop a GIF; Esc quit")
    p.add_argument("--edges", type=edge_count, default=4, metavar="N",
                   help="edge count to start with, 0 meaning discs (default 4)")
    p.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET,
                   help=f"box: quick (100 x 200 mm), tiny (60 x 120 mm) or paper (300 x 600 mm, slow "
                        f"live) (default {DEFAULT_PRESET})")
    add_sample_flags(p)
    p.add_argument("--max-strain", type=ranged("--max-strain", 0.0, 0.5), default=0.15,
                   help="final axial strain (default 0.15)")
    p.add_argument("--strain-rate", type=ranged("--strain-rate", 0.0, 100.0), default=None,
                   help="axial strain rate [1/s] (default 0.5)")
    p.add_argument("--height", type=ranged("--height", 100, 4000, low_open=False, kind=int), default=800,
                   help="frame height [px] (default 800)")
    p.add_argument("--fps", type=ranged("--fps", 0.0, 100.0), default=12.0,
                   help="frames per second of recorded GIFs (default 12)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"folder for PNGs and GIFs (default {DEFAULT_OUT})")
    add_runtime_flags(p)
    return p


def main(argv=None) -> int:
    return app_main(lambda a: run_window(build_parser().parse_args(a)), argv)


if __name__ == "__main__":
    sys.exit(main())
