"""Ensembles: statistics with known answers, a real Dask LocalCluster, a killed worker, a bad
scheduler address."""
import math

import numpy as np
import pytest
from scipy import stats

from taichidem.build.packing import SampleSpec
from taichidem.protocol.biaxial import BiaxialSpec
from taichidem.studies import ensemble

TINY = BiaxialSpec(max_strain=0.002, record_strain=0.001, strain_rate=2.0)


def _tasks(seeds=(1, 2)):
    return [ensemble.Task(sid, SampleSpec(edges=edges, width=0.06, height=0.12, seed=seed), TINY)
            for sid, edges in (("S-1", 4), ("S-4", 0)) for seed in seeds]


def _row(sid, seed, q):
    return dict(id=sid, seed=seed, peak_q_Pa=q, peak_phi_deg=30.0, max_contraction=0.01, final_eps_v=0.0)


def test_ensemble_statistics_known_answers():
    """Mean, sample std and the Student-t 95 % interval of 1..5 MPa; a constant paired
    difference of 0.5 MPa is resolved in 5 of 5 seeds; equal shapes are not (1e-12)."""
    rows = [_row("A", s, 1e6 * s) for s in range(1, 6)] + [_row("B", s, 1e6 * s - 5e5) for s in range(1, 6)]
    rows += [_row("C", s, 1e6 * s + (1e5 if s % 2 else -1e5)) for s in range(1, 6)]
    table = ensemble.ensemble_table(rows)
    a = table["shapes"]["A"]["peak_q_Pa"]
    half = stats.t.ppf(0.975, 4) * math.sqrt(2.5) * 1e6 / math.sqrt(5)
    assert a["n"] == 5 and a["mean"] == pytest.approx(3e6, rel=1e-12)
    assert a["std"] == pytest.approx(math.sqrt(2.5) * 1e6, rel=1e-12)
    assert a["ci95"] == pytest.approx([3e6 - half, 3e6 + half], rel=1e-12)
    ab = next(p for p in table["pairs"] if (p["a"], p["b"], p["quantity"]) == ("A", "B", "peak_q_Pa"))
    assert ab["a_greater"] == 5 and ab["seeds"] == 5 and ab["resolved"]
    assert ab["mean_difference"] == pytest.approx(5e5, rel=1e-12)
    ac = next(p for p in table["pairs"] if (p["a"], p["b"], p["quantity"]) == ("A", "C", "peak_q_Pa"))
    assert ac["a_greater"] == 2 and not ac["resolved"]   # +-0.1 MPa noise around equal means
    assert "not resolved" in ensemble.format_table(table)


@pytest.mark.slow
def test_local_cluster_gives_the_in_process_results(tmp_path):
    """A 2-shape x 2-seed tiny study on a Dask LocalCluster (2 worker processes, loopback)
    gives, task for task, the same summary values as running each task in this process."""
    import distributed
    tasks = _tasks()
    local = [ensemble.run_task(t)["summary"] for t in tasks]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        with ensemble.open_executor(scheduler=cluster.scheduler_address) as (executor, what):
            assert "2 workers" in what
            results = ensemble.run_tasks(tasks, tmp_path, executor)
    for want, got in zip(local, results):
        for field in ("peak_q_Pa", "peak_phi_deg", "max_contraction", "final_eps_v", "steps"):
            assert got["summary"][field] == want[field], field
    # every task folder is complete and found done by a second pass, which runs nothing
    calls = []
    again = ensemble.run_tasks(tasks, tmp_path, executor=None, on_done=lambda t, r, reused: calls.append(reused))
    assert calls == [True] * 4 and [r["summary"]["peak_q_Pa"] for r in again] == [w["peak_q_Pa"] for w in local]


@pytest.mark.slow
def test_killed_worker_task_runs_again_and_finished_ones_do_not(tmp_path, monkeypatch):
    """A worker killed (SIGKILL) in the middle of a task: the study completes, the killed task
    runs again on a fresh pool, and every task finishes exactly once."""
    marks = tmp_path / "marks"
    marks.mkdir()
    monkeypatch.setenv("TAICHIDEM_FAULT_MARKS", str(marks))
    monkeypatch.setenv("TAICHIDEM_FAULT_TASK", "S-4-seed1")
    import _ensemble_faults
    tasks = [ensemble.Task("S-4", SampleSpec(edges=0, width=0.06, height=0.12, seed=seed), TINY)
             for seed in (1, 2, 3)]
    with ensemble.open_executor(workers=2) as (executor, _):
        results = ensemble.run_tasks(tasks, tmp_path / "out", executor, function=_ensemble_faults.dies_once)
    assert (marks / "S-4-seed1.killed").exists()
    assert sorted(p.name for p in marks.glob("*.runs")) == sorted(f"{t.name}.runs" for t in tasks)
    assert all((marks / f"{t.name}.runs").read_text() == "1" for t in tasks)
    assert all(np.isfinite(r["summary"]["peak_q_Pa"]) for r in results)
    assert not list((tmp_path / "out").glob(".*"))  # no half-written task folder left


def test_unreachable_scheduler_is_one_clear_error():
    """A scheduler address nothing listens on: ValueError naming the address."""

    with pytest.raises(ValueError, match=r"tcp://127\.0\.0\.1:9.*cannot be reached"):
        with ensemble.open_executor(scheduler="tcp://127.0.0.1:9", timeout=2):
            pass
