"""The step's own checks: a non-finite pose stops the run at the step it appears, a body past the
tunnelling limit is warned about once, discs that leave the scene's domain are counted."""
import warnings

import numpy as np
import pytest

from taichidem.engine import Simulation
from taichidem.engine.checks import TUNNELLING_FRACTION
from taichidem.engine.errors import DomainWarning, SimulationError, TunnellingWarning
from taichidem.sample.builder import WorldBuilder
from taichidem.sample.clumps import make_particle
from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls


def _world(velocity=0.0, *, friction=0.0, clump=False):
    b = WorldBuilder(materials=(Material(friction=friction),),
                     walls=box_walls(0.2, 0.2, kn_lateral=1e8, kn_platen=1e8))
    b.add_disc(radius=0.01, position=(0.1, 0.1), velocity=(velocity, 0.0))
    if clump:
        b.add_clump(make_particle(6, 0.012, np.random.default_rng(0)), position=(0.05, 0.15))
    else:
        b.add_disc(radius=0.01, position=(0.05, 0.15))
    return b.finalize()


@pytest.mark.parametrize("mode, kind", [("serial", "discs"), ("serial", "clumps"), ("serial", "rotating discs"),
                                        ("parts", "rotating discs"), ("parallel", "rotating discs")])
def test_a_non_finite_velocity_stops_the_run_at_its_step(mode, kind):
    """A NaN put into body 1's velocity (past set_state, which refuses it) stops the run in the
    step that moves it: SimulationError naming step 3 and body 1, whatever the launch mode and
    the effects; the steps after it are not taken, and a next run stops again at once."""
    s = Simulation(_world(friction=0.5 if kind != "discs" else 0.0, clump=kind == "clumps"), safety=0.2, mode=mode)
    w = s.world
    s.run(2)
    w.slot.body_velocity[1] = [0.0, np.nan]
    with pytest.raises(SimulationError) as info:
        s.run(10)
    err = info.value
    assert (err.step, err.body, err.quantity) == (3, 1, "non-finite pose")
    assert "step 3: body 1 has a non-finite pose" in str(err)
    assert s.step_count == 3
    with pytest.raises(SimulationError, match="step 4: body 1"):
        s.run(5)


def test_a_non_finite_spin_of_a_lone_disc_stops_the_run():
    """A lone disc's spin moves no disc centre: it is tested on its own."""
    s = Simulation(_world(friction=0.5), safety=0.2)
    w = s.world
    w.slot.body_spin[0] = np.inf
    with pytest.raises(SimulationError, match="body 0 has a non-finite pose"):
        s.run(4)


def test_a_body_past_the_tunnelling_limit_is_warned_about_once():
    """A disc fired at 3 x the limit: one TunnellingWarning naming body 0 and the limit, however
    long the run; a slow disc gives none."""
    s = Simulation(_world(), safety=0.2)
    w = s.world
    limit = s.speed_limit
    assert limit == pytest.approx(TUNNELLING_FRACTION * 0.01 / s.dt)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        s.run(20)
    assert not [x for x in seen if issubclass(x.category, TunnellingWarning)]
    w.set_state({"body_velocity": np.array([[3 * limit, 0.0], [0.0, 0.0]])})
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        for _ in range(2):
            s.run(3)
    fast = [x for x in seen if issubclass(x.category, TunnellingWarning)]
    assert len(fast) == 1 and "body 0 moves at" in str(fast[0].message)


def test_discs_leaving_the_domain_are_counted():
    """A disc driven out through the wall (dt 3 x critical, 500 m/s) leaves the grid: counted by
    outside_count and warned about with DomainWarning."""
    s = Simulation(_world(500.0), dt=3 * 1.2e-4, allow_unstable_dt=True)
    assert s.outside_count == 0
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        s.run(50)
    assert s.outside_count == 1
    assert [x for x in seen if issubclass(x.category, DomainWarning)]


def _sim_scene(**kw):
    import taichidem as td
    mat = td.Material(density=2650.0, kn=1e7, ks=1e7, friction=0.5)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(0.2, 0.2))
    b.add_disc(radius=0.005, position=(0.1, 0.02))
    b.add_disc(radius=0.005, position=(0.05, 0.005 + kw.pop("wall_gap", 0.01)))
    return td, mat, b.finalize(gravity=(0.0, -9.81), **kw)


def test_a_wall_set_past_the_tunnelling_limit_is_warned_about():
    """The probe's wall at 2000 m/s (it went through the discs without a word): one
    TunnellingWarning naming the wall and the limit; a wall at 0.1 m/s gives none."""
    td, _, desc = _sim_scene()
    with td.Simulation(desc) as sim:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            sim.set_wall_velocity([0.0, 0.0, 0.0, -0.1])
        with pytest.warns(TunnellingWarning, match="a wall at 2000 m/s is past the tunnelling limit"):
            sim.set_wall_velocity([0.0, 0.0, 0.0, -2000.0])


def test_a_body_inserted_at_1e9_m_per_s_is_warned_about_and_counted_out():
    """The probe's body inserted at 1e9 m/s (68 km outside the box after the run, without a word):
    a TunnellingWarning in its first step, a DomainWarning once it has left, outside_count 1."""
    td, mat, desc = _sim_scene()
    with td.Simulation(desc, reserve=(4, 4)) as sim:
        new = td.WorldBuilder(materials=[mat])
        new.add_disc(radius=0.005, position=(0.15, 0.1), velocity=(1e9, 0.0))
        sim.insert(new)
        with pytest.warns(TunnellingWarning, match="body 2 moves at 1e\\+09 m/s"), \
                pytest.warns(DomainWarning, match="1 disc\\(s\\) outside the scene's domain"):
            sim.run(50)
        assert sim.outside_count == 1


@pytest.mark.parametrize("case", ["disc", "box wall", "segment wall"])
def test_a_scene_starting_half_a_radius_deep_is_refused(case):
    """The probe's disc started 50 % into a segment wall (thrown out at 39 m/s): a Simulation
    whose discs start deeper than max_overlap (0.1) x the radius into a disc, a box wall or a
    segment wall is one ValueError naming the body; max_overlap lets a scene meant so start."""
    import taichidem as td
    mat = td.Material(density=2650.0, kn=1e7, ks=1e7, friction=0.5)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(0.2, 0.2))
    b.add_disc(radius=0.005, position=(0.1, 0.1))
    segments = []
    if case == "disc":
        b.add_disc(radius=0.005, position=(0.1 + 0.0075, 0.1))
        match = "body 1 overlaps body 0 by 0.0025 m"
    elif case == "box wall":
        b.add_disc(radius=0.005, position=(0.0025, 0.05))
        match = "body 1 overlaps the left wall by 0.0025 m"
    else:
        b.add_disc(radius=0.005, position=(0.05, 0.0525))
        segments = [td.SegmentWall(points=[(0.02, 0.05), (0.18, 0.05)])]
        match = "body 1 has a disc whose centre lies 0.0025 m from a segment wall"
    desc = b.finalize(segment_walls=segments)
    with pytest.raises(ValueError, match=match + ".*more than max_overlap=0.1 at the start"):
        td.Simulation(desc)
    # and the contact throws it out past r / 10 per step
    with td.Simulation(desc, max_overlap=0.6) as sim, pytest.warns(TunnellingWarning):
        sim.run(5)


def test_insert_refuses_a_disc_in_a_box_wall():
    td, mat, desc = _sim_scene()
    with td.Simulation(desc, reserve=(4, 4)) as sim:
        new = td.WorldBuilder(materials=[mat])
        new.add_disc(radius=0.005, position=(0.198, 0.1))
        with pytest.raises(ValueError, match="insert: new body 0 overlaps the right wall"):
            sim.insert(new)
        assert sim.world.body_count == 2
