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
    def _load_static(self, desc: WorldDescription) -> None:
        _put(self.disc_body, desc.disc_body)
        _put(self.disc_material, desc.disc_material)
        _put(self.disc_radius, desc.disc_radius)
        _put(self.disc_offset, desc.disc_offset)
        _put(self.body_mass, desc.body_mass)
        _put(self.body_inertia, desc.body_inertia)
        _put(self.body_disc_start, desc.body_disc_start)
        pair, wall = contact_tables(desc)
        _put(self.pair_table, pair)
        _put(self.wall_table, wall)

    STATE_FIELDS = ("body_position", "body_angle", "body_velocity", "body_spin",
                    "wall_position", "wall_velocity")

    def state(self) -> dict:
        """Copies of the state (numpy): body poses and velocities, disc positions, walls."""
        out = {k: getattr(self, k).to_numpy() for k in self.STATE_FIELDS}
        out["disc_position"] = self.disc_position.to_numpy()
        out["wall_force"] = self.wall_force.to_numpy()
        return out

    def set_state(self, state: dict) -> None:
        """Set body/wall state from numpy arrays and refresh disc positions from body poses."""
        self.version += 1
        for k in self.STATE_FIELDS:
            if k in state:
                _put(getattr(self, k), state[k])
        self.refresh_discs()

    def set_disc_radius(self, radius: np.ndarray, offset=None) -> None:
        """Change disc radii (and offsets) in place, e.g. for radius expansion. The stepper must
        rebuild its neighbour list afterwards (Stepper.run does so by itself)."""
        self.version += 1
        _put(self.disc_radius, radius)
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
        return tuple(float(v) for v in self.wall_position.to_numpy())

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
