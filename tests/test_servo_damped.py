"""The wall servos hold their target on a bed of damped contacts (box walls and segment walls).

A dashpot answers a change of wall speed within the step, so the servo gain is
alpha_s / (K dt + C) with C the contacts' dashpots (docs/physics.md, "Walls, servo and the
biaxial test"); with C left out a bed of e = 0.5 contacts locked the servo into a period-2
cycle at +-its speed cap, 4-19 % off the target (measured before the fix, recorded in the
docs). Known answer: at rest under a force servo the wall carries the target, here within
0.5 % at every sample of the last 0.2 s.
"""
import numpy as np
import pytest

import taichidem as td
from taichidem.engine.control import WallControl

WIDTH = 0.1           # box width [m]
TARGET = 1200.0       # N per m of thickness on the 0.1 m cap
SPEED = 0.05          # the servos' speed cap [m/s]


def _bed(restitution, damping_normal, cap):
    rng = np.random.default_rng(1)
    mat = td.Material(density=2650.0, kn=1e6, ks=1e6, friction=0.5, restitution=restitution)
    walls = td.box_walls(WIDTH, 0.3 if cap else 0.044, kn_lateral=1e7, kn_platen=1e7)
    b = td.WorldBuilder(materials=[mat], walls=walls)
    for k in range(60):
        b.add_disc(radius=float(rng.uniform(0.0025, 0.0035)),
                   position=(0.0045 + (k % 12) * 0.0076, 0.004 + (k // 12) * 0.0076))
    segments = []
    if cap:
        segments = [td.SegmentWall(points=[(0.0005, 0.044), (WIDTH - 0.0005, 0.044)], kn=1e7, name="cap",
                                   servo_force=TARGET, servo_direction=(0.0, -1.0), servo_speed=SPEED)]
    return b.finalize(gravity=(0.0, -9.81), damping_normal=damping_normal, segment_walls=segments)


@pytest.mark.parametrize("wall", ["box", "segment"])
@pytest.mark.parametrize("restitution, damping_normal", [(0.1, 0.0), (0.5, 0.0), (0.9, 0.0), (None, 0.2)],
                         ids=["e0.1", "e0.5", "e0.9", "damping0.2"])
def test_servo_holds_its_target_on_damped_contacts(wall, restitution, damping_normal):
    with td.Simulation(_bed(restitution, damping_normal, cap=wall == "segment")) as sim:
        if wall == "box":
            sim.set_wall_control(WallControl(servo=(3,), target_stress=TARGET / WIDTH,
                                                     velocity_max=SPEED))
        sim.run(duration=0.8)
        loads = []
        for _ in range(20):
            sim.run(duration=0.01)
            loads.append(sim.wall_loads().box_force[3] if wall == "box" else sim.wall_loads().segment_walls.force[0, 1])
    loads = np.array(loads)
    assert np.abs(loads / TARGET - 1.0).max() < 5e-3, loads


@pytest.mark.parametrize("wall", ["box", "segment"])
def test_a_servo_that_cannot_follow_is_warned_once(wall):
    """The box top wall's stress servo and a segment cap's force servo: a bed settling under it
    gives no ServoWarning (the servo runs at its cap while it closes in on the bed, which is
    what the cap is for). Once it holds its target, the floor pushes the bed up at twice the
    cap's 1 mm/s: the wall cannot follow, and one ServoWarning names the wall, its cap and the
    fix (none again as the run goes on); with the floor at rest and the servo set again, it is
    quiet."""
    import warnings

    def servo(sim, speed):
        if wall == "box":
            sim.set_wall_control(WallControl(servo=(3,), target_stress=TARGET / WIDTH, velocity_max=speed))
        else:
            sim.set_segment_servo("cap", force=TARGET, speed=speed)

    def warned():
        return [w for w in seen if issubclass(w.category, td.ServoWarning)]
    with td.Simulation(_bed(0.5, 0.0, cap=wall == "segment")) as sim, \
            warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        servo(sim, SPEED)
        sim.run(duration=0.6)
        assert not warned()
        servo(sim, 1e-3)
        sim.run(duration=0.05)
        sim.set_wall_velocity([0.0, 0.0, 2e-3, 0.0])
        sim.run(3000)
        sim.run(3000)
        assert len(warned()) == 1, [str(w.message) for w in warned()]
        text = str(warned()[0].message)
        named = ("the top wall", "velocity_max") if wall == "box" else ("segment wall 0 ('cap')", "speed=")
        assert named[0] in text and "0.001 m/s" in text and named[1] in text
        sim.set_wall_velocity([0.0, 0.0, 0.0, 0.0])
        servo(sim, SPEED)
        sim.run(duration=0.3)
        assert len(warned()) == 1


def test_the_steps_own_warnings_print_as_one_line():
    """one_line_warnings (the apps and their workers call it): a ServoWarning prints as
    ``warning: ServoWarning: ...`` without the engine's file and source line; another warning
    keeps Python's format; a second call changes nothing."""
    import warnings

    from taichidem.engine.errors import one_line_warnings
    saved = warnings.formatwarning
    try:
        one_line_warnings()
        first = warnings.formatwarning
        one_line_warnings()
        assert warnings.formatwarning is first
        text = warnings.formatwarning(td.ServoWarning("the top wall ..."), td.ServoWarning, "step.py", 7)
        assert text == "warning: ServoWarning: the top wall ...\n"
        other = warnings.formatwarning(UserWarning("x"), UserWarning, "mine.py", 3)
        assert "mine.py:3" in other and other.startswith("mine.py")
    finally:
        warnings.formatwarning = saved
