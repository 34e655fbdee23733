"""The scene builder: bodies added one by one, then ``finalize()`` gives a WorldDescription.

Owns: ``WorldBuilder`` (discs, clumps and raw bodies with their poses and velocities; optional
cell order of the bodies, which keeps neighbours close in memory).
"""
from __future__ import annotations

import math
from typing import cast

import numpy as np

from taichidem.scene import Material, WorldDescription, box_walls, check_range
from taichidem.scene.motion import Motion
from taichidem.scene.order import row_order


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
        self._bodies: list[dict] = []

    @property
    def body_count(self) -> int:
        return len(self._bodies)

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
        k = len(self._bodies)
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
        self._bodies.append(dict(off=off, rad=rad, mass=float(mass), inertia=float(inertia),
                                 pos=pos, angle=float(angle),
                                 vel=vel, spin=float(spin),
                                 mat=int(material), edges=int(edges),
                                 area=float(area) if area is not None else float(np.sum(np.pi * rad ** 2)),
                                 outline=outline, kinematic=bool(kinematic), motion=motion))
        return len(self._bodies) - 1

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
        bodies = self._bodies
        if not bodies:
            raise ValueError("a world needs at least one body")
        order = np.arange(len(bodies))
        if spatial_sort and len(bodies) > 1:
            pos = np.array([b["pos"] for b in bodies])
            # rows about a contact cell high (2 r_max + the default skin); the step's speed does
            # not depend on the height within 2x (docs/performance.md, "Memory order")
            order = row_order(pos, 2.2 * max(float(b["rad"].max()) for b in bodies), float(pos[:, 1].min()))
        bs = [bodies[i] for i in order]
        counts = np.array([b["rad"].shape[0] for b in bs])
        start = np.zeros(len(bs) + 1, dtype=np.int32)
        start[1:] = np.cumsum(counts)
        desc = WorldDescription(
            disc_body=np.repeat(np.arange(len(bs), dtype=np.int32), counts),
            disc_offset=np.concatenate([b["off"] for b in bs]),
            disc_radius=np.concatenate([b["rad"] for b in bs]),
            disc_material=np.repeat(np.array([b["mat"] for b in bs], dtype=np.int32), counts),
            body_disc_start=start,
            body_mass=np.array([b["mass"] for b in bs]),
            body_inertia=np.array([b["inertia"] for b in bs]),
            body_position=np.array([b["pos"] for b in bs]).reshape(-1, 2),
            body_angle=np.array([b["angle"] for b in bs]),
            body_velocity=np.array([b["vel"] for b in bs]).reshape(-1, 2),
            body_spin=np.array([b["spin"] for b in bs]),
            body_edges=np.array([b["edges"] for b in bs], dtype=np.int32),
            body_area=np.array([b["area"] for b in bs]),
            materials=self.materials, walls=tuple(walls),
            gravity=cast("tuple[float, float]", tuple(map(float, gravity))),  # its length: validate()
            local_damping=float(local_damping), damping_normal=float(damping_normal),
            damping_shear=float(damping_shear),
            body_outline=tuple(b["outline"] for b in bs),
            effects_forced=tuple(sorted((effects or {}).items())),
            start_scale=check_range("start_scale", start_scale, low=0, high=1, low_open=True),
            segment_walls=tuple(segment_walls),
            body_kinematic=np.array([b["kinematic"] for b in bs]) if any(b["kinematic"] for b in bs) else None,
            body_motion=tuple((k, b["motion"]) for k, b in enumerate(bs) if b["motion"] is not None),
            cell=self.cell)
        desc.validate()
        return desc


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
