"""Knob 3 of the accuracy study: the axial strain rate.

Owns: ``strain_rate_rows``.

Axial strain rate. The same consolidated sample sheared at each rate: peak q and max
|eps_v(eps_a) - eps_v_ref(eps_a)| against the slowest rate; the inertial number.
"""
from __future__ import annotations

from taichidem.studies.accuracy.config import (
    Study,
)
from taichidem.studies.accuracy.metrics import (
    curve_difference,
)
from taichidem.studies.accuracy.rows import CURVE_KEYS, aggregate, curve_errors, record_peaks, shear_of


def strain_rate_rows(study: Study, res: dict) -> None:
    """Knob 3's rows: the consolidated sample of each seed sheared at every rate, against the
    slowest rate of the same seed; and their aggregate over seeds."""
    rates = sorted(study.config.strain_rates, reverse=True)
    r_ref = min(rates)
    per_seed = {r: [] for r in rates}
    runs = {rate: {} for rate in rates}
    for seed in study.seeds:
        found = {rate: shear_of(res, "strain_rate", rate, seed) for rate in rates}
        if any(r is None for r in found.values()):
            continue
        ref = found[r_ref]
        for rate in rates:
            r = runs[rate][seed] = found[rate]
            if seed == study.seeds[0]:
                study.curves.setdefault("strain_rate", {})[rate] = (r["eps_a"], r["q"], r["eps_v"])
            row = dict(seed=seed, reference=rate == r_ref, peak_q=r["peak_q"], peak_phi=r["peak_phi"],
                       eps_a_at_peak=r["eps_a_at_peak"],
                       dq_rel=(r["peak_q"] - ref["peak_q"]) / ref["peak_q"],
                       dphi_deg=r["peak_phi"] - ref["peak_phi"],
                       eps_v_maxdiff=curve_difference(r["eps_a"], r["eps_v"], ref["eps_a"], ref["eps_v"]),
                       **curve_errors(r, ref),
                       inertial_number=r["inertial_number"], shear_time_s=r["shear_time_s"],
                       shear_steps=r["shear_steps"], dt_s=r["dt_s"])
            row["error"] = abs(row["dq_rel"])
            row["error_kind"] = "|peak q - peak q(slowest)| / peak q(slowest), this seed"
            study.add("strain_rate", rate, **row)
            per_seed[rate].append(row)
    record_peaks(study, "strain_rate", runs)
    aggregate(study, "strain_rate", per_seed, r_ref,
               ["peak_q", "peak_phi", "eps_a_at_peak", "dq_rel", "dphi_deg", "eps_v_maxdiff", *CURVE_KEYS,
                "inertial_number"],
               ["shear_time_s", "shear_steps"])
    for row in study.select("strain_rate", seed="all"):
        row["error"] = row["abs_dq_rel"]
        row["error_kind"] = "|peak q - peak q(slowest)| / peak q(slowest)"
