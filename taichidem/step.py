"""One DEM step for every scene: broad phase -> contacts -> bodies -> walls (Taichi kernels).

Owns: the uniform grid (counting sort: count, serial prefix sum, serial scatter, so the order of
discs in a cell is their index order whatever the thread count), the Verlet neighbour list with a
skin (rebuilt when the largest disc displacement since the last build exceeds half the skin),
the contact history kept in the list rows (remapped at each rebuild), the contact kernel (each
disc sums the forces of its own rows: every pair is computed from both sides, no float atomics),
the body kernel (gather over a body's contiguous discs, PFC local damping, leapfrog update, disc
poses from body poses), the wall contacts of the discs listed near a wall at the last rebuild,
the wall sums (a serial, fixed-order loop over those discs) and wall motion, and the
critical time step.

Two ways to launch the same step code (``Stepper(batched=...)``): batched, the CPU default below
``BATCHED_MAX_DISCS`` discs, runs many steps in one kernel launch on one thread (a launch costs
~100-300 us of Python and thread-pool overhead, more than a whole step of a 2,500-disc sample);
parallel, the default on GPUs and for larger CPU worlds, runs one launch per step with its loops
spread over the threads. ``python -m taichidem.bench`` times both (2 cores: batched 10x faster at
1k discs, 1.46x at 25k, parallel 1.24x faster at 99k). The rebuild kernels follow the choice.

Effects (``taichidem.scene.Effects``) are compile-time switches: a branch that is off is removed
from the compiled kernels (``ti.static``). The step of a frictionless, gravity-free disc world
contains no shear, damping, rotation or clump code.

Conventions: the neighbour rows of disc i list discs j of other bodies with
|x_j - x_i| < r_i + r_j + skin; row k of disc i keeps the shear spring force [N] along the
tangent t = perp(n), n = (x_j - x_i)/|x_j - x_i|, of the force on i. In 2D a scalar along the
rotating tangent is the PFC shear force rotated with the contact normal.
"""


import math
import weakref

import numpy as np
import taichi as ti

from .contact import cross2, dashpot, normal_force, shear_force, spin_velocity
from .world import World, _destroy_tree, _put, _soa

# Largest world stepped batched by default on the CPU: between the sizes measured on 2 cores
# where batched was faster (25k discs, 1.46x) and where parallel was (99k discs, 1.24x).
BATCHED_MAX_DISCS = 50000

@ti.data_oriented
class Stepper:
    """Advances a World. dt [s]: given, or ``safety`` x the critical step (``critical_dt``).

    skin [m]: Verlet skin (default 0.2 x the largest disc radius). A dt above the critical step
    is refused unless ``allow_unstable_dt`` (the accuracy study needs to find where it breaks).
    batched: many steps per launch on one thread (default on the CPU) or one parallel launch per
    step (default elsewhere); see the module docstring."""

    def __init__(self, world: World, *, dt=None, safety: float = 0.5,
                 skin=None, allow_unstable_dt: bool = False,
                 grid_margin: float = 0.25, batched=None):
        from .scene import check_range
        self.w = world
        self.effects = world.effects
        if batched is None:  # one thread, few launches on the CPU below BATCHED_MAX_DISCS
            from .runtime import runtime_info
            batched = (runtime_info() or {}).get("backend", "x64") in ("x64", "arm64") and \
                world.disc_count < BATCHED_MAX_DISCS
        self.batched = bool(batched)
        desc = world.desc
        n = world.disc_count
        r_max = float(desc.disc_radius.max())
        self.skin = check_range("skin", skin, low=0, low_open=True) if skin is not None else 0.2 * r_max
        check_range("safety", safety, low=0, high=1, low_open=True)
        # Grid over the box plus a margin (discs outside are clamped into border cells, which
        # never loses a contact: clamping keeps neighbours within one cell of each other).
        walls = [wl.position for wl in desc.walls]
        width, height = walls[1] - walls[0], walls[3] - walls[2]
        self.cell_size = 2.0 * r_max + self.skin
        ox = walls[0] - grid_margin * width - self.cell_size
        oy = walls[2] - grid_margin * height - self.cell_size
        self.grid_nx = max(1, int(math.ceil((1 + 2 * grid_margin) * width / self.cell_size)) + 2)
        self.grid_ny = max(1, int(math.ceil((1 + 2 * grid_margin) * height / self.cell_size)) + 2)
        cells = self.grid_nx * self.grid_ny

        fb = ti.FieldsBuilder()
        self.dt_field = ti.field(float)
        self.local_damping = ti.field(float)
        self.zeta_n = ti.field(float)
        self.zeta_s = ti.field(float)
        self.half_skin2 = ti.field(float)
        self.max_disp2 = ti.field(float)
        self.grid_origin = ti.Vector.field(2, float)
        self.gravity = ti.Vector.field(2, float)
        self.neighbor_total = ti.field(ti.i32)
        fb.place(self.dt_field, self.local_damping, self.zeta_n, self.zeta_s, self.half_skin2,
                 self.max_disp2, self.grid_origin, self.gravity, self.neighbor_total)
        self.cell_count = ti.field(ti.i32)
        self.cell_fill = ti.field(ti.i32)
        _soa(fb, cells, self.cell_count, self.cell_fill)
        self.cell_start = ti.field(ti.i32)
        fb.dense(ti.i, cells + 1).place(self.cell_start)
        self.cell_disc = ti.field(ti.i32)
        self.neighbor_count = ti.field(ti.i32)
        self.disc_build_position = ti.Vector.field(2, float)
        _soa(fb, n, self.cell_disc, self.neighbor_count, self.disc_build_position)
        self.neighbor_start = ti.field(ti.i32)  # two buffers: current and previous list
        fb.dense(ti.ij, (2, n + 1)).place(self.neighbor_start)
        # discs that may touch a wall before the next rebuild, in disc-index order
        self.wall_candidate = ti.field(ti.i32)
        self.candidate_wall_force = ti.Vector.field(4, float)  # normal force from each wall [N]
        _soa(fb, n, self.wall_candidate, self.candidate_wall_force)
        self.wall_candidate_total = ti.field(ti.i32)
        self.wall_shift = ti.field(float)  # largest wall displacement since the last rebuild [m]
        fb.place(self.wall_candidate_total, self.wall_shift)
        self.wall_build_position = ti.field(float)
        fb.dense(ti.i, 4).place(self.wall_build_position)
        self._tree = fb.finalize()
        # force, stiffness, contacts, position per wall: written by the step's serial wall loop
        # into this numpy array (a kernel argument: no extra launch to read it)
        self._wall_buf = np.zeros(16, np.float64)
        self._velocity_buf = np.zeros(4, np.float64)
        self._finalizer = weakref.finalize(self, _destroy_tree, self._tree)
        self._list_tree = None
        self.neighbor_capacity = 0
        self._alloc_list(max(16, 8 * n))
        self.current = 0  # which list buffer is current

        # one launch for all of them (each Python-side field write compiles its own kernel)
        self._set_params(float(ox), float(oy), float(desc.gravity[0]), float(desc.gravity[1]),
                         float(desc.local_damping), float(desc.damping_normal),
                         float(desc.damping_shear), float((0.5 * self.skin) ** 2))
        self.step_count = 0
        self.time = 0.0
        self._guard = None
        self.rebuild_count = 0
        self._built_version = -1
        self.rebuild()
        self.dt_critical = self.critical_dt()
        if dt is None:
            dt = safety * self.dt_critical
        else:
            check_range("dt", dt, low=0, low_open=True)
            if dt > self.dt_critical and not allow_unstable_dt:
                raise ValueError(
                    f"dt={dt:.4g} s exceeds the critical time step {self.dt_critical:.4g} s "
                    f"(sqrt(m/K) over bodies and contacts); use a smaller dt or pass "
                    f"allow_unstable_dt=True")
        self.dt = float(dt)

    # ---- parameters --------------------------------------------------------
    @ti.kernel
    def _set_params(self, ox: float, oy: float, gx: float, gy: float, damping: float, zn: float,
                    zs: float, half_skin2: float):
        self.grid_origin[None] = ti.Vector([ox, oy])
        self.gravity[None] = ti.Vector([gx, gy])
        self.local_damping[None] = damping
        self.zeta_n[None] = zn
        self.zeta_s[None] = zs
        self.half_skin2[None] = half_skin2
        for c in range(2 * (self.w.disc_count + 1)):  # both list buffers empty
            self.neighbor_start[c // (self.w.disc_count + 1), c % (self.w.disc_count + 1)] = 0

    @property
    def guard(self):
        """The run guard (taichidem.guard.Guard) or None; setting one records the current state
        as its first good state."""
        return self._guard

    @guard.setter
    def guard(self, value) -> None:
        self._guard = value
        if value is not None:
            value.start(self)

    @property
    def dt(self) -> float:
        return self._dt

    @dt.setter
    def dt(self, value: float) -> None:
        self._dt = float(value)
        self.dt_field[None] = self._dt

    def set_wall_velocity(self, velocity) -> None:
        """Wall velocities along their axes [m/s], world sign (4 values)."""
        self._velocity_buf[:] = [float(x) for x in velocity]
        self._set_wall_velocity(self._velocity_buf)

    def pack_walls(self) -> None:
        """Refresh what ``wall_sums`` returns from the world's wall fields (the step does this
        itself; call after setting wall state from outside)."""
        self._pack_walls(self._wall_buf)

    @ti.func
    def _pack_wall(self, out: ti.template(), wl, fs, ks, cs):
        out[wl] = ti.cast(fs, ti.f64)
        out[4 + wl] = ti.cast(ks, ti.f64)
        out[8 + wl] = ti.cast(cs, ti.f64)
        out[12 + wl] = ti.cast(self.w.wall_position[wl], ti.f64)

    @ti.kernel
    def _pack_walls(self, out: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        for wl in ti.static(range(4)):
            self._pack_wall(out, wl, self.w.wall_force[wl], self.w.wall_stiffness[wl],
                            self.w.wall_contacts[wl])

    @ti.kernel
    def _set_wall_velocity(self, velocity: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        self._apply_velocity(velocity)

    @ti.func
    def _apply_velocity(self, velocity: ti.template()):
        for wl in ti.static(range(4)):
            self.w.wall_velocity[wl] = ti.cast(velocity[wl], float)

    def wall_sums(self) -> dict:
        """Per wall (left, right, bottom, top) after the last step: normal force [N], summed
        contact stiffness [N/m], contact count, and the wall positions [m] now."""
        v = self._wall_buf.copy()
        return dict(force=v[0:4], stiffness=v[4:8], contacts=v[8:12].astype(np.int64), position=v[12:16])

    # ---- neighbour list ----------------------------------------------------
    def _alloc_list(self, capacity: int) -> None:
        old = None
        if self._list_tree is not None:
            old = (self.neighbor_disc.to_numpy(), self.neighbor_shear.to_numpy())
        fb = ti.FieldsBuilder()
        self.neighbor_disc = ti.field(ti.i32)
        self.neighbor_shear = ti.field(float)
        fb.dense(ti.ij, (2, capacity)).place(self.neighbor_disc)
        fb.dense(ti.ij, (2, capacity)).place(self.neighbor_shear)
        tree = fb.finalize()
        if old is not None:
            k = old[0].shape[1]
            pad_d = np.zeros((2, capacity), np.int32)
            pad_s = np.zeros((2, capacity), np.float64)
            pad_d[:, :k], pad_s[:, :k] = old
            _put(self.neighbor_disc, pad_d)
            _put(self.neighbor_shear, pad_s)
            self._list_finalizer()
        self._list_tree = tree
        self._list_finalizer = weakref.finalize(self, _destroy_tree, tree)
        self.neighbor_capacity = capacity

    def rebuild(self) -> None:
        """Rebuild the grid and the neighbour list; contact history follows its disc pairs."""
        new = 1 - self.current
        total = self._count(new)
        if total > self.neighbor_capacity:
            self._alloc_list(int(total * 1.3) + 16)
        self._fill(self.current, new, self.neighbor_disc, self.neighbor_shear)
        self.current = new
        self.rebuild_count += 1
        self._built_version = self.w.version
        self.pack_walls()

    @ti.func
    def _cell_of(self, x):
        o = self.grid_origin[None]
        cx = ti.min(ti.max(ti.cast(ti.floor((x[0] - o[0]) / self.cell_size), ti.i32), 0), self.grid_nx - 1)
        cy = ti.min(ti.max(ti.cast(ti.floor((x[1] - o[1]) / self.cell_size), ti.i32), 0), self.grid_ny - 1)
        return cx, cy

    @ti.kernel
    def _count(self, new: ti.i32) -> ti.i32:
        ti.loop_config(serialize=self.batched)
        for c in range(self.grid_nx * self.grid_ny):
            self.cell_count[c] = 0
        ti.loop_config(serialize=self.batched)
        for i in range(self.w.disc_count):
            cx, cy = self._cell_of(self.w.disc_position[i])
            ti.atomic_add(self.cell_count[cy * self.grid_nx + cx], 1)
        # serial scan and scatter: cell contents in disc-index order, independent of threads
        self.cell_start[0] = 0
        ti.loop_config(serialize=True)
        for c in range(self.grid_nx * self.grid_ny):
            self.cell_start[c + 1] = self.cell_start[c] + self.cell_count[c]
            self.cell_fill[c] = self.cell_start[c]
        ti.loop_config(serialize=True)
        for i in range(self.w.disc_count):
            cx, cy = self._cell_of(self.w.disc_position[i])
            c = cy * self.grid_nx + cx
            self.cell_disc[self.cell_fill[c]] = i
            self.cell_fill[c] += 1
        ti.loop_config(serialize=self.batched)
        for i in range(self.w.disc_count):
            cnt = 0
            xi = self.w.disc_position[i]
            ri = self.w.disc_radius[i] + self.skin
            bi = self.w.disc_body[i]
            cx, cy = self._cell_of(xi)
            for dy in ti.static(range(-1, 2)):
                for dx in ti.static(range(-1, 2)):
                    ux, uy = cx + dx, cy + dy
                    if 0 <= ux < self.grid_nx and 0 <= uy < self.grid_ny:
                        c = uy * self.grid_nx + ux
                        for s in range(self.cell_start[c], self.cell_start[c + 1]):
                            j = self.cell_disc[s]
                            if self.w.disc_body[j] != bi:
                                d = self.w.disc_position[j] - xi
                                reach = ri + self.w.disc_radius[j]
                                if d.dot(d) < reach * reach:
                                    cnt += 1
            self.neighbor_count[i] = cnt
        self.neighbor_start[new, 0] = 0
        ti.loop_config(serialize=True)
        for i in range(self.w.disc_count):
            self.neighbor_start[new, i + 1] = self.neighbor_start[new, i] + self.neighbor_count[i]
        self.neighbor_total[None] = self.neighbor_start[new, self.w.disc_count]
        return self.neighbor_total[None]

    @ti.kernel
    def _fill(self, old: ti.i32, new: ti.i32, nbr: ti.template(), shear: ti.template()):
        ti.loop_config(serialize=self.batched)
        for i in range(self.w.disc_count):
            k = self.neighbor_start[new, i]
            xi = self.w.disc_position[i]
            ri = self.w.disc_radius[i] + self.skin
            bi = self.w.disc_body[i]
            cx, cy = self._cell_of(xi)
            o0, o1 = self.neighbor_start[old, i], self.neighbor_start[old, i + 1]
            for dy in ti.static(range(-1, 2)):
                for dx in ti.static(range(-1, 2)):
                    ux, uy = cx + dx, cy + dy
                    if 0 <= ux < self.grid_nx and 0 <= uy < self.grid_ny:
                        c = uy * self.grid_nx + ux
                        for s in range(self.cell_start[c], self.cell_start[c + 1]):
                            j = self.cell_disc[s]
                            if self.w.disc_body[j] != bi:
                                d = self.w.disc_position[j] - xi
                                reach = ri + self.w.disc_radius[j]
                                if d.dot(d) < reach * reach:
                                    nbr[new, k] = j
                                    if ti.static(self.effects.friction):
                                        h = 0.0
                                        for q in range(o0, o1):
                                            if nbr[old, q] == j:
                                                h = shear[old, q]
                                        shear[new, k] = h
                                    k += 1
            self.disc_build_position[i] = xi
        # wall candidates: a disc whose centre is within r + skin of a wall (discs move at most
        # skin/2 and walls at most skin/2 before the next rebuild, so no wall contact is missed)
        self.wall_candidate_total[None] = 0
        ti.loop_config(serialize=True)
        for i in range(self.w.disc_count):
            xi = self.w.disc_position[i]
            reach = self.w.disc_radius[i] + self.skin
            near = False
            for wl in ti.static(range(4)):
                if (1.0 - 2.0 * (wl % 2)) * (xi[wl // 2] - self.w.wall_position[wl]) < reach:
                    near = True
            if near:
                self.wall_candidate[self.wall_candidate_total[None]] = i
                self.wall_candidate_total[None] += 1
            else:
                if ti.static(self.effects.wall_shear):
                    self.w.disc_wall_shear[i] = ti.Vector([0.0, 0.0, 0.0, 0.0])
        ti.loop_config(serialize=True)
        for wl in range(4):
            self.wall_build_position[wl] = self.w.wall_position[wl]
        self.wall_shift[None] = 0.0

    # ---- the step ----------------------------------------------------------
    def run(self, steps: int, wall_velocity=None) -> None:
        """Advance ``steps`` steps, rebuilding the neighbour list whenever the skin is used up;
        ``wall_velocity`` (4 values, as ``set_wall_velocity``) is set first if given.
        With a ``guard`` (taichidem.guard.Guard) set, it checks the state every guard.interval
        steps and stops the run with SimulationError when something has gone wrong.

        Batched (the CPU default below BATCHED_MAX_DISCS discs): many steps per kernel launch,
        on one thread, so a step costs no launch overhead. Otherwise one launch per step, loops
        parallel (module docstring; ``python -m taichidem.bench`` times both)."""
        # Hot path: ti.data_oriented hooks attribute reads (~2 us each), so the loop reads this
        # object's state from its __dict__ and launches the kernels without the bound wrapper.
        st = object.__getattribute__(self, "__dict__")
        guard = st["_guard"]
        if st["_built_version"] != st["w"].version:  # state set from outside since the last build
            self.rebuild()
        batched = st["batched"]
        out, vel = st["_wall_buf"], st["_velocity_buf"]
        set_v = 0
        if wall_velocity is not None:
            if batched and int(steps) > 0:  # set by the first launch below
                vel[:] = [float(x) for x in wall_velocity]
                set_v = 1
            else:
                self.set_wall_velocity(wall_velocity)
        left = int(steps)
        while left > 0:
            chunk = left
            if guard is not None:
                chunk = min(chunk, guard.interval - st["step_count"] % guard.interval)
            if batched:
                code = _STEPS(self, st["current"], st["neighbor_disc"], st["neighbor_shear"], chunk, out, vel, set_v)
                done, need = code >> 1, code & 1
                set_v = 0
            else:
                done, need = 1, _STEP(self, st["current"], st["neighbor_disc"], st["neighbor_shear"], out)
            if need:
                self.rebuild()
            st["step_count"] += done
            left -= done
            if guard is not None and st["step_count"] % guard.interval == 0:
                guard.check(self)
        st["time"] += steps * st["_dt"]

    @ti.func
    def _disc_state(self, i):
        """Disc i and its body: body, material, radius, position, body centre, velocity, spin, mass.
        Without clumps body b is disc b: no indirection."""
        bi = i
        if ti.static(self.effects.clumps):
            bi = self.w.disc_body[i]
        return (bi, self.w.disc_material[i], self.w.disc_radius[i], self.w.disc_position[i],
                self.w.body_position[bi], self.w.body_velocity[bi], self.w.body_spin[bi],
                self.w.body_mass[bi])

    @ti.kernel
    def _step(self, cur: ti.i32, nbr: ti.template(), shear: ti.template(),
              out: ti.types.ndarray(dtype=ti.f64, ndim=1)) -> ti.i32:
        """One step, its loops parallel. Returns 1 when the list must be rebuilt."""
        return self._advance(cur, nbr, shear, out)

    @ti.kernel
    def _steps(self, cur: ti.i32, nbr: ti.template(), shear: ti.template(), count: ti.i32,
               out: ti.types.ndarray(dtype=ti.f64, ndim=1), velocity: ti.types.ndarray(dtype=ti.f64, ndim=1),
               set_velocity: ti.i32) -> ti.i32:
        """Up to ``count`` steps in one launch, on one thread, stopping after a step that used
        up the skin (wall velocities first set from ``velocity`` if ``set_velocity``). Returns
        2 x steps done + (1 if the list must be rebuilt)."""
        if set_velocity:
            self._apply_velocity(velocity)
        done = 0
        need = 0
        while done < count and need == 0:
            need = self._advance(cur, nbr, shear, out)
            done += 1
        return 2 * done + need

    @ti.func
    def _advance(self, cur, nbr: ti.template(), shear: ti.template(), out: ti.template()):
        dt = self.dt_field[None]
        zn = self.zeta_n[None]
        zs = self.zeta_s[None]
        # -- contacts: each disc sums the forces of its own rows and walls
        for i in range(self.w.disc_count):
            bi, mi, ri, xi, Xi, vi, wi, massi = self._disc_state(i)
            f = ti.Vector([0.0, 0.0])
            tq = 0.0
            for k in range(self.neighbor_start[cur, i], self.neighbor_start[cur, i + 1]):
                j = nbr[cur, k]
                d = self.w.disc_position[j] - xi
                rsum = ri + self.w.disc_radius[j]
                dist2 = d.dot(d)
                if dist2 < rsum * rsum:
                    dist = ti.sqrt(dist2)
                    n = d / dist
                    overlap = rsum - dist
                    prop = self.w.pair_table[0, 0]
                    if ti.static(self.w.material_count > 1):
                        prop = self.w.pair_table[mi, self.w.disc_material[j]]
                    fn_spring = prop[0] * overlap
                    fn = fn_spring
                    if ti.static(self.effects.viscous or self.effects.friction):
                        bj = j
                        if ti.static(self.effects.clumps):
                            bj = self.w.disc_body[j]
                        a = ri - 0.5 * overlap
                        vrel = self.w.body_velocity[bj] - vi
                        if ti.static(self.effects.rotation):
                            if ti.static(self.effects.clumps):
                                xc = xi + a * n
                                vrel += spin_velocity(self.w.body_spin[bj], xc - self.w.body_position[bj]) \
                                    - spin_velocity(wi, xc - Xi)
                            else:
                                vrel += spin_velocity(self.w.body_spin[bj], (a - dist) * n) \
                                    - spin_velocity(wi, a * n)
                        meff = 0.0
                        if ti.static(self.effects.viscous):
                            mj = self.w.body_mass[bj]
                            meff = massi * mj / (massi + mj)
                            fn = normal_force(overlap, -vrel.dot(n), prop[0], dashpot(zn, meff, prop[0]))
                        if ti.static(self.effects.friction):
                            t = ti.Vector([-n[1], n[0]])
                            vt = vrel.dot(t)
                            cs = 0.0
                            if ti.static(self.effects.viscous):
                                cs = dashpot(zs, meff, prop[1])
                            spring, ftot = shear_force(shear[cur, k], vt, dt, prop[1], prop[2], fn_spring, cs)
                            shear[cur, k] = spring
                            f += ftot * t
                            tq += a * ftot
                    f -= fn * n
                else:
                    if ti.static(self.effects.friction):
                        shear[cur, k] = 0.0
            self.w.disc_force[i] = f
            if ti.static(self.effects.rotation):
                self.w.disc_torque[i] = tq
        # -- walls: only the listed candidates (each adds to its own disc: no conflict)
        for c in range(self.wall_candidate_total[None]):
            i = self.wall_candidate[c]
            bi, mi, ri, xi, Xi, vi, wi, massi = self._disc_state(i)
            f = ti.Vector([0.0, 0.0])
            tq = 0.0
            wf = ti.Vector([0.0, 0.0, 0.0, 0.0])
            for wl in ti.static(range(4)):
                axis = wl // 2
                sgn = 1.0 - 2.0 * (wl % 2)  # +1 left/bottom (normal +axis), -1 right/top
                overlap = ri - sgn * (xi[axis] - self.w.wall_position[wl])
                if overlap > 0.0:
                    nw = ti.Vector([0.0, 0.0])
                    nw[axis] = sgn  # force direction on the disc
                    prop = self.w.wall_table[mi, wl]
                    fn_spring = prop[0] * overlap
                    fn = fn_spring
                    if ti.static(self.effects.viscous or self.effects.wall_shear):
                        a = ri - 0.5 * overlap
                        vwall = ti.Vector([0.0, 0.0])
                        vwall[axis] = self.w.wall_velocity[wl]
                        vrel = vwall - vi
                        if ti.static(self.effects.rotation):
                            vrel -= spin_velocity(wi, -a * nw + xi - Xi)
                        if ti.static(self.effects.viscous):
                            fn = normal_force(overlap, vrel.dot(nw), prop[0], dashpot(zn, massi, prop[0]))
                        if ti.static(self.effects.wall_shear):
                            t = ti.Vector([nw[1], -nw[0]])  # perp of n = -nw
                            vt = vrel.dot(t)
                            cs = 0.0
                            if ti.static(self.effects.viscous):
                                cs = dashpot(zs, massi, prop[1])
                            spring, ftot = shear_force(self.w.disc_wall_shear[i][wl], vt, dt, prop[1], prop[2],
                                                       fn_spring, cs)
                            self.w.disc_wall_shear[i][wl] = spring
                            f += ftot * t
                            tq += a * ftot
                    f += fn * nw
                    wf[wl] = fn
                else:
                    if ti.static(self.effects.wall_shear):
                        self.w.disc_wall_shear[i][wl] = 0.0
            self.w.disc_force[i] += f
            if ti.static(self.effects.rotation):
                self.w.disc_torque[i] += tq
            self.candidate_wall_force[c] = wf
        # -- bodies: gather contiguous discs, damp, integrate, refresh disc poses
        self.max_disp2[None] = 0.0
        for b in range(self.w.body_count):
            m = self.w.body_mass[b]
            X = self.w.body_position[b]
            F = ti.Vector([0.0, 0.0])
            if ti.static(self.effects.gravity):
                F = m * self.gravity[None]
            T = 0.0
            d0, d1 = self.w.body_disc_start[b], self.w.body_disc_start[b + 1]
            for d in range(d0, d1):
                fd = self.w.disc_force[d]
                F += fd
                if ti.static(self.effects.rotation):
                    T += self.w.disc_torque[d]
                    if ti.static(self.effects.clumps):
                        T += cross2(self.w.disc_position[d] - X, fd)
            v = self.w.body_velocity[b]
            if ti.static(self.effects.local_damping):
                alpha = self.local_damping[None]
                for c in ti.static(range(2)):
                    F[c] -= alpha * ti.abs(F[c]) * ti.math.sign(v[c])
            v += F / m * dt
            X += v * dt
            self.w.body_velocity[b] = v
            self.w.body_position[b] = X
            if ti.static(self.effects.rotation):
                om = self.w.body_spin[b]
                if ti.static(self.effects.local_damping):
                    T -= self.local_damping[None] * ti.abs(T) * ti.math.sign(om)
                om += T / self.w.body_inertia[b] * dt
                self.w.body_spin[b] = om
                self.w.body_angle[b] += om * dt
            disp2 = 0.0
            if ti.static(self.effects.clumps):
                th = self.w.body_angle[b]
                cth, sth = ti.cos(th), ti.sin(th)
                for d in range(d0, d1):
                    o = self.w.disc_offset[d]
                    xd = X + ti.Vector([cth * o[0] - sth * o[1], sth * o[0] + cth * o[1]])
                    self.w.disc_position[d] = xd
                    dd = xd - self.disc_build_position[d]
                    disp2 = ti.max(disp2, dd.dot(dd))
            else:
                for d in range(d0, d1):
                    self.w.disc_position[d] = X
                    dd = X - self.disc_build_position[d]
                    disp2 = ti.max(disp2, dd.dot(dd))
            # read first: the shared maximum rarely grows, and a read does not contend
            if disp2 > self.max_disp2[None]:
                ti.atomic_max(self.max_disp2[None], disp2)
        # -- walls: fixed-order sums of the forces on them, then their motion
        ti.loop_config(serialize=True)
        for wl in range(4):
            fs, ks, cs = 0.0, 0.0, 0
            for c in range(self.wall_candidate_total[None]):
                fw = self.candidate_wall_force[c][wl]
                if fw != 0.0:
                    fs += fw
                    ks += self.w.wall_table[self.w.disc_material[self.wall_candidate[c]], wl][0]
                    cs += 1
            self.w.wall_force[wl] = fs
            self.w.wall_stiffness[wl] = ks
            self.w.wall_contacts[wl] = cs
            self.w.wall_position[wl] += self.w.wall_velocity[wl] * dt
            self._pack_wall(out, wl, fs, ks, cs)
            self.wall_shift[None] = ti.max(self.wall_shift[None],
                                           ti.abs(self.w.wall_position[wl] - self.wall_build_position[wl]))
        return ti.cast(self.max_disp2[None] > self.half_skin2[None] or
                       self.wall_shift[None] > 0.5 * self.skin, ti.i32)

    # ---- numpy views for diagnostics (not on the hot path) -------------------
    def neighbor_rows(self):
        """The current neighbour list (numpy, one kernel launch): row starts per disc (n + 1),
        then the neighbour disc and the shear spring force [N] of each row."""
        n, cap = self.w.disc_count, self.neighbor_capacity
        start = np.empty(n + 1, np.int32)
        disc = np.empty(cap, np.int32)
        shear = np.empty(cap, np.float64)
        self._export_list(self.current, self.neighbor_disc, self.neighbor_shear, start, disc, shear)
        total = int(start[-1])
        return start, disc[:total], shear[:total]

    @ti.kernel
    def _export_list(self, cur: ti.i32, nbr: ti.template(), shear: ti.template(),
                     start: ti.types.ndarray(dtype=ti.i32, ndim=1), disc: ti.types.ndarray(dtype=ti.i32, ndim=1),
                     sh: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        for i in range(self.w.disc_count + 1):
            start[i] = self.neighbor_start[cur, i]
        for k in range(self.neighbor_start[cur, self.w.disc_count]):
            disc[k] = nbr[cur, k]
            sh[k] = ti.cast(shear[cur, k], ti.f64)

    def contacts(self, state=None) -> dict:
        """Disc-disc contacts now, each pair once (i < j): disc indices, bodies, normal n (i->j),
        overlap [m], elastic normal force [N], shear spring force [N], contact point [m].
        ``state``: ``World.state()`` of now, if already read."""
        start, nbr, shear = self.neighbor_rows()
        i = np.repeat(np.arange(self.w.disc_count, dtype=np.int64), np.diff(start))
        pos = (state or self.w.state())["disc_position"]
        rad = self.w.radius_np
        keep = i < nbr
        i, j, shear = i[keep], nbr[keep].astype(np.int64), shear[keep]
        d = pos[j] - pos[i]
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        overlap = rad[i] + rad[j] - dist
        touch = overlap > 0
        i, j, d, dist, overlap, shear = i[touch], j[touch], d[touch], dist[touch], overlap[touch], shear[touch]
        n = d / dist[:, None]
        pair, _ = _tables(self.w)
        mat = self.w.desc.disc_material
        kn = pair[mat[i], mat[j], 0]
        body = self.w.desc.disc_body
        point = pos[i] + (rad[i] - 0.5 * overlap)[:, None] * n
        return dict(disc_i=i, disc_j=j, body_i=body[i], body_j=body[j], normal=n, overlap=overlap,
                    normal_force=kn * overlap, shear_force=shear if self.effects.friction else 0 * shear,
                    kn=kn, ks=pair[mat[i], mat[j], 1], point=point)

    def wall_contacts(self, state=None) -> dict:
        """Disc-wall contacts now: disc index, wall index, overlap [m], normal force [N]."""
        state = state or self.w.state()
        pos = state["disc_position"]
        rad = self.w.radius_np
        wp = state["wall_position"]
        gaps = np.stack([pos[:, 0] - wp[0], wp[1] - pos[:, 0], pos[:, 1] - wp[2], wp[3] - pos[:, 1]], axis=1)
        ov = rad[:, None] - gaps
        disc, wall = np.nonzero(ov > 0)
        _, wt = _tables(self.w)
        kn = wt[self.w.desc.disc_material[disc], wall, 0]
        shear = self.w.disc_wall_shear.to_numpy()[disc, wall] if self.effects.wall_shear else np.zeros(disc.size)
        return dict(disc=disc, wall=wall, overlap=ov[disc, wall], normal_force=kn * ov[disc, wall],
                    kn=kn, ks=wt[self.w.desc.disc_material[disc], wall, 1], shear_force=shear)

    def energy(self) -> dict:
        """Kinetic (translation + rotation) and elastic (normal + shear springs) energy [J per m]."""
        m = self.w.desc.body_mass
        state = self.w.state()
        v = state["body_velocity"]
        om = state["body_spin"]
        kin_t = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", v, v)))
        kin_r = 0.5 * float(np.sum(self.w.desc.body_inertia * om ** 2))
        c = self.contacts(state)
        wc = self.wall_contacts(state)
        el = 0.5 * float(np.sum(c["kn"] * c["overlap"] ** 2)) + 0.5 * float(np.sum(wc["kn"] * wc["overlap"] ** 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.effects.friction:
                el += 0.5 * float(np.sum(np.where(c["ks"] > 0, c["shear_force"] ** 2 / c["ks"], 0.0)))
            if self.effects.wall_shear:
                el += 0.5 * float(np.sum(np.where(wc["ks"] > 0, wc["shear_force"] ** 2 / wc["ks"], 0.0)))
        return dict(kinetic=kin_t + kin_r, kinetic_translation=kin_t, kinetic_rotation=kin_r, elastic=el,
                    total=kin_t + kin_r + el)

    def critical_dt(self) -> float:
        """Critical step [s]: min over bodies of sqrt(m/K_t) and sqrt(I/K_r) (DESIGN §4), K_t the
        summed stiffness max(kn, ks) of the body's current contacts (disc and wall), K_r the same
        times the squared lever arm to the centroid. A body with no contact counts one contact of
        the stiffest pair its material can form, at its outermost disc."""
        desc = self.w.desc
        state = self.w.state()
        c = self.contacts(state)
        wc = self.wall_contacts(state)
        pos_b = state["body_position"]
        pos_d = state["disc_position"]
        B = self.w.body_count
        kt = np.zeros(B)
        kr = np.zeros(B)
        k = np.maximum(c["kn"], c["ks"])
        for bodies in (c["body_i"], c["body_j"]):
            np.add.at(kt, bodies, k)
            lever = c["point"] - pos_b[bodies]
            np.add.at(kr, bodies, k * np.einsum("ij,ij->i", lever, lever))
        kw = np.maximum(wc["kn"], wc["ks"])
        bw = desc.disc_body[wc["disc"]]
        np.add.at(kt, bw, kw)
        lever = pos_d[wc["disc"]] - pos_b[bw]
        reach = np.linalg.norm(lever, axis=1) + desc.disc_radius[wc["disc"]]
        np.add.at(kr, bw, kw * reach ** 2)
        pair, wall = _tables(self.w)
        kmax_mat = np.maximum(pair.max(axis=(1, 2)), wall.max(axis=(1, 2)))
        mat_b = desc.disc_material[desc.body_disc_start[:-1]]
        reach_d = np.linalg.norm(desc.disc_offset, axis=1) + desc.disc_radius
        reach_b = np.maximum.reduceat(reach_d, desc.body_disc_start[:-1])
        lonely = kt == 0
        kt[lonely] = kmax_mat[mat_b[lonely]]
        kr[lonely] = kmax_mat[mat_b[lonely]] * reach_b[lonely] ** 2
        dt_t = np.sqrt(desc.body_mass / kt)
        dt = float(dt_t.min())
        if self.effects.rotation:
            dt = min(dt, float(np.sqrt(desc.body_inertia / kr).min()))
        return dt

    def destroy(self) -> None:
        self._list_finalizer()
        self._finalizer()


# the step kernels themselves (Stepper.run calls them with the Stepper as first argument)
_STEPS = Stepper._steps._primal
_STEP = Stepper._step._primal


def _tables(world: World):
    cache = getattr(world, "_np_tables", None)
    if cache is None:
        from .world import contact_tables
        cache = contact_tables(world.desc)
        world._np_tables = cache
    return cache
