"""Observers of a run (issue 24): ``Simulation.run(..., observe=f, every=N)`` or ``interval=s``
calls f with the simulation at the steps and times it says, and observing does not change the
trajectory."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taichidem as td

G = 9.81


def falling_disc():
    b = td.WorldBuilder(materials=[td.Material(friction=0.5)], walls=td.box_walls(0.2, 0.4))
    b.add_disc(radius=0.01, position=(0.1, 0.35))
    return b.finalize(gravity=(0.0, -G))


def pile():
    """40 discs dropped into a 60 mm box: contacts form (lowering dt), friction and local damping act."""
    b = td.WorldBuilder(materials=[td.Material(friction=0.5)], walls=td.box_walls(0.06, 0.2))
    for k in range(40):
        b.add_disc(radius=0.0025 + 0.0005 * (k % 3), position=(0.006 + 0.0121 * (k % 5), 0.006 + 0.0121 * (k // 5)))
    return b.finalize(gravity=(0.0, -G), local_damping=0.5)


@pytest.fixture(scope="module")
def fall():
    with td.Simulation(falling_disc()) as sim:
        yield sim


def test_interval_observer_sees_free_fall(fall):
    """A disc falling freely, observed every 5 ms for 50 ms: 10 calls, the k-th at the first step
    at or past k x 5 ms (within one dt), each seeing y = y0 - g t^2 / 2 to within the
    integrator's first-order error g dt t."""
    sim = fall
    sim.reset()
    y0, t0, seen = 0.35, sim.time, []
    sim.run(duration=0.05, observe=lambda s: seen.append((s.time, float(s.bodies().position[0, 1]))),
            interval=0.005)
    assert len(seen) == 10
    for k, (t, y) in enumerate(seen, start=1):
        assert k * 0.005 - 1e-12 <= t - t0 < k * 0.005 + sim.dt
        assert abs(y - (y0 - 0.5 * G * (t - t0) ** 2)) <= G * sim.dt * (t - t0) + 1e-12


def test_every_observer_is_called_at_its_steps(fall):
    """every=N over 1000 steps: called at steps N, 2N, ... of this run, nowhere else."""
    sim = fall
    sim.reset()
    steps = []
    sim.run(1000, observe=lambda s: steps.append(s.step_count), every=130)
    assert steps == list(range(130, 1001, 130))
    assert sim.step_count == 1000


def test_an_interval_shorter_than_dt_calls_once_per_step(fall):
    """An interval of a third of dt cannot be met more often than once per step."""
    sim = fall
    sim.reset()
    calls = []
    sim.run(20, observe=lambda s: calls.append(s.step_count), interval=sim.dt / 3)
    assert calls == list(range(1, 21))


@pytest.mark.slow
def test_observing_does_not_change_the_trajectory(monkeypatch):
    """A falling pile with adapt_dt, observed every 7 steps, ends bit for bit where the same run
    unobserved ends, and its time step was checked as often (every adapt_interval steps)."""
    real, checks = td.Simulation.critical_dt, []

    def counted(self):
        checks.append(self.step_count)
        return real(self)
    monkeypatch.setattr(td.Simulation, "critical_dt", counted)
    out, seen, checked = {}, [], {}
    for observed in (False, True):
        with td.Simulation(pile(), adapt_dt=True, adapt_interval=100) as sim:
            checks.clear()
            if observed:
                sim.run(900, observe=lambda s: seen.append(s.energy().kinetic), every=7)
            else:
                sim.run(900)
            checked[observed] = list(checks)
            out[observed] = sim.state_dict()
    assert len(seen) == 900 // 7
    assert checked[True] == checked[False] == list(range(100, 901, 100))
    for key in ("body_position", "body_velocity", "body_spin", "list_shear", "dt"):
        assert np.array_equal(out[True][key], out[False][key]), key


def test_a_short_run_still_checks_dt_at_its_end(monkeypatch):
    """With adapt_dt, a run shorter than adapt_interval checks dt once, at its end (as
    run_until's chunks rely on), observed or not."""
    real, checks = td.Simulation.critical_dt, []

    def counted(self):
        checks.append(self.step_count)
        return real(self)
    monkeypatch.setattr(td.Simulation, "critical_dt", counted)
    with td.Simulation(pile(), adapt_dt=True, adapt_interval=500) as sim:
        checks.clear()
        sim.run(200)
        sim.run(120, observe=lambda s: None, every=50)
    assert checks == [200, 320]


def test_an_interval_below_the_clocks_resolution_observes_every_step(fall):
    """interval = 1e-20 s at t > 0 (below the clock's resolution): one call per step, no hang."""
    sim = fall
    sim.reset()
    sim.run(3)
    calls = []
    sim.run(5, observe=lambda s: calls.append(s.step_count), interval=1e-20)
    assert calls == [4, 5, 6, 7, 8]


BAD = [
    (dict(observe=print), "every= (steps"),
    (dict(observe=print, every=5, interval=0.1), "one of the two"),
    (dict(every=5), "give observe="),
    (dict(interval=0.1), "give observe="),
    (dict(observe="kinetic", every=5), "must be a function"),
    (dict(observe=print, every=0), "every=0"),
    (dict(observe=print, every=2.5), "every=2.5"),
    (dict(observe=print, interval=0.0), "interval=0.0"),
    (dict(observe=print, interval=-1.0), "interval=-1.0"),
    (dict(observe=print, interval=math.nan), "interval=nan"),
]


@pytest.mark.parametrize("kw, words", BAD, ids=[w for _, w in BAD])
def test_bad_observer_settings_are_refused_before_a_step(fall, kw, words):
    """Each bad observer setting: ValueError naming it, and not one step taken."""
    before = fall.step_count
    with pytest.raises(ValueError) as info:
        fall.run(10, **kw)
    assert words in str(info.value)
    assert fall.step_count == before


@settings(max_examples=40, deadline=None)
@given(every=st.one_of(st.integers(max_value=0), st.floats(allow_nan=True), st.text(max_size=3)))
def test_any_bad_every_is_refused(fall, every):
    """Hypothesis: every that is not an integer >= 1 is refused naming every; nothing runs."""
    if isinstance(every, int) and every >= 1:
        return
    before = fall.step_count
    with pytest.raises(ValueError, match="every="):
        fall.run(5, observe=print, every=every)
    assert fall.step_count == before
