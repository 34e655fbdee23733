"""Knob 1 of the accuracy study: the element size h.

Owns: ``element_size_rows``.

Element size h (mesh of the polygons into discs). Shape: the clump outline against the true
polygon (``metrics.polygon_outline_error``: |P xor U|/|P| and Hausdorff distance / circumscribed
radius r; analytic reference: the polygon itself) on a fixed set of random 4-, 6-, 8-gons; the
mesh's own tiling error (``metrics.mesh_area_error``, zero to rounding). Mechanics: per seed one
hexagon sample made at the default h, its packing re-meshed at every h (``remesh_sample``: same
polygons at the same poses), consolidated and sheared; peak q and peak phi against the finest h
of the same seed.
"""
from __future__ import annotations

from taichidem.studies.accuracy.config import (
    Study,
)
from taichidem.studies.accuracy.metrics import (
    curve_difference,
)
from taichidem.studies.accuracy.rows import CURVE_KEYS, aggregate, curve_errors, record_peaks


def element_size_rows(study: Study, res: dict, shape: dict) -> None:
    """Knob 1's rows from the element-size runs of every seed that has them all (per seed, each
    h against the finest), and their aggregate over seeds."""
    cfg = study.config
    hs = sorted(cfg.element_sizes, reverse=True)
    h_ref = min(hs)
    seeds = [s for s in study.seeds if all(("element_size", h, s) in res for h in hs)]
    per_seed = {h: [] for h in hs}
    for seed in seeds:
        results = {h: res[("element_size", h, seed)] for h in hs}
        ref = results[h_ref]
        for h in hs:
            r = results[h]
            if seed == study.seeds[0]:
                study.curves.setdefault("element_size", {})[h] = (r["eps_a"], r["q"], r["eps_v"])
            row = dict(seed=seed, reference=h == h_ref, discs=r["discs"],
                       sample_discs_per_clump=r["discs_per_clump"], particles=r["particles"],
                       peak_q=r["peak_q"], peak_phi=r["peak_phi"], eps_a_at_peak=r["eps_a_at_peak"],
                       dq_rel=(r["peak_q"] - ref["peak_q"]) / ref["peak_q"],
                       dphi_deg=r["peak_phi"] - ref["peak_phi"],
                       eps_v_maxdiff=curve_difference(r["eps_a"], r["eps_v"], ref["eps_a"], ref["eps_v"]),
                       **curve_errors(r, ref),
                       shear_time_s=r["shear_time_s"], shear_steps=r["shear_steps"], dt_s=r["dt_s"],
                       generation_time_s=r["regrow_time_s"], consolidation_time_s=r["consolidation_time_s"],
                       inertial_number=r["inertial_number"], porosity=r["porosity"],
                       **{k: shape[h][k] for k in ("discs_per_clump", "area_error", "area_error_max",
                                                    "hole_fraction", "hausdorff_r", "hausdorff_r_max",
                                                    "mesh_area_error")})
            row["error"] = abs(row["dq_rel"])
            row["error_kind"] = "|peak q - peak q(h_min)| / peak q(h_min), this seed"
            study.add("element_size", h, **row)
            per_seed[h].append(row)
    record_peaks(study, "element_size", {h: {s: res[("element_size", h, s)] for s in seeds} for h in hs})
    scatter = aggregate(study, "element_size", per_seed, h_ref,
                         ["peak_q", "peak_phi", "eps_a_at_peak", "dq_rel", "dphi_deg", "eps_v_maxdiff", *CURVE_KEYS,
                          "discs",
                          "sample_discs_per_clump", "discs_per_clump", "area_error", "area_error_max",
                          "hole_fraction", "hausdorff_r", "hausdorff_r_max", "mesh_area_error",
                          "inertial_number", "porosity"],
                         ["shear_time_s", "shear_steps", "generation_time_s", "consolidation_time_s", "dt_s"])
    study.facts["q_scatter_rel"] = scatter
    for row in study.select("element_size", seed="all"):
        row["error"] = row["abs_dq_rel"]
        row["error_kind"] = "|peak q - peak q(h_min)| / peak q(h_min)"
