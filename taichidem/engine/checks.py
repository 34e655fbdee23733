"""The step's own checks, Python side: what the kernels flag becomes an error or a warning.

Owns: ``TUNNELLING_FRACTION`` and ``speed_limit`` (the tunnelling limit of a simulation),
``overlap_problem`` (the worst overlap of a scene's start or of an insert), and
``StepChecks`` (one per simulation: it arms the kernels' flags, turns a non-finite pose into
``SimulationError`` naming the step and the body - through the run guard when one is set, so
that the last good state is written - and gives each warning once: a body past the tunnelling
limit, a boundary set past it (``TunnellingWarning``), discs outside the contact grid
(``DomainWarning``), a wall's servo (a box wall's stress servo, a segment wall's force servo)
at its speed cap in at least ``SATURATION_SHARE`` of ``SATURATION_WINDOW`` steps holding its target
(``ServoWarning``, once per wall and setting)). The
kernels' side, and why a sum of poses is the test: ``taichidem.engine.step``.
"""
from __future__ import annotations

import warnings

import numpy as np

from taichidem.engine import fields, walls
from taichidem.engine.errors import DomainWarning, ServoWarning, SimulationError, TunnellingWarning
from taichidem.engine.world import BOX_WALLS
from taichidem.scene.segments import closest_points
from taichidem.scene.walls import WALL_NAMES, wall_gaps

#: a body moving more than this fraction of the smallest radius per step is warned about once
#: (``speed_limit``): at 0.1 an elastic impact at dt = 0.5 x the critical step already
#: overlaps by ~0.2 r, past where a linear spring models a contact
TUNNELLING_FRACTION = 0.1
#: a servo wall (box or segment) at its speed cap in this share of its last SATURATION_WINDOW
#: steps in contact is warned about: it cannot follow its target (a healthy servo reaches the cap only
#: for the first steps of a contact, while it closes a large error)
SATURATION_SHARE, SATURATION_WINDOW = 0.5, 1000


def speed_limit(sim) -> float:
    """The tunnelling limit [m/s]: ``TUNNELLING_FRACTION`` x the smallest disc radius / dt. A
    body faster than this moves more than that fraction of a radius per step, so its contacts
    overlap far more than the contact law is valid for, and at a few times it bodies pass
    through each other unseen."""
    return TUNNELLING_FRACTION * float(sim.world.radius_np.min()) / sim.state.dt


def _warn_tunnelling(sim, head: str, limit: float) -> None:
    """One TunnellingWarning, ``head`` saying what moves how fast ("a wall at 2000 m/s is")."""
    warnings.warn(TunnellingWarning(
        f"{head} past the tunnelling limit {limit:.4g} m/s "
        f"({TUNNELLING_FRACTION:g} x the smallest radius {float(sim.world.radius_np.min()):.4g} m "
        f"per dt {sim.dt:.4g} s): its contacts are not resolved and it may pass through the "
        "bodies it meets; lower dt or the speed (warned once per simulation)"), stacklevel=5)


class StepChecks:
    """The checks of one simulation: the kernels' flags armed, each warning given once."""

    def __init__(self, sim):
        self.sim = sim
        self.warned_fast = self.warned_boundary = False
        self.outside_warned = 0
        slot = sim.slot
        nw = sim.world.wall_count
        self.servo_window = np.zeros((nw, 2), np.int64)   # steps holding its target, at the cap
        self.servo_warned = np.zeros(nw, bool)
        self._servo_counts = np.zeros(2 * nw, np.int32)
        walls.take_servo_counts(slot, self._servo_counts)   # a reused slot's counts
        slot.bad_body[None] = fields.NO_BODY
        slot.speed_limit2[None] = np.inf
        slot.fast_body[None] = fields.NO_BODY

    def set_speed_limit(self) -> None:
        """Arm the kernels' speed test at the limit for the dt now (off once warned)."""
        limit = np.inf if self.warned_fast else speed_limit(self.sim)
        self.sim.slot.speed_limit2[None] = limit * limit
        self.sim.slot.fast_body[None] = fields.NO_BODY

    def boundary(self, speed: float, what: str) -> None:
        """A boundary (``what``: "a wall", "a segment wall", ...) set to move at ``speed`` [m/s]."""
        limit = speed_limit(self.sim)
        if speed > limit and not self.warned_boundary:
            self.warned_boundary = True
            _warn_tunnelling(self.sim, f"{what} at {speed:.4g} m/s is", limit)

    def fast_body(self) -> None:
        """The step flagged a body past the tunnelling limit: warn once, then stop testing."""
        st = self.sim
        b = st.world.layout.body_out(int(st.slot.fast_body[None]))   # the user's index
        v = st.world.state()["body_velocity"][b]
        self.warned_fast = True
        limit = speed_limit(st)
        self.set_speed_limit()
        _warn_tunnelling(st, f"step {st.step_count}: body {b} moves at {float(np.hypot(*v)):.4g} m/s,", limit)

    def non_finite(self) -> None:
        """The step flagged a non-finite pose: SimulationError naming the step and the body."""
        st = self.sim
        b = st.world.layout.body_out(int(st.slot.bad_body[None]))   # the user's index
        st.slot.bad_body[None] = fields.NO_BODY  # the state stays as it is: a next run stops again
        now = st.world.state()
        x, v, om = now["body_position"][b], now["body_velocity"][b], float(now["body_spin"][b])
        message = (f"step {st.step_count}: body {b} has a non-finite pose (x={x.tolist()}, "
                   f"v={v.tolist()}, omega={om}); typical causes: a dt above the critical step "
                   f"({st.dt:.4g} s now), overlaps far past the radii, forces or speeds set too large")
        if st.guard is not None:  # it writes its last good state and raises
            st.guard.fail(st, message, b, "non-finite pose")
        raise SimulationError(message, step=st.step_count, body=b, quantity="non-finite pose")

    def servo_saturation(self) -> None:
        """Add the servo counts of the steps just run; warn once (per wall, until its servo is
        set again) where a servo was at its speed cap in SATURATION_SHARE of a window of
        SATURATION_WINDOW steps holding its target."""
        sim = self.sim
        world = sim.world
        f, i = world.control
        if not np.any(i[:, 0] == 1):
            return   # no servo on: no count to read
        walls.take_servo_counts(sim.slot, self._servo_counts)
        self.servo_window += self._servo_counts.reshape(-1, 2)
        for w in np.flatnonzero(self.servo_window[:, 0] >= SATURATION_WINDOW):
            steps, capped = (int(v) for v in self.servo_window[w])
            self.servo_window[w] = 0
            if capped < SATURATION_SHARE * steps or self.servo_warned[w]:
                continue
            self.servo_warned[w] = True
            target, speed = float(f[w, 0]), float(f[w, 3])
            if w < BOX_WALLS:
                head, what = f"the {WALL_NAMES[w]} wall: its stress servo", f"{target:.4g} Pa"
                fix = "raise WallControl.velocity_max, in the biaxial test BiaxialSpec.velocity_max"
            else:
                k = w - BOX_WALLS
                name = world.desc.segment_walls[k].name
                head = f"segment wall {k}{f' ({name!r})' if name else ''}: its force servo"
                what, fix = f"{target:.4g} N/m", f"raise it: set_segment_servo({k}, speed=...)"
            warnings.warn(ServoWarning(
                f"step {sim.step_count}: {head} ran at its speed cap {speed:.4g} m/s in {capped} of its "
                f"last {steps} steps holding its target: it cannot hold its target {what} at that speed "
                f"({fix}; warned once per wall and setting)"), stacklevel=4)

    def servo_changed(self, walls_set) -> None:
        """The servos of ``walls_set`` (wall indices) were set again: their windows start anew
        and they may be warned about again."""
        walls.take_servo_counts(self.sim.slot, self._servo_counts)
        self.servo_window += self._servo_counts.reshape(-1, 2)
        for w in walls_set:
            self.servo_window[w] = 0
            self.servo_warned[w] = False

    def after_rebuild(self) -> None:
        """A rebuild counted the discs outside the grid: warn when the count grew."""
        st = self.sim
        outside = int(st.slot.outside_count[None])
        if outside > self.outside_warned:
            self.outside_warned = outside
            (ox, oy), h = st.grid_origin, st.cell_size
            warnings.warn(DomainWarning(
                f"step {st.step_count}: {outside} disc(s) outside the scene's domain (the box as "
                f"built, {ox:.4g}..{ox + st.grid_nx * h:.4g} m x {oy:.4g}..{oy + st.grid_ny * h:.4g} m "
                "with its margin): they left the box (Simulation.outside_count; warned when the "
                "count grows)"), stacklevel=4)


def overlap_problem(sim, xy, r, body, first, max_overlap, *, body_offset=0, walls) -> str | None:
    """The worst overlap of the discs ``first:`` (centres ``xy``, radii ``r``, bodies ``body``,
    all discs of the scene) with a disc of another body, a box wall (positions ``walls``: x
    left, x right, y bottom, y top) or a segment wall beyond ``max_overlap`` x the radius, as a
    sentence ("body 3 overlaps body 7 by ..."), or None. Bodies are named minus ``body_offset``
    when they are from ``first:``. In a periodic cell there are no walls, and pairs are taken
    across its boundaries as if its Lees-Edwards shift were 0 (exact at the start of a run)."""
    from scipy.spatial import cKDTree
    new_xy, new_r, new_body = xy[first:], r[first:], body[first:] - body_offset
    worst, said = 1e-9, None   # beyond max_overlap by more than rounding
    periodic = sim.world.effects.periodic
    box = None
    if periodic:
        f = sim.world.cell_values()
        box = f[2:4]
        xy = np.mod(xy - f[0:2], box)
        xy = np.where(xy >= box, 0.0, xy)   # mod can round up to the box size itself
    pairs = cKDTree(xy, boxsize=box).query_pairs(2 * float(r.max()), output_type="ndarray")
    if pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        keep = (np.maximum(i, j) >= first) & (body[i] != body[j])
        i, j = i[keep], j[keep]
        small = np.minimum(r[i], r[j])
        d = xy[i] - xy[j]
        if box is not None:
            d -= box * np.round(d / box)
        overlap = r[i] + r[j] - np.hypot(*d.T)
        excess = overlap / small - max_overlap
        if excess.size and excess.max() > worst:
            k = int(np.argmax(excess))
            worst = excess[k]
            a, b = max(i[k], j[k]), min(i[k], j[k])
            said = (f"body {int(body[a]) - (body_offset if a >= first else 0)} overlaps body "
                    f"{int(body[b]) - (body_offset if b >= first else 0)} by {overlap[k]:.4g} m "
                    f"({overlap[k] / small[k]:.3g} x the smaller radius)")
    if periodic:
        return said
    gaps = wall_gaps(new_xy, walls)
    excess = (new_r[:, None] - gaps) / new_r[:, None] - max_overlap
    if excess.size and excess.max() > worst:
        k, wl = (int(i) for i in np.unravel_index(int(np.argmax(excess)), excess.shape))
        worst = excess[k, wl]
        said = (f"body {int(new_body[k])} overlaps the {WALL_NAMES[wl]} wall by "
                f"{new_r[k] - gaps[k, wl]:.4g} m ({(new_r[k] - gaps[k, wl]) / new_r[k]:.3g} x its radius)")
    if sim.world.desc.segment_walls:
        seg = sim.wall_loads().segments[BOX_WALLS:]
        fl = sim.world.segments
        prev, nxt = (np.where(fl[k][BOX_WALLS:] >= 0, fl[k][BOX_WALLS:] - BOX_WALLS, -1) for k in ("prev", "next"))
        p, _ = closest_points(new_xy, seg[:, 0], seg[:, 1], prev, nxt)
        gap = np.hypot(*(new_xy[:, None, :] - p).transpose(2, 0, 1)).min(axis=1)
        excess = (new_r - gap) / new_r - max_overlap
        if excess.max() > worst:
            k = int(np.argmax(excess))
            said = (f"body {int(new_body[k])} has a disc whose centre lies {gap[k]:.4g} m from a "
                    f"segment wall, inside its radius {new_r[k]:.4g} m "
                    f"({(new_r[k] - gap[k]) / new_r[k]:.3g} x the radius)")
    return None if said is None else f"{said}, more than max_overlap={max_overlap:g}"
