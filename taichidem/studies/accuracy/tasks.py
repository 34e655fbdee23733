"""The accuracy study's runs as tasks, and one round of them on an executor.

Owns: ``StudyTask`` (one sample making or shear, its key in the results and its name),
``run_study_task`` (what a worker does for one) and ``run_round`` (one round of tasks on local
worker processes, a Dask cluster or here, through ``taichidem.studies.ensemble.run_tasks``;
each finished one kept in a ``store.RunStore`` and found there again, so a killed study
continues). ``study`` and ``representation`` make the tasks.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from taichidem.engine import runtime
from taichidem.engine.errors import SimulationError
from taichidem.protocol.preparation import make_sample
from taichidem.studies import ensemble
from taichidem.studies.accuracy.config import Study
from taichidem.studies.accuracy.runs import biaxial, remesh_sample
from taichidem.studies.accuracy.store import RunStore
from taichidem.studies.accuracy.time_step import packing_stability


@dataclass
class StudyTask:
    """One run of the study, a task of ``taichidem.studies.ensemble.run_tasks``: ``kind``
    "sample" (make the seed's sample at the default h), "remesh" (that packing re-meshed at
    h = ``value``, consolidated and sheared), "shear" (the seed's consolidated sample sheared
    with ``knob`` = ``value``; knob "default": the default run) or "made" (a sample of its own,
    ``inputs["sample"]`` or made from ``inputs["sample_spec"]``, consolidated and sheared: the
    representations). ``inputs``: what the run needs (specs, samples); ``weight``: its relative
    cost, for the order (longest first)."""
    kind: str
    knob: str
    value: object
    seed: int
    inputs: dict = field(default_factory=dict, repr=False)
    weight: float = 1.0

    @property
    def key(self) -> tuple:
        return (self.knob, self.value, self.seed)

    @property
    def name(self) -> str:
        """Knob (or "sample"), value and seed, e.g. ``strain_rate-1-seed2``."""
        value = "" if self.value is None else f"-{self.value:g}" if isinstance(self.value, (int, float)) \
            else f"-{self.value}"
        return self.knob + value + f"-seed{self.seed}"

    def cost(self) -> float:
        return self.weight


def run_study_task(task: StudyTask) -> dict:
    """What a worker does for a ``StudyTask`` (Taichi single-threaded unless this process
    started it already): returns value (the Sample made, or ``biaxial``'s result, with the
    consolidated sample for "remesh" only), ``ensemble.where`` it ran and its wall time [s].
    A shear that the run guard stops (``SimulationError``: e.g. a time step past the stable
    one) is a result, not an error of the study: value {"failed": the guard's message, "step"},
    and so is a representation ("made") that fails; a sample or a re-meshed one that fails
    stops the study, naming the task."""
    runtime.ensure_init(threads=1)
    t0 = time.perf_counter()
    try:
        value = _task_value(task, t0)
    except SimulationError as exc:
        if task.kind not in ("shear", "made"):
            raise SimulationError(f"{task.name}: {exc}", step=exc.step, body=exc.body,
                                  quantity=exc.quantity) from None
        value = dict(failed=str(exc), step=exc.step)
    return dict(value=value, **ensemble.where(), wall_time_s=time.perf_counter() - t0)


def _task_value(task: StudyTask, t0: float):
    i = task.inputs
    if task.kind == "sample":
        value = make_sample(i["spec"])
    elif task.kind == "remesh":
        sample = remesh_sample(i["sample"], task.value, settle_steps_max=i["settle_steps_max"])
        regrow = time.perf_counter() - t0
        value = dict(biaxial(sample, i["spec"]), regrow_time_s=regrow)
    elif task.kind == "made":
        sample = i["sample"] if "sample" in i else make_sample(i["sample_spec"])
        made = time.perf_counter() - t0
        value = dict(biaxial(sample, i["spec"]), generation_time_s=made)
    else:
        stability = i.get("stability")
        value = biaxial(i["sample"], i["spec"], skin_factor=i.get("skin_factor"),
                        check_every=i.get("check_every", 0),
                        after=None if stability is None else
                        (lambda run: packing_stability(run.simulation, *stability)))
        value.pop("consolidated")
    return value


def run_round(study: Study, res: dict, tasks, what: str, *, executor, progress, workers=None, bar=None,
              store: RunStore | None = None) -> None:
    """Run ``tasks`` (``StudyTask``) on ``executor`` (None: here, one after another) and put
    each result's value in ``res`` under its key as it arrives; a task already in ``res``, or
    found in ``store`` (a damaged record is named by ``progress`` and runs again), is not run.
    Every finished task is written to ``store``, told to ``bar`` (an ``ensemble.Progress``) and
    goes to ``study.facts["tasks"]`` (where it ran, its wall time); ``progress`` gets one line
    with how many run (``what``)."""
    def on_done(task, result, reused):
        if store is not None and not reused:
            store.save(task, result)
        if bar is not None:
            bar.finished(task, result, reused)
        res[task.key] = result["value"]
        study.facts.setdefault("tasks", {})[task.name] = {k: result[k] for k in ("host", "pid", "worker",
                                                                                  "wall_time_s")}

    todo = []
    for task in tasks:
        if task.key in res:
            continue
        found, why = (None, None) if store is None else store.load(task)
        if why is not None:
            progress(f"{why}: it runs again")
        if found is None:
            todo.append(task)
        else:
            on_done(task, found, True)
    progress(f"{what}: {len(todo)} tasks" + (f" ({len(tasks) - len(todo)} done before)" if len(todo) < len(tasks)
                                             else ""))
    ensemble.run_tasks(todo, None, executor, on_done=on_done, function=run_study_task, workers=workers)
