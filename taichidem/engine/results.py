"""What a simulation reports, as small typed objects of numpy arrays with their units.

Owns: ``Bodies`` and ``Discs`` (the state of each), ``Contacts`` (disc-disc contacts now),
``WallContacts`` (disc-wall contacts now), ``WallLoads`` (per-wall sums the step keeps),
``Energy``. Conventions (docs/physics.md): SI units;
the model is 2D with unit thickness, so a force is [N] per 1 m of thickness, an energy [J] per
1 m; walls are indexed 0..3 = left, right, bottom, top; a normal force is positive in
compression (contacts never pull: an overlap of zero or less is no contact).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Bodies:
    """Body state now, indexed by body (a clump is one row; ``Discs`` is indexed by disc, and
    ``Discs.body`` maps a disc to its body). position: centroid (body_count, 2) [m]; angle
    (body_count,) [rad], counter-clockwise; velocity (body_count, 2) [m/s]; spin: angular
    velocity (body_count,) [rad/s], counter-clockwise positive; force: the contact force on the
    body in the last step (body_count, 2) [N per m], the sum of its discs' ``Discs.force``.
    Velocities are the leapfrog step's, half a step behind the positions."""
    position: np.ndarray
    angle: np.ndarray
    velocity: np.ndarray
    spin: np.ndarray
    force: np.ndarray

    @property
    def body_count(self) -> int:
        return int(self.angle.shape[0])


@dataclass(frozen=True)
class Discs:
    """Disc state now, indexed by disc: in a scene of clumps a disc index is not a body index
    (``body`` maps one to the other; ``Bodies`` has the per-body numbers). position: centre
    (disc_count, 2) [m] (from its body's pose); radius (disc_count,) [m]; body: the body each
    disc belongs to (int64); force: the sum of the contact forces on the disc in the last step
    (disc_count, 2) [N]."""
    position: np.ndarray
    radius: np.ndarray
    body: np.ndarray
    force: np.ndarray

    @property
    def disc_count(self) -> int:
        return int(self.radius.shape[0])


@dataclass(frozen=True)
class Contacts:
    """Disc-disc contacts now, each touching pair once (``disc_i < disc_j``); two discs of one
    clump, or of two kinematic bodies, are never a contact.

    disc_i, disc_j: disc indices, shape (contact_count,) int64. body_i, body_j: their bodies.
    normal: unit normal from disc i to disc j, shape (contact_count, 2).
    overlap: r_i + r_j - distance [m] (> 0). normal_force: kn x overlap [N], the elastic part
    (the dashpot of viscous damping is not included). shear_force: the shear spring's force [N]
    along the tangent (zero without friction). kn, ks: contact stiffnesses [N/m].
    point: contact point, shape (contact_count, 2) [m], in the middle of the overlap.
    """
    disc_i: np.ndarray
    disc_j: np.ndarray
    body_i: np.ndarray
    body_j: np.ndarray
    normal: np.ndarray
    overlap: np.ndarray
    normal_force: np.ndarray
    shear_force: np.ndarray
    kn: np.ndarray
    ks: np.ndarray
    point: np.ndarray

    @property
    def contact_count(self) -> int:
        return int(self.disc_i.shape[0])


@dataclass(frozen=True)
class WallContacts:
    """Disc-wall contacts now. disc, wall: indices, shape (contact_count,) int64 (wall 0..3 =
    left, right, bottom, top). overlap [m] (> 0), normal_force = kn x overlap [N] (pushing the
    wall outwards), kn, ks [N/m], shear_force: the wall shear spring's force [N] (zero without
    wall friction)."""
    disc: np.ndarray
    wall: np.ndarray
    overlap: np.ndarray
    normal_force: np.ndarray
    kn: np.ndarray
    ks: np.ndarray
    shear_force: np.ndarray

    @property
    def contact_count(self) -> int:
        return int(self.disc.shape[0])


@dataclass(frozen=True)
class WallLoads:
    """Per-wall sums of the last step, shape (4,) each, walls left, right, bottom, top.

    force: total normal force the discs press on the wall with [N per m], positive outwards
    (compression), elastic and dashpot parts. stiffness: summed normal stiffness of its contacts
    [N/m] (the servo's K_c). contact_count: its disc contacts (int64). position: wall position
    along its axis [m] (x for left/right, y for bottom/top). velocity: wall velocity along its axis
    [m/s], world sign (the left wall moving right is positive).
    """
    force: np.ndarray
    stiffness: np.ndarray
    contact_count: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True)
class Energy:
    """Energies now [J per m]: kinetic (translation + rotation), elastic (normal and shear
    springs, disc-disc and disc-wall), potential = -sum m (g . x) (gravitational, zero at the
    origin; 0 without gravity), total = kinetic + elastic + potential. The kinetic energy uses the
    velocities the leapfrog step keeps, which lag the positions by half a step."""
    kinetic: float
    kinetic_translation: float
    kinetic_rotation: float
    elastic: float
    potential: float
    total: float


@dataclass(frozen=True)
class SegmentLoads:
    """Per segment wall (in the order of ``WorldDescription.segment_walls``), after the last step.

    force: (W, 2) force the discs exert on the wall [N per m] (normal and shear, with dashpots).
    torque: (W,) their moment about the wall's pivot [N m per m], counter-clockwise positive.
    contact_count: (W,) disc contacts (int64). pivot: (W, 2) [m] and angle: (W,) [rad, from the
    start] of each wall now; velocity: (W, 2) [m/s] of its pivot; spin: (W,) [rad/s].
    segments: (S, 2, 2) the end points of every segment now [m].
    """
    force: np.ndarray
    torque: np.ndarray
    contact_count: np.ndarray
    pivot: np.ndarray
    angle: np.ndarray
    velocity: np.ndarray
    spin: np.ndarray
    segments: np.ndarray


@dataclass(frozen=True)
class SegmentContacts:
    """Disc-segment contacts of the last step: disc and segment index (int64), overlap [m],
    unit normal from the wall to the disc centre (k, 2), contact point (k, 2) [m], force on the
    disc (k, 2) [N] (normal and shear, dashpots included), elastic normal force kn x overlap [N],
    kn, ks [N/m], shear spring force [N] (0 without segment shear)."""
    disc: np.ndarray
    segment: np.ndarray
    overlap: np.ndarray
    normal: np.ndarray
    point: np.ndarray
    force: np.ndarray
    normal_force: np.ndarray
    kn: np.ndarray
    ks: np.ndarray
    shear_force: np.ndarray

    @property
    def contact_count(self) -> int:
        return int(self.disc.shape[0])
