"""Frames captured from a running biaxial test: the GIF of one sample, views and captions.

Owns: ``frame_view`` (one fixed world rectangle for every frame of a run), ``frame_caption``,
and ``GifCapture``, which turns the test's events (``taichidem.protocol.biaxial.Event``) into
the frames of one GIF file. It reads the sim through snapshots only.
"""
from __future__ import annotations

import time
from pathlib import Path

from taichidem.show.gif import GifWriter
from taichidem.show.raster import render_frame
from taichidem.show.snapshot import snapshot_of

GIF_HEIGHT = 800                # frame height [px]
GIF_CONSOLIDATION_FRAMES = 4    # as generated, two during consolidation, consolidated (eps_a = 0)
GIF_FORCE_FACTOR = 3.0          # force scale = this x the largest chain force when consolidated
#: Bytes per 800-px GIF frame, for the size estimate: 141 kB measured on the paper preset's
#: hexagons (assets/biaxial_paper.gif: 1.70 MB, 12 frames), 63 kB on the quick preset's
#: (assets/biaxial_quick.gif: 1.75 MB, 28 frames); rounded up to the larger.
GIF_FRAME_BYTES = 150_000
#: Largest estimated GIF per sample without --large-gif: 50 MB, where GitHub starts warning
#: about a file and most image viewers and browsers slow to a crawl.
GIF_SIZE_CAP = 50_000_000


def frame_view(box, max_strain: float, pad: float = 0.02) -> tuple:
    """Fixed world rectangle (x0, x1, y0, y1) [m] for every frame of a run in the box
    (x_left, x_right, y_bottom, y_top) [m] at its start: the box padded by ``pad`` x its larger
    side, and sideways by a further 0.9 x max_strain x width, room for the lateral walls moving
    out as the sample dilates (a quick-preset hexagon sample widened 19 % at eps_a = 15 %)."""
    x0, x1, y0, y1 = (float(v) for v in box)
    p = pad * max(x1 - x0, y1 - y0)
    side = p + 0.9 * float(max_strain) * (x1 - x0)
    return (x0 - side, x1 + side, y0 - p, y1 + p)


def frame_caption(sid: str, edges: int, *, eps_a=None, q=None, note: str = "") -> str:
    """Caption of a frame: sample id and shape, then axial strain and deviator stress."""
    text = f"{sid} ({'discs' if edges == 0 else f'n = {edges}'})"
    if eps_a is not None:
        text += f"   \u03b5a = {100 * eps_a:.2f} %   q = {q / 1e6:.3f} MPa"
    return text + (f"   {note}" if note else "")


class GifCapture:
    """One sample's GIF: GIF_CONSOLIDATION_FRAMES frames of consolidation, then ``frames``
    frames of shearing, so a finished run's file has exactly GIF_CONSOLIDATION_FRAMES + frames.

    Feed it the run's events (``on_event(event, sim)``) after ``start(sim)``.
    Consolidation: the state as generated (``start``), two states during consolidation and the
    consolidated state (the eps_a = 0 history row). The checks seen are thinned to at most 16
    snapshots (keep every stride-th, double the stride when full), so memory stays bounded and the
    two picked lie at about 1/3 and 2/3 of the checks; a consolidation of one or two checks
    repeats the consolidated frame. Shearing: frame k = 1..frames is the first history row with
    eps_a >= k / frames x max_strain (1e-9 tolerance); a run stopped early holds its last frame.
    Force scale: GIF_FORCE_FACTOR x the largest chain force of the consolidated state, fixed
    for the whole file, so widths and colours compare between frames (chains above it draw at
    the widest and darkest). View and height are fixed too.
    """

    def __init__(self, path, *, sid: str, edges: int, box, max_strain: float, frames: int,
                 fps: float, confining_stress: float):
        self.path = Path(path)
        self.sid, self.edges = sid, edges
        self.view = frame_view(box, max_strain)
        self.targets = [max_strain * k / frames for k in range(1, frames + 1)]
        self.frames, self.fps = int(frames), float(fps)
        self.confining_stress = confining_stress
        self.force_scale = None
        self.shear_frames = 0
        self.frame_count = 0
        self.render_time = 0.0
        self._initial = None
        self._kept, self._stride, self._checks = [], 1, 0
        self._writer = None
        self._last = None

    def _append(self, snapshot):
        t0 = time.perf_counter()
        image = render_frame(snapshot, height=GIF_HEIGHT, view=self.view, force_scale=self.force_scale)
        self._writer.append(image)
        self._last = image
        self.frame_count += 1
        self.render_time += time.perf_counter() - t0

    def start(self, sim) -> None:
        """The sample as generated, before the servo starts."""
        self._initial = snapshot_of(sim, caption=frame_caption(self.sid, self.edges,
                                                                   note="as generated"))

    def on_event(self, event, sim) -> None:
        """Take what ``event`` calls for: a consolidation check is kept for the middle frames,
        the eps_a = 0 row starts the file, later rows give the shear frames."""
        if event.kind == "check":
            self._checks += 1
            if (self._checks - 1) % self._stride == 0:
                note = (f"consolidating to {self.confining_stress / 1e6:g} MPa: step {event.step}, "
                        f"stress error {100 * float(abs(event.stress_error).max()):.1f} %")
                self._kept.append(snapshot_of(sim, caption=frame_caption(self.sid, self.edges,
                                                                             note=note)))
                if len(self._kept) > 16:
                    self._kept, self._stride = self._kept[::2], 2 * self._stride
            return
        if event.kind != "row":
            return
        eps, q = float(event.row["eps_a"]), float(event.row["q"])
        if self._writer is None:  # the eps_a = 0 row: consolidated
            final = snapshot_of(sim, caption=frame_caption(self.sid, self.edges, eps_a=eps, q=q,
                                                               note="consolidated"))
            force = final.contact_force
            self.force_scale = GIF_FORCE_FACTOR * float(force.max()) if force.size and force.max() > 0 else None
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = GifWriter(self.path, fps=self.fps)
            # The last check is the consolidated state itself: pick the middle frames before it.
            during = self._kept[:-1]
            picks = [during[int(round(f * (len(during) - 1)))] for f in (1 / 3, 2 / 3)] if during else []
            sequence = [self._initial or final] + picks
            sequence += [final] * (GIF_CONSOLIDATION_FRAMES - len(sequence))
            for snapshot in sequence:
                self._append(snapshot)
            self._kept = []
            return
        if self.shear_frames < self.frames and eps >= self.targets[self.shear_frames] - 1e-9:
            self._append(snapshot_of(sim, caption=frame_caption(self.sid, self.edges, eps_a=eps, q=q)))
            self.shear_frames += 1
            while self.shear_frames < self.frames and eps >= self.targets[self.shear_frames] - 1e-9:
                self.shear_frames += 1  # a row past several targets: one frame (rows are finer)

    def close(self, *, finished: bool) -> Path | None:
        """Write the file; a finished run whose last row fell short of a target holds its last
        frame so the count stays exact. Returns the path, or None when no frame was made."""
        if self._writer is None:
            return None
        if finished:
            while self.frame_count < GIF_CONSOLIDATION_FRAMES + self.frames and self._last is not None:
                self._writer.append(self._last)
                self.frame_count += 1
        self._writer.close()
        self._writer = None
        return self.path
