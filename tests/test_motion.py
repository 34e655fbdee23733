"""Motion as a function of time (taichidem.scene.motion, taichidem.engine.motion): segment walls
and held bodies follow the closed form of their functions step after step, a checkpoint
continues them bit for bit, a scene without them compiles none of it, and bad motions are
refused naming the parameter."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import taichidem as td
from taichidem.scene.motion import Motion, Sine, Table

DT = 2.0e-5
R = 0.01


def _scene(wall=None, *, body_motion=None):
    """A 1 m box, one free disc at rest far from everything, a held disc (moved by
    ``body_motion``, else at rest) and a segment wall ``wall`` (else a still one): every scene
    of these tests is one kind, compiled once."""
    b = td.WorldBuilder(materials=[td.Material()], walls=td.box_walls(1.0, 1.0))
    b.add_disc(radius=R, position=(0.9, 0.9))
    b.add_disc(radius=R, position=(0.3, 0.5), kinematic=True, motion=body_motion)
    return b.finalize(segment_walls=(wall if wall is not None else _wall(),), effects={"rotation": True})


def _wall(**motion):
    return td.SegmentWall(points=((0.1, 0.2), (0.5, 0.2)), **motion)


def _observed(desc, steps, every):
    """(time, wall pivot, wall angle, held body position, held body angle) every ``every`` steps."""
    rows = []

    def look(sim):
        seg = sim.wall_loads().segment_walls
        bodies = sim.bodies()
        rows.append((sim.time, seg.pivot[0].copy(), float(seg.angle[0]),
                     bodies.position[-1].copy(), float(bodies.angle[-1])))
    with td.Simulation(desc, dt=DT) as sim:
        sim.run(steps, observe=look, every=every)
    return rows


@pytest.mark.slow
def test_sine_displacement_of_a_wall_follows_the_closed_form():
    """x(t) = 0.02 sin(2 pi 5 t), y(t) = 0.01 (1 - cos(2 pi 3 t)) by position over 13 000 steps:
    the pivot at every observation is the closed form within 1e-12 m (no drift with steps)."""
    x, y = Sine(0.02, 5.0), Sine(-0.01, 3.0, math.pi / 2, 0.01)
    rows = _observed(_scene(_wall(displacement=(x, y))), 13_000, 1000)
    p0 = np.array([0.3, 0.2])
    for t, pivot, angle, _, _ in rows:
        want = p0 + [x.value(t), y.value(t)]
        assert np.abs(pivot - want).max() < 1e-12, (t, pivot, want)
        assert angle == 0.0


def test_velocity_table_and_sine_spin_integrate_exactly():
    """By velocity: vx a piecewise-linear table (ramp up, down through zero, hold), spin a sine;
    the pivot and angle are the integrals in closed form within 1e-12 (the table's pieces are
    integrated exactly, not by the step's rectangle rule)."""
    vx = Table((0.0, 0.1, 0.35, 0.5), (0.0, 0.4, -0.3, -0.3))
    spin = Sine(2.0, 1.5, 0.3, 0.5)
    rows = _observed(_scene(_wall(velocity=(vx, 0.0), spin=spin)), 30_000, 3000)
    for t, pivot, angle, _, _ in rows:
        assert abs(pivot[0] - (0.3 + vx.integral(t))) < 1e-12, (t, pivot[0], 0.3 + vx.integral(t))
        assert pivot[1] == 0.2
        assert abs(angle - spin.integral(t)) < 1e-12, (t, angle, spin.integral(t))


def test_held_body_follows_its_motion():
    """A held disc moved by position along x (a sine) and turned by a table of angles: its
    centre and angle are the closed form within 1e-12 at every observation; the free disc
    stays where it was."""
    x = Sine(0.05, 2.0)
    rot = Table((0.0, 0.4), (0.0, 1.2))
    rows = _observed(_scene(body_motion=Motion(displacement=(x, 0.0), rotation=rot)),
                     25_000, 2500)
    for t, _, _, pos, ang in rows:
        assert abs(pos[0] - (0.3 + x.value(t))) < 1e-12 and pos[1] == 0.5, (t, pos)
        assert abs(ang - rot.value(t)) < 1e-12, (t, ang, rot.value(t))


@pytest.mark.slow
def test_moving_wall_pushes_a_disc_at_its_prescribed_speed():
    """A flat wall moved up by a velocity table (0 -> 0.2 m/s over 0.05 s, then held) lifts a
    disc resting on it against no gravity: once the disc is carried, its speed is the wall's
    (the contact is a spring; at 0.2 m/s after the ramp the disc's mean speed over the last
    0.05 s is 0.2 m/s within 2 %)."""
    b = td.WorldBuilder(materials=[td.Material(kn=1e6, friction=0.0)], walls=td.box_walls(1.0, 1.0))
    b.add_disc(radius=R, position=(0.3, 0.2 + R))
    wall = _wall(velocity=(0.0, Table((0.0, 0.05), (0.0, 0.2))), kn=1e6)
    desc = b.finalize(segment_walls=(wall,), damping_normal=0.5)
    with td.Simulation(desc, dt=DT) as sim:
        sim.run(duration=0.15)
        y1, t1 = float(sim.bodies().position[0, 1]), sim.time
        sim.run(duration=0.05)
        y2, t2 = float(sim.bodies().position[0, 1]), sim.time
    assert abs((y2 - y1) / (t2 - t1) - 0.2) < 0.004


def test_checkpoint_continues_a_timed_motion_bit_for_bit(tmp_path):
    """Saved half way and loaded in a new simulation, the wall and the held body continue on
    the same bytes as a run that never stopped (the functions travel in the scene, the time in
    the state)."""
    desc = _scene(_wall(velocity=(Sine(0.1, 4.0), Table((0.0, 0.2), (0.0, -0.1)))),
                  body_motion=Motion(velocity=(0.0, Sine(0.2, 3.0)), spin=Table((0.0, 0.3), (1.0, -1.0))))
    with td.Simulation(desc, dt=DT) as sim:
        sim.run(3000)
        whole = (sim.wall_loads().segment_walls.pivot.copy(), sim.bodies().position.copy(), sim.bodies().angle.copy())
    with td.Simulation(desc, dt=DT) as sim:
        sim.run(1234)
        path = sim.save(tmp_path / "half.npz")
    with td.Simulation.load(path) as sim:
        sim.run(3000 - 1234)
        again = (sim.wall_loads().segment_walls.pivot, sim.bodies().position, sim.bodies().angle)
    for a, b in zip(whole, again, strict=True):
        assert np.array_equal(a, b)


def test_motion_is_compiled_only_where_a_function_of_time_is_given():
    """Plain numbers are the constant-velocity path (no 'motion' effect, the step unchanged);
    a function of time on a wall or a held body switches the effect on."""
    assert not _scene(_wall(velocity=(0.1, 0.0), spin=0.2)).effects().motion
    assert not _scene(body_motion=Motion(velocity=(0.1, 0.0))).effects().motion
    assert _scene(_wall(spin=Sine(1.0, 1.0))).effects().motion
    assert _scene(body_motion=Motion(displacement=(Sine(0.1, 1.0), 0.0))).effects().motion


def test_a_constant_motion_of_a_held_body_is_its_velocity():
    desc = _scene(body_motion=Motion(velocity=(0.25, -0.5)))
    assert desc.body_velocity[-1].tolist() == [0.25, -0.5]


@pytest.mark.parametrize("make, words", [
    (lambda: _wall(velocity=(lambda t: t, 0.0)), "Python function"),
    (lambda: _wall(displacement=(Sine(0.1, 1.0, 0.5), 0.0)), "at t = 0"),
    (lambda: _wall(displacement=(Sine(0.1, 1.0), 0.0), velocity=(0.1, 0.0)), "not both"),
    (lambda: Sine(0.1, 0.0), "Sine.frequency"),
    (lambda: Table((0.0, 0.2, 0.1), (0.0, 1.0, 2.0)), "increase strictly"),
    (lambda: Table((0.0, 1.0), (0.0,)), "same length"),
    (lambda: Table((0.0, math.nan), (0.0, 1.0)), "finite"),
    (lambda: td.SegmentWall(points=((0, 0), (1, 0)), servo_force=1.0, servo_direction=(0, 1),
                            velocity=(Sine(0.1, 1.0), 0.0)), "servo"),
    (lambda: _scene_free_with_motion(), "kinematic"),
])
def test_bad_motions_are_refused_naming_the_parameter(make, words):
    with pytest.raises(ValueError, match=words):
        make()


def _scene_free_with_motion():
    b = td.WorldBuilder(materials=[td.Material()], walls=td.box_walls(1.0, 1.0))
    b.add_disc(radius=R, position=(0.5, 0.5), motion=Motion(velocity=(Sine(0.1, 1.0), 0.0)))


def test_set_motion_of_a_timed_mover_is_refused():
    """A timed wall or body is driven by its function: setting its velocity between runs would
    be overwritten at the next step, so it is refused (and nothing changes)."""
    desc = _scene(_wall(spin=Sine(1.0, 1.0)), body_motion=Motion(velocity=(Sine(0.1, 1.0), 0.0)))
    with td.Simulation(desc, dt=DT) as sim:
        with pytest.raises(ValueError, match="function of time"):
            sim.set_body_motion([1], velocity=(0.0, 0.0))
        with pytest.raises(ValueError, match="function of time"):
            sim.set_segment_motion(spin=[0.0])
        sim.set_body_motion([0], velocity=(0.0, 0.1))   # the free disc may be set
        with pytest.raises(ValueError, match="function of time; a servo"):
            sim.set_segment_servo(0, force=10.0, direction=(0.0, 1.0), speed=0.5)


finite = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(times=st.lists(finite, min_size=0, max_size=6), values=st.lists(finite, min_size=0, max_size=6))
def test_tables_are_valid_or_one_value_error(times, values):
    """Any lists of floats make a Table that integrates to finite numbers, or a ValueError."""
    try:
        tab = Table(tuple(times), tuple(values))
    except ValueError as exc:
        assert "Table" in str(exc)
        return
    assert len(tab.times) == len(tab.values) >= 1
    assert all(b > a for a, b in zip(tab.times, tab.times[1:], strict=False))
    big = np.abs(np.array(tab.times + tab.values)).max()
    if big < 1e100:
        assert np.isfinite(tab.integral(abs(tab.times[-1]) + 1.0))


@settings(max_examples=100, deadline=None)
@given(a=finite, f=finite, ph=finite, off=finite)
def test_sines_are_valid_or_one_value_error(a, f, ph, off):
    try:
        s = Sine(a, f, ph, off)
    except ValueError as exc:
        assert "Sine." in str(exc)
        return
    assert s.frequency > 0 and all(map(math.isfinite, (s.amplitude, s.phase, s.offset)))


def test_motions_round_trip_through_their_dicts():
    for m in (Motion(velocity=(Sine(0.1, 2.0, 0.3, 0.05), 0.5), spin=Table((0.0, 1.0), (0.0, 2.0))),
              Motion(displacement=(0.0, Table((0.0, 1.0), (0.0, 0.3))), rotation=Sine(0.2, 1.0))):
        assert Motion.from_dict(m.as_dict()) == m


def test_a_table_starting_before_zero_integrates_from_zero():
    """Knots at -1 s and 1 s (v from 0 to 2 m/s): v(t) = 1 + t, so the integral from 0 is
    t + t^2 / 2 (0.625 at 0.5 s, 0 at 0, -0.375 at -0.5 s), and past the last knot it grows at 2."""
    tab = Table((-1.0, 1.0), (0.0, 2.0))
    for t, want in ((0.0, 0.0), (0.5, 0.625), (-0.5, -0.375), (1.0, 1.5), (2.0, 3.5)):
        assert tab.integral(t) == pytest.approx(want, abs=1e-15), t
