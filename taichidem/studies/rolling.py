"""The rolling-resistance study: what rolling friction mu_r makes a disc sample as strong as the
paper's clumps of n-gons, and what the discs save in time (docs/rolling.md).

Owns: ``tasks`` (disc samples at each mu_r and the clump samples S-1..S-3, every one at each
seed, all at the same box, porosity, stress and protocol), ``run_rolling_task`` (what a worker
does: ``ensemble.run_task`` with the fabric anisotropy of the contact normals at the end of
shearing), ``row_of`` (a result's summary with the coordination number at the peak), ``groups`` (per group the 95 %
intervals of its peak q, peak phi, dilatancy, coordination, anisotropy and wall time),
``matches`` (for each clump sample the mu_r at which the discs' mean peak q, and peak phi, equal
its mean, with the mu_r range over which the discs' mean lies inside its 95 % interval, by
linear interpolation between the mu_r of the study) and ``report`` (the tables as text).
"""
from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import numpy as np

from taichidem.measure import fabric
from taichidem.presets import PRESETS, SERVO_INTERVAL, sample_id
from taichidem.protocol.biaxial import BiaxialSpec
from taichidem.sample.packing import PAPER_MATERIAL, SampleSpec
from taichidem.studies import ensemble

#: the study's rolling friction coefficients (issue 25) and clump shapes (S-1..S-3)
MU_R = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5)
SHAPES = (4, 6, 8)
#: the per-run values the study compares: key, scale for printing, label
VALUES = (("peak_q_Pa", 1e-6, "peak q [MPa]"), ("peak_phi_deg", 1.0, "peak phi [deg]"),
          ("max_contraction", 100.0, "max contraction [%]"), ("final_eps_v", 100.0, "final eps_v [%]"),
          ("coordination_at_peak", 1.0, "coordination at peak"),
          ("anisotropy_end", 1.0, "fabric anisotropy (end)"), ("wall_time_s", 1.0, "wall time [s]"))


def disc_id(mu_r: float) -> str:
    """The group name of the disc samples at rolling friction ``mu_r``."""
    return f"D-mu{mu_r:g}"


def tasks(*, preset: str, seeds, mu_r=MU_R, shapes=SHAPES, strain_rate: float | None = None,
          max_strain: float = 0.1) -> list[ensemble.Task]:
    """Every run of the study: discs at each ``mu_r`` and clumps of each of ``shapes``, at each
    of ``seeds``, in the box of ``preset`` (the paper's particle sizes), with the biaxial app's
    protocol for that preset (its servo interval), up to ``max_strain``."""
    box = PRESETS[preset]
    proto = BiaxialSpec(servo_interval=SERVO_INTERVAL[preset], max_strain=float(max_strain),
                        **({"strain_rate": float(strain_rate)} if strain_rate else {}))
    out = []
    for seed in seeds:
        for m in mu_r:
            material = replace(PAPER_MATERIAL, rolling_friction=float(m))
            out.append(ensemble.Task(disc_id(m), SampleSpec(edges=0, seed=int(seed), material=material, **box),
                                     proto))
        for n in shapes:
            out.append(ensemble.Task(sample_id(n), SampleSpec(edges=n, seed=int(seed), **box), proto))
    return out


def end_measures(run) -> dict:
    """What the study adds to a run's summary (``ensemble.run_task``'s ``measures``): the
    fabric anisotropy of the body contact normals at the end of shearing."""
    return dict(anisotropy_end=float(fabric(run.simulation).anisotropy))


#: what a worker runs per task: ``ensemble.run_task`` with ``end_measures``
run_rolling_task = partial(ensemble.run_task, measures=end_measures)


def row_of(result: dict) -> dict:
    """A finished task's summary with the coordination number at the peak of q (from its
    history)."""
    q = np.asarray(result["history"]["q"], np.float64)
    coordination = np.asarray(result["history"]["coordination"], np.float64)
    k = int(np.nanargmax(q)) if np.any(np.isfinite(q)) else None
    return dict(result["summary"], coordination_at_peak=float(coordination[k]) if k is not None else math.nan)


def groups(rows: list[dict]) -> dict:
    """Per group id (``D-mu...``, ``S-k``): {value key: ``ensemble.interval``} over its rows."""
    out: dict = {}
    for gid in dict.fromkeys(r["id"] for r in rows):
        mine = [r for r in rows if r["id"] == gid]
        out[gid] = {k: ensemble.interval([float(r[k]) for r in mine]) for k, _, _ in VALUES}
        # the median wall time: a worker's first run of a kind also compiles its kernels
        out[gid]["wall_time_s"]["median"] = float(np.median([float(r["wall_time_s"]) for r in mine]))
    return out


def _crossing(mu: np.ndarray, y: np.ndarray, target: float) -> float:
    """The smallest mu at which the piecewise-linear y(mu) reaches ``target`` (NaN if never)."""
    for a in range(len(mu) - 1):
        y0, y1 = y[a], y[a + 1]
        if (y0 - target) * (y1 - target) <= 0 and y1 != y0:
            return float(mu[a] + (target - y0) * (mu[a + 1] - mu[a]) / (y1 - y0))
    return math.nan


def matches(table: dict, mu_r=MU_R, shapes=SHAPES) -> dict:
    """For each clump sample and each of peak q and peak phi: the mu_r at which the discs'
    mean equals the clumps' mean, and the mu_r at which the discs' mean meets the two ends of
    the clumps' 95 % interval (the matched mu_r's range); NaN where the discs never reach it
    (the report says "> the largest mu_r")."""
    mu = np.array([m for m in mu_r if disc_id(m) in table], np.float64)
    out: dict = {}
    for n in shapes:
        sid = sample_id(n)
        if sid not in table:
            continue
        out[sid] = {}
        for key in ("peak_q_Pa", "peak_phi_deg"):
            y = np.array([table[disc_id(m)][key]["mean"] for m in mu])
            lo, hi = table[sid][key]["ci95"]
            ends = sorted(_crossing(mu, y, v) for v in (lo, hi))
            out[sid][key] = dict(mu_r=_crossing(mu, y, table[sid][key]["mean"]), range=ends)
    return out


def nearest(mu_r: float, grid=MU_R) -> float:
    """The study's mu_r closest to ``mu_r`` (the disc group compared at a match)."""
    return float(min(grid, key=lambda m: abs(m - mu_r)))


def report(table: dict, match: dict, mu_r=MU_R) -> str:
    """The study's tables as text: every group's intervals, then each clump sample's matched
    mu_r and, at the nearest mu_r of the study, the discs beside the clumps."""
    lines = ["group        n  " + "  ".join(f"{label:>26}" for _, _, label in VALUES)]
    for gid, vals in table.items():
        cells = []
        for key, scale, _ in VALUES:
            iv = vals[key]
            lo, hi = iv["ci95"]
            cells.append(f"{iv['mean'] * scale:8.4g} [{lo * scale:7.4g}, {hi * scale:7.4g}]")
        lines.append(f"{gid:10s} {vals['peak_q_Pa']['n']:3d}  " + "  ".join(f"{c:>26}" for c in cells))
    lines.append("")
    for sid, by in match.items():
        for key, label in (("peak_q_Pa", "peak q"), ("peak_phi_deg", "peak phi")):
            m = by[key]
            lo, hi = (f"{v:.3g}" if math.isfinite(v) else f"> {max(mu_r):g}" for v in m["range"])
            at = f"{m['mu_r']:.3g}" if math.isfinite(m["mu_r"]) else f"none up to {max(mu_r):g}"
            lines.append(f"{sid}: discs match its {label} at mu_r = {at} (its 95 % interval: mu_r in [{lo}, {hi}])")
        m = by["peak_q_Pa"]["mu_r"]
        if math.isfinite(m):
            d = table[disc_id(nearest(m, mu_r))]
            c = table[sid]
            speed = c["wall_time_s"]["median"] / d["wall_time_s"]["median"]
            pct = {k: (100 * d[k]["mean"], 100 * c[k]["mean"]) for k in ("max_contraction", "final_eps_v")}
            lines.append(f"  at mu_r = {nearest(m, mu_r):g}: max contraction {pct['max_contraction'][0]:.3g} % "
                         f"(clumps {pct['max_contraction'][1]:.3g} %), final eps_v {pct['final_eps_v'][0]:.3g} % "
                         f"({pct['final_eps_v'][1]:.3g} %), coordination {d['coordination_at_peak']['mean']:.3g} "
                         f"({c['coordination_at_peak']['mean']:.3g}), anisotropy "
                         f"{d['anisotropy_end']['mean']:.3g} ({c['anisotropy_end']['mean']:.3g}); "
                         f"a disc run takes 1/{speed:.3g} of a clump run's wall time (medians "
                         f"{d['wall_time_s']['median']:.3g} s and {c['wall_time_s']['median']:.3g} s)")
    return "\n".join(lines)
