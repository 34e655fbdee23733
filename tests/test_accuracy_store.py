"""The accuracy study's finished runs on disk (taichidem.studies.accuracy.store) and the seeds it
adds while a setting is open: a record proves itself or is not used, a study run again runs only
what is missing, and the seeds wanted follow the scatter."""
import numpy as np
import pytest

from taichidem.studies import accuracy
from taichidem.studies.accuracy import study as study_mod
from taichidem.studies.accuracy import tasks as tasks_mod
from taichidem.studies.accuracy.config import DEFAULTS
from taichidem.studies.accuracy.store import RunStore

CFG = accuracy.CONFIGS["tiny"]


def _task(knob="element_size", value=0.003, seed=1):
    return tasks_mod.StudyTask("remesh", knob, value, seed)


def test_a_record_comes_back_and_a_damaged_one_does_not(tmp_path):
    store = RunStore(tmp_path, CFG, accuracy.KNOBS)
    result = dict(value=dict(peak_q=1.5e5, curve=np.arange(4.0)), host="h", wall_time_s=2.0)
    store.save(_task(), result)
    back, why = store.load(_task())
    assert why is None and back["value"]["peak_q"] == 1.5e5 and np.array_equal(back["value"]["curve"], np.arange(4.0))
    assert store.load(_task(seed=2)) == (None, None)                       # not run yet
    assert RunStore(tmp_path, accuracy.CONFIGS["quick"], accuracy.KNOBS).load(_task()) == (None, None)  # other settings
    path = store.path(_task())
    data = bytearray(path.read_bytes())
    data[-5] ^= 0xFF
    path.write_bytes(bytes(data))
    back, why = store.load(_task())
    assert back is None and "does not match its digest" in why and str(path) in why
    path.write_bytes(path.read_bytes()[:40])                                # cut short
    assert "does not match its digest" in store.load(_task())[1]
    store.save(_task(seed=3), result)
    store.path(_task(seed=3)).rename(store.path(_task(seed=4)))            # another task's record
    assert "holds another task" in store.load(_task(seed=4))[1]


def test_clean_removes_what_a_kill_left(tmp_path):
    store = RunStore(tmp_path, CFG, accuracy.KNOBS)
    store.save(_task(), dict(value=1))
    left = tmp_path / ".element_size-0.003-seed1.pkl.abc123.tmp"
    left.write_bytes(b"half")
    assert RunStore.clean(tmp_path) == [left] and not left.exists() and store.path(_task()).exists()


def _fake_run_tasks(ran):
    """ensemble.run_tasks in place: every task 'runs' at once with a made-up result."""
    def run_tasks(tasks, folder, executor, *, on_done=None, function=None, workers=None):
        for t in tasks:
            ran.append(t.key)
            if t.kind == "sample":
                value = f"sample {t.seed}"
            else:
                value = dict(peak_q=1e5 * (1 + 0.01 * t.seed), peak_phi=30.0, consolidated=f"consolidated {t.seed}")
            on_done(t, dict(value=value, host="h", pid=1, worker="w", wall_time_s=0.0), False)
    return run_tasks


def test_a_study_run_again_runs_only_what_is_missing(tmp_path, monkeypatch):
    """Seeds 1-2 run every task and write it; the same study with seeds 1-3 runs seed 3's
    tasks only and reads the rest back, with the same values."""
    ran: list = []
    monkeypatch.setattr(study_mod.ensemble, "run_tasks", _fake_run_tasks(ran))
    store = RunStore(tmp_path, CFG, accuracy.KNOBS)
    first, res1 = accuracy.Study(config=CFG, seeds=(1, 2)), {}
    study_mod.run_tasks_of(first, res1, None, lambda msg: None, store=store)
    assert len(ran) == study_mod.task_count(CFG, (1, 2)) and len(list(tmp_path.glob("*.pkl"))) == len(ran)
    ran.clear()
    lines: list = []
    again, res2 = accuracy.Study(config=CFG, seeds=(1, 2, 3)), {}
    study_mod.run_tasks_of(again, res2, None, lines.append, store=store)
    assert ran and all(key[2] == 3 for key in ran)
    assert len(ran) == study_mod.task_count(CFG, (1, 2, 3)) - study_mod.task_count(CFG, (1, 2))
    assert any("done before" in line for line in lines)
    assert all(res2[k] == v for k, v in res1.items())


def _res(scatter: float, seeds) -> dict:
    """Made-up runs of the element size only: peak q = q0 (1 + a_s) + c h^1.7 per seed."""
    rng = np.random.default_rng(3)
    a = {s: rng.normal(0, scatter) for s in seeds}
    res = {}
    for h in (0.006, 0.0045, 0.003, 0.002):
        for s in seeds:
            q = 2.5e5 * (1 + a[s]) + 2.5e8 * h ** 1.7 + 2.5e5 * scatter * rng.normal()
            res[("element_size", h, s)] = dict(peak_q=q, peak_phi=30.0 * q / 2.5e5)
    return res


def test_seeds_wanted_follows_the_scatter():
    """Paired errors that scatter by 5 % per seed leave settings open at 3 seeds and ask for
    more; at 0.01 % every setting is decided and no seed is wanted."""
    cfg = accuracy.StudyConfig(**{**CFG.__dict__, "element_sizes": (0.006, 0.0045, 0.003, 0.002)})
    seeds = (1, 2, 3)
    wanted, still = study_mod.seeds_wanted(_res(0.05, seeds), cfg, seeds, knobs=("element_size",), boots=100)
    assert wanted > 3 and still and all(k == "element_size" and n > 3 for k, _, _, n in still)
    wanted, still = study_mod.seeds_wanted(_res(1e-4, seeds), cfg, seeds, knobs=("element_size",), boots=100)
    assert (wanted, still) == (3, [])


def test_grow_seeds_adds_what_is_wanted_up_to_the_cap():
    """Open settings at 3 seeds: the next seeds are added, as many as wanted but at most the
    cap, and the round is recorded; at the cap, or with nothing open, none."""
    cfg = accuracy.StudyConfig(**{**CFG.__dict__, "element_sizes": (0.006, 0.0045, 0.003, 0.002)})
    wanted, _ = study_mod.seeds_wanted(_res(0.05, (1, 2, 3)), cfg, (1, 2, 3), knobs=("element_size",), boots=100)
    lines: list = []
    st = accuracy.Study(config=cfg, seeds=(1, 2, 3))
    assert study_mod.grow_seeds(st, _res(0.05, (1, 2, 3)), ("element_size",), 5, lines.append, boots=100)
    assert st.seeds == (1, 2, 3, 4, 5) if wanted >= 5 else st.seeds == tuple(range(1, wanted + 1))
    assert st.facts["seed_rounds"][0]["seeds"] == 3 and st.facts["seed_rounds"][0]["wanted"] == wanted
    assert "seeds 4-" in lines[0]
    assert not study_mod.grow_seeds(st, {}, ("element_size",), len(st.seeds), lines.append, boots=100)   # at the cap
    calm = accuracy.Study(config=cfg, seeds=(1, 2, 3))
    assert not study_mod.grow_seeds(calm, _res(1e-4, (1, 2, 3)), ("element_size",), 40, lines.append, boots=100)
    assert calm.seeds == (1, 2, 3) and "seed_rounds" not in calm.facts


def test_peaks_of_takes_the_default_run_for_the_default_setting():
    res = {("default", None, 1): dict(peak_q=2.0, peak_phi=20.0),
           ("strain_rate", 1.0, 1): dict(peak_q=3.0, peak_phi=21.0)}
    cfg = accuracy.StudyConfig(**{**CFG.__dict__, "strain_rates": (1.0, DEFAULTS["strain_rate"])})
    peaks = study_mod.peaks_of(res, cfg, (1,), knobs=("strain_rate",))
    assert peaks["peak_q"]["strain_rate"] == {1.0: {1: 3.0}, DEFAULTS["strain_rate"]: {1: 2.0}}
    with pytest.raises(KeyError):
        peaks["peak_q"]["element_size"]
