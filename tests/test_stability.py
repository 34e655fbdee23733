"""The numerical-stability suite (issue 7): hard cases keep their invariants at the default time
step (dt = 0.5 x the critical step), and the unstable factor lies well above that default.

Each test builds one case of ``taichidem.studies.stability`` (its kernels compile in a few seconds), runs
it for the case's quick step count with every invariant checked every few steps, and asserts
that all held. Tolerances are the case's (``taichidem.studies.stability.CASES[name].tolerances``), each
stated with its reason in the test's docstring. Run with ``-s`` to see the measured numbers.
"""

import os

import pytest

from taichidem.studies import stability
from taichidem.studies.stability import CASES

pytestmark = pytest.mark.stability


def run(name, **kw):
    """Run case ``name`` (quick length unless steps given) and print what was measured."""
    res = stability.run_case(name, quick=True, **kw)
    vals = ", ".join(f"{k}={v:.4g}" for k, v in res["values"].items())
    print(f"\n[{name}] steps={res['steps']} wall={res['wall_time']:.1f}s "
          f"({res['steps_per_second']:.0f} steps/s) energy_error={res['energy_error']:+.3g} "
          f"energy_min={res['energy_min']:+.3g} overlap={res['overlap_disc']:.3g}/"
          f"{res['overlap_wall']:.3g} | {vals}")
    return res


def assert_held(res, *names):
    """Every invariant held (or the listed ones), with the failure messages on error."""
    names = names or tuple(res["invariants"])
    broken = {k: res["failures"].get(k, f"{res['values'][k]:.4g} vs bound {res['bounds'][k]:.4g}")
              for k in names if not res["invariants"][k]}
    assert not broken, broken
    assert not res["unstable"]


# ---- stiffness contrast ---------------------------------------------------------------------
def test_walls_100x():
    """Walls 100x the disc kn: frictionless undamped shaken sample conserves energy within 1 %
    (32 x its error at safety 0.125: leapfrog O((w dt)^2)); no escape; overlaps below 0.9 of the
    smaller radius (0.49 at start)."""
    assert_held(run("walls_100x"))


def test_walls_001x():
    """Walls 0.01x the disc kn: energy conserved within 1.1 % (32 x its error at safety 0.125);
    discs sink into the soft walls (up to 3 radii: 1e6 N/m carries the sample's 0.75 MPa at
    ~2 mm) but none escapes."""
    assert_held(run("walls_0.01x"))


def test_walls_paper():
    """The paper's walls (3e8 platens, 3e7 lateral): energy conserved within 2.3e-4 (32 x its
    error at safety 0.125), no escape, overlaps below 0.9 (disc) / 0.9 (wall) of the radius."""
    assert_held(run("walls_paper"))


# ---- the smallest discs ---------------------------------------------------------------------
def test_fine_clump():
    """Clumps meshed at h = d/10 (80 discs each, faces of up to 5 disc pairs): energy conserved
    within 6.7 % (second order: 0.5^2 x 1.12 x the largest error constant |err| / s^2 of five
    runs at safety 0.10-0.16), overlaps below half a disc radius."""
    assert_held(run("fine_clump"))


def test_sliver():
    """A delta = 1 sliver triangle spinning at 400 rad/s into the walls, checked every 5 steps:
    energy conserved within 5 % (tip impacts couple spin and translation), overlap < 0.5 r."""
    assert_held(run("sliver"))


# ---- deep overlaps, impacts -----------------------------------------------------------------
def test_deep_overlap(deep_overlap_scene):
    """30 % overlaps released at once (1.4 kJ/m): energy conserved within 6 %, no escape;
    collisions at up to 60 m/s bring overlaps back to about one smaller radius (bound 1.6)."""
    assert_held(run("deep_overlap", scene=deep_overlap_scene))


def test_impact_no_tunnelling():
    """20 m/s corner-first clump impacts on a 100x stiffer wall, checked every step: no disc
    centre ever behind the wall, corner overlap < 0.5 r (v sqrt(m_eff/k) ~ 0.3 r), energy
    within 7.6 % (32 x its error at safety 0.125)."""
    res = run("impact_20ms")
    assert_held(res)
    assert res["values"]["no_tunnelling"] < 0.0   # deepest centre stays inside the box


def test_impact_paper_stiffness():
    """20 m/s face-first impacts with the paper's disc kn: no disc leaves the box and energy
    stays within 28 % (32 x its error at safety 0.125; measured +22 % at safety 0.5: the face
    engages 6 discs at once, beyond the one-contact critical step); at safety 0.125 within 2 %."""
    scene = stability.build_case("impact_20ms_paper")
    try:
        res = run("impact_20ms_paper", scene=scene)
        assert_held(res)
        fine = run("impact_20ms_paper", scene=scene, safety=0.125, steps=1600, check_every=4)
        assert fine["invariants"]["contained"] and abs(fine["values"]["energy"]) < 0.02
    finally:
        scene.destroy()


# ---- servo ----------------------------------------------------------------------------------
def test_servo_8mpa():
    """Servo walls load the sample to 8 MPa (10x the paper): energy below E0 + wall work (2 %),
    all walls within 1 % of the target at the end, no escape; overlaps < 1.5 (disc) and
    3 (wall) radii, as kn/(p 1 m) = 6 makes them."""
    assert_held(run("servo_8MPa"))


def test_servo_100x_target():
    """The servo asked for 100x the current stress (80 kPa -> 8 MPa) approaches it with at most
    5 % overshoot (gain alpha/(K_c dt) with alpha = 0.5 and the 0.2 m/s cap) and ends within 1 %."""
    res = run("servo_100x")
    assert_held(res)
    assert res["values"]["servo_overshoot"] <= 0.05


# ---- friction and shear stiffness extremes ---------------------------------------------------
def test_friction_0():
    """Friction 0, spinning sample: no shear, so energy is conserved within 5.4e-4 (32 x its
    error at safety 0.125); no escape."""
    assert_held(run("friction_0"))


def test_friction_10():
    """Friction 10: contacts stick, shear springs store energy; the total may not exceed the
    input by more than 2 % (the leapfrog error); no escape."""
    assert_held(run("friction_10"))


def test_ks_0():
    """ks = 0 switches shear off: energy conserved within 5.4e-4, the same run as friction 0."""
    res = run("ks_0")
    assert_held(res)


def test_ks_kn():
    """ks = kn, friction 0.5: Coulomb sliding only dissipates; energy never exceeds the input by
    more than 2 %; no escape."""
    assert_held(run("ks_kn"))


# ---- long run -------------------------------------------------------------------------------
@pytest.mark.slow
def test_settled_packing_1e6_steps():
    """10^6 steps of 30 settled discs (damping 0.7): energy never above the start (2 %), no body
    in contact moves more than 1e-4 d (1.5 um, << the 0.1 mm overlaps), none more than 1e-9 m in
    the second half, kinetic energy of the second half < 1e-12 of the spring energy. A rattler
    (touching nothing) keeps its velocity under local damping and is left out of the drift: in
    the sample of the builder's row order one flew at 2.7e-5 m/s. Prints steps/s."""
    res = stability.run_case("settled_1e6")
    print(f"\n[settled_1e6] {res['steps']} steps in {res['wall_time']:.1f} s = "
          f"{res['steps_per_second']:.0f} steps/s; drift {res['values']['drift']:.3g} m, "
          f"late drift {res['values']['drift_late']:.3g} m, KE/E_el {res['values']['kinetic_small']:.3g}")
    assert res["steps"] >= 1_000_000
    assert_held(res)


# ---- the margin ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def deep_overlap_scene():
    scene = stability.build_case("deep_overlap")
    yield scene
    scene.destroy()


def test_unstable_factor_above_default(deep_overlap_scene):
    """The deep-overlap case first blows up (energy +50 %, NaN or escape) at a factor between
    1 and 4 of the critical step: at least 2x the default safety 0.5, and it is stable there."""
    u = stability.unstable_factor("deep_overlap", steps=600, refine=2, scene=deep_overlap_scene)
    print(f"\n[unstable_factor deep_overlap] {u['factor']:.3g} (stable {u['stable']:.3g}, energy "
          f"tolerance from {u['energy_factor']:.3g}) in {u['wall_time']:.1f} s")
    assert 1.0 <= u["factor"] <= 4.0
    assert u["stable"] >= 0.5 and u["stable"] < u["factor"]
    assert not any(unstable for f, unstable, _, _ in u["tries"] if f <= 0.5)


def test_factor_search_of_a_case_stable_to_the_end(monkeypatch):
    """A case stable up to ``high`` = 4 is reported as such (factor inf, stable 4): the sweep's
    last factor 0.25 x sqrt(2)^8 is 4, not the 4.000000000000001 that run_case refuses."""
    tried = []

    def stable(name, *, safety, **kw):
        tried.append(check_range("safety", safety, low=0, high=4, low_open=True))
        return dict(unstable=False, failures={}, energy_error=0.0)
    from taichidem.scene.validate import check_range
    monkeypatch.setattr(stability, "run_case", stable)
    u = stability.unstable_factor("walls_paper", scene=object())
    assert u["factor"] == float("inf") and u["stable"] == 4.0 and max(tried) == 4.0


def test_guard_stops_unstable_run(deep_overlap_scene):
    """Far above the critical step (factor 4) the run guard (taichidem.record.guard) stops the blow-up
    with a SimulationError naming the step and the quantity, within 400 steps."""
    from taichidem.record.guard import Guard, SimulationError
    scene = deep_overlap_scene
    scene.reset(4.0)
    e0 = scene.sim.energy().total
    guard = Guard(interval=20, energy_limit=2.0 * e0, keep_last_good=False)
    with pytest.raises(SimulationError) as info:
        for _ in range(20):
            scene.sim.run(20)
            guard.check(scene.sim)
    assert "step" in str(info.value) and info.value.quantity in (
        "kinetic energy", "position", "velocity", "escaped disc")


def test_energy_error_is_second_order():
    """The premise of the energy tolerances: halving dt divides the leapfrog's energy error by
    4 within the single-contact envelope factor 2 (a ratio in [2, 8]), measured on the paper's
    walls over the same simulated time (quick length at safety 0.5, twice the steps at 0.25)."""
    scene = stability.build_case("walls_paper")
    try:
        coarse = stability.run_case("walls_paper", safety=0.5, steps=1000, check_every=10, scene=scene)
        fine = stability.run_case("walls_paper", safety=0.25, steps=2000, check_every=20, scene=scene)
    finally:
        scene.destroy()
    e_coarse = max(abs(coarse["energy_error"]), abs(coarse["energy_min"]))
    e_fine = max(abs(fine["energy_error"]), abs(fine["energy_min"]))
    print(f"\n[order walls_paper] {e_coarse:.3g} at 0.5, {e_fine:.3g} at 0.25: ratio {e_coarse / e_fine:.3g}")
    assert 2.0 <= e_coarse / e_fine <= 8.0


def test_one_contact_error_is_second_order():
    """The leapfrog over one linear contact, worst over 400 onset phases: its energy error
    (during the contact, time-centred) is 0.50 h^2 for small h = omega dt and quadruples when
    h doubles; its worst constant e / h^2 grows by at most 1.12 up to h = 0.69 (the fine_clump
    bound's envelope)."""
    small = [stability.contact_energy_error(h)[0] for h in (0.05, 0.1)]
    assert abs(small[0] / 0.05 ** 2 - 0.5) < 0.01 and 3.9 < small[1] / small[0] < 4.1
    during, after = stability.contact_energy_error(0.69)
    assert during / 0.69 ** 2 <= 1.12 * 0.5045 and after / 0.69 ** 2 <= 1.12 * 0.2517


def test_every_case_documented():
    """Every case states its tolerances and their reason, and its check interval is positive."""
    for name, case in CASES.items():
        assert case.reason and case.title and case.check_every >= 1, name
        t = case.tolerances
        assert t.energy >= 0 and t.overlap_disc > 0 and t.overlap_wall > 0, name



# ---- the suite as tasks ----------------------------------------------------------------------
def test_cases_on_two_workers_equal_in_process(deep_overlap_scene):
    """The app's path (issue 14): two cases submitted as tasks (``SuiteTask``, 300 steps) to two
    local worker processes (spawned, Taichi single-threaded in each) give every number of the
    same runs in this process bit for bit; only the wall times and where they ran differ."""
    from taichidem.studies import ensemble
    tasks = [stability.SuiteTask("sliver", factor=False, steps=300),
             stability.SuiteTask("deep_overlap", factor=False, steps=300)]
    with ensemble.open_executor(workers=2) as (executor, _info):
        there = ensemble.run_tasks(tasks, None, executor, function=stability.run_suite_task, workers=2)
    assert len({out["pid"] for out in there} - {os.getpid()}) == 2
    sliver = stability.build_case("sliver")
    try:
        here = [stability.run_case("sliver", steps=300, scene=sliver),
                stability.run_case("deep_overlap", steps=300, scene=deep_overlap_scene)]
    finally:
        sliver.destroy()
    for a, out in zip(here, there):
        b = out["result"]
        for k in ("wall_time", "steps_per_second"):
            a.pop(k), b.pop(k)
        assert a == b, a["case"]
