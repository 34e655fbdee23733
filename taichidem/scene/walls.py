"""Walls: four axis-aligned kinematic walls of a box (PFC wall properties).

Owns: ``WALL_NAMES`` (indices 0..3), ``WALL_INWARD_NORMAL`` / ``INWARD_SIGN`` (the one statement of
which way is "into the box" for each wall), ``Wall``, ``box_walls`` and ``wall_gaps`` (how far
each disc centre is inside each wall).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taichidem import paper
from taichidem.scene.validate import check_range

WALL_NAMES = ("left", "right", "bottom", "top")
"""Wall indices 0..3. Left/right walls move along x, bottom/top along y."""

WALL_INWARD_NORMAL = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
"""Unit normal of each wall pointing into the box."""
INWARD_SIGN = (1.0, -1.0, 1.0, -1.0)
"""World-axis sign of an inward motion of each wall (x for left/right, y for bottom/top)."""


@dataclass(frozen=True)
class Wall:
    """One axis-aligned wall (PFC wall properties): position [m] along its axis, kn, ks [N/m],
    friction [-], velocity [m/s] along its axis (world sign), rolling_friction mu_r [-] (a disc
    contact takes the smaller of the disc's and the wall's; ``Material``)."""
    position: float
    kn: float = 1.0e8
    ks: float = 0.0
    friction: float = 0.0
    velocity: float = 0.0
    rolling_friction: float = 0.0

    def __post_init__(self):
        check_range("wall.position", self.position)
        check_range("wall.kn", self.kn, low=0, low_open=True)
        check_range("wall.ks", self.ks, low=0)
        check_range("wall.friction", self.friction, low=0)
        check_range("wall.velocity", self.velocity)
        check_range("wall.rolling_friction", self.rolling_friction, low=0)


def box_walls(width: float, height: float, *, kn_lateral=paper.WALL_KN_LATERAL,
              kn_platen=paper.WALL_KN_PLATEN, ks=0.0,
              friction=0.0, x0=0.0, y0=0.0) -> tuple[Wall, Wall, Wall, Wall]:
    """The four walls of a width x height box [m] with lower-left corner (x0, y0). Defaults: the
    paper's Table 1 (lateral 3e7 N/m, top/bottom 3e8 N/m, frictionless)."""
    check_range("box width", width, low=0, low_open=True)
    check_range("box height", height, low=0, low_open=True)
    check_range("kn_lateral", kn_lateral, low=0, low_open=True)
    check_range("kn_platen", kn_platen, low=0, low_open=True)
    check_range("ks", ks, low=0)
    check_range("friction", friction, low=0)
    check_range("x0", x0)
    check_range("y0", y0)
    return (Wall(x0, kn_lateral, ks, friction), Wall(x0 + width, kn_lateral, ks, friction),
            Wall(y0, kn_platen, ks, friction), Wall(y0 + height, kn_platen, ks, friction))


def wall_gaps(xy, walls) -> np.ndarray:
    """Signed distance [m] of each disc centre ``xy`` (N, 2) inside each box wall at
    ``walls`` (x left, x right, y bottom, y top): (N, 4), > 0 inside the box."""
    return np.stack([xy[:, 0] - walls[0], walls[1] - xy[:, 0], xy[:, 1] - walls[2],
                     walls[3] - xy[:, 1]], axis=1)
