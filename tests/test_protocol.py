"""Biaxial protocol: wall sums and stresses on a known configuration; consolidation; resume."""
import math

import numpy as np
import pytest

from taichidem.protocol import measure
from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
from taichidem.record.history import read_history
from taichidem.build.packing import SampleSpec
from taichidem.protocol.preparation import make_sample
from taichidem.scene.materials import Material
from taichidem.build.builder import WorldBuilder
from taichidem.scene.walls import box_walls
from taichidem.engine import Stepper
from taichidem.engine import World


def test_wall_forces_and_stresses_of_a_known_configuration():
    """Two discs pressed into the walls by known overlaps (one into left and bottom, one into
    right and top): the engine's wall sums equal k_series * overlap per wall (1e-9) and
    sigma_1, sigma_3 follow from them (1e-9)."""
    r, d_lat, d_pl = 0.01, 2e-4, 1e-4
    width, height = 3 * r, 6 * r
    walls = box_walls(width, height, kn_lateral=3e7, kn_platen=3e8)
    b = WorldBuilder(materials=(Material(kn=1e8, ks=1e8, friction=0.0),), walls=walls)
    b.add_disc(radius=r, position=(r - d_lat, r - d_pl))
    b.add_disc(radius=r, position=(width - r + d_lat, height - r + d_pl))
    w = World(b.finalize())
    s = Stepper(w, dt=1e-9)
    s.run(1)
    sums = s.wall_sums()
    k_lat, k_pl = 1e8 * 3e7 / 1.3e8, 1e8 * 3e8 / 4e8
    expected = np.array([k_lat * d_lat, k_lat * d_lat, k_pl * d_pl, k_pl * d_pl])
    assert np.allclose(sums["force"], expected, rtol=1e-9)
    assert list(sums["contacts"]) == [1, 1, 1, 1]
    assert np.allclose(sums["stiffness"], [k_lat, k_lat, k_pl, k_pl], rtol=1e-12)
    s1, s3 = measure.wall_stresses(sums["force"], *w.box())
    assert math.isclose(s1, k_pl * d_pl / width, rel_tol=1e-9)
    assert math.isclose(s3, k_lat * d_lat / height, rel_tol=1e-9)


@pytest.fixture(scope="module")
def tiny_sample():
    return make_sample(SampleSpec(edges=4, width=0.06, height=0.12, seed=2))


@pytest.mark.slow
def test_consolidation_reaches_target(tiny_sample):
    """Isotropic servo consolidation ends with every wall within 0.5 % of 0.8 MPa and the
    unbalanced-force ratio below 1e-2 (the stated stop rule)."""
    run = BiaxialRun(tiny_sample, BiaxialSpec())
    res = run.consolidate()
    assert res["converged"]
    assert max(abs(e) for e in res["stress_error"]) <= 0.005
    assert res["ratio"] <= 0.01
    run.destroy()


@pytest.mark.slow
def test_interrupted_run_resumes_bitwise(tiny_sample, tmp_path):
    """A run stopped after 4 history rows and resumed from its checkpoint writes the same
    history, bit for bit, as the uninterrupted run."""
    spec = BiaxialSpec(max_strain=0.006, record_strain=0.001, strain_rate=2.0)
    a = BiaxialRun(tiny_sample, spec, history_path=tmp_path / "a.csv")
    a.consolidate()
    a.shear()
    ref = read_history(tmp_path / "a.csv")
    a.destroy()

    b = BiaxialRun(tiny_sample, spec, history_path=tmp_path / "b.csv",
                   checkpoint_path=tmp_path / "b.npz", checkpoint_rows=2)
    b.consolidate()
    with pytest.raises(KeyboardInterrupt):
        b.shear(stop=lambda: len(b.rows) >= 5)
    b.destroy()
    c = BiaxialRun.resume(tmp_path / "b.npz", history_path=tmp_path / "b.csv")
    assert len(c.rows) == 4
    c.shear()
    got = read_history(tmp_path / "b.csv")
    for col in ref:
        assert np.array_equal(got[col], ref[col]), col
    c.destroy()
