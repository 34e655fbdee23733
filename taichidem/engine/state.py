"""The state of a run: everything a step changes, as one object with a numpy round trip.

Owns: ``State`` - step count, time [s], time step [s] and which neighbour-list buffer is
current, over the arrays kept in the world's slot (body poses and velocities, disc positions,
every wall's pose, velocity, last sums and control, the neighbour list with its shear history
and build positions, the segments near each disc with their shear springs) - with ``state_dict()`` (numpy copies,
float64) and ``load_state_dict()`` (bitwise: a run continued from a state dict takes the same
steps as the uninterrupted one), and ``reset()`` (back to the world's description).
"""

import numpy as np
import taichi as ti

from . import cell, fields, neighbors, walls
from .fields import SEGMENT_SLOTS
from .order import kept_order

F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)
I32 = ti.types.ndarray(dtype=ti.i32, ndim=1)

FORMAT_VERSION = 5   # 4: one wall system (every wall's motion, sums and control); 5: rolling springs


class State:
    """Live state of one simulation's world (read it with ``state_dict()``)."""

    def __init__(self, world, dt: float):
        self.world = world
        self.step_count = 0        # steps taken
        self.time = 0.0            # simulated time [s], summed launch by launch
        self._dt = float(dt)       # time step [s]
        self.current = 0           # neighbour-list buffer in use
        self.rebuild_count = 0     # neighbour-list rebuilds so far
        self.set_clock(0.0, 0)

    @property
    def dt(self) -> float:
        """Time step [s]; a new value restarts the motion clock here (``set_clock``)."""
        return self._dt

    @dt.setter
    def dt(self, value: float) -> None:
        value = float(value)
        if value != self._dt:
            self._dt = value
            self.set_clock(self.time, self.step_count)

    def set_clock(self, time: float, step: int) -> None:
        """The motion clock's origin: functions of time (``taichidem.engine.motion``) read the
        time of step k as time + (k - step) dt, the same bytes however a run is cut into
        launches and checkpoints (``time`` itself is summed per launch and may differ in its
        last bit)."""
        self.clock = (float(time), int(step))
        w = self.world
        if w.effects.motion:
            slot = w.check_alive()
            slot.clock_time[None] = self.clock[0]
            slot.clock_step[None] = self.clock[1]

    def state_dict(self) -> dict:
        """Numpy copies of the whole state: ``body_*``, ``wall_position``, ``wall_velocity`` and
        ``disc_*`` as ``World.state()``, plus ``disc_radius``, ``disc_offset`` (they change during
        sample growth), every wall's ``wall_motion`` (W, 6: pivot, angle, velocity, spin),
        ``wall_sums`` (W, 6: the last step's force, torque, stiffness, contacts, damping, which
        the next step's servo reads) and ``wall_control_f`` / ``wall_control_i`` (its control,
        ``World.set_control``), the discs' near segments ``segment_near``, their shear springs
        and the segments' build end points ``segment_history``, their rolling springs
        ``segment_roll``, the neighbour list
        ``list_start``, ``list_disc``, ``list_shear`` [N], ``list_roll`` [N m] (the rows' rolling
        springs, 0 without rolling resistance), ``list_build_position`` (N, 2) [m],
        ``wall_shift`` [m], and the scalars ``step_count``, ``time`` [s], ``dt`` [s],
        ``rebuild_count``; in a periodic cell also ``list_image`` (rows, 2: each row's image kx, ky)
        and ``cell`` (``taichidem.engine.cell.read_cell``). Every body and disc index is the
        user's (the description's); ``body_order`` (B,) is the order the fields keep the bodies
        in (``taichidem.engine.order``), which a loaded state restores."""
        w = self.world
        slot = w.check_alive()
        n = w.disc_count
        out = w.state()
        out["disc_radius"] = w.radius_np.copy()
        out["disc_offset"] = w.offset_np.copy()
        ws = w.wall_state()
        out["wall_motion"] = np.column_stack([ws["pivot"], ws["angle"], ws["velocity"], ws["spin"]])
        out["wall_sums"] = np.column_stack([ws["force"], ws["torque"], ws["stiffness"], ws["contacts"],
                                            ws["damping"]]).astype(np.float64)
        out["wall_control_f"], out["wall_control_i"] = w.control[0].copy(), w.control[1].copy()
        lay = w.layout   # the fields' rows in the user's numbering (``order.Layout``)
        start, disc, shear, roll = neighbors.rows_to_numpy(slot, self.current, n, rolling=True, raw=True)
        if w.effects.periodic:
            disc, kx, ky = neighbors.decode_rows(disc)
            start, disc, shear, roll, image = lay.rows_out(start, disc, shear, roll,
                                                           np.column_stack([kx, ky]).astype(np.int32))
            out["list_image"] = image
            out["cell"] = np.empty(cell.CELL_VALUES, np.float64)
            cell.read_cell(slot, out["cell"])
        else:
            start, disc, shear, roll = lay.rows_out(start, disc, shear, roll)
        build = np.empty(2 * n, np.float64)
        neighbors.export_build(slot, build)
        K = SEGMENT_SLOTS
        ints = np.zeros((K + 1) * n, np.int32)   # discs away from the walls: none near
        hist = np.zeros(K * n + 4 * w.segment_count, np.float64)
        roll_w = np.zeros(K * n, np.float64)
        walls.read_history(slot, slot.wall_slots, ints, hist, roll_w)
        if not lay.identity:
            ints = lay.discs_out(ints.reshape(n, K + 1)).ravel()
            hist = np.concatenate([lay.discs_out(hist[:K * n].reshape(n, K)).ravel(), hist[K * n:]])
            roll_w = lay.discs_out(roll_w.reshape(n, K)).ravel()
        out.update(list_start=start, list_disc=disc, list_shear=shear, list_roll=roll,
                   list_build_position=lay.discs_out(build.reshape(n, 2)), segment_near=ints,
                   segment_history=hist, segment_roll=roll_w, body_order=lay.order_or_range(),
                   wall_shift=np.float64(slot.wall_shift[None]),
                   step_count=np.int64(self.step_count), time=np.float64(self.time),
                   dt=np.float64(self.dt), rebuild_count=np.int64(self.rebuild_count),
                   clock=np.array([self.clock[0], float(self.clock[1])], np.float64),
                   format_version=np.int64(FORMAT_VERSION))
        if w.effects.external:
            out["external_force"], out["external_torque"] = w.external_force.copy(), w.external_torque.copy()
        return out

    def load_state_dict(self, d: dict) -> None:
        """Set the whole state from ``state_dict()`` output (of a world with the same
        description); the next step is the one the saved run would have taken."""
        w = self.world
        slot = w.check_alive()
        n = w.disc_count
        missing = [k for k in _KEYS if k not in d]
        if "format_version" in d and int(d["format_version"]) != FORMAT_VERSION:
            raise ValueError(f"load_state_dict: state format {int(d['format_version'])}, this "
                             f"taichidem reads {FORMAT_VERSION}")
        if w.effects.periodic:
            missing += [k for k in ("list_image", "cell") if k not in d]
        if missing:
            raise ValueError(f"load_state_dict: missing {missing}")
        start = np.asarray(d["list_start"], np.int32)
        if start.shape != (n + 1,) or np.asarray(d["body_position"]).shape != (w.body_count, 2) \
                or np.shape(d["wall_motion"]) != (w.wall_count, 6):
            raise ValueError(f"load_state_dict: the state is of another world (list of "
                             f"{start.size - 1} discs, {np.asarray(d['body_position']).shape[0]} "
                             f"bodies, {np.shape(d['wall_motion'])[0]} walls; this world has {n} discs, "
                             f"{w.body_count} bodies, {w.wall_count} walls)")
        total = int(start[-1])
        order = d.get("body_order")   # a state from before the memory order: the user's order
        if order is not None and np.shape(order) != (w.body_count,):
            raise ValueError(f"load_state_dict: body_order has {np.size(order)} entries, this world "
                             f"has {w.body_count} bodies")
        if not np.array_equal(w.layout.order_or_range(), np.arange(w.body_count) if order is None else order):
            w.set_order(order)
        lay = w.layout
        w.set_disc_radius(np.asarray(d["disc_radius"], np.float64), np.asarray(d["disc_offset"], np.float64))
        w.set_state({k: d[k] for k in w.STATE_FIELDS[:4]})
        if total > slot.list_capacity:
            slot.alloc_list(int(total * 1.3) + 16)
        xy = lay.discs_in(np.asarray(d["disc_position"]).reshape(n, 2))
        _upload_positions(slot, np.ascontiguousarray(np.ravel(xy), np.float64))
        if "disc_force" in d and np.shape(d["disc_force"]) == (n, 2):   # the last step's, as reported
            _upload_disc_force(slot, np.ascontiguousarray(np.ravel(lay.discs_in(d["disc_force"])), np.float64))
        rows = np.asarray(d["list_disc"], np.int32)
        shear, roll = np.asarray(d["list_shear"], np.float64), np.asarray(d["list_roll"], np.float64)
        if w.effects.periodic:
            start, rows, shear, roll, image = lay.rows_in(start, rows, shear, roll,
                                                          np.asarray(d["list_image"]).reshape(-1, 2))
            rows = neighbors.encode_rows(rows, image[:, 0], image[:, 1])
            cell.write_cell(slot, np.ascontiguousarray(d["cell"], np.float64))
        else:
            start, rows, shear, roll = lay.rows_in(start, rows, shear, roll)
        build = lay.discs_in(np.asarray(d["list_build_position"], np.float64).reshape(n, 2))
        neighbors.import_rows(slot, slot.neighbor_disc, slot.neighbor_shear, self.current,
                              np.ascontiguousarray(start, np.int32), np.ascontiguousarray(rows, np.int32),
                              np.ascontiguousarray(shear, np.float64), np.ascontiguousarray(roll, np.float64),
                              np.ascontiguousarray(np.ravel(build), np.float64))
        w.set_control(np.asarray(d["wall_control_f"], np.float64), np.asarray(d["wall_control_i"], np.int64))
        m = np.asarray(d["wall_motion"], np.float64)
        w.set_wall_motion(pivot=m[:, 0:2], angle=m[:, 2], velocity=m[:, 3:5], spin=m[:, 5])
        w.set_wall_sums(np.asarray(d["wall_sums"], np.float64))
        K = SEGMENT_SLOTS
        near = np.asarray(d["segment_near"], np.int32)
        hist, roll_w = np.asarray(d["segment_history"], np.float64), np.asarray(d["segment_roll"], np.float64)
        if not lay.identity:
            near = lay.discs_in(near.reshape(n, K + 1)).ravel()
            hist = np.concatenate([lay.discs_in(hist[:K * n].reshape(n, K)).ravel(), hist[K * n:]])
            roll_w = lay.discs_in(roll_w.reshape(n, K)).ravel()
        near = np.ascontiguousarray(near, np.int32)
        candidates = walls.history_candidates(near)
        if candidates > slot.wall_slots.capacity:
            slot.grow_wall_slots(fields.capacity(candidates, slot.wall_slots.capacity))
        walls.write_history(slot, slot.wall_slots, near, np.ascontiguousarray(hist), np.ascontiguousarray(roll_w))
        # set_wall_motion placed the end points from the saved poses; the wall shift since the
        # last rebuild is the one saved
        slot.wall_shift[None] = float(d["wall_shift"])
        if w.effects.external:
            w.set_external_load(d["external_force"], d["external_torque"])
        self.step_count = int(d["step_count"])
        self.time = float(d["time"])
        self.dt = float(d["dt"])
        self.rebuild_count = int(d["rebuild_count"])
        clock = d.get("clock")   # a state from before the motion clock: it starts here
        self.set_clock(*((float(clock[0]), int(clock[1])) if clock is not None else (self.time, self.step_count)))


def shrink(d: dict, keep_b: np.ndarray, keep_d: np.ndarray) -> dict:
    """A ``state_dict`` without the bodies and discs not kept (``World.remove``): per-body and
    per-disc arrays filtered, the neighbour list's rows of removed discs (either end) dropped and
    the others renumbered, so every remaining pair keeps its shear spring; the same for the wall
    candidates and the discs' segment slots."""
    n = keep_d.size
    renumber = np.cumsum(keep_d) - 1
    out = dict(d)
    if "body_order" in d:   # the kept bodies keep their field rows' order
        out["body_order"] = kept_order(d["body_order"], keep_b)
    for k in ("body_position", "body_angle", "body_velocity", "body_spin", "external_force", "external_torque"):
        if k in d:
            out[k] = np.asarray(d[k])[keep_b]
    for k in ("disc_position", "disc_force", "disc_radius", "disc_offset", "list_build_position"):
        if k in d:
            out[k] = np.asarray(d[k])[keep_d]
    start = np.asarray(d["list_start"], np.int64)
    disc = np.asarray(d["list_disc"], np.int64)
    owner = np.repeat(np.arange(n), np.diff(start))
    row = keep_d[owner] & keep_d[disc]
    counts = np.bincount(renumber[owner[row]], minlength=int(keep_d.sum()))
    out["list_start"] = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    out["list_disc"] = renumber[disc[row]].astype(np.int32)
    out["list_shear"] = np.asarray(d["list_shear"])[row]
    out["list_roll"] = np.asarray(d["list_roll"])[row]
    if "list_image" in d:
        out["list_image"] = np.asarray(d["list_image"])[row]
    K = SEGMENT_SLOTS
    out["segment_near"] = np.asarray(d["segment_near"]).reshape(n, K + 1)[keep_d].ravel()
    hist = np.asarray(d["segment_history"])
    out["segment_history"] = np.concatenate([hist[:K * n].reshape(n, K)[keep_d].ravel(), hist[K * n:]])
    out["segment_roll"] = np.asarray(d["segment_roll"]).reshape(n, K)[keep_d].ravel()
    return out


_KEYS = ("body_position", "body_angle", "body_velocity", "body_spin", "disc_position", "disc_radius",
         "disc_offset", "wall_motion", "wall_sums", "wall_control_f", "wall_control_i", "segment_near",
         "segment_history", "segment_roll", "list_start", "list_disc", "list_shear", "list_roll", "list_build_position",
         "wall_shift",
         "step_count", "time", "dt", "rebuild_count", "format_version")


@ti.kernel
def _upload_disc_force(s: ti.template(), f: F64):
    for i in range(s.disc_count[None]):
        s.disc_force[i] = ti.Vector([ti.cast(f[2 * i], float), ti.cast(f[2 * i + 1], float)])


@ti.kernel
def _upload_positions(s: ti.template(), pos: F64):
    for i in range(s.disc_count[None]):
        s.disc_position[i] = ti.Vector([ti.cast(pos[2 * i], float), ti.cast(pos[2 * i + 1], float)])
