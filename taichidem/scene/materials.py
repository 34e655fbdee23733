"""Disc materials (PFC ball properties).

Owns: ``Material`` (density, kn, ks, friction, restitution, rolling resistance), validated on
construction, and the
exact relation between the restitution e of a damped linear contact and its critical damping
ratio zeta (``damping_ratio``, ``restitution_of``; docs/physics.md, "Restitution").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from taichidem.scene import exact
from taichidem.scene.validate import check_range


def damping_ratio(e: float) -> float:
    """Critical damping ratio zeta of the linear spring-dashpot whose rebound gives restitution
    e in (0, 1]: zeta = -ln e / sqrt(pi^2 + ln^2 e), the exact inverse of
    e = exp(-pi zeta / sqrt(1 - zeta^2))."""
    e = check_range("restitution", e, low=0, high=1, low_open=True)
    ln = exact.log(e)
    return -ln / math.sqrt(math.pi ** 2 + ln * ln)


def restitution_of(zeta: float) -> float:
    """Restitution e of a linear contact with critical damping ratio zeta in [0, 1)."""
    zeta = check_range("damping ratio", zeta, low=0, high=1, high_open=True)
    return math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta))


@dataclass(frozen=True)
class Material:
    """Disc material (PFC ball properties). density [kg/m^3]; kn, ks [N/m]; friction mu [-];
    restitution e in (0, 1] of its normal contacts (None: the scene's ``damping_normal``
    applies). A pair of materials with restitutions takes the smaller; a wall contact the
    disc's.

    Rolling resistance (docs/physics.md, "Rolling resistance"; PFC's rrlinear, Ai et al.'s type
    C): ``rolling_friction`` mu_r [-] caps the rolling moment at mu_r R_eff F_n (0: no rolling
    resistance, the law compiled out); ``rolling_stiffness`` k_r [N m/rad] of the rolling spring
    (None: k_s R_eff^2 of each contact); ``rolling_damping`` eta_r in [0, 1], the rolling
    dashpot's share of its critical value. A pair takes the smaller mu_r and eta_r and the
    softer given k_r; a wall contact the disc's k_r and eta_r and the smaller mu_r of the disc
    and the wall (R_eff = r)."""
    density: float = 2650.0
    kn: float = 1.0e8
    ks: float = 1.0e8
    friction: float = 0.5
    restitution: float | None = None
    rolling_friction: float = 0.0
    rolling_stiffness: float | None = None
    rolling_damping: float = 0.0

    def __post_init__(self):
        check_range("material.density", self.density, low=0, low_open=True)
        check_range("material.kn", self.kn, low=0, low_open=True)
        check_range("material.ks", self.ks, low=0)
        check_range("material.friction", self.friction, low=0)
        if self.restitution is not None:
            check_range("material.restitution", self.restitution, low=0, high=1, low_open=True)
        check_range("material.rolling_friction", self.rolling_friction, low=0)
        if self.rolling_stiffness is not None:
            check_range("material.rolling_stiffness", self.rolling_stiffness, low=0, low_open=True)
        check_range("material.rolling_damping", self.rolling_damping, low=0, high=1)
