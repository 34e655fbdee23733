"""Disc materials (PFC ball properties).

Owns: ``Material`` (density, kn, ks, friction), validated on construction.
"""
from __future__ import annotations

from dataclasses import dataclass

from taichidem.scene.validate import check_range

@dataclass(frozen=True)
class Material:
    """Disc material (PFC ball properties). density [kg/m^3]; kn, ks [N/m]; friction mu [-]."""
    density: float = 2650.0
    kn: float = 1.0e8
    ks: float = 1.0e8
    friction: float = 0.5

    def __post_init__(self):
        check_range("material.density", self.density, low=0, low_open=True)
        check_range("material.kn", self.kn, low=0, low_open=True)
        check_range("material.ks", self.ks, low=0)
        check_range("material.friction", self.friction, low=0)
