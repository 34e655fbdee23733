"""Checkpoints: the whole state of a world and its stepper in one versioned .npz file.

Owns: ``capture(stepper)`` (a numpy copy of everything a step reads: the description, body and
disc poses and velocities, walls and their last force sums, the current neighbour list with its
shear history and build positions, wall shear springs, dt, step count, time), ``save`` (atomic
write), ``load`` and ``restore`` (a new World + Stepper that continue bit for bit as the
uninterrupted run would). Protocol-level state (phase, reference height, ...) travels as a JSON
``meta`` dict chosen by the caller.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import fields
from pathlib import Path

import numpy as np

from .scene import Material, Wall, WorldDescription

FORMAT = "taichidem-checkpoint"
VERSION = 2

_DESC_ARRAYS = ("disc_body", "disc_offset", "disc_radius", "disc_material", "body_disc_start",
                "body_mass", "body_inertia", "body_position", "body_angle", "body_velocity",
                "body_spin", "body_edges", "body_area")


def capture(stepper, meta: dict | None = None) -> dict:
    """A numpy copy of the full state (no file)."""
    w = stepper.w
    desc = w.desc
    start, list_disc, list_shear = stepper.neighbor_rows()
    out = {f"desc_{k}": getattr(desc, k) for k in _DESC_ARRAYS}
    outlines = [o if o is not None else np.zeros((0, 2)) for o in desc.body_outline] or []
    out["desc_outline_count"] = np.array([o.shape[0] for o in outlines], dtype=np.int64)
    out["desc_outline_xy"] = np.concatenate(outlines) if outlines else np.zeros((0, 2))
    scene = dict(materials=[m.__dict__ for m in desc.materials],
                 walls=[wl.__dict__ for wl in desc.walls], gravity=list(desc.gravity),
                 local_damping=desc.local_damping, damping_normal=desc.damping_normal,
                 damping_shear=desc.damping_shear)
    st = dict(dt=stepper.dt, step_count=stepper.step_count, time=stepper.time,
              rebuild_count=stepper.rebuild_count, skin=stepper.skin,
              grid_origin=[float(v) for v in stepper.grid_origin[None]],
              cell_size=stepper.cell_size, grid_nx=stepper.grid_nx, grid_ny=stepper.grid_ny)
    out.update(
        state_body_position=w.body_position.to_numpy(), state_body_angle=w.body_angle.to_numpy(),
        state_body_velocity=w.body_velocity.to_numpy(), state_body_spin=w.body_spin.to_numpy(),
        state_disc_position=w.disc_position.to_numpy(), state_disc_radius=w.disc_radius.to_numpy(),
        state_disc_offset=w.disc_offset.to_numpy(),
        state_wall_position=w.wall_position.to_numpy(), state_wall_velocity=w.wall_velocity.to_numpy(),
        state_wall_force=w.wall_force.to_numpy(), state_wall_stiffness=w.wall_stiffness.to_numpy(),
        state_wall_contacts=w.wall_contacts.to_numpy(),
        state_disc_wall_shear=w.disc_wall_shear.to_numpy(),
        list_start=start, list_disc=list_disc, list_shear=list_shear,
        list_build_position=stepper.disc_build_position.to_numpy(),
        wall_candidate=stepper.wall_candidate.to_numpy()[:int(stepper.wall_candidate_total[None])],
        wall_build_position=stepper.wall_build_position.to_numpy(),
        wall_shift=np.array(float(stepper.wall_shift[None])))
    out["json_scene"] = np.array(json.dumps(scene))
    out["json_stepper"] = np.array(json.dumps(st))
    out["json_meta"] = np.array(json.dumps(meta or {}))
    out["format"] = np.array(FORMAT)
    out["version"] = np.array(VERSION)
    return out


def save(path, stepper=None, meta: dict | None = None, *, data: dict | None = None) -> Path:
    """Write a checkpoint (of ``stepper`` now, or of captured ``data``) atomically: a crash never
    leaves a half-written file in place of a good one."""
    path = Path(path)
    data = data if data is not None else capture(stepper, meta)
    if meta is not None and data is not None:
        data = dict(data, json_meta=np.array(json.dumps(meta)))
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


def load(path) -> dict:
    """Read a checkpoint file into a dict of arrays; checks format and version."""
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    if str(data.get("format", "")) != FORMAT:
        raise ValueError(f"{path}: not a taichidem checkpoint")
    if int(data["version"]) != VERSION:
        raise ValueError(f"{path}: checkpoint version {int(data['version'])}, this taichidem reads {VERSION}")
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
                            walls=tuple(Wall(**wl) for wl in scene["walls"]),
                            gravity=tuple(scene["gravity"]), local_damping=scene["local_damping"],
                            damping_normal=scene["damping_normal"], damping_shear=scene["damping_shear"],
                            body_outline=tuple(outlines))


def restore(data: dict):
    """A new (World, Stepper) in exactly the saved state."""
    from .step import Stepper
    from .world import World
    desc = description_of(data)
    st = json.loads(str(data["json_stepper"]))
    world = World(desc)
    stepper = Stepper(world, dt=st["dt"], skin=st["skin"], allow_unstable_dt=True)
    if (stepper.grid_nx, stepper.grid_ny) != (st["grid_nx"], st["grid_ny"]):
        raise ValueError("checkpoint grid does not match (was it written by another taichidem version?)")
    stepper.grid_origin[None] = st["grid_origin"]
    f64 = np.float64
    world.disc_radius.from_numpy(data["state_disc_radius"].astype(f64))
    world.radius_np = data["state_disc_radius"].astype(f64)
    world.disc_offset.from_numpy(data["state_disc_offset"].astype(f64))
    for name in ("body_position", "body_angle", "body_velocity", "body_spin", "disc_position",
                 "wall_position", "wall_velocity", "wall_force", "wall_stiffness", "disc_wall_shear"):
        getattr(world, name).from_numpy(data[f"state_{name}"].astype(f64))
    world.wall_contacts.from_numpy(data["state_wall_contacts"].astype(np.int32))
    total = int(data["list_start"][-1])
    if total > stepper.neighbor_capacity:
        stepper._alloc_list(total + 16)
    cur = stepper.current
    starts = stepper.neighbor_start.to_numpy()
    starts[cur] = data["list_start"]
    stepper.neighbor_start.from_numpy(starts)
    nd = stepper.neighbor_disc.to_numpy()
    ns = stepper.neighbor_shear.to_numpy()
    nd[cur, :total] = data["list_disc"]
    ns[cur, :total] = data["list_shear"]
    stepper.neighbor_disc.from_numpy(nd)
    stepper.neighbor_shear.from_numpy(ns)
    stepper.disc_build_position.from_numpy(data["list_build_position"].astype(f64))
    cand = np.zeros(world.disc_count, np.int32)
    cand[:data["wall_candidate"].size] = data["wall_candidate"]
    stepper.wall_candidate.from_numpy(cand)
    stepper.wall_candidate_total[None] = int(data["wall_candidate"].size)
    stepper.wall_build_position.from_numpy(data["wall_build_position"].astype(f64))
    stepper.wall_shift[None] = float(data["wall_shift"])
    stepper.pack_walls()
    stepper.step_count = int(st["step_count"])
    stepper.time = float(st["time"])
    stepper.rebuild_count = int(st["rebuild_count"])
    stepper.dt = float(st["dt"])
    return world, stepper
