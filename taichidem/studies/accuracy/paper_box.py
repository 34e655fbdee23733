"""The element size checked at the paper's full box (issue 28 item 1).

Owns: ``box_tasks`` (per seed: the sample at the default h in ``StudyConfig.check_box``, then
its packing re-meshed at the default and the finest h of the study, each consolidated and
sheared with the defaults), ``run_paper_box`` (the two rounds of tasks, then
``paper_box_rows``) and ``paper_box_rows``.

Why. The study's sample is smaller than the paper's 300 x 600 mm, so that its many shears fit;
this check asks whether the default h's error against the finest h, paired by seed, is the same
in the paper's box: the same seeds' difference in both boxes, each with its 95 % interval over
seeds (Student's t, ``ensemble.interval``). The runs are those of the element-size knob (the same
task kinds, under the knob name ``paper_box``).
"""
from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np

from taichidem.studies import ensemble
from taichidem.studies.accuracy.config import DEFAULTS, Study, StudyConfig
from taichidem.studies.accuracy.runs import biaxial_spec, sample_spec
from taichidem.studies.accuracy.tasks import StudyTask, run_round

KNOB = "paper_box"


def element_sizes(config: StudyConfig) -> tuple:
    """The default and the finest h of the study (the coarsest where the default is the finest),
    coarser first."""
    finest = min(config.element_sizes)
    other = DEFAULTS["element_size"] if DEFAULTS["element_size"] > finest else max(config.element_sizes)
    return (other, finest)


def seeds_of(study: Study) -> tuple:
    """The first ``check_seeds`` seeds of the study."""
    return study.seeds[:study.config.check_seeds]


def box_tasks(config: StudyConfig, seeds, samples=None) -> list[StudyTask]:
    """Without ``samples``: one "sample" task per seed (the paper-box sample at the default h);
    with them ({seed: Sample}): one "remesh" task per seed and h of ``element_sizes``."""
    width, height = config.check_box
    if samples is None:
        return [StudyTask("sample", KNOB, None, s,
                          dict(spec=replace(sample_spec(config, DEFAULTS["element_size"], s), width=width,
                                            height=height)))
                for s in seeds]
    return [StudyTask("remesh", KNOB, h, s, dict(sample=samples[s], spec=biaxial_spec(config),
                                                  settle_steps_max=config.settle_steps_max),
                      1.0 + DEFAULTS["element_size"] / h)
            for s in seeds for h in element_sizes(config)]


def paper_box_rows(study: Study, res: dict) -> None:
    """One row per seed and h (knob ``paper_box``: peak q and phi, d peak q against the finest
    h of the same seed, particles, discs, steps, times) and per h over seeds ("all"), and
    ``facts["paper_box"]``: for the default h, the paired difference's ``ensemble.interval``
    in the paper's box and, over the same seeds, in the study's box."""
    h_def, h_min = element_sizes(study.config)
    seeds = [s for s in seeds_of(study) if all((KNOB, h, s) in res for h in (h_def, h_min))]
    study.rows = [r for r in study.rows if r["knob"] != KNOB]
    diffs: dict = {"q": [], "phi": []}
    for h in (h_def, h_min):
        mine = [res[(KNOB, h, s)] for s in seeds]
        for s, r in zip(seeds, mine):
            ref = res[(KNOB, h_min, s)]
            study.add(KNOB, h, seed=s, reference=h == h_min, test="biaxial", peak_q=r["peak_q"],
                      peak_phi=r["peak_phi"], dq_rel=r["peak_q"] / ref["peak_q"] - 1.0,
                      dphi_deg=r["peak_phi"] - ref["peak_phi"], particles=r["particles"], discs=r["discs"],
                      shear_steps=r["shear_steps"], shear_time_s=r["shear_time_s"], porosity=r["porosity"])
            if h == h_def:
                diffs["q"].append(r["peak_q"] / ref["peak_q"] - 1.0)
                diffs["phi"].append(r["peak_phi"] - ref["peak_phi"])
        if mine:
            study.add(KNOB, h, seed="all", n_seeds=len(mine), reference=h == h_min, test="biaxial",
                      peak_q=float(np.mean([r["peak_q"] for r in mine])),
                      peak_phi=float(np.mean([r["peak_phi"] for r in mine])),
                      particles=float(np.mean([r["particles"] for r in mine])),
                      discs=float(np.mean([r["discs"] for r in mine])),
                      shear_steps=float(np.mean([r["shear_steps"] for r in mine])),
                      shear_time_s=float(np.median([r["shear_time_s"] for r in mine])))
    facts: dict = dict(box=list(study.config.check_box), seeds=seeds, element_sizes=[h_def, h_min])
    if seeds:
        facts["paper"] = {k: ensemble.interval(v) for k, v in diffs.items()}
        here = {q: study.facts.get(q, {}).get("element_size", {}) for q in ("peak_q", "peak_phi")}
        both = [s for s in seeds if s in here["peak_q"].get(h_def, {}) and s in here["peak_q"].get(h_min, {})]
        if both:
            facts["study_box"] = dict(
                q=ensemble.interval([here["peak_q"][h_def][s] / here["peak_q"][h_min][s] - 1.0 for s in both]),
                phi=ensemble.interval([here["peak_phi"][h_def][s] - here["peak_phi"][h_min][s] for s in both]),
                seeds=both)
    study.facts[KNOB] = facts


def run_paper_box(study: Study, res: dict, *, executor=None, workers=None, store=None, progress=print,
                  quiet: bool = False, slots: int = 1) -> None:
    """The check's two rounds of tasks for the first ``check_seeds`` seeds (the samples, then
    their re-meshed packings) on ``executor`` with a progress bar, then ``paper_box_rows``."""
    cfg = study.config
    seeds = seeds_of(study)
    if not seeds:
        return
    width, height = cfg.check_box
    bar = ensemble.Progress(len(seeds) * 3, slots, quiet=quiet, desc="paper-box runs", file=sys.stderr)
    try:
        run_round(study, res, box_tasks(cfg, seeds), f"paper's box {1e3 * width:g} x {1e3 * height:g} mm: samples",
                  executor=executor, progress=progress, workers=workers, bar=bar, store=store)
        run_round(study, res, box_tasks(cfg, seeds, {s: res[(KNOB, None, s)] for s in seeds}),
                  "paper's box: the default and the finest h, re-meshed, consolidated and sheared",
                  executor=executor, progress=progress, workers=workers, bar=bar, store=store)
    finally:
        bar.close()
    paper_box_rows(study, res)
