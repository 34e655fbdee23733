"""A segment wall's force servo changed between runs (issue 24, item 4): the new target is held,
the change travels in a checkpoint, off stops the wall, bad settings are refused."""
import numpy as np
import pytest

import taichidem as td

WIDTH, TARGET, SPEED = 0.1, 1200.0, 0.05


def bed():
    """60 discs (e = 0.5) under a cap servoed down at 1200 N/m (the bed of tests/test_servo_damped.py)."""
    rng = np.random.default_rng(1)
    mat = td.Material(density=2650.0, kn=1e6, ks=1e6, friction=0.5, restitution=0.5)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(WIDTH, 0.3, kn_lateral=1e7, kn_platen=1e7))
    for k in range(60):
        b.add_disc(radius=float(rng.uniform(0.0025, 0.0035)),
                   position=(0.0045 + (k % 12) * 0.0076, 0.004 + (k // 12) * 0.0076))
    cap = td.SegmentWall(points=[(0.0005, 0.044), (WIDTH - 0.0005, 0.044)], kn=1e7, name="cap",
                         servo_force=TARGET, servo_direction=(0.0, -1.0), servo_speed=SPEED)
    return b.finalize(gravity=(0.0, -9.81), segment_walls=(cap,))


@pytest.fixture(scope="module")
def settled():
    with td.Simulation(bed()) as sim:
        sim.run(duration=0.6)
        yield sim


@pytest.mark.slow
def test_a_new_target_is_held(settled, tmp_path):
    """The cap at 1200 N/m, then set to 1800 N/m by name between runs: after 0.5 s it carries
    1800 N/m within 0.5 % at each of 10 samples over 0.1 s; saved there, the checkpoint goes on
    bit for bit as the run does (the new target travels with it)."""
    sim = settled
    assert sim.wall_loads().segment_walls.force[0, 1] == pytest.approx(TARGET, rel=5e-3)
    sim.set_segment_servo("cap", force=1.5 * TARGET)
    sim.run(duration=0.5)
    loads = []
    for _ in range(10):
        sim.run(duration=0.01)
        loads.append(sim.wall_loads().segment_walls.force[0, 1])
    assert np.abs(np.array(loads) / (1.5 * TARGET) - 1.0).max() < 5e-3, loads
    path = sim.save(tmp_path / "cap.npz")
    sim.run(500)
    ref = sim.state_dict()
    with td.Simulation.load(path) as again:
        again.run(500)
        got = again.state_dict()
    for key in ("body_position", "body_velocity", "wall_motion", "wall_control_f", "wall_control_i"):
        assert np.array_equal(got[key], ref[key]), key


def test_off_stops_the_wall(settled):
    """off=True: the cap is at rest and stays where it is through a run."""
    sim = settled
    sim.set_segment_servo(0, off=True)
    before = sim.wall_loads().segment_walls.pivot.copy()
    sim.run(200)
    loads = sim.wall_loads().segment_walls
    assert np.array_equal(loads.velocity, np.zeros((1, 2)))
    assert np.array_equal(loads.pivot, before)
    sim.set_segment_servo(0, force=TARGET)   # on again, with its direction and speed kept
    sim.run(duration=0.3)
    assert sim.wall_loads().segment_walls.force[0, 1] == pytest.approx(TARGET, rel=0.02)


def test_a_wall_without_a_servo_needs_force_and_direction():
    """A plain segment wall: a servo needs both; given both, it has one."""
    scene = bed()
    plain = td.SegmentWall(points=[(0.0005, 0.2), (WIDTH - 0.0005, 0.2)], kn=1e7)
    with td.Simulation(scene.with_options(segment_walls=(scene.segment_walls[0], plain))) as sim:
        with pytest.raises(ValueError, match="never had a servo; give force="):
            sim.set_segment_servo(1, force=100.0)
        sim.set_segment_servo(1, force=100.0, direction=(0.0, -2.0), speed=0.01)
        state = sim.state_dict()   # wall 5: the second segment wall, after the box's four
        assert state["wall_control_f"][5, :5].tolist() == [100.0, 0.0, -1.0, 0.01, 0.01]
        assert state["wall_control_i"][5, 0] == 1   # a force servo


BAD = [
    (dict(wall="lid", force=1.0), "no segment wall of that name"),
    (dict(wall=3, force=1.0), "index in [0, 0]"),
    (dict(wall=True, force=1.0), "index in [0, 0]"),
    (dict(wall=0, force=-5.0), "force=-5.0"),
    (dict(wall=0, force=float("nan")), "force=nan"),
    (dict(wall=0, direction=(0.0, 0.0)), "non-zero (x, y) vector"),
    (dict(wall=0, direction="down"), "non-zero (x, y) vector"),
    (dict(wall=0, speed=0.0), "speed=0.0"),
    (dict(wall=0, off=True, force=1.0), "off=True stops the servo"),
]


@pytest.mark.parametrize("kw, words", BAD, ids=[w for _, w in BAD])
def test_bad_servo_settings_are_refused_and_change_nothing(settled, kw, words):
    sim = settled
    before = sim.state_dict()
    with pytest.raises(ValueError) as info:
        sim.set_segment_servo(**kw)
    assert words in str(info.value)
    after = sim.state_dict()
    assert all(np.array_equal(after[k], before[k]) for k in ("wall_control_f", "wall_control_i"))
