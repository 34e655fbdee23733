"""Prescribed motion in the step: segment walls and held bodies moved by functions of time.

Owns: ``apply_motion`` (the ``ti.func`` the run kernels call at the start of each step, compiled
only into a slot whose effects have ``motion``: a scene without timed motion has none of this
code) and ``upload_motion`` (the arrays of ``taichidem.scene.motion.pack_motions`` into the slot).

Each mover (a segment wall, or a held body) has three components (x, y, angle), each a constant,
a sine or a table, and a mode: by velocity or by position. ``_displacement`` is the component's
displacement D(t) since t = 0 in closed form (by velocity: the integral of the constant, the sine
or the piecewise-linear table, whose cumulative integral at each knot is uploaded; by position:
the function itself). In the step from t the mover's velocity is (D(t + dt) - D(t)) / dt, and the
step's own update (the pivot or body position plus velocity x dt) moves it by D(t + dt) - D(t):
after any number of steps it stands at D(t) up to rounding, not a sum of per-step errors
(docs/physics.md, "Motion as a function of time"). Sine and cosine are ``exact.sincos`` (the same
bytes on every CPU). The time of step k is the motion clock's, t0 + (k - k0) dt in f64 (its
origin moves where dt changes: ``State.set_clock``), so a run cut into launches, observations
or checkpoints moves on the same bytes as one that is not; the arithmetic is the default float type
(f64 unless the precision knob sets f32, where a timed motion is as coarse as f32 time).
"""
import taichi as ti

from .exact import sincos

F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)
I32 = ti.types.ndarray(dtype=ti.i32, ndim=1)


@ti.func
def _table(s: ti.template(), ch, t, by_position):
    """A table component at t: its value (by position) or its integral from 0 (by velocity);
    held at the end values outside its times."""
    a = s.mv_start[ch]
    last = a + s.mv_knots[ch] - 1
    first_k, last_k = s.mv_knot[a], s.mv_knot[last]
    out = 0.0
    if t <= first_k[0]:
        out = first_k[1]
        if by_position == 0:
            out = first_k[2] + first_k[1] * (t - first_k[0])
    elif t >= last_k[0]:
        out = last_k[1]
        if by_position == 0:
            out = last_k[2] + last_k[1] * (t - last_k[0])
    else:
        lo, hi = a, last   # knot[lo].t <= t < knot[hi].t
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if s.mv_knot[mid][0] <= t:
                lo = mid
            else:
                hi = mid
        k0, k1 = s.mv_knot[lo], s.mv_knot[hi]
        h = t - k0[0]
        slope = (k1[1] - k0[1]) / (k1[0] - k0[0])
        out = k0[1] + slope * h
        if by_position == 0:
            out = k0[2] + k0[1] * h + 0.5 * slope * h * h
    return out


@ti.func
def _displacement(s: ti.template(), ch, t, by_position):
    """Component ``ch``'s displacement D(t) since t = 0 (kinds: taichidem.scene.motion)."""
    kind = s.mv_kind[ch]
    p = s.mv_param[ch]
    d = 0.0
    if kind == 0:       # a constant: by velocity v t (by position it is 0)
        d = p[0]
        if by_position == 0:
            d = p[0] * t
    elif kind == 1:     # a sine: amplitude, omega, phase, offset
        sn, cs = sincos(p[1] * t + p[2])
        d = p[3] + p[0] * sn
        if by_position == 0:
            _, cs0 = sincos(p[2])
            d = p[3] * t + p[0] / p[1] * (cs0 - cs)
    else:
        d = _table(s, ch, t, by_position)
    return d


@ti.func
def apply_motion(s: ti.template(), step: ti.i64):
    """Each mover's velocity and spin for step ``step`` (from t to t + dt on the motion clock):
    (D(t + dt) - D(t)) / dt."""
    dt = s.dt[None]
    dt64 = ti.cast(dt, ti.f64)
    t_start = s.clock_time[None] + ti.cast(step - s.clock_step[None], ti.f64) * dt64
    t0 = ti.cast(t_start, float)
    t1 = ti.cast(s.clock_time[None] + ti.cast(step + 1 - s.clock_step[None], ti.f64) * dt64, float)
    ti.loop_config(serialize=True)
    for m in range(s.mover_count[None]):
        mode = s.mv_mode[m]
        v = ti.Vector([0.0, 0.0, 0.0])
        for c in ti.static(range(3)):
            ch = 3 * m + c
            v[c] = (_displacement(s, ch, t1, mode) - _displacement(s, ch, t0, mode)) / dt
        target = s.mv_target[m]
        if target >= 0:
            s.wall_velocity[target] = ti.Vector([v[0], v[1]])
            s.wall_spin[target] = v[2]
        else:
            b = -1 - target
            s.body_velocity[b] = ti.Vector([v[0], v[1]])
            s.body_spin[b] = v[2]


@ti.kernel
def upload_motion(s: ti.template(), ints: I32, flo: F64, movers: ti.i32, knots: ti.i32):
    """ints: target and mode per mover, then kind, start, count per component; flo: the
    components' four parameters, then each knot's time, value and integral."""
    s.mover_count[None] = movers
    for m in range(movers):
        s.mv_target[m] = ints[2 * m]
        s.mv_mode[m] = ints[2 * m + 1]
    for ch in range(3 * movers):
        s.mv_kind[ch] = ints[2 * movers + 3 * ch]
        s.mv_start[ch] = ints[2 * movers + 3 * ch + 1]
        s.mv_knots[ch] = ints[2 * movers + 3 * ch + 2]
        for q in ti.static(range(4)):
            s.mv_param[ch][q] = ti.cast(flo[4 * ch + q], float)
    for k in range(knots):
        for q in ti.static(range(3)):
            s.mv_knot[k][q] = ti.cast(flo[12 * movers + 3 * k + q], float)
