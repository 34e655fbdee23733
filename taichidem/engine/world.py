"""A world: the description of a scene placed in a slot of Taichi fields.

Owns: ``World`` (what a run does not change - discs, bodies, materials, wall stiffnesses - plus
the lease of the field slot that also holds the state), the copies between numpy and the slot
(static data up once; ``state()`` down and ``set_state()`` up, each one kernel launch), and the
lifetime of the lease (``destroy()``, or when the world is garbage-collected; a world used after
``destroy()`` raises ``RuntimeError``). Contact history, neighbour list, step count and time are
the simulation's ``State`` (``taichidem.engine.state``).

Over 500 lines because the upload and read-back of every kind of field (bodies, discs,
materials, walls, segment walls, reserve capacity) live beside the lease they belong to.
"""

import math
import weakref
from dataclasses import replace

import numpy as np
import taichi as ti

from taichidem.engine import cell, fields, motion, walls
from taichidem.engine.exact import sincos
from taichidem.engine.order import Layout
from taichidem.engine.runtime import ensure_init, runtime_generation
from taichidem.scene.description import WorldDescription
from taichidem.scene.materials import damping_ratio
from taichidem.scene.motion import pack_motions
from taichidem.scene.segments import flatten_segments
from taichidem.scene.validate import check_range
from taichidem.scene.walls import WALL_INWARD_NORMAL, WALL_NAMES


def series(k1, k2):
    """Two springs in series [N/m] (PFC linear model with ball/wall stiffnesses); 0 if either is 0."""
    return 0.0 if k1 <= 0 or k2 <= 0 else k1 * k2 / (k1 + k2)


def _zeta(desc: WorldDescription, *materials) -> float:
    """Normal damping ratio of a contact of these materials: from the smallest restitution
    given, else the scene's damping_normal."""
    given = [m.restitution for m in materials if m.restitution is not None]
    return damping_ratio(min(given)) if given else float(desc.damping_normal)


def contact_tables(desc: WorldDescription):
    """Disc-disc and disc-wall contact properties from the materials and walls (docs/physics.md):
    stiffness in series, friction = min of the two, normal damping ratio from the restitution.
    Returns (pair (M,M,4), wall (M,W,4)) with columns kn, ks, mu, zeta_n; the walls are the box
    walls, then the segment walls (``wall_geometry``)."""
    mats = desc.materials
    walls = (*desc.walls, *desc.segment_walls)
    pair = np.zeros((len(mats), len(mats), 4))
    for a, ma in enumerate(mats):
        for b, mb in enumerate(mats):
            pair[a, b] = (series(ma.kn, mb.kn), series(ma.ks, mb.ks), min(ma.friction, mb.friction),
                          _zeta(desc, ma, mb))
    wall = np.zeros((len(mats), len(walls), 4))
    for a, ma in enumerate(mats):
        for w, wl in enumerate(walls):
            wall[a, w] = (series(ma.kn, wl.kn), series(ma.ks, wl.ks), min(ma.friction, wl.friction),
                          _zeta(desc, ma))
    return pair, wall


def rolling_tables(desc: WorldDescription):
    """Rolling resistance per material pair (M, M, 3) and per material and wall (M, W, 3):
    mu_r, k_r [N m/rad] given (0: k_s R_eff^2 per contact), eta_r (``Material``: a pair takes the
    smaller mu_r and eta_r and the softer given k_r; a wall contact the smaller mu_r of the disc
    and the wall, the disc's k_r and eta_r)."""
    mats = desc.materials
    walls = (*desc.walls, *desc.segment_walls)
    pair = np.zeros((len(mats), len(mats), 3))
    for a, ma in enumerate(mats):
        for b, mb in enumerate(mats):
            given = [k for k in (ma.rolling_stiffness, mb.rolling_stiffness) if k is not None]
            pair[a, b] = (min(ma.rolling_friction, mb.rolling_friction), min(given) if given else 0.0,
                          min(ma.rolling_damping, mb.rolling_damping))
    wall = np.zeros((len(mats), len(walls), 3))
    for a, ma in enumerate(mats):
        for w, wl in enumerate(walls):
            wall[a, w] = (min(ma.rolling_friction, wl.rolling_friction), ma.rolling_stiffness or 0.0,
                          ma.rolling_damping)
    return pair, wall


#: the box walls are walls 0..3 of the one wall system (left, right, bottom, top)
BOX_WALLS = 4


def wall_geometry(desc: WorldDescription) -> dict:
    """Every wall of ``desc`` as segments (``taichidem.engine.walls``): the four box walls
    first, one segment each (one-sided walls: half-planes, the segment places the line; it
    reaches the box's size past the other walls, for pictures), directed so that the normal left
    of a -> b points into the box; then the segment walls.
    ``flatten_segments`` arrays (``a0``, ``b0`` relative to the pivot, ``wall``, ``prev``,
    ``next``, ``pivot``) plus ``n0`` (S, 2), each segment's unit normal at the start, and
    ``sided`` (W,), 1 for a one-sided wall (the box's)."""
    xl, xr, yb, yt = (float(w.position) for w in desc.walls)
    m = max(xr - xl, yt - yb)
    ym, xm = 0.5 * (yb + yt), 0.5 * (xl + xr)
    box = [((xl, yt + m), (xl, yb - m), (xl, ym)), ((xr, yb - m), (xr, yt + m), (xr, ym)),
           ((xl - m, yb), (xr + m, yb), (xm, yb)), ((xr + m, yt), (xl - m, yt), (xm, yt))]
    user = flatten_segments(desc.segment_walls)
    pivot = np.array([p for _, _, p in box] + user["pivot"].tolist(), np.float64).reshape(-1, 2)
    a0 = np.concatenate([np.array([a for a, _, _ in box]) - pivot[:4], user["a0"]])
    b0 = np.concatenate([np.array([b for _, b, _ in box]) - pivot[:4], user["b0"]])
    ab = b0 - a0
    n0 = np.column_stack([-ab[:, 1], ab[:, 0]]) / np.sqrt(ab[:, 0] * ab[:, 0] + ab[:, 1] * ab[:, 1])[:, None]
    shift = lambda k: np.where(k >= 0, k + BOX_WALLS, k)  # noqa: E731
    return dict(a0=a0, b0=b0, n0=n0, pivot=pivot,
                wall=np.concatenate([np.arange(BOX_WALLS), user["wall"] + BOX_WALLS]).astype(np.int32),
                prev=np.concatenate([[-1] * BOX_WALLS, shift(user["prev"])]).astype(np.int32),
                next=np.concatenate([[-1] * BOX_WALLS, shift(user["next"])]).astype(np.int32),
                sided=np.array([1] * BOX_WALLS + [0] * len(desc.segment_walls), np.int32))


def wall_names(desc: WorldDescription) -> tuple[str, ...]:
    """The walls' names in the order of the one wall system: the box walls, then each segment
    wall's name (or ``segment k``)."""
    return (*WALL_NAMES, *(sw.name or f"segment {k}" for k, sw in enumerate(desc.segment_walls)))


def default_control(desc: WorldDescription) -> tuple[np.ndarray, np.ndarray]:
    """Each wall's control rows (``walls.set_control``) as the description gives them: the box
    walls without control (their direction the inward normal; their servo, once one is set,
    reads the sums of the step before, as PFC's), the segment walls with their force servo where
    they have one (gain ``SEGMENT_SERVO_GAIN``, every step, from the sums of the step itself)."""
    nw = BOX_WALLS + len(desc.segment_walls)
    f = np.zeros((nw, 8))
    i = np.zeros((nw, 6), np.int64)
    f[:BOX_WALLS, 1:3] = WALL_INWARD_NORMAL
    i[:, 1] = 1
    i[:, 2:4] = -1
    i[:BOX_WALLS, 5] = 1   # the box walls' servo reads the step before (PFC's), the segment walls' this step
    for k, sw in enumerate(desc.segment_walls):
        w = BOX_WALLS + k
        f[w, 3] = f[w, 4] = sw.servo_speed
        f[w, 5] = SEGMENT_SERVO_GAIN
        if sw.servo_force is not None:
            f[w, 0], f[w, 1:3] = sw.servo_force, sw.servo_direction
            i[w, 0] = 1
    return f, i


#: G of a segment wall's force servo: half the step that would cancel the error
SEGMENT_SERVO_GAIN = 0.5


def box_axis(v: np.ndarray) -> np.ndarray:
    """The box walls' components along their axes (x left, x right, y bottom, y top) of a
    per-wall (W, 2) array (pivots, velocities)."""
    return np.array([v[0, 0], v[1, 0], v[2, 1], v[3, 1]], np.float64)


def unpack_walls(f: np.ndarray, nw: int) -> dict:
    """The ``walls.pack_wall`` values of ``nw`` walls as ``World.wall_state`` arrays (copies)."""
    f = np.array(f[:walls.PACKED * nw], np.float64).reshape(nw, walls.PACKED)
    return dict(pivot=f[:, 0:2], angle=f[:, 2], velocity=f[:, 3:5], spin=f[:, 5], force=f[:, 6:8],
                torque=f[:, 8], stiffness=f[:, 9], contacts=f[:, 10].astype(np.int64), damping=f[:, 11])


def motions_of(desc: WorldDescription) -> dict:
    """The movers of ``desc`` (segment walls with a function of time, in wall order, then the
    held bodies of ``body_motion``) as ``pack_motions`` arrays, with ``target`` (M,): the wall
    index, or -1 - the body index."""
    walls = [(BOX_WALLS + w, wl.motion) for w, wl in enumerate(desc.segment_walls) if wl.motion.timed]
    movers = walls + [(-1 - int(b), m) for b, m in desc.body_motion]
    out = pack_motions([m for _, m in movers])
    out["target"] = np.array([t for t, _ in movers], np.int32)
    return out


def grid_shape(desc: WorldDescription, cell_size: float, margin: float) -> tuple[float, float, int, int]:
    """Grid over the box plus ``margin`` (a fraction of the box) on each side and one border
    cell: origin x, origin y, cells along x and y. Discs outside are clamped into border cells,
    which never loses a contact (clamping keeps neighbours within one cell of each other)."""
    xl, xr, yb, yt = (w.position for w in desc.walls)
    width, height = xr - xl, yt - yb
    ox = xl - margin * width - cell_size
    oy = yb - margin * height - cell_size
    nx = max(1, int(math.ceil((1 + 2 * margin) * width / cell_size)) + 2)
    ny = max(1, int(math.ceil((1 + 2 * margin) * height / cell_size)) + 2)
    return ox, oy, nx, ny


# grid cells a world reserves: enough for any skin with the default margin (cell size >= 2 r_max)
GRID_MARGIN = 0.25
#: largest contact grid a world may ask for (4 bytes a cell and more): 2^25 cells
MAX_GRID_CELLS = 2 ** 25


def kind_of(desc: WorldDescription) -> fields.Kind:
    return fields.Kind(effects=desc.effects(), multi_material=len(desc.materials) > 1)


class World:
    """The model of a scene (``desc``) and its fields. Sizes: ``disc_count`` discs,
    ``body_count`` bodies, 4 walls, ``material_count`` materials."""

    STATE_FIELDS = ("body_position", "body_angle", "body_velocity", "body_spin",
                    "wall_position", "wall_velocity")

    def __init__(self, desc: WorldDescription, *, reserve: tuple[int, int] = (0, 0),
                 start_overlaps: bool = True):
        """``reserve``: (bodies, discs) the world must be able to hold, for bodies inserted
        during a run (``append``) without new fields or kernels. ``start_overlaps=False``: the
        description's limit of overlaps between bodies is not checked (``Simulation``'s
        ``check_start=False``)."""
        ensure_init()
        desc.validate(overlaps=start_overlaps)
        self.desc = desc
        self.disc_count = n = desc.disc_count
        self.body_count = b = desc.body_count
        self.material_count = m = len(desc.materials)
        self.effects = desc.effects()
        self.kind = kind_of(desc)
        r_max = float(desc.disc_radius.max())
        _, _, nx, ny = grid_shape(desc, 2.0 * r_max, GRID_MARGIN)
        if nx * ny > MAX_GRID_CELLS:  # refused before any field is made (a half-built field poisons Taichi)
            raise ValueError(f"disc_radius: the largest radius {r_max:.4g} m is too small for this box: "
                             f"its contact grid would have {nx * ny:.3g} cells (box / 2 r_max per "
                             f"side), at most {MAX_GRID_CELLS} are allowed")
        if self.effects.periodic and max(n, int(reserve[1])) > cell.MAX_DISCS:
            raise ValueError(f"a periodic cell holds at most {cell.MAX_DISCS} discs; this world has {n}")
        self.segments = wall_geometry(desc)
        self.segment_count = int(self.segments["wall"].size)
        self.wall_count = BOX_WALLS + len(desc.segment_walls)
        self.wall_names = wall_names(desc)
        rb, rd = (check_range("reserve bodies", reserve[0], low=0, integer=True),
                  check_range("reserve discs", reserve[1], low=0, integer=True))
        self.motions = motions_of(desc)
        self.slot = fields.lease(self.kind, max(n, rd), max(b, rb), nx * ny, m,
                                 self.segment_count, self.wall_count,
                                 max(len(self.motions["target"]), 1), max(len(self.motions["knot"]), 1))
        self._generation = runtime_generation()
        self._finalizer = weakref.finalize(self, fields.release, self.slot)
        self.version = 0  # bumped whenever state is set from outside (the simulation then rebuilds)
        self.pair_table, self.wall_table = contact_tables(desc)
        self.roll_tables = rolling_tables(desc)   # (pair, wall): mu_r, k_r given or 0, eta_r
        # current radii and offsets (set_disc_radius); a radius expansion starts them shrunk
        self.radius_np = np.array(desc.disc_radius, np.float64) * desc.start_scale
        self.offset_np = np.array(desc.disc_offset, np.float64) * desc.start_scale
        self.layout = Layout(desc.body_disc_start)   # the fields' order: the user's until re-sorted
        self._upload_static(desc)
        _clear_discs(self.slot, 0, n)  # a reused slot holds the last world's forces
        self.upload_walls()
        self._upload_body_extras(desc)
        if self.effects.motion:
            self._upload_motion()
        self.upload_cell()
        self.set_state(dict(body_position=desc.body_position, body_angle=desc.body_angle,
                            body_velocity=desc.body_velocity, body_spin=desc.body_spin,
                            wall_position=np.array([w.position for w in desc.walls]),
                            wall_velocity=np.array([w.velocity for w in desc.walls])))

    # ---- lifetime ----------------------------------------------------------
    @property
    def alive(self) -> bool:
        """True until ``destroy()`` (and while the Taichi runtime that made it runs)."""
        return self._finalizer.alive and self._generation == runtime_generation()

    def check_alive(self) -> fields.Slot:
        """The slot, or RuntimeError if the world was destroyed or Taichi was reset since."""
        if not self._finalizer.alive:
            raise RuntimeError("this World was destroyed (World.destroy()); build a new World")
        if self._generation != runtime_generation():
            raise RuntimeError("the Taichi runtime this World lived in was reset (ti.reset()) since "
                               "it was built; build a new World")
        return self.slot

    def destroy(self) -> None:
        """Give the fields back to the pool now (also done when the world is garbage-collected).
        Any later use of this world, or of the simulation on it, raises RuntimeError."""
        self._finalizer()

    # ---- numpy <-> fields -------------------------------------------------
    def _upload_static(self, desc: WorldDescription) -> None:
        n, b, m = self.disc_count, self.body_count, self.material_count
        lay = self.layout
        flo = np.concatenate([lay.discs_in(self.radius_np), np.ravel(lay.discs_in(self.offset_np)),
                              lay.bodies_in(desc.body_mass), lay.bodies_in(desc.body_inertia),
                              self.pair_table.ravel()])
        body = desc.disc_body if lay.identity else lay.disc_body_in()
        ints = np.concatenate([body, lay.discs_in(desc.disc_material), lay.start]).astype(np.int32)
        _upload_static(self.slot, np.ascontiguousarray(flo, np.float64), ints, n, b, m)

    def set_order(self, body_order) -> None:
        """Keep the bodies in the fields in ``body_order`` (``order.Layout``: field row k holds
        the user's body ``body_order[k]``): the static fields, flags, loads and movers are
        written anew; the state is the caller's to load (``State.load_state_dict``)."""
        self.check_alive()
        self.layout = Layout(self.desc.body_disc_start, body_order)
        self._upload_static(self.desc)
        if self.effects.kinematic:
            flags = self.layout.bodies_in(self.desc.body_kinematic)
            _upload_kinematic(self.slot, np.ascontiguousarray(flags, np.int32))
        if self.effects.external:
            self.set_external_load(self.external_force, self.external_torque)
        if self.effects.motion:
            self._upload_motion()
        self.version += 1

    def upload_walls(self) -> None:
        """Every wall as the description gives it: its segments, pivot, contact table, motion
        at t = 0 and control (``default_control``)."""
        seg, nw = self.segments, self.wall_count
        flo = np.concatenate([np.column_stack([seg["a0"], seg["b0"], seg["n0"]]).ravel(),
                              seg["pivot"].ravel(), self.wall_table.ravel()])
        ints = np.concatenate([np.column_stack([seg["wall"], seg["prev"], seg["next"]]).ravel(), seg["sided"]])
        walls.upload_walls(self.slot, np.ascontiguousarray(flo, np.float64), np.ascontiguousarray(ints, np.int32),
                           self.segment_count, nw, self.material_count)
        start = np.zeros((nw, 3))
        for w, wl in enumerate(self.desc.walls):
            start[w, w // 2] = wl.velocity
        for k, sw in enumerate(self.desc.segment_walls):
            start[BOX_WALLS + k] = sw.motion.velocity_at(0.0)   # (vx, vy, spin) at t = 0
        self.set_wall_motion(pivot=seg["pivot"], angle=np.zeros(nw), velocity=start[:, :2], spin=start[:, 2])
        self.set_control(*default_control(self.desc))
        if self.effects.rolling:
            walls.upload_rolling(self.slot, np.ascontiguousarray(np.concatenate([t.ravel() for t in self.roll_tables])),
                                 self.material_count, nw)

    def upload_cell(self) -> None:
        """The description's periodic cell as at t = 0 (nothing without one)."""
        c = self.desc.cell
        if c is None:
            return
        f = np.zeros(cell.CELL_VALUES, np.float64)
        f[0:2], f[2:4] = c.origin, (c.width, c.height)
        f[5], f[7], f[8], f[9], f[10] = c.shear_rate, c.pressure or 0.0, c.gain, c.max_strain_rate, 1.0
        cell.write_cell(self.slot, f)

    def cell_values(self) -> np.ndarray:
        """The periodic cell's state (``taichidem.engine.cell.read_cell``)."""
        f = np.empty(cell.CELL_VALUES, np.float64)
        cell.read_cell(self.check_alive(), f)
        return f

    def _upload_motion(self) -> None:
        """The movers of ``self.motions`` (``motions_of``) into the slot."""
        mv = self.motions
        target = mv["target"]
        if not self.layout.identity:   # a held body's mover drives its field row
            body = np.maximum(-1 - target, 0)
            target = np.where(target < 0, -1 - self.layout.inv_body[body], target)
        ints = np.concatenate([np.column_stack([target, mv["mode"]]).ravel(),
                               np.column_stack([mv["kind"], mv["start"], mv["count"]]).ravel()])
        flo = np.concatenate([mv["param"].ravel(), mv["knot"].ravel()])
        motion.upload_motion(self.slot, np.ascontiguousarray(ints, np.int32),
                             np.ascontiguousarray(flo, np.float64), len(mv["target"]), len(mv["knot"]))

    def _upload_body_extras(self, desc: WorldDescription) -> None:
        if self.effects.kinematic:
            _upload_kinematic(self.slot, np.ascontiguousarray(self.layout.bodies_in(desc.body_kinematic), np.int32))
        if self.effects.external:
            force = desc.body_force if desc.body_force is not None else np.zeros((self.body_count, 2))
            torque = desc.body_torque if desc.body_torque is not None else np.zeros(self.body_count)
            self.set_external_load(force, torque)

    def append(self, part: WorldDescription) -> None:
        """Add the bodies of ``part`` (same materials; built with ``WorldBuilder.finalize``) to
        this world, at their positions and velocities in ``part``, without new fields or
        kernels: they must fit the slot (``reserve`` at construction) and keep the world's kind
        (no effect the world was not compiled with). The description grows by them (its
        initial state then holds each body where it entered)."""
        slot = self.check_alive()
        desc = self.desc
        if tuple(part.materials) != tuple(desc.materials):
            raise ValueError("insert: the new bodies must use the scene's materials (build them "
                             "with WorldBuilder(materials=<the scene's materials>))")
        n0, b0 = self.disc_count, self.body_count
        n, b = n0 + part.disc_count, b0 + part.body_count
        if n > slot.disc_capacity or b > slot.body_capacity:
            raise ValueError(
                f"insert: {b} bodies / {n} discs exceed what this simulation holds "
                f"({slot.body_capacity} bodies, {slot.disc_capacity} discs); build it with "
                f"reserve=(bodies, discs) at least ({b}, {n})")

        def cat(name, default):
            a, p = getattr(desc, name), getattr(part, name)
            if a is None and p is None:
                return None
            a = default(desc.body_count) if a is None else a
            p = default(part.body_count) if p is None else p
            return np.concatenate([a, p])
        merged = replace(
            desc,
            disc_body=np.concatenate([desc.disc_body, part.disc_body + b0]).astype(np.int32),
            disc_offset=np.concatenate([desc.disc_offset, part.disc_offset]),
            disc_radius=np.concatenate([desc.disc_radius, part.disc_radius]),
            disc_material=np.concatenate([desc.disc_material, part.disc_material]).astype(np.int32),
            body_disc_start=np.concatenate([desc.body_disc_start[:-1], part.body_disc_start + n0]).astype(np.int32),
            **{k: np.concatenate([getattr(desc, k), getattr(part, k)]) for k in (
                "body_mass", "body_inertia", "body_position", "body_angle", "body_velocity",
                "body_spin", "body_edges", "body_area")},
            body_outline=tuple(desc.body_outline or (None,) * b0)
            + tuple(part.body_outline or (None,) * part.body_count),
            body_kinematic=cat("body_kinematic", lambda k: np.zeros(k, bool)),
            body_force=cat("body_force", lambda k: np.zeros((k, 2))),
            body_torque=cat("body_torque", lambda k: np.zeros(k)))
        if part.body_motion:
            raise ValueError("insert: a body moved by a function of time must be in the scene from "
                             "the start (its motion is compiled with the scene)")
        if kind_of(merged) != self.kind:
            raise ValueError(
                f"insert: the new bodies need effects this simulation was not compiled with "
                f"({', '.join(sorted(set(merged.effects().names_on()) - set(self.effects.names_on())))}); "
                "build the scene with finalize(effects={...: True})")
        now = self.state()
        self.desc, self.disc_count, self.body_count = merged, n, b
        self.radius_np = np.concatenate([self.radius_np, part.disc_radius])
        self.offset_np = np.concatenate([self.offset_np, part.disc_offset])
        # the new bodies take the field rows after the others
        self.layout = Layout(merged.body_disc_start, None if self.layout.identity else
                             np.concatenate([self.layout.body_order, np.arange(b0, b)]))
        self._upload_static(merged)
        _clear_discs(slot, n0, n)
        if self.effects.kinematic:
            _upload_kinematic(slot, np.ascontiguousarray(self.layout.bodies_in(merged.body_kinematic), np.int32))
        if self.effects.external:
            self.set_external_load(np.concatenate([self.external_force, np.zeros((part.body_count, 2))]),
                                   np.concatenate([self.external_torque, np.zeros(part.body_count)]))
        self.set_state(dict(
            body_position=np.concatenate([now["body_position"], part.body_position]),
            body_angle=np.concatenate([now["body_angle"], part.body_angle]),
            body_velocity=np.concatenate([now["body_velocity"], part.body_velocity]),
            body_spin=np.concatenate([now["body_spin"], part.body_spin]),
            wall_position=now["wall_position"], wall_velocity=now["wall_velocity"]))

    def remove(self, gone) -> tuple[np.ndarray, np.ndarray]:
        """Take the bodies with indices ``gone`` out of the world (``Simulation.remove``): the
        description, the static fields and the kinematic flags, external loads and timed
        motions shrink to the others (renumbered in their order), in the same slot and kind
        (an effect the scene no longer needs stays compiled in). Returns the masks of the bodies
        and the discs kept; the state is the caller's to shrink and load."""
        self.check_alive()
        desc = self.desc
        keep_b = np.ones(self.body_count, bool)
        keep_b[np.asarray(gone, np.int64)] = False
        if not keep_b.any():
            raise ValueError("remove: a world needs at least one body; this would remove all "
                             f"{self.body_count}")
        timed = sorted({int(b) for b, _ in desc.body_motion} - set(np.flatnonzero(keep_b).tolist()))
        if timed:
            raise ValueError(f"remove: body(ies) {timed} move by a function of time (compiled with the "
                             "scene); they cannot be removed")
        keep_d = keep_b[desc.disc_body]
        renumber = np.cumsum(keep_b) - 1
        start = np.zeros(int(keep_b.sum()) + 1, np.int32)
        start[1:] = np.cumsum(np.diff(desc.body_disc_start)[keep_b])

        def per_body(a):
            return None if a is None else np.asarray(a)[keep_b]
        shrunk = replace(
            desc,
            disc_body=renumber[desc.disc_body[keep_d]].astype(np.int32),
            disc_offset=desc.disc_offset[keep_d], disc_radius=desc.disc_radius[keep_d],
            disc_material=desc.disc_material[keep_d].astype(np.int32), body_disc_start=start,
            **{k: np.asarray(getattr(desc, k))[keep_b] for k in (
                "body_mass", "body_inertia", "body_position", "body_angle", "body_velocity",
                "body_spin", "body_edges", "body_area")},
            body_outline=tuple(o for o, k in zip(desc.body_outline, keep_b, strict=True) if k)
            if desc.body_outline else (),
            body_kinematic=per_body(desc.body_kinematic), body_force=per_body(desc.body_force),
            body_torque=per_body(desc.body_torque),
            body_motion=tuple((int(renumber[b]), m) for b, m in desc.body_motion))
        lost = {k: v for k, v in self.effects.__dict__.items() if getattr(shrunk.effects(), k) != v}
        if lost:   # the slot's kind stays: what the scene no longer calls for stays compiled in
            shrunk = replace(shrunk, effects_forced=tuple(sorted(dict(shrunk.effects_forced, **lost).items())))
        if shrunk.body_kinematic is None and self.effects.kinematic:
            shrunk = replace(shrunk, body_kinematic=np.zeros(shrunk.body_count, bool))
        self.desc, self.disc_count, self.body_count = shrunk, int(keep_d.sum()), int(keep_b.sum())
        self.radius_np, self.offset_np = self.radius_np[keep_d], self.offset_np[keep_d]
        self.layout = Layout(start, self.layout.kept(keep_b))
        self._upload_static(shrunk)
        slot = self.slot
        if self.effects.kinematic:
            _upload_kinematic(slot, np.ascontiguousarray(self.layout.bodies_in(shrunk.body_kinematic), np.int32))
        if self.effects.external:
            self.set_external_load(self.external_force[keep_b], self.external_torque[keep_b])
        if self.effects.motion:
            self.motions = motions_of(shrunk)
            self._upload_motion()
        self.version += 1
        return keep_b, keep_d

    def set_local_damping(self, alpha: float) -> None:
        """PFC local damping coefficient in [0, 1) from now on (a scene built with local
        damping, or with ``finalize(effects={'local_damping': True})``); kept in the
        description, so a checkpoint carries it."""
        slot = self.check_alive()
        alpha = check_range("local_damping", alpha, low=0, high=1, high_open=True)
        if not self.effects.local_damping:
            raise ValueError("local damping was not compiled into this scene: build it with "
                             "local_damping > 0 or finalize(effects={'local_damping': True})")
        forced = dict(self.desc.effects_forced, local_damping=True)
        self.desc = replace(self.desc, local_damping=alpha, effects_forced=tuple(sorted(forced.items())))
        slot.local_damping[None] = alpha

    def set_external_load(self, force, torque=None) -> None:
        """External force (B, 2) [N per m] and torque (B,) [N m per m] on every body, kept until
        changed (a world built with the ``external`` effect)."""
        slot = self.check_alive()
        if not self.effects.external:
            raise ValueError("external loads need the 'external' effect: build the scene with "
                             "body_force/body_torque, or finalize(effects={'external': True})")
        force = np.asarray(force, np.float64)
        torque = np.zeros(self.body_count) if torque is None else np.asarray(torque, np.float64)
        if force.shape != (self.body_count, 2) or torque.shape != (self.body_count,) or \
                not (np.all(np.isfinite(force)) and np.all(np.isfinite(torque))):
            raise ValueError(f"external load: force must be ({self.body_count}, 2) and torque "
                             f"({self.body_count},) finite values [N per m, N m per m]")
        if np.any(torque != 0) and not self.effects.rotation:
            raise ValueError("external torque on bodies that cannot turn: build the scene with "
                             "finalize(effects={'rotation': True})")
        _upload_external(slot, np.ascontiguousarray(self.layout.bodies_in(force).ravel()),
                         np.ascontiguousarray(self.layout.bodies_in(torque)))
        self.external_force, self.external_torque = force.copy(), torque.copy()

    def set_wall_motion(self, *, pivot=None, angle=None, velocity=None, spin=None) -> None:
        """Set the walls' pivots (W, 2) [m], angles (W,) [rad] from their start, velocities
        (W, 2) [m/s] and spins (W,) [rad/s], in the order of ``wall_names``; those not given keep
        their values. A servo or platen wall's velocity is set by its control again at its next
        update. A new pivot or angle makes the simulation rebuild its lists before its next step."""
        slot = self.check_alive()
        nw = self.wall_count
        given = (pivot, angle, velocity, spin)
        now = self._walls_now() if any(v is None for v in given) else {}
        parts = []
        for name, value, shape in (("pivot", pivot, (nw, 2)), ("angle", angle, (nw,)),
                                   ("velocity", velocity, (nw, 2)), ("spin", spin, (nw,))):
            arr = now[name] if value is None else np.asarray(value, np.float64)
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise ValueError(f"walls: {name} must be {shape} finite values")
            parts.append(arr.reshape(nw, -1))
        if pivot is not None or angle is not None:  # a wall moved: the near lists are built anew
            self.version += 1
        walls.set_motion(slot, np.ascontiguousarray(np.hstack(parts).ravel()), nw)

    def set_control(self, f: np.ndarray, i: np.ndarray) -> None:
        """Every wall's control (``walls.set_control``): (W, 8) floats - target, direction (x,
        y), speed cap or platen speed, approach speed, gain, ramp, start time - and (W, 6) ints -
        mode (0 none, 1 force servo, 2 platen), interval, span walls a, b and axis, lag (1: from
        the sums of the step before). Checked by
        ``Simulation.set_wall_control`` and ``Simulation.set_segment_servo``; kept in
        ``control`` (a checkpoint saves it)."""
        slot = self.check_alive()
        self.control = (np.array(f, np.float64).reshape(self.wall_count, 8),
                        np.array(i, np.int64).reshape(self.wall_count, 6))
        walls.set_control(slot, np.ascontiguousarray(self.control[0].ravel()),
                          np.ascontiguousarray(self.control[1].ravel(), np.int32), self.wall_count)

    def set_wall_sums(self, sums: np.ndarray) -> None:
        """The last step's sums of every wall (W, 6: force x, y, torque, stiffness, contacts,
        damping), as ``wall_state`` reads them (a checkpoint restores them: the next step's
        servo reads them)."""
        walls.set_sums(self.check_alive(), np.ascontiguousarray(np.ravel(sums), np.float64), self.wall_count)

    def wall_state(self) -> dict:
        """Every wall now (``wall_names`` order): ``pivot`` (W, 2) [m], ``angle`` (W,) [rad],
        ``velocity`` (W, 2) [m/s], ``spin`` (W,) [rad/s], and the last step's sums: ``force``
        (W, 2) [N] of the discs on each wall, ``torque`` (W,) [N m] about its pivot,
        ``stiffness`` (W,) [N/m] and ``damping`` (W,) [N s/m] along its control direction,
        ``contacts`` (W,); ``segments`` (S, 2, 2) end points [m]."""
        pts = np.empty(4 * self.segment_count, np.float64)
        walls.read_segments(self.check_alive(), pts)
        return self._walls_now() | dict(segments=pts.reshape(-1, 2, 2))

    def _walls_now(self) -> dict:
        """``wall_state`` without the end points (one launch)."""
        f = np.empty(walls.PACKED * self.wall_count, np.float64)
        walls.pack_walls(self.check_alive(), f)
        return unpack_walls(f, self.wall_count)

    def _layout(self):
        b, n = self.body_count, self.disc_count
        sizes = dict(body_position=2 * b, body_angle=b, body_velocity=2 * b, body_spin=b,
                     disc_position=2 * n, disc_force=2 * n)
        shapes = dict(body_position=(b, 2), body_velocity=(b, 2), disc_position=(n, 2),
                      disc_force=(n, 2))
        return sizes, shapes

    def state(self) -> dict:
        """Copies of the state now (numpy, float64): ``body_position`` (B, 2) [m],
        ``body_angle`` (B,) [rad], ``body_velocity`` (B, 2) [m/s], ``body_spin`` (B,) [rad/s],
        ``wall_position`` (4,) [m] and ``wall_velocity`` (4,) [m/s] of the box walls along their
        axes (x left, x right, y bottom, y top; world sign), ``disc_position`` (N, 2) [m],
        ``disc_force`` (N, 2) [N] (contact force sum of the last step). Every wall's pose and
        sums are ``wall_state()``; its loads ``Simulation.wall_loads()``."""
        slot = self.check_alive()
        sizes, shapes = self._layout()
        flat = np.empty(sum(sizes.values()), np.float64)
        _download_state(slot, flat)
        out, k = {}, 0
        lay = self.layout
        for name, size in sizes.items():
            a = flat[k:k + size].reshape(shapes.get(name, (size,)))
            out[name] = lay.bodies_out(a) if name.startswith("body") else lay.discs_out(a)
            k += size
        ws = self._walls_now()
        out["wall_position"] = box_axis(ws["pivot"])
        out["wall_velocity"] = box_axis(ws["velocity"])
        return out

    def set_state(self, state: dict) -> None:
        """Set body/wall state from numpy arrays (the ``STATE_FIELDS`` given; the others keep
        their values; ``state()`` output is accepted, its derived arrays ignored) and refresh
        disc positions from body poses. ``wall_position`` / ``wall_velocity`` move the box
        walls along their axes."""
        slot = self.check_alive()
        sizes, _ = self._layout()
        sizes = dict(sizes, wall_position=4, wall_velocity=4)
        # what state() returns may come back: its derived arrays are recomputed, not set
        unknown = sorted(set(state) - set(self.STATE_FIELDS) - {"disc_position", "disc_force"})
        if unknown:
            raise ValueError(f"set_state: unknown fields {unknown}; allowed {list(self.STATE_FIELDS)}")
        given = [k for k in self.STATE_FIELDS if k in state]
        bad = [k for k in given if np.size(state[k]) != sizes[k]]
        if bad:
            raise ValueError(f"set_state: wrong sizes for {bad}; expected {[sizes[k] for k in bad]} values")
        current = self.state() if len(given) < len(self.STATE_FIELDS) else {}
        parts = {k: np.ravel(np.asarray(state[k] if k in state else current[k], np.float64))
                 for k in self.STATE_FIELDS}
        for k in given:
            if not np.all(np.isfinite(parts[k])):
                raise ValueError(f"set_state: {k} has non-finite values; every value must be finite")
        box = parts["wall_position"]
        if "wall_position" in given and not (box[0] < box[1] and box[2] < box[3]):   # walls now may have crossed
            raise ValueError(f"set_state: wall_position {box.tolist()} must have left < right "
                             "and bottom < top")
        self.version += 1
        b = self.body_count
        lay = self.layout
        _upload_state(slot, np.concatenate([np.ravel(lay.bodies_in(parts[k].reshape(b, -1)))
                                            for k in self.STATE_FIELDS[:4]]), b)
        _refresh_discs(slot)
        if "wall_position" in given or "wall_velocity" in given:
            ws = self._walls_now()
            for w in range(BOX_WALLS):
                ws["pivot"][w, w // 2] = parts["wall_position"][w]
                ws["velocity"][w] = 0.0
                ws["velocity"][w, w // 2] = parts["wall_velocity"][w]
            self.set_wall_motion(pivot=ws["pivot"], velocity=ws["velocity"])

    def set_body_motion(self, bodies, *, velocity=None, spin=None) -> None:
        """Set the velocity (k, 2) or (2,) [m/s] and/or spin (k,) or scalar [rad/s] of the bodies
        with indices ``bodies`` (``Simulation.set_body_motion``)."""
        given = np.atleast_1d(np.asarray(bodies))
        if given.ndim > 1 or (given.size and given.dtype.kind not in "iu"):   # 0.7 is not body 0
            raise ValueError(f"bodies {given.tolist()}: give integer body indices in "
                             f"[0, {self.body_count - 1}]")
        idx = given.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= self.body_count):
            raise ValueError(f"bodies {idx.tolist()} out of range [0, {self.body_count - 1}]")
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
        now = self.state()
        update = {}
        for name, value in given_values.items():
            field = now[f"body_{name}"]
            field[idx] = value
            update[f"body_{name}"] = field
        self.set_state(update)

    def set_disc_radius(self, radius: np.ndarray, offset=None) -> None:
        """Change disc radii [m] (and body-frame offsets [m]) in place, e.g. for radius
        expansion. The simulation rebuilds its neighbour list before its next step."""
        slot = self.check_alive()
        radius = np.asarray(radius, np.float64)
        if radius.shape != (self.disc_count,) or not np.all(np.isfinite(radius)) or np.any(radius <= 0):
            raise ValueError(f"set_disc_radius: radius must be {self.disc_count} positive finite values")
        if offset is not None:
            offset = np.asarray(offset, np.float64)
            if offset.shape != (self.disc_count, 2) or not np.all(np.isfinite(offset)):
                raise ValueError(f"set_disc_radius: offset must be ({self.disc_count}, 2) finite values")
            self.offset_np = offset.copy()
        self.version += 1
        self.radius_np = radius.copy()
        _upload_discs(slot, np.ascontiguousarray(self.layout.discs_in(self.radius_np)),
                      np.ascontiguousarray(self.layout.discs_in(self.offset_np).ravel()))
        _refresh_discs(slot)

    def refresh_discs(self) -> None:
        """Recompute disc positions from body poses and the discs' body-frame offsets."""
        _refresh_discs(self.check_alive())

    def box(self) -> tuple[float, float, float, float]:
        """Current wall positions (x_left, x_right, y_bottom, y_top) [m]."""
        return tuple(float(v) for v in self.state()["wall_position"])


# ---- kernels (compiled once per slot) ------------------------------------------------
F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)
I32 = ti.types.ndarray(dtype=ti.i32, ndim=1)


@ti.kernel
def _upload_static(s: ti.template(), f: F64, i: I32, n: ti.i32, b: ti.i32, m: ti.i32):
    s.disc_count[None] = n
    s.body_count[None] = b
    for d in range(n):
        s.disc_radius[d] = ti.cast(f[d], float)
        if ti.static(s.effects.clumps):
            s.disc_offset[d] = ti.Vector([ti.cast(f[n + 2 * d], float), ti.cast(f[n + 2 * d + 1], float)])
            s.disc_body[d] = i[d]
        if ti.static(s.multi_material):
            s.disc_material[d] = i[n + d]
    for k in range(b):
        s.body_mass[k] = ti.cast(f[3 * n + k], float)
        s.body_inertia[k] = ti.cast(f[3 * n + b + k], float)
    if ti.static(s.effects.clumps):
        for k in range(b + 1):
            s.body_disc_start[k] = i[2 * n + k]
    for p, q in ti.ndrange(m, m):
        for c in ti.static(range(4)):
            s.pair_table[p, q][c] = ti.cast(f[3 * n + 2 * b + (p * m + q) * 4 + c], float)


@ti.kernel
def _upload_kinematic(s: ti.template(), flag: I32):
    for b in range(s.body_count[None]):
        s.body_kinematic[b] = flag[b]


@ti.kernel
def _upload_external(s: ti.template(), force: F64, torque: F64):
    for b in range(s.body_count[None]):
        s.body_external_force[b] = ti.Vector([ti.cast(force[2 * b], float), ti.cast(force[2 * b + 1], float)])
        s.body_external_torque[b] = ti.cast(torque[b], float)


@ti.kernel
def _clear_discs(s: ti.template(), d0: ti.i32, d1: ti.i32):
    """No forces for discs d0..d1-1 (new in the slot; the next rebuild finds the segments
    they are near)."""
    for d in range(d0, d1):
        s.disc_force[d] = ti.Vector([0.0, 0.0])
        s.disc_torque[d] = 0.0


@ti.kernel
def _upload_discs(s: ti.template(), radius: F64, offset: F64):
    for d in range(s.disc_count[None]):
        s.disc_radius[d] = ti.cast(radius[d], float)
        if ti.static(s.effects.clumps):
            s.disc_offset[d] = ti.Vector([ti.cast(offset[2 * d], float), ti.cast(offset[2 * d + 1], float)])


@ti.kernel
def _download_state(s: ti.template(), f: F64):
    n, b = s.disc_count[None], s.body_count[None]
    for k in range(b):
        for c in ti.static(range(2)):
            f[2 * k + c] = ti.cast(s.body_position[k][c], ti.f64)
            f[3 * b + 2 * k + c] = ti.cast(s.body_velocity[k][c], ti.f64)
        f[2 * b + k] = ti.cast(s.body_angle[k], ti.f64)
        f[5 * b + k] = ti.cast(s.body_spin[k], ti.f64)
    for d in range(n):
        for c in ti.static(range(2)):
            f[6 * b + 2 * d + c] = ti.cast(s.disc_position[d][c], ti.f64)
            f[6 * b + 2 * n + 2 * d + c] = ti.cast(s.disc_force[d][c], ti.f64)


@ti.kernel
def _upload_state(s: ti.template(), f: F64, b: ti.i32):
    for k in range(b):
        for c in ti.static(range(2)):
            s.body_position[k][c] = ti.cast(f[2 * k + c], float)
            s.body_velocity[k][c] = ti.cast(f[3 * b + 2 * k + c], float)
        s.body_angle[k] = ti.cast(f[2 * b + k], float)
        s.body_spin[k] = ti.cast(f[5 * b + k], float)


@ti.kernel
def _refresh_discs(s: ti.template()):
    for d in range(s.disc_count[None]):
        if ti.static(s.effects.clumps):
            b = s.disc_body[d]
            sn, c = sincos(s.body_angle[b])
            o = s.disc_offset[d]
            s.disc_position[d] = s.body_position[b] + ti.Vector([c * o[0] - sn * o[1], sn * o[0] + c * o[1]])
        else:   # as the step moves a disc that is its own body (its offset is 0)
            s.disc_position[d] = s.body_position[d]
