"""The simulation a user drives: a world and its stepper behind one small object.

Owns: ``Simulation`` (build from a ``WorldDescription``, step by steps or by simulated time,
optionally lowering dt as contacts stiffen, report bodies, discs, contacts, wall loads, energy
and the unbalanced-force ratio as typed objects, move the walls, save to and load from a
checkpoint file). Units and signs: ``taichidem.engine.results``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from taichidem.engine import checkpoint, diagnostics
from taichidem.engine.results import (
    Bodies,
    Contacts,
    Discs,
    Energy,
    SegmentContacts,
    SegmentLoads,
    WallContacts,
    WallLoads,
)
from taichidem.engine.stepper import Stepper
from taichidem.engine.world import World
from taichidem.scene.segments import closest_points
from taichidem.scene.validate import check_range
from taichidem.scene.walls import WALL_NAMES, wall_gaps

#: the largest overlap a scene may start with, as a fraction of the smaller radius (disc pairs)
#: or of the disc's radius (walls): a spring compressed 10 % of a radius already throws the
#: bodies apart at a good fraction of the contact's own speed
MAX_START_OVERLAP = 0.1


class Simulation:
    """A world built from ``description`` and stepped in time.

    dt: time step [s] (default ``safety`` x the critical step, which must stay below 1); the
    critical step is that of the contacts at the start, so a scene whose contacts form later
    (a deposition, an impact) should pass ``adapt_dt=True``: ``run`` then lowers dt to ``safety``
    x the critical step of the contacts now every ``adapt_interval`` steps (as the biaxial
    protocol does). Further keyword options go to ``taichidem.engine.Stepper``
    (``max_radius``: the largest disc radius the run will hold, for a feed that inserts larger
    discs than the scene starts with; ``skin``: the Verlet margin [m], default 0.2 x the largest
    disc radius; ``mode``, ``parts``, ``allow_unstable_dt``). A scene whose discs start
    overlapping another body, a box wall or a segment wall by more than ``max_overlap`` x the
    radius (default ``MAX_START_OVERLAP``, 0.1; above 1 a centre may lie past a wall) is refused
    with ValueError naming the bodies. ``run(steps)`` or ``run(duration=...)`` advances; the
    report methods read the state now. Use it in a ``with`` block, or call ``destroy()``, to give its Taichi
    fields back (the next simulation of the same kind reuses them with kernels compiled).
    After that (or after a Taichi reset, ``ti.reset()``) every method that steps, reports or
    saves raises RuntimeError; the plain numbers ``time``, ``step_count``, ``dt`` and the
    ``description`` stay readable.
    """

    def __init__(self, description, *, dt=None, safety=0.5, adapt_dt=False, adapt_interval=500,
                 reserve=(0, 0), max_overlap=MAX_START_OVERLAP, **options):
        self.safety = check_range("safety", safety, low=0, high=1, low_open=True)
        self.adapt_dt = bool(adapt_dt)
        self.adapt_interval = check_range("adapt_interval", adapt_interval, low=1, integer=True)
        check_range("max_overlap", max_overlap, low=0)
        self.world = World(description, reserve=reserve)
        try:
            self.stepper = Stepper(self.world, dt=dt, safety=safety, **options)
            w, now = self.world, self.world.state()
            problem = overlap_problem(self.stepper, now["disc_position"], w.radius_np, w.desc.disc_body,
                                      0, max_overlap, walls=now["wall_position"])
            if problem:
                raise ValueError(f"Simulation: {problem} at the start: the contact would throw them apart "
                                 "far faster than the scene moves; place them apart (taichidem.sample."
                                 "free_positions), or pass a larger max_overlap if the scene is meant so")
        except BaseException:
            self.world.destroy()
            raise

    @classmethod
    def load(cls, path) -> Simulation:
        """The simulation saved at ``path`` (by ``save``), in exactly its saved state: it
        continues bit for bit as the saved run would have."""
        data = checkpoint.load(path)
        world, stepper = checkpoint.restore(data)
        self = cls.__new__(cls)
        self.world, self.stepper = world, stepper
        settings = checkpoint.meta_of(data).get("simulation", {})
        self.safety = settings.get("safety", 0.5)
        self.adapt_dt = settings.get("adapt_dt", False)
        self.adapt_interval = settings.get("adapt_interval", 500)
        return self

    def save(self, path, *, meta: dict | None = None) -> Path:
        """Write the whole state (description, bodies, walls, neighbour list, contact history,
        step, time) to ``path``, a plain numpy ``.npz`` file, atomically. ``meta``: a JSON-able
        dict kept with it (``taichidem.engine.checkpoint.meta_of``; its key "simulation" holds the
        time-step settings)."""
        self._live()
        settings = dict(safety=self.safety, adapt_dt=self.adapt_dt, adapt_interval=self.adapt_interval)
        return checkpoint.save(path, self.stepper, dict(meta or {}, simulation=settings))

    # -- time ---------------------------------------------------------------------------
    def run(self, steps: int | None = None, *, duration: float | None = None) -> None:
        """Advance ``steps`` steps, or as many as cover ``duration`` [s] of simulated time
        (the last step may end past it by less than one dt)."""
        self._live()
        if (steps is None) == (duration is None):
            raise ValueError("run: give steps or duration, not both")
        end, remaining = 0.0, 0
        if duration is not None:
            end = self.stepper.time + check_range("duration", duration, low=0)
        else:
            remaining = check_range("steps", steps, low=0, integer=True)
        while True:
            left = remaining if duration is None else int(np.ceil((end - self.stepper.time) / self.stepper.dt - 1e-9))
            if left <= 0:
                return
            chunk = min(left, self.adapt_interval) if self.adapt_dt else left
            self.stepper.run(chunk)
            if duration is None:
                remaining -= chunk
            if self.adapt_dt:
                self.stepper.dt = min(self.stepper.dt, self.safety * self.stepper.critical_dt())

    STOP_RULES = ("unbalanced", "kinetic", "duration", "steps")

    def run_until(self, *, unbalanced: float | None = None, kinetic: float | None = None,
                  duration: float | None = None, steps: int | None = None,
                  check_interval: int = 100) -> str:
        """Run until the first of these rules holds (PFC's ``model solve``), checked every
        ``check_interval`` steps (the first check after the first chunk): the unbalanced-force
        ratio (``unbalanced_ratio``: contacts, gravity and external forces) at or below
        ``unbalanced``; the kinetic energy at or below ``kinetic`` [J per m]; ``duration`` [s]
        of simulated time or ``steps`` steps from now (one of these two is required, so that the
        run ends). Returns the rule that stopped it: "unbalanced", "kinetic", "duration" or
        "steps"."""
        self._live()
        if duration is None and steps is None:
            raise ValueError("run_until: give duration= [s] or steps= as well, so that the run "
                             "ends if the other rules never hold")
        if unbalanced is not None:
            check_range("unbalanced", unbalanced, low=0, low_open=True)
        if kinetic is not None:
            check_range("kinetic", kinetic, low=0)
        check_range("check_interval", check_interval, low=1, integer=True)
        start_step, end = self.step_count, None
        if duration is not None:
            end = self.time + check_range("duration", duration, low=0)
        if steps is not None:
            steps = check_range("steps", steps, low=0, integer=True)
        while True:
            if steps is not None and self.step_count - start_step >= steps:
                return "steps"
            if end is not None and self.time >= end * (1 - 1e-12):
                return "duration"
            chunk = check_interval
            if steps is not None:
                chunk = min(chunk, start_step + steps - self.step_count)
            if end is not None:
                chunk = min(chunk, max(1, int(np.ceil((end - self.time) / self.dt - 1e-9))))
            self.run(chunk)  # the rules read the forces of a step taken, never stale ones
            if unbalanced is not None and self.unbalanced_ratio() <= unbalanced:
                return "unbalanced"
            if kinetic is not None and self.energy().kinetic <= kinetic:
                return "kinetic"

    @property
    def dt(self) -> float:
        """Time step [s]."""
        return self.stepper.dt

    @dt.setter
    def dt(self, value: float) -> None:
        self._live()
        self.stepper.dt = value

    @property
    def time(self) -> float:
        """Simulated time since the start [s]."""
        return self.stepper.time

    @property
    def step_count(self) -> int:
        return self.stepper.step_count

    @property
    def description(self):
        """The ``WorldDescription`` the simulation was built from (its initial state)."""
        return self.world.desc

    @property
    def effects(self):
        """The compile-time effects of the step (``taichidem.scene.Effects``)."""
        return self.world.effects

    def critical_dt(self) -> float:
        """The critical time step now [s] (min over bodies of sqrt(m/K) and sqrt(I/K_r))."""
        self._live()
        return self.stepper.critical_dt()

    # -- walls --------------------------------------------------------------------------
    def set_wall_velocity(self, velocity) -> None:
        """Wall velocities (4,) [m/s] along each wall's axis, world sign (left, right, bottom,
        top); the walls keep them until changed."""
        self._live()
        self.stepper.set_wall_velocity(velocity)

    def set_segment_motion(self, *, pivot=None, angle=None, velocity=None, spin=None) -> None:
        """Segment walls' pivots (W, 2) [m], angles (W,) [rad], pivot velocities (W, 2) [m/s]
        and spins (W,) [rad/s], in the order of the description's ``segment_walls``; those not
        given keep their values."""
        world = self._live()
        world.set_segment_motion(pivot=pivot, angle=angle, velocity=velocity, spin=spin)
        st = world.segment_state()
        wall_of = world.segments["wall"]
        reach = np.hypot(*(st["segments"] - st["pivot"][wall_of][:, None, :]).transpose(2, 0, 1)).max(axis=1)
        speed = np.hypot(*st["velocity"].T)[wall_of] + np.abs(st["spin"])[wall_of] * reach
        self.stepper.checks.boundary(float(speed.max()), "a segment wall")

    def set_body_motion(self, bodies, *, velocity=None, spin=None) -> None:
        """Set the velocity (k, 2) or (2,) [m/s] and/or spin (k,) or scalar [rad/s] of the bodies
        with indices ``bodies``: a kinematic body keeps them (a prescribed path is a sequence of
        such settings between runs), a free one starts from them."""
        world = self._live()
        given = np.atleast_1d(np.asarray(bodies))
        if given.ndim > 1 or (given.size and given.dtype.kind not in "iu"):   # 0.7 is not body 0
            raise ValueError(f"bodies {given.tolist()}: give integer body indices in "
                             f"[0, {world.body_count - 1}]")
        idx = given.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= world.body_count):
            raise ValueError(f"bodies {idx.tolist()} out of range [0, {world.body_count - 1}]")
        given_values = {}
        for name, value, shape in (("velocity", velocity, (idx.size, 2)), ("spin", spin, (idx.size,))):
            if value is None:
                continue
            try:
                given_values[name] = np.broadcast_to(np.asarray(value, np.float64), shape)
            except (ValueError, TypeError):
                raise ValueError(f"{name}: give {'(k, 2) or (2,)' if name == 'velocity' else '(k,) or a scalar'} "
                                 f"values for the {idx.size} bodies, got {np.shape(value)}") from None
            if not np.all(np.isfinite(given_values[name])):
                raise ValueError(f"{name}: every value must be finite")
        if "spin" in given_values and not self.effects.rotation and np.any(given_values["spin"] != 0):
            raise ValueError("spin: the bodies of this scene cannot turn; build it with "
                             "finalize(effects={'rotation': True})")
        now = world.state()
        update = {}
        for name, value in given_values.items():
            field = now[f"body_{name}"]
            field[idx] = value
            update[f"body_{name}"] = field
        world.set_state(update)

    def insert(self, bodies, *, max_overlap: float = 0.0) -> np.ndarray:
        """Add bodies to the running scene (a hopper fed from above) without recompiling:
        ``bodies`` is a ``WorldBuilder`` with the scene's materials (or a ``WorldDescription``
        of them), its bodies at their entry positions and velocities. Refused with ValueError,
        nothing added, if a new disc overlaps a disc of another body (present or new) by more
        than ``max_overlap`` x the smaller radius, or a box or segment wall by more than
        ``max_overlap`` x its radius (default 0: no overlap at all; see
        ``taichidem.sample.free_positions`` for clear places), if it is larger than the largest
        disc the stepper's grid was made for, or if the scene cannot hold them (build it with
        ``reserve=(bodies, discs)``). Returns the new bodies' indices. The step is lowered to
        ``safety`` x the critical step if the new bodies need it."""
        world = self._live()
        check_range("max_overlap", max_overlap, low=0, high=1)
        part = bodies.finalize(walls=world.desc.walls) if hasattr(bodies, "finalize") else bodies
        part.validate()
        r_max = self.stepper._r_max
        if float(part.disc_radius.max()) > r_max:
            raise ValueError(f"insert: disc radius {float(part.disc_radius.max()):.4g} m exceeds the "
                             f"largest radius {r_max:.4g} m this simulation's grid was made for; "
                             f"build it with max_radius= the largest radius the feed will insert")
        now = world.state()
        xy = np.concatenate([now["disc_position"], part._placed()[0]])
        r = np.concatenate([world.radius_np, part.disc_radius])
        body = np.concatenate([world.desc.disc_body, part.disc_body + world.body_count])
        problem = overlap_problem(self.stepper, xy, r, body, world.disc_count, max_overlap,
                                  body_offset=world.body_count, walls=now["wall_position"])
        if problem:
            raise ValueError(f"insert: new {problem}; nothing was inserted")
        b0 = world.body_count
        world.append(part)
        self.stepper.parts = self.stepper._partition(self.stepper.parts if self.stepper.mode == "parts" else None)
        self.stepper.rebuild()  # the list, wall candidates and near segments take in the new discs
        crit = self.stepper.critical_dt()
        if self.stepper.dt > crit:
            self.stepper.dt = self.safety * crit
        return np.arange(b0, world.body_count)

    def set_local_damping(self, alpha: float) -> None:
        """PFC local damping coefficient in [0, 1) from now on (e.g. damped to fill a hopper,
        undamped to discharge it); the scene must have been built with local damping (or
        ``finalize(effects={'local_damping': True})``)."""
        self._live().set_local_damping(alpha)

    def set_external_load(self, force, torque=None) -> None:
        """External force (B, 2) [N per m] and torque (B,) [N m per m] on every body (a scene
        built with them, or with ``finalize(effects={'external': True})``), kept until changed."""
        self._live().set_external_load(force, torque)

    # -- reports ------------------------------------------------------------------------
    def segment_loads(self) -> SegmentLoads:
        self._live()
        return self.stepper.segment_loads()

    def segment_contacts(self) -> SegmentContacts:
        self._live()
        return self.stepper.segment_contacts()

    segment_loads.__doc__ = SegmentLoads.__doc__
    segment_contacts.__doc__ = SegmentContacts.__doc__

    def bodies(self) -> Bodies:
        s = self._live().state()
        return Bodies(position=s["body_position"], angle=s["body_angle"],
                      velocity=s["body_velocity"], spin=s["body_spin"])

    def discs(self) -> Discs:
        s = self._live().state()
        return Discs(position=s["disc_position"], radius=self.world.radius_np.copy(),
                     body=self.world.desc.disc_body.astype(np.int64), force=s["disc_force"])

    def unbalanced_ratio(self) -> float:
        """PFC's equilibrium ratio now: mean |unbalanced body force| (contacts and gravity) over
        the mean contact normal force; a packing at rest is below about 1e-2."""
        self._live()
        return diagnostics.unbalanced_ratio(self.stepper)

    def contacts(self) -> Contacts:
        self._live()
        return self.stepper.contacts()

    def wall_contacts(self) -> WallContacts:
        self._live()
        return self.stepper.wall_contacts()

    def wall_loads(self) -> WallLoads:
        self._live()
        return self.stepper.wall_loads()

    def energy(self) -> Energy:
        self._live()
        return self.stepper.energy()

    def box(self) -> tuple[float, float, float, float]:
        """Wall positions now (x_left, x_right, y_bottom, y_top) [m]."""
        return self._live().box()

    bodies.__doc__ = Bodies.__doc__
    discs.__doc__ = Discs.__doc__
    contacts.__doc__ = Contacts.__doc__
    wall_contacts.__doc__ = WallContacts.__doc__
    wall_loads.__doc__ = WallLoads.__doc__
    energy.__doc__ = Energy.__doc__

    # -- lifetime -----------------------------------------------------------------------
    @property
    def alive(self) -> bool:
        """True until ``destroy()`` (and while the Taichi runtime it was built in runs)."""
        return self.stepper.alive

    def _live(self) -> World:
        """The world, or RuntimeError if this simulation was destroyed (``destroy()``, the end
        of its ``with`` block) or the Taichi runtime was reset since it was built."""
        try:
            self.stepper._live()
        except RuntimeError as exc:
            raise RuntimeError(f"this Simulation can no longer be used ({exc}); build a new "
                               "Simulation, or Simulation.load a saved one") from None
        return self.world

    def destroy(self) -> None:
        """Give the Taichi fields back; the object is unusable afterwards."""
        self.stepper.destroy()
        self.world.destroy()

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        if self.world.alive:
            self.destroy()


def overlap_problem(stepper, xy, r, body, first, max_overlap, *, body_offset=0, walls) -> str | None:
    """The worst overlap of the discs ``first:`` (centres ``xy``, radii ``r``, bodies ``body``,
    all discs of the scene) with a disc of another body, a box wall (positions ``walls``: x
    left, x right, y bottom, y top) or a segment wall beyond ``max_overlap`` x the radius, as a
    sentence ("body 3 overlaps body 7 by ..."), or None. Bodies are named minus ``body_offset``
    when they are from ``first:``."""
    from scipy.spatial import cKDTree
    new_xy, new_r, new_body = xy[first:], r[first:], body[first:] - body_offset
    worst, said = 1e-9, None   # beyond max_overlap by more than rounding
    pairs = cKDTree(xy).query_pairs(2 * float(r.max()), output_type="ndarray")
    if pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        keep = (np.maximum(i, j) >= first) & (body[i] != body[j])
        i, j = i[keep], j[keep]
        small = np.minimum(r[i], r[j])
        overlap = r[i] + r[j] - np.hypot(*(xy[i] - xy[j]).T)
        excess = overlap / small - max_overlap
        if excess.size and excess.max() > worst:
            k = int(np.argmax(excess))
            worst = excess[k]
            a, b = max(i[k], j[k]), min(i[k], j[k])
            said = (f"body {int(body[a]) - (body_offset if a >= first else 0)} overlaps body "
                    f"{int(body[b]) - (body_offset if b >= first else 0)} by {overlap[k]:.4g} m "
                    f"({overlap[k] / small[k]:.3g} x the smaller radius)")
    gaps = wall_gaps(new_xy, walls)
    excess = (new_r[:, None] - gaps) / new_r[:, None] - max_overlap
    if excess.size and excess.max() > worst:
        k, wl = (int(i) for i in np.unravel_index(int(np.argmax(excess)), excess.shape))
        worst = excess[k, wl]
        said = (f"body {int(new_body[k])} overlaps the {WALL_NAMES[wl]} wall by "
                f"{new_r[k] - gaps[k, wl]:.4g} m ({(new_r[k] - gaps[k, wl]) / new_r[k]:.3g} x its radius)")
    if stepper.world.desc.segment_walls:
        seg = stepper.segment_loads().segments
        fl = stepper.world.segments
        p, _ = closest_points(new_xy, seg[:, 0], seg[:, 1], fl["prev"], fl["next"])
        gap = np.hypot(*(new_xy[:, None, :] - p).transpose(2, 0, 1)).min(axis=1)
        excess = (new_r - gap) / new_r - max_overlap
        if excess.max() > worst:
            k = int(np.argmax(excess))
            said = (f"body {int(new_body[k])} has a disc whose centre lies {gap[k]:.4g} m from a "
                    f"segment wall, inside its radius {new_r[k]:.4g} m "
                    f"({(new_r[k] - gap[k]) / new_r[k]:.3g} x the radius)")
    return None if said is None else f"{said}, more than max_overlap={max_overlap:g}"
