"""The DEM step as Taichi functions: wall control -> disc contacts -> wall contacts -> bodies ->
wall sums and motion.

Owns: one step built from one ``ti.func`` per job, and the three kernels that launch it, each
compiled once per slot (``taichidem.engine.fields``):
- ``run_serial``: many steps in one launch on one thread, stopping when the skin is used up (the
  CPU mode for small and mid-sized worlds: no launch overhead, serial loops);
- ``run_parts``: one step per launch, the discs split into contiguous parts (at body boundaries),
  each part's contacts and bodies on one thread (the CPU mode for large worlds);
- ``run_parallel``: one step per launch, every loop over all threads (the GPU mode).

The contact laws (``contact``), the walls (``walls``: the box walls and the segment walls are one
system, with one contact kernel, one servo and one set of sums) and the broad phase
(``neighbors``) are modules of their own.

Contacts: serial and parts steps use a half list - a pair within a part is computed once and
added to both discs in row order, a pair across parts is listed on both sides and each side adds
only to its own disc; the parallel step's full list has each disc sum its own rows. No float
atomics anywhere: the sums are the same whatever the thread count (for a given number of parts).
Row k of disc i keeps the shear spring force [N] along the tangent t = perp(n),
n = (x_j - x_i)/|x_j - x_i|, of the force on i; in 2D a scalar along the rotating tangent is the
PFC shear force rotated with the contact normal. Walls: only the discs listed near a wall at the
last rebuild are tested (``walls.wall_contacts``). Bodies: gather over a body's contiguous discs,
PFC local damping, leapfrog, disc poses from the body pose. Wall sums: one serial loop in
candidate order (fixed summation order). Wall control (``walls.control_walls``) sets the servo
and platen walls' velocities at the start of a step from the sums of the step before, or after
the sums of the step itself (per wall: ``walls``, "Control").

Field updates are written ``x[i] = x[i] + v``, never ``x[i] += v``: Taichi compiles ``+=`` on a
field as an atomic (a compare-and-swap loop for floats) unless it can prove the index private to
the thread, and in the parallel and parts kernels it cannot; each update here is race-free by
construction (one writer per disc, body and wall), so a plain load and store is exact.

Kinematic bodies keep their velocity and spin; external loads are added to a body's force and
torque before it is integrated.

Checks: each thread's body loop sums the bodies' poses and keeps their largest speed (one add
and one max per body, no branch); when the sum is not finite (tested from its bits, so fast
math cannot remove the test) or the speed is past the tunnelling limit, a second loop finds the
lowest such body (``bad_body`` / ``fast_body``; the parallel loop tests each body itself), and
the kernels return it as a flag, so the simulation stops the run at that step (or warns once)
without reading any field.

Effects (``taichidem.scene.Effects``) are compile-time switches: a branch that is off is not in
the compiled kernel. The step of a frictionless, gravity-free disc world contains no shear,
damping, rotation or clump code.
"""

import taichi as ti

from . import cell
from .contact import (
    cross2,
    damped_normal,
    dashpot,
    material_of,
    rolling_constants,
    rolling_moment,
    shear_force,
    spin_velocity,
    with_sign_of,
)
from .exact import finite, sincos
from .fields import NO_BODY
from .motion import apply_motion
from .walls import control_walls, wall_contacts, walls_move

F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)

#: the step's own checks (``body_move``); only ``python -m taichidem.bench --no-step-checks``
#: turns them off, before any step compiles, to measure what they cost
CHECKS = True



@ti.func
def disc_state(s: ti.template(), i):
    """Disc i and its body: body, material, radius, position, body centre, velocity, spin, mass.
    Without clumps body b is disc b: no indirection."""
    bi = i
    if ti.static(s.effects.clumps):
        bi = s.disc_body[i]
    return (bi, material_of(s, i), s.disc_radius[i], s.disc_position[i], s.body_position[bi],
            s.body_velocity[bi], s.body_spin[bi], s.body_mass[bi])



@ti.func
def pair_force(s: ti.template(), nbr: ti.template(), shear: ti.template(), cur, k, i, bi, mi, ri, xi, Xi, vi,
               wi, massi, dt, zs, prop0):
    """The contact of row k (disc i with disc j = nbr[cur, k]): returns (touching, j, force on i
    [N], torque on i about its centre [N m], torque on j about its centre [N m], and in a
    periodic cell the branch from body i's centre to body j's image's [m]); updates the
    row's shear spring and, with rolling resistance, its rolling spring (``shear[2 + cur, k]``;
    both 0 once the pair is apart). With viscous damping a contact also acts in
    the step it begins or ends in (``contact.damped_normal``): pairs up to 2 % of the radius
    sum apart are looked at."""
    j = nbr[cur, k]
    shift = ti.Vector([0.0, 0.0])   # what j's image subtracts from its position (periodic cell)
    vimg = 0.0                      # and from its x velocity
    if ti.static(s.effects.periodic):
        j, kx, ky = cell.decode(j)
        shift = cell.shift_of(s, kx, ky)
        vimg = ky * s.cell_rate[None] * s.cell_len[None][1]
    d = s.disc_position[j] - shift - xi
    rsum = ri + s.disc_radius[j]
    dist2 = d.dot(d)
    f = ti.Vector([0.0, 0.0])
    tq_i, tq_j = 0.0, 0.0
    reach = rsum
    if ti.static(s.effects.viscous):
        reach = 1.02 * rsum
    touching = False
    if dist2 < reach * reach:
        dist = ti.sqrt(dist2)
        n = d / dist
        overlap = rsum - dist
        prop = prop0
        if ti.static(s.multi_material):
            prop = s.pair_table[mi, s.disc_material[j]]
        fn_spring = prop[0] * overlap
        fn = fn_spring
        acts = True  # without damping the distance test above is the contact
        if ti.static(s.effects.viscous or s.effects.friction or s.effects.rolling):
            bj = j
            if ti.static(s.effects.clumps):
                bj = s.disc_body[j]
            a = ri - 0.5 * overlap
            vrel = s.body_velocity[bj] - vi
            if ti.static(s.effects.periodic):
                vrel[0] -= vimg
            if ti.static(s.effects.rotation):
                if ti.static(s.effects.clumps):
                    xc = xi + a * n
                    vrel += spin_velocity(s.body_spin[bj], xc - (s.body_position[bj] - shift)) \
                        - spin_velocity(wi, xc - Xi)
                else:
                    # (wj (a - dist) - wi a) x n: omega x r for both centres' arms along n at once
                    vrel += spin_velocity(s.body_spin[bj] * (a - dist) - wi * a, n)
            meff = 0.0
            if ti.static(s.effects.viscous):
                mj = s.body_mass[bj]
                meff = massi * mj / (massi + mj)
                if ti.static(s.effects.kinematic):  # a body moved as prescribed has no give
                    if s.body_kinematic[bj] != 0:
                        meff = massi
                    elif s.body_kinematic[bi] != 0:
                        meff = mj
                acts, fn, fn_spring = damped_normal(overlap, -vrel.dot(n), prop[0],
                                                    dashpot(prop[3], meff, prop[0]), meff, dt)
            if ti.static(s.effects.friction):
                spring = 0.0
                if acts:
                    t = ti.Vector([-n[1], n[0]])
                    vt = vrel.dot(t)
                    cs = 0.0
                    if ti.static(s.effects.viscous):
                        cs = dashpot(zs, meff, prop[1])
                    spring, ftot = shear_force(shear[cur, k], vt, dt, prop[1], prop[2], fn_spring, cs,
                                               s.effects.viscous)
                    f = ftot * t
                    tq_i = a * ftot
                    tq_j = (dist - a) * ftot  # the force on j is -ftot t, at (a - dist) n from its centre
                shear[cur, k] = spring
            if ti.static(s.effects.rolling):
                mspring = 0.0
                if acts:
                    rp = s.roll_table[0, 0]
                    if ti.static(s.multi_material):
                        rp = s.roll_table[mi, s.disc_material[j]]
                    rj = s.disc_radius[j]
                    reff = ri * rj / rsum
                    ii = s.body_inertia[bi] + massi * ri * ri
                    ij = s.body_inertia[bj] + s.body_mass[bj] * rj * rj
                    kr, cr = rolling_constants(rp, prop[1], reff, ii * ij / (ii + ij))
                    mspring, moment = rolling_moment(shear[2 + cur, k], wi - s.body_spin[bj], dt, kr,
                                                     rp[0] * reff * ti.max(fn_spring, 0.0), cr)
                    tq_i += moment
                    tq_j -= moment
                shear[2 + cur, k] = mspring
        if acts:
            f -= fn * n
        touching = acts
    else:
        if ti.static(s.effects.friction):
            shear[cur, k] = 0.0
        if ti.static(s.effects.rolling):
            shear[2 + cur, k] = 0.0
    branch = d
    if ti.static(s.effects.periodic and s.effects.clumps):
        branch = s.body_position[s.disc_body[j]] - shift - Xi
    return touching, j, f, tq_i, tq_j, branch


@ti.func
def stress_term(s: ti.template(), f, branch, fn_kn):
    """What one contact adds to its part's stress sums (``cell``): f_j (x) l with f_j = -f the
    force on j, and kn (l_y n_y)^2 from ``fn_kn`` = kn and the normal from the force's line."""
    fj = -f
    l2 = branch.dot(branch)
    ny2 = 0.0
    if l2 > 0.0:
        ny2 = branch[1] * branch[1] / l2
    return ti.Vector([fj[0] * branch[0], fj[0] * branch[1], fj[1] * branch[0], fj[1] * branch[1],
                      fn_kn * branch[1] * branch[1] * ny2])


@ti.func
def contact_constants(s: ti.template()):
    """What every contact of a step reads, loaded once: dt [s], the shear damping ratio zeta_s,
    and the (kn, ks, mu, zeta_n) of material pair 0 (the only pair of a single-material world)."""
    return s.dt[None], s.zeta_s[None], s.pair_table[0, 0]


@ti.func
def disc_contacts(s: ti.template(), half: ti.template(), nbr: ti.template(), shear: ti.template(), cur,
                  lo, hi):
    """Force and torque on discs lo..hi-1 from their neighbour rows (disc_force, disc_torque);
    returns their contacts' stress sums in a periodic cell (``stress_term``; a pair listed on
    both sides adds half from each), else 0.

    half (serial and parts steps, one thread per range): a pair within lo..hi-1 is computed
    once and added to both discs in row order; a pair with a disc outside is listed on both
    sides, and each side adds only to its own disc. Full list (parallel step, the loop over
    discs parallel): each disc sums its own rows, so no disc is written by two threads."""
    dt, zs, prop0 = contact_constants(s)
    sums = ti.Vector([0.0, 0.0, 0.0, 0.0, 0.0])
    if ti.static(half):
        for i in range(lo, hi):
            s.disc_force[i] = ti.Vector([0.0, 0.0])
            if ti.static(s.effects.rotation):
                s.disc_torque[i] = 0.0
    for i in range(lo, hi):
        bi, mi, ri, xi, Xi, vi, wi, massi = disc_state(s, i)
        f = ti.Vector([0.0, 0.0])
        tq = 0.0
        if ti.static(half):
            f = s.disc_force[i]
            if ti.static(s.effects.rotation):
                tq = s.disc_torque[i]
        for k in range(s.neighbor_start[cur, i], s.neighbor_start[cur, i + 1]):
            touching, j, fk, tk_i, tk_j, branch = pair_force(s, nbr, shear, cur, k, i, bi, mi, ri, xi, Xi, vi,
                                                             wi, massi, dt, zs, prop0)
            if touching:
                f += fk
                tq += tk_i
                inside = True
                if ti.static(half):
                    inside = lo <= j and j < hi
                    if inside:
                        s.disc_force[j] = s.disc_force[j] - fk
                        if ti.static(s.effects.rotation):
                            s.disc_torque[j] = s.disc_torque[j] + tk_j
                if ti.static(s.effects.periodic):
                    term = stress_term(s, fk, branch, prop0[0])
                    if inside:
                        sums += term
                    else:
                        sums += 0.5 * term
        s.disc_force[i] = f
        if ti.static(s.effects.rotation):
            s.disc_torque[i] = tq
    return sums


@ti.func
def body_move(s: ti.template(), b, dt, damping, g, f):
    """Gather body b's disc forces, damp, integrate (leapfrog), move its discs; returns the
    largest squared displacement of its discs since the last rebuild, ``pose_sum`` and the
    squared speed (for the step's own checks), and in a periodic cell (``f``: ``cell.flow``,
    read once per part) its kinetic stress terms."""
    m = s.body_mass[b]
    X = s.body_position[b]
    d0, d1 = b, b + 1
    if ti.static(s.effects.clumps):
        d0, d1 = s.body_disc_start[b], s.body_disc_start[b + 1]
    # the sums start from the first disc, not from zero: 0 + x is not folded with fast math off
    F = s.disc_force[d0]
    if ti.static(s.effects.gravity):
        F = m * g + F
    T = 0.0
    if ti.static(s.effects.rotation):
        T = s.disc_torque[d0]
        if ti.static(s.effects.clumps):
            T += cross2(s.disc_position[d0] - X, s.disc_force[d0])
    if ti.static(s.effects.clumps):
        for d in range(d0 + 1, d1):
            fd = s.disc_force[d]
            F += fd
            if ti.static(s.effects.rotation):
                T += s.disc_torque[d]
                T += cross2(s.disc_position[d] - X, fd)
    if ti.static(s.effects.external):
        F += s.body_external_force[b]
        T += s.body_external_torque[b]
    free = 1
    if ti.static(s.effects.kinematic):  # a kinematic body keeps the velocity and spin it was given
        free = 1 - s.body_kinematic[b]
    v = s.body_velocity[b]
    if ti.static(s.effects.local_damping):
        vd = v   # in a sheared cell the damping opposes the velocity less the mean flow
        if ti.static(s.effects.periodic):
            vd[0] -= f[2] * (X[1] - f[0])
        for c in ti.static(range(2)):
            F[c] -= with_sign_of(damping * ti.abs(F[c]), vd[c])
    if free:
        v += F / m * dt
    X += v * dt
    kin = ti.Vector([0.0, 0.0, 0.0])
    if ti.static(s.effects.periodic):
        X[1] = f[0] + f[1] * (X[1] - f[0])   # the servo's stretch (1 at constant volume)
        u = v[0] - f[2] * (X[1] - f[0])
        kin = m * ti.Vector([u * u, u * v[1], v[1] * v[1]])
    s.body_velocity[b] = v
    s.body_position[b] = X
    if ti.static(s.effects.rotation):
        om = s.body_spin[b]
        if ti.static(s.effects.local_damping):
            T -= with_sign_of(damping * ti.abs(T), om)
        if free:
            om += T / s.body_inertia[b] * dt
        s.body_spin[b] = om
        s.body_angle[b] = s.body_angle[b] + om * dt
    disp2 = 0.0   # in a periodic cell less the affine flow's displacement (``cell``)
    if ti.static(s.effects.clumps):
        th = s.body_angle[b]
        sth, cth = sincos(th)
        for d in range(d0, d1):
            o = s.disc_offset[d]
            xd = X + ti.Vector([cth * o[0] - sth * o[1], sth * o[0] + cth * o[1]])
            s.disc_position[d] = xd
            dd = xd - s.disc_build_position[d]
            if ti.static(s.effects.periodic):
                dd -= cell.affine_offset(f, s.disc_build_position[d][1])
            disp2 = ti.max(disp2, dd.dot(dd))
    else:
        s.disc_position[b] = X
        dd = X - s.disc_build_position[b]
        if ti.static(s.effects.periodic):
            dd -= cell.affine_offset(f, s.disc_build_position[b][1])
        disp2 = dd.dot(dd)
    return disp2, pose_sum(s, b), v.dot(v), kin


@ti.func
def pose_sum(s: ti.template(), b):
    """x + y (+ angle) of body b: finite exactly when its pose is (a NaN or infinite velocity
    or spin is one in the pose the step it appears; a sum keeps any NaN or inf)."""
    X = s.body_position[b]
    total = X[0] + X[1]
    if ti.static(s.effects.rotation):
        total += s.body_angle[b]
    return total


@ti.func
def flag_bodies(s: ti.template(), lo, hi):
    """The step's own checks found something among bodies lo..hi-1 (rare): keep the lowest
    body with a non-finite pose in ``bad_body``, the lowest past the tunnelling speed in
    ``fast_body``."""
    for b in range(lo, hi):
        if not finite(pose_sum(s, b)):
            ti.atomic_min(s.bad_body[None], b)
        v = s.body_velocity[b]
        if v.dot(v) > s.speed_limit2[None]:
            ti.atomic_min(s.fast_body[None], b)


@ti.func
def bodies_part(s: ti.template(), lo, hi, p):
    """Bodies lo..hi-1 on one thread (part p); returns their largest squared disc displacement
    (in a periodic cell their kinetic stress sums go to ``part_kinetic[p]``)."""
    dt = s.dt[None]
    damping = s.local_damping[None]
    g = s.gravity[None]
    f = cell.flow(s, dt)
    far2 = 0.0
    poses = 0.0   # the sum of every pose: finite exactly when each is
    fast2 = 0.0   # the largest squared speed
    kin = ti.Vector([0.0, 0.0, 0.0])
    for b in range(lo, hi):
        disp2, pose, v2, kb = body_move(s, b, dt, damping, g, f)
        if ti.static(s.effects.periodic):
            kin += kb
        far2 = ti.max(far2, disp2)
        if ti.static(CHECKS):  # no branch in the loop: one add and one max per body
            poses += pose
            fast2 = ti.max(fast2, v2)
    if ti.static(CHECKS):
        if not finite(poses) or fast2 > s.speed_limit2[None]:
            flag_bodies(s, lo, hi)
    if ti.static(s.effects.periodic):
        s.part_kinetic[p] = kin
    return far2


@ti.func
def bodies_parallel(s: ti.template()):
    """Every body in a parallel loop; the largest squared displacement into max_disp2."""
    dt = s.dt[None]
    damping = s.local_damping[None]
    g = s.gravity[None]
    f = cell.flow(s, dt)
    s.max_disp2[None] = 0.0
    for b in range(s.body_count[None]):
        disp2, pose, v2, _ = body_move(s, b, dt, damping, g, f)
        if ti.static(CHECKS):
            if not finite(pose):
                ti.atomic_min(s.bad_body[None], b)
            if v2 > s.speed_limit2[None]:
                ti.atomic_min(s.fast_body[None], b)
        # read first: the shared maximum rarely grows, and a read does not contend
        if disp2 > s.max_disp2[None]:
            ti.atomic_max(s.max_disp2[None], disp2)


@ti.func
def flags(s: ti.template()):
    """Bits: 1, the list must be rebuilt (the skin is used up); 2, a body's pose is not finite
    (``bad_body``: the run must stop); 4, a body is faster than the tunnelling limit
    (``fast_body``)."""
    need = ti.cast(s.max_disp2[None] > s.half_skin2[None] or s.wall_shift[None] > s.half_skin[None], ti.i32)
    if ti.static(s.effects.periodic):   # the affine flow's bound (``cell``)
        if 2.0 * ti.sqrt(s.max_disp2[None]) + s.cell_drift[None] > 2.0 * s.half_skin[None]:
            need |= 1
    if s.bad_body[None] != NO_BODY:
        need |= 2
    if s.fast_body[None] != NO_BODY:
        need |= 4
    return need


@ti.kernel
def run_serial(s: ti.template(), nbr: ti.template(), shear: ti.template(), ws: ti.template(), cur: ti.i32,
               count: ti.i32,
               step0: ti.i64, t0: ti.f64, out: F64) -> ti.i32:
    """Up to ``count`` steps in one launch on one thread, stopping after a step that used up the
    skin or made a pose non-finite. Returns 8 x steps done + ``flags(s)``."""
    done = 0
    need = 0
    dt = ti.cast(s.dt[None], ti.f64)
    n, nb = s.disc_count[None], s.body_count[None]
    while done < count and need & 3 == 0:
        control_walls(s, step0 + done, t0 + done * dt, 1)
        if ti.static(s.effects.motion):
            apply_motion(s, step0 + done)
        sums = disc_contacts(s, True, nbr, shear, cur, 0, n)
        if ti.static(s.effects.periodic):
            s.part_stress[0] = sums
        wall_contacts(s, ws)
        s.max_disp2[None] = bodies_part(s, 0, nb, 0)
        if ti.static(s.effects.periodic):
            cell.cell_move(s, s.dt[None])
        walls_move(s, ws, out, step0 + done, t0 + done * dt)
        need = flags(s)
        done += 1
    return 8 * done + need


@ti.kernel
def run_parts(s: ti.template(), nbr: ti.template(), shear: ti.template(), ws: ti.template(), cur: ti.i32,
              step0: ti.i64, t0: ti.f64, out: F64) -> ti.i32:
    """One step, each part on its own thread (contacts, then bodies). Returns ``flags(s)``."""
    control_walls(s, step0, t0, 1)
    if ti.static(s.effects.motion):
        apply_motion(s, step0)
    ti.loop_config(block_dim=1)
    for p in range(s.part_count[None]):
        sums = disc_contacts(s, True, nbr, shear, cur, s.part_disc_start[p], s.part_disc_start[p + 1])
        if ti.static(s.effects.periodic):
            s.part_stress[p] = sums
    wall_contacts(s, ws)
    ti.loop_config(block_dim=1)
    for p in range(s.part_count[None]):
        s.part_disp2[p] = bodies_part(s, s.part_body_start[p], s.part_body_start[p + 1], p)
    s.max_disp2[None] = 0.0
    ti.loop_config(serialize=True)
    for p in range(s.part_count[None]):
        s.max_disp2[None] = ti.max(s.max_disp2[None], s.part_disp2[p])
    if ti.static(s.effects.periodic):
        cell.cell_move(s, s.dt[None])
    walls_move(s, ws, out, step0, t0)
    return flags(s)


@ti.kernel
def run_parallel(s: ti.template(), nbr: ti.template(), shear: ti.template(), ws: ti.template(), cur: ti.i32,
                 step0: ti.i64, t0: ti.f64, out: F64) -> ti.i32:
    """One step, its loops over all threads (full list). Returns ``flags(s)``."""
    control_walls(s, step0, t0, 1)
    if ti.static(s.effects.motion):
        apply_motion(s, step0)
    disc_contacts(s, False, nbr, shear, cur, 0, s.disc_count[None])
    wall_contacts(s, ws)
    bodies_parallel(s)
    walls_move(s, ws, out, step0, t0)
    return flags(s)
