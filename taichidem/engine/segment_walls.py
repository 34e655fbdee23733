"""Segment walls in the step: disc-segment contacts, the walls' sums, motion and servo, and the
search for the segments near each disc at a rebuild.

Owns: the ``ti.func`` parts of the step for segment walls (``segment_contacts``,
``segment_walls_move``) and of the rebuild (``find_near_segments``), and the kernels that load
segment walls into a slot and read their state and contacts back. Compiled only into a slot
whose effects have ``segments`` (a box-only scene has none of this code).

Contact (docs/physics.md, "Segment walls"): a disc touches segment [a, b] at its closest point p
(face or end), under the corner rule of ``taichidem.scene.segments``; normal n from p to the disc
centre (a centre exactly on the segment: the segment's normal, pointing against the disc's
motion relative to the wall), overlap r - |x - p|, and the box walls' law itself
(``contact.wall_contact``: kn in series, incremental shear spring along perp(n) with the Coulomb
cap, the same dashpots), the wall's velocity at the contact point
from its pivot velocity and spin. Each disc keeps up to ``SEGMENT_SLOTS`` near segments (found
at a rebuild: centre within r + skin of the segment) with a shear spring each; more than that
stops the run with a message (segments much shorter than a disc). The search is a loop over all
segments per disc at a rebuild (cost discs x segments per rebuild, not per step).

Sums and motion (one serial loop, fixed order): the force of the discs on each wall, its moment
about the pivot, the contact count and the normal stiffness along the servo direction; then each
wall moves: a servo wall at v = G (F_target - F) / (K dt + C) along its direction, G = 0.5
(C the contacts' dashpots along the direction, ``contact.servo_dashpot``: 0 undamped), capped
at its servo speed (at that speed towards the particles while it has no contact; the steps in
contact and those at the cap are counted for the saturation warning, ``checks.StepChecks``), the others at
their velocity and spin; end points are placed from the pivot and angle (p = pivot + R p0, so a
turning drum keeps its shape exactly).
"""
import taichi as ti

from .contact import cross2, servo_dashpot, servo_phase, servo_velocity, spin_velocity, wall_contact
from .exact import sincos
from .fields import SEGMENT_SLOTS

F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)
I32 = ti.types.ndarray(dtype=ti.i32, ndim=1)

SERVO_GAIN = 0.5  # G of the segment wall servo: half the step that would cancel the error


@ti.func
def _closest(s: ti.template(), sg, x):
    """Closest point of segment sg to x and whether the contact counts (corner rule)."""
    a, b = s.seg_a[sg], s.seg_b[sg]
    ab = b - a
    t = (x - a).dot(ab) / ab.dot(ab)
    counts = True
    if t <= 0.0 and s.seg_prev[sg] >= 0:
        counts = False
    if t >= 1.0:
        q = s.seg_next[sg]
        if q >= 0:
            aq = s.seg_a[q]
            if (x - aq).dot(s.seg_b[q] - aq) > 0.0:
                counts = False
    return a + ti.min(1.0, ti.max(0.0, t)) * ab, counts


@ti.func
def segment_contacts(s: ti.template()):
    """Add the segment contact forces to the discs near segments (one writer per disc) and keep
    each contact's force, point, normal and overlap for the sums and the reports."""
    dt = s.dt[None]
    zs = s.zeta_s[None]
    for c in range(s.segment_candidate_total[None]):
        i = s.seg_candidate[c]
        bi = i
        if ti.static(s.effects.clumps):
            bi = s.disc_body[i]
        mi, ri, xi = s.disc_material[i], s.disc_radius[i], s.disc_position[i]
        Xi, vi, wi, massi = s.body_position[bi], s.body_velocity[bi], s.body_spin[bi], s.body_mass[bi]
        f = ti.Vector([0.0, 0.0])
        tq = 0.0
        for k in range(s.seg_near_count[i]):
            sg = s.seg_near[i, k]
            p, counts = _closest(s, sg, xi)
            d = xi - p
            dist2 = d.dot(d)
            fk = ti.Vector([0.0, 0.0])
            overlap = 0.0
            reach = ri
            if ti.static(s.effects.viscous):  # a damped contact also acts in the step it begins in
                reach = 1.02 * ri
            if counts and dist2 < reach * reach:
                dist = ti.sqrt(dist2)
                w = s.seg_wall[sg]
                n = ti.Vector([0.0, 0.0])
                if dist > 0.0:
                    n = d / dist
                else:  # the centre on the segment: its normal, against the disc's motion relative to the wall
                    ab = s.seg_b[sg] - s.seg_a[sg]
                    n = ti.Vector([-ab[1], ab[0]]) / ti.sqrt(ab.dot(ab))
                    if (vi - s.sw_velocity[w]).dot(n) > 0.0:
                        n = -n
                overlap = ri - dist
                xc = xi - (ri - 0.5 * overlap) * n
                vwall = s.sw_velocity[w] + spin_velocity(s.sw_spin[w], xc - s.sw_pivot[w])
                spring_old = 0.0
                if ti.static(s.effects.segment_shear):
                    spring_old = s.seg_shear[i, k]
                acts, fn, fsh, tqw, spring = wall_contact(
                    overlap, n, ri, vwall, vi, xc - Xi, wi, massi, s.segment_table[mi, w], spring_old, dt, zs,
                    s.effects.viscous, s.effects.segment_shear, s.effects.rotation)
                if ti.static(s.effects.segment_shear):
                    if acts:
                        fk += fsh
                        tq += tqw
                    s.seg_shear[i, k] = spring
                if acts:
                    fk += fn * n
                    s.seg_point[i, k] = xc
                    s.seg_normal[i, k] = n
                else:
                    overlap = 0.0
            else:
                overlap = 0.0
                if ti.static(s.effects.segment_shear):
                    s.seg_shear[i, k] = 0.0
            s.seg_force[i, k] = fk
            s.seg_overlap[i, k] = overlap
            f += fk
        s.disc_force[i] = s.disc_force[i] + f
        if ti.static(s.effects.rotation):
            s.disc_torque[i] = s.disc_torque[i] + tq


@ti.func
def segment_walls_move(s: ti.template()):
    """Fixed-order sums per segment wall, then each wall's motion and its segments' end points;
    the largest end point shift since the last rebuild goes into wall_shift."""
    dt = s.dt[None]
    nw = s.segment_wall_count[None]
    ti.loop_config(serialize=True)
    for w in range(nw):
        s.sw_force[w] = ti.Vector([0.0, 0.0])
        s.sw_torque[w] = 0.0
        s.sw_stiffness[w] = 0.0
        s.sw_damping[w] = 0.0
        s.sw_contacts[w] = 0
    ti.loop_config(serialize=True)
    for c in range(s.segment_candidate_total[None]):
        i = s.seg_candidate[c]
        for k in range(s.seg_near_count[i]):
            if s.seg_force[i, k].dot(s.seg_force[i, k]) > 0.0:  # touching this step
                w = s.seg_wall[s.seg_near[i, k]]
                fw = -s.seg_force[i, k]
                s.sw_force[w] = s.sw_force[w] + fw
                s.sw_torque[w] = s.sw_torque[w] + cross2(s.seg_point[i, k] - s.sw_pivot[w], fw)
                nd = s.seg_normal[i, k].dot(s.sw_servo_dir[w])
                prop = s.segment_table[s.disc_material[i], w]
                s.sw_stiffness[w] = s.sw_stiffness[w] + prop[0] * nd * nd
                if ti.static(s.effects.viscous):
                    bi = i
                    if ti.static(s.effects.clumps):
                        bi = s.disc_body[i]
                    s.sw_damping[w] = s.sw_damping[w] + servo_dashpot(prop, s.body_mass[bi], dt) * nd * nd
                s.sw_contacts[w] = s.sw_contacts[w] + 1
    ti.loop_config(serialize=True)
    for w in range(nw):
        if s.sw_mode[w] == 1:
            d = s.sw_servo_dir[w]
            load = -s.sw_force[w].dot(d)  # the discs push back against the servo direction
            vmax = s.sw_servo_speed[w]
            v = vmax
            if s.sw_stiffness[w] > 0.0:  # the box walls' law (contact.servo_velocity), every step
                v = servo_velocity(SERVO_GAIN, s.sw_servo_force[w] - load, s.sw_stiffness[w], dt, s.sw_damping[w],
                                   vmax)
                phase = servo_phase(s.sw_servo_phase[w], s.sw_servo_force[w] - load, s.sw_servo_force[w])
                s.sw_servo_phase[w] = phase
                if phase == 2:   # holding its target, in contact: the saturation test's counts
                    s.sw_servo_steps[w] = s.sw_servo_steps[w] + 1
                    if ti.abs(v) >= vmax:
                        s.sw_capped_steps[w] = s.sw_capped_steps[w] + 1
            s.sw_velocity[w] = v * d
        s.sw_pivot[w] = s.sw_pivot[w] + s.sw_velocity[w] * dt
        s.sw_angle[w] = s.sw_angle[w] + s.sw_spin[w] * dt
    place_segments(s)


@ti.func
def place_segments(s: ti.template()):
    """End points from each wall's pivot and angle; wall_shift grows to the largest end point
    shift since the last rebuild."""
    shift = s.wall_shift[None]
    ti.loop_config(serialize=True)
    for sg in range(s.segment_count[None]):
        w = s.seg_wall[sg]
        th = s.sw_angle[w]
        sn, c = sincos(th)
        o = s.sw_pivot[w]
        a0, b0 = s.seg_a0[sg], s.seg_b0[sg]
        a = o + ti.Vector([c * a0[0] - sn * a0[1], sn * a0[0] + c * a0[1]])
        b = o + ti.Vector([c * b0[0] - sn * b0[1], sn * b0[0] + c * b0[1]])
        s.seg_a[sg] = a
        s.seg_b[sg] = b
        da, db = a - s.seg_a_build[sg], b - s.seg_b_build[sg]
        shift = ti.max(shift, ti.sqrt(ti.max(da.dot(da), db.dot(db))))
    s.wall_shift[None] = shift


@ti.func
def find_near_segments(s: ti.template()):
    """At a rebuild: for each disc the segments within r + skin of its centre (in segment
    order), each keeping the shear spring and the last step's contact it had with the same
    segment; the candidate discs in
    index order; the end points the shift test measures from. A disc near more than
    SEGMENT_SLOTS segments sets segment_overflow."""
    n = s.disc_count[None]
    skin = s.skin[None]
    ns = s.segment_count[None]
    ti.loop_config(serialize=True)
    for sg in range(ns):
        s.seg_a_build[sg] = s.seg_a[sg]
        s.seg_b_build[sg] = s.seg_b[sg]
    s.segment_candidate_total[None] = 0
    s.segment_overflow[None] = 0
    ti.loop_config(serialize=True)
    for i in range(n):
        xi = s.disc_position[i]
        reach = s.disc_radius[i] + skin
        old_count = s.seg_near_count[i]
        old_id = ti.Vector([-1] * SEGMENT_SLOTS, ti.i32)
        old_shear = ti.Vector([0.0] * SEGMENT_SLOTS)
        # the last step's contact of each slot, kept with its segment (reports and sums read
        # them until the next step writes them again)
        old_overlap = ti.Vector([0.0] * SEGMENT_SLOTS)
        old_vec = ti.Matrix([[0.0] * 6] * SEGMENT_SLOTS)  # force, point, normal
        for k in ti.static(range(SEGMENT_SLOTS)):
            if k < old_count:
                old_id[k] = s.seg_near[i, k]
                if ti.static(s.effects.segment_shear):
                    old_shear[k] = s.seg_shear[i, k]
                old_overlap[k] = s.seg_overlap[i, k]
                for c in ti.static(range(2)):
                    old_vec[k, c] = s.seg_force[i, k][c]
                    old_vec[k, 2 + c] = s.seg_point[i, k][c]
                    old_vec[k, 4 + c] = s.seg_normal[i, k][c]
        k = 0
        for sg in range(ns):
            a, b = s.seg_a[sg], s.seg_b[sg]
            ab = b - a
            t = ti.min(1.0, ti.max(0.0, (xi - a).dot(ab) / ab.dot(ab)))
            d = xi - (a + t * ab)
            if d.dot(d) < reach * reach:
                if k < SEGMENT_SLOTS:
                    s.seg_near[i, k] = sg
                    h, ov = 0.0, 0.0
                    v = ti.Vector([0.0] * 6)
                    for q in ti.static(range(SEGMENT_SLOTS)):
                        if old_id[q] == sg:
                            h, ov = old_shear[q], old_overlap[q]
                            for c in ti.static(range(6)):
                                v[c] = old_vec[q, c]
                    if ti.static(s.effects.segment_shear):
                        s.seg_shear[i, k] = h
                    s.seg_overlap[i, k] = ov
                    s.seg_force[i, k] = ti.Vector([v[0], v[1]])
                    s.seg_point[i, k] = ti.Vector([v[2], v[3]])
                    s.seg_normal[i, k] = ti.Vector([v[4], v[5]])
                else:
                    s.segment_overflow[None] = i + 1
                k += 1
        k = ti.min(k, SEGMENT_SLOTS)
        s.seg_near_count[i] = k
        if k > 0:
            s.seg_candidate[s.segment_candidate_total[None]] = i
            s.segment_candidate_total[None] = s.segment_candidate_total[None] + 1


# ---- kernels: load and read back ---------------------------------------------------------

@ti.kernel
def upload_segments(s: ti.template(), f: F64, ints: I32, ns: ti.i32, nw: ti.i32, m: ti.i32):
    """Segments (a0, b0 relative to the pivot; wall, prev, next), wall settings (pivot,
    velocity, spin, mode, servo force, direction, speed) and the material x wall table."""
    s.segment_count[None] = ns
    s.segment_wall_count[None] = nw
    for sg in range(ns):
        s.seg_a0[sg] = ti.Vector([ti.cast(f[4 * sg], float), ti.cast(f[4 * sg + 1], float)])
        s.seg_b0[sg] = ti.Vector([ti.cast(f[4 * sg + 2], float), ti.cast(f[4 * sg + 3], float)])
        s.seg_wall[sg] = ints[3 * sg]
        s.seg_prev[sg] = ints[3 * sg + 1]
        s.seg_next[sg] = ints[3 * sg + 2]
    for w in range(nw):
        o = 4 * ns + 9 * w
        s.sw_pivot[w] = ti.Vector([ti.cast(f[o], float), ti.cast(f[o + 1], float)])
        s.sw_velocity[w] = ti.Vector([ti.cast(f[o + 2], float), ti.cast(f[o + 3], float)])
        s.sw_spin[w] = ti.cast(f[o + 4], float)
        s.sw_servo_force[w] = ti.cast(f[o + 5], float)
        s.sw_servo_dir[w] = ti.Vector([ti.cast(f[o + 6], float), ti.cast(f[o + 7], float)])
        s.sw_servo_speed[w] = ti.cast(f[o + 8], float)
        s.sw_mode[w] = ints[3 * ns + w]
        s.sw_angle[w] = 0.0
        s.sw_servo_phase[w] = 0
    for p, w in ti.ndrange(m, nw):
        for c in ti.static(range(4)):
            s.segment_table[p, w][c] = ti.cast(f[4 * ns + 9 * nw + (p * nw + w) * 4 + c], float)


@ti.kernel
def set_servo(s: ti.template(), f: F64, modes: I32, nw: ti.i32):
    """Each wall's servo force [N per m], direction (unit), speed cap [m/s] (4 values per wall)
    and mode (1: force servo, 0: the wall keeps its velocity)."""
    for w in range(nw):
        s.sw_servo_force[w] = ti.cast(f[4 * w], float)
        s.sw_servo_dir[w] = ti.Vector([ti.cast(f[4 * w + 1], float), ti.cast(f[4 * w + 2], float)])
        s.sw_servo_speed[w] = ti.cast(f[4 * w + 3], float)
        s.sw_mode[w] = modes[w]
        s.sw_servo_phase[w] = 0


@ti.kernel
def set_motion(s: ti.template(), f: F64, nw: ti.i32):
    """Pivot [m], angle [rad], velocity [m/s], spin [rad/s] of each wall (6 values per wall),
    then the end points placed from them."""
    for w in range(nw):
        s.sw_pivot[w] = ti.Vector([ti.cast(f[6 * w], float), ti.cast(f[6 * w + 1], float)])
        s.sw_angle[w] = ti.cast(f[6 * w + 2], float)
        s.sw_velocity[w] = ti.Vector([ti.cast(f[6 * w + 3], float), ti.cast(f[6 * w + 4], float)])
        s.sw_spin[w] = ti.cast(f[6 * w + 5], float)
    place_segments(s)


@ti.kernel
def read_walls(s: ti.template(), f: F64):
    """Per wall 11 values: pivot (2), angle, velocity (2), spin, force (2), torque, stiffness,
    contacts."""
    for w in range(s.segment_wall_count[None]):
        vals = ti.Vector([s.sw_pivot[w][0], s.sw_pivot[w][1], s.sw_angle[w], s.sw_velocity[w][0],
                          s.sw_velocity[w][1], s.sw_spin[w], s.sw_force[w][0], s.sw_force[w][1],
                          s.sw_torque[w], s.sw_stiffness[w], ti.cast(s.sw_contacts[w], float)])
        for c in ti.static(range(11)):
            f[11 * w + c] = ti.cast(vals[c], ti.f64)


@ti.kernel
def take_servo_counts(s: ti.template(), out: I32):
    """Per wall the steps its servo ran in contact and those at its speed cap since the last
    call (2 ints per wall), then both set back to 0."""
    for w in range(s.segment_wall_count[None]):
        out[2 * w] = s.sw_servo_steps[w]
        out[2 * w + 1] = s.sw_capped_steps[w]
        s.sw_servo_steps[w] = 0
        s.sw_capped_steps[w] = 0


@ti.kernel
def read_segments(s: ti.template(), f: F64):
    """End points now (4 values per segment)."""
    for sg in range(s.segment_count[None]):
        for c in ti.static(range(2)):
            f[4 * sg + c] = ti.cast(s.seg_a[sg][c], ti.f64)
            f[4 * sg + 2 + c] = ti.cast(s.seg_b[sg][c], ti.f64)


@ti.kernel
def read_contacts(s: ti.template(), ints: I32, f: F64) -> ti.i32:
    """The touching disc-segment contacts of the last step, in candidate order: disc, segment
    (2 ints); overlap, normal (2), point (2), force on the disc (2), shear spring (8 floats)."""
    k_out = 0
    ti.loop_config(serialize=True)
    for c in range(s.segment_candidate_total[None]):
        i = s.seg_candidate[c]
        for k in range(s.seg_near_count[i]):
            if s.seg_force[i, k].dot(s.seg_force[i, k]) > 0.0:  # touching this step
                ints[2 * k_out] = i
                ints[2 * k_out + 1] = s.seg_near[i, k]
                sh = 0.0
                if ti.static(s.effects.segment_shear):
                    sh = s.seg_shear[i, k]
                vals = ti.Vector([s.seg_overlap[i, k], s.seg_normal[i, k][0], s.seg_normal[i, k][1],
                                  s.seg_point[i, k][0], s.seg_point[i, k][1], s.seg_force[i, k][0],
                                  s.seg_force[i, k][1], sh])
                for q in ti.static(range(8)):
                    f[8 * k_out + q] = ti.cast(vals[q], ti.f64)
                k_out += 1
    return k_out


@ti.kernel
def read_history(s: ti.template(), ints: I32, f: F64) -> ti.i32:
    """For a checkpoint: per disc its near count and segment ids (1 + K ints) and shear springs
    (K floats); the segment build end points (4 per segment) after them in ``f``; returns the
    candidate count."""
    n = s.disc_count[None]
    K = ti.static(SEGMENT_SLOTS)
    for i in range(n):
        ints[(K + 1) * i] = s.seg_near_count[i]
        for k in ti.static(range(K)):
            ints[(K + 1) * i + 1 + k] = s.seg_near[i, k]
            h = 0.0
            if ti.static(s.effects.segment_shear):
                h = s.seg_shear[i, k]
            f[K * i + k] = ti.cast(h, ti.f64)
    for sg in range(s.segment_count[None]):
        for c in ti.static(range(2)):
            f[K * n + 4 * sg + c] = ti.cast(s.seg_a_build[sg][c], ti.f64)
            f[K * n + 4 * sg + 2 + c] = ti.cast(s.seg_b_build[sg][c], ti.f64)
    return s.segment_candidate_total[None]


@ti.kernel
def write_history(s: ti.template(), ints: I32, f: F64):
    """The inverse of ``read_history``; the candidate list is rebuilt from the near counts in
    disc order (as the rebuild writes it)."""
    n = s.disc_count[None]
    K = ti.static(SEGMENT_SLOTS)
    for i in range(n):
        s.seg_near_count[i] = ints[(K + 1) * i]
        for k in ti.static(range(K)):
            s.seg_near[i, k] = ints[(K + 1) * i + 1 + k]
            if ti.static(s.effects.segment_shear):
                s.seg_shear[i, k] = ti.cast(f[K * i + k], float)
    for sg in range(s.segment_count[None]):
        s.seg_a_build[sg] = ti.Vector([ti.cast(f[K * n + 4 * sg], float), ti.cast(f[K * n + 4 * sg + 1], float)])
        s.seg_b_build[sg] = ti.Vector([ti.cast(f[K * n + 4 * sg + 2], float), ti.cast(f[K * n + 4 * sg + 3], float)])
    s.segment_candidate_total[None] = 0
    ti.loop_config(serialize=True)
    for i in range(n):
        if s.seg_near_count[i] > 0:
            s.seg_candidate[s.segment_candidate_total[None]] = i
            s.segment_candidate_total[None] = s.segment_candidate_total[None] + 1
