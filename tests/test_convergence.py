"""The accuracy study's converged reference (taichidem.studies.accuracy.convergence) on sequences
with a known limit and order: the fit finds them, the bootstrap interval holds them, the
verdicts and the seed count follow their definitions."""
import math

import numpy as np
import pytest

from taichidem.studies.accuracy import convergence as cv

H = (0.006, 0.0045, 0.003, 0.002, 0.0015, 0.001)


def _sequence(q0=250e3, c=2.5e8, p=1.7, seeds=12, scatter=0.03, noise=0.002, rng_seed=1):
    """Per seed s and setting h: q0 (1 + a_s) + c h^p, the seed's own offset a_s (a packing
    that is stronger at every h: what pairing cancels) plus a small independent noise."""
    rng = np.random.default_rng(rng_seed)
    offset = rng.normal(0, scatter, seeds)
    return {h: {s + 1: q0 * (1 + offset[s]) + c * h ** p + q0 * noise * rng.normal() for s in range(seeds)}
            for h in H}


def test_fit_power_finds_limit_and_order_of_an_exact_sequence():
    """q = 250e3 + 4e9 h^1.7 at six element sizes: q0, c and p to 1e-6."""
    h = np.array(H)
    f = cv.fit_power(h, 250e3 + 4e9 * h ** 1.7)
    assert f["q0"] == pytest.approx(250e3, rel=1e-6)
    assert f["c"] == pytest.approx(4e9, rel=1e-5)
    assert f["p"] == pytest.approx(1.7, rel=1e-5)
    assert not f["flat"]


def test_fit_power_refuses_what_it_cannot_fit():
    with pytest.raises(ValueError, match="3 distinct settings"):
        cv.fit_power([1.0, 2.0, 2.0], [1.0, 2.0, 2.0])
    with pytest.raises(ValueError, match="positive settings"):
        cv.fit_power([0.0, 1.0, 2.0], [1.0, 2.0, 3.0])


def test_observed_order_of_three_settings():
    """Exact data at unequal ratios give their order; an oscillating triple has none."""
    h = np.array([0.001, 0.0015, 0.0025])
    for p in (0.8, 1.0, 2.0, 3.5):
        assert cv.observed_order(h, 10 + 3 * (h * 1e3) ** p) == pytest.approx(p, abs=1e-6)
    assert math.isnan(cv.observed_order(h, [10.0, 10.5, 10.2]))


def test_extrapolate_holds_the_true_limit_and_order_in_its_intervals():
    """12 seeds with 3 % seed-to-seed scatter: the 95 % intervals of q0 and p contain the true
    250e3 and 1.7, the three finest settings show an order inside the interval of p
    (asymptotic), and every setting's error against q0 contains its true error c h^p / q0."""
    data = _sequence()
    ref = cv.extrapolate(data, boots=400)
    assert ref["q0_ci"][0] <= 250e3 <= ref["q0_ci"][1]
    assert ref["p_ci"][0] <= 1.7 <= ref["p_ci"][1]
    assert ref["seeds"] == 12 and ref["asymptotic"]
    err = cv.errors_against(data, ref)
    for h, e in err.items():
        true = 2.5e8 * h ** 1.7 / 250e3   # 16.7 % at 6 mm, 5.1 % at 3 mm, 0.8 % at 1 mm
        assert e["lo"] <= true <= e["hi"], (h, true, e)
    assert err[0.006]["verdict"] == err[0.003]["verdict"] == "resolved"
    # without pairing the same seeds' scatter would swamp a 0.3 % error: the interval at the
    # finest h is far narrower than the 3 % scatter
    assert err[0.001]["hi"] - err[0.001]["lo"] < 0.02


def test_an_oscillating_sequence_is_not_in_its_asymptotic_range():
    data = _sequence()
    for s in data[0.0015]:
        data[0.0015][s] -= 3000.0   # the middle of the three finest below both neighbours
    assert not cv.extrapolate(data, boots=200)["asymptotic"]


def test_extrapolate_needs_two_seeds_every_setting_has():
    data = {h: {1: 1.0 + h} for h in H}
    with pytest.raises(ValueError, match="at least 2 seeds"):
        cv.extrapolate(data)


def test_verdicts():
    assert cv.verdict(0.001, 0.03) == "resolved"
    assert cv.verdict(-0.05, -0.021) == "resolved"
    assert cv.verdict(-0.015, 0.019) == "bounded"
    assert cv.verdict(-0.03, 0.01) == "open"
    assert cv.verdict(math.nan, 0.01) == "open"


def test_seeds_to_decide_is_the_t_interval_rule():
    """Mean 5 %, standard deviation 5 %: the half-width t s / sqrt(n) falls below 5 % at
    n = 7 (t(0.975, 6) / sqrt(7) = 0.925; at n = 6 it is 1.05)."""
    e = [0.0, 0.05, 0.1]
    assert cv.seeds_to_decide(e) == 7
    assert cv.seeds_to_decide([0.001, 0.002, 0.0015]) == 3   # already bounded
    # mean 0, sd 2 %: bounded once t s / sqrt(n) < 2 %, also n = 7
    assert cv.seeds_to_decide([0.02, -0.02, 0.0]) == 7
    assert cv.seeds_to_decide([0.5, -0.5, 0.0], most=50) == 50   # a scatter no seed count decides


def test_pareto_front_and_cheapest():
    pts = [(1.0, 0.10), (2.0, 0.05), (3.0, 0.06), (4.0, 0.01), (2.0, 0.07)]
    assert cv.pareto_front(pts) == [0, 1, 3]
    rows = [dict(name=n, cost=c, lo=-e, hi=e) for n, (c, e) in zip("abcde", pts)]
    assert cv.cheapest(rows, 0.055)["name"] == "b"
    assert cv.cheapest(rows, 0.011)["name"] == "d"
    assert cv.cheapest(rows, 0.005) is None


def test_the_report_answers_up_front(tmp_path):
    """A study with the sequence above for h (peak q and peak phi) and costs ~ h^-3: the
    converged section names q0 and the order, a verdict per setting, and the cheapest h for 5 %
    (2 mm: 2.6 % off) and 10 % (3 mm: 5.1 %); the Pareto figure is a PNG with something drawn."""
    from taichidem.studies import accuracy
    from taichidem.studies.accuracy import figures, report
    from taichidem.studies.accuracy.study import converged
    study = accuracy.Study(config=accuracy.CONFIGS["tiny"], seeds=tuple(range(1, 13)))
    study.facts["peak_q"] = {"element_size": _sequence()}
    study.facts["peak_phi"] = {"element_size": _sequence(q0=30.0, c=2.5e8 * 30 / 250e3, rng_seed=2)}
    for h in H:
        study.add("element_size", h, seed="all", wall_time_s=10.0 * (0.003 / h) ** 3)
    study.facts["converged"] = converged(study, boots=300)
    q = study.facts["converged"]["element_size"]["peak_q"]
    assert q["q0_ci"][0] <= 250e3 <= q["q0_ci"][1] and "samples" not in q
    text = "\n".join(report.converged_section(study))
    assert "## Against the converged answer" in text and "resolved" in text
    rows = report.converged_rows(study)
    cheap = {t: cv.cheapest([r for r in rows if r["quantity"] == "peak_q"], t) for t in (0.05, 0.10)}
    assert cheap[0.05]["value"] == 0.002 and cheap[0.10]["value"] == 0.003
    assert cheap[0.10]["cost_rel"] == pytest.approx(1.0)
    assert "| peak q | 10 % | element size h | h = 3 mm |" in text
    path = figures.pareto_figure(study, tmp_path / "pareto.png")
    from PIL import Image
    with Image.open(path) as im:
        assert im.format == "PNG" and len(im.convert("RGB").getcolors(maxcolors=1 << 16) or range(99)) > 20


def test_error_of_another_representation_against_the_limit():
    """A representation whose runs are 0.9 x each seed's own limit (the same packings' offsets)
    reads -10 % against the converged clumps: its interval holds -10 % and excludes 0
    (resolved); runs that lack one of the reference's seeds are refused, naming them."""
    from taichidem.studies.accuracy import representation
    from taichidem.studies.accuracy.config import CONFIGS, Study
    data = _sequence()
    ref = cv.extrapolate(data, boots=400)
    limits = cv.seed_limits(data, ref)
    e = cv.error_of({s: 0.9 * q for s, q in limits.items()}, ref, limits)
    assert e["mean"] == pytest.approx(-0.10, abs=1e-12) and e["lo"] <= -0.10 <= e["hi"] and e["verdict"] == "resolved"
    with pytest.raises(ValueError, match=r"seeds \[12\]"):
        cv.error_of({s: q for s, q in limits.items() if s != 12}, ref, limits)
    # the study reads the same from the representation's rows (against the element size's reference)
    from taichidem.studies.accuracy import converged
    study = Study(config=CONFIGS["quick"], seeds=tuple(range(1, 13)))
    study.facts["peak_q"] = {"element_size": data}
    for s, q in limits.items():
        study.add(representation.KNOB, 0.154, seed=s, peak_q=0.9 * q, peak_phi=1.0)
    got = converged(study, boots=400)[representation.KNOB]
    assert list(got) == ["peak_q"] and got["peak_q"]["errors"][0.154]["mean"] == pytest.approx(-0.10, abs=1e-12)


def test_the_csv_holds_each_setting_against_the_converged_answer(tmp_path):
    """accuracy.csv's converged columns: every element-size row (per seed and over seeds) of a
    sequence with a known limit carries the reference, its interval and the setting's error
    with its verdict; a seed's row has that seed's paired error."""
    from taichidem.studies.accuracy import converged
    from taichidem.studies.accuracy.config import CONFIGS, Study
    from taichidem.studies.accuracy.report import read_csv, write_csv
    data = _sequence()
    study = Study(config=CONFIGS["quick"], seeds=tuple(range(1, 13)))
    study.facts["peak_q"] = {"element_size": data}
    for h, by_seed in data.items():
        for s, q in by_seed.items():
            study.add("element_size", h, seed=s, peak_q=q)
        study.add("element_size", h, seed="all", peak_q=float(np.mean(list(by_seed.values()))))
    study.facts["converged"] = converged(study, boots=400)
    errors = study.facts["converged"]["element_size"]["peak_q"]["errors"]
    rows = read_csv(write_csv(study, tmp_path / "accuracy.csv"))
    for r in rows:
        h, e = float(r["value"]), errors.get(float(r["value"]))
        if e is None:   # the reference (the limit has none: every h has an error)
            continue
        want = e["mean"] if r["seed"] == "all" else e["per_seed"][int(r["seed"])]
        assert float(r["q_error"]) == pytest.approx(want, rel=1e-5), (h, r["seed"])
        assert r["q_verdict"] == e["verdict"] and float(r["converged_q_lo"]) <= 250e3 <= float(r["converged_q_hi"])
    assert sum(1 for r in rows if r["q_error"]) == len(errors) * 13


def test_a_study_file_of_an_older_version_takes_the_settings_added_since(tmp_path):
    """A study.pkl whose configuration predates a setting (check_seeds, here removed from the
    pickled instance: it reads the class default 0) loads with this version's value of the
    same configuration (full: 3); the file's own settings stay."""
    import copy
    from dataclasses import replace

    from taichidem.studies.accuracy.config import CONFIGS, Study, load_study, save_study
    old = copy.copy(replace(CONFIGS["full"], width=0.1))
    object.__delattr__(old, "check_seeds")
    assert old.check_seeds == 0
    save_study(Study(config=old, seeds=(1,)), tmp_path / "study.pkl")
    got = load_study(tmp_path / "study.pkl").config
    assert got.check_seeds == 3 and got.width == 0.1 and got.name == "full"
