"""Measures of a granular state: the stress in a region, coordination numbers, contact fabric.

Owns: ``contact_forces`` (every contact of a state as one table: the two bodies, the contact
point, the unit normal from the first body to the second, the elastic force on the first; walls
have negative ids), ``stress`` (the Love-Weber average stress tensor of the bodies whose centroids lie
in a region, with its kinetic part), ``coordination`` (the mean number of contacts per body,
and the mechanical one with the rattlers removed), ``fabric`` (the fabric tensor of the
contact normals, its anisotropy and principal direction) and ``coarse_grain`` (density, solid
fraction, velocity and stress as fields on a grid, through a Gaussian kernel). Each reads a
state through the methods the engine handle offers (``contacts``, ``wall_contacts`` and
``world``): pass a ``Simulation``, or a ``BiaxialRun``'s ``simulation``.

Conventions (docs/physics.md, "Measures"): SI units, 2D with unit thickness, stresses positive
in compression. A disc-disc contact's force on disc i is ``shear_force`` x t - ``normal_force``
x n with n the unit normal from i to j and t = (-n_y, n_x); a wall contact's force on its disc
is ``normal_force`` x n + ``shear_force`` x (n_y, -n_x) with n the wall's normal towards the
disc. Forces are the springs' (elastic) parts: a dashpot's share is not in the contact tables.
Contacts between the discs of one clump do not exist (a clump is rigid).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from taichidem.scene.validate import check_range

__all__ = ["ContactForces", "Coordination", "Fabric", "Fields", "coarse_grain", "contact_forces", "coordination",
           "fabric", "stress"]

#: the "body" of box wall k in ContactForces is -1 - k, that of segment s is SEGMENT_BASE - s
SEGMENT_BASE = -5


@dataclass(frozen=True)
class ContactForces:
    """Every contact now, one row each. body_a, body_b: the bodies (int64; ``body_b`` < 0 for a
    wall: -1 - k for box wall k, -5 - s for segment s); point (k, 2) [m]: the contact point (in
    the middle of a disc-disc overlap; on the wall for a wall contact, so that the stress of a
    box at rest between frictionless walls is exactly the walls' stress);
    normal (k, 2): unit normal from body a to body b (for a wall: from the disc towards the
    wall); force (k, 2) [N per m]: the elastic force body b exerts on body a."""
    body_a: np.ndarray
    body_b: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    force: np.ndarray

    @property
    def contact_count(self) -> int:
        return int(self.body_a.shape[0])


@dataclass(frozen=True)
class Coordination:
    """Contacts per body. number: 2 C / N over all N bodies and their C body-body contacts (two
    bodies touching at several discs count once). mechanical: the same over the bodies left
    after the rattlers are removed, NaN when none is left. rattlers: the bodies removed, with
    fewer than ``minimum`` contacts (walls counted) once the other rattlers are gone."""
    number: float
    mechanical: float
    rattlers: np.ndarray


@dataclass(frozen=True)
class Fabric:
    """Fabric of the body-body contact normals: tensor (2, 2) = mean of n n^T (trace 1);
    anisotropy a = 2 (lambda_1 - lambda_2), 0 for isotropic and 2 when all normals are parallel;
    direction [rad] of the major principal axis, in [0, pi); contact_count used."""
    tensor: np.ndarray
    anisotropy: float
    direction: float
    contact_count: int


def _wall_rows(disc_pos, radius, disc_body, wall_id, overlap, fn, fs, normal):
    """Rows of wall contacts: n from the wall to the disc (``normal``), the force on the disc."""
    t = np.column_stack([normal[:, 1], -normal[:, 0]])
    force = fn[:, None] * normal + fs[:, None] * t
    point = disc_pos - (radius - overlap)[:, None] * normal  # on the wall
    return disc_body, np.asarray(wall_id, np.int64), point, -normal, force


def contact_forces(source, state=None) -> ContactForces:
    """All contacts of ``source`` (a Simulation) now: disc-disc contacts between
    different bodies, box-wall and segment-wall contacts (see the module docstring).
    ``state``: its ``world.state()`` of now, if already read."""
    world = source.world
    state = state or world.state()
    pos, radius = state["disc_position"], world.radius_np
    body = world.desc.disc_body.astype(np.int64)
    c = source.contacts()
    t = np.column_stack([-c.normal[:, 1], c.normal[:, 0]])
    rows = [(c.body_i, c.body_j, c.point, c.normal,
             c.shear_force[:, None] * t - c.normal_force[:, None] * c.normal)]
    w = source.wall_contacts()
    if w.contact_count:   # box walls -1..-4, segment s of the segment walls SEGMENT_BASE - s
        ids = np.where(w.wall < 4, -1 - w.wall, SEGMENT_BASE - (w.segment - 4))
        rows.append(_wall_rows(pos[w.disc], radius[w.disc], body[w.disc], ids, w.overlap,
                               w.normal_force, w.shear_force, w.normal))
    a, b, p, n, f = (np.concatenate(parts) for parts in zip(*rows))
    return ContactForces(body_a=a.astype(np.int64), body_b=b.astype(np.int64), point=p.reshape(-1, 2),
                         normal=n.reshape(-1, 2), force=f.reshape(-1, 2))


def stress(source, region=None, *, kinetic: bool = True) -> np.ndarray:
    """The average stress [Pa] (2, 2), compression positive, of the bodies whose centroids lie
    in ``region`` (x0, x1, y0, y1) [m] (default: the box now), over the region's area.

    Love-Weber, with the kinetic part:

        sigma = -(1/A) sum_p sum_(c of p) f_c (x_c - x_p)^T  +  (1/A) sum_p m_p v'_p v'_p^T

    with f_c the force on body p at contact point x_c, x_p its centroid, and v'_p its velocity
    less the region's mass-weighted mean (the kinetic part, left out with ``kinetic=False``).
    Over a whole box at rest it equals the walls' mean stresses; its off-diagonal parts differ
    by the bodies' unbalanced moments only."""
    world = source.world
    state = world.state()
    x0, x1, y0, y1 = region if region is not None else world.box()
    area = (x1 - x0) * (y1 - y0)
    if not (x1 > x0 and y1 > y0 and 0.0 < area < math.inf):  # an area too small for floats too
        raise ValueError(f"stress: region {region!r} must have x1 > x0 and y1 > y0 (an area > 0)")
    centre = state["body_position"]
    inside = (centre[:, 0] >= x0) & (centre[:, 0] <= x1) & (centre[:, 1] >= y0) & (centre[:, 1] <= y1)
    cf = contact_forces(source, state)
    sigma = np.zeros((2, 2))
    for side, sign in ((cf.body_a, 1.0), (cf.body_b, -1.0)):  # b feels -force
        keep = (side >= 0) & inside[np.maximum(side, 0)]
        arm = cf.point[keep] - centre[side[keep]]
        sigma -= sign * np.einsum("ki,kj->ij", cf.force[keep], arm)
    if kinetic and inside.any():
        m = world.desc.body_mass[inside]
        v = state["body_velocity"][inside]
        v = v - (m[:, None] * v).sum(axis=0) / m.sum()
        sigma += np.einsum("k,ki,kj->ij", m, v, v)
    return sigma / area


def coordination(source, *, minimum: int = 2) -> Coordination:
    """Contacts per body of ``source`` now (see ``Coordination``); a rattler has fewer than
    ``minimum`` contacts (2 in 2D: a body held by one contact carries no load)."""
    cf = contact_forces(source)
    return coordination_of(cf.body_a, cf.body_b, source.world.body_count, minimum=minimum)


def coordination_of(body_a, body_b, body_count: int, *, minimum: int = 2) -> Coordination:
    """``coordination`` from contact pairs (a body id, or a negative wall id, on each side)."""
    check_range("minimum", minimum, low=1, integer=True)
    a, b = np.asarray(body_a, np.int64), np.asarray(body_b, np.int64)
    bodies = (a >= 0) & (b >= 0) & (a != b)
    pairs = np.unique(np.sort(np.column_stack([a[bodies], b[bodies]]), axis=1), axis=0).reshape(-1, 2)
    on_wall = (a < 0) ^ (b < 0)
    walls = np.unique(np.column_stack([np.maximum(a, b), np.minimum(a, b)])[on_wall], axis=0).reshape(-1, 2)
    number = 2.0 * len(pairs) / body_count if body_count else float("nan")
    alive = np.ones(body_count, bool)
    wall_count = np.bincount(walls[:, 0], minlength=body_count) if len(walls) else np.zeros(body_count, np.int64)
    while True:
        live = pairs[alive[pairs[:, 0]] & alive[pairs[:, 1]]]
        count = np.bincount(live.ravel(), minlength=body_count) + wall_count
        drop = alive & (count < minimum)
        if not drop.any():
            break
        alive &= ~drop
    kept = int(alive.sum())
    mechanical = 2.0 * len(live) / kept if kept else float("nan")
    return Coordination(number=number, mechanical=mechanical, rattlers=np.flatnonzero(~alive))


def fabric(source) -> Fabric:
    """The fabric of the body-body contact normals of ``source`` now (see ``Fabric``)."""
    cf = contact_forces(source)
    keep = (cf.body_a >= 0) & (cf.body_b >= 0)
    return fabric_of(cf.normal[keep])


def fabric_of(normals) -> Fabric:
    """``fabric`` from unit normals (k, 2); each contact counts once, whatever its sign."""
    n = np.asarray(normals, np.float64).reshape(-1, 2)
    if n.shape[0] == 0:
        return Fabric(tensor=np.full((2, 2), np.nan), anisotropy=float("nan"), direction=float("nan"),
                      contact_count=0)
    tensor = np.einsum("ki,kj->ij", n, n) / n.shape[0]
    values, vectors = np.linalg.eigh(tensor)
    major = vectors[:, 1]
    return Fabric(tensor=tensor, anisotropy=float(2.0 * (values[1] - values[0])),
                  direction=float(np.arctan2(major[1], major[0]) % np.pi), contact_count=int(n.shape[0]))


@dataclass(frozen=True)
class Fields:
    """Coarse-grained fields on the grid points x (nx,) [m] and y (ny,) [m] (arrays indexed
    [iy, ix]): density [kg/m^3] (mass per area of the plane, per m of thickness), solid_fraction [-],
    velocity (ny, nx, 2) [m/s] (NaN where no mass is near), stress (ny, nx, 2, 2) [Pa],
    compression positive, contact and kinetic parts; width: the kernel's [m]."""
    x: np.ndarray
    y: np.ndarray
    density: np.ndarray
    solid_fraction: np.ndarray
    velocity: np.ndarray
    stress: np.ndarray
    width: float


#: Gauss-Legendre points and weights on [0, 1] for the kernel along a branch vector
_GAUSS_S = 0.5 + 0.5 * np.array([-math.sqrt(3 / 5), 0.0, math.sqrt(3 / 5)])
_GAUSS_W = np.array([5 / 18, 8 / 18, 5 / 18])


def _kernel(gx, gy, points, width):
    """phi(x_grid - p) of a 2D Gaussian of standard deviation ``width`` (unit integral), for
    grid points (ny, nx) and points (k, 2): shape (k, ny, nx)."""
    dx = gx[None, None, :] - points[:, 0, None, None]
    dy = gy[None, :, None] - points[:, 1, None, None]
    return np.exp(-(dx * dx + dy * dy) / (2 * width * width)) / (2 * math.pi * width * width)


def coarse_grain(source, cells=(20, 20), *, width=None, region=None) -> Fields:
    """Fields of ``source`` now on an nx x ny grid of points spanning ``region`` (x0, x1, y0,
    y1) [m] (default: the box), by a Gaussian kernel phi of standard deviation ``width`` [m]
    (default: the mean disc diameter): density rho = sum m_p phi(x - x_p), solid fraction
    sum A_p phi(x - x_p) (A_p the particle's true area), velocity = momentum / rho, and the
    stress (compression positive) = -sum_c f_c (x_c - x_p)^T int_0^1 phi(x - x_p - s (x_c -
    x_p)) ds over each contact's two branch halves (a wall contact: its one) plus the kinetic
    sum m_p v'_p v'_p^T phi(x - x_p), v'_p = v_p - v(x). Integrated over the plane, each field
    gives the sum it smooths (the stress: A x ``stress``, whose kinetic part takes the
    velocities against the region's mean instead). Cost: grid points x (bodies + 6 contacts)
    kernel values, held in memory at once."""
    world = source.world
    nx, ny = (int(check_range("cells", c, low=1, integer=True)) for c in cells)
    x0, x1, y0, y1 = region if region is not None else world.box()
    if not (x1 > x0 and y1 > y0 and 0.0 < (x1 - x0) * (y1 - y0) < math.inf):
        raise ValueError(f"coarse_grain: region {region!r} must have x1 > x0 and y1 > y0")
    w = float(check_range("width", width, low=0, low_open=True)) if width is not None \
        else float(2.0 * world.radius_np.mean())
    state = world.state()
    gx = np.linspace(x0, x1, nx) if nx > 1 else np.array([(x0 + x1) / 2])
    gy = np.linspace(y0, y1, ny) if ny > 1 else np.array([(y0 + y1) / 2])
    centre, vel = state["body_position"], state["body_velocity"]
    mass, area = world.desc.body_mass, world.desc.body_area
    phi = _kernel(gx, gy, centre, w)                                  # (B, ny, nx)
    rho = np.einsum("b,byx->yx", mass, phi)
    momentum = np.einsum("b,bi,byx->yxi", mass, vel, phi)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(rho[..., None] > 0, momentum / rho[..., None], np.nan)
    sigma = np.zeros((ny, nx, 2, 2))
    cf = contact_forces(source, state)
    for side, sign in ((cf.body_a, 1.0), (cf.body_b, -1.0)):
        keep = side >= 0
        base = centre[side[keep]]
        arm = cf.point[keep] - base
        f = sign * cf.force[keep]
        line = sum(wq * _kernel(gx, gy, base + sq * arm, w) for sq, wq in zip(_GAUSS_S, _GAUSS_W))
        sigma -= np.einsum("ki,kj,kyx->yxij", f, arm, line)
    # kinetic part, v' against the field at each point: sum m phi v v^T - rho v(x) v(x)^T
    vloc = np.nan_to_num(v)
    sigma += np.einsum("b,byx,bi,bj->yxij", mass, phi, vel, vel) - rho[..., None, None] * np.einsum(
        "yxi,yxj->yxij", vloc, vloc)
    return Fields(x=gx, y=gy, density=rho, solid_fraction=np.einsum("b,byx->yx", area, phi), velocity=v,
                  stress=sigma, width=w)
