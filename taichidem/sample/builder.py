"""The scene builder: bodies added one by one or many at once, then ``finalize()`` gives a
WorldDescription.

Owns: ``WorldBuilder`` (discs, clumps and raw bodies with their poses and velocities, one by one
or as arrays of many; optional cell order of the bodies, which keeps neighbours close in memory).
"""
from __future__ import annotations

import itertools
import math
from typing import cast

import numpy as np

from taichidem.scene import Material, WorldDescription, box_walls, check_range
from taichidem.scene.motion import Motion
from taichidem.scene.order import discs_in_order, row_order


class WorldBuilder:
    """Collects bodies, then ``finalize()`` returns a WorldDescription (optionally in cell order,
    which keeps neighbours close in memory)."""

    def __init__(self, *, materials=(Material(),), walls=None, cell=None):
        if cell is not None and walls is not None:
            raise ValueError("walls and cell: a periodic cell has no walls; give one of them")
        self.materials = tuple(materials)
        self.cell = cell
        self.walls = walls if cell is None else box_walls(cell.width, cell.height, x0=cell.origin[0],
                                                           y0=cell.origin[1])
        # in order of addition: a dict per body from add_body, a block of arrays per add_bodies
        self._items: list[dict] = []
        self._count = 0

    @property
    def body_count(self) -> int:
        return self._count

    def add_body(self, *, disc_offset, disc_radius, mass, inertia, position, angle=0.0,
                 velocity=(0.0, 0.0), spin=0.0, material=0, edges=0, area=None, outline=None,
                 kinematic=False, motion=None) -> int:
        """Add a rigid body made of discs (offsets in the body frame about its centroid [m]).

        disc_offset (k, 2) [m] finite, disc_radius (k,) [m] positive and finite, mass [kg/m] and
        inertia [kg m^2/m] positive, position (x, y) [m], angle [rad], velocity (vx, vy) [m/s],
        spin [rad/s] finite, material an index into the materials, edges >= 0 (0 for a disc),
        area [m^2] positive (default: the sum of the disc areas), outline (m, 2) [m] polygon
        vertices in the body frame or None; kinematic: the body moves at its velocity and spin
        whatever the forces on it (held in place with both zero; change them with
        ``Simulation.set_body_motion``); motion: a ``td.Motion`` for a kinematic body, its
        velocity and spin or its displacement and rotation as functions of time, computed in the
        step (a constant velocity is the same as ``velocity``/``spin``). A bad value raises
        ValueError naming it."""
        try:
            off = np.asarray(disc_offset, dtype=np.float64)
            rad = np.atleast_1d(np.asarray(disc_radius, dtype=np.float64))
        except (TypeError, ValueError):
            raise ValueError("disc_offset and disc_radius must be numbers: (k, 2) offsets [m] "
                             "and k radii [m]") from None
        off = np.atleast_2d(off)
        if off.ndim != 2 or off.shape[1] != 2 or rad.ndim != 1 or off.shape[0] != rad.shape[0] \
                or rad.shape[0] < 1:
            raise ValueError(f"disc_offset (shape {off.shape}) and disc_radius (shape {rad.shape}) "
                             "must describe the same k >= 1 discs: shapes (k, 2) and (k,)")
        if not np.all(np.isfinite(off)):
            k = int(np.argmax(~np.isfinite(off).all(axis=1)))
            raise ValueError(f"disc_offset of disc {k} is {off[k].tolist()!r}: offsets must be "
                             "finite numbers [m]")
        for k, r in enumerate(rad):
            check_range(f"disc_radius[{k}]", float(r), low=0, low_open=True)
        check_range("mass", mass, low=0, low_open=True)
        check_range("inertia", inertia, low=0, low_open=True)
        if isinstance(material, bool) or not isinstance(material, (int, np.integer)) or \
                not 0 <= material < len(self.materials):
            raise ValueError(f"material={material!r} out of range [0, {len(self.materials) - 1}]")
        k = self._count
        pos = _pair("position", position, k, "m")
        vel = _pair("velocity", velocity, k, "m/s")
        check_range("angle", angle)
        check_range("spin", spin)
        check_range("edges", edges, low=0, integer=True)
        if area is not None:
            check_range("area", area, low=0, low_open=True)
        if outline is not None:
            outline = np.asarray(outline, dtype=np.float64)
            if outline.ndim != 2 or outline.shape[1] != 2 or outline.shape[0] < 3 or \
                    not np.all(np.isfinite(outline)):
                raise ValueError(f"outline must be (m, 2) finite polygon vertices with m >= 3 [m] "
                                 f"or None; got shape {outline.shape}")
        if motion is not None:
            if not isinstance(motion, Motion):
                raise ValueError(f"motion={motion!r} must be a td.Motion (or None)")
            if not kinematic:
                raise ValueError("motion: a prescribed motion drives a held body; add it with "
                                 "kinematic=True")
            if np.any(vel != 0) or spin != 0:
                raise ValueError("motion: give the body's velocity and spin in its Motion, not beside it")
            if not motion.timed:
                vel = np.array(motion.velocity, np.float64)
                spin = motion.spin
                motion = None
        self._items.append(dict(off=off, rad=rad, mass=float(mass), inertia=float(inertia),
                                pos=pos, angle=float(angle),
                                vel=vel, spin=float(spin),
                                mat=int(material), edges=int(edges),
                                area=float(area) if area is not None else float(np.sum(np.pi * rad ** 2)),
                                outline=outline, kinematic=bool(kinematic), motion=motion))
        self._count += 1
        return k

    def add_bodies(self, *, disc_offset, disc_radius, disc_count, mass, inertia, position, angle=0.0,
                   velocity=(0.0, 0.0), spin=0.0, material=0, edges=0, area=None) -> range:
        """Add n free rigid bodies at once, as arrays: the same bodies as n calls of ``add_body``
        (the same description, to the bit), without a Python object per body, so a million
        bodies are added in a second and leave no garbage behind.

        disc_offset (m, 2) [m] and disc_radius (m,) [m]: the discs of all bodies, body after
        body; disc_count (n,): each body's number of discs (integers >= 1, summing to m); mass,
        inertia, angle, spin, material, edges and area: (n,) arrays or one value for all;
        position (n, 2) [m]; velocity (n, 2) or one (vx, vy) [m/s]. The ranges are those of
        ``add_body``; a bad value raises ValueError naming it and its body. Held bodies, timed
        motions and outlines take ``add_body``. Returns the indices of the new bodies."""
        k0 = self._count
        counts = _vector("disc_count", disc_count, None, k0, integer=True)
        n = counts.shape[0]
        if n == 0:
            raise ValueError("disc_count must hold at least one body (an (n,) array of integers >= 1)")
        _check_all("disc_count", counts, k0, low=1)
        try:
            off = np.atleast_2d(np.asarray(disc_offset, dtype=np.float64))
            rad = np.atleast_1d(np.asarray(disc_radius, dtype=np.float64))
        except (TypeError, ValueError):
            raise ValueError("disc_offset and disc_radius must be numbers: (m, 2) offsets [m] "
                             "and m radii [m]") from None
        m = int(counts.sum())
        if off.shape != (m, 2) or rad.shape != (m,):
            raise ValueError(f"disc_offset (shape {off.shape}) and disc_radius (shape {rad.shape}) "
                             f"must describe the sum of disc_count, {m} discs: shapes ({m}, 2) and ({m},)")
        start = np.zeros(n + 1, dtype=np.int64)
        start[1:] = np.cumsum(counts)
        owner = np.repeat(np.arange(n), counts)
        bad = ~np.isfinite(off).all(axis=1)
        if bad.any():
            d = int(np.argmax(bad))
            b = int(owner[d])
            raise ValueError(f"disc_offset of disc {d - start[b]} of body {k0 + b} is {off[d].tolist()!r}: "
                             "offsets must be finite numbers [m]")
        bad = ~(np.isfinite(rad) & (rad > 0))
        if bad.any():
            d = int(np.argmax(bad))
            b = int(owner[d])
            check_range(f"disc_radius[{d - start[b]}] of body {k0 + b}", float(rad[d]), low=0, low_open=True)
        mass = _vector("mass", mass, n, k0)
        _check_all("mass", mass, k0, low=0, low_open=True)
        inertia = _vector("inertia", inertia, n, k0)
        _check_all("inertia", inertia, k0, low=0, low_open=True)
        angle = _vector("angle", angle, n, k0)
        _check_all("angle", angle, k0)
        spin = _vector("spin", spin, n, k0)
        _check_all("spin", spin, k0)
        mat = _vector("material", material, n, k0, integer=True)
        _check_all("material", mat, k0, low=0, high=len(self.materials) - 1)
        edg = _vector("edges", edges, n, k0, integer=True)
        _check_all("edges", edg, k0, low=0)
        if area is None:
            # add_body's np.sum per body, the same bits: a running sum equals it for 1 and 2
            # discs only (numpy sums 3 or more in vector lanes), so larger bodies take a loop
            ar = np.add.reduceat(np.pi * rad ** 2, start[:-1])
            for big in np.flatnonzero(counts >= 3):
                ar[big] = np.sum(np.pi * rad[start[big]:start[big + 1]] ** 2)
        else:
            ar = _vector("area", area, n, k0)
            _check_all("area", ar, k0, low=0, low_open=True)
        pos = _pairs("position", position, n, k0, "m")
        vel = _pairs("velocity", velocity, n, k0, "m/s")
        self._items.append(dict(block=n, off=off, rad=rad, counts=counts.astype(np.int64), mass=mass,
                                inertia=inertia, pos=pos, angle=angle, vel=vel, spin=spin,
                                mat=mat.astype(np.int32), edges=edg.astype(np.int32), area=ar))
        self._count += n
        return range(k0, k0 + n)

    def add_disc(self, *, radius, position, density=None, velocity=(0.0, 0.0), spin=0.0,
                 material=0, kinematic=False, motion=None) -> int:
        """Add a free disc: a body with one disc (mass rho*pi*r^2, inertia m r^2 / 2)."""
        check_range("radius", radius, low=0, low_open=True)
        if not (isinstance(material, (int, np.integer)) and 0 <= material < len(self.materials)):
            raise ValueError(f"material={material!r} out of range [0, {len(self.materials) - 1}]")
        rho = self.materials[material].density if density is None else \
            check_range("density", density, low=0, low_open=True)
        m = rho * math.pi * radius ** 2
        return self.add_body(disc_offset=[[0.0, 0.0]], disc_radius=[radius], mass=m,
                             inertia=0.5 * m * radius ** 2, position=position, velocity=velocity,
                             spin=spin, material=material, edges=0, area=math.pi * radius ** 2,
                             kinematic=kinematic, motion=motion)

    def add_clump(self, clump, *, position, angle=0.0, velocity=(0.0, 0.0), spin=0.0,
                  material=0, kinematic=False, motion=None) -> int:
        """Add a clump from ``taichidem.sample`` (a Clump: discs about the polygon centroid);
        mass and inertia from the polygon itself times the material density."""
        if not all(hasattr(clump, k) for k in ("disc_offset", "disc_radius", "area", "inertia")):
            raise ValueError(f"clump={type(clump).__name__}: add_clump takes a taichidem Clump "
                             "(clump_from_polygon, disc_clump, make_particle)")
        if isinstance(material, bool) or not isinstance(material, (int, np.integer)) or \
                not 0 <= material < len(self.materials):
            raise ValueError(f"material={material!r} out of range [0, {len(self.materials) - 1}]")
        rho = self.materials[material].density
        return self.add_body(disc_offset=clump.disc_offset, disc_radius=clump.disc_radius,
                             mass=rho * clump.area, inertia=rho * clump.inertia,
                             position=position, angle=angle, velocity=velocity, spin=spin,
                             material=material, edges=clump.edges, area=clump.area,
                             outline=clump.polygon, kinematic=kinematic, motion=motion)

    def finalize(self, *, gravity=(0.0, 0.0), local_damping=0.0, damping_normal=0.0,
                 damping_shear=0.0, walls=None, spatial_sort=False, effects=None,
                 start_scale=1.0, segment_walls=()) -> WorldDescription:
        """The bodies added so far as a validated WorldDescription.

        gravity: (gx, gy) [m/s^2]; local_damping: PFC local damping coefficient in [0, 1);
        damping_normal, damping_shear: critical damping ratios zeta of the contact dashpots in
        [0, 1); walls: the four walls (left, right, bottom, top; default: the builder's);
        spatial_sort: reorder bodies in rows of the contact grid, each by x (``row_order``), so
        that neighbours are close in memory (the body order of the result then differs from the
        order of addition); effects: a dict
        {name: True/False} forcing compile-time effects on or off over what the scene implies
        (names of ``taichidem.scene.Effects``; see ``WorldDescription.effects``); start_scale:
        in (0, 1], the bodies start shrunk about their centroids to this scale (a radius
        expansion: ``taichidem.protocol.preparation``), and placement and overlaps are checked
        at it; segment_walls: ``taichidem.scene.SegmentWall`` objects inside the box (a drum, a
        hopper, a chute). A builder made with ``cell=`` (a ``taichidem.scene.PeriodicCell``) gives
        a periodic world: no walls, the bodies inside the cell."""
        if walls is not None and self.cell is not None:
            raise ValueError("walls: a periodic cell has no walls (the builder was made with cell=)")
        walls = walls if walls is not None else self.walls
        if walls is None:
            raise ValueError("walls are required (see taichidem.scene.box_walls)")
        if not self._items:
            raise ValueError("a world needs at least one body")
        col = _columns(self._items)
        order = np.arange(self._count)
        if spatial_sort and self._count > 1:
            # rows about a contact cell high (2 r_max + the default skin); the step's speed does
            # not depend on the height within 2x (docs/performance.md, "Memory order")
            order = row_order(col["pos"], 2.2 * float(col["rad"].max()), float(col["pos"][:, 1].min()))
        start, disc = discs_in_order(np.concatenate([[0], np.cumsum(col["counts"])]), order)
        start = start.astype(np.int32)
        counts = col["counts"][order]
        outline, kinematic, motion = col["outline"], col["kinematic"], col["motion"]
        desc = WorldDescription(
            disc_body=np.repeat(np.arange(self._count, dtype=np.int32), counts),
            disc_offset=col["off"][disc],
            disc_radius=col["rad"][disc],
            disc_material=np.repeat(col["mat"][order], counts),
            body_disc_start=start,
            body_mass=col["mass"][order],
            body_inertia=col["inertia"][order],
            body_position=col["pos"][order],
            body_angle=col["angle"][order],
            body_velocity=col["vel"][order],
            body_spin=col["spin"][order],
            body_edges=col["edges"][order],
            body_area=col["area"][order],
            materials=self.materials, walls=tuple(walls),
            gravity=cast("tuple[float, float]", tuple(map(float, gravity))),  # its length: validate()
            local_damping=float(local_damping), damping_normal=float(damping_normal),
            damping_shear=float(damping_shear),
            body_outline=tuple(outline[i] for i in order) if outline is not None else (None,) * self._count,
            effects_forced=tuple(sorted((effects or {}).items())),
            start_scale=check_range("start_scale", start_scale, low=0, high=1, low_open=True),
            segment_walls=tuple(segment_walls),
            body_kinematic=kinematic[order] if kinematic is not None else None,
            body_motion=() if motion is None else tuple((k, motion[i]) for k, i in enumerate(order)
                                                        if motion[i] is not None),
            cell=self.cell)
        desc.validate()
        return desc


def _columns(items: list[dict]) -> dict:
    """The bodies of ``items`` (add_body's dicts and add_bodies' blocks, in order of addition) as
    columns: per-body arrays (the disc arrays of all bodies, body after body), and per-body
    lists of outline, kinematic flag and motion, or None where no body has one."""
    blocks: list[dict] = []
    for key, run in itertools.groupby(items, key=lambda it: "block" in it):
        group = list(run)
        if key:
            blocks.extend(group)
            continue
        blocks.append(dict(
            block=len(group), off=np.concatenate([b["off"] for b in group]),
            rad=np.concatenate([b["rad"] for b in group]),
            counts=np.array([b["rad"].shape[0] for b in group], dtype=np.int64),
            **{k: np.array([b[k] for b in group]) for k in ("mass", "inertia", "angle", "spin", "area")},
            pos=np.array([b["pos"] for b in group]).reshape(-1, 2),
            vel=np.array([b["vel"] for b in group]).reshape(-1, 2),
            mat=np.array([b["mat"] for b in group], dtype=np.int32),
            edges=np.array([b["edges"] for b in group], dtype=np.int32),
            outline=[b["outline"] for b in group], kinematic=[b["kinematic"] for b in group],
            motion=[b["motion"] for b in group]))
    col: dict = {k: np.concatenate([b[k] for b in blocks]) for k in (
        "off", "rad", "counts", "mass", "inertia", "angle", "spin", "area", "pos", "vel", "mat", "edges")}
    for k, none in (("outline", None), ("kinematic", False), ("motion", None)):
        per = [v for b in blocks for v in b.get(k, [none] * int(b["block"]))]
        col[k] = None if all(v is none for v in per) else per
    if col["kinematic"] is not None:
        col["kinematic"] = np.array(col["kinematic"], dtype=bool)
    return col


def _vector(name: str, value, n: int | None, body0: int, integer: bool = False) -> np.ndarray:
    """``value`` as an (n,) array (one value repeated, or n values; n None: any length), or
    ValueError naming ``name``."""
    arr = np.asarray(value)
    if arr.dtype == bool or arr.dtype.kind not in ("iu" if integer else "iuf"):
        first = arr.reshape(-1)[0] if arr.size else value
        check_range(f"{name} of body {body0}", first.item() if hasattr(first, "item") else first,
                    integer=integer)
        raise ValueError(f"{name} must be {'integers' if integer else 'numbers'}")
    if n is not None and arr.ndim == 0:
        arr = np.full(n, arr)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        raise ValueError(f"{name} (shape {arr.shape}) must be one value or one per body: shape ({n},)"
                         if n is not None else f"{name} (shape {arr.shape}) must be a 1-D array")
    return arr if integer else arr.astype(np.float64)


def _check_all(name: str, arr: np.ndarray, body0: int, low=None, high=None, low_open=False) -> None:
    """check_range's ValueError for the first value of ``arr`` that is out of range (or not
    finite), naming it by its body, or nothing."""
    ok = np.isfinite(arr)
    if low is not None:
        ok &= (arr > low) if low_open else (arr >= low)
    if high is not None:
        ok &= arr <= high
    if not ok.all():
        b = int(np.argmin(ok))
        integer = arr.dtype.kind in "iu"
        check_range(f"{name} of body {body0 + b}", int(arr[b]) if integer else float(arr[b]),
                    low=low, high=high, low_open=low_open, integer=integer)


def _pairs(name: str, value, n: int, body0: int, unit: str) -> np.ndarray:
    """(n, 2) finite numbers (one pair repeated, or n pairs), or ValueError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers (x, y) [{unit}]: one pair or shape ({n}, 2)") from None
    if arr.shape == (2,):
        arr = np.tile(arr, (n, 1))
    if arr.shape != (n, 2):
        raise ValueError(f"{name} (shape {arr.shape}) must be one pair (x, y) or one per body: shape ({n}, 2)")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        b = int(np.argmax(bad))
        _pair(name, arr[b].tolist(), body0 + b, unit)   # its ValueError
    return arr


def _pair(name: str, value, body: int, unit: str) -> np.ndarray:
    """Two finite numbers as a float64 array (2,), or ValueError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.array([np.nan])
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}={value!r} (body_{name} of body {body}) must be two finite "
                         f"numbers (x, y) [{unit}]")
    return arr
