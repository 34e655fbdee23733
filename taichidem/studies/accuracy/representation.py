"""Knob 6 of the accuracy study: how an angular particle is represented.

Owns: ``settings`` (clumps of discs at the default h, and one disc per particle with rolling
resistance: mu_r = 0 and the mu_r that matches the clumps of the study's n-gons,
``taichidem.presets.ROLLING_MATCH``, measured by the rolling study, docs/rolling.md),
``representation_tasks`` (one "made" task per seed and setting), ``run_representation`` (the
tasks, the interleaved timing of their worlds, ``representation_rows``) and
``representation_rows``.

What is compared. Peak q and peak phi of every representation against the converged answer of
the clumps (h -> 0, the element-size runs' reference, paired by seed: ``study.converged``
with ``convergence.error_of``); the clumps at the other h are the ``element_size`` knob, so the two
knobs together give the cheapest representation for an error. Where a disc can fail, beside the
clumps at the default h of the same seed: the peak dilatancy angle, the coordination number at
the peak of q and the fabric anisotropy at the end (``runs.biaxial``).

Pairing. A disc sample of seed s is grown from the same seed in the same box to the same
porosity, with discs of the particles' area, but it is not the clump packing with its particles
replaced: its paired error carries the packing's scatter as well as the representation's.
Cost: the median time per step of each world, timed interleaved here (``runs.interleaved_timing``)
and put on the scale of the study's own timing of the default world (the ratio of the clumps'
time per step in the two timings), times the shear steps.
"""
from __future__ import annotations

import math
import sys
from dataclasses import replace

import numpy as np

from taichidem.presets import rolling_match
from taichidem.sample.packing import PAPER_MATERIAL
from taichidem.studies import ensemble
from taichidem.studies.accuracy.config import CLUMP, DEFAULTS, REPRESENTATION, Study, StudyConfig
from taichidem.studies.accuracy.runs import biaxial_spec, interleaved_timing, sample_spec
from taichidem.studies.accuracy.tasks import StudyTask, run_round

KNOB = REPRESENTATION
#: the per-run measures of where a representation differs, against the clumps (key, label)
MEASURES = (("dilatancy_deg", "peak dilatancy angle [deg]"), ("coordination_at_peak", "coordination at peak"),
            ("anisotropy_end", "fabric anisotropy (end)"), ("max_contraction", "max contraction [-]"))


def matched_mu_r(config: StudyConfig) -> float:
    """The rolling friction at which discs match the peak q of the clumps of the study's
    n-gons in the paper's box (``ROLLING_MATCH``; the study box keeps the paper's particle
    sizes)."""
    return float(rolling_match("paper")[config.edges])


def settings(config: StudyConfig) -> tuple:
    """The representations: "clump" (the default h), then discs at mu_r = 0 and the matched mu_r."""
    return (CLUMP, 0.0, matched_mu_r(config))


def representation_tasks(config: StudyConfig, seeds, samples=None) -> list[StudyTask]:
    """One "made" task per seed and setting: the clumps of the seed's sample at the default h
    (``samples[seed]`` where given, else made) and a disc sample of the same seed, box and
    protocol at each mu_r, each consolidated and sheared with the defaults."""
    spec = biaxial_spec(config)
    out = []
    for s in seeds:
        clump_spec = sample_spec(config, DEFAULTS["element_size"], s)
        inputs = dict(spec=spec, sample_spec=clump_spec)
        if samples and s in samples:
            inputs["sample"] = samples[s]
        out.append(StudyTask("made", KNOB, CLUMP, s, inputs, 1.5))
        for m in settings(config)[1:]:
            disc = replace(clump_spec, edges=0, material=replace(PAPER_MATERIAL, rolling_friction=float(m)))
            out.append(StudyTask("made", KNOB, m, s, dict(spec=spec, sample_spec=disc), 0.2))
    return out


def representation_rows(study: Study, res: dict, timing: dict | None) -> None:
    """The knob's rows: one per seed and setting, and one per setting over seeds ("all") with
    its error against the clumps of the same seeds (paired, the summary's error), its
    differences from them (``MEASURES``, mean and 95 % interval) and its time per step
    (``timing``: ``interleaved_timing`` of ``("representation", setting)``, scaled to the
    study's timing of the default world; without it the measured single-run one). The per-seed
    rows' peaks are what ``study.converged`` holds against the clumps' converged answer. A
    failed run goes to ``facts["failed_shears"]`` and out of the rows."""
    values = settings(study.config)
    runs: dict = {v: {} for v in values}
    failed = study.facts.setdefault("failed_shears", {})
    for (knob, value, seed), r in res.items():
        if knob != KNOB or value not in runs:
            continue
        if "failed" in r:
            failed[StudyTask("made", KNOB, value, seed).name] = r["failed"]
        else:
            runs[value][seed] = r
    scale = 1.0
    study_default = study.facts.get("timing", {}).get(("element_size", DEFAULTS["element_size"]))
    if timing and study_default:
        scale = study_default["time_per_step_s"] / timing[(KNOB, CLUMP)]["time_per_step_s"]
    study.rows = [r for r in study.rows if r["knob"] != KNOB]
    for value in values:
        mine = runs[value]
        for seed, r in sorted(mine.items()):
            study.add(KNOB, value, seed=seed, reference=value == CLUMP, test="biaxial",
                      **{k: r[k] for k in ("peak_q", "peak_phi", "eps_a_at_peak", "shear_steps", "shear_time_s",
                                           "time_per_step_s", "discs", "particles", "porosity",
                                           "inertial_number")},
                      **{k: r.get(k, math.nan) for k, _ in MEASURES})
        if not mine:
            continue
        seeds = sorted(mine)
        tps = (timing[(KNOB, value)]["time_per_step_s"] * scale if timing
               else float(np.median([mine[s]["time_per_step_s"] for s in seeds])))
        row = dict(seed="all", n_seeds=len(seeds), reference=value == CLUMP, test="biaxial",
                   peak_q=float(np.mean([mine[s]["peak_q"] for s in seeds])),
                   peak_phi=float(np.mean([mine[s]["peak_phi"] for s in seeds])),
                   shear_steps=float(np.mean([mine[s]["shear_steps"] for s in seeds])),
                   shear_time_s=float(np.median([mine[s]["shear_time_s"] for s in seeds])),
                   time_per_step_s=tps, discs=float(np.mean([mine[s]["discs"] for s in seeds])),
                   particles=float(np.mean([mine[s]["particles"] for s in seeds])))
        clumps = runs[CLUMP]
        both = [s for s in seeds if s in clumps]
        if both:
            row.update(error=abs(float(np.mean([mine[s]["peak_q"] / clumps[s]["peak_q"] - 1.0 for s in both]))),
                       error_kind="|peak q - peak q(clumps)| / peak q(clumps), paired by seed")
        for key, _ in MEASURES:
            row[key] = float(np.mean([mine[s].get(key, math.nan) for s in seeds]))
            if value != CLUMP:
                d = [mine[s].get(key, math.nan) - clumps[s].get(key, math.nan) for s in both]
                if len(d) > 1 and np.all(np.isfinite(d)):
                    row[f"d_{key}"] = ensemble.interval(d)
        study.add(KNOB, value, **row)
    study.facts[KNOB] = dict(mu_r_matched=matched_mu_r(study.config), timing_scale=scale if timing else None)


def run_representation(study: Study, res: dict, *, executor=None, workers=None, store=None, samples=None,
                       progress=print, quiet: bool = False, slots: int = 1) -> None:
    """The knob's tasks for ``study.seeds`` (``representation_tasks``; ``samples``: the
    study's clump samples by seed, not made again), on ``executor`` with a progress bar, then
    the interleaved timing of the first seed's worlds (here) and ``representation_rows``."""
    cfg = study.config
    tasks = representation_tasks(cfg, study.seeds, samples)
    bar = ensemble.Progress(len(tasks), slots, quiet=quiet, desc="representation runs", file=sys.stderr)
    try:
        run_round(study, res, tasks, "representation: clumps and discs with rolling resistance",
                  executor=executor, progress=progress, workers=workers, bar=bar, store=store)
    finally:
        bar.close()
    first = study.seeds[0]
    cases = {(KNOB, v): (res[(KNOB, v, first)]["consolidated"], None) for v in settings(cfg)
             if "consolidated" in res.get((KNOB, v, first), {})}
    timing = None
    if (KNOB, CLUMP) in cases and cfg.representation_timing:
        progress(f"representation: interleaved timing of {len(cases)} worlds")
        timing = interleaved_timing(cases, steps=cfg.timing_steps, rounds=cfg.timing_rounds,
                                    strain_rate=DEFAULTS["strain_rate"])
        study.facts["representation_timing"] = timing
    representation_rows(study, res, timing)
