"""Checkpoints: the whole state of a simulation in one versioned .npz file.

Owns: ``capture(sim)`` (a numpy copy of the description and of ``Simulation.state_dict()``:
everything a step reads, and the simulation's settings), ``save`` (atomic write; the file is a
plain numpy ``.npz`` holding the ``digest`` of its arrays; a non-finite state is refused),
``load`` (checks format, version, the digest and that the state is finite) and ``restore`` (a
new ``Simulation`` that continues bit for bit as the uninterrupted run would). Protocol-level
state (phase, reference height, ...) travels as a JSON ``meta`` dict chosen by the caller.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import cast

import numpy as np

from taichidem.scene.cell import PeriodicCell
from taichidem.scene.description import WorldDescription
from taichidem.scene.materials import Material
from taichidem.scene.motion import Motion
from taichidem.scene.segments import SegmentWall
from taichidem.scene.validate import check_finite_arrays
from taichidem.scene.walls import Wall

FORMAT = "taichidem-checkpoint"
VERSION = 5   # 4: a digest of the arrays inside the file; 5: one wall system (every wall's state)

_DESC_ARRAYS = ("disc_body", "disc_offset", "disc_radius", "disc_material", "body_disc_start",
                "body_mass", "body_inertia", "body_position", "body_angle", "body_velocity",
                "body_spin", "body_edges", "body_area")
_DESC_OPTIONAL = ("body_kinematic", "body_force", "body_torque")


def capture(sim, meta: dict | None = None) -> dict:
    """A numpy copy of the full state (no file): the description, ``Simulation.state_dict()``
    under ``state_*`` keys, the simulation's settings and the caller's ``meta``."""
    desc = sim.world.desc
    out = {f"desc_{k}": getattr(desc, k) for k in _DESC_ARRAYS}
    outlines = [o if o is not None else np.zeros((0, 2)) for o in desc.body_outline] or []
    out["desc_outline_count"] = np.array([o.shape[0] for o in outlines], dtype=np.int64)
    out["desc_outline_xy"] = np.concatenate(outlines) if outlines else np.zeros((0, 2))
    for k in _DESC_OPTIONAL:
        if getattr(desc, k) is not None:
            out[f"desc_{k}"] = np.asarray(getattr(desc, k))
    scene = dict(materials=[m.__dict__ for m in desc.materials],
                 walls=[wl.__dict__ for wl in desc.walls], gravity=list(desc.gravity),
                 local_damping=desc.local_damping, damping_normal=desc.damping_normal,
                 damping_shear=desc.damping_shear,
                 effects_forced=[list(item) for item in desc.effects_forced],
                 start_scale=desc.start_scale,
                 segment_walls=[sw.as_dict() for sw in desc.segment_walls],
                 body_motion=[[int(b), m.as_dict()] for b, m in desc.body_motion],
                 cell=None if desc.cell is None else dict(desc.cell.__dict__, origin=list(desc.cell.origin)))
    settings = dict(skin=sim.skin, cell_size=sim.cell_size, grid_nx=sim.grid_nx,
                    grid_ny=sim.grid_ny, mode=sim.mode, parts=sim.parts,
                    reserve=[sim.slot.body_capacity, sim.slot.disc_capacity],
                    max_radius=sim._r_max, safety=sim.safety, adapt_dt=sim.adapt_dt,
                    adapt_interval=sim.adapt_interval, reorder_every=sim.reorder_every)
    out.update({f"state_{k}": v for k, v in sim.state_dict().items()})
    out["json_scene"] = np.array(json.dumps(scene))
    out["json_stepper"] = np.array(json.dumps(settings))
    out["json_meta"] = np.array(json.dumps(meta or {}))
    out["format"] = np.array(FORMAT)
    out["version"] = np.array(VERSION)
    return out


def save(path, sim=None, meta: dict | None = None, *, data: dict | None = None) -> Path:
    """Write a checkpoint (of the simulation ``sim`` now, or of captured ``data``) atomically: a crash never
    leaves a half-written file in place of a good one."""
    path = Path(path)
    data = data if data is not None else capture(sim, meta)
    if meta is not None and data is not None:
        data = dict(data, json_meta=np.array(json.dumps(meta)))
    check_finite_arrays({k: v for k, v in data.items() if k.startswith("state_")}, f"checkpoint {path}")
    data = dict({k: v for k, v in data.items() if k != "digest"}, digest=np.array(digest(data)))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def digest(data: dict) -> str:
    """sha256 of a checkpoint's arrays (each name, dtype, shape and bytes, by name; its own
    ``digest`` left out): stored in the file, checked by ``load``, so an edited value (a step
    count, a position) is a damaged file, not a state to continue."""
    h = hashlib.sha256()
    for name in sorted(k for k in data if k != "digest"):
        a = np.ascontiguousarray(data[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def load(path) -> dict:
    """Read a checkpoint file into a dict of arrays; checks format and version, and that every
    state array is finite. A file that is not a readable checkpoint (truncated, not a zip,
    damaged) is a ValueError naming it."""
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise ValueError(f"checkpoint {path} is damaged or not a checkpoint ({type(exc).__name__}: "
                         f"{exc})") from None
    if str(data.get("format", "")) != FORMAT:
        raise ValueError(f"{path}: not a taichidem checkpoint")
    if "version" not in data or int(data["version"]) != VERSION:
        raise ValueError(f"{path}: checkpoint version {data.get('version')}, this taichidem reads {VERSION}")
    if str(data.get("digest", "")) != digest(data):
        raise ValueError(f"checkpoint {path} is damaged: its arrays do not match the digest it was "
                         "written with (edited or corrupted)")
    check_finite_arrays({k: v for k, v in data.items() if k.startswith("state_")}, f"checkpoint {path}")
    return data


def meta_of(data: dict) -> dict:
    return json.loads(str(data["json_meta"]))


def description_of(data: dict) -> WorldDescription:
    scene = json.loads(str(data["json_scene"]))
    counts = data["desc_outline_count"]
    xy = data["desc_outline_xy"]
    outlines, k = [], 0
    for c in counts:
        outlines.append(xy[k:k + c].copy() if c else None)
        k += c
    kw = {k: data[f"desc_{k}"] for k in _DESC_ARRAYS}
    return WorldDescription(**kw, materials=tuple(Material(**m) for m in scene["materials"]),
                            walls=cast("tuple[Wall, Wall, Wall, Wall]", tuple(Wall(**wl) for wl in scene["walls"])),
                            gravity=tuple(scene["gravity"]), local_damping=scene["local_damping"],
                            damping_normal=scene["damping_normal"], damping_shear=scene["damping_shear"],
                            body_outline=tuple(outlines),
                            effects_forced=tuple((str(k), bool(v)) for k, v in scene.get("effects_forced", ())),
                            start_scale=float(scene.get("start_scale", 1.0)),
                            segment_walls=tuple(SegmentWall.from_dict(d) for d in scene.get("segment_walls", ())),
                            body_motion=tuple((int(b), Motion.from_dict(m)) for b, m in scene.get("body_motion", ())),
                            cell=_cell_of(scene.get("cell")),
                            **{k: data[f"desc_{k}"] for k in _DESC_OPTIONAL if f"desc_{k}" in data})


def _cell_of(d: dict | None) -> PeriodicCell | None:
    if not d:
        return None
    kw = dict(d)
    origin = kw.pop("origin")
    return PeriodicCell(**kw, origin=(float(origin[0]), float(origin[1])))


def state_of(data: dict) -> dict:
    """The ``Simulation.state_dict()`` saved in a checkpoint."""
    return {k[len("state_"):]: v for k, v in data.items() if k.startswith("state_")}


def step_count_of(data: dict) -> int:
    return int(data["state_step_count"])


def restore(data: dict, cls=None):
    """A new ``Simulation`` (or ``cls``, a subclass) in exactly the saved state."""
    from taichidem.engine.simulation import Simulation
    cls = cls or Simulation
    desc = description_of(data)
    settings = json.loads(str(data["json_stepper"]))
    # files from before the settings moved into json_stepper kept them in meta["simulation"]
    older = meta_of(data).get("simulation", {})
    timing = {k: settings.get(k, older.get(k, default))
              for k, default in (("safety", 0.5), ("adapt_dt", False), ("adapt_interval", 500))}
    timing["reorder_every"] = settings.get("reorder_every", 0)   # files from before it: never re-sorted
    sim = cls(desc, reserve=tuple(settings.get("reserve", (0, 0))), dt=float(data["state_dt"]),
                     skin=settings["skin"], allow_unstable_dt=True, mode=settings["mode"],
                     parts=settings["parts"], max_radius=settings.get("max_radius"), check_start=False,
                     **timing)
    try:
        if (sim.grid_nx, sim.grid_ny, sim.cell_size) != \
                (settings["grid_nx"], settings["grid_ny"], settings["cell_size"]):
            raise ValueError("checkpoint grid does not match (was it written by another taichidem version?)")
        sim.load_state_dict(state_of(data))
    except BaseException:
        sim.destroy()
        raise
    return sim
