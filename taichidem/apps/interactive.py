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

Owns: ``Controller``, the window-free logic (sample cache, world lifetime, the test advanced one
chunk at a time under the run guard, frames, recording), and ``run_window``, the thin ``ti.GUI``
loop around it. With no display it prints one line saying so (suggesting ``--gif``) and exits
with code 2; ``--out`` is checked before that. Esc ends it with code 0, Ctrl-C or SIGTERM with
130 (a GIF being recorded is finished first); failures are one line
(``taichidem.apps.cli.app_main``).
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import ctypes.util
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from taichidem import paper
from taichidem.apps.cli import (
    PRESETS,
    Parser,
    add_runtime_flags,
    add_sample_flags,
    app_main,
    check_output,
    edge_count,
    ranged,
    run_guard,
    sample_id,
)
from taichidem.show.capture import frame_caption, frame_view

DEFAULT_PRESET = "quick"
DEFAULT_OUT = "./taichidem-out/interactive"
EDGE_KEYS = {"3": 3, "4": 4, "5": 5, "6": 6, "7": 7, "8": 8, "9": 9, "0": 0}
KEYS_LINE = "keys: 4 6 8 0=discs, 3 5 7 9: edges | space pause | r restart | s PNG | g GIF | Esc quit"
NO_DISPLAY_HINT = "use --gif (python -m taichidem.apps.biaxial --gif) to write the animation off-screen"


class Controller:
    """The live biaxial test without a window.

    preset, seed, edges: which sample (``taichidem.apps.biaxial.PRESETS`` box, the paper's
    particle sizes). max_strain, strain_rate (default the protocol's), element_size: as in the
    batch app; history rows every min(0.1 %, max_strain / 5) of axial strain as there.
    height: frame height [px]. out: folder for ``save_png`` and GIF recordings.
    sample_options: extra ``SampleSpec`` fields (e.g. a shorter settle for tests).
    sample_cache: dict shared between controllers, keyed by the full ``SampleSpec``; default a
    dict of this controller. log: called with each status line (``sample: ...``, saved files).

    ``advance()`` runs one chunk of ``taichidem.protocol.biaxial.BiaxialRun`` (one
    consolidation check of ``check_interval`` steps, or one history-row interval of shearing),
    the machine the batch app drives too.
    """

    def __init__(self, preset: str = DEFAULT_PRESET, seed: int = 1, edges: int = 4, *,
                 max_strain: float = 0.15, strain_rate: float | None = None,
                 element_size: float = paper.ELEMENT_SIZE, height: int = 800, out=DEFAULT_OUT,
                 sample_options: dict | None = None, sample_cache: dict | None = None,
                 fps: float = 12.0, log=None):
        from taichidem.protocol.biaxial import BiaxialSpec
        if preset not in PRESETS:
            raise ValueError(f"preset={preset!r} is not one of {', '.join(sorted(PRESETS))}")
        self.preset, self.seed, self.element_size = preset, int(seed), float(element_size)
        self.height, self.fps = int(height), float(fps)
        self.out = Path(out)
        self.sample_options = dict(sample_options or {})
        self.samples = {} if sample_cache is None else sample_cache
        self.log = log or (lambda line: None)
        self.spec = BiaxialSpec(max_strain=max_strain, record_strain=min(0.001, max_strain / 5),
                                **({"strain_rate": strain_rate} if strain_rate else {}))
        box = PRESETS[preset]
        self.view = frame_view((0.0, box["width"], 0.0, box["height"]), max_strain)
        self.run = None
        self.edges = None
        self.build_count = 0
        self.paused = False
        self.recording = None       # (GifWriter, path) while recording
        self._saved = 0
        self.set_edges(edges)

    # -- the sample and its world ---------------------------------------------
    def sample_spec(self, edges: int):
        from taichidem.sample.packing import SampleSpec
        return SampleSpec(edges=int(edges), seed=self.seed, element_size=self.element_size,
                          **PRESETS[self.preset], **self.sample_options)

    def sample_for(self, edges: int):
        """The generated sample (numpy only) for ``edges`` and this seed, from the cache."""
        from taichidem.protocol.preparation import make_sample
        spec = self.sample_spec(edges)
        if spec not in self.samples:
            self.samples[spec] = make_sample(spec)
        return self.samples[spec]

    def set_edges(self, edges: int) -> None:
        """Switch to ``edges`` (0 = discs, or >= 3): free the old world, build a new one from the
        sample for that edge count and seed, and restart the test."""
        if edges != 0 and (not isinstance(edges, (int, np.integer)) or edges < 3):
            raise ValueError(f"edges={edges!r} must be 0 (discs) or an integer >= 3")
        self.edges = int(edges)
        self.restart()

    def restart(self) -> None:
        """Start the test again from the generated sample (a new world: the old one is freed)."""
        from taichidem.protocol.biaxial import BiaxialRun
        self._free()
        sample = self.sample_for(self.edges)
        self.run = BiaxialRun(sample, self.spec)
        self._guard = run_guard(self.run)
        self.build_count += 1
        self.chunks = 0
        self.force_scale = 0.0
        self.stress_error = math.nan
        self._frame = None
        self.log(f"sample: {self.sample_id} n={self.edges} ({sample.particle_count} particles, "
                 f"{sample.disc_count} discs, seed {self.seed}, {self.preset} preset)")

    def _free(self) -> None:
        if self.run is not None:
            self.run.destroy()  # the world's and the stepper's field trees
            self.run = None

    @property
    def world(self):
        return self.run.world

    @property
    def stepper(self):
        return self.run.stepper

    @property
    def sample_id(self) -> str:
        return sample_id(self.edges)

    @property
    def eps_a(self) -> float:
        return float(self.run.rows[-1]["eps_a"]) if self.run.rows else 0.0

    @property
    def q(self) -> float:
        return float(self.run.rows[-1]["q"]) if self.run.rows else math.nan

    @property
    def done(self) -> bool:
        return self.phase == "done"

    # -- the protocol, one chunk at a time ----------------------------------------------------
    def advance(self) -> str:
        """Run one chunk of the test (``BiaxialRun.advance``: one consolidation check or one
        history-row interval); returns the phase after it ("consolidate", "shear" or "done")."""
        for event in self.run.advance():
            if event.kind == "check":
                self.stress_error = float(abs(event.stress_error).max())
        self._guard()
        self.chunks += 1
        self._frame = None
        return self.phase

    @property
    def phase(self) -> str:
        return self.run.phase

    # -- frames -----------------------------------------------------------------
    def caption(self) -> str:
        if self.phase == "consolidate":
            steps = self.run.consolidation_steps
            note = ("as generated" if steps == 0 else
                    f"consolidating to {self.spec.confining_stress / 1e6:g} MPa: step {steps}, "
                    f"stress error {100 * self.stress_error:.1f} %")
            return frame_caption(self.sample_id, self.edges, note=note)
        return frame_caption(self.sample_id, self.edges, eps_a=self.eps_a, q=self.q,
                             note="done" if self.done else "")

    def frame(self) -> np.ndarray:
        """The current state drawn by ``show.render_frame`` (RGB, uint8, height x width x 3),
        in the fixed view; cached until the state changes. The force scale is the largest chain
        force seen since the (re)start, so it never shrinks during a test."""
        if self._frame is None:
            from taichidem import show
            from taichidem.show import snapshot_of
            snapshot = snapshot_of(self.stepper, caption=self.caption())
            if snapshot.contact_force.size:
                self.force_scale = max(self.force_scale, float(snapshot.contact_force.max()))
            self._frame = show.render_frame(snapshot, height=self.height, view=self.view,
                                              force_scale=self.force_scale or None)
        return self._frame

    def status_line(self) -> str:
        phase = {"consolidate": "consolidating", "shear": "shearing", "done": "done"}[self.phase]
        text = f"{self.sample_id} n={self.edges}  {phase}  eps_a = {100 * self.eps_a:.2f} %"
        if not math.isnan(self.q):
            text += f"  q = {self.q / 1e6:.3f} MPa"
        if self.paused:
            text += "  [paused]"
        if self.recording:
            text += f"  [REC {self.recording[0].frame_count}]"
        return text

    def window_image(self) -> np.ndarray:
        """The frame with a band below it: the status line and the key line."""
        from PIL import Image, ImageDraw

        from taichidem import show
        frame = self.frame()
        unit = frame.shape[0] / 800.0
        band = round(44 * unit)
        image = np.full((frame.shape[0] + band, frame.shape[1], 3), 255, np.uint8)
        image[:frame.shape[0]] = frame
        pil = Image.fromarray(image)
        draw = ImageDraw.Draw(pil)
        size = max(9, round(13 * unit))
        # the key line gets a smaller font rather than running off a narrow frame
        while size > 8 and draw.textlength(KEYS_LINE, font=show.font(size)) > frame.shape[1] - 8:
            size -= 1
        font = show.font(size)
        draw.text((round(8 * unit), frame.shape[0] + round(3 * unit)), self.status_line(),
                  fill=(20, 20, 24), font=font)
        draw.text((round(8 * unit), frame.shape[0] + round(22 * unit)), KEYS_LINE,
                  fill=(90, 90, 100), font=font)
        return np.asarray(pil)

    # -- files ----------------------------------------------------------------
    def save_png(self, path=None) -> Path:
        from taichidem import show
        self._saved += 1
        path = Path(path) if path else self.out / (
            f"live-{self.sample_id}-{self._saved:03d}-eps{100 * self.eps_a:05.2f}.png")
        path.parent.mkdir(parents=True, exist_ok=True)
        show.write_png(path, self.frame())
        self.log(f"png: {path}")
        return path

    def toggle_recording(self, path=None) -> Path:
        """Start recording a GIF (every new frame is appended) or stop and write it."""
        from taichidem import show
        if self.recording:
            writer, path = self.recording
            writer.close()
            self.recording = None
            self.log(f"gif: {path} ({writer.frame_count} frames)")
            return path
        self._saved += 1
        path = Path(path) if path else self.out / f"live-{self._saved:03d}.gif"
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = show.GifWriter(path, fps=self.fps)
        self.recording = (writer, path)
        writer.append(self.frame())
        self.log(f"recording: {path}")
        return path

    def tick(self) -> np.ndarray:
        """One turn of the live loop: advance unless paused or done, record the new frame when
        recording, and return the window image."""
        if not self.paused and not self.done:
            self.advance()
            if self.recording:
                try:
                    self.recording[0].append(self.frame())
                except ValueError:  # a frame of another size cannot join the file: stop there
                    self.toggle_recording()
        return self.window_image()

    def handle_key(self, key: str):
        """Apply one key (as ``ti.GUI`` names it); returns "quit" for Esc / window close."""
        from taichi.ui.gui import GUI
        if key in (GUI.ESCAPE, GUI.EXIT):
            return "quit"
        if key in EDGE_KEYS:
            self.set_edges(EDGE_KEYS[key])
        elif key == GUI.SPACE:
            self.paused = not self.paused
        elif key in ("r", "R"):
            self.restart()
        elif key in ("s", "S"):
            self.save_png()
        elif key in ("g", "G"):
            self.toggle_recording()
        return None

    def destroy(self) -> None:
        """Close a recording and free the world."""
        if self.recording:
            self.toggle_recording()
        self._free()


# ---------------------------------------------------------------------------------------------
# The window
# ---------------------------------------------------------------------------------------------
def display_problem() -> str | None:
    """Why no window can open here (no $DISPLAY, or its X server refuses), or None."""
    name = os.environ.get("DISPLAY", "")
    if not name:
        return "no display ($DISPLAY is not set)"
    path = ctypes.util.find_library("X11")
    if path is None:
        return None  # let ti.GUI try
    try:
        x11 = ctypes.CDLL(path)
        x11.XOpenDisplay.restype = ctypes.c_void_p
        x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
        x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
        handle = x11.XOpenDisplay(name.encode())
    except OSError:
        return None
    if not handle:
        return f"no display (cannot open X display {name!r})"
    x11.XCloseDisplay(handle)
    return None


@contextlib.contextmanager
def _quiet_stderr():
    """Silence file descriptor 2 (Taichi's C++ logger writes there, around Python)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as sink:
            os.dup2(sink.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _to_gui(image: np.ndarray) -> np.ndarray:
    # ti.GUI wants img[x, y] with y from the bottom
    return np.ascontiguousarray(image[::-1].transpose(1, 0, 2))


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
    from taichidem.engine import runtime
    runtime.init(arch=settings.arch, threads=settings.threads)
    import taichi as ti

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
        with _quiet_stderr():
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
            gui.set_image(_to_gui(image))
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
                    "counts;\n      space pause; r restart; s save a PNG; g start/stop a GIF; Esc quit")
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
