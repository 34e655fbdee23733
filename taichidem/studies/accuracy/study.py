"""The accuracy study that chains the six knobs: its tasks, the resolution of each knob's effect,
the costs.

Owns: ``run_study``; ``add_parts`` (the representations or the paper-box check added to a
finished study); the study's sample making and shears as rounds of tasks (``run_tasks_of``,
``task_count``; ``tasks.StudyTask`` run through ``taichidem.studies.ensemble`` on local worker
processes or a Dask cluster, each finished one kept in a ``store.RunStore`` so a killed study
continues);
``resolution`` (whether each setting's paired difference in peak q is resolved against the seed
scatter); ``converged`` (each converging knob's reference and every setting's error against it,
``convergence``); ``peaks_of``, ``seeds_wanted`` and ``grow_seeds`` (the seeds the study adds
while a setting is open); ``apply_costs`` (the cost of every row). The knobs: ``element_size``,
``time_step``, ``strain_rate``, ``precision``, ``skin``, ``representation`` (each module says
what its error is measured against); the runs they share: ``runs``; the per-seed rows:
``rows``. The report of the full study: docs/accuracy.md.

Seeds. Every shear of a sample (each h, rate, time-step safety and skin, and f32 against f64)
runs for every seed, each seed's runs against the same seed's reference (same packing). The h
and rate tables report mean +- standard deviation over seeds of the paired difference, and the
sample-to-sample scatter of peak q (standard deviation over seeds, pooled over the settings);
``resolution`` says for every knob and setting whether the paired difference in peak q is
resolved against the seed scatter: its 95 % confidence interval over seeds (Student's t,
``taichidem.studies.ensemble.interval``) excludes zero. The time-step, skin and precision tables
show the first seed (the timing, the collision and stability tests are seed-free or one-seed).

Where the runs run. Making the samples (one task per seed), the element-size runs (one per seed
and h) and the shears of the consolidated samples (one per seed and setting) are tasks of
``taichidem.studies.ensemble.run_tasks``: on local worker processes (one per core, each Taichi
single-threaded), a Dask cluster, or one after another in this process; results are bitwise the
same. The collision ensemble, the interleaved timing and the precision workers run here, after
the tasks, on an otherwise idle machine (they time things).
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from taichidem.record.identity import code_version
from taichidem.studies import ensemble
from taichidem.studies.accuracy import convergence
from taichidem.studies.accuracy.config import (
    DEFAULTS,
    KNOBS,
    Study,
    StudyConfig,
    is_default,
)
from taichidem.studies.accuracy.element_size import element_size_rows
from taichidem.studies.accuracy.paper_box import KNOB as PAPER_BOX
from taichidem.studies.accuracy.paper_box import run_paper_box
from taichidem.studies.accuracy.precision import run_precision
from taichidem.studies.accuracy.representation import KNOB as REPRESENTATION
from taichidem.studies.accuracy.representation import run_representation
from taichidem.studies.accuracy.rows import failed_shears, shear_of
from taichidem.studies.accuracy.runs import (
    biaxial_spec,
    interleaved_timing,
    sample_spec,
    shape_error_sweep,
    shape_polygons,
)
from taichidem.studies.accuracy.skin import skin_key, skin_rows
from taichidem.studies.accuracy.store import RunStore
from taichidem.studies.accuracy.strain_rate import strain_rate_rows
from taichidem.studies.accuracy.tasks import StudyTask, run_round
from taichidem.studies.accuracy.time_step import run_time_step


def _shear_plan(cfg: StudyConfig, seeds, knobs) -> list[tuple]:
    """The shears of the consolidated samples: (knob, value, seed, inputs without the sample,
    weight ~ shear steps relative to the default run)."""
    plan = []
    for seed in seeds:
        stability = (cfg.stability_fractions, cfg.stability_steps) \
            if seed == seeds[0] and "time_step" in knobs else None
        plan.append(("default", None, seed, dict(spec=biaxial_spec(cfg), check_every=cfg.check_every,
                                                 stability=stability), 1.0))
        if "strain_rate" in knobs:
            plan += [("strain_rate", r, seed, dict(spec=biaxial_spec(cfg, rate=r)), DEFAULTS["strain_rate"] / r)
                     for r in cfg.strain_rates if not is_default("strain_rate", r)]
        if "time_step" in knobs:
            plan += [("time_step", f, seed, dict(spec=biaxial_spec(cfg, safety=f)), DEFAULTS["time_step"] / f)
                     for f in cfg.safeties if not is_default("time_step", f)]
        if "skin" in knobs and cfg.skin_biaxial:
            plan += [("skin", f, seed, dict(spec=biaxial_spec(cfg), skin_factor=f,
                                            check_every=cfg.check_every), 1.0)
                     for f in cfg.skins if not is_default("skin", f)]
    return plan


def run_tasks_of(study: Study, res: dict, executor, progress, *, knobs=KNOBS, workers=None, bar=None,
                 store: RunStore | None = None) -> None:
    """Every sample and shear of the study that depends on the seed, as tasks on ``executor``
    (None: here, one after another), in three rounds: the samples (one per seed), the
    element-size runs (one per seed and h), the shears of the default-h consolidated samples.
    Fills ``res`` as results arrive: {("sample", None, seed): Sample, ("element_size", h,
    seed): result, ("default", None, seed): result, (knob, value, seed): result}; an
    interruption leaves what finished. ``bar``: an ``ensemble.Progress`` (its lines for each
    finished task). ``store``: a ``RunStore`` that every finished task is written to and
    whose records are used instead of running their tasks again (a damaged one is named in a
    progress line and runs again); a task already in ``res`` is not run again either."""
    cfg = study.config
    seeds = study.seeds
    hs = sorted(cfg.element_sizes, reverse=True)

    def round_of(tasks, what):
        run_round(study, res, tasks, what, executor=executor, progress=progress, workers=workers, bar=bar,
                  store=store)

    round_of([StudyTask("sample", "sample", None, s, dict(spec=sample_spec(cfg, DEFAULTS["element_size"], s)))
              for s in seeds], f"samples at h = {1e3 * DEFAULTS['element_size']:g} mm")
    round_of([StudyTask("remesh", "element_size", h, s,
                        dict(sample=res[("sample", None, s)], spec=biaxial_spec(cfg),
                             settle_steps_max=cfg.settle_steps_max), 1.0 + DEFAULTS["element_size"] / h)
              for s in seeds for h in hs], "element_size: re-meshed, consolidated and sheared")
    round_of([StudyTask("shear", knob, value, s,
                        dict(inputs, sample=res[("element_size", DEFAULTS["element_size"], s)]["consolidated"]),
                        weight)
              for knob, value, s, inputs, weight in _shear_plan(cfg, seeds, knobs)],
             "shears of the consolidated samples (default, strain rates, time-step safeties, skins)")


def peaks_of(res: dict, config: StudyConfig, seeds, knobs=KNOBS) -> dict:
    """Peak q and peak phi of the converging knobs' runs in ``res`` (``run_tasks_of``'s), as
    ``converged`` reads them from the facts: {quantity: {knob: {setting: {seed: value}}}},
    the seeds that have every setting of the knob."""
    settings = dict(element_size=config.element_sizes, strain_rate=config.strain_rates, time_step=config.safeties)
    out: dict = {"peak_q": {}, "peak_phi": {}}
    for knob, values in settings.items():
        if knob not in knobs:
            continue
        runs = {v: {s: (res.get(("element_size", v, s)) if knob == "element_size" else shear_of(res, knob, v, s))
                    for s in seeds} for v in values}
        have = [s for s in seeds if all(runs[v][s] is not None for v in values)]
        for quantity in out:
            out[quantity][knob] = {v: {s: runs[v][s][quantity] for s in have} for v in values}
    return out


def seeds_wanted(res: dict, config: StudyConfig, seeds, knobs=KNOBS, boots: int = 500) -> tuple[int, list]:
    """How many seeds would likely decide every converging knob's settings (``converged`` on
    the runs in ``res``: the largest ``seeds_needed`` of an open setting; len(seeds) where none
    is open) and the open ones: [(knob, quantity, setting, seeds needed)]."""
    probe = Study(config=config, seeds=tuple(seeds))
    probe.facts.update(peaks_of(res, config, seeds, knobs))
    wanted, still = len(seeds), []
    for knob, by_q in converged(probe, boots=boots).items():
        for quantity, ref in by_q.items():
            for x, e in ref["errors"].items():
                if e["verdict"] == "open":
                    still.append((knob, quantity, x, e["seeds_needed"]))
                    wanted = max(wanted, e["seeds_needed"])
    return wanted, still


def grow_seeds(study: Study, res: dict, knobs, max_seeds: int | None, progress, boots: int = 500) -> bool:
    """After a round of tasks: while fewer than ``max_seeds`` seeds and a setting is open
    (``seeds_wanted``), add the next seeds to ``study.seeds``, as many as the open setting with
    the largest scatter likely needs and at most ``max_seeds`` in all; the round goes to
    ``study.facts["seed_rounds"]``. Returns whether seeds were added."""
    if not max_seeds or len(study.seeds) >= max_seeds:
        return False
    wanted, still = seeds_wanted(res, study.config, study.seeds, knobs, boots=boots)
    if wanted <= len(study.seeds):
        return False
    total = min(wanted, max_seeds)
    more = tuple(range(max(study.seeds) + 1, max(study.seeds) + 1 + total - len(study.seeds)))
    study.facts.setdefault("seed_rounds", []).append(
        dict(seeds=len(study.seeds), open=[list(o) for o in still], wanted=wanted, added=len(more)))
    progress(f"{len(still)} settings open at {len(study.seeds)} seeds (the most would need {wanted}): "
             f"seeds {more[0]}-{more[-1]} added, {total} in all")
    study.seeds = study.seeds + more
    return True


def task_count(config: StudyConfig, seeds, knobs=KNOBS) -> int:
    """How many tasks ``run_tasks_of`` runs (for the progress bar)."""
    return len(seeds) * (1 + len(config.element_sizes)) + len(_shear_plan(config, tuple(seeds), knobs))


#: Each knob's reference setting (what its paired differences are taken against).
REFERENCES = dict(element_size=min, strain_rate=min, time_step=min, skin=min, precision=lambda values: "f64")


def resolution(study: Study) -> list[dict]:
    """For every knob and setting with peak q of the same seeds as its reference
    (``study.facts["peak_q"]``): the paired relative difference in peak q over seeds, its mean,
    standard deviation and 95 % confidence interval (``ensemble.interval``), whether that
    interval excludes zero (``ensemble.resolved``), and whether |mean| is below the
    sample-to-sample scatter of peak q. One seed: no interval, not resolved."""
    out = []
    scatter = study.facts.get("q_scatter_rel", math.nan)
    for knob in KNOBS:
        by_value = study.facts.get("peak_q", {}).get(knob)
        if not by_value:
            continue
        ref_value = REFERENCES[knob](list(by_value))
        ref = by_value[ref_value]
        for value, q in by_value.items():
            seeds = [s for s in study.seeds if s in q and s in ref]
            if value == ref_value or not seeds:
                continue
            iv = ensemble.interval([(q[s] - ref[s]) / ref[s] for s in seeds])
            out.append(dict(knob=knob, value=value, reference=ref_value, default=is_default(knob, value),
                            seeds=len(seeds), mean=iv["mean"], std=iv["std"], ci95=iv["ci95"],
                            resolved=len(seeds) > 1 and ensemble.resolved(iv),
                            below_scatter=bool(abs(iv["mean"]) < scatter) if np.isfinite(scatter) else None))
    return out


#: The knobs whose settings x run to a limit at x -> 0: h, dt / critical dt, the strain rate.
CONVERGING = ("element_size", "time_step", "strain_rate")


def converged(study: Study, *, boots: int = 2000) -> dict:
    """For each knob of ``CONVERGING`` with at least 3 settings and 2 seeds that all of them
    have, and for peak q and peak phi (``study.facts["peak_q"]``, ``["peak_phi"]``): the
    converged value x -> 0 (``convergence.extrapolate``: q0, its interval, the order p, whether
    the sequence is in its asymptotic range) and every setting's error against it with its
    interval and verdict (``convergence.errors_against``); an open one also says how many seeds
    would likely decide it (``convergence.seeds_to_decide``). {knob: {quantity: dict}}. The
    particle representations (their rows' peaks, per seed) are held against the element
    size's reference (``convergence.error_of``), under knob "representation"."""
    out: dict = {}
    held: dict = {}
    others: dict = {}
    for r in study.select(REPRESENTATION):
        if r["seed"] != "all":
            for quantity in ("peak_q", "peak_phi"):
                others.setdefault(quantity, {}).setdefault(r["value"], {})[r["seed"]] = r[quantity]
    for knob in CONVERGING:
        for quantity in ("peak_q", "peak_phi"):
            per_seed = study.facts.get(quantity, {}).get(knob)
            ref = convergence.limit_of(per_seed, boots=boots)
            if ref is None:
                continue
            errors = convergence.errors_against(per_seed, ref)
            rep: dict = {}
            if knob == "element_size" and others.get(quantity):
                limits = convergence.seed_limits(per_seed, ref)
                rep = {v: convergence.error_of(by_seed, ref, limits) for v, by_seed in others[quantity].items()
                       if all(s in by_seed for s in ref["samples"]["seeds"])}
            for e in [*errors.values(), *rep.values()]:
                if e["verdict"] == "open":
                    e["seeds_needed"] = convergence.seeds_to_decide(list(e["per_seed"].values()))
            ref.pop("samples")
            out.setdefault(knob, {})[quantity] = dict(ref, errors=errors)
            if rep:
                held[quantity] = dict(ref, errors=rep)
    if held:   # after the knobs (the report's order)
        out[REPRESENTATION] = held
    return out


def apply_costs(study: Study, timing: dict) -> None:
    """Cost of every shear = its steps x the interleaved median time per step of its world
    (wall_time_s); the measured single-run time stays in shear_time_s. The rate and time-step
    runs use the default world; the collision rows get wall s per simulated s of the default
    world at their dt fraction."""
    default = timing[("element_size", DEFAULTS["element_size"])]["time_per_step_s"]
    dtc = study.facts.get("packing_dt_critical", math.nan)
    prec = {r["value"]: r for r in study.select("precision")}
    for row in study.rows:
        knob = row["knob"]
        if knob == "element_size":
            t = timing[("element_size", row["value"])]
            row["time_per_step_s"] = t["time_per_step_s"]
            row["disc_steps_per_s"] = t["disc_steps_per_s"]
        elif knob == "skin":
            t = timing[skin_key(row["value"])]
        elif knob == REPRESENTATION:   # its own timing, on this one's scale (representation_rows)
            t = next(r for r in study.select(knob, seed="all") if r["value"] == row["value"])
        elif knob == "precision" and row["value"] == "f32" and "f64" in prec:
            t = dict(time_per_step_s=default / row["speedup"])
        else:
            t = dict(time_per_step_s=default)
        if row.get("test") == "collision":
            row["wall_per_sim_s"] = row["wall_time_s"] = default / (row["value"] * dtc)
            row["cost_kind"] = "wall s per simulated s of the study sample at this dt"
        elif np.isfinite(row.get("shear_steps", math.nan)):
            row["wall_time_s"] = row["shear_steps"] * t["time_per_step_s"]
            row["cost_kind"] = "shear cost [s] = shear steps x interleaved median time per step"
            if row.get("sim_time_s"):
                row["wall_per_sim_s"] = row["wall_time_s"] / row["sim_time_s"]


def run_study(config: StudyConfig, *, seeds=None, threads=2, log=print, knobs=KNOBS,
              executor=None, info=None, workers=None, quiet=False, store: RunStore | None = None,
              max_seeds: int | None = None) -> Study:
    """All six knobs. ``seeds``: the seeds (default 1..config.seeds). The samples and shears
    run as tasks on ``executor`` and its ``info`` (``taichidem.studies.ensemble.open_executor``'s;
    None: here, one after another; ``workers``: a fresh local pool's size after a worker died),
    with one progress bar (on stderr; ``quiet``: none) and one line per finished task; then,
    here, the collision ensemble, the interleaved timing and the precision workers. The
    executor and where each task ran go to ``facts["executor"]`` and ``facts["tasks"]``.
    Interrupted (Ctrl-C): the rows of what finished, and ``facts["interrupted"]``.

    ``store``: a ``RunStore``: finished tasks are written to it and found there again, so the
    same call after a kill runs only what had not finished. ``max_seeds``: after the tasks,
    while a converging knob has a setting whose error is open (``seeds_wanted``), seeds are
    added (the next integers) up to the number that would likely decide it, at most
    ``max_seeds`` in all, and the tasks run again for them; each round goes to
    ``facts["seed_rounds"]``."""
    seeds = tuple(int(s) for s in seeds) if seeds else tuple(range(1, config.seeds + 1))
    info = info or ensemble.IN_PROCESS
    study = Study(config=config, seeds=seeds, threads=threads, log=log)
    study.facts["executor"] = info.to_json()
    t_start = time.perf_counter()

    def progress(msg):
        text = f"[accuracy {time.perf_counter() - t_start:7.1f} s] {msg}"
        if bar is not None:  # while the bar shows: above it, on stderr
            bar.write(text)
        else:
            log(text)

    bar = None
    study.facts["started"] = time.strftime("%Y-%m-%d %H:%M:%S")
    study.facts["code"] = code_version()
    res: dict = {}
    try:
        progress("element_size: shape errors")
        hs = sorted(config.element_sizes, reverse=True)
        shape = {r["element_size"]: r for r in shape_error_sweep(hs, shape_polygons(config.shape_polygons))}
        counted = 0   # tasks of the rounds before (in res: not run, not shown again)
        while True:
            bar = ensemble.Progress(task_count(config, study.seeds, knobs) - counted, info.slots, quiet=quiet,
                                    desc="accuracy runs", file=sys.stderr)
            try:
                run_tasks_of(study, res, executor, progress, knobs=knobs, workers=workers, bar=bar, store=store)
            finally:
                bar.close()
                bar = None
            counted = task_count(config, study.seeds, knobs)
            if not grow_seeds(study, res, knobs, max_seeds, progress):
                break
    except KeyboardInterrupt:
        study.facts["interrupted"] = True
    seeds = study.seeds
    try:
        if res:
            element_size_rows(study, res, shape)
            default = res.get(("default", None, seeds[0]))
            if default is not None:
                study.facts["default_run"] = {k: v for k, v in default.items() if np.isscalar(v)}
            if "strain_rate" in knobs:
                strain_rate_rows(study, res)
        if not study.facts.get("interrupted"):
            consolidated = {s: res[("element_size", DEFAULTS["element_size"], s)]["consolidated"] for s in seeds}
            if "time_step" in knobs:
                run_time_step(study, res, progress)
            cases = {("element_size", h): (res[("element_size", h, seeds[0])]["consolidated"], None) for h in hs}
            # the default world twice: how far two identical worlds timed alike differ (noise floor)
            if config.timing_repeat:
                cases[("repeat", DEFAULTS["element_size"])] = cases[("element_size", DEFAULTS["element_size"])]
            if "skin" in knobs:
                cases.update({("skin", f): (consolidated[seeds[0]], f) for f in config.skins
                              if not is_default("skin", f)})
            progress(f"interleaved timing of {len(cases)} worlds ({config.timing_rounds} rounds of "
                     f"{config.timing_steps} steps)")
            timing = interleaved_timing(cases, steps=config.timing_steps, rounds=config.timing_rounds,
                                        strain_rate=DEFAULTS["strain_rate"])
            study.facts["timing"] = timing
            if config.timing_repeat:
                a = timing[("element_size", DEFAULTS["element_size"])]["time_per_step_s"]
                b = timing[("repeat", DEFAULTS["element_size"])]["time_per_step_s"]
                study.facts["timing_noise"] = abs(a - b) / min(a, b)
            if "skin" in knobs:
                skin_rows(study, res, timing)
            if "precision" in knobs:
                run_precision(study, consolidated, progress)
            if REPRESENTATION in knobs:
                run_representation(study, res, executor=executor, workers=workers, store=store,
                                   samples={s: res[("sample", None, s)] for s in seeds}, progress=progress,
                                   quiet=quiet, slots=info.slots)
            if "element_size" in knobs:
                run_paper_box(study, res, executor=executor, workers=workers, store=store, progress=progress,
                              quiet=quiet, slots=info.slots)
    except KeyboardInterrupt:
        study.facts["interrupted"] = True
    study.facts.setdefault("failed_shears", {}).update(
        {StudyTask("shear", k[0], k[1], k[2]).name: why for k, why in failed_shears(res).items()
         if k[0] not in (REPRESENTATION, PAPER_BOX)})
    study.facts["resolution"] = resolution(study)
    study.facts["converged"] = converged(study)
    if "timing" in study.facts:
        apply_costs(study, study.facts["timing"])
    else:
        for row in study.rows:
            if np.isfinite(row.get("shear_time_s", math.nan)):
                row["wall_time_s"] = row["shear_time_s"]
                row["cost_kind"] = "measured single-run shear wall time [s]"
    study.facts["wall_time_s"] = time.perf_counter() - t_start
    return study


#: what ``add_parts`` can add to a finished study: the part's function
PARTS = {REPRESENTATION: run_representation, PAPER_BOX: run_paper_box}


def add_parts(study: Study, parts, *, executor=None, info=None, workers=None, store: RunStore | None = None,
              log=print, quiet=False) -> Study:
    """Add ``parts`` (names of ``PARTS``: the particle representations, the element-size
    check at the paper's box) to a finished study of other code (``--replot``'s study.pkl,
    whose tasks are not run again): their tasks run (the clump samples they need are made
    again: the same bytes for the same seed and code of the sample), and the converged answer
    and the costs are computed again. ``facts["added"]``: each part's code and wall time."""
    info = info or ensemble.IN_PROCESS
    res: dict = {}
    for part in parts:
        t0 = time.perf_counter()
        PARTS[part](study, res, executor=executor, workers=workers, store=store,
                    progress=lambda msg, t0=t0, part=part: log(f"[{part} {time.perf_counter() - t0:7.1f} s] {msg}"),
                    quiet=quiet, slots=info.slots)
        study.facts.setdefault("added", {})[part] = dict(code=code_version(), wall_time_s=time.perf_counter() - t0)
    study.facts["converged"] = converged(study)
    if "timing" in study.facts:
        apply_costs(study, study.facts["timing"])
    return study
