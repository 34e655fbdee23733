"""Particle size distributions of a sample: uniform by number, lognormal, or a sieve curve.

Owns: ``SizeDistribution`` (the circumscribed diameters of a sample's particles within the
spec's [diameter_min, diameter_max], with ``draw`` (one diameter from the sample's random
stream), ``mean`` and ``mean_square`` (E[d] and E[d^2] by number: the inertial number's
mean diameter, the particle count before anything is drawn)
and ``check`` (one ValueError naming the setting and what is allowed)) and ``UNIFORM`` (the
paper's, the default).

- "uniform" (the default, the paper's): d ~ U(d_min, d_max) by number; one ``rng.uniform`` per
  particle, so a default spec draws the bytes it drew before sizes could be chosen.
- "lognormal": ln d ~ N(ln median, sigma^2), truncated to [d_min, d_max] (drawn again until
  inside; the range must hold at least 1e-3 of the distribution).
- "sieve": a grading curve, ((size [m], fraction passing), ...) by mass, which in 2D is by area:
  sizes ascending from d_min (fraction 0) to d_max (fraction 1), the curve straight in log size
  between sieves (a grading chart's semi-log axes). A diameter is drawn from the by-area curve
  and kept with probability (d_min / d)^2: by number, a size is as frequent as its area share
  over its area, so the sample's area passing each sieve is the curve's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from taichidem.scene import check_range

KINDS = ("uniform", "lognormal", "sieve")

#: the least probability a truncated lognormal must keep inside [d_min, d_max]
MIN_LOGNORMAL_MASS = 1e-3


def _phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


@dataclass(frozen=True)
class SizeDistribution:
    """Particle diameters by number within the spec's [diameter_min, diameter_max] (module
    docstring). kind: "uniform", "lognormal" (median [m], sigma of ln d) or "sieve" (sieve:
    ((size [m], fraction passing by area), ...))."""
    kind: str = "uniform"
    median: float | None = None
    sigma: float | None = None
    sieve: tuple[tuple[float, float], ...] = ()

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"sizes.kind={self.kind!r} must be one of {', '.join(KINDS)}")
        if self.kind == "lognormal":
            check_range("sizes.median", self.median, low=0, low_open=True)
            check_range("sizes.sigma", self.sigma, low=0, low_open=True)
        elif self.median is not None or self.sigma is not None:
            raise ValueError(f"sizes.median and sizes.sigma belong to kind='lognormal', not {self.kind!r}")
        if self.kind == "sieve":
            try:
                table = tuple((float(s), float(f)) for s, f in self.sieve)
            except (TypeError, ValueError):
                raise ValueError("sizes.sieve must be ((size [m], fraction passing), ...) pairs of "
                                 "numbers") from None
            object.__setattr__(self, "sieve", table)
            if len(table) < 2:
                raise ValueError("sizes.sieve needs at least two sieves (d_min passing 0, d_max passing 1)")
            sizes, passing = np.array(table).T
            if not (np.all(np.isfinite(sizes)) and np.all(sizes > 0) and np.all(np.diff(sizes) > 0)):
                raise ValueError(f"sizes.sieve sizes {sizes.tolist()} must be positive and ascending [m]")
            if not (np.all(np.diff(passing) >= 0) and passing[0] == 0.0 and passing[-1] == 1.0):
                raise ValueError(f"sizes.sieve fractions passing {passing.tolist()} must rise from 0 at "
                                 "the smallest sieve to 1 at the largest")
        elif self.sieve:
            raise ValueError(f"sizes.sieve belongs to kind='sieve', not {self.kind!r}")

    @classmethod
    def lognormal(cls, median: float, sigma: float) -> SizeDistribution:
        return cls(kind="lognormal", median=median, sigma=sigma)

    @classmethod
    def from_sieve(cls, table) -> SizeDistribution:
        return cls(kind="sieve", sieve=tuple(tuple(row) for row in table))

    @classmethod
    def from_dict(cls, d: dict) -> SizeDistribution:
        """The distribution of ``dataclasses.asdict`` output (a checkpoint's JSON)."""
        return cls(kind=d.get("kind", "uniform"), median=d.get("median"), sigma=d.get("sigma"),
                   sieve=tuple(tuple(row) for row in d.get("sieve", ())))

    def _log_params(self) -> tuple[float, float]:
        """(ln median, sigma) of a lognormal."""
        assert self.median is not None and self.sigma is not None
        return math.log(self.median), float(self.sigma)

    def check(self, d_min: float, d_max: float) -> None:
        """ValueError unless the distribution fits [d_min, d_max] (the spec's diameters)."""
        if self.kind == "lognormal":
            mu, s = self._log_params()
            inside = _phi((math.log(d_max) - mu) / s) - _phi((math.log(d_min) - mu) / s)
            if inside < MIN_LOGNORMAL_MASS:
                raise ValueError(f"sizes: a lognormal of median {math.exp(mu):g} m and sigma {s:g} has "
                                 f"{inside:.2g} of its particles in [diameter_min, diameter_max] = "
                                 f"[{d_min:g}, {d_max:g}] m; allowed: at least {MIN_LOGNORMAL_MASS:g}")
        elif self.kind == "sieve":
            lo, hi = self.sieve[0][0], self.sieve[-1][0]
            if not (math.isclose(lo, d_min, rel_tol=1e-12) and math.isclose(hi, d_max, rel_tol=1e-12)):
                raise ValueError(f"sizes.sieve runs from {lo:g} to {hi:g} m; it must run from "
                                 f"diameter_min={d_min:g} to diameter_max={d_max:g} m")

    def draw(self, rng: np.random.Generator, d_min: float, d_max: float) -> float:
        """One diameter [m] by number."""
        if self.kind == "uniform":
            return float(rng.uniform(d_min, d_max))
        if self.kind == "lognormal":
            mu, sigma = self._log_params()
            while True:
                d = float(rng.lognormal(mu, sigma))
                if d_min <= d <= d_max:
                    return d
        sizes, passing = (np.array(c) for c in zip(*self.sieve))
        logs = np.log(sizes)
        while True:
            u = float(rng.uniform(0.0, 1.0))
            k = int(np.clip(np.searchsorted(passing, u, side="right") - 1, 0, len(sizes) - 2))
            while passing[k + 1] == passing[k]:   # a flat stretch holds no mass: the next rise
                k += 1
            x = logs[k] + (u - passing[k]) / (passing[k + 1] - passing[k]) * (logs[k + 1] - logs[k])
            d = float(min(max(math.exp(x), d_min), d_max))
            if rng.uniform(0.0, 1.0) < (d_min / d) ** 2:
                return d

    def mean(self, d_min: float, d_max: float) -> float:
        """E[d] [m] by number (the mean diameter of the inertial number)."""
        if self.kind == "uniform":
            return 0.5 * (d_min + d_max)
        if self.kind == "lognormal":
            mu, s = self._log_params()
            a, b = math.log(d_min), math.log(d_max)
            inside = _phi((b - mu) / s) - _phi((a - mu) / s)
            shifted = _phi((b - mu - s * s) / s) - _phi((a - mu - s * s) / s)
            return math.exp(mu + 0.5 * s * s) * shifted / inside
        # E_n[d] = E_area[d^-1] / E_area[d^-2], each stretch as in mean_square
        inv1 = inv2 = 0.0
        for (d0, f0), (d1, f1) in zip(self.sieve, self.sieve[1:]):
            if f1 > f0:
                slope = (f1 - f0) / math.log(d1 / d0)
                inv1 += slope * (1.0 / d0 - 1.0 / d1)
                inv2 += slope * (d0 ** -2 - d1 ** -2) / 2.0
        return inv1 / inv2

    def mean_square(self, d_min: float, d_max: float) -> float:
        """E[d^2] [m^2] by number."""
        if self.kind == "uniform":
            return (d_min * d_min + d_min * d_max + d_max * d_max) / 3.0
        if self.kind == "lognormal":
            mu, s = self._log_params()
            a, b = math.log(d_min), math.log(d_max)
            inside = _phi((b - mu) / s) - _phi((a - mu) / s)
            shifted = _phi((b - mu - 2 * s * s) / s) - _phi((a - mu - 2 * s * s) / s)
            return math.exp(2 * mu + 2 * s * s) * shifted / inside
        # by number the density is the by-area density over d^2: E_n[d^2] = 1 / E_area[d^-2];
        # on a stretch straight in log d, int d^-2 dF = (dF / d ln d) (d0^-2 - d1^-2) / 2
        inv = 0.0
        for (d0, f0), (d1, f1) in zip(self.sieve, self.sieve[1:]):
            if f1 > f0:
                inv += (f1 - f0) / math.log(d1 / d0) * (d0 ** -2 - d1 ** -2) / 2.0
        return 1.0 / inv


UNIFORM = SizeDistribution()
"""The paper's distribution: diameters uniform by number over the spec's range."""
