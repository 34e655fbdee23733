"""A knob's converged answer and the verdict on each setting's error against it (no Taichi).

Owns: ``fit_power`` (q(x) = q0 + c x^p by least squares: q0 and c linear at each order p, p by
a search), ``observed_order`` (the order that the three finest settings alone show, Richardson's
way for unequal ratios), ``extrapolate`` (the fit to the seeds' means, its bootstrap over seeds
with the 95 % intervals of q0 and p, and whether the sequence is in its asymptotic range;
``limit_of``: the same, or None where it cannot be fitted),
``seed_limits`` (each seed's own limit at the fitted order), ``errors_against`` (each setting's
relative error against q0 with the wider of a paired bootstrap interval and a Student-t
interval of the seeds' paired errors; ``error_of``: the same for one set of runs, e.g. another
representation of the particles), ``verdict`` (resolved, bounded or open),
``seeds_to_decide`` (how many seeds a paired error needs before its interval decides),
``pareto_front`` and ``cheapest`` (the settings worth their cost, the cheapest for an error).

Why a fit and not the finest run: the finest setting has an error of its own, and a difference
against it is smaller than the error against the limit by the finest setting's error. The fit
extrapolates x -> 0 (element size, time step, strain rate); its interval comes from a bootstrap
over seeds because seed-to-seed scatter, not the fit's residual, dominates (docs/accuracy.md).
"""
from __future__ import annotations

import math

import numpy as np

#: the orders p searched by ``fit_power`` (a grid, then a refinement around its best)
ORDER_RANGE = (0.25, 6.0)
#: an error within +- this is bounded (issue 28: "lies within +-2 %")
BOUND = 0.02


def _fit_at(x: np.ndarray, y: np.ndarray, w: np.ndarray, p) -> tuple:
    """Weighted least squares of y = q0 + c x^p at each order of ``p`` (a number or an array):
    (q0, c, rss), closed form."""
    z = x[None, :] ** np.atleast_1d(np.asarray(p, float))[:, None]
    sw = w.sum()
    zm, ym = (z * w).sum(axis=1) / sw, (y * w).sum() / sw
    dz, dy = z - zm[:, None], y - ym
    szz = (w * dz * dz).sum(axis=1)
    c = (w * dz * dy).sum(axis=1) / np.where(szz > 0, szz, np.inf)
    q0 = ym - c * zm
    r = y - q0[:, None] - c[:, None] * z
    rss = (w * r * r).sum(axis=1)
    if np.ndim(p) == 0:
        return float(q0[0]), float(c[0]), float(rss[0])
    return q0, c, rss


def fit_power(x, y, weights=None) -> dict:
    """The least-squares fit y = q0 + c x^p over the settings x > 0 (at least 3 distinct), p in
    ``ORDER_RANGE``: a grid of orders, then a golden-section refinement around the best one.
    Returns q0, c, p and the residual sum of squares (``rss``). A y that does not change with x
    fits c = 0 at any p: p is then the search's first minimum and means nothing (``flat``)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    w = np.ones_like(x) if weights is None else np.asarray(weights, float)
    if x.shape != y.shape or x.ndim != 1 or np.any(x <= 0) or not np.all(np.isfinite(y)):
        raise ValueError("fit_power: x must be positive settings and y finite values, one per setting")
    if len(np.unique(x)) < 3:
        raise ValueError(f"fit_power: an order needs 3 distinct settings, got {len(np.unique(x))}")
    top = float(x.max())
    x = x / top   # scale-free: the search does not depend on the unit of x
    lo, hi = ORDER_RANGE
    grid = np.geomspace(lo, hi, 121)
    k = int(np.argmin(_fit_at(x, y, w, grid)[2]))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    g = (math.sqrt(5) - 1) / 2
    for _ in range(40):   # golden section on [a, b]
        c1, c2 = b - g * (b - a), a + g * (b - a)
        if _fit_at(x, y, w, c1)[2] <= _fit_at(x, y, w, c2)[2]:
            b = c2
        else:
            a = c1
    p = 0.5 * (a + b)
    q0, c, r = _fit_at(x, y, w, p)
    scale = float(np.max(np.abs(y))) or 1.0
    return dict(q0=q0, c=c / top ** p, p=p, rss=r, flat=bool(abs(c) < 1e-12 * scale))


def observed_order(x, y) -> float:
    """The order p that the three finest settings x1 < x2 < x3 show alone: the root of
    (y3 - y2) / (y2 - y1) = (x3^p - x2^p) / (x2^p - x1^p) in ``ORDER_RANGE`` (Richardson's
    observed order, for unequal ratios). NaN where the two differences differ in sign (an
    oscillating sequence), one of them is zero, or no order in the range fits."""
    order = np.argsort(np.asarray(x, float))[:3]
    x1, x2, x3 = (float(np.asarray(x, float)[i]) for i in order)
    y1, y2, y3 = (float(np.asarray(y, float)[i]) for i in order)
    d21, d32 = y2 - y1, y3 - y2
    if d21 == 0 or d32 == 0 or (d21 > 0) != (d32 > 0):
        return math.nan
    ratio = d32 / d21

    def gap(p):
        return (x3 ** p - x2 ** p) / (x2 ** p - x1 ** p) - ratio

    lo, hi = ORDER_RANGE
    g_lo = gap(lo)
    if g_lo * gap(hi) > 0:
        return math.nan
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        g_mid = gap(mid)
        if g_lo * g_mid <= 0:
            hi = mid
        else:
            lo, g_lo = mid, g_mid
    return 0.5 * (lo + hi)


def _common_seeds(per_seed: dict) -> list:
    sets = [set(v) for v in per_seed.values()]
    return sorted(set.intersection(*sets)) if sets else []


def extrapolate(per_seed: dict, *, boots: int = 2000, rng_seed: int = 0) -> dict:
    """The converged value of a knob's sequence: ``per_seed`` {setting x > 0: {seed: value}}.
    Over the seeds that every setting has, the fit of ``fit_power`` to the means over seeds;
    ``boots`` bootstrap resamples of those seeds (with replacement, the same resample at every
    setting: paired) give the 95 % intervals of q0 and p (percentiles 2.5 and 97.5). Also the
    order of the three finest settings alone (``observed_order``, on the means, and its
    interval over the same resamples) and whether the sequence is in its asymptotic range: that
    order is defined in at least 95 % of the resamples and its interval overlaps the fit's
    interval of p (the finest settings follow the law the whole sequence fits).

    The limit is the reference only where it can be trusted: the sequence is in its asymptotic
    range and the fitted order is inside ``ORDER_RANGE``, not at an end of it (a sequence the
    seed scatter swamps fits any order, and its "limit" lies anywhere). Otherwise the reference
    is the finest setting (``reference`` "finest": q0, its interval and the resamples are that
    setting's means), and the fit's limit stays in ``fit_q0``. Returns a dict (reference, q0,
    q0_ci, fit_q0, fit_q0_ci, p, p_ci, c, seeds, observed_p, observed_p_ci, asymptotic, samples:
    the bootstrap's reference values and p and the resampled seeds, for ``errors_against``)."""
    xs = sorted(per_seed)
    seeds = _common_seeds(per_seed)
    if len(seeds) < 2:
        raise ValueError(f"extrapolate: needs at least 2 seeds that every setting has, got {len(seeds)}")
    y = np.array([[per_seed[x][s] for s in seeds] for x in xs])   # settings x seeds
    x = np.array(xs, float)
    fit = fit_power(x, y.mean(axis=1))
    rng = np.random.default_rng(rng_seed)
    picks = rng.integers(0, len(seeds), (boots, len(seeds)))
    q0s, ps, obs = np.empty(boots), np.empty(boots), np.empty(boots)
    for k, pick in enumerate(picks):
        means = y[:, pick].mean(axis=1)
        f = fit_power(x, means)
        q0s[k], ps[k], obs[k] = f["q0"], f["p"], observed_order(x, means)
    p_ci = tuple(float(v) for v in np.percentile(ps, [2.5, 97.5]))
    defined = obs[np.isfinite(obs)]
    obs_ci = tuple(float(v) for v in np.percentile(defined, [2.5, 97.5])) if len(defined) else (math.nan, math.nan)
    tol = 0.01   # orders equal to the search's precision (an exact power law gives zero-width intervals)
    asymptotic = len(defined) >= 0.95 * boots and obs_ci[0] <= p_ci[1] + tol and p_ci[0] <= obs_ci[1] + tol
    lo, hi = ORDER_RANGE
    trusted = bool(asymptotic) and lo * 1.05 < fit["p"] < hi / 1.05
    fit_ci = tuple(float(v) for v in np.percentile(q0s, [2.5, 97.5]))
    q0, refs = fit["q0"], q0s
    if not trusted:   # the finest setting (xs[0]) is the reference
        refs = y[0][picks].mean(axis=1)
        q0 = float(y[0].mean())
    return dict(reference="limit" if trusted else "finest", q0=q0,
                q0_ci=tuple(float(v) for v in np.percentile(refs, [2.5, 97.5])), fit_q0=fit["q0"], fit_q0_ci=fit_ci,
                p=fit["p"], p_ci=p_ci, c=fit["c"], flat=fit["flat"], seeds=len(seeds), settings=xs,
                observed_p=observed_order(x, y.mean(axis=1)), observed_p_ci=obs_ci, asymptotic=bool(asymptotic),
                samples=dict(q0=refs, p=ps, picks=picks, seeds=seeds))


def limit_of(per_seed, *, boots: int = 2000) -> dict | None:
    """``extrapolate`` of ``per_seed``, or None where it has fewer than 3 settings or the fit
    refuses it (fewer than 2 seeds that every setting has)."""
    if not per_seed or len(per_seed) < 3:
        return None
    try:
        return extrapolate(per_seed, boots=boots)
    except ValueError:
        return None


def seed_limits(per_seed: dict, ref: dict) -> dict:
    """Each seed's own limit at the fit's order: q0_s of y_s(x) = q0_s + c_s x^p (p from
    ``ref``, least squares over the settings), or its finest setting's value where that is the
    reference: {seed: q0_s}."""
    xs = sorted(per_seed)
    if ref["reference"] == "finest":
        return {s: per_seed[xs[0]][s] for s in ref["samples"]["seeds"]}
    x = np.array(xs, float)
    x = x / x.max()
    out = {}
    for s in ref["samples"]["seeds"]:
        out[s] = _fit_at(x, np.array([per_seed[v][s] for v in xs]), np.ones_like(x), ref["p"])[0]
    return out


def errors_against(per_seed: dict, ref: dict) -> dict:
    """Each setting's relative error against the converged value of ``ref`` (``extrapolate``'s
    result for the same ``per_seed``): the mean over seeds of the paired errors y_s(x) / q0_s - 1
    (below), and its 95 % interval: the wider of two, (a) the same bootstrap resamples as
    ``ref`` (each resample's mean at the setting against that resample's q0: the pairing
    carries over) and (b) Student's t over the seeds' paired errors y_s(x) / q0_s - 1
    (``seed_limits``; a percentile bootstrap of a few seeds is too narrow, t is not). Returns
    {x: dict(mean, lo, hi, verdict, per_seed: the paired errors by seed)}, without the finest
    setting where it is the reference."""
    limits = seed_limits(per_seed, ref)
    return {x: error_of(by_seed, ref, limits) for x, by_seed in per_seed.items()
            if not (ref["reference"] == "finest" and x == min(per_seed))}


def error_of(by_seed: dict, ref: dict, limits: dict) -> dict:
    """The relative error of one set of runs {seed: value} against the converged value of
    ``ref`` (``extrapolate``'s, whose seeds ``by_seed`` must all have), paired by seed with
    ``limits`` (``seed_limits``): a setting of the knob, or another way of computing the same
    quantity (e.g. another representation of the particles), as ``errors_against`` says."""
    s = ref["samples"]
    seeds, picks, q0s = s["seeds"], s["picks"], s["q0"]
    missing = [k for k in seeds if k not in by_seed]
    if missing:
        raise ValueError(f"error_of: the runs lack the reference's seeds {missing}")
    y = np.array([by_seed[k] for k in seeds])
    e = y[picks].mean(axis=1) / q0s - 1.0
    lo, hi = (float(v) for v in np.percentile(e, [2.5, 97.5]))
    paired = np.array([by_seed[k] / limits[k] - 1.0 for k in seeds])
    half = _t975(len(seeds) - 1) * float(paired.std(ddof=1)) / math.sqrt(len(seeds))
    lo, hi = min(lo, float(paired.mean()) - half), max(hi, float(paired.mean()) + half)
    return dict(mean=float(paired.mean()), lo=lo, hi=hi, verdict=verdict(lo, hi),
                per_seed={k: float(v) for k, v in zip(seeds, paired)})


def _t975(dof: int) -> float:
    from scipy import stats  # scipy loads in a second; only the study's report needs it
    return float(stats.t.ppf(0.975, dof))


def verdict(lo: float, hi: float, bound: float = BOUND) -> str:
    """"resolved" where the 95 % interval [lo, hi] of an error excludes 0, "bounded" where it
    lies within +-``bound`` (both: "resolved"), "open" otherwise (more seeds needed)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "open"
    if lo > 0 or hi < 0:
        return "resolved"
    if -bound <= lo and hi <= bound:
        return "bounded"
    return "open"


def seeds_to_decide(errors, bound: float = BOUND, most: int = 200) -> int:
    """How many seeds a paired error with these per-seed values needs before its 95 % interval
    (Student's t) is likely to decide it (``verdict`` not "open"): the smallest n whose
    half-width t s / sqrt(n) is below max(|mean|, bound - |mean|), at least the seeds given,
    at most ``most``."""
    e = np.asarray(errors, float)
    n0 = len(e)
    if n0 < 2:
        return max(2, n0 + 1)
    m, sd = abs(float(e.mean())), float(e.std(ddof=1))
    target = max(m, bound - m)
    if sd == 0:
        return n0
    for n in range(max(n0, 2), most + 1):
        if _t975(n - 1) * sd / math.sqrt(n) < target:
            return n
    return most


def pareto_front(points) -> list[int]:
    """The indices of the (cost, error) ``points`` that no other point beats in both: no
    cheaper-or-equal point with a smaller-or-equal error (one of them strictly). Error: a
    magnitude (e.g. the upper end of |error|'s interval)."""
    pts = [(float(c), float(e)) for c, e in points]
    keep = []
    for i, (c, e) in enumerate(pts):
        if not any((c2 <= c and e2 <= e) and (c2 < c or e2 < e) for j, (c2, e2) in enumerate(pts) if j != i):
            keep.append(i)
    return sorted(keep, key=lambda i: pts[i])


def cheapest(rows, target: float, *, cost="cost", lo="lo", hi="hi"):
    """The cheapest of ``rows`` (dicts) whose error's 95 % interval lies within +-``target``,
    or None where none does."""
    fits = [r for r in rows if math.isfinite(r[lo]) and math.isfinite(r[hi]) and -target <= r[lo] and r[hi] <= target]
    return min(fits, key=lambda r: r[cost]) if fits else None
