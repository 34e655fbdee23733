"""The rows of the knobs' tables: the per-seed aggregation every knob shares.

Owns: ``shear_key`` and ``shear_of`` (one seed's shear of a knob's setting from the task
results; ``failed_shears``: those the run guard stopped),
``record_peaks`` (the peaks of every run into the study's curves), ``aggregate`` (one table row:
mean +- standard deviation over seeds of the paired difference against the same seed's
reference, medians of costs), ``pooled_scatter`` (the sample-to-sample scatter of peak q,
standard deviation over seeds pooled over the settings), ``curve_errors`` (a run's curves
against its reference's, RMS, and its dilatancy and fabric), ``mean`` and ``median``.
"""
from __future__ import annotations

import math

import numpy as np

from taichidem.studies import ensemble
from taichidem.studies.accuracy.config import (
    Study,
    is_default,
)
from taichidem.studies.accuracy.metrics import curve_rms


def mean(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(xs)) if xs else math.nan


def median(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.median(xs)) if xs else math.nan


def pooled_scatter(per_seed: dict) -> float:
    """Sample-to-sample scatter of peak q: the standard deviation over seeds at each setting,
    pooled over the settings (root mean variance), relative to the mean peak q; NaN for 1 seed."""
    var, means = [], []
    for rows in per_seed.values():
        q = [r["peak_q"] for r in rows]
        if len(q) > 1:
            var.append(np.var(q, ddof=1))
            means.append(np.mean(q))
    return float(math.sqrt(np.mean(var)) / np.mean(means)) if var else math.nan


def aggregate(study: Study, knob: str, per_seed: dict, ref_value, keys_mean, keys_median):
    """Rows seed="all" from per-seed rows {value: [row, ...]}: means of keys_mean (and the
    standard deviation over seeds of the paired differences, ``ensemble.interval``), medians of
    keys_median. Returns the pooled sample-to-sample scatter of peak q."""
    scatter = pooled_scatter(per_seed)
    for value, rows in per_seed.items():
        if not rows:
            continue
        agg = dict(seed="all", n_seeds=len(rows), reference=value == ref_value)
        for k in keys_mean:
            agg[k] = mean([r.get(k) for r in rows])
        for k in keys_median:
            agg[k] = median([r.get(k) for r in rows])
        agg["dq_rel_std"] = ensemble.interval([r["dq_rel"] for r in rows])["std"] if len(rows) > 1 else math.nan
        agg["abs_dq_rel"] = mean([abs(r["dq_rel"]) for r in rows])
        agg["q_scatter_rel"] = scatter
        study.add(knob, value, **agg)
    return scatter


#: what ``curve_errors`` adds to a run's row: the RMS curve errors against the reference run and
#: the run's own measures of dilatancy and fabric (``runs.biaxial``; NaN in a record made before them)
CURVE_KEYS = ("q_rms_rel", "eps_v_rms", "dilatancy_deg", "coordination_at_peak", "anisotropy_end")


def curve_errors(run: dict, ref: dict) -> dict:
    """A run's q(eps_a) and eps_v(eps_a) against the reference run's (RMS over eps_a from 0 to
    the end of the shear: q relative to the reference's peak q, eps_v absolute) and its
    dilatancy angle, coordination at peak and end anisotropy: {``CURVE_KEYS``}."""
    return dict(q_rms_rel=curve_rms(run["eps_a"], run["q"], ref["eps_a"], ref["q"]) / ref["peak_q"],
                eps_v_rms=curve_rms(run["eps_a"], run["eps_v"], ref["eps_a"], ref["eps_v"]),
                **{k: run.get(k, math.nan) for k in CURVE_KEYS[2:]})


def shear_key(knob: str, value, seed) -> tuple:
    """The task key of ``seed``'s shear with ``knob`` = ``value``: the default run's at the
    knob's default."""
    return ("default", None, seed) if is_default(knob, value) else (knob, value, seed)


def shear_of(res: dict, knob: str, value, seed):
    """The shear of ``seed``'s consolidated sample with ``knob`` = ``value`` (``shear_key``),
    or None if it did not run or the run guard stopped it (a result {"failed": ...}:
    ``failed_shears``)."""
    r = res.get(shear_key(knob, value, seed))
    return None if r is None or "failed" in r else r


def failed_shears(res: dict) -> dict:
    """{(knob, value, seed): the run guard's message} of the shears it stopped."""
    return {k: r["failed"] for k, r in res.items() if isinstance(r, dict) and "failed" in r}


def record_peaks(study: Study, knob: str, runs: dict) -> None:
    """{value: {seed: result}} -> study.facts["peak_q"][knob] = {value: {seed: peak q}}, and
    the same of peak phi in study.facts["peak_phi"]."""
    for quantity in ("peak_q", "peak_phi"):
        study.facts.setdefault(quantity, {})[knob] = {v: {s: r[quantity] for s, r in by_seed.items()}
                                                      for v, by_seed in runs.items()}
