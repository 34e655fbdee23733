"""Ensembles: statistics with known answers, a real Dask LocalCluster, a killed worker, a bad
scheduler address; the progress lines and the run.json provenance."""
import json
import math
import os
from dataclasses import dataclass

import numpy as np
import pytest
from scipy import stats

from taichidem.protocol.biaxial import BiaxialSpec
from taichidem.sample.packing import SampleSpec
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
                                  dashboard_address=None) as cluster, \
            ensemble.open_executor(scheduler=cluster.scheduler_address) as (executor, what):
            assert "2 workers" in str(what)
            assert (what.kind, what.workers, what.slots) == ("dask", 2, 2)
            assert what.address == cluster.scheduler_address
            results = ensemble.run_tasks(tasks, tmp_path, executor)
            workers = set(cluster.scheduler_info["workers"])
    for want, got in zip(local, results):
        for field in ("peak_q_Pa", "peak_phi_deg", "max_contraction", "final_eps_v", "steps"):
            assert got["summary"][field] == want[field], field
        # where it ran: a worker of the cluster, not this process; task.json keeps it
        assert got["worker"] in workers and got["pid"] != os.getpid() and got["wall_time_s"] > 0
    saved = json.loads((tmp_path / tasks[0].name / "task.json").read_text())
    assert (saved["host"], saved["pid"], saved["worker"]) == (results[0]["host"], results[0]["pid"],
                                                             results[0]["worker"])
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
    with ensemble.open_executor(workers=2) as (executor, what):
        assert (what.kind, what.workers, str(what)) == ("local", 2, "2 local worker processes")
        results = ensemble.run_tasks(tasks, tmp_path / "out", executor, function=_ensemble_faults.dies_once)
    assert (marks / "S-4-seed1.killed").exists()
    assert sorted(p.name for p in marks.glob("*.runs")) == sorted(f"{t.name}.runs" for t in tasks)
    assert all((marks / f"{t.name}.runs").read_text() == "1" for t in tasks)
    assert all(np.isfinite(r["summary"]["peak_q_Pa"]) for r in results)
    assert not list((tmp_path / "out").glob(".*"))  # no half-written task folder left


def test_unreachable_scheduler_is_one_clear_error():
    """A scheduler address nothing listens on: ValueError naming the address."""

    with pytest.raises(ValueError, match=r"tcp://127\.0\.0\.1:9.*cannot be reached"), \
            ensemble.open_executor(scheduler="tcp://127.0.0.1:9", timeout=2):
        pass


@dataclass
class _Job:
    name: str
    weight: float

    @property
    def label(self):
        return f"job {self.name}"

    def cost(self):
        return self.weight


def _job(job):
    return dict(ensemble.where(), wall_time_s=0.25, value=job.weight)


def test_in_process_tasks_and_the_progress_lines(capsys):
    """``run_tasks`` with no folder and no executor runs tasks of any kind here, longest first;
    ``Progress`` writes one line per finished task (name, label, host, pid, wall time) and keeps
    done / running / queued: 3 tasks on 2 slots, a kept one leaves the bar."""
    jobs = [_Job("a", 1.0), _Job("b", 3.0), _Job("c", 2.0)]
    progress = ensemble.Progress(4, 2, quiet=True)
    assert progress.bar.postfix == "running 2, queued 2"
    progress.finished(_Job("old", 0), dict(host="elsewhere", pid=7, wall_time_s=9.0), True)
    order = []
    def on_done(task, result, reused):
        order.append(task.name)
        progress.finished(task, result, reused)

    results = ensemble.run_tasks(jobs, None, None, function=_job, on_done=on_done)
    assert order == ["b", "c", "a"] and [r["value"] for r in results] == [1.0, 3.0, 2.0]
    assert (progress.done, progress.total) == (3, 3)
    assert progress.bar.postfix == "running 0, queued 0, 1 done before"
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "old: finished before, kept (job old) on elsewhere pid 7 in 9.0 s"
    assert lines[1] == f"b: done (job b) on {results[1]['host']} pid {os.getpid()} in 0.2 s"
    assert ensemble.IN_PROCESS.to_json()["kind"] == "in-process"


def test_run_json_records_the_executor_and_where_each_task_ran(tmp_path):
    """The biaxial app's provenance: run.json (rewritten atomically, its other keys kept) gains
    one execution per session (executor, workers, the tasks it ran) and, per finished task,
    host, pid, Dask worker, wall time and the session that ran it; a resumed session adds one."""
    from taichidem.studies.biaxial import record_provenance
    (tmp_path / "run.json").write_text(json.dumps(dict(format="x", fingerprint="f")))
    done = {"S-4-seed1": dict(host="h1", pid=11, worker=None, wall_time_s=1.5)}
    local = ensemble.ExecutorInfo("local", workers=2, slots=2)
    record_provenance(tmp_path, local, dict(started="t0", ran=["S-4-seed1"]), done)
    done["S-4-seed2"] = dict(host="h2", pid=22, worker="tcp://h2:1", wall_time_s=2.5)
    dask = ensemble.ExecutorInfo("dask", workers=4, slots=4, address="tcp://s:8786")
    record_provenance(tmp_path, dask, dict(started="t1", ran=["S-4-seed2"]), done)
    doc = json.loads((tmp_path / "run.json").read_text())
    assert (doc["format"], doc["fingerprint"]) == ("x", "f")
    assert [e["executor"]["kind"] for e in doc["executions"]] == ["local", "dask"]
    assert doc["executions"][1]["executor"] == dict(kind="dask", workers=4, slots=4, address="tcp://s:8786",
                                                    description="Dask cluster at tcp://s:8786 (4 workers)")
    assert doc["tasks"] == {"S-4-seed1": dict(host="h1", pid=11, worker=None, wall_time_s=1.5, execution=0),
                            "S-4-seed2": dict(host="h2", pid=22, worker="tcp://h2:1", wall_time_s=2.5,
                                              execution=1)}
    assert not list(tmp_path.glob(".*"))  # no temporary file left


def _fake_result(task, rows=6, q=1.0e6):
    """A finished task's result as run_task returns it, without a simulation."""
    from taichidem.protocol.measure import HISTORY_COLUMNS
    hist = {c: np.linspace(0.0, 1.0, rows) * (k + 1) for k, c in enumerate(HISTORY_COLUMNS)}
    hist["step"] = np.arange(rows) * 10
    return dict(summary=dict(_row(task.sample_id, task.sample.seed, q)), history=hist, table={},
                host="h", pid=1, wall_time_s=0.1)


def test_a_task_record_that_does_not_prove_itself_runs_again(tmp_path):
    """A finished task folder is reused only when task.json matches its own digest and that of
    the history.csv beside it: a truncated history, another run's history, an edited value or
    a missing history each make the task run again (reported through on_damaged), and the
    result that replaces it is the task's own."""
    (task,) = _tasks(seeds=(1,))[:1]
    other = ensemble.Task(task.sample_id, task.sample, BiaxialSpec(max_strain=0.02))

    def damage(kind):
        folder = tmp_path / kind
        folder.mkdir()
        ensemble.write_task(folder, task, _fake_result(task))
        hist, rec = folder / task.name / "history.csv", folder / task.name / "task.json"
        assert ensemble.task_state(folder, task)[1] is None and ensemble.task_done(folder, task)
        if kind == "truncated":
            hist.write_text("".join(hist.read_text().splitlines(keepends=True)[:4]))
        elif kind == "swapped":
            (tmp_path / "elsewhere").mkdir(exist_ok=True)
            ensemble.write_task(tmp_path / "elsewhere", other, _fake_result(other, rows=9))
            hist.write_bytes((tmp_path / "elsewhere" / other.name / "history.csv").read_bytes())
        elif kind == "edited":
            doc = json.loads(rec.read_text())
            doc["summary"]["peak_q_Pa"] = 9.9e9
            rec.write_text(json.dumps(doc))
        elif kind == "missing":
            hist.unlink()
        return folder

    for kind, word in (("truncated", "history.csv"), ("swapped", "history.csv"),
                       ("edited", "digest"), ("missing", "missing")):
        folder = damage(kind)
        data, why = ensemble.task_state(folder, task)
        assert data is None and word in why, (kind, why)
        seen, ran = [], []

        def function(t, ran=ran):
            ran.append(t.name)
            return _fake_result(t, q=2.0e6)

        (result,) = ensemble.run_tasks([task], folder, None, function=function,
                                       on_damaged=lambda t, why, seen=seen: seen.append((t.name, why)))
        assert ran == [task.name] and [n for n, _ in seen] == [task.name], kind
        assert result["summary"]["peak_q_Pa"] == 2.0e6
        again, why = ensemble.task_state(folder, task)
        assert why is None and again["summary"]["peak_q_Pa"] == 2.0e6
        assert len((folder / task.name / "history.csv").read_text().splitlines()) == 7  # header + 6 rows


def test_a_service_that_is_not_a_scheduler_is_one_clear_error():
    """Something listens at the --scheduler address but is not Dask (it answers every connection
    with an HTTP reply): one ValueError naming the address, no traceback of Dask's internals,
    within the connection timeout."""
    import socket
    import threading
    import time
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    port = server.getsockname()[1]
    stop = threading.Event()

    def answer():
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            with conn:
                conn.sendall(b"\xff" * 64)  # a length prefix of 2^64 - 1 bytes to Dask
    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    t0 = time.time()
    try:
        with pytest.raises(ValueError, match=rf"tcp://127\.0\.0\.1:{port}"), \
                ensemble.open_executor(scheduler=f"tcp://127.0.0.1:{port}", timeout=3):
            pass
    finally:
        stop.set()
        thread.join()
        server.close()
    assert time.time() - t0 < 30
