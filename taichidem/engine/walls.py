"""The one wall system of the step: every wall - the four box walls and the scene's segment
walls - is a rigid polyline of segments with one contact law, one servo law and one set of sums.

Owns: the ``ti.func`` parts of the step for walls (``control_walls`` at the start of a step,
``wall_contacts`` after the disc contacts, ``walls_move`` after the bodies) and of the rebuild
(``find_near_segments``), and the kernels that load walls into a slot and read their state,
sums and contacts back.

Over 500 lines because the whole wall system reads here, step parts and their load and
read-back kernels beside each other (the fields they share are ``fields.Slot._wall_fields`` and
the discs' wall slots ``fields.WallSlots``, a kernel argument ``ws``).

Walls (``World`` builds them): walls 0..3 are the box walls (left, right, bottom, top), each one
segment, one-sided: a half-plane, the line through its segment with the box on its left (a
disc is pushed to the box side even where its centre has crossed the line, as PFC's box walls,
and at any distance along it: the segment's ends only place the line); walls 4.. are the
description's segment walls in order, two-sided, with their ends and corners.

Contact (docs/physics.md, "Walls: one system"): a disc touches segment [a, b] on its face (the projection of
its centre falls inside the segment) or at an end, under the corner rule of
``taichidem.scene.segments``. On the face the normal is the segment's unit normal n (turned
with the wall) and the distance the centre's signed distance (x - a) . n (two-sided: its size,
the normal flipped to the disc's side; a centre exactly on the segment takes the side against
its motion relative to the wall); at an end the normal is from the end point to the centre. An
axis-aligned box wall's normal and distance are then exact (n = (1, 0), (x - a) . n the
coordinate difference), the same bytes as an axis test. The law is ``contact.wall_contact`` (kn,
ks in series with the disc's, the Coulomb cap, the dashpots), with the wall's velocity at the
contact point from its pivot velocity and spin. Each disc near a wall (a wall candidate) keeps
up to ``SEGMENT_SLOTS`` near segments, found at a rebuild (centre within r + skin of a segment; a
one-sided face at any depth behind it), with a shear spring each; more than that stops the run
(segments much shorter than a disc). The slots are kept for the candidates only, in two buffers
that a rebuild swaps, and grow when a rebuild finds more candidates than they hold.

Control (mode per wall, set by ``Simulation.set_wall_control`` for the box walls and by the
segment walls' servo settings): every ``interval`` steps, from the sums of the step before (the
box walls, as PFC's servo and ``taichidem.protocol.servo``'s law; at the start of a step) or of
the step itself (the segment walls; after the sums, before the walls move - a light wall on a
few discs then holds its target where the lagged update rings, e.g. a platen on one row of
discs), 1 = force servo along the wall's direction d, the PFC law v = G (F_target - F) / (K k dt + C),
capped at v_max, F the load of the discs against d, K and C their stiffness and dashpots along d
(``contact.servo_dashpot``; C = 0 undamped), F_target = target x the span (the distance between
two other walls along an axis - the box's height for a lateral wall, so the target is a stress
[Pa]; 1 m without one, so it is a force per m), at the approach speed towards the particles while
it has no contact; the steps it holds its target and those at its cap are counted
(``contact.servo_phase``, for the saturation warning); 2 = constant speed v_max along d, reached
by a linear ramp from a start time (the biaxial platens); 0 = the wall keeps its velocity and
spin (or a function of time sets them, ``taichidem.engine.motion``).

Sums and motion (one serial loop, fixed order): per wall the force of its contacts, their moment
about the pivot, the count and the stiffness and dashpots along d; then each wall moves (pivot +=
velocity dt, angle += spin dt) and its end points and normals are placed from the pivot and angle
(p = pivot + R p0, so a turning drum keeps its shape exactly); the largest end point shift since
the last rebuild goes into ``wall_shift``.
"""
import numpy as np
import taichi as ti

from .contact import (
    cross2,
    material_of,
    rolling_constants,
    rolling_moment,
    servo_dashpot,
    servo_phase,
    servo_velocity,
    spin_velocity,
    wall_contact,
)
from .exact import sincos
from .fields import SEGMENT_SLOTS

F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)
I32 = ti.types.ndarray(dtype=ti.i32, ndim=1)

#: values per wall in the step's output buffer (``pack_wall``)
PACKED = 12


@ti.func
def _face(s: ti.template(), sg, x):
    """Where x projects on segment sg: 0 before a, 1 on the face, 2 past b; and whether a
    contact there counts (corner rule)."""
    a, b = s.seg_a[sg], s.seg_b[sg]
    ab = b - a
    t = (x - a).dot(ab) / ab.dot(ab)
    region = 1
    counts = True
    if t <= 0.0:
        region = 0
        if s.seg_prev[sg] >= 0:
            counts = False
    elif t >= 1.0:
        region = 2
        q = s.seg_next[sg]
        if q >= 0:
            aq = s.seg_a[q]
            if (x - aq).dot(s.seg_b[q] - aq) > 0.0:
                counts = False
    return region, counts


@ti.func
def _geometry(s: ti.template(), sg, w, x, v):
    """A disc centre x moving at v against segment sg of wall w: whether a contact counts
    (corner rule), the distance of the centre from the wall (a one-sided face: signed, < 0
    behind it) and the unit normal from the wall to the disc (module docstring, "Contact")."""
    region, counts = 1, True   # a one-sided wall is a half-plane: its segment's line, all face
    if s.wall_sided[w] == 0:
        region, counts = _face(s, sg, x)
    n = s.seg_n[sg]
    dist = 0.0
    if region == 1:
        dist = (x - s.seg_a[sg]).dot(n)
        if s.wall_sided[w] == 0:
            if dist < 0.0:
                dist, n = -dist, -n
            elif dist == 0.0:   # the centre on the segment: against its motion relative to the wall
                if (v - s.wall_velocity[w]).dot(n) > 0.0:
                    n = -n
    else:
        d = x - s.seg_a[sg]
        if region == 2:
            d = x - s.seg_b[sg]
        dist = ti.sqrt(d.dot(d))
        if dist > 0.0:
            n = d / dist
    return counts, dist, n


@ti.func
def control_walls(s: ti.template(), step_index, t, lagged):
    """Set the velocities of the controlled walls whose ``wall_lag`` is ``lagged`` (1: at the
    start of a step, from the sums of the step before; 0: after this step's sums, before the
    walls move) for the coming steps (module docstring, "Control")."""
    dt = s.dt[None]
    ti.loop_config(serialize=True)
    for w in range(s.wall_count[None]):
        mode = s.wall_mode[w]
        if mode != 0 and s.wall_lag[w] == lagged:
            k = s.wall_interval[w]
            if step_index % k == 0:
                d = s.wall_dir[w]
                v = 0.0
                if mode == 1:
                    length = 1.0
                    span = s.wall_span[w]
                    if span[0] >= 0:
                        length = s.wall_pivot[span[1]][span[2]] - s.wall_pivot[span[0]][span[2]]
                    target = s.wall_target[w] * length
                    error = target - (-s.wall_force[w].dot(d))  # the discs push back against d
                    kc = s.wall_stiffness[w]
                    if kc <= 0.0:  # no contact: close in at a fixed speed, never back away from nothing
                        if error > 0.0:
                            v = s.wall_approach[w]
                    else:  # the dashpots answer a change of wall speed at once: K k dt + C (0 undamped)
                        vmax = s.wall_vmax[w]
                        v = servo_velocity(s.wall_gain[w], error, kc, dt * k, s.wall_damping[w], vmax)
                        phase = servo_phase(s.wall_phase[w], error, target)
                        s.wall_phase[w] = phase
                        if phase == 2:   # holding its target: the saturation test's counts
                            s.wall_servo_steps[w] = s.wall_servo_steps[w] + k
                            if ti.abs(v) >= vmax:
                                s.wall_capped_steps[w] = s.wall_capped_steps[w] + k
                else:
                    v = s.wall_vmax[w]
                    ramp = s.wall_ramp[w]
                    tau = t - s.wall_t0[w] + 0.5 * dt
                    if tau < ramp:
                        v = v * (tau / ramp)
                s.wall_velocity[w] = v * d


@ti.func
def wall_contacts(s: ti.template(), ws: ti.template()):
    """Add the wall contact forces to the discs near walls (one writer per disc) and keep each
    contact's force, point, normal and overlap for the sums and the reports (``ws``: the slot's
    ``fields.WallSlots``, buffer ``s.wall_buf``)."""
    dt = s.dt[None]
    zs = s.zeta_s[None]
    b = s.wall_buf[None]
    for c in range(s.wall_candidate_total[None]):
        i = ws.disc[b, c]
        bi = i
        if ti.static(s.effects.clumps):
            bi = s.disc_body[i]
        mi, ri, xi = material_of(s, i), s.disc_radius[i], s.disc_position[i]
        Xi, vi, wi, massi = s.body_position[bi], s.body_velocity[bi], s.body_spin[bi], s.body_mass[bi]
        f = ti.Vector([0.0, 0.0])
        tq = 0.0
        reach = ri
        if ti.static(s.effects.viscous):  # a damped contact also acts in the step it begins in
            reach = 1.02 * ri
        for k in range(ws.count[b, c]):
            sg = ws.near[b, c, k]
            w = s.seg_wall[sg]
            counts, dist, n = _geometry(s, sg, w, xi, vi)
            fk = ti.Vector([0.0, 0.0])
            overlap = 0.0
            if counts and dist < reach:
                overlap = ri - dist
                xc = xi - (ri - 0.5 * overlap) * n
                vwall = s.wall_velocity[w] + spin_velocity(s.wall_spin[w], xc - s.wall_pivot[w])
                spring_old = 0.0
                if ti.static(s.effects.wall_shear):
                    spring_old = ws.shear[b, c, k]
                acts, fn, fsh, tqw, spring = wall_contact(
                    overlap, n, ri, vwall, vi, xc - Xi, wi, massi, s.wall_table[mi, w], spring_old, dt, zs,
                    s.effects.viscous, s.effects.wall_shear, s.effects.rotation)
                if ti.static(s.effects.wall_shear):
                    if acts:
                        fk += fsh
                        tq += tqw
                    ws.shear[b, c, k] = spring
                if ti.static(s.effects.rolling):
                    mspring = 0.0
                    if acts:
                        rp = s.wall_roll_table[mi, w]
                        prop = s.wall_table[mi, w]
                        kr, cr = rolling_constants(rp, prop[1], ri, s.body_inertia[bi] + massi * ri * ri)
                        mspring, moment = rolling_moment(ws.roll[b, c, k], wi - s.wall_spin[w], dt, kr,
                                                         rp[0] * ri * ti.max(prop[0] * overlap, 0.0), cr)
                        tq += moment
                    ws.roll[b, c, k] = mspring
                if acts:
                    fk += fn * n
                    ws.point[b, c, k] = xc
                    ws.normal[b, c, k] = n
                else:
                    overlap = 0.0
            else:
                if ti.static(s.effects.wall_shear):
                    ws.shear[b, c, k] = 0.0
                if ti.static(s.effects.rolling):
                    ws.roll[b, c, k] = 0.0
            ws.force[b, c, k] = fk
            ws.overlap[b, c, k] = overlap
            f += fk
        s.disc_force[i] = s.disc_force[i] + f
        if ti.static(s.effects.rotation):
            s.disc_torque[i] = s.disc_torque[i] + tq


@ti.func
def walls_move(s: ti.template(), ws: ti.template(), out: ti.template(), step_index, t):
    """Fixed-order sums per wall, the control of the walls that read this step's sums, then
    each wall's motion, its segments' end points and the packed output (``pack_wall``)."""
    dt = s.dt[None]
    nw = s.wall_count[None]
    ti.loop_config(serialize=True)
    for w in range(nw):
        s.wall_force[w] = ti.Vector([0.0, 0.0])
        s.wall_torque[w] = 0.0
        s.wall_stiffness[w] = 0.0
        s.wall_damping[w] = 0.0
        s.wall_contacts[w] = 0
    b = s.wall_buf[None]
    ti.loop_config(serialize=True)
    for c in range(s.wall_candidate_total[None]):
        i = ws.disc[b, c]
        for k in range(ws.count[b, c]):
            if ws.force[b, c, k].dot(ws.force[b, c, k]) > 0.0:  # touching this step
                w = s.seg_wall[ws.near[b, c, k]]
                fw = -ws.force[b, c, k]
                s.wall_force[w] = s.wall_force[w] + fw
                s.wall_torque[w] = s.wall_torque[w] + cross2(ws.point[b, c, k] - s.wall_pivot[w], fw)
                nd = ws.normal[b, c, k].dot(s.wall_dir[w])
                prop = s.wall_table[material_of(s, i), w]
                s.wall_stiffness[w] = s.wall_stiffness[w] + prop[0] * nd * nd
                if ti.static(s.effects.viscous):
                    bi = i
                    if ti.static(s.effects.clumps):
                        bi = s.disc_body[i]
                    s.wall_damping[w] = s.wall_damping[w] + servo_dashpot(prop, s.body_mass[bi], dt) * nd * nd
                s.wall_contacts[w] = s.wall_contacts[w] + 1
    control_walls(s, step_index, t, 0)
    ti.loop_config(serialize=True)
    for w in range(nw):
        s.wall_pivot[w] = s.wall_pivot[w] + s.wall_velocity[w] * dt
        s.wall_angle[w] = s.wall_angle[w] + s.wall_spin[w] * dt
    place_segments(s)
    ti.loop_config(serialize=True)
    for w in range(nw):
        pack_wall(s, out, w)


@ti.func
def pack_wall(s: ti.template(), out: ti.template(), w):
    """Wall w's pivot (2), angle, velocity (2), spin, force (2), torque, stiffness, contacts and
    damping into ``out`` (``PACKED`` values)."""
    vals = ti.Vector([s.wall_pivot[w][0], s.wall_pivot[w][1], s.wall_angle[w], s.wall_velocity[w][0],
                      s.wall_velocity[w][1], s.wall_spin[w], s.wall_force[w][0], s.wall_force[w][1],
                      s.wall_torque[w], s.wall_stiffness[w], ti.cast(s.wall_contacts[w], float),
                      s.wall_damping[w]])
    for c in ti.static(range(PACKED)):
        out[PACKED * w + c] = ti.cast(vals[c], ti.f64)


@ti.func
def place_segments(s: ti.template()):
    """End points and normals from each wall's pivot and angle; wall_shift grows to the largest
    end point shift since the last rebuild."""
    shift = s.wall_shift[None]
    ti.loop_config(serialize=True)
    for sg in range(s.segment_count[None]):
        w = s.seg_wall[sg]
        th = s.wall_angle[w]
        sn, c = sincos(th)
        o = s.wall_pivot[w]
        a0, b0, n0 = s.seg_a0[sg], s.seg_b0[sg], s.seg_n0[sg]
        a = o + ti.Vector([c * a0[0] - sn * a0[1], sn * a0[0] + c * a0[1]])
        b = o + ti.Vector([c * b0[0] - sn * b0[1], sn * b0[0] + c * b0[1]])
        s.seg_a[sg] = a
        s.seg_b[sg] = b
        s.seg_n[sg] = ti.Vector([c * n0[0] - sn * n0[1], sn * n0[0] + c * n0[1]])
        da, db = a - s.seg_a_build[sg], b - s.seg_b_build[sg]
        shift = ti.max(shift, ti.sqrt(ti.max(da.dot(da), db.dot(db))))
    s.wall_shift[None] = shift


@ti.func
def find_near_segments(s: ti.template(), ws: ti.template()):
    """At a rebuild: for each disc the segments within r + skin of its centre (in segment
    order; a one-sided face at any depth behind it), each keeping the shear spring and the last
    step's contact it had with the same segment; the candidate discs in index order; the end
    points the shift test measures from. Reads the candidates of buffer ``s.wall_buf`` of
    ``ws`` (a ``fields.WallSlots``) and writes the other, which becomes the current one; when
    ``ws`` has room for fewer candidates than were found, nothing of the walls changes and
    ``s.wall_needed`` says how many (grow, then rebuild again). A disc near more than
    SEGMENT_SLOTS segments sets segment_overflow. A periodic cell has no walls (its box walls are
    its outline): no disc is near one."""
    n = s.disc_count[None]
    if ti.static(s.effects.periodic):
        n = 0
    skin = s.skin[None]
    ns = s.segment_count[None]
    bo = s.wall_buf[None]
    bn = 1 - bo
    old_total = s.wall_candidate_total[None]
    room = ws.capacity
    s.segment_overflow[None] = 0
    oc = 0      # the old buffer's candidate at or after disc i (both in disc order)
    found = 0   # candidates found so far
    ti.loop_config(serialize=True)
    for i in range(n):
        xi = s.disc_position[i]
        reach = s.disc_radius[i] + skin
        while oc < old_total and ws.disc[bo, oc] < i:
            oc += 1
        old_count = 0
        if oc < old_total and ws.disc[bo, oc] == i:
            old_count = ws.count[bo, oc]
        old_id = ti.Vector([-1] * SEGMENT_SLOTS, ti.i32)
        old_shear = ti.Vector([0.0] * SEGMENT_SLOTS)
        old_roll = ti.Vector([0.0] * SEGMENT_SLOTS)
        # the last step's contact of each slot, kept with its segment (reports and sums read
        # them until the next step writes them again)
        old_overlap = ti.Vector([0.0] * SEGMENT_SLOTS)
        old_vec = ti.Matrix([[0.0] * 6] * SEGMENT_SLOTS)  # force, point, normal
        for k in ti.static(range(SEGMENT_SLOTS)):
            if k < old_count:
                old_id[k] = ws.near[bo, oc, k]
                if ti.static(s.effects.wall_shear):
                    old_shear[k] = ws.shear[bo, oc, k]
                if ti.static(s.effects.rolling):
                    old_roll[k] = ws.roll[bo, oc, k]
                old_overlap[k] = ws.overlap[bo, oc, k]
                for c in ti.static(range(2)):
                    old_vec[k, c] = ws.force[bo, oc, k][c]
                    old_vec[k, 2 + c] = ws.point[bo, oc, k][c]
                    old_vec[k, 4 + c] = ws.normal[bo, oc, k][c]
        k = 0
        for sg in range(ns):
            region = 1   # a one-sided wall (a box wall) is a half-plane: its face everywhere
            if s.wall_sided[s.seg_wall[sg]] == 0:
                region, _counts = _face(s, sg, xi)
            near = False
            if region == 1:
                dn = (xi - s.seg_a[sg]).dot(s.seg_n[sg])
                if s.wall_sided[s.seg_wall[sg]] == 0:
                    dn = ti.abs(dn)
                near = dn < reach
            else:
                d = xi - s.seg_a[sg]
                if region == 2:
                    d = xi - s.seg_b[sg]
                near = d.dot(d) < reach * reach
            if near:
                if k < SEGMENT_SLOTS and found < room:
                    ws.near[bn, found, k] = sg
                    h, hr, ov = 0.0, 0.0, 0.0
                    v = ti.Vector([0.0] * 6)
                    for q in ti.static(range(SEGMENT_SLOTS)):
                        if old_id[q] == sg:
                            h, hr, ov = old_shear[q], old_roll[q], old_overlap[q]
                            for c in ti.static(range(6)):
                                v[c] = old_vec[q, c]
                    if ti.static(s.effects.wall_shear):
                        ws.shear[bn, found, k] = h
                    if ti.static(s.effects.rolling):
                        ws.roll[bn, found, k] = hr
                    ws.overlap[bn, found, k] = ov
                    ws.force[bn, found, k] = ti.Vector([v[0], v[1]])
                    ws.point[bn, found, k] = ti.Vector([v[2], v[3]])
                    ws.normal[bn, found, k] = ti.Vector([v[4], v[5]])
                elif k >= SEGMENT_SLOTS:
                    s.segment_overflow[None] = i + 1
                k += 1
        if k > 0:
            if found < room:
                ws.disc[bn, found] = i
                ws.count[bn, found] = ti.min(k, SEGMENT_SLOTS)
            found += 1
    s.wall_needed[None] = found
    if found <= room:
        ti.loop_config(serialize=True)
        for sg in range(ns):
            s.seg_a_build[sg] = s.seg_a[sg]
            s.seg_b_build[sg] = s.seg_b[sg]
        s.wall_shift[None] = 0.0
        s.wall_candidate_total[None] = found
        s.wall_buf[None] = bn


# ---- kernels: load and read back ---------------------------------------------------------

@ti.kernel
def upload_walls(s: ti.template(), f: F64, ints: I32, ns: ti.i32, nw: ti.i32, m: ti.i32):
    """Segments (a0, b0 relative to the pivot, the unit normal n0; wall, prev, next), each
    wall's pivot and sidedness, and the material x wall table; every wall starts at rest with
    no control."""
    s.segment_count[None] = ns
    s.wall_count[None] = nw
    for sg in range(ns):
        s.seg_a0[sg] = ti.Vector([ti.cast(f[6 * sg], float), ti.cast(f[6 * sg + 1], float)])
        s.seg_b0[sg] = ti.Vector([ti.cast(f[6 * sg + 2], float), ti.cast(f[6 * sg + 3], float)])
        s.seg_n0[sg] = ti.Vector([ti.cast(f[6 * sg + 4], float), ti.cast(f[6 * sg + 5], float)])
        s.seg_wall[sg] = ints[3 * sg]
        s.seg_prev[sg] = ints[3 * sg + 1]
        s.seg_next[sg] = ints[3 * sg + 2]
    for w in range(nw):
        s.wall_pivot[w] = ti.Vector([ti.cast(f[6 * ns + 2 * w], float), ti.cast(f[6 * ns + 2 * w + 1], float)])
        s.wall_sided[w] = ints[3 * ns + w]
        s.wall_angle[w] = 0.0
        s.wall_velocity[w] = ti.Vector([0.0, 0.0])
        s.wall_spin[w] = 0.0
        s.wall_mode[w] = 0
        s.wall_phase[w] = 0
        s.wall_force[w] = ti.Vector([0.0, 0.0])
        s.wall_torque[w] = 0.0
        s.wall_stiffness[w] = 0.0
        s.wall_damping[w] = 0.0
        s.wall_contacts[w] = 0
        s.wall_servo_steps[w] = 0
        s.wall_capped_steps[w] = 0
    for p, w in ti.ndrange(m, nw):
        for c in ti.static(range(4)):
            s.wall_table[p, w][c] = ti.cast(f[6 * ns + 2 * nw + (p * nw + w) * 4 + c], float)


@ti.kernel
def upload_rolling(s: ti.template(), f: F64, m: ti.i32, nw: ti.i32):
    """The rolling resistance tables (mu_r, k_r given or 0, eta_r): per material pair (m x m),
    then per material and wall (m x nw)."""
    for p, q in ti.ndrange(m, m):
        for c in ti.static(range(3)):
            s.roll_table[p, q][c] = ti.cast(f[(p * m + q) * 3 + c], float)
    for p, w in ti.ndrange(m, nw):
        for c in ti.static(range(3)):
            s.wall_roll_table[p, w][c] = ti.cast(f[3 * m * m + (p * nw + w) * 3 + c], float)


@ti.kernel
def set_control(s: ti.template(), f: F64, ints: I32, nw: ti.i32):
    """Each wall's control: target (force per m, or stress with a span), direction (x, y),
    speed cap (or platen speed), approach speed, gain, ramp time, start time (8 floats); mode,
    interval, span walls a, b and axis, lag (6 ints). A wall's saturation phase starts again."""
    for w in range(nw):
        s.wall_target[w] = ti.cast(f[8 * w], float)
        s.wall_dir[w] = ti.Vector([ti.cast(f[8 * w + 1], float), ti.cast(f[8 * w + 2], float)])
        s.wall_vmax[w] = ti.cast(f[8 * w + 3], float)
        s.wall_approach[w] = ti.cast(f[8 * w + 4], float)
        s.wall_gain[w] = ti.cast(f[8 * w + 5], float)
        s.wall_ramp[w] = ti.cast(f[8 * w + 6], float)
        s.wall_t0[w] = ti.cast(f[8 * w + 7], float)
        s.wall_mode[w] = ints[6 * w]
        s.wall_interval[w] = ints[6 * w + 1]
        s.wall_span[w] = ti.Vector([ints[6 * w + 2], ints[6 * w + 3], ints[6 * w + 4]])
        s.wall_lag[w] = ints[6 * w + 5]
        s.wall_phase[w] = 0


@ti.kernel
def set_motion(s: ti.template(), f: F64, nw: ti.i32):
    """Pivot [m], angle [rad], velocity [m/s], spin [rad/s] of each wall (6 values per wall),
    then the end points placed from them."""
    for w in range(nw):
        s.wall_pivot[w] = ti.Vector([ti.cast(f[6 * w], float), ti.cast(f[6 * w + 1], float)])
        s.wall_angle[w] = ti.cast(f[6 * w + 2], float)
        s.wall_velocity[w] = ti.Vector([ti.cast(f[6 * w + 3], float), ti.cast(f[6 * w + 4], float)])
        s.wall_spin[w] = ti.cast(f[6 * w + 5], float)
    place_segments(s)


@ti.kernel
def set_sums(s: ti.template(), f: F64, nw: ti.i32):
    """The last step's sums of each wall (force (2), torque, stiffness, contacts, damping), as a
    checkpoint keeps them: the next step's servo reads them."""
    for w in range(nw):
        s.wall_force[w] = ti.Vector([ti.cast(f[6 * w], float), ti.cast(f[6 * w + 1], float)])
        s.wall_torque[w] = ti.cast(f[6 * w + 2], float)
        s.wall_stiffness[w] = ti.cast(f[6 * w + 3], float)
        s.wall_contacts[w] = ti.cast(f[6 * w + 4], ti.i32)
        s.wall_damping[w] = ti.cast(f[6 * w + 5], float)


@ti.kernel
def pack_walls(s: ti.template(), out: F64):
    """Every wall's ``pack_wall`` values."""
    for w in range(s.wall_count[None]):
        pack_wall(s, out, w)


@ti.kernel
def take_servo_counts(s: ti.template(), out: I32):
    """Per wall the steps its servo held its target and those at its speed cap since the last
    call (2 ints per wall), then both set back to 0."""
    for w in range(s.wall_count[None]):
        out[2 * w] = s.wall_servo_steps[w]
        out[2 * w + 1] = s.wall_capped_steps[w]
        s.wall_servo_steps[w] = 0
        s.wall_capped_steps[w] = 0


@ti.kernel
def read_segments(s: ti.template(), f: F64):
    """End points now (4 values per segment)."""
    for sg in range(s.segment_count[None]):
        for c in ti.static(range(2)):
            f[4 * sg + c] = ti.cast(s.seg_a[sg][c], ti.f64)
            f[4 * sg + 2 + c] = ti.cast(s.seg_b[sg][c], ti.f64)


@ti.kernel
def contacts_now(s: ti.template(), ws: ti.template(), ints: I32, f: F64) -> ti.i32:
    """The disc-wall contacts at the discs' positions now (overlap > 0), in candidate order:
    disc, segment (2 ints); overlap, normal (2), point (2), shear spring, rolling spring (7
    floats)."""
    k_out = 0
    b = s.wall_buf[None]
    ti.loop_config(serialize=True)
    for c in range(s.wall_candidate_total[None]):
        i = ws.disc[b, c]
        bi = i
        if ti.static(s.effects.clumps):
            bi = s.disc_body[i]
        xi, ri = s.disc_position[i], s.disc_radius[i]
        for k in range(ws.count[b, c]):
            sg = ws.near[b, c, k]
            counts, dist, n = _geometry(s, sg, s.seg_wall[sg], xi, s.body_velocity[bi])
            if counts and dist < ri:
                overlap = ri - dist
                xc = xi - (ri - 0.5 * overlap) * n
                sh, hr = 0.0, 0.0
                if ti.static(s.effects.wall_shear):
                    sh = ws.shear[b, c, k]
                if ti.static(s.effects.rolling):
                    hr = ws.roll[b, c, k]
                ints[2 * k_out] = i
                ints[2 * k_out + 1] = sg
                vals = ti.Vector([overlap, n[0], n[1], xc[0], xc[1], sh, hr])
                for q in ti.static(range(7)):
                    f[7 * k_out + q] = ti.cast(vals[q], ti.f64)
                k_out += 1
    return k_out


@ti.kernel
def read_history(s: ti.template(), ws: ti.template(), ints: I32, f: F64, roll: F64) -> ti.i32:
    """For a checkpoint: per disc its near count and segment ids (1 + K ints), shear springs
    (K floats) and rolling springs (K floats in ``roll``, 0 without rolling resistance); the
    segment build end points (4 per segment) after the shear springs in ``f``; returns the
    candidate count. Writes the candidates' entries only: the caller passes zeroed arrays."""
    n = s.disc_count[None]
    K = ti.static(SEGMENT_SLOTS)
    b = s.wall_buf[None]
    for c in range(s.wall_candidate_total[None]):
        i = ws.disc[b, c]
        count = ws.count[b, c]
        ints[(K + 1) * i] = count
        for k in ti.static(range(K)):
            if k < count:
                ints[(K + 1) * i + 1 + k] = ws.near[b, c, k]
                h, hr = 0.0, 0.0
                if ti.static(s.effects.wall_shear):
                    h = ws.shear[b, c, k]
                if ti.static(s.effects.rolling):
                    hr = ws.roll[b, c, k]
                f[K * i + k] = ti.cast(h, ti.f64)
                roll[K * i + k] = ti.cast(hr, ti.f64)
    for sg in range(s.segment_count[None]):
        for c in ti.static(range(2)):
            f[K * n + 4 * sg + c] = ti.cast(s.seg_a_build[sg][c], ti.f64)
            f[K * n + 4 * sg + 2 + c] = ti.cast(s.seg_b_build[sg][c], ti.f64)
    return s.wall_candidate_total[None]


@ti.kernel
def write_history(s: ti.template(), ws: ti.template(), ints: I32, f: F64, roll: F64):
    """The inverse of ``read_history``, into the current buffer (``ws`` must have room for
    every disc with a near count: ``history_candidates``); the candidates in disc order (as the
    rebuild writes them), with no contact of a last step."""
    n = s.disc_count[None]
    K = ti.static(SEGMENT_SLOTS)
    b = s.wall_buf[None]
    for sg in range(s.segment_count[None]):
        s.seg_a_build[sg] = ti.Vector([ti.cast(f[K * n + 4 * sg], float), ti.cast(f[K * n + 4 * sg + 1], float)])
        s.seg_b_build[sg] = ti.Vector([ti.cast(f[K * n + 4 * sg + 2], float), ti.cast(f[K * n + 4 * sg + 3], float)])
    c = 0
    ti.loop_config(serialize=True)
    for i in range(n):
        count = ints[(K + 1) * i]
        if count > 0:
            ws.disc[b, c] = i
            ws.count[b, c] = count
            for k in ti.static(range(K)):
                ws.near[b, c, k] = ints[(K + 1) * i + 1 + k]
                ws.overlap[b, c, k] = 0.0
                ws.force[b, c, k] = ti.Vector([0.0, 0.0])
                ws.point[b, c, k] = ti.Vector([0.0, 0.0])
                ws.normal[b, c, k] = ti.Vector([0.0, 0.0])
                if ti.static(s.effects.wall_shear):
                    ws.shear[b, c, k] = ti.cast(f[K * i + k], float)
                if ti.static(s.effects.rolling):
                    ws.roll[b, c, k] = ti.cast(roll[K * i + k], float)
            c += 1
    s.wall_candidate_total[None] = c


def history_candidates(ints) -> int:
    """The candidates a ``read_history`` array holds (discs with a near count)."""
    return int(np.count_nonzero(np.asarray(ints)[::SEGMENT_SLOTS + 1]))
