"""The accuracy study's figures: the error of every knob against its cost, and the damped collisions.

Owns: ``write_figures`` (``accuracy.png``: peak q error against cost per knob, with the seed
scatter; ``accuracy_knobs.png``: each knob's curves; ``DAMPED_FIGURE``: the damped collisions'
restitution error against steps per contact, with the expected bound), ``damped_figure``;
``PARETO_FIGURE`` (``pareto_figure``: each converging knob's error against the converged answer,
with its interval, against the cost of one shear, and the settings no other beats in both).
Figures are ``matplotlib.figure.Figure`` objects drawn off-screen (no pyplot, no backend
chosen), written atomically. The tables and text: ``report``.
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

from taichidem.engine.diagnostics import restitution_error
from taichidem.record.files import atomic_write
from taichidem.studies.accuracy.config import (
    CLUMP,
    KNOB_TITLES,
    KNOBS,
    Study,
)
from taichidem.studies.accuracy.convergence import pareto_front
from taichidem.studies.accuracy.report import (
    DAMPED_FIGURE,
    PARETO_FIGURE,
    QUANTITY_TITLES,
    SIDE_TESTS,
    converged_rows,
    damped_by_e,
)

DAMPED_COLOURS = ("#2980b9", "#e67e22", "#c0392b", "#27ae60", "#8e44ad")
KNOB_STYLE = {"element_size": ("#c0392b", "o"), "time_step": ("#2980b9", "s"),
              "strain_rate": ("#27ae60", "^"), "precision": ("#8e44ad", "D"), "skin": ("#7f8c8d", "v"),
              "representation": ("#d35400", "P")}


def write_figures(study: Study, out_dir) -> list[Path]:
    """accuracy.png (every knob: error against wall time, log axes, defaults starred),
    accuracy_knobs.png (each knob's own measures) and, with the damped collision's rows,
    accuracy_damped.png (``damped_figure``); a damped-only study (``--damped-only``): the last
    alone."""
    out = [] if study.facts.get("only") == "damped" else _knob_figures(study, Path(out_dir))
    if study.facts.get("converged"):
        out.append(pareto_figure(study, Path(out_dir) / PARETO_FIGURE))
    if study.select("time_step", test="damped"):
        out.append(damped_figure(study, Path(out_dir) / DAMPED_FIGURE))
    return out


def pareto_figure(study: Study, path) -> Path:
    """Peak q and peak phi: |error| against the reference, the converged answer where it is
    trusted and else the finest setting (``report.converged_rows``),
    against the cost of one shear [s], log-log, one colour per knob, bars over the 95 %
    interval of |error| (from 0's floor where the interval holds 0), defaults starred, and the
    Pareto front (upper ends of the bars: no setting is cheaper and surely better) dashed."""
    floor = 1e-4
    rows = [r for r in converged_rows(study) if np.isfinite(r["cost"])]
    fig = Figure(figsize=(10.5, 4.4))
    axes = fig.subplots(1, 2)
    for ax, quantity in zip(axes, QUANTITY_TITLES):
        pts = [r for r in rows if r["quantity"] == quantity]
        for knob in KNOBS:
            mine = sorted((r for r in pts if r["knob"] == knob), key=lambda r: r["cost"])
            if not mine:
                continue
            color, marker = KNOB_STYLE[knob]
            x = np.array([r["cost"] for r in mine])
            top = np.array([max(_upper(r), floor) for r in mine])
            bottom = np.array([floor if r["lo"] <= 0 <= r["hi"] else max(min(abs(r["lo"]), abs(r["hi"])), floor)
                               for r in mine])
            y = np.clip([abs(r["mean"]) for r in mine], bottom, top)
            ax.errorbar(x, y, yerr=[y - bottom, top - y], marker=marker, color=color, lw=1.2, ms=5, capsize=2,
                        label=KNOB_TITLES[knob])
            for r, xi, yi in zip(mine, x, y):
                ax.annotate(_short(knob, r["value"]), (xi, yi), textcoords="offset points", xytext=(3, 3),
                            fontsize=6, color=color)
                if r["default"]:
                    ax.plot([xi], [yi], marker="*", ms=15, mfc="none", mec="k", mew=1.0, zorder=5)
        if pts:
            front = [pts[i] for i in pareto_front([(r["cost"], _upper(r)) for r in pts])]
            ax.plot([r["cost"] for r in front], [max(_upper(r), floor) for r in front], "k--",
                    lw=0.8, label="Pareto front (upper ends)")
        ax.axhline(0.02, color="0.6", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())   # a narrow log range crowds the minor labels
        ax.set_xlabel("cost of one shear [s]")
        ax.set_ylabel(f"|{QUANTITY_TITLES[quantity]} - reference| / reference")
        ax.set_title(QUANTITY_TITLES[quantity], fontsize=10)
        ax.grid(True, which="both", alpha=0.25)
    axes[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    with atomic_write(path) as fh:
        fig.savefig(fh, format="png", dpi=110)
    return Path(path)


def _upper(r: dict) -> float:
    """The upper end of |error|'s 95 % interval of a ``converged_rows`` row."""
    return max(abs(r["lo"]), abs(r["hi"]))


def damped_figure(study: Study, path) -> Path:
    """The damped collision: |e_measured / e - 1| against steps per contact N, log-log, one
    colour per e (largest over the phases: solid; mean: dashed), the expected largest error
    (0.12 + 24 zeta^2) / N^2 dotted, the engine's default step starred."""
    floor = 1e-7
    fig = Figure(figsize=(7.2, 4.8))
    ax = fig.subplots()
    for k, (e, rows) in enumerate(damped_by_e(study).items()):
        c = DAMPED_COLOURS[k % len(DAMPED_COLOURS)]
        n = np.array([r["value"] for r in rows])
        ax.plot(n, [max(r["e_error_max"], floor) for r in rows], "o-", color=c, ms=4,
                label=f"e = {e:g} (zeta {rows[0]['zeta']:.3f}): largest")
        ax.plot(n, [max(r["e_error_mean"], floor) for r in rows], "--", color=c, lw=1, label="  mean")
        nn = np.geomspace(n.min(), n.max(), 50)
        ax.plot(nn, [restitution_error(rows[0]["zeta"], x) for x in nn], ":", color=c, lw=1.2,
                label="  (0.12 + 24 zeta^2)/N^2")
        for r in rows:
            if r["default"]:
                ax.plot([r["value"]], [max(r["e_error_max"], floor)], "*", ms=15, mfc="none", mec="k", zorder=5)
    ax.plot([], [], "*", ms=12, mfc="none", mec="k", label="default step")
    ax.axhline(0.005, color="0.5", lw=0.8, ls="-.", label="0.5 %")
    ax.set(xscale="log", yscale="log", xlabel="steps per contact N = t_c / dt",
           ylabel="|e_measured / e - 1|",
           title=f"damped head-on collision: restitution error against steps per contact "
                 f"({rows[0]['phases']} start phases)")
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    with atomic_write(path) as f:
        fig.savefig(f, dpi=100, format="png")
    return Path(path)


def _knob_figures(study: Study, out_dir: Path) -> list[Path]:
    """accuracy.png and accuracy_knobs.png (``write_figures``)."""
    floor = 1e-5
    fig = Figure(figsize=(8.2, 4.6))
    ax = fig.subplots()
    for knob in KNOBS:
        pts = [r for r in study.rows if r["knob"] == knob and "error" in r and r.get("test") not in SIDE_TESTS
               and not (knob in ("element_size", "strain_rate") and r["seed"] != "all")
               and np.isfinite(r.get("wall_time_s", math.nan))]
        if not pts:
            continue
        pts.sort(key=lambda r: r["wall_time_s"])
        color, marker = KNOB_STYLE[knob]
        x = np.array([r["wall_time_s"] for r in pts])
        y = np.array([max(r["error"], floor) for r in pts])
        ax.plot(x, y, marker=marker, color=color, label=KNOB_TITLES[knob], lw=1.3, ms=5)
        for r, xi, yi in zip(pts, x, y):
            ax.annotate(_short(knob, r["value"]), (xi, yi), textcoords="offset points", xytext=(3, 3),
                        fontsize=6, color=color)
            if r["default"]:
                ax.plot([xi], [yi], marker="*", ms=15, mfc="none", mec="k", mew=1.0, zorder=5)
    sc = study.facts.get("q_scatter_rel", math.nan)
    if np.isfinite(sc):
        ax.axhline(sc, color="k", ls="--", lw=0.8, label=f"sample-to-sample scatter\n({len(study.seeds)} seeds)")
    ax.axhline(floor, color="0.6", lw=0.6, ls=":", label=f"reference setting\n(error 0, drawn at {floor:g})")
    ax.plot([], [], "*", ms=12, mfc="none", mec="k", label="default")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cost of one biaxial shear of the study sample [s]\n(shear steps x interleaved median time per step)")
    ax.set_ylabel("relative error of peak q\nagainst the knob's reference")
    ax.set_title(f"taichidem accuracy study ({study.config.name}): peak q error against cost, one curve per knob",
                 fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    main = out_dir / "accuracy.png"
    with atomic_write(main) as f:
        fig.savefig(f, dpi=100, format="png")

    fig = Figure(figsize=(13, 7.6))
    axes = fig.subplots(2, 3)
    axes = axes.ravel()
    # (a) shape error against time per step
    ax = axes[0]
    agg = sorted(study.select("element_size", seed="all"), key=lambda r: r["time_per_step_s"])
    if agg:
        t = [1e3 * r["time_per_step_s"] for r in agg]
        for key, lab, m in (("area_error", "area error |P xor U|/|P|", "o"),
                            ("hausdorff_r", "Hausdorff / r", "s"), ("abs_dq_rel", "|d peak q| (vs finest)", "^")):
            ax.plot(t, [max(r[key], floor) for r in agg], marker=m, label=lab)
        for r, ti in zip(agg, t):
            ax.annotate(f"{1e3 * r['value']:g} mm", (ti, max(r["area_error"], floor)), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
            if r["default"]:
                for key in ("area_error", "hausdorff_r", "abs_dq_rel"):
                    ax.plot([ti], [max(r[key], floor)], "k*", ms=12, mfc="none")
    ax.set(xscale="log", yscale="log", xlabel="time per step [ms]", ylabel="error",
           title="1. element size h: shape and peak q")
    ax.legend(fontsize=7)
    # (b) collision energy error against wall time per simulated second
    ax = axes[1]
    coll = study.select("time_step", test="collision")
    if coll:
        x = [r["wall_per_sim_s"] for r in coll]
        ax.plot(x, [min(max(r["energy_error"], floor), 1e2) for r in coll], "o-", color="#2980b9",
                label="collision energy error")
        ax.plot(x, [min(max(r["overlap_rel_error"], floor), 1e2) for r in coll], "s--", color="#e67e22",
                label="largest overlap vs finest dt")
        for r, xi in zip(coll, x):
            yi = min(max(r["energy_error"], floor), 1e2)
            ax.annotate(f"{r['value']:g}", (xi, yi), fontsize=7, xytext=(3, 3), textcoords="offset points")
            if not r["stable"]:
                ax.plot([xi], [yi], "rx", ms=10)
            if r["default"]:
                ax.plot([xi], [yi], "k*", ms=12, mfc="none")
    ax.set(xscale="log", yscale="log", xlabel="wall s per simulated s (study sample)",
           ylabel="relative error", title="2. time step (x critical; red x = unstable)")
    ax.legend(fontsize=7)
    # (c) strain rate: eps_v curve difference and peak q against shear time
    ax = axes[2]
    agg = sorted(study.select("strain_rate", seed="all"), key=lambda r: r.get("wall_time_s", math.nan))
    if agg:
        x = [r.get("wall_time_s", math.nan) for r in agg]
        ax.plot(x, [max(r["eps_v_maxdiff"], floor) for r in agg], "o-", label="max |d eps_v| (absolute)")
        ax.plot(x, [max(r["abs_dq_rel"], floor) for r in agg], "^-", label="|d peak q| / peak q")
        ax.plot(x, [r["inertial_number"] for r in agg], "s:", label="inertial number I")
        for r, xi in zip(agg, x):
            ax.annotate(f"{r['value']:g}/s", (xi, max(r["eps_v_maxdiff"], floor)), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
            if r["default"]:
                ax.plot([xi], [max(r["eps_v_maxdiff"], floor)], "k*", ms=12, mfc="none")
    ax.set(xscale="log", yscale="log", xlabel="shear cost [s]", ylabel="error / I",
           title="3. strain rate (vs slowest)")
    ax.legend(fontsize=7)
    # (d) precision
    ax = axes[3]
    prec = study.select("precision")
    if prec:
        x = [1e9 / r["disc_steps_per_s"] for r in prec]
        for key, lab, m in (("energy_error", "collision energy error", "o"),
                            ("abs_dq", "|d peak q| vs f64", "^")):
            ys = [max(abs(r.get("dq_rel", math.nan)) if key == "abs_dq" else r[key], floor) for r in prec]
            if not np.all(np.isfinite(ys)):
                continue
            ax.plot(x, ys, m, ms=8, label=lab)
            for r, xi, yi in zip(prec, x, ys):
                ax.annotate(r["value"], (xi, yi), fontsize=7, xytext=(4, 3), textcoords="offset points")
                if r["default"]:
                    ax.plot([xi], [yi], "k*", ms=12, mfc="none")
    ax.set(yscale="log", xlabel="ns per disc-step (benchmark packing)", ylabel="error",
           title="4. precision f64 / f32")
    if prec:
        lo, hi = min(x), max(x)
        ax.set_xlim(lo - 0.3 * (hi - lo + 1e-3), hi + 0.3 * (hi - lo + 1e-3))
    ax.legend(fontsize=7)
    # (e) skin: speed and rebuilds
    ax = axes[4]
    skin = study.select("skin")
    if skin:
        x = [r["value"] for r in skin]
        ax.plot(x, [r["steps_per_s"] for r in skin], "o-", color="#7f8c8d", label="steps/s")
        for r in skin:
            if r["default"]:
                ax.plot([r["value"]], [r["steps_per_s"]], "k*", ms=12, mfc="none")
        ax2 = ax.twinx()
        ax2.plot(x, [r["rebuilds_per_1000"] for r in skin], "s--", color="#e67e22", label="rebuilds / 1000 steps")
        ax2.set_ylabel("rebuilds per 1000 steps", color="#e67e22")
        if all(r["rebuilds_per_1000"] > 0 for r in skin):
            ax2.set_yscale("log")
        missed = sum(r["missed_contacts"] for r in skin)
        checked = sum(r["contacts_checked"] for r in skin)
        ax.text(0.03, 0.04, f"missed contacts: {missed} of {checked} checked", transform=ax.transAxes, fontsize=8)
    ax.set(xscale="log", xlabel="skin / r_max", ylabel="steps/s", title="5. neighbour skin")
    # (f) eps_v and q curves per strain rate (first seed)
    ax = axes[5]
    curves = study.curves.get("strain_rate", {})
    for k, (rate, (ea, _q, ev)) in enumerate(sorted(curves.items())):
        c = matplotlib.colormaps["viridis"](k / max(1, len(curves) - 1))
        ax.plot(100 * ea, 100 * ev, color=c, label=f"{rate:g} /s")
    ax.set(xlabel="eps_a [%]", ylabel="eps_v [%] (+ contraction)",
           title=f"eps_v(eps_a) per strain rate (seed {study.seeds[0]})")
    if curves:
        ax.legend(fontsize=7)
    for a in axes:
        a.grid(alpha=0.3, which="both")
        for axis, (lo, hi) in ((a.xaxis, a.get_xlim()), (a.yaxis, a.get_ylim())):
            if axis.get_scale() != "log":
                continue
            if lo > 0 and hi / lo < 10:      # within one decade: label a few minor ticks
                axis.set_minor_locator(LogLocator(subs=(2.0, 3.0, 5.0)))
                axis.set_minor_formatter(FormatStrFormatter("%g"))
            else:
                axis.set_minor_formatter(NullFormatter())
    fig.tight_layout()
    knobs = out_dir / "accuracy_knobs.png"
    with atomic_write(knobs) as f:
        fig.savefig(f, dpi=80, format="png")
    return [main, knobs]


def _short(knob, v):
    if knob == "element_size":
        return f"{1e3 * v:g}mm"
    if knob == "strain_rate":
        return f"{v:g}/s"
    if knob == "precision":
        return v
    if knob == "representation":
        return "clumps" if v == CLUMP else f"discs mu_r {v:g}"
    return f"{v:g}"
