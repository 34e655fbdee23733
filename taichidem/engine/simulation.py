"""The simulation: the one handle on a running scene - a model built once, the state it owns,
and the step that advances it.

Owns: ``Simulation`` - built from a ``WorldDescription`` (the model: ``world``, a
``taichidem.engine.world.World`` in a slot of Taichi fields; the state: ``state``, a
``taichidem.engine.state.State``), it owns the grid set-up, rebuilds of the neighbour list when
the skin is used up, the launch mode, the time step with its critical-step check (optionally
lowered as contacts stiffen), the run guard hook and the wall controller (``WallControl``) the
step applies itself; it reports bodies, discs, contacts, wall loads, energy and the
unbalanced-force ratio as typed objects (``taichidem.engine.results``; computed by
``taichidem.engine.diagnostics``), moves walls and bodies, inserts bodies, and saves to and
loads from a checkpoint file. The library (protocols, studies, records, pictures), the apps and
a user's script all drive a run through it. What the step's own checks flag becomes an error or
a warning in ``taichidem.engine.checks``; the launch modes and the small kernels that write the
settings into the slot are ``taichidem.engine.settings``.

Over 500 lines because every public method of a run lives on the one handle; each is a few
lines that call the module doing the work.
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from taichidem.engine import cell, checkpoint, checks, diagnostics, fields, neighbors, order, settings, step, walls
from taichidem.engine.control import WallControl
from taichidem.engine.errors import SimulationError
from taichidem.engine.results import (
    Bodies,
    CellState,
    Contacts,
    Discs,
    Energy,
    WallContacts,
    WallLoads,
)
from taichidem.engine.runtime import runtime_info
from taichidem.engine.state import State
from taichidem.engine.state import shrink as shrink_state
from taichidem.engine.world import BOX_WALLS, World, default_control, grid_shape, unpack_walls
from taichidem.scene.validate import check_range

__all__ = ["MAX_START_OVERLAP", "Simulation", "WallControl"]

#: the largest overlap a scene may start with, as a fraction of the smaller radius (disc pairs)
#: or of the disc's radius (walls): a spring compressed 10 % of a radius already throws the
#: bodies apart at a good fraction of the contact's own speed
MAX_START_OVERLAP = 0.1

#: neighbour rebuilds between two looks at the fields' order (``reorder_every``); they are
#: re-sorted along the contact grid when more than ``REORDER_FAR_SHARE`` of the bodies sit
#: farther than ``REORDER_FAR_ROWS`` rows of grid cells (in bodies) from their sorted place:
#: a sweep then still finds its neighbours within a few rows, in cache (docs/performance.md,
#: "Memory order"); a sample sorted by its builder (``finalize(spatial_sort=True)``: the same
#: order in rows of the default cells, from its lowest body) is within that
REORDER_EVERY = 20
REORDER_FAR_SHARE = 0.1
REORDER_FAR_ROWS = 4

# The step kernels: plain functions of the slot, compiled once per slot.
_RUN_SERIAL = step.run_serial
_RUN_PARTS = step.run_parts
_RUN_PARALLEL = step.run_parallel


class Simulation:
    """A world built from ``description`` and stepped in time.

    dt: time step [s] (default ``safety`` x the critical step, which must stay below 1, and
    with damped contacts at most the step that resolves each by enough steps to keep its
    restitution within 0.5 %, ``diagnostics.damped_contact_step``; a larger dt given is warned
    about with the error it may cause; a dt above the critical step is refused unless
    ``allow_unstable_dt``, as the accuracy study needs to find where it breaks). The critical
    step is that of the contacts at the start, so a scene whose contacts form later (a
    deposition, an impact) should pass ``adapt_dt=True``: ``run`` then lowers dt to ``safety``
    x the critical step of the contacts now every ``adapt_interval`` steps (as the biaxial
    protocol does).

    reserve: (bodies, discs) the scene must be able to hold for ``insert``. max_radius [m]: the
    largest disc radius the run will hold (default: the largest of the scene; give the largest
    radius a feed will insert): it sizes the contact grid and the default skin. skin [m]:
    Verlet skin (default 0.2 x the largest disc radius). mode: "serial", "parts" or "parallel"
    (``taichidem.engine.settings``); default "serial" on the CPU, "parallel" elsewhere. parts:
    pieces of the "parts" mode (default: the thread count, at most fields.MAX_PARTS); results
    depend on the number of parts, never on the number of threads. reorder_every: every so many
    neighbour rebuilds the bodies are re-sorted in memory along the contact grid's cells if a
    share ``REORDER_FAR_SHARE`` of them has strayed from it, so that a flowing scene keeps a
    sweep over the discs in memory order (default ``REORDER_EVERY``; 0: never; ``reorder()``
    re-sorts now). The order is a function of the state (the same run re-sorts at the same steps,
    with the same bytes); every index the simulation takes or reports stays the user's.

    A scene whose discs start overlapping another body, a box wall or a segment wall by more
    than ``max_overlap`` x the radius (default ``MAX_START_OVERLAP``, 0.1; above 1 a centre may
    lie past a wall; None: not checked, for a protocol that places its own bodies) is refused
    with ValueError naming the bodies. ``check_start=False`` checks no overlap of the start at
    all, not even the description's own limit between bodies: for a checkpoint, whose bodies
    may have entered at one place at different times (``taichidem.engine.checkpoint.restore``).
    ``run(steps)`` or ``run(duration=...)`` advances; the report methods read the state now.
    Use it in a ``with`` block, or call ``destroy()``, to give its Taichi fields back (the next
    simulation of the same kind reuses them with kernels compiled). After that (or after a
    Taichi reset, ``ti.reset()``) every method that steps, reports or saves raises RuntimeError;
    the plain numbers ``time``, ``step_count``, ``dt`` and the ``description`` stay readable.
    """

    def __init__(self, description, *, dt=None, safety=0.5, adapt_dt=False, adapt_interval=500,
                 reserve=(0, 0), max_overlap: float | None = MAX_START_OVERLAP, skin=None,
                 allow_unstable_dt: bool = False, grid_margin: float = 0.25, mode=None,
                 parts=None, max_radius=None, check_start: bool = True, reorder_every: int = REORDER_EVERY):
        self.reorder_every = check_range("reorder_every", reorder_every, low=0, integer=True)
        self.safety = check_range("safety", safety, low=0, high=1, low_open=True)
        self.adapt_dt = bool(adapt_dt)
        self.adapt_interval = check_range("adapt_interval", adapt_interval, low=1, integer=True)
        if max_overlap is not None:
            check_range("max_overlap", max_overlap, low=0)
        if dt is not None:  # before any field is taken
            check_range("dt", dt, low=0, low_open=True)
        if skin is not None:
            check_range("skin", skin, low=0, low_open=True)
        check_range("grid_margin", grid_margin, low=0)
        mode = settings.choose_mode(mode)
        world = World(description, reserve=reserve, start_overlaps=check_start)
        try:
            self._setup(world, dt=dt, skin=skin, allow_unstable_dt=allow_unstable_dt,
                        grid_margin=grid_margin, mode=mode, parts=parts, max_radius=max_radius)
            if max_overlap is not None and check_start:
                now = world.state()
                problem = checks.overlap_problem(self, now["disc_position"], world.radius_np,
                                                 world.desc.disc_body, 0, max_overlap,
                                                 walls=now["wall_position"])
                if problem:
                    raise ValueError(f"Simulation: {problem} at the start: the contact would throw them "
                                     "apart far faster than the scene moves; place them apart (taichidem."
                                     "sample.free_positions), or pass a larger max_overlap if the scene is "
                                     "meant so")
        except BaseException:
            world.destroy()
            raise

    def _setup(self, world: World, *, dt, skin, allow_unstable_dt, grid_margin, mode, parts,
               max_radius) -> None:
        slot = world.check_alive()
        safety = self.safety
        self.world = world
        self.slot = slot
        self.effects = world.effects
        self.mode = mode
        desc = world.desc
        # the description's radii bound the radii of the run (sample growth starts smaller)
        r_max = float(max(desc.disc_radius.max(), world.radius_np.max()))
        if max_radius is not None:
            r_max = max(r_max, check_range("max_radius", max_radius, low=0, low_open=True))
        self._r_max = r_max
        self.skin = check_range("skin", skin, low=0, low_open=True) if skin is not None else 0.2 * r_max
        check_range("grid_margin", grid_margin, low=0)
        # cells at least 2 r_max + skin; larger if the slot has fewer cells (still exact: a
        # larger cell only lists more candidates)
        self.cell_size = 2.0 * r_max + self.skin
        if self.effects.periodic:
            ox, oy, nx, ny = self._cell_grid(desc, mode)
        else:
            ox, oy, nx, ny = grid_shape(desc, self.cell_size, grid_margin)
        while nx * ny > slot.cell_capacity:
            self.cell_size *= 1.25
            ox, oy, nx, ny = grid_shape(desc, self.cell_size, grid_margin)
        self.grid_nx, self.grid_ny = nx, ny
        self.grid_origin = (ox, oy)
        self._wall_buf = np.zeros(walls.PACKED * world.wall_count, np.float64)  # walls.pack_wall, per wall
        self._destroyed = False
        settings.set_params(slot, self)
        settings.clear_history(slot)
        self.parts = self._partition(parts)
        self.state = State(world, 0.0)
        self._guard = None
        self._built_version = -1
        self.checks = checks.StepChecks(self)
        self._control: WallControl | None = None
        self.set_wall_control(None)
        self.rebuild()
        self.dt_critical = self.critical_dt()
        damped_dt, zeta, tc = (diagnostics.damped_contact_step(world) if self.effects.viscous
                               else (np.inf, 0.0, np.inf))
        if dt is None:
            dt = min(safety * self.dt_critical, damped_dt)
        else:
            check_range("dt", dt, low=0, low_open=True)
            if dt > self.dt_critical and not allow_unstable_dt:
                raise ValueError(
                    f"dt={dt:.4g} s exceeds the critical time step {self.dt_critical:.4g} s "
                    f"(sqrt(m/K) over bodies and contacts); use a smaller dt or pass "
                    f"allow_unstable_dt=True")
            if dt > damped_dt * (1 + 1e-9):
                err = diagnostics.restitution_error(zeta, tc / dt)
                warnings.warn(
                    f"dt={dt:.4g} s resolves the shortest damped contact (zeta {zeta:.3g}, "
                    f"duration {tc:.4g} s) by {tc / dt:.1f} steps: its restitution may be off "
                    f"by up to {100 * err:.2g} % (the default step, {damped_dt:.4g} s, keeps it "
                    f"under 0.5 %)", stacklevel=3)
        self.dt = float(dt)

    def _cell_grid(self, desc, mode) -> tuple[float, float, int, int]:
        """The contact grid of a periodic cell: the cell itself, 3 cells at least each way."""
        c = desc.cell
        if mode == "parallel":
            raise ValueError("mode='parallel': a periodic cell runs in the serial and parts modes (its "
                             "stress is summed per part, and the parallel step has no parts)")
        nx, ny = int(c.width // self.cell_size), int(c.height // self.cell_size)
        if min(nx, ny) < 3:
            raise ValueError(f"cell: {c.width:g} x {c.height:g} m is under 3 contact cells of "
                             f"{self.cell_size:.4g} m (2 r_max + skin) in width or height; make it at "
                             f"least {3 * self.cell_size:.4g} m each way")
        return c.origin[0], c.origin[1], nx, ny

    def _partition(self, parts) -> int:
        """Split the discs into ``parts`` contiguous ranges of about equal size at body
        boundaries (one part outside the parts mode)."""
        if self.mode != "parts":
            parts = 1
        elif parts is None:
            parts = (runtime_info() or {}).get("threads") or (os.cpu_count() or 1)
        parts = check_range("parts", parts, low=1, high=fields.MAX_PARTS, integer=True)
        starts = self.world.layout.start   # the fields' order (``order.Layout``)
        n = self.world.disc_count
        cuts = [0]
        for p in range(1, parts):
            b = int(np.searchsorted(starts, p * n / parts))
            cuts.append(min(max(b, cuts[-1]), self.world.body_count))
        cuts.append(self.world.body_count)
        body_cut = np.array(cuts, np.int32)
        disc_cut = starts[body_cut].astype(np.int32)
        part_of = np.repeat(np.arange(parts, dtype=np.int32), np.diff(disc_cut))
        self._part_of = part_of
        settings.set_parts(self.slot, parts, np.resize(disc_cut, fields.MAX_PARTS + 1),
                           np.resize(body_cut, fields.MAX_PARTS + 1), np.ascontiguousarray(part_of))
        return parts

    @classmethod
    def load(cls, path) -> Simulation:
        """The simulation saved at ``path`` (by ``save``), in exactly its saved state: it
        continues bit for bit as the saved run would have."""
        return checkpoint.restore(checkpoint.load(path), cls)

    def save(self, path, *, meta: dict | None = None) -> Path:
        """Write the whole state (description, bodies, walls, neighbour list, contact history,
        step, time, the time-step settings) to ``path``, a plain numpy ``.npz`` file,
        atomically. ``meta``: a JSON-able dict kept with it
        (``taichidem.engine.checkpoint.meta_of``)."""
        self._live()
        return checkpoint.save(path, self, meta)

    # ---- time -------------------------------------------------------------------
    def run(self, steps: int | None = None, *, duration: float | None = None,
            wall_velocity=None, observe=None, every: int | None = None,
            interval: float | None = None) -> None:
        """Advance ``steps`` steps, or as many as cover ``duration`` [s] of simulated time (the
        last step may end past it by less than one dt), rebuilding the neighbour list whenever
        the skin is used up; ``wall_velocity`` (4 values, as ``set_wall_velocity``) is set
        first if given. With a ``guard`` (taichidem.record.guard.Guard) set, it checks the state
        every guard.interval steps and stops the run with SimulationError when something has
        gone wrong.

        observe: a function called with the simulation every ``every`` steps, or at the first
        step at or past each ``interval`` [s] of simulated time from now (t0 + k interval, k = 1,
        2, ...; one call per step at most), for sampling a run without a hand loop. Observing
        does not change the steps: they are the same, in launches cut at the observations
        (with ``adapt_dt`` the time step is still lowered every
        ``adapt_interval`` steps and at the end, whatever the observations). The clock
        (``time``) is summed launch by launch, so a run cut at observations may differ from an
        uncut one in the clock's last bit, which only a platen ramp reads (a run guard's
        interval cuts launches alike)."""
        self._live()
        if (steps is None) == (duration is None):
            raise ValueError("run: give steps or duration, not both")
        end, remaining = 0.0, 0
        if duration is not None:
            end = self.time + check_range("duration", duration, low=0)
        else:
            remaining = check_range("steps", steps, low=0, integer=True)
        next_step, every, next_time, interval = _observation_plan(self, observe, every, interval)
        t0, k = self.time, 1   # time observations at t0 + k interval
        if wall_velocity is not None:
            self.set_wall_velocity(wall_velocity)
        since_adapt = 0
        while True:
            left = remaining if duration is None else int(np.ceil((end - self.time) / self.dt - 1e-9))
            if left <= 0:
                return
            chunk = min(left, self.adapt_interval - since_adapt) if self.adapt_dt else left
            if next_step is not None:
                chunk = min(chunk, next_step - self.step_count)
            if next_time is not None:
                chunk = min(chunk, max(1, int(np.ceil((next_time - self.time) / self.dt - 1e-9))))
            self._advance(chunk)
            if duration is None:
                remaining -= chunk
            since_adapt += chunk
            finished = (remaining if duration is None else
                        int(np.ceil((end - self.time) / self.dt - 1e-9))) <= 0
            # dt follows the contacts every adapt_interval steps and at the end of a run, as
            # without observers (an observation's cut is not a check)
            if self.adapt_dt and (since_adapt >= self.adapt_interval or finished):
                self.dt = min(self.dt, self.safety * self.critical_dt())
                since_adapt = 0
            if next_step is not None and self.step_count >= next_step:
                next_step += every
                observe(self)
            elif next_time is not None and self.time >= next_time * (1 - 1e-12):
                k = int(np.floor((self.time - t0) / interval)) + 1
                next_time = t0 + k * interval
                if next_time <= self.time:   # an interval below the clock's resolution here
                    next_time = t0 + (k + 1) * interval
                observe(self)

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

    # ---- the step ---------------------------------------------------------------
    def _advance(self, steps: int) -> None:
        """``steps`` steps in as few launches as the mode and the guard allow (``run``)."""
        slot = self._live()
        if self._built_version != self.world.version:  # state set from outside since the last build
            self.rebuild()
        st = self.state
        guard = self._guard
        out = self._wall_buf
        left = steps
        while left > 0:
            chunk = left
            if guard is not None:
                chunk = min(chunk, guard.interval - st.step_count % guard.interval)
            if self.mode == "serial":
                code = _RUN_SERIAL(slot, slot.neighbor_disc, slot.neighbor_shear, slot.wall_slots, st.current, chunk,
                                   st.step_count, st.time, out)
                done, flags = code >> 3, code & 7
            elif self.mode == "parts":
                done, flags = 1, _RUN_PARTS(slot, slot.neighbor_disc, slot.neighbor_shear, slot.wall_slots, st.current,
                                            st.step_count, st.time, out)
            else:
                done, flags = 1, _RUN_PARALLEL(slot, slot.neighbor_disc, slot.neighbor_shear, slot.wall_slots,
                                               st.current,
                                               st.step_count, st.time, out)
            st.step_count += done
            st.time += done * st.dt
            left -= done
            if flags & 2:
                self.checks.non_finite()
            if flags & 4:
                self.checks.fast_body()
            if flags & 1:
                self.rebuild()
            if guard is not None and st.step_count % guard.interval == 0:
                guard.check(self)
        self.checks.servo_saturation()

    # ---- state ----------------------------------------------------------------
    @property
    def step_count(self) -> int:
        """Steps taken."""
        return self.state.step_count

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self.state.time

    @property
    def rebuild_count(self) -> int:
        return self.state.rebuild_count

    @property
    def dt(self) -> float:
        """Time step [s] (> 0, finite)."""
        return self.state.dt

    @dt.setter
    def dt(self, value: float) -> None:
        v = check_range("dt", value, low=0, low_open=True)
        self._live()
        self.state.dt = v
        self.slot.dt[None] = v
        self.checks.set_speed_limit()

    # ---- the step's own checks (taichidem.engine.checks) ----------------------------
    @property
    def max_radius(self) -> float:
        """The largest disc radius [m] the contact grid was made for (``max_radius=`` at
        construction, or the scene's largest): ``insert`` refuses larger ones."""
        return float(self._r_max)

    @property
    def speed_limit(self) -> float:
        """The tunnelling limit [m/s] (``taichidem.engine.checks.speed_limit``)."""
        return checks.speed_limit(self)

    @property
    def outside_count(self) -> int:
        """Discs outside the contact grid (the box as built plus its margin) at the last
        rebuild: they still collide exactly (clamped into border cells), but they have left the
        scene's domain; ``rebuild`` warns when the count grows (``DomainWarning``)."""
        return int(self._live().outside_count[None])

    def state_dict(self) -> dict:
        """The whole state as numpy arrays (``State.state_dict``)."""
        self._live()
        return self.state.state_dict()

    def load_state_dict(self, d: dict) -> None:
        """Continue from ``state_dict()`` output: bit for bit as the run it came from."""
        self._live()
        self.state.load_state_dict(d)
        if self.mode == "parts":   # the parts are ranges of the fields' order, which the state sets
            self.parts = self._partition(self.parts)
        self.slot.dt[None] = self.state.dt
        self.checks.set_speed_limit()
        self._built_version = self.world.version
        self.pack_walls()

    def reset(self) -> None:
        """Back to the world's description: poses, velocities, walls, radii, the user's order in
        the fields; no history; step 0, rebuild 0 (the next steps are a new simulation's)."""
        self._live()
        desc = self.world.desc
        if not self.world.layout.identity:   # the fields' order of a new simulation
            self.world.set_order(None)
            self.parts = self._partition(self.parts if self.mode == "parts" else None)
        self.world.set_disc_radius(desc.disc_radius * desc.start_scale,
                                   desc.disc_offset * desc.start_scale)
        self.world.set_state(dict(body_position=desc.body_position, body_angle=desc.body_angle,
                              body_velocity=desc.body_velocity, body_spin=desc.body_spin,
                              wall_position=np.array([wl.position for wl in desc.walls]),
                              wall_velocity=np.array([wl.velocity for wl in desc.walls])))
        settings.clear_history(self.slot)
        self.world.upload_walls()
        self.world.upload_cell()
        self.set_wall_control(self._control)
        self.state.step_count, self.state.time = 0, 0.0
        self.state.rebuild_count = 0   # the re-sorts look at the same rebuilds as a new simulation's
        self.state.set_clock(0.0, 0)
        self.rebuild()

    @property
    def description(self):
        """The ``WorldDescription`` the simulation was built from (its initial state)."""
        return self.world.desc

    # ---- guard --------------------------------------------------------------
    @property
    def guard(self):
        """The run guard (taichidem.record.guard.Guard) or None; setting one records the current state
        as its first good state."""
        return self._guard

    @guard.setter
    def guard(self, value) -> None:
        if value is not None:
            self._live()
        self._guard = value
        if value is not None:
            value.start(self)

    # ---- walls ----------------------------------------------------------------
    def set_wall_velocity(self, velocity) -> None:
        """Box wall velocities along their axes [m/s], world sign (4 finite values). Walls under
        a ``WallControl`` are set again by it at its next update."""
        v = np.array([float(x) for x in velocity], np.float64)
        if v.shape != (4,) or not np.all(np.isfinite(v)):
            raise ValueError(f"wall velocity {list(velocity)!r} must be 4 finite values [m/s]")
        world = self._live_world()
        now = world.wall_state()["velocity"]
        now[:BOX_WALLS] = 0.0
        for w in range(BOX_WALLS):
            now[w, w // 2] = v[w]
        world.set_wall_motion(velocity=now)
        self.pack_walls()
        self.checks.boundary(float(np.abs(v).max()), "a wall")

    def set_wall_control(self, control: WallControl | None) -> None:
        """Let the step drive the box walls (``WallControl``), or stop it (None: every box wall
        keeps its velocity). The segment walls' servos are ``set_segment_servo``'s."""
        world = self._live_world()
        c = control or WallControl()
        if control is not None:
            if c.servo:
                self.checks.boundary(max(c.velocity_max, c.approach_speed or 0.0), "a servo wall's speed cap")
            if c.platen_speed is not None:
                self.checks.boundary(abs(c.platen_speed), "the platen speed")
        f, i = (a.copy() for a in world.control)
        f[:BOX_WALLS], i[:BOX_WALLS] = (a[:BOX_WALLS] for a in default_control(world.desc))
        for w in c.servo:   # a stress on the wall's length: the span between the other two walls
            f[w, 0], f[w, 3], f[w, 5] = c.target_stress, c.velocity_max, c.gain_factor
            f[w, 4] = c.approach_speed if c.approach_speed is not None else c.velocity_max
            i[w] = (1, c.interval, *((2, 3, 1) if w < 2 else (0, 1, 0)), 1)
        if c.platen_speed is not None:
            for w in (2, 3):
                f[w, 3], f[w, 6], f[w, 7] = c.platen_speed, c.ramp_time, c.start_time
                i[w, :2] = (2, c.interval)
        world.set_control(f, i)
        self._control = control
        self.checks.servo_changed(range(BOX_WALLS))

    def pack_walls(self) -> None:
        """Refresh what ``wall_loads`` returns from the world's wall fields."""
        walls.pack_walls(self._live(), self._wall_buf)

    def wall_loads(self) -> WallLoads:
        """Every wall after the last step (the box walls, then the segment walls): the force and
        torque of the discs on it, its stiffness and contacts, and its pose and motion now
        (``taichidem.engine.results.WallLoads``; ``box_force``, ``box_position``,
        ``box_velocity`` read the box walls along their axes)."""
        world = self._live_world()
        st = unpack_walls(self._wall_buf, world.wall_count)
        pts = np.empty(4 * world.segment_count, np.float64)
        walls.read_segments(self.slot, pts)
        return WallLoads(names=world.wall_names, force=st["force"], torque=st["torque"],
                         stiffness=st["stiffness"], contact_count=st["contacts"], pivot=st["pivot"],
                         angle=st["angle"], velocity=st["velocity"], spin=st["spin"],
                         segments=pts.reshape(-1, 2, 2), segment_wall=world.segments["wall"].astype(np.int64))

    def set_segment_motion(self, *, pivot=None, angle=None, velocity=None, spin=None) -> None:
        """Segment walls' pivots (W, 2) [m], angles (W,) [rad], pivot velocities (W, 2) [m/s]
        and spins (W,) [rad/s], in the order of the description's ``segment_walls``; those not
        given keep their values."""
        world = self._live_world()
        timed = [w for w, wl in enumerate(world.desc.segment_walls) if wl.motion.timed]
        if timed and (velocity is not None or spin is not None):
            raise ValueError(f"set_segment_motion: segment wall(s) {timed} move by a function of time "
                             "(their velocity and spin are computed each step); set pivot or angle only")
        if not world.desc.segment_walls:
            raise ValueError("set_segment_motion: this scene has no segment walls")
        now = world.wall_state()
        nw = len(world.desc.segment_walls)
        for name, value, shape in (("pivot", pivot, (nw, 2)), ("angle", angle, (nw,)),
                                   ("velocity", velocity, (nw, 2)), ("spin", spin, (nw,))):
            if value is None:
                continue
            arr = np.asarray(value, np.float64)
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise ValueError(f"segment walls: {name} must be {shape} finite values")
            now[name][BOX_WALLS:] = arr
        world.set_wall_motion(pivot=now["pivot"], angle=now["angle"], velocity=now["velocity"], spin=now["spin"])
        self.pack_walls()
        st = world.wall_state()
        wall_of = world.segments["wall"][BOX_WALLS:]
        seg = st["segments"][BOX_WALLS:]
        reach = np.hypot(*(seg - st["pivot"][wall_of][:, None, :]).transpose(2, 0, 1)).max(axis=1)
        speed = np.hypot(*st["velocity"].T)[wall_of] + np.abs(st["spin"])[wall_of] * reach
        self.checks.boundary(float(speed.max()), "a segment wall")

    def set_segment_servo(self, wall, *, force=None, direction=None, speed=None,
                          off: bool = False) -> None:
        """Change a segment wall's force servo between runs: ``wall`` its index in the
        description's ``segment_walls`` or its name; ``force`` [N per m of thickness] held along
        the unit ``direction`` (the way the wall moves into the particles), at most ``speed``
        [m/s]; settings not given keep their values (a wall without a servo needs force and
        direction to get one). ``off=True`` stops the servo: the wall then stays at rest until
        moved, and a later call with none of the settings, or some, starts it again. Kept in
        checkpoints; ``reset()`` brings back the description's."""
        world = self._live_world()
        segment_walls = world.desc.segment_walls
        names = [sw.name for sw in segment_walls]
        if isinstance(wall, str):
            if wall not in names:
                raise ValueError(f"wall={wall!r}: no segment wall of that name; the names are "
                                 f"{[n for n in names if n]}")
            k = names.index(wall)
        elif isinstance(wall, (int, np.integer)) and not isinstance(wall, bool) and 0 <= wall < len(segment_walls):
            k = int(wall)
        else:
            raise ValueError(f"wall={wall!r}: give a segment wall's index in [0, {len(segment_walls) - 1}] "
                             "or its name" if segment_walls else "wall: this scene has no segment walls")
        w = BOX_WALLS + k
        f, i = (a.copy() for a in world.control)
        if off:
            if any(v is not None for v in (force, direction, speed)):
                raise ValueError("set_segment_servo: off=True stops the servo; give no force, "
                                 "direction or speed with it")
            i[w, 0] = 0
            world.set_control(f, i)
            velocity = world.wall_state()["velocity"]
            velocity[w] = 0.0
            world.set_wall_motion(velocity=velocity)
            self.pack_walls()
            return
        if force is not None:
            f[w, 0] = check_range("force", force, low=0, low_open=True)
        if direction is not None:
            try:
                d = np.asarray(direction, np.float64)
            except (TypeError, ValueError):
                d = np.zeros(0)
            norm = float(np.hypot(*d)) if d.shape == (2,) and np.all(np.isfinite(d)) else 0.0
            if norm == 0.0:
                raise ValueError(f"direction={direction!r} must be a finite, non-zero (x, y) vector")
            f[w, 1:3] = d / norm
        if speed is not None:
            f[w, 3] = f[w, 4] = check_range("speed", speed, low=0, low_open=True)
        if f[w, 0] <= 0.0 or not np.any(f[w, 1:3]):
            raise ValueError(f"set_segment_servo: segment wall {k} never had a servo; give force= [N per m] "
                             "and direction= (x, y) to start one")
        if segment_walls[k].motion.timed:
            raise ValueError(f"set_segment_servo: segment wall {k} moves by a function of time; a "
                             "servo would fight it (give the wall either, at construction)")
        i[w, 0] = 1
        world.set_control(f, i)
        self.checks.servo_changed([w])
        self.checks.boundary(float(f[w, 3]), "a segment wall's servo speed cap")

    def set_body_motion(self, bodies, *, velocity=None, spin=None) -> None:
        """Set the velocity (k, 2) or (2,) [m/s] and/or spin (k,) or scalar [rad/s] of the bodies
        with indices ``bodies``: a kinematic body keeps them (a prescribed path is a sequence of
        such settings between runs), a free one starts from them. A body moved by a function of
        time (``add_disc(..., motion=td.Motion(...))``) is refused: its step computes them."""
        self._live()
        given = np.atleast_1d(np.asarray(bodies))   # World.set_body_motion refuses what is not indices
        hit = sorted({b for b, _ in self.world.desc.body_motion} & set(given.ravel().tolist())) \
            if given.dtype.kind in "iu" else []
        if hit:
            raise ValueError(f"set_body_motion: body(ies) {hit} move by a function of time (their "
                             "velocity and spin are computed each step)")
        self.world.set_body_motion(bodies, velocity=velocity, spin=spin)

    def insert(self, bodies, *, max_overlap: float = 0.0) -> np.ndarray:
        """Add bodies to the running scene (a hopper fed from above) without recompiling:
        ``bodies`` is a ``WorldBuilder`` with the scene's materials (or a ``WorldDescription``
        of them), its bodies at their entry positions and velocities. Refused with ValueError,
        nothing added, if a new disc overlaps a disc of another body (present or new) by more
        than ``max_overlap`` x the smaller radius, or a box or segment wall by more than
        ``max_overlap`` x its radius (default 0: no overlap at all; see
        ``taichidem.sample.free_positions`` for clear places), if it is larger than the largest
        disc the grid was made for, or if the scene cannot hold them (build it with
        ``reserve=(bodies, discs)``). Returns the new bodies' indices. The step is lowered to
        ``safety`` x the critical step if the new bodies need it."""
        world = self._live_world()
        check_range("max_overlap", max_overlap, low=0, high=1)
        part = bodies.finalize(walls=world.desc.walls) if hasattr(bodies, "finalize") else bodies
        part.validate()
        r_max = self._r_max
        if float(part.disc_radius.max()) > r_max:
            raise ValueError(f"insert: disc radius {float(part.disc_radius.max()):.4g} m exceeds the "
                             f"largest radius {r_max:.4g} m this simulation's grid was made for; "
                             f"build it with max_radius= the largest radius the feed will insert")
        now = world.state()
        xy = np.concatenate([now["disc_position"], part._placed()[0]])
        r = np.concatenate([world.radius_np, part.disc_radius])
        body = np.concatenate([world.desc.disc_body, part.disc_body + world.body_count])
        problem = checks.overlap_problem(self, xy, r, body, world.disc_count, max_overlap,
                                  body_offset=world.body_count, walls=now["wall_position"])
        if problem:
            raise ValueError(f"insert: new {problem}; nothing was inserted")
        b0 = world.body_count
        world.append(part)
        self.parts = self._partition(self.parts if self.mode == "parts" else None)
        self.rebuild()  # the list, wall candidates and near segments take in the new discs
        crit = self.critical_dt()
        if self.dt > crit:
            self.dt = self.safety * crit
        return np.arange(b0, world.body_count)

    def remove(self, bodies) -> None:
        """Take the bodies with indices ``bodies`` out of the running scene (an outlet, a trimmed
        sample) without recompiling: the others are renumbered in their order and go on with
        their state and contact history (a pair of two kept bodies keeps its shear spring), as
        if the removed ones had vanished between two steps. A body moved by a function of time
        cannot be removed; removing every body is refused."""
        world = self._live_world()
        given = np.atleast_1d(np.asarray(bodies))
        if given.ndim > 1 or (given.size and given.dtype.kind not in "iu"):
            raise ValueError(f"remove: bodies {given.tolist()!r}: give integer body indices in "
                             f"[0, {world.body_count - 1}]")
        idx = np.unique(given.astype(np.int64))
        if idx.size == 0:
            return
        if idx[0] < 0 or idx[-1] >= world.body_count:
            raise ValueError(f"remove: body index out of range [0, {world.body_count - 1}]: {idx.tolist()}")
        if self._built_version != world.version:
            self.rebuild()
        saved = self.state_dict()
        keep_b, keep_d = world.remove(idx)
        self.load_state_dict(shrink_state(saved, keep_b, keep_d))
        self.parts = self._partition(self.parts if self.mode == "parts" else None)

    def set_local_damping(self, alpha: float) -> None:
        """PFC local damping coefficient in [0, 1) from now on (e.g. damped to fill a hopper,
        undamped to discharge it); the scene must have been built with local damping (or
        ``finalize(effects={'local_damping': True})``)."""
        self._live_world().set_local_damping(alpha)

    def set_external_load(self, force, torque=None) -> None:
        """External force (B, 2) [N per m] and torque (B,) [N m per m] on every body (a scene
        built with them, or with ``finalize(effects={'external': True})``), kept until changed."""
        self._live_world().set_external_load(force, torque)

    # ---- the periodic cell ------------------------------------------------------
    def cell(self) -> CellState:
        """The periodic cell now: its size, Lees-Edwards shift, shear rate and strain, and its
        stress of the last step (``taichidem.engine.results.CellState``)."""
        self._live()
        if not self.effects.periodic:
            raise ValueError("cell(): this scene has walls, not a periodic cell (WorldBuilder(cell=...))")
        return CellState.of(self.world.cell_values())

    def set_cell(self, *, shear_rate=None, pressure=..., gain=None, max_strain_rate=None) -> None:
        """Change the periodic cell's shear rate [1/s] (>= 0), its servo's target ``pressure``
        [Pa] (> 0; None: constant volume from now), ``gain`` in (0, 1] or ``max_strain_rate``
        [1/s] (> 0); what is not given stays."""
        self._live()
        if not self.effects.periodic:
            raise ValueError("set_cell: this scene has walls, not a periodic cell (WorldBuilder(cell=...))")
        f = self.world.cell_values()
        if shear_rate is not None:
            f[5] = check_range("shear_rate", shear_rate, low=0)
        if pressure is not ...:
            f[7] = 0.0 if pressure is None else check_range("pressure", pressure, low=0, low_open=True)
            if pressure is None:
                f[10] = 1.0
        if gain is not None:
            f[8] = check_range("gain", gain, low=0, high=1, low_open=True)
        if max_strain_rate is not None:
            f[9] = check_range("max_strain_rate", max_strain_rate, low=0, low_open=True)
        cell.write_cell(self.slot, np.ascontiguousarray(f))

    # ---- neighbour list -------------------------------------------------------
    def rebuild(self) -> None:
        """Rebuild the grid and the neighbour list; contact history follows its disc pairs."""
        slot = self._live()
        if self.world.radius_np.max() > self._r_max:
            raise ValueError(f"disc radii grew to {self.world.radius_np.max():.4g} m, above the "
                             f"{self._r_max:.4g} m this simulation's grid was made for; build it "
                             "with max_radius= the largest radius")
        if self.effects.periodic:
            ny = cell.wrap_bodies(slot, self.cell_size, slot.cell_capacity)
            if ny < 3:
                h = float(self.world.cell_values()[3])
                raise SimulationError(
                    f"the periodic cell's height fell to {h:.4g} m at step {self.step_count}, under 3 "
                    f"contact cells of {self.cell_size:.4g} m: the servo's pressure is far above what the "
                    "packing carries (lower cell.pressure or cell.max_strain_rate)", step=self.step_count,
                    body=None, quantity="cell height")
        self._fill_list()
        # every reorder_every rebuilds the memory order is looked at (on a list that is whole:
        # the one just built); a re-sort builds the list again, in the new order
        if self.reorder_every and self.state.rebuild_count and self.state.rebuild_count % self.reorder_every == 0:
            if self._reorder(REORDER_FAR_SHARE):
                self._fill_list()
        self.state.rebuild_count += 1
        self.checks.after_rebuild()
        if self._built_version != self.world.version and self.state.dt > 0:
            self.checks.set_speed_limit()  # radii or bodies set from outside: the limit may move
        self._built_version = self.world.version
        self.pack_walls()
        if slot.segment_overflow[None]:
            d = self.world.layout.disc_out(int(slot.segment_overflow[None]) - 1)   # the user's index
            raise SimulationError(
                f"disc {d} is within r + skin of more than {fields.SEGMENT_SLOTS} segments at step "
                f"{self.step_count}; segment walls need segments no shorter than about a disc "
                "diameter (join short ones)", step=self.step_count,
                body=int(self.world.desc.disc_body[d]), quantity="segments near a disc")

    def _fill_list(self) -> None:
        """Write the list into the other buffer from the grid now (growing the list or the wall
        slots until they hold it), with each pair's springs from the current one; swap."""
        slot = self.slot
        new = 1 - self.state.current
        serial, half = self.mode == "serial", self.mode != "parallel"
        while True:
            if not serial:
                neighbors.count_rows(slot, serial, half, new)
            total = neighbors.fill_rows(slot, serial, half, slot.neighbor_disc, slot.neighbor_shear,
                                        slot.wall_slots, self.state.current, new, slot.list_capacity)
            if total > slot.list_capacity:
                neighbors.grow_list(slot, self.state.current, self.world.disc_count, int(total * 1.3) + 16)
            elif slot.wall_needed[None] > slot.wall_slots.capacity:   # more discs near a wall than it has room for
                slot.grow_wall_slots(fields.capacity(int(slot.wall_needed[None] * 1.3), slot.wall_slots.capacity))
            else:
                break
        self.state.current = new

    def reorder(self) -> bool:
        """Re-sort the bodies in the fields along the contact grid's cells now (``rebuild``
        does it every ``reorder_every`` rebuilds where they have strayed): every index stays the
        user's and the run goes on with every spring. Returns whether the order changed."""
        self._live()
        if self._built_version != self.world.version:
            self.rebuild()   # the list must be whole for the state to be read
        changed = self._reorder(0.0)
        if changed:
            self.rebuild()
        return changed

    def _reorder(self, far_share: float) -> bool:
        """Re-sort (``order.cell_order``) if more than ``far_share`` of the bodies sit farther
        than ``REORDER_FAR_ROWS`` rows of cells from their sorted place (``order.far_share``), through the state in
        the user's numbering: the rows of every pair are put on the side the new order's list
        keeps them (``order.orient_rows``), so the list stays whole and the next rebuild carries
        every spring."""
        w = self.world
        now = w.layout.order_or_range()
        new = order.cell_order(w.state()["body_position"], w.layout.body_order, self.grid_origin,
                               self.cell_size)
        if order.far_share(now, new, self.grid_ny / REORDER_FAR_ROWS) <= far_share or np.array_equal(new, now):
            return False
        d = self.state.state_dict()
        w.set_order(new)
        self.parts = self._partition(self.parts if self.mode == "parts" else None)
        start, disc, shear, roll, image = order.orient_rows(
            d["list_start"], d["list_disc"], d["list_shear"], d["list_roll"], d.get("list_image"),
            w.layout, self._part_of, self.mode != "parallel")
        d.update(list_start=start, list_disc=disc, list_shear=shear, list_roll=roll, body_order=new)
        if image is not None:
            d["list_image"] = image
        self.state.load_state_dict(d)
        return True

    @property
    def neighbor_capacity(self) -> int:
        return self.slot.list_capacity

    @property
    def neighbor_total(self) -> int:
        """Rows in the current neighbour list."""
        return int(self._live().neighbor_total[None])

    def neighbor_rows(self):
        """The current neighbour list (numpy, one kernel launch): row starts per disc (n + 1),
        then the neighbour disc and the shear spring force [N] of each row (the user's disc
        indices; each row on the side the fields' order keeps it)."""
        return self.world.layout.rows_out(*neighbors.rows_to_numpy(self._live(), self.state.current,
                                                                   self.world.disc_count))

    # ---- numpy views (not on the hot path) --------------------------------------
    def contacts(self, state=None) -> Contacts:
        self._live()
        return diagnostics.contacts(self, state)

    def wall_contacts(self) -> WallContacts:
        self._live()
        return diagnostics.wall_contacts(self)

    def energy(self) -> Energy:
        self._live()
        return diagnostics.energy(self)

    def critical_dt(self) -> float:
        self._live()
        return diagnostics.critical_dt(self)

    contacts.__doc__ = diagnostics.contacts.__doc__
    wall_contacts.__doc__ = diagnostics.wall_contacts.__doc__
    energy.__doc__ = diagnostics.energy.__doc__
    critical_dt.__doc__ = diagnostics.critical_dt.__doc__

    def bodies(self) -> Bodies:
        s = self._live_world().state()
        start = self.world.desc.body_disc_start
        return Bodies(position=s["body_position"], angle=s["body_angle"],
                      velocity=s["body_velocity"], spin=s["body_spin"],
                      force=np.add.reduceat(s["disc_force"], start[:-1], axis=0))

    def discs(self) -> Discs:
        s = self._live_world().state()
        return Discs(position=s["disc_position"], radius=self.world.radius_np.copy(),
                     body=self.world.desc.disc_body.astype(np.int64), force=s["disc_force"])

    def unbalanced_ratio(self) -> float:
        """PFC's equilibrium ratio now: mean |unbalanced body force| (contacts and gravity) over
        the mean contact normal force; a packing at rest is below about 1e-2."""
        self._live()
        return diagnostics.unbalanced_ratio(self)

    def box(self) -> tuple[float, float, float, float]:
        """Wall positions now (x_left, x_right, y_bottom, y_top) [m]."""
        return self._live_world().box()

    bodies.__doc__ = Bodies.__doc__
    discs.__doc__ = Discs.__doc__

    # ---- lifetime ---------------------------------------------------------------
    def _live(self):
        """The slot, or RuntimeError if this simulation was destroyed (``destroy()``, the end
        of its ``with`` block) or the Taichi runtime was reset since it was built."""
        if self._destroyed:
            raise RuntimeError("this Simulation can no longer be used (it was destroyed: Simulation."
                               "destroy(), or the end of its with block); build a new Simulation, or "
                               "Simulation.load a saved one")
        try:
            return self.world.check_alive()
        except RuntimeError as exc:
            raise RuntimeError(f"this Simulation can no longer be used ({exc}); build a new "
                               "Simulation, or Simulation.load a saved one") from None

    def _live_world(self) -> World:
        self._live()
        return self.world

    @property
    def alive(self) -> bool:
        """True until ``destroy()`` (and while the Taichi runtime it was built in runs)."""
        return not self._destroyed and self.world.alive

    def destroy(self) -> None:
        """Give the Taichi fields back; any later use raises RuntimeError. Calling it again
        does nothing."""
        self._guard = None
        self._destroyed = True
        self.world.destroy()

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        if self.alive:
            self.destroy()


def _observation_plan(sim, observe, every, interval):
    """``run``'s observer settings checked: (the step of the first observation, every) or
    (None, None), then (its time [s], interval) or (None, None); ValueError naming a bad one."""
    if observe is None:
        if every is not None or interval is not None:
            raise ValueError("run: every= and interval= say when to call observe=; give observe= "
                             "(a function of the simulation) as well")
        return None, None, None, None
    if not callable(observe):
        raise ValueError(f"observe={observe!r} must be a function called with the simulation")
    if (every is None) == (interval is None):
        raise ValueError("run: observe= needs every= (steps, an integer >= 1) or interval= "
                         "(seconds of simulated time, > 0), one of the two")
    if every is not None:
        every = check_range("every", every, low=1, integer=True)
        return sim.step_count + every, every, None, None
    interval = check_range("interval", interval, low=0, low_open=True)
    return None, None, sim.time + interval, interval
