"""Rolling resistance (docs/physics.md, "Rolling resistance"): the elastic-plastic rolling
spring of PFC's rrlinear / Ai et al.'s type C model against known answers - a disc on a slope
stays for tan(theta) <= mu_r and rolls above; a disc rolling on a flat wall with its moment
fully mobilised decelerates at (2/3) mu_r g, stops after 3 v0^2 / (4 mu_r g), and loses its
kinetic energy to the rolling moment's work; small rocking has the period 2 pi sqrt(I_eff /
k_r); mu_r = 0 is bitwise the law compiled out; the rolling springs survive a checkpoint."""
import dataclasses
import math

import numpy as np
import pytest

import taichidem as td

G = 9.81
R = 0.01
KN = 1e7


def _disc_on_floor(mu_r, *, rolling_stiffness=None, friction=0.9, wall_mu_r=None, tilt=None):
    """One disc resting on the floor of a 1 m box (or on a segment tilted by ``tilt``)."""
    mat = td.Material(density=2650.0, kn=KN, ks=KN, friction=friction, rolling_friction=mu_r,
                      rolling_stiffness=rolling_stiffness)
    wall_mu = mu_r if wall_mu_r is None else wall_mu_r
    walls = tuple(td.Wall(p, kn=KN, ks=KN, friction=friction, rolling_friction=wall_mu)
                  for p in (0.0, 1.0, 0.0, 1.0))
    b = td.WorldBuilder(materials=[mat], walls=walls)
    m = 2650.0 * math.pi * R * R
    delta = m * G / (KN / 2)   # the static overlap on the floor (kn in series)
    seg = ()
    if tilt is None:
        b.add_disc(radius=R, position=(0.5, R - delta))
    else:
        c, s = math.cos(tilt), math.sin(tilt)
        p0 = np.array([0.1, 0.1 + 0.8 * s])
        seg = (td.SegmentWall(points=[tuple(p0), (0.1 + 0.8 * c, 0.1)], kn=KN, ks=KN, friction=friction,
                              rolling_friction=wall_mu),)
        mid = p0 + 0.4 * np.array([c, -s])
        b.add_disc(radius=R, position=tuple(mid + (R - delta * c) * np.array([s, c])))
    return b.finalize(gravity=(0.0, -G), segment_walls=seg), m


@pytest.mark.slow
@pytest.mark.parametrize("ratio, rolls", [(0.7, False), (1.4, True)])
def test_a_disc_on_a_slope_stays_below_mu_r_and_rolls_above(ratio, rolls):
    """tan(theta) = ratio x mu_r: at rest (it settles within 1 % of a radius) for ratio < 1, and
    rolling above, down the slope at (2/3) g cos(theta) (tan(theta) - mu_r) (the moment fully
    mobilised; 5 % over 0.3 s); sliding friction 0.9 keeps it from sliding in both."""
    mu_r, t = 0.1, 0.3
    theta = math.atan(ratio * mu_r)
    desc, _ = _disc_on_floor(mu_r, tilt=theta)
    with td.Simulation(desc) as sim:
        x0 = sim.bodies().position[0].copy()
        sim.run(duration=t)
        travel = float(np.hypot(*(sim.bodies().position[0] - x0)))
    if rolls:
        a = 2 / 3 * G * math.cos(theta) * (math.tan(theta) - mu_r)
        assert travel == pytest.approx(0.5 * a * t * t, rel=0.05)
    else:
        assert travel < 0.01 * R


def test_rolling_on_a_flat_wall_decelerates_at_two_thirds_mu_r_g_and_stops_in_time():
    """Rolling at v0 = 0.2 m/s on the floor with mu_r = 0.1: the speed falls at (2/3) mu_r g
    (2 %), the disc stops after 3 v0^2 / (4 mu_r g) (3 %), and its kinetic energy goes to the
    rolling moment's work mu_r R F_n |delta theta| (2 %)."""
    mu_r, v0 = 0.1, 0.2
    desc, m = _disc_on_floor(mu_r)
    with td.Simulation(desc) as sim:
        sim.set_body_motion([0], velocity=(v0, 0.0), spin=-v0 / R)
        e0 = sim.energy()
        x0, th0 = float(sim.bodies().position[0, 0]), float(sim.bodies().angle[0])
        t_half = 0.5 * v0 / (2 / 3 * mu_r * G)
        sim.run(duration=t_half)
        v_half = float(sim.bodies().velocity[0, 0])
        sim.run(duration=1.5 * t_half)
        b = sim.bodies()
        x1, th1, v1 = float(b.position[0, 0]), float(b.angle[0]), float(b.velocity[0, 0])
        e1 = sim.energy()
    decel = (v0 - v_half) / t_half
    assert decel == pytest.approx(2 / 3 * mu_r * G, rel=0.02)
    assert abs(v1) < 0.01 * v0   # at rest
    assert x1 - x0 == pytest.approx(3 * v0 ** 2 / (4 * mu_r * G), rel=0.03)
    work = mu_r * R * m * G * abs(th1 - th0)
    lost = e0.kinetic - e1.kinetic
    assert lost == pytest.approx(work, rel=0.02)


def test_small_rocking_has_the_period_of_the_rolling_spring():
    """A disc on the floor set rocking (a small spin, rolling): its spin changes sign every half
    period of 2 pi sqrt(I_eff / k_r), I_eff = 3/2 m R^2 about the contact point
    (k_r = 1 % of k_s R^2, so the shear spring stays stiff beside it: the two-spring modes put
    it 0.2 % longer; mu_r large and the spin small: the moment stays below its cap), within 1 %."""
    kr = 0.01 * (KN / 2) * R * R
    desc, m = _disc_on_floor(50.0, rolling_stiffness=kr)
    period = 2 * math.pi * math.sqrt(1.5 * m * R * R / kr)
    with td.Simulation(desc) as sim:
        w0 = 0.01
        sim.set_body_motion([0], velocity=(-w0 * R, 0.0), spin=w0)
        times, spins = [], []
        while sim.time < 2.6 * period:
            sim.run(1)
            times.append(sim.time)
            spins.append(float(sim.bodies().spin[0]))
    t, s = np.array(times), np.array(spins)
    k = np.flatnonzero(np.sign(s[1:]) != np.sign(s[:-1]))
    crossing = t[k] - s[k] * (t[k + 1] - t[k]) / (s[k + 1] - s[k])   # linear between the steps
    assert len(crossing) >= 4
    measured = 2 * float(np.mean(np.diff(crossing)))
    assert measured == pytest.approx(period, rel=0.01)


def _pile(mu_r, forced=None):
    mat = td.Material(density=2650.0, kn=KN, ks=KN, friction=0.5, rolling_friction=mu_r)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(0.2, 0.2, kn_lateral=KN, kn_platen=KN))
    rng = np.random.default_rng(4)
    for k in range(60):   # rows out of line, so that the discs meet off-centre and turn
        b.add_disc(radius=float(rng.uniform(0.8, 1.2) * R * 0.5),
                   position=(0.02 + 0.017 * (k % 10) + rng.uniform(-0.003, 0.003), 0.02 + 0.017 * (k // 10)))
    return b.finalize(gravity=(0.0, -G), local_damping=0.3, effects=forced)


@pytest.mark.slow
def test_mu_r_zero_is_bitwise_the_law_compiled_out():
    """mu_r = 0 with the rolling law compiled in runs on the bytes of the run without it."""
    out = []
    for forced in (None, {"rolling": True}):
        desc = _pile(0.0, forced)
        assert desc.effects().rolling == bool(forced)
        with td.Simulation(desc, dt=5e-5) as sim:
            sim.run(12000)   # 0.6 s: the pile has fallen and is settling
            assert sim.contacts().contact_count > 60
            st = sim.world.state()
            out.append((st["body_position"], st["body_velocity"], st["body_spin"]))
    for a, b in zip(*out, strict=True):
        assert np.array_equal(a, b)


def test_rolling_springs_continue_bit_for_bit_through_a_checkpoint(tmp_path):
    """A pile with mu_r = 0.1 saved halfway goes on as the run that was not cut; its contacts
    carry rolling moments, capped at mu_r R_eff F_n."""
    desc = _pile(0.1)
    with td.Simulation(desc, dt=5e-5) as sim:
        sim.run(8000)
        path = sim.save(tmp_path / "roll.npz")
        sim.run(4000)
        want = sim.state_dict()
        c = sim.contacts()
        v = np.hypot(*sim.bodies().velocity.T)
    reff = desc.disc_radius[c.disc_i] * desc.disc_radius[c.disc_j] / (desc.disc_radius[c.disc_i]
                                                                       + desc.disc_radius[c.disc_j])
    assert np.any(c.rolling_moment != 0)
    # the last step capped each spring at the normal force of the positions it started from: the
    # overlap then was at most (|v_i| + |v_j|) dt larger than now (discs: leapfrog drift v dt)
    fn_step = c.normal_force + c.kn * (v[c.body_i] + v[c.body_j]) * 5e-5
    assert np.all(np.abs(c.rolling_moment) <= 0.1 * reff * fn_step * (1 + 1e-9) + 1e-15)
    with td.Simulation.load(path) as again:
        again.run(4000)
        got = again.state_dict()
    for key in ("body_position", "body_velocity", "body_spin", "list_roll", "segment_roll"):
        assert np.array_equal(got[key], want[key]), key


@pytest.mark.parametrize("kw, words", [
    (dict(rolling_friction=-0.1), "material.rolling_friction"),
    (dict(rolling_stiffness=0.0), "material.rolling_stiffness"),
    (dict(rolling_damping=1.5), "material.rolling_damping"),
    (dict(rolling_friction=float("nan")), "material.rolling_friction"),
])
def test_bad_rolling_settings_are_refused(kw, words):
    with pytest.raises(ValueError, match=words):
        td.Material(**kw)


def test_the_exports_carry_or_refuse_the_rolling_moments(tmp_path):
    """ParaView frames carry each contact's rolling moment; the LAMMPS deck gives pair granular's
    rolling sds with k_roll = k_s (in series) and mu_roll = mu_r (the cross-check is
    tests/test_export.py's); a given rolling stiffness or a rolling dashpot is refused with one
    line naming it."""
    meshio = pytest.importorskip("meshio")
    desc = _pile(0.1)
    with td.Simulation(desc, dt=5e-5) as sim:
        sim.run(8000)
        c = sim.contacts()
        files = td.save_vtk(tmp_path / "frame.vtu", sim)
        ex = td.write_lammps(tmp_path / "deck", sim, drop=("local_damping",))
        assert f"rolling sds {float(KN / 2)!r} 0.0 0.1 damping" in ex.deck.read_text()
    for kw in (dict(rolling_stiffness=1.0), dict(rolling_damping=0.3)):
        odd = desc.with_options(materials=(dataclasses.replace(desc.materials[0], **kw),))
        with td.Simulation(odd, dt=5e-5) as sim, \
                pytest.raises(ValueError, match=r"rolling resistance with a given rolling stiffness or a rolling "
                                                r"dashpot .*material\(s\) 0"):
            td.write_lammps(tmp_path / "deck2", sim, drop=("local_damping",))
    discs = meshio.read(files[0])
    np.testing.assert_array_equal(discs.cell_data["rolling_moment"][0], c.rolling_moment)
