"""Taichi fields of one world: discs, bodies, walls (structure of arrays).

Owns: allocation of every field of a world at its exact size from a ``WorldDescription`` (one
``ti.FieldsBuilder`` tree, freed by ``destroy()`` or when the world is dropped), and the copies
between fields and numpy (``state()``, ``set_state()``, ``snapshot``-ready arrays). Static data
(disc radius, body of each disc, local offsets, mass, inertia, contact tables) is kept apart from
state (poses, velocities). The neighbour list and contact history live with the stepper
(``taichidem.step``), which owns the kernels.
"""


import weakref

import numpy as np
import taichi as ti

from .runtime import ensure_init
from .scene import WorldDescription

vec2 = ti.types.vector(2, float)


def series(k1, k2):
    """Two springs in series [N/m] (PFC linear model with ball/wall stiffnesses); 0 if either is 0."""
    return 0.0 if k1 <= 0 or k2 <= 0 else k1 * k2 / (k1 + k2)


def contact_tables(desc: WorldDescription):
    """Disc-disc and disc-wall contact properties from the materials and walls (DESIGN §3):
    stiffness in series, friction = min of the two. Returns (pair (M,M,3), wall (M,4,3)) with
    columns kn, ks, mu."""
    mats, walls = desc.materials, desc.walls
    pair = np.zeros((len(mats), len(mats), 3))
    for a, ma in enumerate(mats):
        for b, mb in enumerate(mats):
            pair[a, b] = series(ma.kn, mb.kn), series(ma.ks, mb.ks), min(ma.friction, mb.friction)
    wall = np.zeros((len(mats), 4, 3))
    for a, ma in enumerate(mats):
        for w, wl in enumerate(walls):
            wall[a, w] = series(ma.kn, wl.kn), series(ma.ks, wl.ks), min(ma.friction, wl.friction)
    return pair, wall


@ti.data_oriented
class World:
    """Fields of a world. Sizes: disc_count discs, body_count bodies, 4 walls, M materials."""

    def __init__(self, desc: WorldDescription):
        ensure_init()
        desc.validate()
        self.desc = desc
        self.disc_count = n = desc.disc_count
        self.body_count = b = desc.body_count
        self.material_count = m = len(desc.materials)
        self.effects = desc.effects()
        fb = ti.FieldsBuilder()
        # static
        self.disc_body = ti.field(ti.i32)
        self.disc_material = ti.field(ti.i32)
        self.disc_radius = ti.field(float)
        self.disc_offset = ti.Vector.field(2, float)
        _soa(fb, n, self.disc_body, self.disc_material, self.disc_radius, self.disc_offset)
        self.body_mass = ti.field(float)
        self.body_inertia = ti.field(float)
        _soa(fb, b, self.body_mass, self.body_inertia)
        self.body_disc_start = ti.field(ti.i32)
        fb.dense(ti.i, b + 1).place(self.body_disc_start)
        self.pair_table = ti.Vector.field(3, float)      # kn, ks, mu per material pair
        fb.dense(ti.ij, (m, m)).place(self.pair_table)
        self.wall_table = ti.Vector.field(3, float)      # kn, ks, mu per material and wall
        fb.dense(ti.ij, (m, 4)).place(self.wall_table)
        # state
        self.disc_position = ti.Vector.field(2, float)   # world position [m]
        self.disc_force = ti.Vector.field(2, float)      # contact force sum [N]
        self.disc_torque = ti.field(float)               # moment of contact forces about the disc centre [N m]
        _soa(fb, n, self.disc_position, self.disc_force, self.disc_torque)
        self.disc_wall_shear = ti.Vector.field(4, float)  # wall shear springs [N]
        fb.dense(ti.i, n if self.effects.wall_shear else 1).place(self.disc_wall_shear)
        self.body_position = ti.Vector.field(2, float)
        self.body_velocity = ti.Vector.field(2, float)
        self.body_angle = ti.field(float)
        self.body_spin = ti.field(float)
        _soa(fb, b, self.body_position, self.body_velocity, self.body_angle, self.body_spin)
        self.wall_position = ti.field(float)   # x of left/right, y of bottom/top [m]
        self.wall_velocity = ti.field(float)   # along the wall's axis, world sign [m/s]
        self.wall_force = ti.field(float)      # summed normal contact force [N] (last step)
        self.wall_stiffness = ti.field(float)  # summed normal contact stiffness [N/m]
        self.wall_contacts = ti.field(ti.i32)  # number of disc contacts
        fb.dense(ti.i, 4).place(self.wall_position, self.wall_velocity, self.wall_force,
                                self.wall_stiffness, self.wall_contacts)
        self._tree = fb.finalize()
        self.version = 0  # bumped whenever state is set from outside (steppers then rebuild)
        self._finalizer = weakref.finalize(self, _destroy_tree, self._tree)
        self._load_static(desc)
        self.set_state(dict(body_position=desc.body_position, body_angle=desc.body_angle,
                            body_velocity=desc.body_velocity, body_spin=desc.body_spin,
                            wall_position=np.array([w.position for w in desc.walls]),
                            wall_velocity=np.array([w.velocity for w in desc.walls])))

    # ---- numpy <-> fields -------------------------------------------------
    # Whole groups of fields go through one kernel each (flat numpy arrays in a fixed layout):
    # Taichi compiles a from_numpy/to_numpy kernel per field (~0.1 s each), a new world would
    # otherwise pay ~2 s of compilation before its first step.
    def _load_static(self, desc: WorldDescription) -> None:
        pair, wall = contact_tables(desc)
        self.radius_np = np.array(desc.disc_radius, np.float64)  # current radii (set_disc_radius)
        flo = np.concatenate([desc.disc_radius, np.ravel(desc.disc_offset), desc.body_mass,
                              desc.body_inertia, pair.ravel(), wall.ravel()]).astype(np.float64)
        ints = np.concatenate([desc.disc_body, desc.disc_material, desc.body_disc_start]).astype(np.int32)
        self._upload_static(flo, ints)

    @ti.kernel
    def _upload_static(self, f: ti.types.ndarray(dtype=ti.f64, ndim=1), i: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        n, b, m = self.disc_count, self.body_count, self.material_count
        for d in range(n):
            self.disc_radius[d] = ti.cast(f[d], float)
            self.disc_offset[d] = ti.Vector([ti.cast(f[n + 2 * d], float), ti.cast(f[n + 2 * d + 1], float)])
            self.disc_body[d] = i[d]
            self.disc_material[d] = i[n + d]
        for k in range(b):
            self.body_mass[k] = ti.cast(f[3 * n + k], float)
            self.body_inertia[k] = ti.cast(f[3 * n + b + k], float)
        for k in range(b + 1):
            self.body_disc_start[k] = i[2 * n + k]
        for p, q in ti.ndrange(m, m):
            for c in ti.static(range(3)):
                self.pair_table[p, q][c] = ti.cast(f[3 * n + 2 * b + (p * m + q) * 3 + c], float)
        for p, q in ti.ndrange(m, 4):
            for c in ti.static(range(3)):
                self.wall_table[p, q][c] = ti.cast(f[3 * n + 2 * b + m * m * 3 + (p * 4 + q) * 3 + c], float)

    STATE_FIELDS = ("body_position", "body_angle", "body_velocity", "body_spin",
                    "wall_position", "wall_velocity")

    def _state_layout(self):
        b, n = self.body_count, self.disc_count
        sizes = dict(body_position=2 * b, body_angle=b, body_velocity=2 * b, body_spin=b,
                     wall_position=4, wall_velocity=4, disc_position=2 * n, wall_force=4)
        shapes = dict(body_position=(b, 2), body_velocity=(b, 2), disc_position=(n, 2))
        return sizes, shapes

    def state(self) -> dict:
        """Copies of the state (numpy, one kernel launch): body poses and velocities, disc
        positions, wall positions, velocities and forces."""
        sizes, shapes = self._state_layout()
        flat = np.empty(sum(sizes.values()), np.float64)
        self._download_state(flat)
        out, k = {}, 0
        for name, size in sizes.items():
            out[name] = flat[k:k + size].reshape(shapes.get(name, (size,)))
            k += size
        return out

    @ti.kernel
    def _download_state(self, f: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        n, b = self.disc_count, self.body_count
        for k in range(b):
            for c in ti.static(range(2)):
                f[2 * k + c] = ti.cast(self.body_position[k][c], ti.f64)
                f[3 * b + 2 * k + c] = ti.cast(self.body_velocity[k][c], ti.f64)
            f[2 * b + k] = ti.cast(self.body_angle[k], ti.f64)
            f[5 * b + k] = ti.cast(self.body_spin[k], ti.f64)
        for w in range(4):
            f[6 * b + w] = ti.cast(self.wall_position[w], ti.f64)
            f[6 * b + 4 + w] = ti.cast(self.wall_velocity[w], ti.f64)
            f[6 * b + 8 + 2 * n + w] = ti.cast(self.wall_force[w], ti.f64)
        for d in range(n):
            for c in ti.static(range(2)):
                f[6 * b + 8 + 2 * d + c] = ti.cast(self.disc_position[d][c], ti.f64)

    @ti.kernel
    def _upload_state(self, f: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        b = self.body_count
        for k in range(b):
            for c in ti.static(range(2)):
                self.body_position[k][c] = ti.cast(f[2 * k + c], float)
                self.body_velocity[k][c] = ti.cast(f[3 * b + 2 * k + c], float)
            self.body_angle[k] = ti.cast(f[2 * b + k], float)
            self.body_spin[k] = ti.cast(f[5 * b + k], float)
        for w in range(4):
            self.wall_position[w] = ti.cast(f[6 * b + w], float)
            self.wall_velocity[w] = ti.cast(f[6 * b + 4 + w], float)

    def set_state(self, state: dict) -> None:
        """Set body/wall state from numpy arrays (the ``STATE_FIELDS`` given; the others keep
        their values) and refresh disc positions from body poses."""
        self.version += 1
        sizes, _ = self._state_layout()
        given = [k for k in self.STATE_FIELDS if k in state]
        current = self.state() if len(given) < len(self.STATE_FIELDS) else {}
        flat = np.concatenate([np.ravel(np.asarray(state[k] if k in state else current[k], np.float64))
                               for k in self.STATE_FIELDS])
        expected = sum(sizes[k] for k in self.STATE_FIELDS)
        if flat.size != expected:
            bad = [k for k in given if np.size(state[k]) != sizes[k]]
            raise ValueError(f"set_state: wrong sizes for {bad}; expected {[sizes[k] for k in bad]} values")
        self._upload_state(flat)
        self.refresh_discs()

    def set_disc_radius(self, radius: np.ndarray, offset=None) -> None:
        """Change disc radii (and offsets) in place, e.g. for radius expansion. The stepper must
        rebuild its neighbour list afterwards (Stepper.run does so by itself)."""
        self.version += 1
        _put(self.disc_radius, radius)
        self.radius_np = np.array(radius, np.float64)
        if offset is not None:
            _put(self.disc_offset, offset)
        self.refresh_discs()

    @ti.kernel
    def refresh_discs(self):
        for d in range(self.disc_count):
            b = self.disc_body[d]
            c, s = ti.cos(self.body_angle[b]), ti.sin(self.body_angle[b])
            o = self.disc_offset[d]
            self.disc_position[d] = self.body_position[b] + ti.Vector([c * o[0] - s * o[1], s * o[0] + c * o[1]])

    def box(self) -> tuple[float, float, float, float]:
        """Current wall positions (x_left, x_right, y_bottom, y_top) [m]."""
        return tuple(float(v) for v in self.state()["wall_position"])

    def destroy(self) -> None:
        """Free the fields now (they are also freed when the world is garbage-collected)."""
        self._finalizer()

    @property
    def alive(self) -> bool:
        return self._finalizer.alive


def _put(field, array) -> None:
    """Copy a numpy array into a field in the field's own dtype (f32 worlds get f32 data, with
    no precision warning per field)."""
    from taichi.lang.util import to_numpy_type
    field.from_numpy(np.ascontiguousarray(array, dtype=to_numpy_type(field.dtype)))


def _soa(fb, size, *fields) -> None:
    """Place each field in its own dense array (structure of arrays): a neighbour's position is
    then 16 contiguous bytes, and neighbours close in space share cache lines."""
    for f in fields:
        fb.dense(ti.i, size).place(f)


def _destroy_tree(tree) -> None:
    try:
        tree.destroy()
    except Exception:  # Taichi already reset
        pass
