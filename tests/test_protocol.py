"""Biaxial protocol: wall sums and stresses on a known configuration; consolidation; resume."""
import math

import numpy as np
import pytest

from taichidem.engine import Simulation
from taichidem.protocol import measure
from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
from taichidem.protocol.preparation import make_sample
from taichidem.sample.builder import WorldBuilder
from taichidem.sample.packing import SampleSpec
from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls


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
    s = Simulation(b.finalize(), dt=1e-9)
    w = s.world
    s.run(1)
    sums = s.wall_loads()
    k_lat, k_pl = 1e8 * 3e7 / 1.3e8, 1e8 * 3e8 / 4e8
    expected = np.array([k_lat * d_lat, k_lat * d_lat, k_pl * d_pl, k_pl * d_pl])
    assert np.allclose(sums.box_force, expected, rtol=1e-9)
    assert list(sums.contact_count) == [1, 1, 1, 1]
    assert np.allclose(sums.stiffness, [k_lat, k_lat, k_pl, k_pl], rtol=1e-12)
    s1, s3 = measure.wall_stresses(sums.box_force, *w.box())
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
            seen.append((event.row, run.simulation.wall_loads().box_force.copy(), run.simulation.world.box()))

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
    """A run saved after 3 history rows and resumed from its checkpoint (in a new Simulation)
    produces the same history, bit for bit, as the uninterrupted run."""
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


@pytest.mark.slow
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


# ---- issue 13: physical sanity of every history row ------------------------------------------
def _events_and_warnings(run, **kw):
    """Run ``run`` to its end (or its first SimulationError); its events, the warnings it gave
    and the error (None if it finished)."""
    import warnings

    from taichidem.engine.errors import SimulationError
    events, error = [], None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            run.run(on_event=events.append, **kw)
        except SimulationError as exc:
            error = exc
    return events, [w for w in caught if issubclass(w.category, RuntimeWarning)], error


@pytest.mark.slow
@pytest.mark.parametrize("interval, max_strain", [(1000, 0.0055), (7, 0.004)],
                         ids=["servo-1000-max-0.55%", "servo-7-max-0.4%"])
def test_last_row_at_max_strain_whatever_the_servo_interval(tiny_sample, interval, max_strain):
    """The last history row lies at max_strain, at most one step's strain (eps_dot dt) beyond
    it, whatever the servo interval (an update every 1000 steps overshot it by 33 % before)
    and whether or not max_strain is a multiple of record_strain; no row lies beyond it."""
    spec = BiaxialSpec(max_strain=max_strain, record_strain=0.001, strain_rate=2.0,
                       servo_interval=interval)
    run = BiaxialRun(tiny_sample, spec)
    try:
        run.shear()
        eps = run.history().eps_a
        per_step = spec.strain_rate * run.simulation.dt
        assert run.phase == "done" and 0.0 <= eps[-1] - max_strain <= per_step * (1 + 1e-6)
        assert np.all(eps[:-1] < max_strain) and np.all(np.diff(eps) > 0)
    finally:
        run.destroy()


@pytest.mark.slow
def test_too_fast_shear_stops_at_negative_porosity(tiny_sample):
    """At strain rate 100 /s (I = 0.086 at the start) the platens outrun the sample: the run
    stops with SimulationError at the first chunk whose porosity leaves (0, 1), naming the step,
    the strain and the porosity; no row with a porosity outside (0, 1) is recorded; the
    inertial-number warning came once, before, naming the rate that keeps I below 1e-3."""
    from taichidem.protocol.biaxial import QUASI_STATIC_I, InertialNumberWarning
    from taichidem.record.guard import SimulationError as GuardError
    spec = BiaxialSpec(strain_rate=100.0, max_strain=0.5, record_strain=0.01)
    run = BiaxialRun(tiny_sample, spec)
    try:
        events, caught, error = _events_and_warnings(run)
        assert isinstance(error, GuardError) and error.quantity == "porosity"
        msg = str(error)
        assert f"step {error.step}" in msg and "porosity -" in msg and "outside (0, 1)" in msg
        assert "lower strain_rate = 100 /s" in msg and error.step == run.simulation.step_count
        assert all(0.0 < r["porosity"] < 1.0 for r in run.rows)
        warned = [e for e in events if e.kind == "warning"]
        assert len(warned) == 1 and len(caught) == 1 and caught[0].category is InertialNumberWarning
        first_i = run.rows[0]["inertial_number"]
        keep = spec.strain_rate * QUASI_STATIC_I / first_i
        assert first_i > QUASI_STATIC_I and f"strain_rate <= {keep:.3g} /s" in warned[0].message
        assert str(caught[0].message) == warned[0].message
    finally:
        run.destroy()


@pytest.mark.slow
def test_crossed_platens_stop_the_run(tiny_sample):
    """Platens driven through the sample (1000 m/s inward, the wall control off) stop the
    run at the end of the chunk with SimulationError 'walls crossed' naming both positions."""
    run = BiaxialRun(tiny_sample, BiaxialSpec(max_strain=0.01, record_strain=0.001, strain_rate=1.0))
    try:
        run.consolidate()
        run.simulation.set_wall_control(None)
        run.simulation.set_wall_velocity([0.0, 0.0, 1000.0, -1000.0])
        from taichidem.engine.errors import SimulationError
        with pytest.raises(SimulationError) as info:
            run.advance()
        msg = str(info.value)
        assert info.value.quantity == "walls crossed"
        assert "platens (bottom and top walls) crossed" in msg and "bottom y = " in msg
        assert len(run.rows) == 1   # only the consolidated row: nothing recorded past the crossing
    finally:
        run.destroy()


@pytest.mark.slow
def test_quasi_static_rate_gives_no_warning(tiny_sample):
    """At 1 /s (I = 8.6e-4 < 1e-3) no row is warned about and the run ends at max_strain."""
    run = BiaxialRun(tiny_sample, BiaxialSpec(max_strain=0.002, record_strain=0.001, strain_rate=1.0))
    try:
        events, caught, error = _events_and_warnings(run)
        assert error is None and not caught and not [e for e in events if e.kind == "warning"]
        assert max(r["inertial_number"] for r in run.rows) < 1e-3
    finally:
        run.destroy()


def test_simulation_error_has_one_home():
    """SimulationError is defined once, in the engine layer, and the run guard's name is it."""
    from taichidem.engine import SimulationError
    from taichidem.engine.errors import SimulationError as Home
    from taichidem.record.guard import SimulationError as Guard
    assert SimulationError is Home is Guard and issubclass(Home, RuntimeError)
