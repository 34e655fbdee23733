"""The run guard: a run that goes wrong stops with a message and keeps the last good state."""
import numpy as np
import pytest

from taichidem.engine import Simulation, checkpoint
from taichidem.record.guard import Guard, SimulationError
from taichidem.sample.builder import WorldBuilder
from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls


def _two_disc_world(velocity):
    b = WorldBuilder(materials=(Material(friction=0.0),), walls=box_walls(0.2, 0.2, kn_lateral=1e8, kn_platen=1e8))
    b.add_disc(radius=0.01, position=(0.1, 0.1), velocity=(velocity, 0.0))
    b.add_disc(radius=0.01, position=(0.05, 0.15))
    return b.finalize()


def test_tunnelling_disc_is_caught_with_checkpoint(tmp_path):
    """A disc fired at 500 m/s with dt = 3 x critical passes through the wall: the guard stops the
    run naming the step, body 0 and 'escaped disc', and writes the last good state, which loads."""
    s = Simulation(_two_disc_world(500.0), dt=3 * 1.2e-4, allow_unstable_dt=True)
    s.guard = Guard(interval=1, checkpoint_path=tmp_path / "last_good.npz")
    with pytest.raises(SimulationError) as info:
        s.run(200)
    err = info.value
    assert err.quantity == "escaped disc" and err.body == 0
    assert f"step {err.step}" in str(err)
    data = checkpoint.load(err.checkpoint)
    assert data["state_body_position"][0, 0] < 0.2  # the good state is still inside the box
    assert np.isfinite(data["state_body_velocity"]).all()


@pytest.mark.slow
def test_runaway_energy_is_caught():
    """Kinetic energy above the stated limit stops the run with 'kinetic energy' in the message."""
    s = Simulation(_two_disc_world(1.0), safety=0.2)
    s.guard = Guard(interval=5, energy_limit=1e-3)
    with pytest.raises(SimulationError, match="kinetic energy"):
        s.run(50)


@pytest.mark.slow
def test_nan_is_caught():
    """A non-finite velocity stops the run at the next check, naming the body and the non-finite value."""
    s = Simulation(_two_disc_world(0.0), safety=0.2)
    w = s.world
    w.slot.body_velocity[1] = [0.0, np.nan]  # past set_state, which refuses non-finite values
    s.guard = Guard(interval=3)
    with pytest.raises(SimulationError) as info:
        s.run(10)
    assert info.value.body == 1 and "non-finite" in str(info.value)


def test_simulation_error_pickles_whole():
    """A worker process's SimulationError reaches the client with its attributes."""
    import pickle

    from taichidem.engine.errors import SimulationError
    e = pickle.loads(pickle.dumps(SimulationError("boom", step=7, body=3, quantity="energy")))
    assert (str(e), e.step, e.body, e.quantity, e.checkpoint) == ("boom", 7, 3, "energy", None)
