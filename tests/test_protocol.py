"""Biaxial protocol: wall sums and stresses on a known configuration; consolidation; resume."""
import math

import numpy as np
import pytest

from taichidem.protocol import measure
from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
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
    sums = s.wall_loads()
    k_lat, k_pl = 1e8 * 3e7 / 1.3e8, 1e8 * 3e8 / 4e8
    expected = np.array([k_lat * d_lat, k_lat * d_lat, k_pl * d_pl, k_pl * d_pl])
    assert np.allclose(sums.force, expected, rtol=1e-9)
    assert list(sums.contact_count) == [1, 1, 1, 1]
    assert np.allclose(sums.stiffness, [k_lat, k_lat, k_pl, k_pl], rtol=1e-12)
    s1, s3 = measure.wall_stresses(sums.force, *w.box())
    assert math.isclose(s1, k_pl * d_pl / width, rel_tol=1e-9)
    assert math.isclose(s3, k_lat * d_lat / height, rel_tol=1e-9)


@pytest.fixture(scope="module")
def tiny_sample():
    return make_sample(SampleSpec(edges=4, width=0.06, height=0.12, seed=2))


SHORT = BiaxialSpec(max_strain=0.006, record_strain=0.001, strain_rate=2.0)


@pytest.fixture(scope="module")
def tiny_test(tiny_sample):
    """The tiny sample consolidated and sheared to 0.6 %, with the wall loads and box seen at
    every history row, read independently of the row."""
    run = BiaxialRun(tiny_sample, SHORT)
    seen = []

    def on_event(event):
        if event.kind == "row":
            seen.append((event.row, run.stepper.wall_loads().force.copy(), run.world.box()))

    consolidation = run.consolidate(on_event=on_event)
    history = run.shear(on_event=on_event)
    out = dict(consolidation=consolidation, history=history, seen=seen, rows=list(run.rows),
               summary=run.summary("S-1"))
    run.destroy()
    return out


@pytest.mark.slow
def test_consolidation_reaches_target(tiny_test):
    """Isotropic servo consolidation ends with every wall within 0.5 % of 0.8 MPa and the
    unbalanced-force ratio below 1e-2 (the stated stop rule)."""
    res = tiny_test["consolidation"]
    assert res.converged
    assert np.max(np.abs(res.stress_error)) <= 0.005
    assert res.ratio <= 0.01


@pytest.mark.slow
def test_consolidated_state_is_isotropic(tiny_test):
    """At eps_a = 0 (the consolidated state) sigma_1 and sigma_3 are both sigma_0 within the
    0.5 % stop tolerance, so q / sigma_0 is within 1 %."""
    h = tiny_test["history"]
    s0 = SHORT.confining_stress
    assert h.eps_a[0] == 0.0 and h.eps_v[0] == 0.0
    assert abs(h.sigma_1[0] / s0 - 1) <= 0.005 and abs(h.sigma_3[0] / s0 - 1) <= 0.005
    assert abs(h.q[0]) / s0 <= 0.01


@pytest.mark.slow
def test_history_q_is_wall_forces_over_wall_lengths(tiny_test):
    """Every history row's sigma_1, sigma_3 and q equal the mean platen force over the width and
    the mean side force over the height (1 m thick), from the engine's wall loads (1e-12)."""
    for row, force, (xl, xr, yb, yt) in tiny_test["seen"]:
        width, height = xr - xl, yt - yb
        s1 = 0.5 * (force[2] + force[3]) / width
        s3 = 0.5 * (force[0] + force[1]) / height
        assert row["sigma_1"] == pytest.approx(s1, rel=1e-12)
        assert row["sigma_3"] == pytest.approx(s3, rel=1e-12)
        assert row["q"] == pytest.approx(s1 - s3, rel=1e-12, abs=1e-9)


@pytest.mark.slow
def test_strains_are_the_wall_displacements(tiny_test):
    """eps_a is the platens' approach over H0 and eps_v the box area change over A0, from the
    wall positions at each row (1e-12); the test reaches max_strain and q rises from zero."""
    seen = tiny_test["seen"]
    xl0, xr0, yb0, yt0 = seen[0][2]
    w0, h0 = xr0 - xl0, yt0 - yb0
    for row, _, (xl, xr, yb, yt) in seen:
        assert row["eps_a"] == pytest.approx((h0 - (yt - yb)) / h0, abs=1e-12)
        assert row["eps_v"] == pytest.approx(1 - (xr - xl) * (yt - yb) / (w0 * h0), abs=1e-12)
    h = tiny_test["history"]
    assert h.eps_a[-1] >= SHORT.max_strain - 1e-9
    assert np.max(h.q) > 0.1 * SHORT.confining_stress
    assert tiny_test["summary"]["peak_q_Pa"] == np.max(h.q)


@pytest.mark.slow
def test_interrupted_run_resumes_bitwise(tiny_sample, tiny_test, tmp_path):
    """A run saved after 3 history rows and resumed from its checkpoint (in a new World and
    Stepper) produces the same history, bit for bit, as the uninterrupted run."""
    b = BiaxialRun(tiny_sample, SHORT)
    b.run(stop=lambda: len(b.rows) >= 3)
    assert b.phase == "shear" and len(b.rows) == 3
    b.save_checkpoint(tmp_path / "b.npz")
    b.destroy()
    c = BiaxialRun.resume(tmp_path / "b.npz")
    assert len(c.rows) == 3 and c.phase == "shear"
    c.run()
    assert c.phase == "done"
    got, want = c.history(), tiny_test["history"]
    for column in measure.HISTORY_COLUMNS:
        np.testing.assert_array_equal(getattr(got, column), getattr(want, column), err_msg=column)
    c.destroy()


def test_biaxial_run_takes_a_plain_description():
    """A WorldDescription is a valid assembly: the inertial-number inputs come from it (mean
    area-equivalent diameter, mass-weighted density), and anything else is refused."""
    walls = box_walls(0.05, 0.05)
    b = WorldBuilder(materials=(Material(density=2000.0),), walls=walls)
    for x in (0.015, 0.035):
        b.add_disc(radius=0.005, position=(x, 0.025))
    run = BiaxialRun(b.finalize(), BiaxialSpec(consolidation_steps_max=500, check_interval=500))
    try:
        assert run.mean_diameter == pytest.approx(0.01, rel=1e-12)
        assert run.density == pytest.approx(2000.0, rel=1e-12)
        assert run.phase == "consolidate"
        run.advance()
        assert run.phase == "shear"  # 500 steps: the step limit ended consolidation
        assert len(run.rows) == 1 and run.rows[0]["eps_a"] == 0.0
    finally:
        run.destroy()
    with pytest.raises(ValueError, match="assembly"):
        BiaxialRun([1, 2, 3])
