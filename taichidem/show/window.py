"""The viewer's window: ``td.show(sim)`` live, and the loop ``python -m taichidem.apps.view`` plays
saved frames in.

Owns: ``show`` (a live ``Simulation`` in a ``ti.GUI`` window, stepped between frames),
``LiveSource`` / ``PlaybackSource`` (what the window advances: a simulation's steps, or the
frames of saved ParaView series), ``window_loop`` (keys and clicks, around
``taichidem.show.viewer.Viewer``) and ``display_problem`` (why no window can open here).
Keys: c the next colour mode, space pause, Right one frame on, Left one frame back (saved
frames), n the next saved series, s save the frame as PNG, Esc quit; a left click prints and shows what
is under it. Without a display ``show`` raises RuntimeError saying so (the apps: one line, exit
code 2).
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import sys
import time
from pathlib import Path

import numpy as np

from taichidem.scene.validate import check_range
from taichidem.show.gif import write_png
from taichidem.show.viewer import Frame, Viewer, frame_of, read_frame, recorded_series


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
def quiet_stderr():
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


def to_gui(image: np.ndarray) -> np.ndarray:
    """An RGB image (rows from the top) as ``ti.GUI.set_image`` wants it: img[x, y], y up."""
    return np.ascontiguousarray(image[::-1].transpose(1, 0, 2))


class LiveSource:
    """A simulation advanced ``steps_per_frame`` steps per frame, until ``steps`` more steps
    (None: until the window closes)."""

    def __init__(self, sim, *, steps_per_frame: int, steps: int | None):
        self.sim = sim
        self.steps_per_frame = steps_per_frame
        self.end = None if steps is None else sim.step_count + steps
        self.frame = frame_of(sim)

    @property
    def done(self) -> bool:
        return self.end is not None and self.sim.step_count >= self.end

    def advance(self) -> None:
        if self.done:
            return
        k = self.steps_per_frame if self.end is None else min(self.steps_per_frame, self.end - self.sim.step_count)
        self.sim.run(k)
        self.frame = frame_of(self.sim)

    def back(self) -> None:
        """A live run cannot go back."""

    def next_series(self) -> None:
        """A live run is one series."""


class PlaybackSource:
    """The frames of the ParaView series under a folder (``recorded_series``), one series at a
    time (``series``: its name, default the first), looping at the end."""

    def __init__(self, folder, series: str | None = None):
        self.all = recorded_series(folder)
        if series is not None and series not in self.all:
            raise ValueError(f"series={series!r}: this folder has {', '.join(self.all)}")
        self.names = list(self.all)
        self.series = series or self.names[0]
        self.index = 0
        self.done = False
        self.frame = self._read()

    def frame_at(self, series: str, index: int) -> Frame:
        """Frame ``index`` of ``series``, read from its files."""
        t, path = self.all[series][index]
        count = len(self.all[series])
        return read_frame(path, t, label=f"{series}: frame {index + 1}/{count}, t = {t:.4g} s")

    def _read(self) -> Frame:
        return self.frame_at(self.series, self.index)

    def advance(self) -> None:
        self.index = (self.index + 1) % len(self.all[self.series])
        self.frame = self._read()

    def back(self) -> None:
        self.index = (self.index - 1) % len(self.all[self.series])
        self.frame = self._read()

    def next_series(self) -> None:
        self.series = self.names[(self.names.index(self.series) + 1) % len(self.names)]
        self.index = 0
        self.frame = self._read()


def window_loop(source, viewer: Viewer, *, title: str, fps: float = 20.0, frames: int | None = None,
                out=".", log=print) -> int:
    """Show ``source``'s frames in a ``ti.GUI`` window until Esc, the window is closed, or
    ``frames`` frames were drawn. Returns the frames drawn. RuntimeError without a display."""
    import taichi as ti
    problem = display_problem()
    if problem:
        raise RuntimeError(f"{problem}: a window needs one (off-screen: td.render_frame, or a GIF)")
    image = viewer.window_image(source.frame)
    try:
        with quiet_stderr():
            gui = ti.GUI(title, res=(image.shape[1], image.shape[0]), background_color=0xFFFFFF)
    except RuntimeError as exc:
        raise RuntimeError(f"no display ({str(exc).split('.')[0].split(']')[-1].strip()})") from None
    log(f"window: {image.shape[1]} x {image.shape[0]} px, '{title}'")
    paused, drawn, saved = False, 0, 0
    status = ""
    try:
        while gui.running and (frames is None or drawn < frames):
            quit_now = False
            for e in gui.get_events(ti.GUI.PRESS):
                if e.key in (ti.GUI.ESCAPE, ti.GUI.EXIT):
                    quit_now = True
                elif e.key == ti.GUI.LMB:
                    x, y = e.pos   # fractions of the window, y up
                    info = viewer.inspect(source.frame, x * image.shape[1], (1.0 - y) * image.shape[0])
                    status = viewer.describe(info)
                    log(f"inspect: {status}")
                elif e.key == "c":
                    status = f"colour: {viewer.next_colour()}"
                elif e.key == ti.GUI.SPACE:
                    paused = not paused
                elif e.key == ti.GUI.RIGHT:
                    source.advance()
                elif e.key == ti.GUI.LEFT:
                    source.back()
                elif e.key == "n":
                    source.next_series()
                elif e.key == "s":
                    saved += 1
                    path = write_png(Path(out) / f"view-{os.getpid()}-{saved:03d}.png", viewer.image(source.frame))
                    status = f"saved {path}"
                    log(f"saved: {path}")
            if quit_now:
                break
            if not paused:
                source.advance()
            image = viewer.window_image(source.frame, status)
            gui.set_image(to_gui(image))
            gui.show()
            drawn += 1
            if paused or getattr(source, "done", False) or isinstance(source, PlaybackSource):
                time.sleep(1.0 / fps)
    finally:
        gui.close()
    return drawn


def show(sim, *, steps: int | None = None, steps_per_frame: int = 100, colour: str = "force",
         height: int = 700, frames: int | None = None, title: str | None = None) -> int:
    """Watch a ``Simulation`` live: a window that draws it every ``steps_per_frame`` steps
    (``steps`` more in all; None: until the window is closed), coloured by ``colour`` (force
    chains, velocity, spin, body, shape: key c cycles them), with click-to-inspect (the body's
    id, radius, velocity, spin and contacts under the pointer). Keys: space pause, Right one
    frame of steps, s PNG into the working folder, Esc quit. ``frames``: close after that many
    frames. Returns the frames drawn; RuntimeError without a display."""
    check_range("steps_per_frame", steps_per_frame, low=1, integer=True)
    if steps is not None:
        check_range("steps", steps, low=0, integer=True)
    viewer = Viewer(colour=colour, height=height)
    source = LiveSource(sim, steps_per_frame=steps_per_frame, steps=steps)
    return window_loop(source, viewer, title=title or f"taichidem (pid {os.getpid()})", frames=frames)
