"""Taichi fields of the engine, allocated in capacity classes and reused from world to world.

Owns: ``Slot`` (every field one world and its simulation use: static disc and body data, the
state, the grid, the neighbour list, the wall sums, the wall controller's settings, and the
scalars that say how much of each array is live), ``WallSlots`` (the wall contacts of the discs
near a wall, a store of its own that grows), the pool of slots (``lease`` / ``release``) and the
kind of a slot (``Kind``: the compile-time switches).

Why slots: a Taichi kernel that reads fields is compiled for those very fields, so kernels
specialised on one world's fields compile anew for every world (about 35 kernels, 1-3 s). Kernels
over ``ti.ndarray`` arguments compile once, but ran 3-5x slower in the step (docs/performance.md).
So the step reads fields, and the fields outlive the world: each array is allocated at the next
power of two of what a world needs, the live counts are 0-D fields, and a world that is
destroyed gives its slot back to the pool, where the next world of the same kind that fits
takes it, with every kernel already compiled for it. The offline cache holds the compiled
kernels of a slot across processes (same kind, same capacities, same kernel source, and the
same Taichi field ids: Taichi keys a kernel by the ids of the fields it reads, which count the
fields made before in the process, so a process that makes its slots in another order compiles
them again).
"""
from __future__ import annotations

import gc
from dataclasses import dataclass

import numpy as np
import taichi as ti
from taichi.lang.field import Field
from taichi.lang.matrix import MatrixField
from taichi.lang.util import to_numpy_type

from taichidem.scene.effects import Effects

from .runtime import runtime_generation

vec2 = ti.types.vector(2, float)

# smallest capacities: small worlds share a class (a 2-disc test and a 900-disc one alike)
_MIN_DISCS, _MIN_CELLS, _MIN_MATERIALS = 1024, 4096, 2
# neighbour rows per disc allocated up front: a dense packing's half list (serial and parts
# modes) uses 2.5-3.5; the full list of the parallel mode and loose or polydisperse scenes grow
# the list at their first rebuild (``neighbors.grow_list``)
ROWS_PER_DISC = 4
# most threads one world is split over (parts mode)
MAX_PARTS = 8
# segments a disc may be near at once (taichidem.engine.walls)
SEGMENT_SLOTS = 6
# bad_body / fast_body when no body is flagged
NO_BODY = 2 ** 31 - 1


def capacity(n: int, minimum: int) -> int:
    """The capacity class of ``n`` items: the next power of two, at least ``minimum``."""
    c = max(int(minimum), 1)
    while c < n:
        c *= 2
    return c


@dataclass(frozen=True)
class Kind:
    """What a slot's kernels are compiled for: the effects switched on and whether several
    materials need the contact table looked up per pair."""
    effects: Effects
    multi_material: bool


@ti.data_oriented
class Slot:
    """The fields of one world (capacities: discs, bodies, grid cells, materials, list rows).
    Kernels take a slot as a template argument: compiled once per slot, reused by every world
    that leases it."""

    def __init__(self, kind: Kind, discs: int, bodies: int, cells: int, materials: int,
                 segments: int = 1, segment_walls: int = 1, movers: int = 1, knots: int = 1):
        self.kind = kind
        self.effects = kind.effects
        self.multi_material = kind.multi_material
        self.disc_capacity, self.body_capacity = discs, bodies
        self.cell_capacity, self.material_capacity = cells, materials
        self.segment_capacity, self.segment_wall_capacity = segments, segment_walls
        self.mover_capacity, self.knot_capacity = movers, knots
        self.in_use = False
        D, B, C, M = discs, bodies, cells, materials
        fb = ti.FieldsBuilder()

        def soa(size, *fields):
            # each field its own dense array (structure of arrays): a neighbour's position is then
            # 16 contiguous bytes, and neighbours close in space share cache lines
            for f in fields:
                fb.dense(ti.i, size).place(f)

        # live sizes and scalar settings
        self.disc_count = ti.field(ti.i32)
        self.body_count = ti.field(ti.i32)
        self.grid_nx = ti.field(ti.i32)
        self.grid_ny = ti.field(ti.i32)
        self.neighbor_total = ti.field(ti.i32)
        self.wall_candidate_total = ti.field(ti.i32)
        self.cell_size = ti.field(float)
        self.skin = ti.field(float)
        self.half_skin2 = ti.field(float)
        self.half_skin = ti.field(float)  # how far a disc or wall may move before a rebuild [m]
        self.dt = ti.field(float)
        self.local_damping = ti.field(float)
        self.zeta_s = ti.field(float)
        self.max_disp2 = ti.field(float)
        self.wall_shift = ti.field(float)
        # the step's own checks (taichidem.engine.step.body_move): the lowest body whose pose
        # turned non-finite, the lowest body faster than sqrt(speed_limit2) [m/s] (NO_BODY: none),
        # and the discs outside the contact grid at the last rebuild
        self.bad_body = ti.field(ti.i32)
        self.fast_body = ti.field(ti.i32)
        self.speed_limit2 = ti.field(float)
        self.outside_count = ti.field(ti.i32)
        self.grid_origin = ti.Vector.field(2, float)
        self.gravity = ti.Vector.field(2, float)
        fb.place(self.disc_count, self.body_count, self.grid_nx, self.grid_ny, self.neighbor_total,
                 self.wall_candidate_total, self.cell_size, self.skin, self.half_skin2, self.half_skin, self.dt,
                 self.local_damping, self.zeta_s, self.max_disp2, self.wall_shift,
                 self.bad_body, self.fast_body, self.speed_limit2, self.outside_count,
                 self.grid_origin, self.gravity)
        # parts: contiguous disc ranges (at body boundaries) stepped by one thread each
        self.part_count = ti.field(ti.i32)
        fb.place(self.part_count)
        self.part_disc_start = ti.field(ti.i32)
        self.part_body_start = ti.field(ti.i32)
        self.part_disp2 = ti.field(float)
        fb.dense(ti.i, MAX_PARTS + 1).place(self.part_disc_start, self.part_body_start, self.part_disp2)
        # static data of discs and bodies; without clumps (body b is disc b) the disc's body, its
        # offset and the bodies' disc ranges, and with one material the disc's material, are one
        # element each: the step never reads them (an effect that is off costs no memory)
        clumps = self.effects.clumps
        self.disc_body = ti.field(ti.i32)
        self.disc_material = ti.field(ti.i32)
        self.disc_radius = ti.field(float)
        self.disc_offset = ti.Vector.field(2, float)
        self.disc_part = ti.field(ti.i32)
        soa(D, self.disc_radius, self.disc_part)
        soa(D if clumps else 1, self.disc_body, self.disc_offset)
        soa(D if self.multi_material else 1, self.disc_material)
        self.body_mass = ti.field(float)
        self.body_inertia = ti.field(float)
        soa(B, self.body_mass, self.body_inertia)
        self.body_disc_start = ti.field(ti.i32)
        fb.dense(ti.i, B + 1 if clumps else 1).place(self.body_disc_start)
        self.pair_table = ti.Vector.field(4, float)      # kn, ks, mu, zeta_n per material pair
        fb.dense(ti.ij, (M, M)).place(self.pair_table)
        # state
        self.disc_position = ti.Vector.field(2, float)   # world position [m]
        self.disc_force = ti.Vector.field(2, float)      # contact force sum [N]
        self.disc_torque = ti.field(float)               # moment of contact forces about the disc centre [N m]
        soa(D, self.disc_position, self.disc_force, self.disc_torque)
        self.body_position = ti.Vector.field(2, float)
        self.body_velocity = ti.Vector.field(2, float)
        self.body_angle = ti.field(float)
        self.body_spin = ti.field(float)
        soa(B, self.body_position, self.body_velocity, self.body_angle, self.body_spin)
        # grid and neighbour list
        self.cell_count = ti.field(ti.i32)
        self.cell_fill = ti.field(ti.i32)
        soa(C, self.cell_count, self.cell_fill)
        self.cell_start = ti.field(ti.i32)
        fb.dense(ti.i, C + 1).place(self.cell_start)
        self.cell_disc = ti.field(ti.i32)
        self.neighbor_count = ti.field(ti.i32)
        self.disc_build_position = ti.Vector.field(2, float)
        soa(D, self.cell_disc, self.neighbor_count, self.disc_build_position)
        self.neighbor_start = ti.field(ti.i32)  # two buffers: current and previous list
        fb.dense(ti.ij, (2, D + 1)).place(self.neighbor_start)
        self._wall_fields(fb, D, M, segments, segment_walls)
        self._body_extras(fb, B)
        self._motion_fields(fb, movers, knots)
        self._cell_fields(fb)
        self._tree = fb.finalize()
        self._list_tree = None
        self.list_capacity = 0
        self.alloc_list(ROWS_PER_DISC * D)

    def _wall_fields(self, fb, D, M, S, W) -> None:
        """Walls (taichidem.engine.walls): S segments of W walls, the box walls first."""
        self.segment_count = ti.field(ti.i32)
        self.wall_count = ti.field(ti.i32)
        self.segment_overflow = ti.field(ti.i32)   # 1 + a disc near more than K segments, or 0
        fb.place(self.segment_count, self.wall_count, self.segment_overflow)
        # per segment: end points relative to the wall's pivot, now, and at the last rebuild;
        # its unit normal (left of a -> b) at the start and now
        self.seg_a0, self.seg_b0 = ti.Vector.field(2, float), ti.Vector.field(2, float)
        self.seg_a, self.seg_b = ti.Vector.field(2, float), ti.Vector.field(2, float)
        self.seg_a_build, self.seg_b_build = ti.Vector.field(2, float), ti.Vector.field(2, float)
        self.seg_n0, self.seg_n = ti.Vector.field(2, float), ti.Vector.field(2, float)
        self.seg_wall, self.seg_prev, self.seg_next = ti.field(ti.i32), ti.field(ti.i32), ti.field(ti.i32)
        fb.dense(ti.i, S).place(self.seg_a0, self.seg_b0, self.seg_a, self.seg_b, self.seg_a_build,
                                self.seg_b_build, self.seg_n0, self.seg_n, self.seg_wall, self.seg_prev,
                                self.seg_next)
        # per wall: motion (pivot, angle, velocity, spin), one- or two-sided, control, the last step's sums
        self.wall_pivot, self.wall_velocity = ti.Vector.field(2, float), ti.Vector.field(2, float)
        self.wall_angle, self.wall_spin = ti.field(float), ti.field(float)
        self.wall_sided = ti.field(ti.i32)           # 1: one-sided (the box walls)
        self.wall_mode = ti.field(ti.i32)            # 0 velocity (or motion), 1 force servo, 2 platen
        self.wall_interval = ti.field(ti.i32)        # steps between control updates
        self.wall_lag = ti.field(ti.i32)             # 1: control from the sums of the step before (PFC's)
        self.wall_span = ti.Vector.field(3, ti.i32)  # walls a, b, axis: their distance scales the target (a < 0: none)
        self.wall_target = ti.field(float)           # servo target: force per m, or stress [Pa] with a span
        self.wall_dir = ti.Vector.field(2, float)    # servo / platen direction (unit, into the particles)
        self.wall_vmax = ti.field(float)             # servo speed cap, or the platen speed [m/s]
        self.wall_approach = ti.field(float)         # servo speed with no contact [m/s]
        self.wall_gain = ti.field(float)             # servo gain G
        self.wall_ramp, self.wall_t0 = ti.field(float), ti.field(float)  # platen ramp [s] from t0 [s]
        self.wall_force = ti.Vector.field(2, float)  # force of the discs on the wall [N]
        self.wall_torque = ti.field(float)           # their moment about the pivot [N m]
        self.wall_stiffness = ti.field(float)        # summed kn (n . dir)^2 [N/m]
        self.wall_damping = ti.field(float)          # summed dashpots (n . dir)^2 [N s/m]
        self.wall_contacts = ti.field(ti.i32)
        # steps the servo held its target, and those at its speed cap, since the host last looked
        self.wall_servo_steps, self.wall_capped_steps = ti.field(ti.i32), ti.field(ti.i32)
        self.wall_phase = ti.field(ti.i32)   # contact.servo_phase: only a holding servo is counted
        fb.dense(ti.i, W).place(self.wall_pivot, self.wall_velocity, self.wall_angle, self.wall_spin,
                                self.wall_sided, self.wall_mode, self.wall_interval, self.wall_lag, self.wall_span,
                                self.wall_target, self.wall_dir, self.wall_vmax, self.wall_approach,
                                self.wall_gain, self.wall_ramp, self.wall_t0, self.wall_force,
                                self.wall_torque, self.wall_stiffness, self.wall_damping,
                                self.wall_contacts, self.wall_servo_steps, self.wall_capped_steps,
                                self.wall_phase)
        self.wall_table = ti.Vector.field(4, float)   # kn, ks, mu, zeta_n per material and wall
        fb.dense(ti.ij, (M, W)).place(self.wall_table)
        # the discs near a wall and their contacts: WallSlots (two buffers, the current one
        # wall_buf), grown at a rebuild that needs more (wall_needed: the candidates it found)
        self.wall_buf, self.wall_needed = ti.field(ti.i32), ti.field(ti.i32)
        fb.place(self.wall_buf, self.wall_needed)
        self.wall_slots = WallSlots(self.effects, wall_slot_capacity(D))
        # rolling resistance (mu_r, k_r given or 0, eta_r) per material pair and per material and wall
        self.roll_table = ti.Vector.field(3, float)
        fb.dense(ti.ij, (M, M) if self.effects.rolling else (1, 1)).place(self.roll_table)
        self.wall_roll_table = ti.Vector.field(3, float)
        fb.dense(ti.ij, (M, W) if self.effects.rolling else (1, 1)).place(self.wall_roll_table)

    def _body_extras(self, fb, B) -> None:
        """Kinematic flags and external loads of bodies; one element each without them."""
        self.body_kinematic = ti.field(ti.i32)
        fb.dense(ti.i, B if self.effects.kinematic else 1).place(self.body_kinematic)
        self.body_external_force = ti.Vector.field(2, float)
        self.body_external_torque = ti.field(float)
        fb.dense(ti.i, B if self.effects.external else 1).place(self.body_external_force,
                                                                self.body_external_torque)

    def _motion_fields(self, fb, movers, knots) -> None:
        """Walls and held bodies moved by functions of time (taichidem.engine.motion); one
        element each without them."""
        if not self.effects.motion:
            movers = knots = 1
        self.mover_count = ti.field(ti.i32)
        # the motion clock: step k is at clock_time + (k - clock_step) dt (engine.state.State.set_clock)
        self.clock_time, self.clock_step = ti.field(ti.f64), ti.field(ti.i64)
        fb.place(self.mover_count, self.clock_time, self.clock_step)
        self.mv_target, self.mv_mode = ti.field(ti.i32), ti.field(ti.i32)  # wall w, or -1 - body; by position
        fb.dense(ti.i, movers).place(self.mv_target, self.mv_mode)
        # per component (x, y, angle of each mover): kind, parameters, its knots
        self.mv_kind, self.mv_start, self.mv_knots = ti.field(ti.i32), ti.field(ti.i32), ti.field(ti.i32)
        self.mv_param = ti.Vector.field(4, float)
        fb.dense(ti.i, 3 * movers).place(self.mv_kind, self.mv_start, self.mv_knots, self.mv_param)
        self.mv_knot = ti.Vector.field(3, float)   # time, value, integral from 0
        fb.dense(ti.i, knots).place(self.mv_knot)

    def _cell_fields(self, fb) -> None:
        """The periodic cell (taichidem.engine.cell): scalars, and each part's sums of the step."""
        self.cell_lo, self.cell_len = ti.Vector.field(2, float), ti.Vector.field(2, float)
        self.cell_h = ti.Vector.field(2, float)        # the grid's cell width and height [m]
        self.cell_shift, self.cell_rate = ti.field(float), ti.field(float)   # D [m], shear rate [1/s]
        self.cell_drift = ti.field(float)              # the affine flow's skin bound since the rebuild [m]
        self.cell_shift_build, self.cell_h_build = ti.field(float), ti.field(float)   # D and H at the last rebuild
        self.cell_strain_build = ti.field(ti.f64)      # the shear strain at the last rebuild
        self.cell_pressure, self.cell_gain, self.cell_max_rate = ti.field(float), ti.field(float), ti.field(float)
        self.cell_scale = ti.field(float)              # the next step's stretch of y about mid-height
        self.cell_strain = ti.field(ti.f64)            # shear strain so far
        self.cell_contact_stress = ti.Vector.field(4, float)   # xx, xy, yx, yy [Pa] of the last step
        self.cell_kinetic_stress = ti.Vector.field(4, float)
        self.cell_stiffness = ti.field(float)          # E [Pa] against a strain of y
        fb.place(self.cell_shift_build, self.cell_h_build, self.cell_strain_build)
        fb.place(self.cell_lo, self.cell_len, self.cell_h, self.cell_shift, self.cell_rate, self.cell_drift,
                 self.cell_pressure, self.cell_gain, self.cell_max_rate, self.cell_scale, self.cell_strain,
                 self.cell_contact_stress, self.cell_kinetic_stress, self.cell_stiffness)
        # per part: sum f (x) l (xx, xy, yx, yy) and kn (l_y n_y)^2 of its contacts; m v' (x) v' (xx, xy, yy)
        self.part_stress = ti.Vector.field(5, float)
        self.part_kinetic = ti.Vector.field(3, float)
        fb.dense(ti.i, MAX_PARTS + 1).place(self.part_stress, self.part_kinetic)

    def alloc_list(self, rows: int) -> None:
        """(Re)allocate the two neighbour-list buffers for ``rows`` rows each. Old contents are
        dropped: callers rebuild (or load) the list afterwards. A new list means new kernels for
        this slot (the list fields are kernel arguments), once per growth."""
        fb = ti.FieldsBuilder()
        self.neighbor_disc = ti.field(ti.i32)
        # per row the shear spring [N] of buffer 0 and 1 and, with rolling resistance, the
        # rolling spring's moment [N m] of buffer 0 and 1 at 2 and 3
        self.neighbor_shear = ti.field(float)
        fb.dense(ti.ij, (2, rows)).place(self.neighbor_disc)
        fb.dense(ti.ij, (4 if self.effects.rolling else 2, rows)).place(self.neighbor_shear)
        old, self._list_tree = self._list_tree, fb.finalize()
        if old is not None:
            old.destroy()
        self.list_capacity = rows

    def grow_wall_slots(self, capacity: int) -> None:
        """A WallSlots store of ``capacity`` candidates, holding what the present one holds (both
        buffers). A new store means new kernels for this slot (it is a kernel argument), once per
        growth."""
        old = self.wall_slots
        new = WallSlots(self.effects, capacity)
        for name, f in old.fields().items():
            a = f.to_numpy()
            b = getattr(new, name).to_numpy()
            if a.shape[1:2] == (old.capacity,):   # (2, C, ...): the candidates' axis grows
                b[:, :old.capacity] = a
            else:                                 # a (1, 1, 1) stand-in of an effect that is off
                b[...] = a
            getattr(new, name).from_numpy(b)
        old.destroy()
        self.wall_slots = new

    def fits(self, kind: Kind, discs: int, bodies: int, cells: int, materials: int,
             segments: int = 1, segment_walls: int = 1, movers: int = 1, knots: int = 1) -> bool:
        return (self.kind == kind and discs <= self.disc_capacity and bodies <= self.body_capacity
                and cells <= self.cell_capacity and materials <= self.material_capacity
                and segments <= self.segment_capacity and segment_walls <= self.segment_wall_capacity
                and movers <= self.mover_capacity and knots <= self.knot_capacity)

    def size(self) -> int:
        return self.disc_capacity + self.body_capacity + self.cell_capacity

    def nbytes(self) -> int:
        """Bytes of every array of this slot (its neighbour list and wall slots included),
        counted from the fields themselves."""
        return field_bytes(self) + field_bytes(self.wall_slots)


def field_bytes(obj) -> int:
    """Bytes of the Taichi fields that are attributes of ``obj``."""
    def nbytes(f) -> int:
        items = int(np.prod(f.shape)) * (f.n * f.m if isinstance(f, MatrixField) else 1)
        return items * np.dtype(to_numpy_type(f.dtype)).itemsize
    return sum(nbytes(f) for f in vars(obj).values() if isinstance(f, Field))


def wall_slot_capacity(disc_capacity: int) -> int:
    """Wall candidates a slot of ``disc_capacity`` discs starts with: every disc up to 1024, a
    32nd of them beyond (a box's walls touch a few percent of a large packing); more are added at
    the rebuild that needs them (``Slot.grow_wall_slots``)."""
    return max(1024, disc_capacity // 32)


@ti.data_oriented
class WallSlots:
    """The discs near a wall (the wall candidates, in disc-index order) and, per candidate, up
    to SEGMENT_SLOTS segments it is near, each with its contact of the last step (overlap, force,
    point, normal) and its springs (shear, rolling). Two buffers, as the neighbour list: a
    rebuild reads the current one (``Slot.wall_buf``) and writes the other. Kept for the
    candidates only, not for every disc: a large packing touches its walls with a few percent
    of its discs."""

    def __init__(self, effects: Effects, capacity: int):
        K, C = SEGMENT_SLOTS, capacity
        self.capacity = C
        fb = ti.FieldsBuilder()
        self.disc, self.count = ti.field(ti.i32), ti.field(ti.i32)   # the candidate's disc, its segments
        fb.dense(ti.ij, (2, C)).place(self.disc, self.count)
        self.near, self.overlap = ti.field(ti.i32), ti.field(float)
        self.force, self.point = ti.Vector.field(2, float), ti.Vector.field(2, float)
        self.normal = ti.Vector.field(2, float)
        fb.dense(ti.ijk, (2, C, K)).place(self.near, self.overlap, self.force, self.point, self.normal)
        self.shear = ti.field(float)     # shear spring [N] along perp(n)
        fb.dense(ti.ijk, (2, C, K) if effects.wall_shear else (1, 1, 1)).place(self.shear)
        self.roll = ti.field(float)      # rolling spring's moment [N m]
        fb.dense(ti.ijk, (2, C, K) if effects.rolling else (1, 1, 1)).place(self.roll)
        self._tree = fb.finalize()

    def fields(self) -> dict:
        return {k: v for k, v in vars(self).items() if isinstance(v, Field)}

    def destroy(self) -> None:
        self._tree.destroy()


_pool: list[Slot] = []
_created = 0


def lease(kind: Kind, discs: int, bodies: int, cells: int, materials: int,
          segments: int = 1, segment_walls: int = 1, movers: int = 1, knots: int = 1) -> Slot:
    """A free slot of this kind that fits (the smallest), or a new one in the capacity class of
    the request. The slot is marked in use until ``release``."""
    global _created
    generation = runtime_generation()
    _pool[:] = [s for s in _pool if s.generation == generation]  # drop slots of a reset runtime
    def free() -> list[Slot]:
        return [s for s in _pool if not s.in_use
                and s.fits(kind, discs, bodies, cells, materials, segments, segment_walls, movers, knots)]

    fitting = free()
    if not fitting and any(s.in_use and s.kind == kind for s in _pool):
        # a world left in a reference cycle gives its slot back only when collected: a few ms
        # here against a new slot's compile (seconds); 11 of 52 slots the quick tests made
        # were made while one of their kind was in use
        gc.collect()
        fitting = free()
    if fitting:
        slot = min(fitting, key=Slot.size)
    else:
        slot = Slot(kind, capacity(discs, _MIN_DISCS), capacity(bodies, _MIN_DISCS),
                    capacity(cells, _MIN_CELLS), capacity(materials, _MIN_MATERIALS),
                    capacity(segments, 16), capacity(segment_walls, 8), capacity(movers, 4),
                    capacity(knots, 64))
        slot.generation = generation
        _pool.append(slot)
        _created += 1
    slot.in_use = True
    return slot


def release(slot: Slot) -> None:
    """Give a slot back to the pool (its fields and compiled kernels stay for the next world)."""
    slot.in_use = False


def pool_info() -> dict:
    """Slots in the pool: how many exist, how many are in use, how many were ever created."""
    return dict(slots=len(_pool), in_use=sum(s.in_use for s in _pool), created=_created)
