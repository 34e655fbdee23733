"""Ensembles of independent biaxial runs: tasks, executors (local processes or Dask), statistics.

Owns: ``Task`` (one sample run: its ``SampleSpec`` and ``BiaxialSpec``), ``run_task`` (what a
worker does: make the sample, run the test to the end, return the summary row and the history),
``where`` (the host, pid and Dask worker a task ran on), ``open_executor`` (local worker
processes, one per core and each Taichi single-threaded, or a Dask cluster through
``distributed.Client``; with ``ExecutorInfo``, what run.json records of it), ``run_tasks``
(submit the tasks longest first, write each finished task's folder atomically as it comes back,
run again a task whose worker died, skip tasks whose folder is already complete; other studies
give their own task function and no folder), ``Progress`` (one bar over the tasks: done,
running, queued, ETA; one line per finished task), and the ensemble statistics (``interval``:
mean, standard deviation and 95 % confidence interval; ``resolved``; ``ensemble_table``: per
shape, and the paired comparison of every two shapes over their common seeds).

Workers return their results to the client, which writes them: a cluster needs no shared file
system, and a task folder is complete exactly when its ``task.json`` is there (the folder is
written under a temporary name and renamed at once) and proves itself: its own digest and that
of its ``history.csv`` (``task_state``); a folder that fails is run again.

Over 500 lines because a task's whole life is here, from what it is to where it runs, how its
folder is written and proved, and the statistics of the finished ensemble; the task folders
would be the piece to split out first.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import hashlib
import json
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import stats  # slow to import: only when needed
from tqdm import tqdm

from taichidem.engine import runtime
from taichidem.engine.errors import one_line_warnings
from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
from taichidem.protocol.measure import HISTORY_COLUMNS, History
from taichidem.protocol.preparation import make_sample
from taichidem.record.files import file_sha256
from taichidem.record.history import HistoryWriter
from taichidem.record.identity import conditions, fingerprint
from taichidem.record.summary import UNDEFINED_FIELDS, to_json
from taichidem.sample.packing import SampleSpec

#: Quantities of the ensemble table: summary field, scale for printing, label.
QUANTITIES = (("peak_q_Pa", 1e-6, "peak q [MPa]"), ("peak_phi_deg", 1.0, "peak phi [deg]"),
              ("max_contraction", 100.0, "max contraction [%]"), ("final_eps_v", 100.0, "final eps_v [%]"))


@dataclass(frozen=True)
class Task:
    """One sample run. sample_id: the shape's id (e.g. "S-1"); sample: what sample to make
    (edges, box, seed, ...); protocol: the biaxial test to run on it; fast_math: the opt-in
    CPU-dependent arithmetic (``taichidem.engine.runtime.init``); arch: the Taichi backend its
    worker starts (``runtime.init``; the key holds it unless it is "cpu")."""
    sample_id: str
    sample: SampleSpec
    protocol: BiaxialSpec
    folder: str | None = None
    fast_math: bool = False
    arch: str = "cpu"

    @property
    def name(self) -> str:
        """The task's folder name: ``folder`` if given, else sample id and seed."""
        return self.folder or f"{self.sample_id}-seed{self.sample.seed}"

    @property
    def label(self) -> str:
        """Sample id and seed, for the progress lines."""
        return f"{self.sample_id}, seed {self.sample.seed}"

    def key(self) -> str:
        """The fingerprint (``taichidem.record.identity``) of everything that determines the
        task's result: both specs and the code version. A finished task folder counts for this
        task only if its key matches."""
        return fingerprint(json.loads(json.dumps(dict(sample=asdict(self.sample),
                                                      protocol=asdict(self.protocol),
                                                      **({"fast_math": True} if self.fast_math else {}),
                                                      **({"arch": self.arch} if self.arch != "cpu" else {})),
                                                 default=str)))

    def cost(self) -> float:
        """A relative cost estimate for ordering, longest first: the shear steps scale with the
        disc count over the critical step, which the sharpest corners (fewest edges) make
        smallest; a disc sample costs about 1/15 of a square one (measured: S-1..S-4 took
        135 / 77 / 68 / 9 s on one core)."""
        area = self.sample.width * self.sample.height
        relative = {0: 0.07, 3: 1.2, 4: 1.0, 5: 0.7, 6: 0.57, 7: 0.53}.get(self.sample.edges, 0.5)
        return area * relative


def where() -> dict:
    """Where this process runs: host name, pid and, in a Dask worker, the worker's address
    (else None)."""
    worker = None
    if "distributed" in sys.modules:  # only a Dask worker (or client) has imported it
        from distributed import get_worker
        with contextlib.suppress(ValueError):
            worker = get_worker().address
    return dict(host=socket.gethostname(), pid=os.getpid(), worker=worker)


def run_task(task: Task, threads: int = 1, measures=None) -> dict:
    """Run ``task`` in this process (a worker): Taichi started once per process with
    ``threads`` threads, the sample made, the biaxial test run to the end. Returns the summary
    row (``BiaxialRun.summary``; with ``measures``, an importable function of the finished
    ``BiaxialRun``, the dict it returns added to it), the history columns, ``where`` it ran
    (host, pid, worker), the ``conditions`` that decided its bytes
    (``taichidem.record.identity.conditions``: CPU, fast math, versions) and the wall time [s].
    A worker started with other arithmetic settings than the task's refuses it
    (RuntimeError)."""
    info = runtime.ensure_init(arch=task.arch, threads=threads, fast_math=task.fast_math)
    if info.get("fast_math") != task.fast_math or info.get("precision") != "f64" or info.get("arch") != task.arch:
        raise RuntimeError(f"run_task: this worker's Taichi runs with arch {info.get('arch')}, fast_math="
                           f"{info.get('fast_math')}, precision {info.get('precision')}; the task {task.label} "
                           f"needs arch {task.arch}, fast_math={task.fast_math}, f64: run it on a fresh worker process")
    t0 = time.perf_counter()
    sample = make_sample(task.sample)
    run = BiaxialRun(sample, task.protocol)
    try:
        run.run()
        summary = run.summary(task.sample_id)
        if measures is not None:
            summary.update(measures(run))
        history = {c: getattr(run.history(), c).tolist() for c in HISTORY_COLUMNS}
        table = sample.table_row()
    finally:
        run.destroy()
    return dict(summary=summary, history=history, table=table, **where(), conditions=conditions(),
                wall_time_s=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# executors

def _worker_start(parent: int | None = None):
    # each worker process is single-threaded in Taichi: the cores are shared out as processes
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    one_line_warnings()   # as the app that started the workers prints them
    if parent is not None:
        _die_with(parent)


def _die_with(parent: int) -> None:
    """Linux: have the kernel SIGKILL this worker when the process that started it dies, a kill
    -9 included (prctl PR_SET_PDEATHSIG), so that no orphan goes on computing, holding the
    caller's terminal, after its client is gone; if the parent died before this call, exit now.
    Elsewhere nothing is done (the pool's own shutdown stops the workers of a parent that exits)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)   # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:
        os._exit(1)


@dataclass(frozen=True)
class ExecutorInfo:
    """What runs the tasks, as run.json records it. kind: "local" (worker processes on this
    machine), "dask" (a cluster) or "in-process" (one after another, no workers); address: the
    Dask scheduler's; workers: worker processes (a cluster's when connected); slots: tasks they
    run at once (a cluster's worker threads). ``str()``: the description printed."""
    kind: str
    workers: int
    slots: int
    address: str | None = None

    def __str__(self) -> str:
        if self.kind == "dask":
            return f"Dask cluster at {self.address} ({self.workers} workers)"
        if self.kind == "in-process":
            return "this process (one task after another)"
        return f"{self.workers} local worker process{'es' if self.workers > 1 else ''}"

    def to_json(self) -> dict:
        return dict(asdict(self), description=str(self))


IN_PROCESS = ExecutorInfo("in-process", workers=1, slots=1)
"""The ``ExecutorInfo`` of ``run_tasks(..., executor=None)``."""


@contextlib.contextmanager
def open_executor(*, workers: int | None = None, scheduler: str | None = None, timeout: float | None = None):
    """A ``concurrent.futures``-style executor: with ``scheduler`` (an address such as
    ``tcp://HOST:8786``) a ``distributed.Client`` of that Dask cluster, else a pool of
    ``workers`` local processes (default: one per core), started with "spawn" (each worker
    starts its own Taichi). Yields (executor, ``ExecutorInfo``). A scheduler that cannot be
    reached within ``timeout`` seconds (default $TAICHIDEM_CONNECT_TIMEOUT, else 10) raises
    ValueError naming the address."""
    if timeout is None:
        timeout = float(os.environ.get("TAICHIDEM_CONNECT_TIMEOUT", "10"))
    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise ValueError("--scheduler needs the Dask 'distributed' package: "
                             "pip install 'taichidem[cluster]'") from None
        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ValueError(f"scheduler {scheduler!r} cannot be reached ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else 'no answer'}); start one "
                             "with 'dask scheduler' and give its tcp://HOST:PORT") from None
        except Exception as exc:  # something answered, not as a Dask scheduler (garbage, a web server)
            raise ValueError(f"scheduler {scheduler!r} did not answer as a Dask scheduler "
                             f"({type(exc).__name__}: {(str(exc).splitlines() or ['?'])[0][:200]}); "
                             "give the tcp://HOST:PORT that 'dask scheduler' prints") from None
        try:
            now = client.scheduler_info().get("workers", {})
            yield client, ExecutorInfo("dask", workers=len(now), address=scheduler,
                                       slots=sum(int(w.get("nthreads", 1)) for w in now.values()))
        finally:
            client.close()
        return
    count = workers or os.cpu_count() or 1
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=count, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_start,
        initargs=(os.getpid(),))
    try:
        yield pool, ExecutorInfo("local", workers=count, slots=count)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# ---------------------------------------------------------------------------------------------
# task folders

def _record_digest(doc: dict) -> str:
    """sha256 of a task record's canonical JSON, its own ``record_sha256`` left out."""
    body = {k: v for k, v in doc.items() if k != "record_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def task_state(folder: Path, task: Task) -> tuple[dict | None, str | None]:
    """(the saved result of ``task`` in ``folder``, None) when its folder is complete and
    proves itself: ``task.json`` for these settings (its key), its own digest
    (``record_sha256``: an edited value fails it) and the digest of the ``history.csv`` beside
    it (``history_sha256``: a truncated or swapped history fails it). Otherwise (None, why):
    why is None where there is no record (a task not run yet), else a phrase naming the file
    that failed."""
    path = Path(folder) / task.name / "task.json"
    try:
        text = path.read_text()
    except OSError:
        return None, None
    try:
        data = json.loads(text)
    except ValueError:
        return None, f"{path} is not JSON"
    if not isinstance(data, dict) or data.get("key") != task.key():
        return None, f"{path} is for other settings"
    if data.get("record_sha256") != _record_digest(data):
        return None, f"{path} does not match its digest (edited or damaged)"
    try:
        history = file_sha256(path.parent / "history.csv")
    except OSError:
        return None, f"{path.parent / 'history.csv'} is missing"
    if history != data.get("history_sha256"):
        return None, (f"{path.parent / 'history.csv'} is not the history its task.json recorded "
                      "(truncated, edited or from another run)")
    return data, None


def task_done(folder: Path, task: Task) -> dict | None:
    """The saved result of ``task`` in ``folder``, or None if the task is not done there, or
    its record does not prove itself (``task_state``)."""
    return task_state(folder, task)[0]


def write_task(folder: Path, task: Task, result: dict) -> Path:
    """Write a finished task's folder (``task.json`` with the summary row, host and wall
    time; ``history.csv``) atomically: under a temporary name, then renamed."""
    folder = Path(folder)
    final = folder / task.name
    tmp = Path(tempfile.mkdtemp(prefix=f".{task.name}.", dir=folder))
    try:
        with HistoryWriter(tmp / "history.csv", HISTORY_COLUMNS) as writer:
            for row in History.from_columns(result["history"]).rows():
                writer.write(row)
        info = {k: v for k, v in result.items() if k != "history"}
        doc = to_json(dict(info, key=task.key(), name=task.name, sample=asdict(task.sample),
                           protocol=asdict(task.protocol),
                           history_sha256=file_sha256(tmp / "history.csv")),
                      "task.json", UNDEFINED_FIELDS)
        doc["record_sha256"] = _record_digest(doc)
        (tmp / "task.json").write_text(json.dumps(doc, indent=1))
        if final.exists():
            shutil.rmtree(final)  # a folder of other settings (task_done said no)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def clean_partial(folder: Path) -> None:
    """Remove temporary task folders left by a killed client."""
    for path in Path(folder).glob(".*.*"):
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)


def run_tasks(tasks, folder, executor, *, on_done=None, retries: int = 2, function=run_task,
              workers: int | None = None, on_damaged=None) -> list[dict]:
    """Run every task not already done in ``folder``, longest first, on ``executor``; write
    each result as it arrives; return the results in the order of ``tasks``.

    ``on_done(task, result, reused)`` is called per task (``reused``: found done: its record
    proves itself, ``task_state``); ``on_damaged(task, why)`` for a task whose record is there
    but fails its checks: it runs again (nothing of a record that fails is kept). A task whose
    worker died (a local process killed: the pool breaks) is submitted again, up to ``retries``
    times, on a fresh pool when the executor is a local one; tasks that finished are never run
    again. A task that raised an exception of its own (bad settings, a simulation error) stops
    the ensemble with that exception. ``function``: what a worker runs per task (``run_task``;
    another one, importable by the workers, for tests and other studies). ``workers``: the size
    of a fresh local pool after a worker died (default one per core).

    ``folder`` None: no task folders (nothing found done, nothing written; the results are only
    returned and given to ``on_done``): tasks of any kind with a ``name`` and a ``cost()``.
    ``executor`` None: the tasks run in this process, one after another."""
    results: dict[str, dict] = {}
    if folder is not None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        clean_partial(folder)
        for task in tasks:
            done, why = task_state(folder, task)
            if done is not None:
                results[task.name] = done
                if on_done:
                    on_done(task, done, True)
            elif why is not None and on_damaged is not None:
                on_damaged(task, why)
    todo = sorted((t for t in tasks if t.name not in results), key=lambda t: -t.cost())
    if executor is None:
        for task in todo:
            results[task.name] = _finished(folder, task, function(task), on_done)
        return [results[t.name] for t in tasks]
    attempts = {t.name: 0 for t in todo}
    pool, own = executor, []
    workers = workers or os.cpu_count() or 1
    try:
        while todo:
            futures = {pool.submit(function, task): task for task in todo}
            todo = []
            completed = _dask_as_completed(futures) if _is_dask(pool) else \
                concurrent.futures.as_completed(futures)
            for future in completed:
                task = futures[future]
                try:
                    result = future.result()
                except concurrent.futures.process.BrokenProcessPool:
                    attempts[task.name] += 1
                    if attempts[task.name] > retries:
                        raise RuntimeError(f"task {task.name}: its worker died "
                                           f"{attempts[task.name]} times") from None
                    todo.append(task)
                    continue
                results[task.name] = _finished(folder, task, result, on_done)
            if todo:  # a killed worker broke the local pool for good: go on with a fresh one
                pool = concurrent.futures.ProcessPoolExecutor(
                    max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                    initializer=_worker_start, initargs=(os.getpid(),))
                own.append(pool)
    finally:
        for extra in own:
            extra.shutdown(wait=True, cancel_futures=True)
    return [results[t.name] for t in tasks]


def run_study(tasks, function, *, workers=None, scheduler=None, on_done=None, say=print):
    """The tasks of a study on local workers (``workers``, default one per core) or on the
    Dask cluster at ``scheduler``, with no task folders (``run_tasks``); ``say`` gets the line
    naming the executor. Returns (results in the order of ``tasks``, the ``ExecutorInfo``)."""
    with open_executor(workers=workers, scheduler=scheduler) as (executor, info):
        say(f"on {info.kind}: {info.slots} slots")
        results = run_tasks(tasks, None, executor, on_done=on_done, function=function, workers=workers)
    return results, info


def _finished(folder, task, result, on_done):
    if folder is not None:
        write_task(folder, task, result)
    if on_done:
        on_done(task, result, False)
    return result


def _is_dask(executor) -> bool:
    return type(executor).__module__.startswith("distributed")


def _dask_as_completed(futures):
    from distributed import as_completed
    return as_completed(list(futures))


# ---------------------------------------------------------------------------------------------
# progress

class Progress:
    """One progress bar over ``total`` tasks (tqdm, on stderr: done / total and its ETA; in the
    postfix how many run and how many wait) and one line per finished task (on ``file``): its
    name, ``label`` (sample and seed), where it ran (host, pid, Dask worker), its wall time and
    ``detail(result)``.
    Use ``finished`` as ``run_tasks``'s ``on_done``. A task found done (``reused``) is one line
    and leaves the bar, so that the ETA is that of the tasks run now.

    Running is an estimate, min(``slots``, tasks not done), and queued the rest: the executor is
    not asked. A local pool marks as running every call it has put in its call queue (up to its
    workers + 1 besides those running), and a Dask future says "pending" both queued and running,
    so neither tells cheaply which tasks run. The estimate is exact while every slot is busy; it
    runs high between a task's end and the next one's start, and at the end of a round of tasks
    whose successors are submitted only after it (the accuracy study's rounds)."""

    def __init__(self, total: int, slots: int, *, quiet: bool = False, desc: str = "tasks",
                 detail=None, file=None):
        # the bar on stderr, the lines on ``file`` (default stdout)
        self.slots, self.detail, self.file = max(int(slots), 1), detail, file or sys.stdout
        self.bar = tqdm(total=total, desc=desc, unit="task", disable=quiet, file=sys.stderr)
        self.total, self.done, self.kept = total, 0, 0   # (a disabled tqdm bar counts nothing)
        self._postfix()
        self.bar.refresh()

    def _postfix(self) -> None:
        left = self.total - self.done
        running = min(self.slots, left)
        self.bar.set_postfix_str(f"running {running}, queued {left - running}"
                                 + (f", {self.kept} done before" if self.kept else ""), refresh=False)

    def finished(self, task, result: dict, reused: bool) -> None:
        where_ = f"{result.get('host')} pid {result.get('pid')}" + \
            (f" (worker {result['worker']})" if result.get("worker") else "")
        status = "finished before, kept" if reused else "done"
        label = getattr(task, "label", None)
        self.bar.write(f"{task.name}: {status}{f' ({label})' if label else ''} on {where_} in "
                       f"{result.get('wall_time_s', float('nan')):.1f} s"
                       + (self.detail(result) if self.detail else ""), file=self.file)
        if reused:
            self.kept += 1
            self.total -= 1
            self.bar.total = self.total
            self._postfix()
            self.bar.refresh()
        else:
            self.done += 1
            self._postfix()
            self.bar.update(1)

    def write(self, text: str) -> None:
        self.bar.write(text, file=self.file)

    def close(self) -> None:
        self.bar.close()


# ---------------------------------------------------------------------------------------------
# statistics

def interval(values) -> dict:
    """Mean, sample standard deviation (n - 1) and the 95 % confidence interval of the mean
    (Student's t with n - 1 degrees of freedom; none for n = 1)."""
    values = np.asarray(values, dtype=np.float64)
    n = values.size
    mean = float(np.mean(values))
    std = float(np.std(values, ddof=1)) if n > 1 else 0.0
    half = float("nan")
    if n > 1:
        half = float(stats.t.ppf(0.975, n - 1) * std / np.sqrt(n))
    return dict(n=int(n), mean=mean, std=std, ci95=[mean - half, mean + half], values=values.tolist())


def resolved(iv: dict) -> bool:
    """Whether an ``interval`` of differences resolves them: its 95 % interval excludes zero."""
    return bool(iv["ci95"][0] > 0 or iv["ci95"][1] < 0)


def ensemble_table(rows: list[dict], *, order=None) -> dict:
    """Ensemble statistics of summary rows (each with ``id``, ``seed`` and the QUANTITIES).

    Returns {"shapes": {id: {quantity: interval}}, "pairs": [{a, b, quantity, seeds, a_greater,
    mean_difference, ci95}]}: for every two shapes (in ``order``, default the order of first
    appearance) and every quantity, the paired comparison over the seeds both have: in how many
    seeds a's value exceeds b's, and the mean and 95 % confidence interval of a - b."""
    ids = list(order) if order else list(dict.fromkeys(r["id"] for r in rows))
    by_id = {i: {int(r["seed"]): r for r in rows if r["id"] == i} for i in ids}
    shapes = {}
    for i in ids:
        shapes[i] = {q: interval(np.array([float(r[q]) for r in by_id[i].values()]))
                     for q, _, _ in QUANTITIES if by_id[i]}
    pairs = []
    for k, a in enumerate(ids):
        for b in ids[k + 1:]:
            seeds = sorted(set(by_id[a]) & set(by_id[b]))
            for q, _, _ in QUANTITIES:
                if not seeds:
                    continue
                diff = np.array([float(by_id[a][s][q]) - float(by_id[b][s][q]) for s in seeds])
                iv = interval(diff)
                pairs.append(dict(a=a, b=b, quantity=q, seeds=len(seeds),
                                  a_greater=int(np.sum(diff > 0)), mean_difference=iv["mean"],
                                  ci95=iv["ci95"], resolved=resolved(iv)))
    return dict(shapes=shapes, pairs=pairs)


def format_table(table: dict) -> str:
    """The ensemble table as text: per shape mean +- std [95 % CI], then the paired peak q
    comparisons."""
    lines = [f"{'sample':7} {'n':>3} " + " ".join(f"{label:>30}" for _, _, label in QUANTITIES)]
    for sid, quantities in table["shapes"].items():
        cells = []
        for q, scale, _ in QUANTITIES:
            iv = quantities[q]
            lo, hi = (scale * v for v in iv["ci95"])
            cells.append(f"{scale * iv['mean']:8.3f} +- {scale * iv['std']:6.3f} [{lo:6.3f},{hi:6.3f}]")
        n = next(iter(quantities.values()))["n"]
        lines.append(f"{sid:7} {n:>3} " + " ".join(f"{c:>30}" for c in cells))
    lines.append("")
    lines.append("paired peak q (a - b over common seeds): seeds with a > b, mean [95 % CI] MPa")
    for p in table["pairs"]:
        if p["quantity"] == "peak_q_Pa":
            lo, hi = (1e-6 * v for v in p["ci95"])
            lines.append(f"  {p['a']} - {p['b']}: {p['a_greater']}/{p['seeds']}, "
                         f"{1e-6 * p['mean_difference']:+.3f} [{lo:+.3f}, {hi:+.3f}]"
                         + ("" if p["resolved"] else "  (not resolved)"))
    return "\n".join(lines)
