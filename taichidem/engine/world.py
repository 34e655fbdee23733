"""A world: the description of a scene placed in a slot of Taichi fields.

Owns: ``World`` (what a run does not change - discs, bodies, materials, wall stiffnesses - plus
the lease of the field slot that also holds the state), the copies between numpy and the slot
(static data up once; ``state()`` down and ``set_state()`` up, each one kernel launch), and the
lifetime of the lease (``destroy()``, or when the world is garbage-collected; a world used after
``destroy()`` raises ``RuntimeError``). Contact history, neighbour list, step count and time are
the stepper's ``State`` (``taichidem.engine.state``).
"""

import math
import weakref

import numpy as np
import taichi as ti

from taichidem.scene.description import WorldDescription
from taichidem.engine import fields
from taichidem.engine.runtime import ensure_init, runtime_generation


def series(k1, k2):
    """Two springs in series [N/m] (PFC linear model with ball/wall stiffnesses); 0 if either is 0."""
    return 0.0 if k1 <= 0 or k2 <= 0 else k1 * k2 / (k1 + k2)


def contact_tables(desc: WorldDescription):
    """Disc-disc and disc-wall contact properties from the materials and walls (docs/physics.md):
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


def kind_of(desc: WorldDescription) -> fields.Kind:
    return fields.Kind(effects=desc.effects(), multi_material=len(desc.materials) > 1)


class World:
    """The model of a scene (``desc``) and its fields. Sizes: ``disc_count`` discs,
    ``body_count`` bodies, 4 walls, ``material_count`` materials."""

    STATE_FIELDS = ("body_position", "body_angle", "body_velocity", "body_spin",
                    "wall_position", "wall_velocity")

    def __init__(self, desc: WorldDescription):
        ensure_init()
        desc.validate()
        self.desc = desc
        self.disc_count = n = desc.disc_count
        self.body_count = b = desc.body_count
        self.material_count = m = len(desc.materials)
        self.effects = desc.effects()
        self.kind = kind_of(desc)
        r_max = float(desc.disc_radius.max())
        _, _, nx, ny = grid_shape(desc, 2.0 * r_max, GRID_MARGIN)
        self.slot = fields.lease(self.kind, n, b, nx * ny, m)
        self._generation = runtime_generation()
        self._finalizer = weakref.finalize(self, fields.release, self.slot)
        self.version = 0  # bumped whenever state is set from outside (steppers then rebuild)
        self.stepper_token = None  # the Stepper driving this world (the last one made)
        self.pair_table, self.wall_table = contact_tables(desc)
        # current radii and offsets (set_disc_radius); a radius expansion starts them shrunk
        self.radius_np = np.array(desc.disc_radius, np.float64) * desc.start_scale
        self.offset_np = np.array(desc.disc_offset, np.float64) * desc.start_scale
        self._upload_static(desc)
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
        Any later use of this world, or of a stepper on it, raises RuntimeError."""
        self._finalizer()

    # ---- numpy <-> fields -------------------------------------------------
    def _upload_static(self, desc: WorldDescription) -> None:
        n, b, m = self.disc_count, self.body_count, self.material_count
        flo = np.concatenate([self.radius_np, np.ravel(self.offset_np), desc.body_mass,
                              desc.body_inertia, self.pair_table.ravel(), self.wall_table.ravel()])
        ints = np.concatenate([desc.disc_body, desc.disc_material, desc.body_disc_start]).astype(np.int32)
        _upload_static(self.slot, np.ascontiguousarray(flo, np.float64), ints, n, b, m)

    def _layout(self):
        b, n = self.body_count, self.disc_count
        sizes = dict(body_position=2 * b, body_angle=b, body_velocity=2 * b, body_spin=b,
                     wall_position=4, wall_velocity=4, wall_force=4, disc_position=2 * n,
                     disc_force=2 * n)
        shapes = dict(body_position=(b, 2), body_velocity=(b, 2), disc_position=(n, 2),
                      disc_force=(n, 2))
        return sizes, shapes

    def state(self) -> dict:
        """Copies of the state now (numpy, float64, one kernel launch): ``body_position`` (B, 2)
        [m], ``body_angle`` (B,) [rad], ``body_velocity`` (B, 2) [m/s], ``body_spin`` (B,)
        [rad/s], ``wall_position`` (4,) [m], ``wall_velocity`` (4,) [m/s], ``disc_position``
        (N, 2) [m], ``disc_force`` (N, 2) [N] (contact force sum of the last step). The wall
        forces are ``Stepper.wall_loads().force``."""
        out = self.download()
        del out["wall_force"]  # one place for wall loads: Stepper.wall_loads()
        return out

    def download(self) -> dict:
        """``state()`` plus ``wall_force`` (4,) [N], the raw field a checkpoint keeps."""
        slot = self.check_alive()
        sizes, shapes = self._layout()
        flat = np.empty(sum(sizes.values()), np.float64)
        _download_state(slot, flat)
        out, k = {}, 0
        for name, size in sizes.items():
            out[name] = flat[k:k + size].reshape(shapes.get(name, (size,)))
            k += size
        return out

    def set_state(self, state: dict) -> None:
        """Set body/wall state from numpy arrays (the ``STATE_FIELDS`` given; the others keep
        their values; ``state()`` output is accepted, its derived arrays ignored) and refresh
        disc positions from body poses."""
        slot = self.check_alive()
        sizes, _ = self._layout()
        # what state() returns may come back: its derived arrays are recomputed, not set
        unknown = sorted(set(state) - set(self.STATE_FIELDS) - {"disc_position", "disc_force", "wall_force"})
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
        walls = parts["wall_position"]
        if not (walls[0] < walls[1] and walls[2] < walls[3]):
            raise ValueError(f"set_state: wall_position {walls.tolist()} must have left < right "
                             "and bottom < top")
        self.version += 1
        _upload_state(slot, np.concatenate([parts[k] for k in self.STATE_FIELDS]),
                      self.body_count)
        _refresh_discs(slot)

    def set_disc_radius(self, radius: np.ndarray, offset=None) -> None:
        """Change disc radii [m] (and body-frame offsets [m]) in place, e.g. for radius
        expansion. A stepper rebuilds its neighbour list before its next step."""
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
        _upload_discs(slot, self.radius_np, np.ascontiguousarray(self.offset_np.ravel()))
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
        s.disc_offset[d] = ti.Vector([ti.cast(f[n + 2 * d], float), ti.cast(f[n + 2 * d + 1], float)])
        s.disc_body[d] = i[d]
        s.disc_material[d] = i[n + d]
    for k in range(b):
        s.body_mass[k] = ti.cast(f[3 * n + k], float)
        s.body_inertia[k] = ti.cast(f[3 * n + b + k], float)
    for k in range(b + 1):
        s.body_disc_start[k] = i[2 * n + k]
    for p, q in ti.ndrange(m, m):
        for c in ti.static(range(3)):
            s.pair_table[p, q][c] = ti.cast(f[3 * n + 2 * b + (p * m + q) * 3 + c], float)
    for p, q in ti.ndrange(m, 4):
        for c in ti.static(range(3)):
            s.wall_table[p, q][c] = ti.cast(f[3 * n + 2 * b + m * m * 3 + (p * 4 + q) * 3 + c], float)


@ti.kernel
def _upload_discs(s: ti.template(), radius: F64, offset: F64):
    for d in range(s.disc_count[None]):
        s.disc_radius[d] = ti.cast(radius[d], float)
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
    for w in range(4):
        f[6 * b + w] = ti.cast(s.wall_position[w], ti.f64)
        f[6 * b + 4 + w] = ti.cast(s.wall_velocity[w], ti.f64)
        f[6 * b + 8 + w] = ti.cast(s.wall_force[w], ti.f64)
    for d in range(n):
        for c in ti.static(range(2)):
            f[6 * b + 12 + 2 * d + c] = ti.cast(s.disc_position[d][c], ti.f64)
            f[6 * b + 12 + 2 * n + 2 * d + c] = ti.cast(s.disc_force[d][c], ti.f64)


@ti.kernel
def _upload_state(s: ti.template(), f: F64, b: ti.i32):
    for k in range(b):
        for c in ti.static(range(2)):
            s.body_position[k][c] = ti.cast(f[2 * k + c], float)
            s.body_velocity[k][c] = ti.cast(f[3 * b + 2 * k + c], float)
        s.body_angle[k] = ti.cast(f[2 * b + k], float)
        s.body_spin[k] = ti.cast(f[5 * b + k], float)
    for w in range(4):
        s.wall_position[w] = ti.cast(f[6 * b + w], float)
        s.wall_velocity[w] = ti.cast(f[6 * b + 4 + w], float)


@ti.kernel
def _refresh_discs(s: ti.template()):
    for d in range(s.disc_count[None]):
        b = s.disc_body[d]
        c, sn = ti.cos(s.body_angle[b]), ti.sin(s.body_angle[b])
        o = s.disc_offset[d]
        s.disc_position[d] = s.body_position[b] + ti.Vector([c * o[0] - sn * o[1], sn * o[0] + c * o[1]])
