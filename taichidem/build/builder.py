"""The scene builder: bodies added one by one, then ``finalize()`` gives a WorldDescription.

Owns: ``WorldBuilder`` (discs, clumps and raw bodies with their poses and velocities; optional
cell order of the bodies, which keeps neighbours close in memory).
"""
from __future__ import annotations

import math

import numpy as np

from ..scene import Material, WorldDescription, check_range


class WorldBuilder:
    """Collects bodies, then ``finalize()`` returns a WorldDescription (optionally in cell order,
    which keeps neighbours close in memory)."""

    def __init__(self, *, materials=(Material(),), walls=None):
        self.materials = tuple(materials)
        self.walls = walls
        self._bodies: list[dict] = []

    @property
    def body_count(self) -> int:
        return len(self._bodies)

    def add_body(self, *, disc_offset, disc_radius, mass, inertia, position, angle=0.0,
                 velocity=(0.0, 0.0), spin=0.0, material=0, edges=0, area=None, outline=None) -> int:
        """Add a rigid body made of discs (offsets in the body frame about its centroid [m])."""
        off = np.atleast_2d(np.asarray(disc_offset, dtype=np.float64)).reshape(-1, 2)
        rad = np.atleast_1d(np.asarray(disc_radius, dtype=np.float64))
        if off.shape[0] != rad.shape[0] or rad.shape[0] < 1:
            raise ValueError("disc_offset and disc_radius must describe the same (>= 1) discs")
        check_range("mass", mass, low=0, low_open=True)
        check_range("inertia", inertia, low=0, low_open=True)
        if not 0 <= material < len(self.materials):
            raise ValueError(f"material={material} out of range [0, {len(self.materials) - 1}]")
        self._bodies.append(dict(off=off, rad=rad, mass=float(mass), inertia=float(inertia),
                                 pos=np.asarray(position, float), angle=float(angle),
                                 vel=np.asarray(velocity, float), spin=float(spin),
                                 mat=int(material), edges=int(edges),
                                 area=float(area) if area is not None else float(np.sum(np.pi * rad ** 2)),
                                 outline=outline))
        return len(self._bodies) - 1

    def add_disc(self, *, radius, position, density=None, velocity=(0.0, 0.0), spin=0.0,
                 material=0) -> int:
        """Add a free disc: a body with one disc (mass rho*pi*r^2, inertia m r^2 / 2)."""
        check_range("radius", radius, low=0, low_open=True)
        if not (isinstance(material, (int, np.integer)) and 0 <= material < len(self.materials)):
            raise ValueError(f"material={material!r} out of range [0, {len(self.materials) - 1}]")
        rho = self.materials[material].density if density is None else density
        m = rho * math.pi * radius ** 2
        return self.add_body(disc_offset=[[0.0, 0.0]], disc_radius=[radius], mass=m,
                             inertia=0.5 * m * radius ** 2, position=position, velocity=velocity,
                             spin=spin, material=material, edges=0, area=math.pi * radius ** 2)

    def add_clump(self, clump, *, position, angle=0.0, velocity=(0.0, 0.0), spin=0.0,
                  material=0) -> int:
        """Add a clump from ``taichidem.build`` (a Clump: discs about the polygon centroid);
        mass and inertia from the polygon itself times the material density."""
        rho = self.materials[material].density
        return self.add_body(disc_offset=clump.disc_offset, disc_radius=clump.disc_radius,
                             mass=rho * clump.area, inertia=rho * clump.inertia,
                             position=position, angle=angle, velocity=velocity, spin=spin,
                             material=material, edges=clump.edges, area=clump.area,
                             outline=clump.polygon)

    def finalize(self, *, gravity=(0.0, 0.0), local_damping=0.0, damping_normal=0.0,
                 damping_shear=0.0, walls=None, spatial_sort=False, effects=None) -> WorldDescription:
        """The bodies added so far as a validated WorldDescription.

        gravity: (gx, gy) [m/s^2]; local_damping: PFC local damping coefficient in [0, 1);
        damping_normal, damping_shear: critical damping ratios zeta of the contact dashpots in
        [0, 1); walls: the four walls (left, right, bottom, top; default: the builder's);
        spatial_sort: reorder bodies by grid cell so that neighbours are close in memory (the
        body order of the result then differs from the order of addition); effects: a dict
        {name: True/False} forcing compile-time effects on or off over what the scene implies
        (names of ``taichidem.scene.Effects``; see ``WorldDescription.effects``)."""
        walls = walls if walls is not None else self.walls
        if walls is None:
            raise ValueError("walls are required (see taichidem.scene.box_walls)")
        bodies = self._bodies
        if not bodies:
            raise ValueError("a world needs at least one body")
        order = np.arange(len(bodies))
        if spatial_sort and len(bodies) > 1:
            order = _cell_order(np.array([b["pos"] for b in bodies]),
                                max(float(b["rad"].max()) for b in bodies) * 4)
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
            materials=self.materials, walls=tuple(walls), gravity=tuple(map(float, gravity)),
            local_damping=float(local_damping), damping_normal=float(damping_normal),
            damping_shear=float(damping_shear),
            body_outline=tuple(b["outline"] for b in bs),
            effects_forced=tuple(sorted((effects or {}).items())))
        desc.validate()
        return desc


def _cell_order(pos: np.ndarray, cell: float) -> np.ndarray:
    """Body order by grid cell (rows of cells, x fastest), stable: neighbours end up close."""
    ij = np.floor((pos - pos.min(axis=0)) / cell).astype(np.int64)
    return np.lexsort((ij[:, 0], ij[:, 1]))
