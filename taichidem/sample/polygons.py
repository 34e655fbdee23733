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

from taichidem.scene import exact
from taichidem.scene.validate import check_range

MAX_EDGES = 64
"""Most polygon edges a particle of the paper's kind may have (``SampleSpec``, ``make_particle``).
Measured at the paper's h = 3 mm, 60 random polygons per n and size (docs/physics.md,
"Limits"): the mean disc count of a clump stops changing with n from about n = 40-64 (d = 10,
15, 20 mm: 15.1-16.0, 24.2-26.7, 45.1-49.9 discs for every n from 64 to 256, within the
spread of one n), and a random 64-gon lies within 0.03 mm (h / 100) of its circle. More edges
change nothing the mesh resolves; they only cost time (150 ms per clump at n = 200) and memory
(100 000 edges asked 149 GiB). A disc particle is edges = 0."""


# --------------------------------------------------------------------------------------------
# validation helpers

def _as_polygon(P, name: str = "polygon") -> np.ndarray:
    """Validated (k, 2) float64 copy of a simple (no two edges cross) counter-clockwise polygon
    with positive area."""
    arr = np.array(P, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3:
        raise ValueError(f"{name} must be an array of shape (k, 2) with k >= 3 vertices; "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must have finite coordinates")
    if not _convex_ccw(arr):  # a convex CCW polygon is simple: only others need the O(k^2) test
        edge = exact.length(np.roll(arr, -1, axis=0) - arr)
        if np.any(edge <= 1e-12 * _diameter(arr)):
            k = int(np.argmin(edge))
            raise ValueError(f"{name} has repeated vertices ({k} and {(k + 1) % len(arr)}: an "
                             "edge shorter than 1e-12 x its size)")
        crossing = _first_crossing(arr)
        if crossing is not None:
            i, j = crossing
            raise ValueError(f"{name} must be simple: its edges {i} and {j} (vertices {i}-"
                             f"{(i + 1) % len(arr)} and {j}-{(j + 1) % len(arr)}) cross or touch, "
                             "a self-intersecting outline (a bow-tie or a star); give the "
                             "vertices once, in order around the outline")
    area = _shoelace_area(arr)
    scale = float(np.max(np.ptp(arr, axis=0)))
    if not area > 1e-14 * scale * scale:
        raise ValueError(f"{name} must be counter-clockwise with positive area; got area {area!r}"
                         + (" (clockwise: reverse the vertex order)" if area < 0 else ""))
    return arr


def _shoelace_area(P: np.ndarray) -> float:
    q = P - P.mean(axis=0)   # shift first: keeps the cross products well conditioned
    x, y = q[:, 0], q[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _turns(P: np.ndarray):
    """Edge vectors, the cross product of each edge with the next (> 0: a left turn at the
    vertex between them) and the total signed turning angle [rad] (2 pi for a simple CCW
    outline, 4 pi for a pentagram)."""
    E = np.roll(P, -1, axis=0) - P
    En = np.roll(E, -1, axis=0)
    cross = E[:, 0] * En[:, 1] - E[:, 1] * En[:, 0]
    turning = float(np.sum(exact.atan2(cross, exact.dot2(E, En))))
    return E, cross, turning


def _convex_ccw(P: np.ndarray) -> bool:
    """True for a convex counter-clockwise outline that winds once: every turn to the left
    (to rounding) and a total turning of 2 pi."""
    _, cross, turning = _turns(P)
    diameter = _diameter(P)
    return bool(np.all(cross >= -1e-12 * diameter * diameter)
                and abs(turning - 2.0 * math.pi) < 1e-6)


def _first_crossing(P: np.ndarray):
    """The first pair (i, j), i < j, of non-adjacent edges (edge k joins vertex k to k + 1) that
    cross or touch, or None for a simple polygon. O(k^2), in blocks of rows."""
    n = P.shape[0]
    a, b = P, np.roll(P, -1, axis=0)
    scale = float(np.max(np.ptp(P, axis=0))) or 1.0
    tol = 1e-12 * scale * scale

    def orient(p, q, r):
        d = (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])
        return np.where(np.abs(d) <= tol, 0.0, np.sign(d))

    j = np.arange(n)[None, :]
    rows = max(1, 2 ** 16 // n)   # a few MB per block whatever k
    for start in range(0, n, rows):
        i = np.arange(start, min(n, start + rows))[:, None]
        ai, bi, aj, bj = a[i], b[i], a[j], b[j]
        s1, s2 = orient(ai, bi, aj), orient(ai, bi, bj)
        s3, s4 = orient(aj, bj, ai), orient(aj, bj, bi)
        collinear = (s1 == 0) & (s2 == 0)
        lo_i, hi_i = np.minimum(ai, bi), np.maximum(ai, bi)
        lo_j, hi_j = np.minimum(aj, bj), np.maximum(aj, bj)
        boxes = np.all((lo_i <= hi_j + 1e-12 * scale) & (lo_j <= hi_i + 1e-12 * scale), axis=-1)
        hit = (s1 * s2 <= 0) & (s3 * s4 <= 0) & (~collinear | boxes)
        hit &= (j > i + 1) & ~((i == 0) & (j == n - 1))   # adjacent edges share a vertex
        if hit.any():
            r, c = np.argwhere(hit)[0]
            return int(start + r), int(c)
    return None


def _interior_angles_deg(P: np.ndarray) -> np.ndarray:
    """Interior angle at each vertex of a CCW polygon [deg], shape (k,)."""
    a = np.roll(P, 1, axis=0) - P
    b = np.roll(P, -1, axis=0) - P
    cross = b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0]
    ang = np.degrees(exact.atan2(cross, exact.dot2(a, b)))
    return np.where(ang < 0.0, ang + 360.0, ang)


def _check_convex(P: np.ndarray, name: str = "polygon") -> None:
    """ValueError unless ``P`` is convex, counter-clockwise and winds once (no repeated
    vertices, every turn to the left, total turning 2 pi: a star whose every turn is to the
    left still fails)."""
    E, cross, turning = _turns(P)
    L = exact.length(E)
    diameter = _diameter(P)
    if np.any(1e-12 * diameter >= L):
        raise ValueError(f"{name} has repeated vertices (an edge shorter than 1e-12 x its size)")
    if np.any(cross < -1e-12 * diameter * diameter):
        k = int((np.argmin(cross) + 1) % len(P))
        raise ValueError(f"{name} must be convex with vertices in counter-clockwise order: the "
                         f"turn at vertex {k} is clockwise (a reflex angle or clockwise order)")
    if abs(turning - 2.0 * math.pi) > 1e-6:
        raise ValueError(f"{name} must be simple and convex: its outline turns "
                         f"{turning / (2 * math.pi):.3g} times around (a star polygon crosses "
                         "itself); give the vertices once, in order around the outline")


def _diameter(P: np.ndarray) -> float:
    """Largest distance between two vertices [m] (in blocks of rows: memory O(k), not O(k^2))."""
    best = 0.0
    rows = max(1, 2 ** 17 // P.shape[0])   # a few MB per block whatever k
    for start in range(0, P.shape[0], rows):
        d = P[start:start + rows, None, :] - P[None, :, :]
        best = max(best, float(np.max(np.sum(d * d, axis=-1))))
    return float(np.sqrt(best))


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
    sin, cos = exact.sincos(angle)
    return np.column_stack([radius * cos, radius * sin])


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
