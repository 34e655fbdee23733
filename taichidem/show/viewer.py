"""A viewer for any scene: a live simulation or the frames a run saved, without a window.

Owns: ``Frame`` (one instant: a ``Snapshot`` with per-body velocity, spin, contact count and
force, and the time), ``frame_of`` (a live ``Simulation`` now), ``recorded_series`` /
``read_frame`` (the ParaView series a run saved: every ``*.pvd`` under a folder, each frame read
back from its ``.vtu`` files, ``taichidem.record.vtk``), and ``Viewer``: the image of a frame in
a colour mode (``COLOUR_MODES``: contact force chains, speed, spin, body, shape), the body under
a pixel (click-to-inspect: id, edges, radius, position, velocity, spin, contacts and their
force), the status lines under the image and the keys it answers to (``KEYS_LINE``). The window
loops around it are ``taichidem.show.window`` (``td.show``) and ``python -m taichidem.apps.view``.
"""
from __future__ import annotations

import math
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from taichidem.record.vtk import _meshio, frame_paths
from taichidem.sample.polygons import polygon_centroid
from taichidem.show.layout import frame_layout, frame_layout_of
from taichidem.show.legend import font
from taichidem.show.raster import render_frame
from taichidem.show.snapshot import Snapshot, snapshot_of

COLOUR_MODES = ("force", "velocity", "spin", "body", "shape")
MODE_LABELS = {"velocity": "speed [m/s]", "spin": "spin [rad/s]", "shape": "polygon edges (0: disc)"}
KEYS_LINE = "keys: c colour | space pause | Right/Left frame | n series | s PNG | click: inspect | Esc quit"
STATUS_BAND = 56   # px under the frame at 800 px height: the keys and the status line


@dataclass(frozen=True)
class Frame:
    """One instant of a scene: ``snapshot`` (what is drawn), per body ``velocity`` (B, 2)
    [m/s], ``spin`` (B,) [rad/s], ``contacts`` (B,) (disc-disc and segment contacts),
    ``contact_force`` (B,) [N] (the summed elastic normal forces of its contacts), and
    ``time`` [s]; ``label`` names where it came from (a series and its frame)."""
    snapshot: Snapshot
    velocity: np.ndarray
    spin: np.ndarray
    contacts: np.ndarray
    contact_force: np.ndarray
    time: float
    label: str = ""


def _per_body(count: int, pairs: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.zeros(count, np.int64)
    f = np.zeros(count, np.float64)
    for col in range(pairs.shape[1] if pairs.ndim == 2 else 0):
        np.add.at(n, pairs[:, col], 1)
        np.add.at(f, pairs[:, col], force)
    return n, f


def frame_of(sim, label: str = "") -> Frame:
    """The state of ``sim`` (a ``Simulation``) now, with its force chains."""
    snap = snapshot_of(sim)
    bodies = sim.bodies()
    count = bodies.body_count
    n, f = _per_body(count, snap.contact_body, snap.contact_force)
    if snap.segment_contact_body is not None and len(snap.segment_contact_body):
        m, g = _per_body(count, np.asarray(snap.segment_contact_body)[:, None], snap.segment_contact_force)
        n, f = n + m, f + g
    return Frame(snap, bodies.velocity.copy(), bodies.spin.copy(), n, f, float(sim.time),
                 label or f"t = {sim.time:.4g} s, step {sim.step_count}")


# ---- saved frames ---------------------------------------------------------------------------
def recorded_series(folder) -> dict[str, list[tuple[float, Path]]]:
    """Every ParaView series under ``folder`` (``NAME.pvd`` files, searched recursively), as
    {series name relative to the folder: [(time [s], discs .vtu file), ...]} in time order. A
    folder with none, or a ``.pvd`` that cannot be read, is a ValueError naming it."""
    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"{root}: not a folder (give a run folder, or any folder holding .pvd series)")
    out = {}
    for pvd in sorted(root.rglob("*.pvd")):
        try:   # part 0 of each timestep is its discs file (taichidem.record.vtk.VtkSeries)
            rows = [(float(d.get("timestep", "nan")), pvd.parent / d.get("file", ""))
                    for d in ET.parse(pvd).getroot().iter("DataSet") if d.get("part", "0") == "0"]
        except (ET.ParseError, OSError, ValueError) as exc:
            raise ValueError(f"{pvd}: not a readable ParaView series ({exc})") from None
        if rows:
            out[str(pvd.relative_to(root).with_suffix(""))] = sorted(rows, key=lambda r: r[0])
    if not out:
        raise ValueError(f"{root}: no ParaView series (.pvd) in it; the biaxial app writes them with "
                         "--vtk, a script with td.VtkSeries")
    return out


def read_frame(path, time: float = math.nan, label: str = "") -> Frame:
    """A frame saved by ``taichidem.record.vtk`` (its discs file ``path``, with the walls,
    clumps and segments files beside it), read with meshio. A file that is missing or not such a frame is a
    ValueError naming it."""
    meshio = _meshio()
    path = Path(path)
    try:
        discs = _read_vtu(meshio, path)
        pd = discs.point_data
        xy = np.asarray(discs.points, np.float64)[:, :2]
        radius = np.asarray(pd["radius"], np.float64)
        body = np.asarray(pd["body"], np.int64)
        disc_velocity = np.asarray(pd["velocity"], np.float64)[:, :2]
        disc_spin = np.asarray(pd["spin"], np.float64)
        lines = [c for c in discs.cells if c.type == "line"]
        cd = discs.cell_data
        normal = np.asarray(cd["normal_force"][0], np.float64) if lines else np.zeros(0)
        link = np.asarray(lines[0].data, np.int64) if lines else np.zeros((0, 2), np.int64)
    except (OSError, KeyError, IndexError, ValueError, RuntimeError, ET.ParseError, meshio.ReadError) as exc:
        raise ValueError(f"{path}: not a taichidem VTK frame ({type(exc).__name__}: {exc})") from None
    count = int(body.max()) + 1 if body.size else 0
    weight = radius ** 2
    centroid = np.zeros((count, 2))
    mass = np.zeros(count)
    np.add.at(centroid, body, xy * weight[:, None])
    np.add.at(mass, body, weight)
    centroid /= np.maximum(mass, 1e-300)[:, None]
    velocity = np.zeros((count, 2))
    spin = np.zeros(count)
    velocity[body] = disc_velocity   # a disc body's velocity is its disc's (clumps: below)
    spin[body] = disc_spin
    edges = np.zeros(count, np.int64)
    outlines: list = [None] * count
    files = frame_paths(path)
    walls = (float(xy[:, 0].min() - radius.max()), float(xy[:, 0].max() + radius.max()),
             float(xy[:, 1].min() - radius.max()), float(xy[:, 1].max() + radius.max()))
    try:
        if files["clumps"].exists():   # clumps: outline, edges, body velocity and spin per polygon cell
            mesh = _read_vtu(meshio, files["clumps"])
            points = np.asarray(mesh.points, np.float64)[:, :2]
            for k, block in enumerate(mesh.cells):
                ids = np.asarray(mesh.cell_data["body"][k], np.int64)
                vel = np.asarray(mesh.cell_data["velocity"][k], np.float64)[:, :2]
                spins = np.asarray(mesh.cell_data["spin"][k], np.float64)
                for j, cell in enumerate(block.data):
                    b = int(ids[j])
                    outlines[b] = points[np.asarray(cell)]
                    edges[b] = len(cell)
                    centroid[b] = polygon_centroid(outlines[b])   # the engine's: the polygon's
                    velocity[b], spin[b] = vel[j], spins[j]
        if files["walls"].exists():
            pos = np.asarray(_read_vtu(meshio, files["walls"]).cell_data["position"][0], np.float64)
            walls = tuple(float(p) for p in pos[:4])
        segments = None
        if files["segments"].exists():
            segments = np.asarray(_read_vtu(meshio, files["segments"]).points, np.float64)[:, :2].reshape(-1, 2, 2)
    except (OSError, KeyError, IndexError, ValueError, RuntimeError, ET.ParseError, meshio.ReadError) as exc:
        raise ValueError(f"{path}: a file beside it is not a taichidem VTK frame part "
                         f"({type(exc).__name__}: {exc})") from None
    pairs = np.sort(body[link], axis=1) if link.size else np.zeros((0, 2), np.int64)
    keep = pairs[:, 0] != pairs[:, 1] if pairs.size else np.zeros(0, bool)
    pairs, normal = pairs[keep], normal[keep]
    if pairs.size:   # one chain per body pair, its disc pairs' forces summed (as snapshot_of)
        uniq, inv = np.unique(pairs, axis=0, return_inverse=True)
        force = np.zeros(len(uniq))
        np.add.at(force, inv.ravel(), normal)
        pairs = uniq
    else:
        force = np.zeros(0)
    snap = Snapshot(disc_position=xy, disc_radius=radius, disc_body=body, body_position=centroid,
                    body_edges=edges, body_outline=tuple(outlines), walls=walls, contact_body=pairs,
                    contact_force=force, segments=segments)
    n, f = _per_body(count, pairs, force)
    return Frame(snap, velocity, spin, n, f, float(time), label or path.name)


def _read_vtu(meshio, path: Path):
    """``meshio.read`` of one of our .vtu files. meshio 5.3 cannot read back the empty arrays it
    writes for a frame without contacts (zero cells): such a file is read from a copy whose
    cell section is one placeholder vertex (a cell of no type drawn here: the viewer reads line
    cells only), with every cell array one zero."""
    try:   # meshio.vtu.read, not meshio.read: that one exits the process on a file it cannot read
        return meshio.vtu.read(str(path))
    except (ValueError, meshio.ReadError) as exc:
        if "at least one array" not in str(exc):
            raise
    tree = ET.parse(path)
    for piece in tree.getroot().iter("Piece"):
        if piece.get("NumberOfCells") != "0":
            continue
        piece.set("NumberOfCells", "1")
        for cells in piece.findall("Cells"):
            for arr in cells.iter("DataArray"):
                arr.set("format", "ascii")
                arr.text = {"connectivity": "0", "offsets": "1", "types": "1"}.get(arr.get("Name"), "0")
        for data in piece.findall("CellData"):
            for arr in data.iter("DataArray"):
                arr.set("format", "ascii")
                arr.text = " ".join(["0"] * int(arr.get("NumberOfComponents", "1")))
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / path.name
        tree.write(copy)
        return meshio.vtu.read(str(copy))


def _inside_convex(v: np.ndarray, p) -> bool:
    """Whether point p lies in the convex polygon v (either orientation, boundary included)."""
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0] * (p[1] - v[:, 1]) - e[:, 1] * (p[0] - v[:, 0])
    return bool(np.all(cross >= 0) or np.all(cross <= 0))


# ---- the viewer -----------------------------------------------------------------------------
class Viewer:
    """Images of frames in a colour mode, and what is under a pixel.

    colour: one of ``COLOUR_MODES`` - "force" (pale bodies, force chains), "velocity" (speed),
    "spin", "body" (a pale colour per body) or "shape" (edge count). height: frame height [px]
    (the status band goes below it). view: world rectangle (x0, x1, y0, y1) [m], default the
    first frame's walls padded (kept, so frames do not jump)."""

    def __init__(self, *, colour: str = "force", height: int = 700, view=None):
        self.colour = self._checked(colour)
        self.height = int(height)
        self.view = view
        self.status = ""
        self._layout = None

    @staticmethod
    def _checked(colour: str) -> str:
        if colour not in COLOUR_MODES:
            raise ValueError(f"colour={colour!r}: use one of {', '.join(COLOUR_MODES)}")
        return colour

    def set_colour(self, colour: str) -> None:
        self.colour = self._checked(colour)

    def next_colour(self) -> str:
        self.colour = COLOUR_MODES[(COLOUR_MODES.index(self.colour) + 1) % len(COLOUR_MODES)]
        return self.colour

    def _values(self, frame: Frame) -> np.ndarray | None:
        if self.colour == "velocity":
            return np.hypot(frame.velocity[:, 0], frame.velocity[:, 1])
        if self.colour == "spin":
            return frame.spin
        if self.colour == "shape":
            return frame.snapshot.body_edges.astype(np.float64)
        return None

    def image(self, frame: Frame) -> np.ndarray:
        """The frame in the current colour mode, RGB (height, width, 3) uint8, as wide in every
        mode (the plot where ``render_frame`` puts it, white beyond its legend)."""
        value = self._values(frame)
        snap = replace(frame.snapshot, body_value=value, caption=frame.label)
        kw: dict = dict(height=self.height, chains=self.colour == "force")
        if value is not None:
            lo, hi = float(value.min()), float(value.max())
            kw.update(color_by="value", value_range=(lo, hi if hi > lo else lo + 1.0),
                      value_label=MODE_LABELS[self.colour])
        if self.view is None:
            self.view = frame_layout_of(snap, height=self.height).view
        kw["view"] = self.view
        self._layout = frame_layout_of(snap, height=self.height, color_by=kw.get("color_by", "body"),
                                       view=self.view)
        img = render_frame(snap, **kw)
        # one size for every mode (a window keeps its size): the widest layout, two colour bars
        width = frame_layout(self.view, height=self.height, legend_count=2).width
        if img.shape[1] < width:
            img = np.concatenate([img, np.full((img.shape[0], width - img.shape[1], 3), 255, np.uint8)], axis=1)
        return img

    def world_point(self, col: float, row: float) -> tuple[float, float] | None:
        """The world point [m] under pixel (column, row) of the last image, or None outside
        its view."""
        lay = self._layout
        if lay is None:
            return None
        x = lay.view[0] + (col - lay.plot_left) / lay.scale
        y = lay.view[3] - (row - lay.plot_top) / lay.scale
        if not (lay.view[0] <= x <= lay.view[1] and lay.view[2] <= y <= lay.view[3]):
            return None
        return x, y

    def inspect(self, frame: Frame, col: float, row: float) -> dict | None:
        """The body under pixel (column, row) of the last image: its id, edge count, disc count
        and radii [m], centroid [m], velocity [m/s], spin [rad/s], contact count and the sum of
        their normal forces [N]; None where no disc covers the point."""
        at = self.world_point(col, row)
        if at is None:
            return None
        snap = frame.snapshot
        d = np.hypot(snap.disc_position[:, 0] - at[0], snap.disc_position[:, 1] - at[1])
        inside = np.flatnonzero(d <= snap.disc_radius)
        polygons = [k for k, o in enumerate(snap.body_outline) if o is not None and _inside_convex(o, at)]
        if polygons:   # a clump is its polygon (its discs leave gaps inside it)
            b = polygons[0]
        elif inside.size:
            b = int(snap.disc_body[inside[np.argmin(d[inside])]])
        else:
            return None
        radii = snap.disc_radius[snap.disc_body == b]
        return dict(body=b, edges=int(snap.body_edges[b]), discs=int(radii.size),
                    radius=float(radii.max()), position=tuple(snap.body_position[b].tolist()),
                    velocity=tuple(frame.velocity[b].tolist()), spin=float(frame.spin[b]),
                    contacts=int(frame.contacts[b]), contact_force=float(frame.contact_force[b]))

    @staticmethod
    def describe(info: dict | None) -> str:
        """One line for ``inspect``'s answer."""
        if info is None:
            return "nothing here"
        shape = "disc" if info["edges"] == 0 else f"{info['edges']}-gon"
        return (f"body {info['body']} ({shape}, {info['discs']} disc(s), r max {info['radius'] * 1e3:.3g} mm) "
                f"at ({info['position'][0]:.4g}, {info['position'][1]:.4g}) m, v = "
                f"({info['velocity'][0]:.3g}, {info['velocity'][1]:.3g}) m/s, spin {info['spin']:.3g} rad/s, "
                f"{info['contacts']} contacts, sum F_n {info['contact_force']:.3g} N")

    def window_image(self, frame: Frame, status: str = "") -> np.ndarray:
        """``image`` with the keys and a status line (the mode, the last inspection) below."""
        img = self.image(frame)
        unit = self.height / 800.0
        band = int(round(STATUS_BAND * max(unit, 0.75)))
        canvas = Image.new("RGB", (img.shape[1], img.shape[0] + band), (255, 255, 255))
        canvas.paste(Image.fromarray(img), (0, 0))
        draw = ImageDraw.Draw(canvas)
        f = font(max(11, int(round(14 * max(unit, 0.75)))))
        lines = [KEYS_LINE, f"colour: {self.colour} | {status or self.status}"]
        for k, text in enumerate(lines):
            draw.text((8, img.shape[0] + 4 + k * (band // 2)), text, fill=(40, 40, 40), font=f)
        return np.asarray(canvas)
