"""Advancing a world: the stepper that owns the order of kernels, the time step and the wall
control.

Owns: ``Stepper`` (grid set-up, rebuilds of the neighbour list when the skin is used up, the
choice of launch mode, the time step with its critical-step check, the run guard hook, the wall
controller ``WallControl`` that the step applies itself; what the step's own checks flag becomes an
error or a warning in ``taichidem.engine.checks``), and the numpy views of the state
(``contacts``, ``wall_contacts``, ``energy``, ``critical_dt``: ``taichidem.engine.diagnostics``).

Three launch modes of the same step code (``Stepper(mode=...)``): "serial", many steps per
launch on one thread, so a step pays no launch overhead (a launch costs ~100-300 us of Python and
thread-pool work, more than a whole step of a 2,500-disc sample) and the loops run serially,
which on this CPU backend is faster per thread than a parallel loop; "parts", one launch per step
with the world split into ``parts`` contiguous pieces, one thread each; "parallel", one launch
per step, each loop over all threads (the GPU mode). ``python -m taichidem.bench --mode all``
times them: on the 2-core CPU of docs/performance.md the serial step was the fastest at 1k, 25k
and 100k discs (code in a parallel task runs slower per element, and a launch per step costs
more than a second thread gains), so "serial" is the CPU default and "parts" an option to
measure on machines with more cores.

Over 500 lines because the three launch modes, the rebuild and the wall controller act on one
state the stepper owns; what could stand alone already does (the checks, the controller's
settings ``taichidem.engine.control``, the numpy views ``diagnostics``).
"""

import os
import warnings

import numpy as np

from taichidem.engine import checks, diagnostics, fields, neighbors, step
from taichidem.engine.control import WallControl
from taichidem.engine.errors import SimulationError
from taichidem.engine.results import Contacts, Energy, SegmentContacts, SegmentLoads, WallContacts, WallLoads
from taichidem.engine.runtime import runtime_info
from taichidem.engine.state import State
from taichidem.engine.world import World, grid_shape
from taichidem.scene.validate import check_range

# The step and rebuild kernels: plain functions of the slot, compiled once per slot.
_RUN_SERIAL = step.run_serial
_RUN_PARTS = step.run_parts
_RUN_PARALLEL = step.run_parallel

MODES = ("serial", "parts", "parallel")


class Stepper:
    """Advances a World. dt [s]: given, or ``safety`` x the critical step (``critical_dt``),
    and with damped contacts at most the step that resolves each by enough steps to keep its
    restitution within 0.5 % (``diagnostics.damped_contact_step``; a larger dt given is warned
    about with the error it may cause).

    max_radius [m]: the largest disc radius the run will hold (default: the largest of the
    scene; give the largest radius a feed will insert): it sizes the contact grid and the
    default skin. skin [m]: Verlet skin (default 0.2 x the largest disc radius). A dt above the
    critical step is refused unless ``allow_unstable_dt`` (the accuracy study needs to find where it breaks).
    mode: "serial", "parts" or "parallel" (module docstring); default "serial" on the CPU,
    "parallel" elsewhere.
    parts: pieces of
    the "parts" mode (default: the thread count, at most fields.MAX_PARTS); results depend on
    the number of parts, never on the number of threads."""

    def __init__(self, world: World, *, dt=None, safety: float = 0.5, skin=None,
                 allow_unstable_dt: bool = False, grid_margin: float = 0.25, mode=None,
                 parts=None, max_radius=None):
        slot = world.check_alive()
        if dt is not None:  # before the world is taken over (a refused stepper leaves it alone)
            check_range("dt", dt, low=0, low_open=True)
        self.world = world
        self.slot = slot
        self.effects = world.effects
        self.mode = _choose_mode(mode)
        desc = world.desc
        # the description's radii bound the radii of the run (sample growth starts smaller)
        r_max = float(max(desc.disc_radius.max(), world.radius_np.max()))
        if max_radius is not None:
            r_max = max(r_max, check_range("max_radius", max_radius, low=0, low_open=True))
        self._r_max = r_max
        self.skin = check_range("skin", skin, low=0, low_open=True) if skin is not None else 0.2 * r_max
        check_range("safety", safety, low=0, high=1, low_open=True)
        check_range("grid_margin", grid_margin, low=0)
        # cells at least 2 r_max + skin; larger if the slot has fewer cells (still exact: a
        # larger cell only lists more candidates)
        self.cell_size = 2.0 * r_max + self.skin
        ox, oy, nx, ny = grid_shape(desc, self.cell_size, grid_margin)
        while nx * ny > slot.cell_capacity:
            self.cell_size *= 1.25
            ox, oy, nx, ny = grid_shape(desc, self.cell_size, grid_margin)
        self.grid_nx, self.grid_ny = nx, ny
        self.grid_origin = (ox, oy)
        self._wall_buf = np.zeros(20, np.float64)  # force, stiffness, contacts, position, velocity
        # one stepper at a time drives a world (they share its slot's list and settings): from
        # here on this one does, and an earlier stepper on the world raises RuntimeError
        world.stepper_token = self._token = object()
        self._destroyed = False
        _set_params(slot, self)
        _clear_history(slot)
        self.parts = self._partition(parts)
        self.state = State(world, 0.0)
        self._guard = None
        self._built_version = -1
        self.checks = checks.StepChecks(self)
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

    def _partition(self, parts) -> int:
        """Split the discs into ``parts`` contiguous ranges of about equal size at body
        boundaries (one part outside the parts mode)."""
        if self.mode != "parts":
            parts = 1
        elif parts is None:
            parts = (runtime_info() or {}).get("threads") or (os.cpu_count() or 1)
        parts = check_range("parts", parts, low=1, high=fields.MAX_PARTS, integer=True)
        starts = self.world.desc.body_disc_start
        n = self.world.disc_count
        body_cut = [0]
        for p in range(1, parts):
            b = int(np.searchsorted(starts, p * n / parts))
            body_cut.append(min(max(b, body_cut[-1]), self.world.body_count))
        body_cut.append(self.world.body_count)
        body_cut = np.array(body_cut, np.int32)
        disc_cut = starts[body_cut].astype(np.int32)
        part_of = np.repeat(np.arange(parts, dtype=np.int32), np.diff(disc_cut))
        _set_parts(self.slot, parts, np.resize(disc_cut, fields.MAX_PARTS + 1),
                   np.resize(body_cut, fields.MAX_PARTS + 1), np.ascontiguousarray(part_of))
        return parts

    def _live(self):
        """The slot, or RuntimeError if this stepper or its world was destroyed, the Taichi
        runtime was reset since, or another Stepper took the world."""
        if self._destroyed:
            raise RuntimeError("this Stepper was destroyed (Stepper.destroy()); make a new "
                               "Stepper on a live World")
        slot = self.world.check_alive()
        if self.world.stepper_token is not self._token:
            raise RuntimeError("another Stepper was made on this World since; use that one "
                               "(a world is driven by one stepper at a time)")
        return slot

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
        self.slot.dt[None] = self.state.dt
        self.checks.set_speed_limit()
        self._built_version = self.world.version
        self.pack_walls()

    def reset(self) -> None:
        """Back to the world's description: poses, velocities, walls, radii; no history; step 0."""
        self._live()
        desc = self.world.desc
        self.world.set_disc_radius(desc.disc_radius * desc.start_scale,
                                   desc.disc_offset * desc.start_scale)
        self.world.set_state(dict(body_position=desc.body_position, body_angle=desc.body_angle,
                              body_velocity=desc.body_velocity, body_spin=desc.body_spin,
                              wall_position=np.array([wl.position for wl in desc.walls]),
                              wall_velocity=np.array([wl.velocity for wl in desc.walls])))
        _clear_history(self.slot)
        self.world._upload_segments()
        self.state.step_count, self.state.time = 0, 0.0
        self.rebuild()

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
        """Wall velocities along their axes [m/s], world sign (4 finite values). Walls under a
        ``WallControl`` are set again by it at its next update."""
        v = np.array([float(x) for x in velocity], np.float64)
        if v.shape != (4,) or not np.all(np.isfinite(v)):
            raise ValueError(f"wall velocity {list(velocity)!r} must be 4 finite values [m/s]")
        step.set_wall_velocity(self._live(), v)
        self.pack_walls()
        self.checks.boundary(float(np.abs(v).max()), "a wall")

    def set_wall_control(self, control: WallControl | None) -> None:
        """Let the step drive the walls (``WallControl``), or stop it (None: every wall keeps
        its velocity)."""
        slot = self._live()
        c = control or WallControl()
        if control is not None:
            if c.servo:
                self.checks.boundary(max(c.velocity_max, c.approach_speed or 0.0), "a servo wall's speed cap")
            if c.platen_speed is not None:
                self.checks.boundary(abs(c.platen_speed), "the platen speed")
        modes = [1 if wl in c.servo else 0 for wl in range(4)]
        if c.platen_speed is not None:
            modes[2] = modes[3] = 2
        _set_control(slot, np.array(modes, np.int32),
                     np.array([c.target_stress] * 4, np.float64),
                     c.interval if control is not None else 0, c.gain_factor, c.velocity_max,
                     c.approach_speed if c.approach_speed is not None else c.velocity_max,
                     c.platen_speed or 0.0, c.start_time, c.ramp_time)

    def pack_walls(self) -> None:
        """Refresh what ``wall_sums`` returns from the world's wall fields."""
        step.pack_walls(self._live(), self._wall_buf)

    def wall_loads(self) -> WallLoads:
        """Per wall (left, right, bottom, top) after the last step: normal force [N], summed
        contact stiffness [N/m], contact count, and the wall positions [m] and velocities [m/s]
        now (``taichidem.engine.results.WallLoads``)."""
        self._live()
        v = self._wall_buf.copy()
        return WallLoads(force=v[0:4], stiffness=v[4:8], contact_count=v[8:12].astype(np.int64),
                         position=v[12:16], velocity=v[16:20])

    def segment_loads(self) -> SegmentLoads:
        """Per segment wall after the last step: force and torque of the discs on it, contacts,
        and its pose and motion now (``taichidem.engine.results.SegmentLoads``)."""
        self._live()
        st = self.world.segment_state()
        return SegmentLoads(force=st["force"], torque=st["torque"], contact_count=st["contacts"],
                            pivot=st["pivot"], angle=st["angle"], velocity=st["velocity"],
                            spin=st["spin"], segments=st["segments"])

    def segment_contacts(self) -> SegmentContacts:
        self._live()
        return diagnostics.segment_contacts(self)

    segment_contacts.__doc__ = diagnostics.segment_contacts.__doc__

    # ---- neighbour list -------------------------------------------------------
    def rebuild(self) -> None:
        """Rebuild the grid and the neighbour list; contact history follows its disc pairs."""
        slot = self._live()
        if self.world.radius_np.max() > self._r_max:
            raise ValueError(f"disc radii grew to {self.world.radius_np.max():.4g} m, above the "
                             f"{self._r_max:.4g} m this stepper's grid was made for; make a new Stepper")
        new = 1 - self.state.current
        serial, half = self.mode == "serial", self.mode != "parallel"
        while True:
            if not serial:
                neighbors.count_rows(slot, serial, half, new)
            total = neighbors.fill_rows(slot, serial, half, slot.neighbor_disc, slot.neighbor_shear,
                                        self.state.current, new, slot.list_capacity)
            if total <= slot.list_capacity:
                break
            neighbors.grow_list(slot, self.state.current, self.world.disc_count, int(total * 1.3) + 16)
        self.state.current = new
        self.state.rebuild_count += 1
        self.checks.after_rebuild()
        if self._built_version != self.world.version and self.state.dt > 0:
            self.checks.set_speed_limit()  # radii or bodies set from outside: the limit may move
        self._built_version = self.world.version
        self.pack_walls()
        if self.effects.segments and slot.segment_overflow[None]:
            d = int(slot.segment_overflow[None]) - 1
            raise SimulationError(
                f"disc {d} is within r + skin of more than {fields.SEGMENT_SLOTS} segments at step "
                f"{self.step_count}; segment walls need segments no shorter than about a disc "
                "diameter (join short ones)", step=self.step_count,
                body=int(self.world.desc.disc_body[d]), quantity="segments near a disc")

    @property
    def neighbor_capacity(self) -> int:
        return self.slot.list_capacity

    @property
    def neighbor_total(self) -> int:
        """Rows in the current neighbour list."""
        return int(self._live().neighbor_total[None])

    def neighbor_rows(self):
        """The current neighbour list (numpy, one kernel launch): row starts per disc (n + 1),
        then the neighbour disc and the shear spring force [N] of each row."""
        return neighbors.rows_to_numpy(self._live(), self.state.current, self.world.disc_count)

    # ---- the step ---------------------------------------------------------------
    def run(self, steps: int, wall_velocity=None) -> None:
        """Advance ``steps`` (>= 0) steps, rebuilding the neighbour list whenever the skin is
        used up; ``wall_velocity`` (4 values, as ``set_wall_velocity``) is set first if given.
        With a ``guard`` (taichidem.record.guard.Guard) set, it checks the state every guard.interval
        steps and stops the run with SimulationError when something has gone wrong."""
        steps = check_range("steps", steps, low=0, integer=True)
        slot = self._live()
        if wall_velocity is not None:
            self.set_wall_velocity(wall_velocity)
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
                code = _RUN_SERIAL(slot, slot.neighbor_disc, slot.neighbor_shear, st.current, chunk,
                                   st.step_count, st.time, out)
                done, flags = code >> 3, code & 7
            elif self.mode == "parts":
                done, flags = 1, _RUN_PARTS(slot, slot.neighbor_disc, slot.neighbor_shear, st.current,
                                            st.step_count, st.time, out)
            else:
                done, flags = 1, _RUN_PARALLEL(slot, slot.neighbor_disc, slot.neighbor_shear, st.current,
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

    # ---- numpy views (not on the hot path) --------------------------------------
    def contacts(self, state=None) -> Contacts:
        self._live()
        return diagnostics.contacts(self, state)

    def wall_contacts(self, state=None) -> WallContacts:
        self._live()
        return diagnostics.wall_contacts(self, state)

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

    def destroy(self) -> None:
        """Stop using this stepper (the fields are the world's and stay with it): any later use
        of it raises RuntimeError. Calling it again does nothing."""
        self._guard = None
        self._destroyed = True

    @property
    def alive(self) -> bool:
        """True while this stepper may be used: not destroyed, its world alive (same Taichi
        runtime) and not taken over by a newer Stepper."""
        return (not self._destroyed and self.world.alive
                and self.world.stepper_token is self._token)


def _choose_mode(mode) -> str:
    if mode is not None:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} is not one of {', '.join(MODES)}")
        return mode
    info = runtime_info() or {}
    if info.get("backend", "x64") not in ("x64", "arm64"):
        return "parallel"
    return "serial"  # on this CPU backend the serial step beat both threaded modes at every size


# ---- small kernels ------------------------------------------------------------------
import taichi as ti  # noqa: E402

F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)
I32 = ti.types.ndarray(dtype=ti.i32, ndim=1)


def _set_params(slot, stepper: Stepper) -> None:
    desc = stepper.world.desc
    # a damped contact acts from 2 % of the radius sum apart (step.pair_force): the list must
    # hold every pair that close, so discs and walls may move less before a rebuild
    gate = 0.04 * stepper._r_max if stepper.effects.viscous else 0.0
    if stepper.skin <= 2 * gate:
        raise ValueError(f"skin={stepper.skin:.4g} m must exceed {2 * gate:.4g} m (0.08 x the largest "
                         "radius) in a scene with damped contacts")
    half = 0.5 * (stepper.skin - gate)
    _params(slot, stepper.grid_origin[0], stepper.grid_origin[1], stepper.grid_nx, stepper.grid_ny,
            stepper.cell_size, stepper.skin, float(half ** 2), half,
            float(desc.gravity[0]), float(desc.gravity[1]), float(desc.local_damping),
            float(desc.damping_shear))


@ti.kernel
def _params(s: ti.template(), ox: ti.f64, oy: ti.f64, nx: ti.i32, ny: ti.i32, cell: ti.f64, skin: ti.f64,
            half_skin2: ti.f64, half_skin: ti.f64, gx: ti.f64, gy: ti.f64, damping: ti.f64, zs: ti.f64):
    s.grid_origin[None] = ti.Vector([ox, oy])
    s.grid_nx[None] = nx
    s.grid_ny[None] = ny
    s.cell_size[None] = cell
    s.skin[None] = skin
    s.half_skin2[None] = half_skin2
    s.half_skin[None] = half_skin
    s.gravity[None] = ti.Vector([gx, gy])
    s.local_damping[None] = damping
    s.zeta_s[None] = zs


@ti.kernel
def _set_parts(s: ti.template(), parts: ti.i32, disc_cut: I32, body_cut: I32, part_of: I32):
    s.part_count[None] = parts
    for p in range(parts + 1):
        s.part_disc_start[p] = disc_cut[p]
        s.part_body_start[p] = body_cut[p]
    for d in range(s.disc_count[None]):
        s.disc_part[d] = part_of[d]


@ti.kernel
def _set_control(s: ti.template(), modes: I32, target: F64, interval: ti.i32, gain: ti.f64, vmax: ti.f64,
                 approach: ti.f64, platen: ti.f64, t0: ti.f64, ramp: ti.f64):
    for wl in range(4):
        s.control_mode[wl] = modes[wl]
        s.control_target[wl] = target[wl]
    s.control_interval[None] = interval
    s.control_gain[None] = gain
    s.control_vmax[None] = vmax
    s.control_approach[None] = approach
    s.platen_speed[None] = platen
    s.platen_t0[None] = t0
    s.platen_ramp[None] = ramp


@ti.kernel
def _clear_history(s: ti.template()):
    """Both list buffers empty, no wall candidates or wall shear springs, zero wall sums."""
    n = s.disc_count[None]
    for c in range(2 * (n + 1)):
        s.neighbor_start[c // (n + 1), c % (n + 1)] = 0
    s.wall_candidate_total[None] = 0
    s.wall_shift[None] = 0.0
    if ti.static(s.effects.wall_shear):
        for i in range(n):
            s.disc_wall_shear[i] = ti.Vector([0.0, 0.0, 0.0, 0.0])
    for wl in range(4):
        s.wall_force[wl] = 0.0
        s.wall_stiffness[wl] = 0.0
        s.wall_damping[wl] = 0.0
        s.wall_contacts[wl] = 0
    if ti.static(s.effects.segments):
        for i in range(n):
            s.seg_near_count[i] = 0
        s.segment_candidate_total[None] = 0
