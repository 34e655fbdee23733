"""A run's settings in its slot: the launch mode, and the small kernels that write the grid,
skin, gravity, damping, parts and wall control into the slot and clear its contact history.

Owns: ``MODES`` and ``choose_mode`` (the launch mode of the step, ``Simulation(mode=...)``:
"serial", many steps per launch on one thread, so a step pays no launch overhead (a launch costs
~100-300 us of Python and thread-pool work, more than a whole step of a 2,500-disc sample) and
the loops run serially, which on this CPU backend is faster per thread than a parallel loop;
"parts", one launch per step with the world split into ``parts`` contiguous pieces, one thread
each; "parallel", one launch per step, each loop over all threads (the GPU mode). ``python -m
taichidem.bench --mode all`` times them: on the 2-core CPU of docs/performance.md the serial
step was the fastest at 1k, 25k and 100k discs, so "serial" is the CPU default and "parts" an
option to measure on machines with more cores), ``set_params``, ``set_parts``, ``set_control``
and ``clear_history``.
"""
import taichi as ti

from taichidem.engine.runtime import runtime_info

MODES = ("serial", "parts", "parallel")


def choose_mode(mode) -> str:
    if mode is not None:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} is not one of {', '.join(MODES)}")
        return mode
    info = runtime_info() or {}
    if info.get("backend", "x64") not in ("x64", "arm64"):
        return "parallel"
    return "serial"  # on this CPU backend the serial step beat both threaded modes at every size


F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)
I32 = ti.types.ndarray(dtype=ti.i32, ndim=1)


def set_params(slot, sim) -> None:
    desc = sim.world.desc
    # a damped contact acts from 2 % of the radius sum apart (step.pair_force): the list must
    # hold every pair that close, so discs and walls may move less before a rebuild
    gate = 0.04 * sim._r_max if sim.effects.viscous else 0.0
    if sim.skin <= 2 * gate:
        raise ValueError(f"skin={sim.skin:.4g} m must exceed {2 * gate:.4g} m (0.08 x the largest "
                         "radius) in a scene with damped contacts")
    half = 0.5 * (sim.skin - gate)
    _params(slot, sim.grid_origin[0], sim.grid_origin[1], sim.grid_nx, sim.grid_ny,
            sim.cell_size, sim.skin, float(half ** 2), half,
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
def set_parts(s: ti.template(), parts: ti.i32, disc_cut: I32, body_cut: I32, part_of: I32):
    s.part_count[None] = parts
    for p in range(parts + 1):
        s.part_disc_start[p] = disc_cut[p]
        s.part_body_start[p] = body_cut[p]
    for d in range(s.disc_count[None]):
        s.disc_part[d] = part_of[d]


@ti.kernel
def clear_history(s: ti.template()):
    """Both list buffers empty, no discs near a wall (nor their springs), zero wall sums."""
    n = s.disc_count[None]
    for c in range(2 * (n + 1)):
        s.neighbor_start[c // (n + 1), c % (n + 1)] = 0
    s.wall_candidate_total[None] = 0
    s.wall_shift[None] = 0.0
    for w in range(s.wall_count[None]):
        s.wall_force[w] = ti.Vector([0.0, 0.0])
        s.wall_torque[w] = 0.0
        s.wall_stiffness[w] = 0.0
        s.wall_damping[w] = 0.0
        s.wall_contacts[w] = 0
