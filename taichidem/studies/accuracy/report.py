"""The accuracy study's tables and text: the CSV table and the Markdown report.

Owns: the CSV columns and cell format (``write_csv``), the machine line, the sentences that
justify the biaxial app's defaults (``default_sentences``), whether each knob's effect is
resolved against the seed scatter (``resolution_lines``, a section of the report), the answer
up front (``converged_section``: each converging knob's limit and every setting's error against
it with its verdict, the cheapest settings for 1, 5 and 10 % error; ``converged_rows``, which
the Pareto figure draws), the damped
collisions' rows by restitution (``damped_by_e``) and the Markdown report with one section per
knob (``write_markdown``), which links the figures (``figures``). Reads a ``Study``'s rows,
curves and facts only; runs nothing. Every file is written atomically
(``taichidem.record.files``: a reader, or a kill, never meets half a file). The report of the
full study: docs/accuracy.md.

Over 500 lines because every knob's section and table of the report is written here from one
``Study``, sharing the formatting helpers (the figures are ``figures``'); the knob sections
(``_knob_sections``, 125 lines) would be the piece to split out next.
"""
from __future__ import annotations

import csv
import io
import math
import os
import platform
from pathlib import Path

import numpy as np

from taichidem.record.files import write_text
from taichidem.record.identity import conditions, describe_code
from taichidem.studies.accuracy import convergence
from taichidem.studies.accuracy.config import (
    CLUMP,
    COLLISION_SPEED,
    DAMPED_DIAMETER,
    DEFAULTS,
    KNOB_TITLES,
    KNOBS,
    REPRESENTATION,
    UNSTABLE_ENERGY,
    UNSTABLE_KINETIC,
    Study,
    is_default,
)

CSV_COLUMNS = [
    "knob", "value", "default", "reference", "seed", "n_seeds", "test", "error", "error_kind",
    "wall_time_s", "cost_kind",
    "discs", "particles", "discs_per_clump", "sample_discs_per_clump", "area_error",
    "area_error_max", "hole_fraction", "hausdorff_r", "hausdorff_r_max", "mesh_area_error",
    "peak_q", "peak_phi", "eps_a_at_peak", "dq_rel", "dq_rel_std", "abs_dq_rel", "q_scatter_rel", "dphi_deg",
    "eps_v_maxdiff", "inertial_number",
    "dt_fraction", "dt_s", "energy_error", "energy_error_max", "max_overlap_r", "overlap_rel_error",
    "pairs_hit", "stable", "kinetic_ratio", "overlap_growth", "wall_per_sim_s",
    "restitution", "zeta", "steps_per_contact", "contact_time_s", "phases", "e_error_max", "e_error_mean",
    "e_error_signed", "e_bound", "within_bound",
    "bench_discs", "disc_steps_per_s", "speedup", "timed_runs", "velocity_diff_rel",
    "skin_m", "steps_per_s", "rebuilds", "rebuilds_per_1000", "rows_per_disc", "contact_checks",
    "contacts_checked", "missed_contacts", "shear_steps_per_s", "shear_rebuilds_per_1000",
    "shear_time_s", "time_per_step_s", "shear_steps", "generation_time_s", "consolidation_time_s",
    "porosity", "q_rms_rel", "eps_v_rms", "dilatancy_deg", "coordination_at_peak", "anisotropy_end",
    "max_contraction",
    # against the converged answer (``converged_rows``; per seed: the seed's paired error)
    "converged_reference", "converged_q", "converged_q_lo", "converged_q_hi", "q_error", "q_error_lo",
    "q_error_hi", "q_verdict", "converged_phi", "converged_phi_lo", "converged_phi_hi", "phi_error",
    "phi_error_lo", "phi_error_hi", "phi_verdict",
]
#: the CSV's columns of each quantity against the converged answer: (column prefix, quantity)
CONVERGED_COLUMNS = (("q", "peak_q"), ("phi", "peak_phi"))


#: Rows of a knob that are tests of their own, not a biaxial shear: kept out of the summary table
#: and of accuracy.png (their errors are not of peak q, their costs not of a shear).
SIDE_TESTS = ("collision", "damped")
DAMPED_FIGURE = "accuracy_damped.png"
PARETO_FIGURE = "accuracy_pareto.png"


def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "" if math.isnan(v) else f"{float(v):.6g}"
    return str(v)


def csv_header(study: Study) -> list[str]:
    """The CSV's first lines, each starting with "# ": the command, when it started, the code
    that ran the study (and the representations, where added later) and the machine."""
    f = study.facts

    def code(key):
        return describe_code(f[key]) if key in f else "not recorded (a study.pkl made before it was)"
    lines = [f"taichidem accuracy study ({study.config.name}): {f.get('command', '?')}",
             f"started {f.get('started', '?')}; code of the study: {code('code')}"
             + "".join(f"; {part} added by {describe_code(a['code'])}" for part, a in f.get("added", {}).items()),
             f"machine: {machine_info(study.threads)}",
             "one row per knob, setting and seed (seed 'all': over the seeds); read with read_csv "
             "(taichidem.studies.accuracy.report), which skips these lines"]
    return ["# " + line for line in lines]


def read_csv(path) -> list[dict]:
    """The rows of an accuracy.csv (``write_csv``'s) as dicts of strings, past its "# " lines."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(line for line in fh if not line.startswith("# ")))


def write_csv(study: Study, path) -> Path:
    text = io.StringIO(newline="")
    text.write("\n".join(csv_header(study)) + "\n")
    w = csv.writer(text)
    w.writerow(CSV_COLUMNS)
    against = _against_converged(study)
    for row in study.rows:
        extra = against.get((row["knob"], row["value"]), {})
        extra = extra.get(row.get("seed"), extra.get("all", {})) if row.get("seed") != "all" else extra.get("all", {})
        w.writerow([_fmt({**row, **extra}.get(c, "")) for c in CSV_COLUMNS])
    return write_text(path, text.getvalue())


def _against_converged(study: Study) -> dict:
    """{(knob, setting): {"all": the CSV's converged columns, seed: the same with that seed's
    paired error}} from ``converged_rows`` and ``facts["converged"]`` (the limit: the knob's
    reference; the representations': the element size's)."""
    conv = study.facts.get("converged", {})
    errors = {(r["knob"], r["quantity"], r["value"]): r for r in converged_rows(study)}
    per_seed = {(knob, q, v): e.get("per_seed", {}) for knob, by_q in conv.items() for q, ref in by_q.items()
                for v, e in ref["errors"].items()}
    out: dict = {}
    for (knob, quantity, value), r in errors.items():
        ref = conv[knob][quantity]
        prefix = {q: k for k, q in CONVERGED_COLUMNS}[quantity]
        cells = {"converged_reference": ref["reference"], f"converged_{prefix}": ref["q0"],
                 f"converged_{prefix}_lo": ref["q0_ci"][0], f"converged_{prefix}_hi": ref["q0_ci"][1],
                 f"{prefix}_error": r["mean"], f"{prefix}_error_lo": r["lo"], f"{prefix}_error_hi": r["hi"],
                 f"{prefix}_verdict": r["verdict"]}
        mine = out.setdefault((knob, value), {})
        mine.setdefault("all", {}).update(cells)
        for seed, e in per_seed.get((knob, quantity, value), {}).items():
            mine.setdefault(seed, {}).update({k: v for k, v in cells.items() if "error" not in k}
                                            | {f"{prefix}_error": e})
    return out


def _table(header, rows) -> list[str]:
    def cell(x):
        return str(x).replace("|", "\\|")
    out = ["| " + " | ".join(map(cell, header)) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return out


def _pct(x, digits=2):
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.{digits}f} %"


def _g(x, fmt=".3g"):
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def _pm(mean, std):
    return _pct(mean) + ("" if std is None or not np.isfinite(std) else f" ± {100 * std:.2f}")


def machine_info(threads) -> str:
    """The machine and what decides the bytes (``taichidem.record.identity.conditions``): CPU
    model and instruction-set flags, cores, threads, fast math, Python/Taichi/numpy."""
    c = conditions(threads=threads)
    cpu = c["cpu"]
    return (f"{cpu['model']} ({' '.join(cpu['isa']) or 'no ISA flags read'}), {os.cpu_count()} logical cores, "
            f"{threads or 'all'} Taichi threads, fast math {'on' if c['fast_math'] else 'off'}, "
            f"Python {c['python']}, Taichi {c['taichi']} ({c['backend'] or 'CPU'} backend), numpy {c['numpy']}, "
            f"{platform.system()}")


def _verdict(r: dict) -> str:
    """Resolved or not, and against the sample-to-sample scatter, for a ``resolution`` entry."""
    if r["seeds"] < 2:
        return "1 seed: not measured (give --seeds 1-3)"
    text = "resolved" if r["resolved"] else "not resolved (the interval contains 0)"
    if r["below_scatter"] is not None:
        text += (", smaller than the scatter between samples" if r["below_scatter"]
                 else ", larger than the scatter between samples")
    return text


def _ci(r: dict) -> str:
    return _interval(*r["ci95"])


def _resolution(study: Study, knob: str, value) -> str:
    """The paired difference of ``knob`` = ``value`` from the knob's reference over seeds, as a
    clause of a sentence: mean, 95 % interval, resolved or not (``study.resolution``)."""
    r = next((r for r in study.facts.get("resolution", ()) if r["knob"] == knob and r["value"] == value), None)
    if r is None:
        return ""
    scatter = study.facts.get("q_scatter_rel", math.nan)
    return (f"; sample-to-sample scatter of peak q {_pct(scatter)}, paired difference {_pct(r['mean'])}, "
            f"95 % interval {_ci(r)} over {r['seeds']} seed(s): {_verdict(r)}")


QUANTITY_TITLES = {"peak_q": "peak q", "peak_phi": "peak phi"}
#: the error targets of the cheapest-settings table
TARGETS = (0.01, 0.05, 0.10)


def _setting_cost(study: Study, knob: str, value) -> float:
    """One shear's cost [s] at ``knob`` = ``value`` (``study.apply_costs``): the row over seeds
    (element size, strain rate), else the first seed's biaxial row (time step)."""
    for r in study.rows:
        if r["knob"] == knob and r["value"] == value and (r.get("seed") == "all" or r.get("test") == "biaxial"):
            return float(r.get("wall_time_s", math.nan))
    return math.nan


def converged_rows(study: Study) -> list[dict]:
    """One row per knob, quantity (peak q, peak phi) and setting of ``facts["converged"]``: the
    error against the converged value (mean, 95 % interval, verdict, seeds that would decide an
    open one), the cost of one shear and its ratio to the default's."""
    out = []
    default_cost = _setting_cost(study, "element_size", DEFAULTS["element_size"])
    for knob, by_q in study.facts.get("converged", {}).items():
        for quantity, ref in by_q.items():
            for value in sorted(ref["errors"], key=str):   # (a representation's setting may be a name)
                e = ref["errors"][value]
                cost = _setting_cost(study, knob, value)
                out.append(dict(knob=knob, quantity=quantity, value=value, default=is_default(knob, value),
                                mean=e["mean"], lo=e["lo"], hi=e["hi"], verdict=e["verdict"],
                                seeds=ref["seeds"], seeds_needed=e.get("seeds_needed"), cost=cost,
                                cost_rel=cost / default_cost if default_cost > 0 else math.nan))
    return out


def _interval(lo, hi) -> str:
    return "n/a" if not (np.isfinite(lo) and np.isfinite(hi)) else f"[{100 * lo:+.2f} %, {100 * hi:+.2f} %]"


def converged_section(study: Study) -> list[str]:
    """The report's answer up front: for each converging knob and quantity, the converged value
    (x -> 0) with its interval, the observed order and whether the sequence is in its
    asymptotic range; every setting's error against it with its verdict; and the cheapest
    setting of each knob for 1 %, 5 % and 10 % error, with its cost relative to the default."""
    conv = study.facts.get("converged", {})
    if not conv:
        return []
    L = ["## Against the converged answer", "",
         "For the element size, the time step and the strain rate the reference is not the finest run "
         "but the limit x -> 0 of a fit q(x) = q0 + c x^p to the means over seeds, with 95 % intervals "
         "from a bootstrap over seeds (the same resampled seeds at every setting: paired). Each setting's "
         "error is the mean over seeds of y_s / q0_s - 1 (q0_s: the seed's own limit at the fitted order) "
         "with an interval, the wider of that bootstrap's and Student's t over the seeds: **resolved** "
         "when the interval excludes 0, **bounded** when it lies within +-2 %, **open** otherwise (then: "
         "the seeds that would likely decide it). The order p of the three finest settings alone "
         "(Richardson's), with its interval over the same resamples, overlapping the fit's interval of p: "
         "the sequence is in its "
         "asymptotic range. Where it is not, or the fitted order sits at an end of the range searched "
         f"({convergence.ORDER_RANGE[0]:g} to {convergence.ORDER_RANGE[1]:g}), the limit is not trusted and "
         "the reference is the finest setting (paired by seed, as before).", ""]
    rounds = study.facts.get("seed_rounds", ())
    if rounds:
        L += [f"Seeds: {len(study.seeds)} in all. The study started with {rounds[0]['seeds']} and added seeds "
              "while a setting was open: " + "; ".join(
                  f"{len(r['open'])} open at {r['seeds']} seeds (the most would need {r['wanted']}), "
                  f"{r['added']} added" for r in rounds) + ".", ""]
    fits = []
    for knob, by_q in conv.items():
        if knob == REPRESENTATION:   # held against the element size's reference: its row is that one
            continue
        for quantity, ref in by_q.items():
            unit = 1e6 if quantity == "peak_q" else 1.0
            u = " MPa" if quantity == "peak_q" else " deg"
            lo, hi = ref["fit_q0_ci"]
            limit = f"{ref['fit_q0'] / unit:.4g}{u} [{lo / unit:.4g}, {hi / unit:.4g}]"
            fits.append([KNOB_TITLES[knob], QUANTITY_TITLES[quantity], limit,
                         "the limit" if ref["reference"] == "limit" else
                         f"the finest, {_value(knob, min(ref['settings']))}: "
                         f"{ref['q0'] / unit:.4g}{u} [{ref['q0_ci'][0] / unit:.4g}, {ref['q0_ci'][1] / unit:.4g}]",
                         f"{ref['p']:.2f} [{ref['p_ci'][0]:.2f}, {ref['p_ci'][1]:.2f}]",
                         f"{_g(ref['observed_p'], '.2f')} [{_g(ref['observed_p_ci'][0], '.2f')}, "
                         f"{_g(ref['observed_p_ci'][1], '.2f')}]",
                         "yes" if ref["asymptotic"] else "no", str(ref["seeds"])])
    L += _table(["knob", "quantity", "limit q0 of the fit [95 %]", "reference", "order p [95 %]",
                 "p of the 3 finest [95 %]", "asymptotic", "seeds"], fits)
    rows = converged_rows(study)
    L += ["", "Every setting against the converged value (cost: one shear, relative to the default's):", ""]
    L += _table(["knob", "quantity", "setting", "error (mean)", "95 % interval", "verdict", "cost vs default"],
                [[KNOB_TITLES[r["knob"]], QUANTITY_TITLES[r["quantity"]],
                  _value(r["knob"], r["value"]) + (" **(default)**" if r["default"] else ""),
                  _pct(r["mean"]), _interval(r["lo"], r["hi"]),
                  r["verdict"] + (f" ({r['seeds_needed']} seeds would likely decide it)"
                                  if r["verdict"] == "open" and r["seeds_needed"] else ""),
                  _g(r["cost_rel"], ".2f") + "x"] for r in rows])
    cheap = []
    for quantity in QUANTITY_TITLES:
        for target in TARGETS:
            for knob in (k for k in conv if k != REPRESENTATION):   # (it is in the shape's row below)
                best = convergence.cheapest([r for r in rows if r["knob"] == knob and r["quantity"] == quantity
                                             and np.isfinite(r["cost"])], target)
                cheap.append([QUANTITY_TITLES[quantity], f"{100 * target:g} %", KNOB_TITLES[knob],
                              "none shown within it" if best is None else _value(knob, best["value"]),
                              "" if best is None else _interval(best["lo"], best["hi"]),
                              "" if best is None else _g(best["cost_rel"], ".2f") + "x"])
            shapes = [r for r in rows if r["knob"] in ("element_size", REPRESENTATION)
                      and r["quantity"] == quantity and np.isfinite(r["cost"])]
            if any(r["knob"] == REPRESENTATION for r in shapes):
                best = convergence.cheapest(shapes, target)
                cheap.append([QUANTITY_TITLES[quantity], f"{100 * target:g} %",
                              "shape: clumps at any h, or discs",
                              "none shown within it" if best is None else _value(best["knob"], best["value"]),
                              "" if best is None else _interval(best["lo"], best["hi"]),
                              "" if best is None else _g(best["cost_rel"], ".2f") + "x"])
    L += ["", "The cheapest settings (each knob alone, the others at their defaults) whose error interval "
          "lies within the target:", ""]
    L += _table(["quantity", "target", "knob", "cheapest setting", "95 % interval", "cost vs default"], cheap)
    return L + ["", f"![error against cost, with intervals]({PARETO_FIGURE})", ""]


def representation_section(study: Study) -> list[str]:
    """The particle representations (``representation``): each one's errors in peak q and peak
    phi against the clumps' converged answer, its cost, and where it differs from the clumps
    of the same seed (dilatancy, coordination, fabric: mean difference and 95 % interval)."""
    rows = study.select(REPRESENTATION, seed="all")
    facts = study.facts.get(REPRESENTATION)
    if not rows or facts is None:
        return []
    errors = {q: ref["errors"] for q, ref in study.facts.get("converged", {}).get(REPRESENTATION, {}).items()}
    default_cost = _setting_cost(study, "element_size", DEFAULTS["element_size"])
    L = ["## Particle representation: clumps or one disc with rolling resistance", "",
         f"The same seeds' samples as clumps of discs at the default h and as one disc per particle "
         f"(grown from the same seed in the same box to the same porosity), without rolling resistance and "
         f"with mu_r = {facts['mu_r_matched']:g}, the value at which discs matched the peak q of the "
         f"clumps of {study.config.edges}-gons in the paper's box (taichidem.presets.ROLLING_MATCH, "
         "docs/rolling.md); each consolidated and sheared with the defaults. Errors: against the clumps' "
         "converged answer (h -> 0, above), paired by seed; the clumps at the other h are the element-size "
         "rows above. A disc packing is not the clump packing with its particles replaced, so its error "
         "also carries the scatter between packings.", ""]
    table = []
    for r in rows:
        v = r["value"]
        cells = [_value(REPRESENTATION, v) + (" **(default)**" if r["default"] else ""),
                 f"{r['discs'] / max(r['particles'], 1):.1f}", f"{r['peak_q'] / 1e6:.3f}"]
        for quantity in QUANTITY_TITLES:
            e = errors.get(quantity, {}).get(v)
            cells += ["n/a", ""] if e is None else [f"{_pct(e['mean'])} {_interval(e['lo'], e['hi'])}", e["verdict"]]
        cells.append(_g(r.get("wall_time_s", math.nan) / default_cost if default_cost > 0 else math.nan, ".3f") + "x")
        for key in ("dilatancy_deg", "coordination_at_peak", "anisotropy_end"):
            d = r.get(f"d_{key}")
            cells.append(f"{r[key]:.3g}" + ("" if d is None else
                                             f" ({d['mean']:+.3g} [{d['ci95'][0]:+.3g}, {d['ci95'][1]:+.3g}])"))
        table.append(cells)
    L += _table(["representation", "discs per particle", "peak q [MPa]", "peak q error [95 %]", "verdict",
                 "peak phi error [95 %]", "verdict", "cost vs default", "peak dilatancy angle [deg] "
                 "(vs clumps [95 %])", "coordination at peak (vs clumps)", "fabric anisotropy, end (vs clumps)"],
                table)
    return L + [""]


def paper_box_section(study: Study) -> list[str]:
    """The element-size check at the paper's box (``paper_box``): the default h against the
    finest, paired by seed, in that box and in the study's box over the same seeds."""
    f = study.facts.get("paper_box")
    if not f or "paper" not in f:
        return []
    h_def, h_min = f["element_sizes"]
    rows = {r["value"]: r for r in study.select("paper_box", seed="all")}
    here = {r["value"]: r for r in study.select("element_size", seed="all")}

    def iv(d, scale, unit, digits):
        lo, hi = d["ci95"]
        return (f"{scale * d['mean']:+.{digits}f}{unit} [{scale * lo:+.{digits}f}, {scale * hi:+.{digits}f}]"
                if np.isfinite(lo) else f"{scale * d['mean']:+.{digits}f}{unit}")
    table = [[f"the paper's, {1e3 * f['box'][0]:g} x {1e3 * f['box'][1]:g} mm", str(len(f["seeds"])),
              f"{rows[h_def]['particles']:.0f}", f"{rows[h_def]['discs']:.0f} / {rows[h_min]['discs']:.0f}",
              f"{rows[h_def]['peak_q'] / 1e6:.3f} / {rows[h_min]['peak_q'] / 1e6:.3f}",
              iv(f["paper"]["q"], 100, " %", 2), iv(f["paper"]["phi"], 1, " deg", 2)]]
    if "study_box" in f and h_def in here and h_min in here:
        sb = f["study_box"]
        particles = np.mean([r["particles"] for r in study.select("element_size", value=h_def) if r["seed"] != "all"])
        table.append([f"the study's, {1e3 * study.config.width:g} x {1e3 * study.config.height:g} mm (same seeds)",
                      str(len(sb["seeds"])), f"{particles:.0f}",
                      f"{here[h_def]['discs']:.0f} / {here[h_min]['discs']:.0f}",
                      f"{here[h_def]['peak_q'] / 1e6:.3f} / {here[h_min]['peak_q'] / 1e6:.3f} (all seeds)",
                      iv(sb["q"], 100, " %", 2), iv(sb["phi"], 1, " deg", 2)])
    L = ["## The element size at the paper's box", "",
         f"The first {len(f['seeds'])} seed(s)' samples made again in the paper's box, their packings re-meshed at "
         f"h = {1e3 * h_def:g} mm" + (" (the default)" if is_default("element_size", h_def) else "")
         + f" and {1e3 * h_min:g} mm (the finest), consolidated and sheared with "
         "the defaults, as the element-size runs: the default's difference from the finest, paired by seed, "
         "mean and 95 % interval (Student's t).", ""]
    L += _table(["box", "seeds", "particles", f"discs (h = {1e3 * h_def:g} / {1e3 * h_min:g} mm)",
                 "peak q [MPa] (both h)", "d peak q", "d peak phi"], table)
    return L + [""]


def resolution_lines(study: Study) -> list[str]:
    """One line per knob and setting: its paired difference in peak q from the knob's reference
    (mean and 95 % interval over seeds) and whether it is resolved against the seed scatter."""
    return [f"{KNOB_TITLES[r['knob']]}: {_value(r['knob'], r['value'])} against {_value(r['knob'], r['reference'])}, "
            f"d peak q {_pct(r['mean'])} {_ci(r)}, {r['seeds']} seed(s): {_verdict(r)}"
            for r in study.facts.get("resolution", ())]


def default_sentences(study: Study) -> list[str]:
    """The sentences that justify the biaxial app's defaults, from the measured rows. Costs are
    shear costs (shear steps x interleaved median time per step) of the study sample."""
    out = []
    cfg = study.config
    n_seeds = len(study.seeds)
    agg = {r["value"]: r for r in study.select("element_size", seed="all")}
    d = agg.get(DEFAULTS["element_size"])
    if d:
        h_ref = min(agg)
        out.append(
            f"**Element size h = {1e3 * DEFAULTS['element_size']:g} mm** costs {d['wall_time_s']:.1f} s per "
            f"biaxial shear of the study sample ({1e3 * d['time_per_step_s']:.3f} ms per step, "
            f"{d['discs_per_clump']:.1f} discs per clump) against {agg[h_ref]['wall_time_s']:.1f} s at the finest "
            f"h = {1e3 * h_ref:g} mm, and its peak q is within {_pct(abs(d['dq_rel']))} (peak phi within "
            f"{abs(d['dphi_deg']):.2f} deg) of h = {1e3 * h_ref:g} mm (same packings re-meshed, mean over "
            f"{n_seeds} seed(s){_resolution(study, 'element_size', DEFAULTS['element_size'])}). "
            "Its clump outline differs from the polygon "
            f"by {_pct(d['area_error'], 1)} of the area (Hausdorff distance {_pct(d['hausdorff_r'], 1)} of r), "
            f"against {_pct(agg[h_ref]['area_error'], 1)} ({_pct(agg[h_ref]['hausdorff_r'], 1)} of r) at "
            f"h = {1e3 * h_ref:g} mm.")
        finer = sorted(agg)[1] if len(agg) > 2 else None
        if finer is not None and finer != DEFAULTS["element_size"] \
                and abs(agg[finer]["dq_rel"]) > 0.5 * abs(d["dq_rel"]):
            out[-1] += (f" Convergence is not shown: h = {1e3 * finer:g} mm already differs from "
                        f"h = {1e3 * h_ref:g} mm by {_pct(agg[finer]['dq_rel'])}, so these are differences "
                        f"from the finest h tried, not from a converged answer.")
    coll = {r["value"]: r for r in study.select("time_step", test="collision")}
    bia = {r["value"]: r for r in study.select("time_step", test="biaxial")}
    pack = {r["value"]: r for r in study.select("time_step", test="packing")}
    d = bia.get(DEFAULTS["time_step"])
    if d:
        s_ref = min(bia)
        text = (f"**Time step {DEFAULTS['time_step']:g} x critical** costs {d['wall_per_sim_s']:.0f} s of "
                f"wall time per simulated second of the study sample ({d['wall_time_s']:.1f} s per shear, "
                f"against {bia[s_ref]['wall_time_s']:.1f} s at {s_ref:g} x critical) and its peak q is within "
                f"{_pct(abs(d['dq_rel']))} of {s_ref:g} x critical (seed {study.seeds[0]}"
                f"{_resolution(study, 'time_step', DEFAULTS['time_step'])})")
        c = coll.get(DEFAULTS["time_step"])
        if c:
            text += (f"; in the undamped collision test it keeps the energy to {_pct(c['energy_error'], 2)} "
                     f"(mean; worst pair {_pct(c['energy_error_max'], 2)}; analytic: exactly conserved) and "
                     f"the largest overlap within {_pct(c['overlap_rel_error'], 2)} of the "
                     f"dt = {min(coll):g} x critical answer")
        text += ". "
        unstable_c = [f for f, r in sorted(coll.items()) if not r["stable"]]
        unstable_p = [f for f, r in sorted(pack.items()) if not r["stable"]]
        if unstable_c:
            text += f"The collision energy error passes {UNSTABLE_ENERGY:.0%} from {unstable_c[0]:g} x critical"
        elif coll:
            text += f"No collision run up to {max(coll):g} x critical passed {UNSTABLE_ENERGY:.0%} energy error"
        if pack:
            if unstable_p:
                stable_below = [f for f, r in sorted(pack.items()) if r["stable"] and f < unstable_p[0]]
                text += (f"; the dense packing (friction, local damping 0.7) is stable up to "
                         f"{max(stable_below, default=0):g} and unstable from {unstable_p[0]:g} x critical")
            else:
                text += f"; the dense packing stays stable up to {max(pack):g} x critical"
        first_bad = min(unstable_p[:1] + unstable_c[:1], default=math.nan)
        if np.isfinite(first_bad):
            text += f": the default keeps a factor {first_bad / DEFAULTS['time_step']:.1f} from the first failure"
        out.append(text + ".")
    damped = damped_sentence(study)
    if damped:
        out.append(damped)
    agg = {r["value"]: r for r in study.select("strain_rate", seed="all")}
    d = agg.get(DEFAULTS["strain_rate"])
    if d:
        r_ref = min(agg)
        out.append(
            f"**Strain rate {DEFAULTS['strain_rate']:g} /s** costs {d['wall_time_s']:.1f} s per shear to "
            f"{100 * cfg.max_strain:g} % (the slowest, {r_ref:g} /s, {agg[r_ref]['wall_time_s']:.1f} s; cost "
            f"is inversely proportional to the rate) and its peak q is within {_pct(abs(d['dq_rel']))} and "
            f"its eps_v curve within {100 * d['eps_v_maxdiff']:.3f} % (absolute strain) of {r_ref:g} /s, at "
            f"inertial number I = {d['inertial_number']:.1e} (same consolidated samples, mean over "
            f"{n_seeds} seed(s){_resolution(study, 'strain_rate', DEFAULTS['strain_rate'])}).")
    prec = {r["value"]: r for r in study.select("precision")}
    if "f64" in prec and "f32" in prec:
        a, b = prec["f64"], prec["f32"]
        out.append(
            f"**Precision f64** runs at {a['disc_steps_per_s']:.3g} disc-steps/s on the benchmark packing "
            f"({a['bench_discs']} discs; median of {a['timed_runs']} interleaved runs) against "
            f"{b['disc_steps_per_s']:.3g} for f32 ({b['speedup']:.2f} x the f64 speed); "
            f"f32 changes peak q by {_pct(b.get('dq_rel', math.nan))} (seed {study.seeds[0]}"
            f"{_resolution(study, 'precision', 'f32')}), and its collision energy error is "
            f"{_pct(b['energy_error'], 3)} against {_pct(a['energy_error'], 3)} in f64 (post-collision velocities "
            f"differ by {_pct(b['velocity_diff_rel'], 3)} of the largest).")
    skin = {r["value"]: r for r in study.select("skin")}
    if DEFAULTS["skin"] in skin:
        d = skin[DEFAULTS["skin"]]
        fastest = max(skin.values(), key=lambda r: r["steps_per_s"])
        missed = sum(r["missed_contacts"] for r in skin.values())
        checked = sum(r["contacts_checked"] for r in skin.values())
        slowest = min(skin.values(), key=lambda r: r["steps_per_s"])
        noise = study.facts.get("timing_noise", math.nan)
        text = (f"**Skin {DEFAULTS['skin']:g} r_max** runs {d['steps_per_s']:.0f} steps/s on the study sample "
                f"under compression ({d['rebuilds_per_1000']:.1f} rebuilds per 1000 steps; median of "
                f"{d['timed_runs']} interleaved runs), {d['steps_per_s'] / fastest['steps_per_s']:.0%} of the "
                f"fastest skin tried ({fastest['value']:g} r_max, {fastest['steps_per_s']:.0f} steps/s)")
        spread = fastest["steps_per_s"] / slowest["steps_per_s"] - 1
        if np.isfinite(noise):
            text += (f"; the skins span {_pct(spread, 0)} in speed against a timing noise of {_pct(noise, 1)}"
                     + (" (not resolved)" if spread <= noise else ""))
        text += (f"; every skin finds the same contacts: {missed} missed of {checked} touching pairs "
                 f"checked against brute force")
        dqs = [abs(r["dq_rel"]) for r in skin.values() if np.isfinite(r.get("dq_rel", math.nan))]
        if len(dqs) > 1:
            text += (f", and peak q varies between skins by at most {_pct(max(dqs), 3)} (seed {study.seeds[0]}: "
                     f"the level at which a change in summation order alone moves the result, a floor for "
                     f"every other comparison{_resolution(study, 'skin', DEFAULTS['skin'])})")
        out.append(text + ".")
    return out


def damped_by_e(study: Study) -> dict:
    """The damped collision's rows by restitution, each ascending in steps per contact."""
    out = {}
    for r in study.select("time_step", test="damped"):
        out.setdefault(r["restitution"], []).append(r)
    return {e: sorted(rows, key=lambda r: r["value"]) for e, rows in out.items()}


def damped_sentence(study: Study) -> str:
    """The damped collision at the engine's default step: steps per contact and e error per
    restitution, the fitted order, and where the expected error (0.12 + 24 zeta^2) / N^2 is exceeded."""
    by_e = damped_by_e(study)
    if not by_e:
        return ""
    es = list(by_e)
    d = {e: next((r for r in rows if r["default"]), None) for e, rows in by_e.items()}
    facts = study.facts.get("damped", {})
    phases = rows0[0]["phases"] if (rows0 := next(iter(by_e.values()))) else 0

    def per_e(fn):
        return " / ".join(fn(e) for e in es)
    text = ("**Time step with damped contacts** (the engine's default: min(0.5 x critical, t_c / N_min), "
            "N_min = sqrt((0.12 + 24 zeta^2) / 0.005)) "
            f"resolves the head-on collision of two {1e3 * DAMPED_DIAMETER:g} mm discs by "
            f"{per_e(lambda e: _g(d[e]['value'], '.3g') if d[e] else 'n/a')} steps per contact at "
            f"e = {' / '.join(f'{e:g}' for e in es)} and gives e within "
            f"{per_e(lambda e: _pct(d[e]['e_error_max']) if d[e] else 'n/a')} (largest over {phases} start "
            f"phases; mean {per_e(lambda e: _pct(d[e]['e_error_mean']) if d[e] else 'n/a')})")
    orders = [facts.get(e, {}).get("order", math.nan) for e in es]
    if any(np.isfinite(o) for o in orders):
        lo, hi = (min(r["value"] for rows in by_e.values() for r in rows if not r["default"]),
                  max(r["value"] for rows in by_e.values() for r in rows if not r["default"]))
        text += (f"; the largest error falls as N^-p with p = {' / '.join(_g(o, '.2f') for o in orders)} "
                 f"(least squares over N = {lo:g}-{hi:g} steps per contact)")
    over = {e: max(rows, key=lambda r: r["e_error_max"] / r["e_bound"]) for e, rows in by_e.items()
            if any(not r["within_bound"] for r in rows)}
    inside = [e for e in es if e not in over]
    if inside:
        values = " and ".join(f"{e:g}" for e in inside)
        text += f"; the expected largest error (0.12 + 24 zeta^2) / N^2 holds at every N tried for e = {values}"
    for e, r in over.items():
        n_over = sum(not x["within_bound"] for x in by_e[e])
        text += (f"; for e = {e:g} it is exceeded at {n_over} of the {len(by_e[e])} N tried (by up to "
                 f"{r['e_error_max'] / r['e_bound']:.1f} x, at N = {r['value']:.3g})")
    return text + "."


def _damped_section(study: Study, figures=()) -> list[str]:
    by_e = damped_by_e(study)
    if not by_e:
        return []
    f = study.facts.get("damped", {})
    rows0 = next(iter(by_e.values()))
    phases = rows0[0]["phases"]
    L = ["## 2b. Damped collision: restitution against steps per contact", "",
         f"Head-on collision of two equal discs ({1e3 * DAMPED_DIAMETER:g} mm, kn 1e8 each: 5e7 N/m in series, "
         f"frictionless, {2 * COLLISION_SPEED:g} m/s closing speed) of the material restitution e (zeta = -ln e / "
         "sqrt(pi^2 + ln^2 e)); dt = t_c / N with t_c = pi sqrt(m_eff / kn) / sqrt(1 - zeta^2), the damped "
         f"contact's duration. {phases} start phases, one pair each in one world: pair k's distance widened by "
         f"k/{phases} of the distance it closes in a step, so that its contact begins k/{phases} of a step later. "
         "Error: |e_measured / e - 1|, the largest and the mean over the phases (signed: of the phase with the "
         "largest). Bound: the engine's expected largest error (0.12 + 24 zeta^2) / N^2 "
         "(`taichidem.engine.diagnostics.restitution_error`). * the engine's default step (a Simulation without dt: "
         "min(0.5 x critical, t_c / N_min), N_min = sqrt((0.12 + 24 zeta^2) / 0.005) steps per contact). "
         "Cost: N steps per contact, so at a fixed simulated time the wall time is proportional to N (the runs' own "
         "wall times are not reported: the study measures cost by interleaved timing, not by single short runs).",
         ""]
    rows = []
    for e, rs in by_e.items():
        for r in rs:
            rows.append([f"{e:g}", f"{r['zeta']:.4f}", f"{r['value']:.3g}" + (" *" if r["default"] else ""),
                         f"{r['dt_s']:.3g}", f"{r['dt_fraction']:.3g}", _pct(r["e_error_max"], 4),
                         _pct(r["e_error_mean"], 4), f"{100 * r['e_error_signed']:+.4f} %",
                         _pct(r["e_bound"], 4), _fmt(r["within_bound"])])
    L += _table(["e", "zeta", "steps per contact N", "dt [s]", "dt / dt_crit", "error (max)", "error (mean)",
                 "error (signed)", "bound (0.12 + 24 zeta^2)/N^2", "within bound"], rows)
    L += ["", "Per e: the contact duration t_c, the default step's N, and the order p of the largest error "
          "(error ~ N^-p, least squares over the N swept, errors above 1e-6):", ""]
    L += _table(["e", "zeta", "t_c [s]", "dt_crit [s]", "default N", "order p"],
                [[f"{e:g}", f"{x['zeta']:.4f}", f"{x['contact_time_s']:.4g}", f"{x['dt_critical_s']:.4g}",
                  f"{x['default_steps']:.3g}", _g(x["order"], ".2f")] for e, x in f.items()])
    if any(Path(p).name == DAMPED_FIGURE for p in figures):
        L += ["", f"![restitution error against steps per contact]({DAMPED_FIGURE})"]
    return L + [""]


def _write_damped_only(study: Study, path, *, command: str, figures=()) -> Path:
    """The report of a study of the damped collision alone (``--damped-only``)."""
    f = study.facts
    L = ["# Accuracy against time: the damped collision", "",
         f"Output of `{command}` ({study.config.name} configuration), started {f.get('started', '?')}, "
         f"total wall time {f.get('wall_time_s', math.nan):.0f} s"
         + (" (**interrupted**: partial results)" if f.get("interrupted") else "") + ".",
         f"Machine: {machine_info(study.threads)}.", ""]
    sentence = damped_sentence(study)
    if sentence:
        L += [f"- {sentence}", ""]
    L += _damped_section(study, figures)
    return write_text(path, "\n".join(L) + "\n")


def write_markdown(study: Study, path, *, command: str, figures=()) -> Path:
    if study.facts.get("only") == "damped":
        return _write_damped_only(study, path, command=command, figures=figures)
    cfg = study.config
    f = study.facts
    L = ["# Accuracy against time: the price of each digit",
         "",
         f"Output of `{command}` ({cfg.name} configuration), started {f.get('started', '?')}, "
         f"total wall time {f.get('wall_time_s', math.nan):.0f} s"
         + (" (**interrupted**: partial results)" if f.get("interrupted") else "") + ".",
         f"Machine: {machine_info(study.threads)}."
         + (f" Runs: the samples and shears as {len(f.get('tasks', {}))} tasks on {f['executor']['description']} "
            f"(where each ran: study.pkl, facts['tasks']); the timing, collision and precision runs in the "
            f"app's process." if "executor" in f else ""),
         "",
         f"Study sample: random {cfg.edges}-gon clumps (circumscribed diameter 10-20 mm), "
         f"{1e3 * cfg.width:g} x {1e3 * cfg.height:g} mm box at porosity 0.17, consolidated to 0.8 MPa and "
         f"sheared to eps_a = {100 * cfg.max_strain:g} % (history row every {100 * cfg.record_strain:g} %); "
         f"seeds {', '.join(map(str, study.seeds))}. Defaults (the biaxial app's): h = 3 mm, dt = 0.5 x "
         f"critical, 0.5 /s, f64, skin 0.2 r_max; every knob is varied alone from them.",
         "",
         "Cost. The machine is shared with other jobs, so a single run's wall time can be off by a "
         "factor 2. Every cost below is therefore *shear steps x time per step*, the time per step "
         f"being the median of {cfg.timing_rounds} interleaved runs of {cfg.timing_steps} steps of each "
         "world (every h and every skin, platens closing at 0.5 /s); the rate and time-step runs share "
         "the default world. The measured single-run times are in the CSV (shear_time_s)."
         + (f" Timing noise: the default world, built twice and timed alike, gave times per step "
            f"{_pct(f['timing_noise'], 1)} apart; smaller speed differences are not resolved."
            if np.isfinite(f.get("timing_noise", math.nan)) else ""),
         ""]
    dr = f.get("default_run")
    if dr:
        L += [f"The default run (seed {study.seeds[0]}): {dr['particles']} particles, {dr['discs']} discs, "
              f"dt = {dr['dt_s']:.3g} s, {dr['shear_steps']} shear steps, peak q = {dr['peak_q'] / 1e6:.3f} MPa, "
              f"peak phi = {dr['peak_phi']:.2f} deg, inertial number {dr['inertial_number']:.1e}.", ""]
    L += converged_section(study)
    L += representation_section(study)
    L += paper_box_section(study)
    stopped = f.get("failed_shears", {})
    if stopped:
        L += ["Shears that the run guard stopped (a state that is no longer physical; they count as unstable "
              "and are left out of the tables):", ""] + [f"- `{name}`: {why}" for name, why in stopped.items()] + [""]
    L += ["## What the defaults cost and buy", ""]
    L += [f"- {s}" for s in default_sentences(study)]
    L += ["", "## Summary: error against cost, every knob", "",
          "Error: each knob's main error against its reference (the reference row has error 0); "
          "cost: one biaxial shear of the study sample.", ""]
    rows = []
    for knob in KNOBS:
        for r in study.rows:
            if r["knob"] != knob or "error" not in r or r.get("test") in SIDE_TESTS \
                    or (knob in ("element_size", "strain_rate") and r["seed"] != "all"):
                continue
            rows.append([KNOB_TITLES[knob], _value(knob, r["value"]) + (" **(default)**" if r["default"] else "")
                         + (" (ref.)" if r.get("reference") else ""),
                         _pct(r["error"], 3), _g(r.get("wall_time_s", math.nan)), r.get("error_kind", "")])
    L += _table(["knob", "setting", "error", "cost [s]", "error measured as"], rows)
    L += ["", "![error against cost](accuracy.png)", ""]
    res = study.facts.get("resolution", ())
    if res:
        scatter = f.get("q_scatter_rel", math.nan)
        L += ["## Resolved against the seed scatter", "",
              f"For every knob and setting: the relative difference in peak q from the knob's reference, "
              f"paired by seed (the same packing), over the seeds {', '.join(map(str, study.seeds))}: mean and "
              "95 % confidence interval (Student's t, n - 1 degrees of freedom); resolved when the interval "
              "excludes zero. Against: whether |mean| is below the sample-to-sample scatter of peak q"
              + (f" ({_pct(scatter)}: the standard deviation over seeds, pooled over h)." if np.isfinite(scatter)
                 else " (not measured with one seed)."), ""]
        L += _table(["knob", "setting", "against", "seeds", "d peak q (mean)", "95 % interval", "verdict"],
                    [[KNOB_TITLES[r["knob"]],
                      _value(r["knob"], r["value"]) + (" **(default)**" if r["default"] else ""),
                      _value(r["knob"], r["reference"]), str(r["seeds"]), _pct(r["mean"]), _ci(r), _verdict(r)]
                     for r in res])
        L += [""]
    L += _knob_sections(study, figures)
    for extra in figures:
        if Path(extra).name not in ("accuracy.png", DAMPED_FIGURE, PARETO_FIGURE):
            L += [f"![{Path(extra).stem}]({Path(extra).name})", ""]
    return write_text(path, "\n".join(L) + "\n")


#: the columns of ``rows.curve_errors`` in the element-size and strain-rate tables
CURVE_HEADER = ("RMS d q / peak q", "RMS d eps_v", "peak dilatancy angle [deg]", "coordination at peak",
                "fabric anisotropy (end)")


def _curve_cells(r: dict) -> list[str]:
    return [_pct(r.get("q_rms_rel", math.nan)), _pct(r.get("eps_v_rms", math.nan), 3),
            _g(r.get("dilatancy_deg", math.nan), ".2f"), _g(r.get("coordination_at_peak", math.nan)),
            _g(r.get("anisotropy_end", math.nan))]


def _value(knob, v):
    if knob == "element_size":
        return f"h = {1e3 * v:g} mm"
    if knob == "time_step":
        return f"{v:g} x dt_crit"
    if knob == "strain_rate":
        return f"{v:g} /s"
    if knob == "skin":
        return f"{v:g} r_max"
    if knob == REPRESENTATION:
        return f"clumps, h = {1e3 * DEFAULTS['element_size']:g} mm" if v == CLUMP else f"discs, mu_r = {v:g}"
    return str(v)


def _knob_sections(study: Study, figures=()) -> list[str]:
    L = []
    n_seeds = len(study.seeds)
    scatter = study.facts.get("q_scatter_rel", math.nan)
    agg = study.select("element_size", seed="all")
    if agg:
        L += ["## 1. Element size h", "",
              "Shape error: over a fixed set of random 4-, 6- and 8-gons (10-20 mm), the clump's union of "
              "discs against the true polygon (area of the symmetric difference / polygon area, mean and "
              "max; Hausdorff distance / circumscribed radius r, mean and max). Part of the area error is "
              "the gaps the equal-area discs enclose inside the polygon, which do not vanish as h falls "
              "(a property of the paper's construction, not of the mesh). The mesh itself tiles the "
              "polygon exactly (mesh area error column: elements against polygon). Mechanics: per seed, "
              "one sample made at h = 3 mm, then its packing re-meshed at every h (same polygons at the "
              "same poses, clumps shrunk to 0.9 and grown back with friction off, settled), consolidated "
              "and sheared; peak q and phi against the finest h of the same seed (mean ± std over "
              f"{n_seeds} seed(s)); "
              + (f"sample-to-sample scatter of peak q (std over seeds, pooled over h): {_pct(scatter)}."
                 if np.isfinite(scatter) else "one seed: the scatter is not measured."), ""]
        L += _table(["h [mm]", "discs/clump (shape set)", "discs/clump (sample)", "area error", "area error max",
                     "of which enclosed gaps", "Hausdorff/r", "Hausdorff/r max", "mesh area error", "peak q [MPa]",
                     "d peak q", "d peak phi [deg]",
                     "max |d eps_v|", *CURVE_HEADER, "porosity (consolidated)", "time/step [ms]", "cost [s]",
                     "measured [s]"],
                    [[f"{1e3 * r['value']:g}" + (" *" if r["default"] else ""), f"{r['discs_per_clump']:.1f}",
                      f"{r['sample_discs_per_clump']:.1f}", _pct(r["area_error"]), _pct(r["area_error_max"]),
                      _pct(r["hole_fraction"]), _pct(r["hausdorff_r"]), _pct(r["hausdorff_r_max"]),
                      f"{r['mesh_area_error']:.1e}",
                      f"{r['peak_q'] / 1e6:.3f}", _pm(r["dq_rel"], r["dq_rel_std"]), f"{r['dphi_deg']:+.2f}",
                      f"{100 * r['eps_v_maxdiff']:.3f} %", *_curve_cells(r), f"{r['porosity']:.4f}",
                      f"{1e3 * r['time_per_step_s']:.3f}",
                      _g(r.get("wall_time_s", math.nan)), f"{r['shear_time_s']:.1f}"] for r in agg])
        L += [""]
    coll = study.select("time_step", test="collision")
    if coll:
        f = study.facts
        L += ["## 2. Time step", "",
              f"Collision test: {f.get('collision_pairs')} off-centre collisions of two hexagon clumps "
              f"(15 mm, h = 3 mm, 2 m/s closing speed), frictionless and undamped; dt as a fraction of the "
              f"engine's critical-step estimate met during the contacts ({f.get('collision_dt_critical', 0):.3g} s). "
              f"Energy error = |E_after - E_before| / E_before per pair, mean and max (analytic reference: 0); "
              f"largest overlap against the smallest dt. Wall time per simulated second of the study sample: "
              f"its time per step / (fraction x its critical step, {f.get('packing_dt_critical', 0):.3g} s). "
              f"Fails: energy error > {UNSTABLE_ENERGY:.0%} or non-finite.", ""]
        L += _table(["dt / dt_crit", "energy error (mean)", "energy error (max)", "max overlap / r",
                     "overlap vs finest", "energy within 10 %", "wall s per simulated s"],
                    [[f"{r['value']:g}" + (" *" if r["default"] else ""), _pct(r["energy_error"], 4),
                      _pct(r["energy_error_max"], 4), _g(r["max_overlap_r"]), _pct(r["overlap_rel_error"], 3),
                      _fmt(r["stable"]), f"{r['wall_per_sim_s']:.0f}"] for r in coll])
        pack = study.select("time_step", test="packing")
        if pack:
            L += ["", "Stability: the study packing at the end of the default shear (seed "
                  f"{study.seeds[0]}; friction 0.5, local damping 0.7, walls stopped), "
                  f"{study.config.stability_steps} steps at each dt from that state (critical step there "
                  f"{study.facts.get('packing_dt_critical', 0):.3g} s); unstable when the kinetic energy exceeds "
                  f"{UNSTABLE_KINETIC:g} x the initial elastic energy or anything is non-finite.", ""]
            L += _table(["dt / dt_crit", "stable", "kinetic / initial elastic", "largest overlap growth"],
                        [[f"{r['value']:g}", _fmt(r["stable"]), _g(r["kinetic_ratio"]), _g(r["overlap_growth"])]
                         for r in pack])
        bia = study.select("time_step", test="biaxial")
        if bia:
            L += ["", "Biaxial shear of the consolidated sample (seed "
                  f"{study.seeds[0]}) at each safety factor, against the smallest:", ""]
            L += _table(["safety", "dt [s]", "peak q [MPa]", "d peak q", "max |d eps_v|", "cost [s]",
                         "measured [s]", "wall s per simulated s"],
                        [[f"{r['value']:g}" + (" *" if r["default"] else ""), f"{r['dt_s']:.3g}",
                          f"{r['peak_q'] / 1e6:.3f}", _pct(r["dq_rel"]), f"{100 * r['eps_v_maxdiff']:.3f} %",
                          _g(r.get("wall_time_s", math.nan)), f"{r['shear_time_s']:.1f}",
                          _g(r.get("wall_per_sim_s", math.nan), ".0f")] for r in bia])
        L += [""]
    L += _damped_section(study, figures)
    agg = study.select("strain_rate", seed="all")
    if agg:
        L += ["## 3. Axial strain rate", "",
              f"The consolidated sample of each seed sheared at each rate; against the slowest rate "
              f"(mean ± std over {n_seeds} seed(s) of the paired differences). I: the largest inertial "
              f"number of the shear (docs/physics.md).", ""]
        L += _table(["rate [1/s]", "peak q [MPa]", "d peak q", "d peak phi [deg]", "max |d eps_v|", *CURVE_HEADER,
                     "I", "shear steps", "cost [s]", "measured [s]"],
                    [[f"{r['value']:g}" + (" *" if r["default"] else ""), f"{r['peak_q'] / 1e6:.3f}",
                      _pm(r["dq_rel"], r["dq_rel_std"]), f"{r['dphi_deg']:+.2f}",
                      f"{100 * r['eps_v_maxdiff']:.3f} %", *_curve_cells(r), f"{r['inertial_number']:.1e}",
                      f"{r['shear_steps']:.0f}", _g(r.get("wall_time_s", math.nan)),
                      f"{r['shear_time_s']:.1f}"] for r in agg])
        L += [""]
    prec = study.select("precision")
    if prec:
        L += ["## 4. Precision", "",
              "Each precision in its own process on the same inputs (made in f64): speed on the benchmark "
              "packing (median of every timed run, rounds interleaved f64, f32, f64, ...), the collision "
              "ensemble at 0.1 x critical, and the biaxial shear of the same consolidated sample.", ""]
        L += _table(["precision", "bench discs", "disc-steps/s", "speed vs f64", "timed runs",
                     "collision energy error", "velocity difference", "peak q [MPa]", "d peak q",
                     "max |d eps_v|", "measured shear [s]"],
                    [[r["value"] + (" *" if r["default"] else ""), str(r["bench_discs"]),
                      f"{r['disc_steps_per_s']:.3g}", f"{r['speedup']:.2f}", str(r["timed_runs"]),
                      _pct(r["energy_error"], 4), _pct(r["velocity_diff_rel"], 4),
                      _g(r.get("peak_q", math.nan) / 1e6, ".3f"), _pct(r.get("dq_rel", math.nan)),
                      _pct(r.get("eps_v_maxdiff", math.nan), 3), _g(r.get("shear_time_s", math.nan), ".1f")]
                     for r in prec])
        L += [""]
    skin = study.select("skin")
    if skin:
        cfg = study.config
        L += ["## 5. Neighbour-list skin", "",
              f"Speed: one simulation per skin (x the largest disc radius) on the consolidated sample (seed "
              f"{study.seeds[0]}), platens closing at {DEFAULTS['strain_rate']:g} /s, lateral walls fixed, "
              f"{cfg.timing_steps} steps from the same state, {cfg.timing_rounds} interleaved round(s) "
              "together with the element-size worlds, median. "
              "Contacts: after each timed run"
              + (f", and in the biaxial shear with each skin at every {cfg.check_every}th history row and at "
                 "the end" if cfg.skin_biaxial else "")
              + ", the list's contact set against a brute-force all-pairs search on the same state (check "
              "time excluded from the wall time). d peak q: the biaxial shear against the smallest skin.", ""]
        L += _table(["skin / r_max", "steps/s", "rebuilds / 1000 steps", "list rows / disc", "checks",
                     "touching pairs checked", "missed", "shear steps/s (single run)", "peak q [MPa]",
                     "d peak q"],
                    [[f"{r['value']:g}" + (" *" if r["default"] else ""), f"{r['steps_per_s']:.0f}",
                      f"{r['rebuilds_per_1000']:.2f}", f"{r['rows_per_disc']:.1f}", str(r["contact_checks"]),
                      str(r["contacts_checked"]), str(r["missed_contacts"]),
                      _g(r.get("shear_steps_per_s", math.nan), ".0f"),
                      _g(r.get("peak_q", math.nan) / 1e6, ".3f"), _pct(r.get("dq_rel", math.nan), 3)]
                     for r in skin])
        L += [""]
    return L
