"""Checkpoints: save/load the whole state; a resumed run continues bit for bit."""
import numpy as np
import pytest

from taichidem.engine import Simulation, checkpoint
from taichidem.protocol.preparation import make_sample
from taichidem.sample.packing import SampleSpec


@pytest.fixture(scope="module")
def clump_world_desc():
    # small settled clump sample with friction 0.5 (shear history in play)
    sample = make_sample(SampleSpec(edges=5, width=0.06, height=0.08, seed=11))
    return sample.description.with_options(local_damping=0.3)


def _drive(sim, steps, chunk=10):
    # walls closing in, so wall motion, shear history and rebuilds all happen
    sim.set_wall_velocity([0.02, -0.02, 0.02, -0.02])
    for _ in range(steps // chunk):
        sim.run(chunk)


@pytest.mark.slow
def test_resumed_run_is_bitwise_identical(clump_world_desc, tmp_path):
    """Run A: 600 steps straight. Run B: 300 steps, checkpoint to disk, restore into a new simulation,
    300 more. Positions, angles, velocities and shear springs are bitwise equal."""
    sa = Simulation(clump_world_desc, safety=0.5, skin=2e-5, max_overlap=None)
    wa = sa.world
    _drive(sa, 600)
    ref = wa.state()
    ref_shear = checkpoint.capture(sa)["state_list_shear"]
    assert sa.rebuild_count > 2 and np.any(ref_shear != 0)

    sb = Simulation(clump_world_desc, safety=0.5, skin=2e-5, max_overlap=None)
    _drive(sb, 300)
    path = checkpoint.save(tmp_path / "run.npz", sb, meta={"phase": "test"})
    sb.destroy()
    data = checkpoint.load(path)
    assert checkpoint.meta_of(data) == {"phase": "test"}
    sc = checkpoint.restore(data)
    _drive(sc, 300)
    got = sc.world.state()
    for key in ("body_position", "body_angle", "body_velocity", "body_spin", "disc_position", "wall_position"):
        assert np.array_equal(got[key], ref[key]), key
    assert sc.step_count == sa.step_count
    assert np.array_equal(checkpoint.capture(sc)["state_list_shear"], ref_shear)


def test_checkpoint_rejects_foreign_files(tmp_path):
    """A file that is not a taichidem checkpoint is refused with a clear error."""
    p = tmp_path / "x.npz"
    np.savez(p, a=np.zeros(3))
    with pytest.raises(ValueError, match="not a taichidem checkpoint"):
        checkpoint.load(p)
