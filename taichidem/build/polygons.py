"""Convex polygons: the paper's random n-gon (Eq. 1-3) and exact shoelace mass properties.

Owns: ``random_polygon`` (a random convex n-gon inscribed in a circle, paper Eq. 1-3),
``polygon_area`` / ``polygon_centroid`` / ``polygon_second_moment`` (exact formulas: a clump's
mass, centroid and inertia come from these, never from sums over its overlapping discs), and the
polygon validation helpers the mesher and clumps share.

Draw order of ``random_polygon`` (fixed, so a seed gives the same polygon on every machine):
delta (one value), then b_1..b_n (n values), then alpha0 (one value), all ``rng.random()``.
Units: SI (m, m^2, m^4); 2D with unit thickness.
"""
from __future__ import annotations

import math

import numpy as np

from taichidem.scene.validate import check_range




# --------------------------------------------------------------------------------------------
# validation helpers

def _as_polygon(P, name: str = "polygon") -> np.ndarray:
    """Validated (k, 2) float64 copy of a CCW polygon with positive area."""
    arr = np.array(P, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3:
        raise ValueError(f"{name} must be an array of shape (k, 2) with k >= 3 vertices; "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must have finite coordinates")
    area = _shoelace_area(arr)
    scale = float(np.max(np.ptp(arr, axis=0)))
    if not area > 1e-14 * scale * scale:
        raise ValueError(f"{name} must be counter-clockwise with positive area; got area {area!r}")
    return arr


def _shoelace_area(P: np.ndarray) -> float:
    q = P - P.mean(axis=0)   # shift first: keeps the cross products well conditioned
    x, y = q[:, 0], q[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _interior_angles_deg(P: np.ndarray) -> np.ndarray:
    """Interior angle at each vertex of a CCW polygon [deg], shape (k,)."""
    a = np.roll(P, 1, axis=0) - P
    b = np.roll(P, -1, axis=0) - P
    cross = b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0]
    ang = np.degrees(np.arctan2(cross, np.sum(a * b, axis=1)))
    return np.where(ang < 0.0, ang + 360.0, ang)


def _check_convex(P: np.ndarray, name: str = "polygon") -> None:
    E = np.roll(P, -1, axis=0) - P
    L = np.hypot(E[:, 0], E[:, 1])
    diameter = _diameter(P)
    if np.any(L <= 1e-12 * diameter):
        raise ValueError(f"{name} has repeated vertices (an edge shorter than 1e-12 x its size)")
    cross = E[:, 0] * np.roll(E[:, 1], -1) - E[:, 1] * np.roll(E[:, 0], -1)
    if np.any(cross < -1e-12 * diameter * diameter):
        raise ValueError(f"{name} must be convex with vertices in counter-clockwise order")


def _diameter(P: np.ndarray) -> float:
    d = P[:, None, :] - P[None, :, :]
    return float(np.sqrt(np.max(np.sum(d * d, axis=-1))))


# --------------------------------------------------------------------------------------------
# random polygons (paper Eq. 1-3)

def random_polygon(n: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    """Random convex n-gon inscribed in a circle of radius ``radius`` centred at the origin.

    Paper Eq. 1-3: theta_k = 2 pi [1 + (2 b_k - 1) delta] / n with b_k ~ U(0,1) per vertex and
    delta ~ U(0,1) once per polygon; theta_k scaled so that they sum to 2 pi (Eq. 2); vertex k at
    angle alpha0 + sum_{i<=k} theta_i with alpha0 = (pi/2) U(0,1) (Eq. 3).
    Draw order from ``rng``: delta, then b_1..b_n, then alpha0 (n + 2 draws of ``rng.random``).

    n: number of vertices, an integer >= 3. radius: circumscribed radius [m], > 0.
    rng: a ``numpy.random.Generator``.
    Returns vertices [m], shape (n, 2), float64, counter-clockwise, convex, every vertex at
    distance ``radius`` from the origin; the polygon is closed implicitly (last -> first).
    """
    n = check_range("n (polygon vertex count)", n, low=3, integer=True)
    radius = check_range("radius", radius, low=0, low_open=True)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator; got {type(rng).__name__}")
    delta = rng.random()
    b = rng.random(n)
    alpha0 = 0.5 * math.pi * rng.random()
    # 1 + (2b - 1) delta > 1 - delta > 0 since rng.random() < 1: every theta_k > 0, so the
    # cumulative angles increase (counter-clockwise) and the points stay distinct.
    theta = 2.0 * math.pi * (1.0 + (2.0 * b - 1.0) * delta) / n
    theta *= 2.0 * math.pi / theta.sum()
    angle = alpha0 + np.cumsum(theta)
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])


# --------------------------------------------------------------------------------------------
# exact polygon properties

def polygon_area(P) -> float:
    """Area of a simple counter-clockwise polygon [m^2] (shoelace).

    P: vertices [m], shape (k, 2), k >= 3. Raises ValueError unless the area is positive.
    """
    return _shoelace_area(_as_polygon(P))


def polygon_centroid(P) -> np.ndarray:
    """Centroid (centre of area) of a simple counter-clockwise polygon [m], shape (2,)."""
    P = _as_polygon(P)
    origin = P.mean(axis=0)
    q = P - origin
    x, y = q[:, 0], q[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    cx = np.sum((x + xn) * cross) / (6.0 * area)
    cy = np.sum((y + yn) * cross) / (6.0 * area)
    return origin + np.array([cx, cy])


def polygon_second_moment(P) -> float:
    """Polar second moment of area about the centroid, integral of |x - c|^2 dA [m^4].

    The mass moment of inertia per unit density per unit thickness. P: counter-clockwise
    vertices [m], shape (k, 2).
    """
    P = _as_polygon(P)
    q = P - polygon_centroid(P)   # about the centroid directly: no parallel-axis cancellation
    x, y = q[:, 0], q[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    return float(np.sum(cross * (x * x + x * xn + xn * xn + y * y + y * yn + yn * yn)) / 12.0)


# --------------------------------------------------------------------------------------------
# mesher
