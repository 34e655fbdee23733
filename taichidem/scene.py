"""What to simulate, as plain data: materials, walls, bodies and the effects they switch on.

Owns: the numpy description of a world (``WorldDescription``), built with ``WorldBuilder``
(bodies added one by one, then ``finalize()``), the materials and walls with their contact
properties, the scene-level options (gravity, damping), the ``Effects`` derived from them (the
compile-time switches of the step), and the validation of every user-facing value (a bad value
raises ``ValueError`` naming the parameter, its value and the allowed range).
Nothing here imports Taichi.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import paper

WALL_NAMES = ("left", "right", "bottom", "top")
"""Wall indices 0..3. Left/right walls move along x, bottom/top along y."""


def check_range(name: str, value, *, low=None, high=None, low_open=False, high_open=False,
                integer=False):
    """Validate one scalar and return it; raise ValueError naming ``name`` and the range."""
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    rng = f"{lo}{'-inf' if low is None else low}, {'inf' if high is None else high}{hi}"
    kind = "an integer" if integer else "a number"
    try:
        ok_type = (isinstance(value, (int, np.integer)) and not isinstance(value, bool)) if integer \
            else (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool))
    except Exception:  # pragma: no cover
        ok_type = False
    if not ok_type or (not integer and not math.isfinite(float(value))):
        raise ValueError(f"{name}={value!r} must be {kind} in {rng}")
    v = float(value)
    bad = (low is not None and (v <= low if low_open else v < low)) or \
          (high is not None and (v >= high if high_open else v > high))
    if bad:
        raise ValueError(f"{name}={value!r} is out of range: allowed {rng}")
    return int(value) if integer else float(value)


@dataclass(frozen=True)
class Material:
    """Disc material (PFC ball properties). density [kg/m^3]; kn, ks [N/m]; friction mu [-]."""
    density: float = 2650.0
    kn: float = 1.0e8
    ks: float = 1.0e8
    friction: float = 0.5

    def __post_init__(self):
        check_range("material.density", self.density, low=0, low_open=True)
        check_range("material.kn", self.kn, low=0, low_open=True)
        check_range("material.ks", self.ks, low=0)
        check_range("material.friction", self.friction, low=0)


@dataclass(frozen=True)
class Wall:
    """One axis-aligned wall (PFC wall properties): position [m] along its axis, kn, ks [N/m],
    friction [-], velocity [m/s] along its axis (world sign)."""
    position: float
    kn: float = 1.0e8
    ks: float = 0.0
    friction: float = 0.0
    velocity: float = 0.0

    def __post_init__(self):
        check_range("wall.position", self.position)
        check_range("wall.kn", self.kn, low=0, low_open=True)
        check_range("wall.ks", self.ks, low=0)
        check_range("wall.friction", self.friction, low=0)
        check_range("wall.velocity", self.velocity)


def box_walls(width: float, height: float, *, kn_lateral=paper.WALL_KN_LATERAL,
              kn_platen=paper.WALL_KN_PLATEN, ks=0.0,
              friction=0.0, x0=0.0, y0=0.0) -> tuple[Wall, Wall, Wall, Wall]:
    """The four walls of a width x height box [m] with lower-left corner (x0, y0). Defaults: the
    paper's Table 1 (lateral 3e7 N/m, top/bottom 3e8 N/m, frictionless)."""
    check_range("box width", width, low=0, low_open=True)
    check_range("box height", height, low=0, low_open=True)
    check_range("kn_lateral", kn_lateral, low=0, low_open=True)
    check_range("kn_platen", kn_platen, low=0, low_open=True)
    check_range("ks", ks, low=0)
    check_range("friction", friction, low=0)
    check_range("x0", x0)
    check_range("y0", y0)
    return (Wall(x0, kn_lateral, ks, friction), Wall(x0 + width, kn_lateral, ks, friction),
            Wall(y0, kn_platen, ks, friction), Wall(y0 + height, kn_platen, ks, friction))


@dataclass(frozen=True)
class Effects:
    """Compile-time switches of the step: each False branch is removed from the kernels."""
    gravity: bool = False
    friction: bool = False          # disc-disc shear springs with history and Coulomb cap
    wall_shear: bool = False        # disc-wall shear springs (some wall has friction and ks)
    viscous: bool = False           # viscous normal/shear contact damping
    local_damping: bool = False     # PFC local (non-viscous) damping
    clumps: bool = False            # some body has several discs: disc poses from body rotation
    rotation: bool = False          # bodies turn (friction, wall shear or clumps)

    def names_on(self) -> list[str]:
        return [k for k, v in self.__dict__.items() if v]


@dataclass
class WorldDescription:
    """A world as numpy arrays (structure of arrays), ready to be allocated in Taichi.

    Bodies b = 0..body_count-1 own the contiguous discs body_disc_start[b]:body_disc_start[b+1].
    """
    disc_body: np.ndarray        # (disc_count,) int32
    disc_offset: np.ndarray      # (disc_count, 2) disc centre in the body frame [m]
    disc_radius: np.ndarray      # (disc_count,) [m]
    disc_material: np.ndarray    # (disc_count,) int32 index into materials
    body_disc_start: np.ndarray  # (body_count + 1,) int32
    body_mass: np.ndarray        # (body_count,) [kg per m thickness]
    body_inertia: np.ndarray     # (body_count,) about the centroid [kg m^2 per m]
    body_position: np.ndarray    # (body_count, 2) centroid [m]
    body_angle: np.ndarray       # (body_count,) [rad]
    body_velocity: np.ndarray    # (body_count, 2) [m/s]
    body_spin: np.ndarray        # (body_count,) angular velocity [rad/s]
    body_edges: np.ndarray       # (body_count,) polygon edge count, 0 for a disc particle
    body_area: np.ndarray        # (body_count,) true particle area [m^2] (polygon or disc)
    materials: tuple[Material, ...]
    walls: tuple[Wall, Wall, Wall, Wall]
    gravity: tuple[float, float] = (0.0, 0.0)
    local_damping: float = 0.0
    damping_normal: float = 0.0  # critical damping ratio zeta_n of the contact dashpot
    damping_shear: float = 0.0   # critical damping ratio zeta_s
    body_outline: tuple = ()     # per body: polygon vertices in the body frame (k, 2) or None

    @property
    def disc_count(self) -> int:
        return int(self.disc_radius.shape[0])

    @property
    def body_count(self) -> int:
        return int(self.body_mass.shape[0])

    def effects(self) -> Effects:
        mats = self.materials
        friction = any(m.friction > 0 and m.ks > 0 for m in mats)
        wall_shear = any(w.friction > 0 and w.ks > 0 for w in self.walls) and \
            any(m.friction > 0 and m.ks > 0 for m in mats)
        clumps = bool(np.any(np.diff(self.body_disc_start) > 1))
        return Effects(
            gravity=bool(self.gravity[0] != 0.0 or self.gravity[1] != 0.0),
            friction=friction, wall_shear=wall_shear,
            viscous=bool(self.damping_normal > 0 or self.damping_shear > 0),
            local_damping=bool(self.local_damping > 0),
            clumps=clumps,
            # a body turns if a torque can act on it or if it was given a spin to start with
            rotation=bool(friction or wall_shear or clumps or np.any(self.body_spin != 0)))

    def with_options(self, **kw) -> "WorldDescription":
        """A copy with scene options replaced (gravity, damping, walls, materials)."""
        out = replace(self, **kw)
        out.validate()
        return out

    def validate(self) -> None:
        n, b = self.disc_count, self.body_count
        if b < 1:
            raise ValueError("a world needs at least one body")
        check_range("local_damping", self.local_damping, low=0, high=1, high_open=True)
        check_range("damping_normal", self.damping_normal, low=0, high=1, high_open=True)
        check_range("damping_shear", self.damping_shear, low=0, high=1, high_open=True)
        if len(self.gravity) != 2:
            raise ValueError(f"gravity={tuple(self.gravity)!r} must be 2 components (gx, gy) [m/s^2]: "
                             "the model is 2D")
        for g in self.gravity:
            check_range("gravity", g)
        if len(self.walls) != 4:
            raise ValueError("walls must be four Wall objects (left, right, bottom, top)")
        if not all(isinstance(w, Wall) for w in self.walls):
            raise ValueError("walls must be four Wall objects (left, right, bottom, top)")
        if not self.walls[0].position < self.walls[1].position:
            raise ValueError(f"walls: the left wall (x={self.walls[0].position:g} m) must be left of "
                             f"the right wall (x={self.walls[1].position:g} m)")
        if not self.walls[2].position < self.walls[3].position:
            raise ValueError(f"walls: the bottom wall (y={self.walls[2].position:g} m) must be below "
                             f"the top wall (y={self.walls[3].position:g} m)")
        for name in ("body_position", "body_angle", "body_velocity", "body_spin"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(arr)):
                k = int(np.argmax(~np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1)))
                raise ValueError(f"{name} of body {k} is {arr[k].tolist()!r}: must be finite")
        if np.any(~np.isfinite(self.disc_radius)) or np.any(self.disc_radius <= 0):
            raise ValueError("disc radii must be positive and finite")
        if np.any(self.body_mass <= 0) or np.any(self.body_inertia <= 0):
            raise ValueError("body mass and inertia must be positive")
        if self.body_disc_start[0] != 0 or self.body_disc_start[-1] != n or \
                np.any(np.diff(self.body_disc_start) < 1):
            raise ValueError("body_disc_start must start at 0, end at disc_count and give each body a disc")
        if np.any(self.disc_material < 0) or np.any(self.disc_material >= len(self.materials)):
            raise ValueError("disc_material indices out of range of materials")
        width = self.walls[1].position - self.walls[0].position
        height = self.walls[3].position - self.walls[2].position
        if 2 * float(self.disc_radius.max()) > min(width, height):
            raise ValueError(f"the box ({width:g} x {height:g} m) is smaller than the largest disc "
                             f"(diameter {2 * float(self.disc_radius.max()):g} m)")
        # a disc centre beyond a wall by more than the largest disc diameter (the run guard's
        # escape margin) is a body placed outside the box, not a deep initial overlap
        ang = np.asarray(self.body_angle, dtype=float)[self.disc_body]
        c, s = np.cos(ang), np.sin(ang)
        off = self.disc_offset
        pos = np.asarray(self.body_position, dtype=float)[self.disc_body] + np.column_stack(
            [c * off[:, 0] - s * off[:, 1], s * off[:, 0] + c * off[:, 1]])
        xl, xr, yb, yt = (w.position for w in self.walls)
        margin = 2 * float(self.disc_radius.max())
        out = (pos[:, 0] < xl - margin) | (pos[:, 0] > xr + margin) | \
            (pos[:, 1] < yb - margin) | (pos[:, 1] > yt + margin)
        if np.any(out):
            d = int(np.argmax(out))
            raise ValueError(f"body_position: disc {d} of body {int(self.disc_body[d])} is at "
                             f"{pos[d].tolist()}, outside the box x {xl:g}..{xr:g} m, "
                             f"y {yb:g}..{yt:g} m")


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
        """Add a clump from ``taichidem.shapes`` (a Clump: discs about the polygon centroid);
        mass and inertia from the polygon itself times the material density."""
        rho = self.materials[material].density
        return self.add_body(disc_offset=clump.disc_offset, disc_radius=clump.disc_radius,
                             mass=rho * clump.area, inertia=rho * clump.inertia,
                             position=position, angle=angle, velocity=velocity, spin=spin,
                             material=material, edges=clump.edges, area=clump.area,
                             outline=clump.polygon)

    def finalize(self, *, gravity=(0.0, 0.0), local_damping=0.0, damping_normal=0.0,
                 damping_shear=0.0, walls=None, spatial_sort=False) -> WorldDescription:
        """The bodies added so far as a validated WorldDescription.

        gravity: (gx, gy) [m/s^2]; local_damping: PFC local damping coefficient alpha in [0, 1);
        damping_normal, damping_shear: critical damping ratios zeta of the contact dashpots in
        [0, 1); walls: the four walls (left, right, bottom, top; default: the builder's);
        spatial_sort: reorder bodies by grid cell so that neighbours are close in memory (the
        body order of the result then differs from the order of addition)."""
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
            body_outline=tuple(b["outline"] for b in bs))
        desc.validate()
        return desc


def _cell_order(pos: np.ndarray, cell: float) -> np.ndarray:
    """Body order by grid cell (rows of cells, x fastest), stable: neighbours end up close."""
    ij = np.floor((pos - pos.min(axis=0)) / cell).astype(np.int64)
    return np.lexsort((ij[:, 0], ij[:, 1]))
