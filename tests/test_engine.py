"""Physics verification of the engine core (world, contact law, step): 2D versions of the Chung &
Ooi (2011) impact benchmarks and the other analytic checks of docs/physics.md / docs/physics.md, plus
the broad phase, contact history, compile-time effects, reproducibility and the time-step guard.

Every scene is small: Taichi compiles each new world's kernels (1-4 s cold, under 1 s from the
offline cache), so worlds that several tests share are module fixtures, reset to their described
state by ``reset``.
Run with ``-s`` to see the measured errors.
"""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from taichidem.engine import Simulation, series
from taichidem.sample.builder import WorldBuilder
from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls

R = 0.01                      # disc radius [m]
RHO = 2650.0                  # density [kg/m^3]
MASS = RHO * math.pi * R ** 2  # disc mass [kg per m]
G = 9.81                      # [m/s^2]


# ---- helpers -------------------------------------------------------------------------------
def report(name, **values):
    """Print measured errors (visible with ``pytest -s``)."""
    print(f"\n[{name}] " + ", ".join(f"{k}={v:.4g}" for k, v in values.items()))


def reset(sim):
    """Put a world back in its described initial state, with no contact history."""
    sim.reset()


def trace_positions(sim, steps):
    """Disc positions after each of ``steps`` steps, shape (steps + 1, disc_count, 2), and times."""
    rows = [sim.world.state()["disc_position"]]
    for _ in range(steps):
        sim.run(1)
        rows.append(sim.world.state()["disc_position"])
    return np.arange(steps + 1) * sim.dt, np.array(rows)


def contact_duration(t, gap):
    """Duration of the (single) interval where gap < 0, zero crossings interpolated linearly
    (the gap is linear in time to first order where the force vanishes, so this is O(dt^2))."""
    inside = np.nonzero(gap < 0)[0]
    assert inside.size > 0, "no contact happened"
    k0, k1 = inside[0], inside[-1]
    assert k0 > 0 and k1 < gap.size - 1, "contact not finished within the trace"
    assert np.all(gap[k0:k1 + 1] < 0), "contact opened and closed more than once"
    t_in = t[k0 - 1] + (t[k0] - t[k0 - 1]) * gap[k0 - 1] / (gap[k0 - 1] - gap[k0])
    t_out = t[k1] + (t[k1 + 1] - t[k1]) * gap[k1] / (gap[k1] - gap[k1 + 1])
    return t_out - t_in


def zeta_for(e):
    """Critical damping ratio giving restitution e, linear spring-dashpot (docs/physics.md)."""
    return -math.log(e) / math.sqrt(math.pi ** 2 + math.log(e) ** 2)


def random_discs(rng, count, box, r_min, r_max, max_overlap=0.25, tries=40000, first_radius=None):
    """Random sequential placement of ``count`` discs (log-uniform radii in [r_min, r_max]; the
    first one first_radius if given) in a box x box square; a new disc may overlap others by up
    to max_overlap x the smaller radius."""
    pos = np.zeros((0, 2))
    rad = np.zeros(0)
    for _ in range(tries):
        if rad.size == count:
            break
        r = r_max * (r_min / r_max) ** rng.uniform()
        if rad.size == 0 and first_radius is not None:
            r = first_radius
        x = rng.uniform(r, box - r, 2)
        if rad.size:
            ov = rad + r - np.linalg.norm(pos - x, axis=1)
            if np.any(ov > max_overlap * np.minimum(rad, r)):
                continue
        pos = np.vstack([pos, x])
        rad = np.append(rad, r)
    return pos, rad


def pair_set(i, j):
    return set(zip(np.minimum(i, j).tolist(), np.maximum(i, j).tolist()))


# ---- shared worlds ---------------------------------------------------------------------------
FRICTIONLESS = Material(density=RHO, kn=1e8, ks=1e8, friction=0.0)
WALL_GAP = 2e-4  # initial gap of the wall-impact discs [m]


def head_on_builder(material, *, wall_discs=True):
    """Discs 0, 1: equal discs 0.2 mm apart closing at 2 m/s. With wall_discs, in the paper's box
    walls (platen kn 3e8, lateral 3e7): disc 2 falls on the bottom platen and disc 3 flies into
    the left wall, each at 1 m/s from 0.2 mm away; else walls of kn 1e8 far away."""
    walls = box_walls(1.0, 1.0) if wall_discs else \
        box_walls(1.0, 1.0, kn_lateral=1e8, kn_platen=1e8)
    b = WorldBuilder(materials=(material,), walls=walls)
    b.add_disc(radius=R, position=(0.4899, 0.5), velocity=(1.0, 0.0))
    b.add_disc(radius=R, position=(0.5101, 0.5), velocity=(-1.0, 0.0))
    if wall_discs:
        b.add_disc(radius=R, position=(0.5, R + WALL_GAP), velocity=(0.0, -1.0))
        b.add_disc(radius=R, position=(R + WALL_GAP, 0.5), velocity=(-1.0, 0.0))
    return b


@pytest.fixture(scope="module")
def head_on():
    """The head-on pair and the two wall-impact discs: frictionless, undamped, gravity-free."""
    return Simulation(head_on_builder(FRICTIONLESS).finalize(), safety=0.05)


# ---- 1. head-on elastic impact ---------------------------------------------------------------
def test_head_on_elastic_restitution_and_contact_time(head_on):
    """Undamped disc-disc impact: e = 1 within 1e-3, t_c = pi sqrt(m_eff/Kn) within 2 %.

    Kn = 5e7 (1e8 and 1e8 in series, docs/physics.md); about 54 steps per contact, where the leapfrog's
    energy error is a few 1e-4 and its frequency error about 1e-4."""
    s = head_on
    reset(s)
    t, pos = trace_positions(s, 100)
    gap = np.linalg.norm(pos[:, 1] - pos[:, 0], axis=1) - 2 * R
    tc = contact_duration(t, gap)
    v = s.world.state()["body_velocity"]
    e = (v[1, 0] - v[0, 0]) / 2.0
    kn = series(1e8, 1e8)
    tc_exact = math.pi * math.sqrt(0.5 * MASS / kn)
    report("head-on", e_error=e - 1, tc_rel_error=tc / tc_exact - 1, steps_per_contact=tc / s.dt)
    assert abs(e - 1.0) < 1e-3
    assert abs(tc / tc_exact - 1.0) < 0.02
    assert np.all(v[:2, 1] == 0.0)
    # Momentum is exchanged pairwise: the centre of mass does not move.
    assert abs(v[0, 0] + v[1, 0]) < 1e-12


def test_head_on_contact_seen_by_contacts_each_step(head_on):
    """contacts() lists the pair exactly on the steps of overlap, with Fn = Kn * overlap (1e-12).

    The step count times dt is t_c within one step (the list and the diagnostics agree)."""
    s = head_on
    reset(s)
    kn = series(1e8, 1e8)
    seen = []
    for _ in range(100):
        s.run(1)
        c = s.contacts()
        p = s.world.state()["disc_position"]
        overlap = 2 * R - np.linalg.norm(p[1] - p[0])
        assert c.disc_i.size == (1 if overlap > 0 else 0)
        if overlap > 0:
            assert (c.disc_i[0], c.disc_j[0]) == (0, 1)
            assert c.normal_force[0] == pytest.approx(kn * overlap, rel=1e-12)
            assert np.allclose(c.normal[0], (1.0, 0.0), atol=1e-15)
        seen.append(overlap > 0)
    steps = int(np.sum(seen))
    tc_exact = math.pi * math.sqrt(0.5 * MASS / kn)
    assert abs(steps * s.dt - tc_exact) <= 1.01 * s.dt


# ---- 2. damped impact ----------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("e_target", [0.9, 0.5, 0.1])
def test_damped_restitution_at_the_default_step(e_target):
    """A material's restitution e gives that rebound at the default step, within 0.5 % (the
    issue's bound) wherever in a step the contact begins (three start phases), and the contact
    lasts t_c = pi / (w0 sqrt(1 - zeta^2)) within 2 dt.

    zeta = -ln e / sqrt(pi^2 + ln^2 e) exactly; the step resolves a damped contact by
    sqrt((0.12 + 24 zeta^2) / 0.005) steps at least (docs/physics.md, "Restitution"; the old
    explicit dashpot erred by +8.9 % / -25 % at e = 0.5 / 0.1)."""
    from dataclasses import replace

    from taichidem.engine.diagnostics import steps_per_damped_contact
    from taichidem.scene.materials import damping_ratio
    zeta = damping_ratio(e_target)
    assert zeta == pytest.approx(zeta_for(e_target), rel=1e-14)
    w0 = math.sqrt(series(1e8, 1e8) / (0.5 * MASS))
    tc_exact = math.pi / (w0 * math.sqrt(1 - zeta ** 2))
    for shift in (0.0, 0.37, 0.71):  # of the closing distance 2 m/s x dt
        b = head_on_builder(replace(FRICTIONLESS, restitution=e_target), wall_discs=False)
        s = Simulation(b.finalize())
        w = s.world
        try:
            assert tc_exact / s.dt >= steps_per_damped_contact(zeta) * (1 - 1e-9)
            st = w.state()
            st["body_position"][1, 0] += shift * 2.0 * s.dt
            w.set_state(st)
            t, pos = trace_positions(s, int(3e-4 / s.dt) + 200)
            gap = np.linalg.norm(pos[:, 1] - pos[:, 0], axis=1) - 2 * R
            v = w.state()["body_velocity"]
            e = (v[1, 0] - v[0, 0]) / 2.0
            report(f"damped e={e_target} shift {shift}", zeta=zeta, dt=s.dt,
                   steps_per_contact=tc_exact / s.dt, e_measured=e, e_rel_error=e / e_target - 1)
            assert abs(e / e_target - 1.0) < 5e-3
            assert abs(contact_duration(t, gap) - tc_exact) <= 2 * s.dt
        finally:
            w.destroy()


def test_damped_step_override_is_warned_about():
    """A dt above the damped-contact rule is allowed but warned about, naming the error."""
    from dataclasses import replace
    desc = head_on_builder(replace(FRICTIONLESS, restitution=0.1), wall_discs=False).finalize()
    with Simulation(desc) as sim:
        dt_default = sim.dt
    with pytest.warns(UserWarning, match=r"restitution may be off by up to [0-9.]+ %"):
        Simulation(desc, dt=4 * dt_default).destroy()


# ---- 3. disc-wall normal impact ---------------------------------------------------------------
def test_wall_normal_impact_on_paper_stiffnesses(head_on):
    """Disc-wall impacts, Kn 7.5e7 and 2.31e7: e = 1 within 1e-3, t_c = pi sqrt(m/Kn) within 2 %.

    Disc kn 1e8 against the paper's platen (3e8) and lateral wall (3e7), in series (docs/physics.md)."""
    s = head_on
    reset(s)
    t, pos = trace_positions(s, 250)
    v = s.world.state()["body_velocity"]
    for name, disc, axis, wall_kn in (("platen", 2, 1, 3e8), ("lateral", 3, 0, 3e7)):
        kn = series(1e8, wall_kn)
        tc = contact_duration(t, pos[:, disc, axis] - R)
        tc_exact = math.pi * math.sqrt(MASS / kn)
        e = v[disc, axis] / 1.0
        report(f"wall {name}", Kn=kn, e_error=e - 1, tc_rel_error=tc / tc_exact - 1,
               steps_per_contact=tc / s.dt)
        assert abs(e - 1.0) < 1e-3
        assert abs(tc / tc_exact - 1.0) < 0.02
        assert v[disc, 1 - axis] == 0.0


# ---- 4. oblique disc-wall impact ------------------------------------------------------------
OBLIQUE_MU = 0.3               # min(disc 0.3, wall 0.4)
OBLIQUE_KN = series(1e8, 1e8)  # 5e7
OBLIQUE_KS = series(1e8, 5e7)  # 3.33e7: Ks/Kn = 2/3, the tangential oscillator sqrt(2) x faster
# (Ks/Kn = 4/3 would make a stick phase last exactly one tangential period: no net impulse)
OBLIQUE_VN = 0.5               # [m/s]; small: the lever arm r - overlap/2 is within 0.3 % of r
OBLIQUE_ANGLES = (3, 10, 20, 30, 40, 50, 58, 63, 70, 80, 85)  # incidence from the normal [deg]


def oblique_reference(vn, vt, *, m, r, kn, ks, mu):
    """Rebound (v_t', omega', v_n') of a disc (I = m r^2 / 2, no spin) hitting a fixed wall, from a
    high-accuracy integration of the engine's single-contact equations: linear normal spring;
    incremental tangential spring s' = ks * (tangential speed of the wall relative to the contact
    point), capped at mu * Fn; lever arm r - overlap/2. Stick/slip switches are located by events:
    stick -> slip when |s| reaches mu Fn; slip -> stick when the spring would unload faster than
    the cap (sign(s) ks v_rel < mu Kn d(overlap)/dt), the continuous limit of the engine's cap rule.
    Geometry: wall below, disc moving in +x; state (overlap, d overlap/dt, v_x, omega, s)."""
    inertia = 0.5 * m * r * r

    def slip_speed(y):   # tangential speed of the wall relative to the disc's contact point
        return -(y[2] + y[3] * (r - 0.5 * y[0]))

    def rhs(t, y, mode, sign):
        d, dd, _, _, s = y
        a = r - 0.5 * d
        if mode == "stick":
            f, ds = s, ks * slip_speed(y)
        else:
            f, ds = sign * mu * kn * d, sign * mu * kn * dd
        return [dd, -kn * d / m, f / m, a * f / inertia, ds]

    def end(t, y, mode, sign):
        return y[0]
    end.terminal, end.direction = True, -1

    def cap_hit_pos(t, y, mode, sign):
        return mu * kn * y[0] - y[4]
    cap_hit_pos.terminal, cap_hit_pos.direction = True, -1

    def cap_hit_neg(t, y, mode, sign):
        return mu * kn * y[0] + y[4]
    cap_hit_neg.terminal, cap_hit_neg.direction = True, -1

    def re_stick(t, y, mode, sign):
        return sign * ks * slip_speed(y) - mu * kn * y[1]
    re_stick.terminal, re_stick.direction = True, -1

    y = np.array([0.0, vn, vt, 0.0, 0.0])
    t0 = 0.0
    v_rel0 = slip_speed(y)
    if ks * abs(v_rel0) >= mu * kn * vn:
        mode, sign = "slip", math.copysign(1.0, v_rel0)
    else:
        mode, sign = "stick", 0.0
    horizon = 10 * math.pi * math.sqrt(m / kn)
    atol = [1e-14, 1e-12, 1e-12, 1e-10, 1e-9]
    for _ in range(200):
        events = [end, cap_hit_pos, cap_hit_neg] if mode == "stick" else [end, re_stick]
        sol = solve_ivp(rhs, (t0, t0 + horizon), y, method="DOP853", events=events,
                        args=(mode, sign), rtol=1e-11, atol=atol)
        fired = [k for k, te in enumerate(sol.t_events) if te.size]
        assert fired, "the reference integration did not reach the end of contact"
        k = min(fired, key=lambda k: sol.t_events[k][0])
        t0, y = sol.t_events[k][0], sol.y_events[k][0].copy()
        if events[k] is end:
            return y[2], y[3], -y[1]
        if mode == "stick":
            mode, sign = "slip", (1.0 if events[k] is cap_hit_pos else -1.0)
            y[4] = sign * mu * kn * y[0]
        else:
            mode = "stick"
    raise AssertionError("too many stick/slip switches in the reference integration")


@pytest.fixture(scope="module")
def oblique_rebounds():
    """One disc per incidence angle, far apart along the bottom wall, all hitting it at v_n = 0.5
    m/s with dt = t_c / 500; returns (angles, v_t0, rebound velocity, rebound spin)."""
    walls = box_walls(1.0, 0.2, kn_lateral=1e8, kn_platen=1e8, ks=5e7, friction=0.4)
    b = WorldBuilder(materials=(Material(density=RHO, kn=1e8, ks=1e8, friction=0.3),), walls=walls)
    vt0 = OBLIQUE_VN * np.tan(np.radians(OBLIQUE_ANGLES))
    for k, vt in enumerate(vt0):
        b.add_disc(radius=R, position=(0.05 + 0.08 * k, R + 1e-5), velocity=(vt, -OBLIQUE_VN))
    tc = math.pi * math.sqrt(MASS / OBLIQUE_KN)
    s = Simulation(b.finalize(), dt=tc / 500)
    w = s.world
    assert w.effects.wall_shear and w.effects.rotation
    s.run(700)
    assert s.wall_contacts().disc.size == 0, "some disc is still on the wall"
    return np.array(OBLIQUE_ANGLES), vt0, w.state()["body_velocity"], w.state()["body_spin"]


@pytest.mark.slow
def test_oblique_gross_sliding_closed_form(oblique_rebounds):
    """Gross sliding: dv_t = mu (1+e) v_n within 1e-9, d(omega) = 2 mu (1+e) v_n / r within 1 %.

    v_t/v_n >= 3 mu (1+e) (docs/physics.md). The cap makes each step's tangential impulse mu times its
    normal one, so dv_t holds to round-off; the engine's lever arm is r - overlap/2, about 0.3 %
    shorter than r here, hence 1 % for the spin."""
    _angles, vt0, v, spin = oblique_rebounds
    e = v[:, 1] / OBLIQUE_VN
    sliding = vt0 / OBLIQUE_VN >= 3 * OBLIQUE_MU * (1 + e)
    assert sliding.sum() >= 4 and not sliding[:6].any()
    dvt = vt0[sliding] - v[sliding, 0]
    dvt_exact = OBLIQUE_MU * (1 + e[sliding]) * OBLIQUE_VN
    dspin_exact = -2 * OBLIQUE_MU * (1 + e[sliding]) * OBLIQUE_VN / R  # rolling sense: clockwise
    err_v = dvt / dvt_exact - 1
    err_w = spin[sliding] / dspin_exact - 1
    report("oblique sliding", e_max_error=np.max(np.abs(e - 1)),
           dvt_max_rel_error=np.max(np.abs(err_v)),
           domega_max_rel_error=np.max(np.abs(err_w)))
    assert np.all(np.abs(e - 1) < 1e-3)
    assert np.all(np.abs(err_v) < 1e-9)
    assert np.all(np.abs(err_w) < 0.01)


def test_oblique_matches_stick_slip_integration(oblique_rebounds):
    """All incidences: v_t' and r omega' match a stick/slip integration within 0.005 mu v_n.

    The reference integrates the same single-contact law with events (oblique_reference); the
    explicit step places each stick/slip switch within one step (t_c/500), measured 0.0015 mu v_n.
    v_n' within 1e-3."""
    angles, vt0, v, spin = oblique_rebounds
    errs_v, errs_w, errs_n = [], [], []
    for k, vt in enumerate(vt0):
        vt_ref, om_ref, vn_ref = oblique_reference(OBLIQUE_VN, vt, m=MASS, r=R, kn=OBLIQUE_KN,
                                                   ks=OBLIQUE_KS, mu=OBLIQUE_MU)
        scale = OBLIQUE_MU * OBLIQUE_VN
        errs_v.append((v[k, 0] - vt_ref) / scale)
        errs_w.append((spin[k] - om_ref) * R / scale)
        errs_n.append(v[k, 1] / vn_ref - 1)
    errs_v, errs_w, errs_n = map(np.abs, (errs_v, errs_w, errs_n))
    report("oblique vs integration", vt_max_error_over_mu_vn=errs_v.max(),
           r_omega_max_error_over_mu_vn=errs_w.max(), vn_max_rel_error=errs_n.max())
    for k, a in enumerate(angles):
        print(f"  {a:2d} deg: vt'={v[k, 0]: .5f} r*w'={spin[k] * R: .5f}  errors "
              f"{errs_v[k]:.2e} {errs_w[k]:.2e}")
    assert np.all(errs_v < 0.005)
    assert np.all(errs_w < 0.005)
    assert np.all(errs_n < 1e-3)


def test_oblique_reference_limits():
    """The reference integration gives the sliding closed form (1e-6), nears rigid sticking (4 %).

    With a 1e4 x stiffer tangential spring v_t' tends to (2/3) v_t; the spring's leftover
    oscillation impulse shrinks only as Ks^-1/2 (about 2 % here), hence 4 %."""
    vt = 3.0 * OBLIQUE_VN
    vt_ref, _, vn_ref = oblique_reference(OBLIQUE_VN, vt, m=MASS, r=R, kn=OBLIQUE_KN,
                                          ks=OBLIQUE_KS, mu=OBLIQUE_MU)
    assert vn_ref == pytest.approx(OBLIQUE_VN, rel=1e-6)
    assert vt - vt_ref == pytest.approx(2 * OBLIQUE_MU * OBLIQUE_VN, rel=1e-6)
    vt = 0.1 * OBLIQUE_VN
    vt_ref, _om_ref, _ = oblique_reference(OBLIQUE_VN, vt, m=MASS, r=R, kn=OBLIQUE_KN,
                                          ks=1e4 * OBLIQUE_KN, mu=OBLIQUE_MU)
    assert vt_ref == pytest.approx(2 / 3 * vt, rel=0.04)


# ---- 5. clumps ----------------------------------------------------------------------------
SQUARE = 0.04  # side of the square clump [m]


def square_clump(n=5):
    """A square of side SQUARE meshed into n x n cells, each a disc of the cell's area at the cell's
    centroid (the paper's construction); exact mass and inertia of the square."""
    h = SQUARE / n
    c = (np.arange(n) - (n - 1) / 2) * h
    offset = np.array([(x, y) for y in c for x in c])
    radius = np.full(n * n, h / math.sqrt(math.pi))
    return offset, radius, RHO * SQUARE ** 2, RHO * SQUARE ** 4 / 6


@pytest.fixture(scope="module", params=["lattice", "polygon"])
def clump_sim(request):
    """One clump in a frictionless 1 m box, spinning at 250 rad/s: the 5 x 5 square above, or a
    random hexagon of 20 mm circumscribed diameter meshed by taichidem.sample at h = 3 mm."""
    b = WorldBuilder(materials=(FRICTIONLESS,), walls=box_walls(1.0, 1.0))
    pose = dict(position=(0.5, 0.5), angle=0.3, velocity=(0.3, -0.2), spin=250.0)
    if request.param == "lattice":
        offset, radius, mass, inertia = square_clump()
        b.add_body(disc_offset=offset, disc_radius=radius, mass=mass, inertia=inertia, **pose)
    else:
        from taichidem.sample import clump_from_polygon, random_polygon
        clump = clump_from_polygon(random_polygon(6, 0.01, np.random.default_rng(5)),
                                          0.003)
        b.add_clump(clump, **pose)
    s = Simulation(b.finalize(), safety=0.1)
    assert s.effects.clumps and not s.effects.friction
    assert s.world.disc_count >= 20
    return s


@pytest.mark.slow
def test_clump_free_flight_is_rigid_and_conserves_momentum(clump_sim):
    """A spinning 20+-disc clump in free flight: momenta conserved, rigid to 1e-12 (round-off).

    Linear momentum and spin exactly constant (no force acts); angular momentum within the
    round-off of the position updates, steps x eps x m |x| |v|; pairwise disc distances within
    1e-12 relative, after more than a full turn."""
    s = clump_sim
    reset(s)
    w = s.world
    m, inertia = float(w.desc.body_mass[0]), float(w.desc.body_inertia[0])
    x0 = w.desc.body_position[0]

    def momenta():  # angular momentum about the start point (smaller terms, less round-off)
        x, v = w.state()["body_position"][0] - x0, w.state()["body_velocity"][0]
        return m * v, inertia * w.state()["body_spin"][0] + m * (x[0] * v[1] - x[1] * v[0])

    def distances():
        p = w.state()["disc_position"]
        iu = np.triu_indices(p.shape[0], 1)
        return np.linalg.norm(p[:, None] - p[None], axis=2)[iu]

    p0, l0 = momenta()
    d0 = distances()
    off = w.desc.disc_offset
    d_exact = np.linalg.norm(off[:, None] - off[None], axis=2)[np.triu_indices(off.shape[0], 1)]
    turn_steps = int(2 * math.pi / (abs(w.desc.body_spin[0]) * s.dt)) + 1
    s.run(turn_steps + 200)  # more than one full turn
    p1, l1 = momenta()
    d1 = distances()
    turned = float(w.state()["body_angle"][0] - w.desc.body_angle[0])
    report("clump free flight", turns=turned / (2 * math.pi),
           p_rel=np.max(np.abs(p1 - p0)) / np.linalg.norm(p0),
           L_rel=abs(l1 - l0) / abs(l0), dist_rel=np.max(np.abs(d1 - d0) / d0))
    assert abs(turned) > 2 * math.pi
    assert s.contacts().disc_i.size == 0 and s.wall_contacts().disc.size == 0
    assert np.array_equal(p1, p0)
    assert w.state()["body_spin"][0] == w.desc.body_spin[0]
    x1 = w.state()["body_position"][0]
    assert abs(l1 - l0) <= (turn_steps + 200) * np.finfo(float).eps * m * np.linalg.norm(x1) \
        * np.linalg.norm(p0 / m)
    assert np.max(np.abs(d1 - d0) / d0) < 1e-12
    assert np.max(np.abs(d1 - d_exact) / d_exact) < 1e-12


def test_clump_wall_impact_conserves_energy(clump_sim):
    """Frictionless undamped off-centre clump-wall impact: total energy conserved within 0.5 %.

    A tilted clump hits the bottom wall at a corner (its spin changes); kinetic + elastic energy
    (Simulation.energy) after the impact against before; the leapfrog's loss is O((w dt)^2)."""
    s = clump_sim
    w = s.world
    angle = 0.4
    c, sn = math.cos(angle), math.sin(angle)
    off = w.desc.disc_offset
    lowest = float(np.min(sn * off[:, 0] + c * off[:, 1] - w.desc.disc_radius))
    y0 = -lowest + 1e-4
    w.set_state(dict(body_position=np.array([[0.5, y0]]), body_angle=np.array([angle]),
                     body_velocity=np.array([[0.2, -0.5]]), body_spin=np.array([1.0])))
    s.rebuild()
    e0 = s.energy().total
    worst = 0.0
    touched = False
    for _ in range(150):
        s.run(10)
        en = s.energy()
        worst = max(worst, abs(en.total / e0 - 1))
        touched |= s.wall_contacts().disc.size > 0
    e1 = s.energy()
    spin1 = float(w.state()["body_spin"][0])
    report("clump impact", energy_rel_error_after=e1.total / e0 - 1, worst_during=worst,
           spin_change=spin1 - 1.0)
    assert touched and s.wall_contacts().disc.size == 0 and e1.elastic == 0.0
    assert w.state()["body_velocity"][0, 1] > 0  # bounced
    assert abs(spin1 - 1.0) > 1.0  # the off-centre impact changed the spin
    assert abs(e1.total / e0 - 1) < 0.005


@pytest.mark.slow
def test_frictional_clump_collision_conserves_momentum():
    """Frictional off-centre clump-clump collision: linear and angular momentum kept to 1e-12.

    Leapfrog conserves both exactly for pair forces applied at one point; the two sides compute
    each pair to round-off. Checked at every sample, during and after the contact, relative to
    the size of the terms summed."""
    offset, radius, mass, inertia = square_clump()
    b = WorldBuilder(materials=(Material(density=RHO, kn=1e8, ks=1e8, friction=0.5),),
                     walls=box_walls(1.0, 1.0))
    b.add_body(disc_offset=offset, disc_radius=radius, mass=mass, inertia=inertia,
               position=(0.465, 0.5), angle=0.2, velocity=(0.5, 0.0), spin=5.0)
    b.add_body(disc_offset=offset, disc_radius=radius, mass=mass, inertia=inertia,
               position=(0.535, 0.515), angle=-0.5, velocity=(-0.5, 0.1), spin=-3.0)
    s = Simulation(b.finalize(), safety=0.3)
    w = s.world
    assert w.effects.clumps and w.effects.friction

    def momenta():
        x, v, om = w.state()["body_position"], w.state()["body_velocity"], w.state()["body_spin"]
        p = mass * v.sum(axis=0)
        ang = float(np.sum(inertia * om + mass * (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0])))
        return p, ang

    p0, l0 = momenta()
    scale_p = mass * 0.5                        # the momentum of one clump
    scale_l = mass * 0.5 * 0.5 + inertia * 5.0  # the size of the terms summed into L
    worst_p = worst_l = max_shear = 0.0
    contact_samples = 0
    for _ in range(300):
        s.run(5)
        c = s.contacts()
        if c.disc_i.size:
            contact_samples += 1
            max_shear = max(max_shear, float(np.max(np.abs(c.shear_force))))
        p, ang = momenta()
        worst_p = max(worst_p, float(np.max(np.abs(p - p0))) / scale_p)
        worst_l = max(worst_l, abs(ang - l0) / scale_l)
    spin = w.state()["body_spin"]
    report("clump collision", contact_samples=contact_samples, p_rel=worst_p, L_rel=worst_l,
           max_shear=max_shear, spin_after=spin[0])
    assert contact_samples >= 2 and max_shear > 0
    assert s.contacts().disc_i.size == 0  # separated again
    assert abs(spin[0] - 5.0) > 0.5  # the impact changed the spins
    assert worst_p < 1e-12
    assert worst_l < 1e-12


# ---- 6. incline ---------------------------------------------------------------------------
INCLINE_DEG = 20.0
INCLINE_MU = (0.3, 0.2, 0.1)  # tan 20 deg = 0.364: 3 mu = 0.9, 0.6 (roll), 0.3 (slide)


@pytest.fixture(scope="module")
def incline_run():
    """Three discs of different friction resting on the bottom wall (wall friction 1, so mu is
    the disc's), gravity tilted by 20 deg; velocity and spin sampled for 0.06 s."""
    th = math.radians(INCLINE_DEG)
    mats = tuple(Material(density=RHO, kn=1e8, ks=1e8, friction=mu) for mu in INCLINE_MU)
    walls = box_walls(1.0, 0.2, kn_lateral=1e8, kn_platen=1e8, ks=1e8, friction=1.0)
    b = WorldBuilder(materials=mats, walls=walls)
    sink = MASS * G * math.cos(th) / series(1e8, 1e8)  # equilibrium overlap: no normal bounce
    for k in range(len(mats)):
        b.add_disc(radius=R, position=(0.1 + 0.3 * k, R - sink), material=k)
    s = Simulation(b.finalize(gravity=(G * math.sin(th), -G * math.cos(th))), safety=0.2)
    w = s.world
    t, v, om = [], [], []
    for _ in range(int(0.06 / s.dt / 10)):
        s.run(10)
        t.append(s.time)
        v.append(w.state()["body_velocity"][:, 0])
        om.append(w.state()["body_spin"])
    # Slip of the contact point, integral of (v + omega r) dt: leapfrog moves x and angle by
    # exactly v dt and omega dt, so it is the change of x + r * angle.
    travel = w.state()["body_position"][:, 0] - w.desc.body_position[:, 0]
    slip = travel + R * (w.state()["body_angle"] - w.desc.body_angle)
    return th, np.array(t), np.array(v), np.array(om), travel, slip


def _slope(t, y):
    half = t.size // 2  # second half: the start-up oscillation of the shear spring is over
    return np.polyfit(t[half:], y[half:], 1)[0]


@pytest.mark.slow
def test_incline_rolls_without_slip(incline_run):
    """tan(theta) <= 3 mu: rolls, a = (2/3) g sin(theta) within 1 %, slip < 1e-4 of distance rolled.

    docs/physics.md. mu = 0.2 also checks the start: the undamped shear spring overshoots to
    (2/3) m g sin(theta) > mu Fn, so the disc micro-slips at first, then rolls."""
    th, t, v, _om, travel, slip_distance = incline_run
    for k, mu in enumerate(INCLINE_MU):
        if math.tan(th) > 3 * mu:
            continue
        a = _slope(t, v[:, k])
        a_exact = 2 / 3 * G * math.sin(th)
        slip = abs(slip_distance[k]) / travel[k]
        report(f"incline roll mu={mu}", a_rel_error=a / a_exact - 1, slip_over_travel=slip)
        assert abs(a / a_exact - 1) < 0.01
        assert slip < 1e-4


def test_incline_slides(incline_run):
    """tan(theta) > 3 mu: slides, a = g (sin - mu cos) and alpha = 2 mu g cos / r within 1 %.

    docs/physics.md; the slope is fitted over the second half of 0.06 s."""
    th, t, v, om, travel, slip_distance = incline_run
    k = INCLINE_MU.index(0.1)
    mu = INCLINE_MU[k]
    assert math.tan(th) > 3 * mu
    a = _slope(t, v[:, k])
    alpha = _slope(t, om[:, k])
    a_exact = G * (math.sin(th) - mu * math.cos(th))
    alpha_exact = -2 * mu * G * math.cos(th) / R
    report(f"incline slide mu={mu}", a_rel_error=a / a_exact - 1,
           alpha_rel_error=alpha / alpha_exact - 1,
           slip_over_travel=slip_distance[k] / travel[k])
    assert slip_distance[k] / travel[k] > 0.1
    assert abs(a / a_exact - 1) < 0.01
    assert abs(alpha / alpha_exact - 1) < 0.01


# ---- 7. broad phase -------------------------------------------------------------------------
BROAD_BOX, BROAD_RMAX, BROAD_DISCS, BROAD_CLUMPS = 0.12, 0.005, 700, 8


def broad_phase_packing(seed):
    """A random packing in a 0.12 m box: radii log-uniform 0.5-5 mm (1:10, the largest exactly
    5 mm), overlaps up to half the smaller radius, random velocities; the 8 largest discs are
    replaced by clumps of three overlapping discs inside them. Same body/disc structure for
    every seed (clumps first), so one compiled world serves every seed."""
    rng = np.random.default_rng(seed)
    pos, rad = random_discs(rng, BROAD_DISCS, BROAD_BOX, 0.1 * BROAD_RMAX, BROAD_RMAX,
                            max_overlap=0.5, first_radius=BROAD_RMAX)
    assert rad.size == BROAD_DISCS
    order = np.argsort(-rad, kind="stable")
    b = WorldBuilder(materials=(Material(density=RHO, kn=1e6, ks=1e6, friction=0.3),),
                     walls=box_walls(BROAD_BOX, BROAD_BOX, kn_lateral=1e6, kn_platen=1e6))
    for rank, k in enumerate(order):
        vel = tuple(rng.normal(0.0, 0.3, 2))
        if rank < BROAD_CLUMPS:
            rr = 0.5 * rad[k]
            ang = rng.uniform(0, 2 * math.pi)
            off = rr * np.array([[math.cos(ang + q), math.sin(ang + q)] for q in (0.0, 2.1, 4.2)])
            m = 3 * RHO * math.pi * rr ** 2
            b.add_body(disc_offset=off, disc_radius=[rr] * 3, mass=m, inertia=1.5 * m * rr ** 2,
                       position=pos[k], velocity=vel, spin=rng.normal(0.0, 30.0))
        else:
            b.add_disc(radius=rad[k], position=pos[k], velocity=vel)
    return b.finalize()


@pytest.fixture(scope="module")
def broad_phase_sim():
    s = Simulation(broad_phase_packing(1), safety=0.3, max_overlap=None)
    assert s.effects.clumps and s.effects.friction
    return s


def load_packing(sim, desc):
    """A sim on another packing, in the slot of the one given (which is destroyed)."""
    sim.world.destroy()
    return Simulation(desc, safety=0.3, max_overlap=None)


def brute_force_pairs(w):
    p = w.state()["disc_position"]
    r = w.radius_np.copy()
    body = w.desc.disc_body
    i, j = np.triu_indices(r.size, 1)
    d = np.linalg.norm(p[j] - p[i], axis=1)
    hit = (d < r[i] + r[j]) & (body[i] != body[j])
    return pair_set(i[hit], j[hit])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_broad_phase_equals_brute_force(broad_phase_sim, seed):
    """contacts() equals the brute-force contact set exactly; same-body pairs never appear.

    Random packings with size ratio 1:10 and clumps, at the start and after motion through
    several rebuilds; same-body pairs are absent even from the neighbour rows."""
    s = load_packing(broad_phase_sim, broad_phase_packing(seed))
    w = s.world
    body = w.desc.disc_body
    rebuilds0 = s.rebuild_count
    for check in range(6):
        c = s.contacts()
        got = pair_set(c.disc_i, c.disc_j)
        assert len(got) == c.disc_i.size  # each pair once
        assert got == brute_force_pairs(w)
        assert np.all(c.body_i != c.body_j)
        start, rows, _ = s.neighbor_rows()
        owner = np.repeat(np.arange(w.disc_count), np.diff(start))
        assert np.all(body[rows] != body[owner])
        if check == 0:
            first = len(got)
        s.run(80)
    report(f"broad phase seed {seed}", discs=w.disc_count, contacts_first=first,
           contacts_last=len(got), rebuilds=s.rebuild_count - rebuilds0)
    assert first > 100
    assert s.rebuild_count - rebuilds0 >= 3


# ---- 8. contact history across rebuilds --------------------------------------------------
@pytest.mark.slow
def test_shear_history_survives_rebuilds():
    """Shear history survives rebuilds and a reallocation: each step adds Ks u dt within 1e-3.

    Two contacts of one disc are sheared at u = 1 mm/s while the three discs travel together at
    1.2 m/s (skin 0.2 mm: a rebuild every ~9 steps); half way, 1024 far-away discs grow so that
    the list outgrows its capacity. 1e-3 covers the drift of u; a lost or swapped history would jump
    by the whole force, up to 300 increments."""
    b = WorldBuilder(materials=(Material(density=RHO, kn=1e8, ks=1e8, friction=0.5),),
                     walls=box_walls(1.0, 1.0))
    heavy = RHO * 1e9  # 1e9 x heavier: the contact forces change the velocities by < 1e-5 u
    V, u, ov = np.array([1.0, 0.7]), 1e-3, 1e-4
    a = b.add_disc(radius=R, position=(0.3, 0.3), density=heavy, velocity=tuple(V))
    bb = b.add_disc(radius=R, position=(0.3 + 2 * R - ov, 0.3), density=heavy,
                    velocity=tuple(V + [0.0, u]))
    cc = b.add_disc(radius=R, position=(0.3, 0.3 - 2 * R + ov), density=heavy,
                    velocity=tuple(V + [u, 0.0]))
    for k in range(1024):  # bystanders, 6 mm apart, first 2 mm in radius (no contacts)
        b.add_disc(radius=0.002, position=(0.6 + 0.006 * (k % 32), 0.6 + 0.006 * (k // 32)),
                   density=heavy)
    dt = 1e-5
    s = Simulation(b.finalize(), dt=dt, skin=2e-4)
    w = s.world
    capacity0 = s.neighbor_capacity
    ks = series(1e8, 1e8)
    hist = {(a, bb): [], (a, cc): []}
    rebuild_steps = []
    for step in range(300):
        if step == 150:  # the bystanders grow to 10 mm: about 35 neighbours each
            radius = w.desc.disc_radius.copy()
            radius[3:] = R
            w.set_disc_radius(radius)
            s.rebuild()
            assert s.neighbor_capacity > capacity0
        n0 = s.rebuild_count
        s.run(1)
        if s.rebuild_count > n0:
            rebuild_steps.append(step)
        c = s.contacts()
        pairs = {(int(i), int(j)): f for i, j, f in zip(c.disc_i, c.disc_j, c.shear_force)}
        for key in hist:
            hist[key].append(pairs[key])
    expected = ks * u * dt
    worst = 0.0
    for key, f in hist.items():
        inc = np.diff(np.array(f))
        worst = max(worst, float(np.max(np.abs(inc / expected - 1))))
        assert np.all(np.abs(inc / expected - 1) < 1e-3), key
        assert f[-1] > 200 * expected
    report("history", rebuilds=len(rebuild_steps), increment_max_rel_dev=worst, shear_end=f[-1],
           capacity_growth=s.neighbor_capacity / capacity0)
    assert len(rebuild_steps) >= 20


# ---- 9. compile-time effects ----------------------------------------------------------------
def test_plain_world_has_every_effect_off(head_on):
    """A disc-only, frictionless, undamped, gravity-free world switches every effect off."""
    assert head_on.effects.names_on() == []


def test_effects_off_code_is_not_run(head_on):
    """With every effect off, NaN in every effect's inputs leaves the trajectory bitwise identical.

    Gravity, damping, spin, angle, inertia, disc offsets, torques and shear history are poisoned:
    the compiled step never reads them (a disc-disc and two disc-wall impacts, rebuilds), and
    never writes them either."""
    s, w = head_on, head_on.world
    reset(s)
    s.run(600)
    clean = (w.state()["body_position"], w.state()["body_velocity"], s.wall_loads().box_force)
    reset(s)
    nan = float("nan")
    f = w.slot
    f.gravity[None] = [nan, nan]
    f.local_damping[None] = nan
    f.zeta_s[None] = nan
    f.neighbor_shear.fill(nan)
    f.wall_slots.shear.fill(nan)
    f.disc_torque.fill(nan)
    f.disc_offset.fill(nan)
    f.body_spin.fill(nan)
    f.body_angle.fill(nan)
    f.body_inertia.fill(nan)
    try:
        r0 = s.rebuild_count
        s.run(600)
        poisoned = (w.state()["body_position"], w.state()["body_velocity"], s.wall_loads().box_force)
        assert s.rebuild_count - r0 >= 1
        for a, b in zip(clean, poisoned):
            assert np.array_equal(a, b)
        for field in (f.body_spin, f.body_angle, f.disc_torque, f.neighbor_shear):
            assert np.all(np.isnan(field.to_numpy()))
    finally:
        f.gravity[None] = [0.0, 0.0]
        f.local_damping[None] = 0.0
        f.zeta_s[None] = 0.0
        w._upload_static(w.desc)
        f.disc_torque.fill(0.0)
        reset(s)


@pytest.mark.slow
def test_gravity_changes_only_vertical_motion(head_on):
    """Gravity on changes only vertical motion: x bitwise equal, v_y = -g t within 1e-12.

    Head-on world: the pair and the disc hitting the lateral wall have contacts along x only; the
    disc falling on the platen keeps its x too."""
    s0 = head_on
    reset(s0)
    s0.run(250)
    desc = s0.world.desc.with_options(gravity=(0.0, -G))
    s1 = Simulation(desc, dt=s0.dt)
    assert s1.effects.names_on() == ["gravity"]
    s1.run(250)
    p0, p1 = s0.world.state()["body_position"], s1.world.state()["body_position"]
    v0, v1 = s0.world.state()["body_velocity"], s1.world.state()["body_velocity"]
    assert np.array_equal(p0[:, 0], p1[:, 0]) and np.array_equal(v0[:, 0], v1[:, 0])
    free_y = [0, 1, 3]
    assert np.allclose(v1[free_y, 1], -G * 250 * s0.dt, rtol=1e-12, atol=0)
    assert np.all(p1[free_y, 1] < p0[free_y, 1])
    assert v1[2, 1] != v0[2, 1]


@pytest.mark.slow
def test_friction_changes_nothing_head_on(head_on):
    """Friction on changes nothing in normal impacts: positions and velocities bitwise equal.

    Head-on world (walls frictionless): no spin and zero shear force either."""
    s0 = head_on
    reset(s0)
    mat = Material(density=RHO, kn=1e8, ks=1e8, friction=0.5)
    s1 = Simulation(s0.world.desc.with_options(materials=(mat,)), dt=s0.dt)
    assert set(s1.effects.names_on()) == {"friction", "rotation"}
    for _ in range(5):
        s0.run(10)
        s1.run(10)
        c = s1.contacts()
        assert np.all(c.shear_force == 0.0)
    s0.run(200)
    s1.run(200)
    assert np.array_equal(s0.world.state()["body_position"], s1.world.state()["body_position"])
    assert np.array_equal(s0.world.state()["body_velocity"], s1.world.state()["body_velocity"])
    assert np.all(s1.world.state()["body_spin"] == 0.0)


# ---- 10. reproducibility -------------------------------------------------------------------
@pytest.mark.slow
def test_bitwise_reproducible_across_thread_counts(tmp_path):
    """Every launch mode gives bitwise the same state on 1 and 2 threads (600 steps with
    rebuilds: no float atomics, fixed-order sums, docs/physics.md), and the modes agree to
    rounding over a few steps: they differ only in the order a disc's contact forces are summed
    (the serial and parts steps sum each pair once, half list; the parallel step from both
    sides; the parts step splits the world in 2 parts whatever the thread count).

    324 discs, every effect on. The modes are compared after 10 steps, before the last-bit
    differences of the summation order grow (a frictional packing amplifies them by orders of
    magnitude over hundreds of steps, by an amount that depends on the trajectory): measured
    2.7e-15 of an element's value at most (AMD EPYC), checked at 1e-12 (a mode that computed
    another force would differ by far more). The bytes of each mode on a clump sample are
    golden runs (tests/golden, the clump-steps case)."""
    script = Path(__file__).with_name("_repro_run.py")

    def run(threads, steps, *early):
        out = tmp_path / f"state_{threads}_{steps}.npy"
        proc = subprocess.run([sys.executable, str(script), str(threads), str(out), str(steps), *early],
                              capture_output=True, text=True, timeout=180)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return np.load(out)

    one, two = run(1, 600, "10"), run(2, 600, "10")
    assert np.all(one[:, -1] >= 3)  # rebuild count: the list was rebuilt during the run
    assert np.all(np.isfinite(one))
    assert np.array_equal(one, two)  # every mode, 1 thread against 2 (and after 10 steps too)
    short = np.load(tmp_path / "state_1_600.early.npy")
    assert np.array_equal(short, np.load(tmp_path / "state_2_600.early.npy"))
    scale = np.abs(short[0]).max()
    for k in (1, 2):
        np.testing.assert_allclose(short[k], short[0], rtol=1e-12, atol=1e-14 * scale)


# ---- 11. critical time step ------------------------------------------------------------------
@pytest.mark.slow
def test_critical_dt_guard(head_on):
    """dt above the critical step raises ValueError naming dt; allow_unstable_dt=True overrides.

    The critical step of a lone disc is sqrt(m / K_max) to 1e-12, K_max its stiffest contact."""
    s = head_on
    reset(s)
    kmax = series(1e8, 3e8)  # the stiffest contact a disc can form: with the platen
    assert s.critical_dt() == pytest.approx(math.sqrt(MASS / kmax), rel=1e-12)
    crit = s.dt_critical
    with pytest.raises(ValueError, match="dt"):
        Simulation(s.world.desc, dt=2 * crit)
    s2 = Simulation(s.world.desc, dt=2 * crit, allow_unstable_dt=True)
    assert s2.dt == 2 * crit
    s2.destroy()
