"""Particle shapes: random convex polygons, their exact mass properties, and clumps of discs.

Owns the "shapes -> clumps" stage of the build (docs/physics.md, paper §2), in plain numpy/scipy:

* ``random_polygon``: the paper's random convex n-gon inscribed in a circle (Eq. 1-3).
* ``polygon_area`` / ``polygon_centroid`` / ``polygon_second_moment``: exact shoelace formulas.
  A clump's mass, centroid and inertia come from these, never from sums over its overlapping
  discs (which would double-count the overlaps).
* ``mesh_polygon``: a mesher for convex polygons with a target element size ``h`` (the paper
  used ANSYS, 3 mm). Each element becomes one disc of the element's area at its centroid.
* ``clump_from_polygon`` / ``disc_clump`` / ``make_particle``: the frozen ``Clump`` records the
  world is built from.
* ``polygon_outline_error``: how well a union of discs reproduces a polygon (area of the
  symmetric difference, Hausdorff distance), exactly rather than on a raster, for the
  accuracy study.

Why this mesher. ANSYS's default free mesh of an area (PLANE182, MSHAPE 0, MSHKEY 0) is
quad-dominant, so "mesh with element size 3 mm" in the paper most likely meant mostly quads
with a few triangles. The method here makes that kind of mesh, with a quality bound enforced
by construction rather than hoped for:

1. Boundary points: the polygon's vertices, each edge of length L cut into ceil(L/h) equal
   segments (spacing in (h/2, h] for L > h). Interior points: a hexagonal lattice of spacing h
   whose rows run parallel to the longest edge, kept at least h/2 from every edge.
2. Ten steps of spring smoothing of the interior points (Persson & Strang's DistMesh forces,
   repulsive bars of rest length 1.2 x the rms bar length; boundary points fixed; interior
   points kept at least 0.25 h inside), which evens out the gap between lattice and boundary.
3. Delaunay triangulation (scipy.spatial.Delaunay). For the connectivity only, the boundary
   points on each edge are pushed outwards onto a parabola of height 1e-6 x the edge length,
   so that points on one edge are never collinear and Qhull cannot make zero-area slivers along
   the edge; the triangles then take the true coordinates, so they tile the polygon exactly.
4. Greedy recombination (element_kind="quad", the default): adjacent triangle pairs whose
   quadrilateral has every angle in [45, 135] deg are merged, best (most rectangular) first.
5. Repair: while some element has an angle below min(30 deg, the polygon's interior angle at
   that point), it is merged with the neighbour across an edge at that corner, provided the
   union stays convex and at most 3 h across. After step 2 the small angles sit opposite
   polygon edges shorter than h; merging the triangle on such an edge with a neighbour removes
   the sliver. Where no such merge exists the element is left as it is: that needs a polygon
   thinner than about h/2 somewhere. In 24,000 random polygons (n = 3..12, d = 10-20 mm, h
   from 1.5 mm to the polygon's diameter) it happened once: a needle triangle (n = 3, a
   5.7 deg corner, 1.2 mm wide at h = 3 mm), whose worst angle was 0.92 x the bound.

Elements never need to be conforming here (they become discs), only to tile the polygon, so the
elements are convex polygons (mostly quads; triangles; a few pentagons or more from step 5).
Quality bound (checked by ``mesh_quality`` and the tests): every element is convex (no angle
above 180 deg), and every element angle is >= min(30 deg, the polygon's interior angle there):
no slivers except what a sharp polygon corner itself forces (or, as said in step 5, a part of
the polygon much thinner than h). The element areas sum to the
polygon area to rounding error (each element's area is its own shoelace area). Measured at
h = 3 mm on 1000 particles each of n = 4, 6, 8 (circumscribed diameter uniform in 10-20 mm):
mean 15.6 / 21.8 / 26.3 discs per clump (the paper: 16.8 / 21.4 / 34.8); 63-75 % quads,
25-36 % triangles, about 1 % pentagons or more; element area 0.09-2.1 h^2 (mean 0.68-0.73 h^2).

Draw order of ``random_polygon`` (fixed, so a seed gives the same polygon on every machine):
delta (one value), then b_1..b_n (n values), then alpha0 (one value), all ``rng.random()``.

Units: SI (m, m^2, m^4). 2D with unit thickness: an "area" is a mass per unit density per 1 m
of thickness, a polar second moment [m^4] is a moment of inertia per unit density per 1 m.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

from . import paper

__all__ = [
    "DEFAULT_ELEMENT_SIZE",
    "MIN_ELEMENT_ANGLE_DEG",
    "QUAD_ANGLE_RANGE_DEG",
    "Mesh",
    "Clump",
    "random_polygon",
    "polygon_area",
    "polygon_centroid",
    "polygon_second_moment",
    "mesh_polygon",
    "mesh_quality",
    "clump_from_polygon",
    "disc_clump",
    "make_particle",
    "polygon_outline_error",
]

DEFAULT_ELEMENT_SIZE = paper.ELEMENT_SIZE
"""Target element size h [m] of the paper (0.003 m)."""

MIN_ELEMENT_ANGLE_DEG = 30.0
"""Smallest element angle [deg] the mesher allows, except where a polygon corner is sharper."""

QUAD_ANGLE_RANGE_DEG = (45.0, 135.0)
"""Angle range [deg] a quad made of two triangles must satisfy to be formed."""

_SMOOTHING_STEPS = 10
_SMOOTHING_DT = 0.2          # DistMesh's pseudo time step (stable for repulsive bars)
_SMOOTHING_SCALE = 1.2       # DistMesh's Fscale: rest length over rms bar length
_LATTICE_MARGIN = 0.5        # initial lattice points at least 0.5 h from every edge
_INTERIOR_MARGIN = 0.25      # smoothed points kept at least 0.25 h from every edge
_BULGE = 1e-6                # relative outward push of edge points, for connectivity only
_ANGLE_TOL_DEG = 1e-7        # rounding allowance on angle comparisons
_MAX_ELEMENT_DIAMETER = 3.0  # repair merges stop at this element diameter / h (2.7 seen)


# --------------------------------------------------------------------------------------------
# validation helpers

def _check_int(name: str, value, minimum: int, allowed: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be {allowed}; got {value!r}")
    return int(value)


def _check_positive(name: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number > 0 [m]; got {value!r}") from None
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0 [m]; got {value!r}")
    return x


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
    n = _check_int("n", n, 3, "an integer >= 3 (number of polygon vertices)")
    radius = _check_positive("radius", radius)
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

@dataclass(frozen=True, eq=False)
class Mesh:
    """A tiling of a convex polygon by convex elements.

    element_area: element areas [m^2], shape (k,); they sum to the polygon's area.
    element_centroid: element centroids [m], shape (k, 2), in the polygon's frame.
    element_vertices: k arrays of element vertices [m], each shape (m_i, 2), counter-clockwise
        (m_i = 3 for a triangle, 4 for a quad, ...; a vertex with a 180 deg angle can occur where
        a neighbouring element has a corner).
    element_size: the target element size h [m] the mesh was made with.
    """

    element_area: np.ndarray
    element_centroid: np.ndarray
    element_vertices: list
    element_size: float

    @property
    def element_count(self) -> int:
        """Number of elements."""
        return int(self.element_area.shape[0])


def _check_element_size(h, P: np.ndarray) -> float:
    diameter = _diameter(P)
    try:
        x = float(h)
    except (TypeError, ValueError):
        x = float("nan")
    if not (math.isfinite(x) and 0.0 < x <= diameter):
        raise ValueError(f"h (element size) must be a finite number in (0, {diameter!r}] m "
                         f"(at most the polygon's diameter); got {h!r}")
    return x


def _boundary_points(P: np.ndarray, h: float):
    """Boundary points (true and pushed out for connectivity), corner index of each vertex."""
    E = np.roll(P, -1, axis=0) - P
    L = np.hypot(E[:, 0], E[:, 1])
    inward = np.column_stack([-E[:, 1], E[:, 0]]) / L[:, None]
    # the 1e-9 slack keeps an edge of length exactly h (to rounding) in one piece
    segments = np.maximum(1, np.ceil(L / h - 1e-9)).astype(int)
    true_pts, push_pts, corner = [], [], []
    for k in range(P.shape[0]):
        t = np.arange(segments[k]) / segments[k]
        pts = P[k] + t[:, None] * E[k]
        corner.append(sum(len(p) for p in true_pts))
        true_pts.append(pts)
        push_pts.append(pts - (_BULGE * L[k] * 4.0 * t * (1.0 - t))[:, None] * inward[k])
    return np.vstack(true_pts), np.vstack(push_pts), np.array(corner), int(segments.sum())


def _edge_distance(P: np.ndarray, inward: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Signed distance of points to each edge line (positive inside), shape (len(X), k)."""
    return X @ inward.T - np.sum(P * inward, axis=1)


def _lattice(P: np.ndarray, inward: np.ndarray, h: float) -> np.ndarray:
    E = np.roll(P, -1, axis=0) - P
    L = np.hypot(E[:, 0], E[:, 1])
    k = int(np.argmax(L))
    ex, ey = E[k] / L[k], inward[k]
    rel = P - P[k]
    u, v = rel @ ex, rel @ ey
    row = h * math.sqrt(3.0) / 2.0
    rows = np.arange(1, int(v.max() / row) + 1)
    if rows.size == 0:
        return np.zeros((0, 2))
    cols = np.arange(math.floor(u.min() / h) - 1, math.ceil(u.max() / h) + 2)
    uu = (cols[None, :] + 0.5 * (rows[:, None] % 2)) * h
    vv = np.broadcast_to(rows[:, None] * row, uu.shape)
    X = P[k] + uu.reshape(-1, 1) * ex + vv.reshape(-1, 1) * ey
    keep = np.min(_edge_distance(P, inward, X), axis=1) >= _LATTICE_MARGIN * h
    return X[keep]


def _bars(T: np.ndarray) -> np.ndarray:
    bars = np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    return np.unique(np.sort(bars, axis=1), axis=0)


def _smooth(X: np.ndarray, fixed: int, P: np.ndarray, inward: np.ndarray, h: float) -> np.ndarray:
    """DistMesh spring smoothing of the points after the first ``fixed`` ones."""
    X = X.copy()
    count = X.shape[0]
    bars = _bars(Delaunay(X).simplices)
    X_tri = X.copy()
    for _ in range(_SMOOTHING_STEPS):
        moved = X - X_tri
        if np.max(np.sum(moved * moved, axis=1)) > (0.1 * h) ** 2:   # stale connectivity: redo it
            bars = _bars(Delaunay(X).simplices)
            X_tri = X.copy()
        vec = X[bars[:, 0]] - X[bars[:, 1]]
        length = np.hypot(vec[:, 0], vec[:, 1])
        rest = _SMOOTHING_SCALE * math.sqrt(float(np.mean(length * length)))
        f = (np.maximum(rest - length, 0.0) / length)[:, None] * vec
        force = np.zeros_like(X)
        for j in range(2):
            force[:, j] = (np.bincount(bars[:, 0], f[:, j], count)
                           - np.bincount(bars[:, 1], f[:, j], count))
        trial = X[fixed:] + _SMOOTHING_DT * force[fixed:]
        d = _edge_distance(P, inward, trial) - _INTERIOR_MARGIN * h
        if d.min() < 0.0:
            # project back onto the inner offset polygon (sweeps over the edge half-planes);
            # a point still short of it after three sweeps keeps its last position
            for _sweep in range(3):
                trial = trial - np.minimum(d, 0.0) @ inward
                d = _edge_distance(P, inward, trial) - _INTERIOR_MARGIN * h
            ok = d.min(axis=1) >= -0.1 * _INTERIOR_MARGIN * h
            trial = np.where(ok[:, None], trial, X[fixed:])
        X[fixed:] = trial
    return X


def _triangle_angles_deg(X: np.ndarray, T: np.ndarray) -> np.ndarray:
    out = np.empty(T.shape)
    for j in range(3):
        p, q, r = X[T[:, j]], X[T[:, (j + 1) % 3]], X[T[:, (j + 2) % 3]]
        u, v = q - p, r - p
        out[:, j] = np.degrees(np.arctan2(np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]),
                                          np.sum(u * v, axis=1)))
    return out


class _Elements:
    """Elements as sets of triangles; merges keep each element a convex simple polygon."""

    def __init__(self, T: np.ndarray, angle: np.ndarray, available: np.ndarray):
        self.T = T
        self.T_list = T.tolist()
        self.angle = angle            # (t, 3) triangle angles [deg]
        self.angle_list = angle.tolist()
        self._outline_cache = {}
        self.available = available    # angle around each point inside the polygon [deg]
        self.owner = np.arange(len(T))
        self.members = {i: [i] for i in range(len(T))}
        self.edge_triangle = {}
        for t, (a, b, c) in enumerate(T.tolist()):
            for e in ((a, b), (b, c), (c, a)):
                self.edge_triangle[e] = t

    def outline(self, tris):
        """(vertices in CCW order, angle at each) of a union of triangles, or None if the union
        is not a simple polygon."""
        directed = set()
        angle = {}
        for t in tris:
            a, b, c = self.T_list[t]
            directed.update(((a, b), (b, c), (c, a)))
            for v, x in zip((a, b, c), self.angle_list[t]):
                angle[v] = angle.get(v, 0.0) + x
        nxt = {}
        for a, b in directed:
            if (b, a) not in directed:
                if a in nxt:
                    return None          # two boundary edges leave a: pinched union
                nxt[a] = b
        start = min(nxt)
        loop = [start]
        while True:
            v = nxt[loop[-1]]
            if v == start:
                break
            loop.append(v)
            if len(loop) > len(nxt):
                return None
        if len(loop) != len(nxt):
            return None                  # more than one boundary loop: a hole
        return loop, [angle[v] for v in loop]

    def element_outline(self, e: int):
        """Cached outline of element e (never None: elements are kept simple)."""
        if e not in self._outline_cache:
            self._outline_cache[e] = self.outline(self.members[e])
        return self._outline_cache[e]

    def neighbours_at(self, e: int, v: int):
        """Elements across the outline edges of element e that end at point v."""
        loop, _ = self.element_outline(e)
        i = loop.index(v)
        out = []
        for a, b in ((loop[i - 1], v), (v, loop[(i + 1) % len(loop)])):
            t = self.edge_triangle.get((b, a))
            if t is not None and self.owner[t] != e and self.owner[t] not in out:
                out.append(int(self.owner[t]))
        return out

    def merge(self, e: int, f: int) -> None:
        self.members[e] = sorted(self.members[e] + self.members[f])
        for t in self.members[f]:
            self.owner[t] = e
        del self.members[f]
        self._outline_cache.pop(e, None)
        self._outline_cache.pop(f, None)

    def limit(self, v: int) -> float:
        return min(MIN_ELEMENT_ANGLE_DEG, self.available[v])


def _recombine(el: _Elements) -> None:
    """Greedy pairing of triangles into quads with every angle in QUAD_ANGLE_RANGE_DEG."""
    lo, hi = QUAD_ANGLE_RANGE_DEG
    candidates = []
    for (a, b), t in el.edge_triangle.items():
        u = el.edge_triangle.get((b, a))
        if u is None or a > b:
            continue
        Tt, Tu, At, Au = el.T_list[t], el.T_list[u], el.angle_list[t], el.angle_list[u]
        ja, jb, ka, kb = Tt.index(a), Tt.index(b), Tu.index(a), Tu.index(b)
        angles = [At[ja] + Au[ka], At[jb] + Au[kb], At[3 - ja - jb], Au[3 - ka - kb]]
        if min(angles) >= lo and max(angles) <= hi:
            # most rectangular first; ties broken by the triangle ids so the result is fixed
            candidates.append((max(abs(x - 90.0) for x in angles), min(t, u), max(t, u)))
    candidates.sort()
    for _score, t, u in candidates:
        if len(el.members[el.owner[t]]) == 1 and len(el.members[el.owner[u]]) == 1:
            el.merge(t, u)


def _repair(el: _Elements, X: np.ndarray, h: float) -> None:
    """Merge elements with an angle below min(30 deg, available angle) into a neighbour, as long
    as the union stays convex and no wider than _MAX_ELEMENT_DIAMETER x h."""
    stuck = set()
    while True:
        worst = None
        for e in sorted(el.members):
            loop, angles = el.element_outline(e)
            for v, a in zip(loop, angles):
                ratio = a / el.limit(v)
                if ratio < 1.0 - 1e-9 and (e, v) not in stuck:
                    if worst is None or ratio < worst[0]:
                        worst = (ratio, e, v, a)
        if worst is None:
            return
        _ratio, e, v, a = worst
        best = None
        for f in el.neighbours_at(e, v):
            union = el.outline(el.members[e] + el.members[f])
            if union is None:
                continue
            loop, angles = union
            if max(angles) > 180.0 + _ANGLE_TOL_DEG:
                continue                       # the union would not be convex
            if _diameter(X[loop]) > _MAX_ELEMENT_DIAMETER * h:
                continue                       # an element this long is a worse disc
            at_v = dict(zip(loop, angles)).get(v, 360.0)
            if at_v <= a:
                continue
            score = min(x / el.limit(w) for w, x in zip(loop, angles))
            if best is None or score > best[0]:
                best = (score, f)
        if best is None:
            stuck.add((e, v))                  # no admissible merge: leave it
        else:
            el.merge(e, best[1])


def _element_properties(vertices):
    """Shoelace areas [m^2] (k,) and centroids [m] (k, 2) of a list of polygons, in one pass."""
    counts = np.array([len(Q) for Q in vertices])
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    allv = np.vstack(vertices)
    owner = np.repeat(np.arange(len(vertices)), counts)
    # about each element's own vertex mean, so that small elements far from the origin keep
    # their precision
    origin = np.add.reduceat(allv, start, axis=0) / counts[:, None]
    q = allv - origin[owner]
    nxt = np.arange(len(allv)) + 1
    nxt[start + counts - 1] = start
    x, y, xn, yn = q[:, 0], q[:, 1], q[nxt, 0], q[nxt, 1]
    cross = x * yn - xn * y
    area = 0.5 * np.add.reduceat(cross, start)
    cx = np.add.reduceat((x + xn) * cross, start) / (6.0 * area)
    cy = np.add.reduceat((y + yn) * cross, start) / (6.0 * area)
    return area, origin + np.column_stack([cx, cy])


def mesh_polygon(P, h: float = DEFAULT_ELEMENT_SIZE, *, element_kind: str = "quad") -> Mesh:
    """Mesh a convex polygon into convex elements of target size ``h``.

    P: counter-clockwise convex polygon vertices [m], shape (n, 2).
    h: target element size [m], 0 < h <= the polygon's diameter (largest vertex distance).
    element_kind: "quad" (quad-dominant, as ANSYS's default free mesh; the package default) or
        "tri" (triangles, merged only where a triangle would be a sliver).
    A polygon with every edge <= h and no room for an interior point (h/2 from every edge) is
    returned as one element, the polygon itself. See the module docstring for the method and
    the quality bound.
    """
    P = _as_polygon(P)
    _check_convex(P)
    h = _check_element_size(h, P)
    if element_kind not in ("quad", "tri"):
        raise ValueError(f"element_kind must be 'quad' or 'tri'; got {element_kind!r}")
    # a vertex on a straight edge (180 deg) changes nothing but would sit inside the hull of
    # its pushed-out neighbours and give Qhull a zero-area sliver: mesh without it
    P = P[_interior_angles_deg(P) < 180.0 - 1e-6]
    E = np.roll(P, -1, axis=0) - P
    inward = np.column_stack([-E[:, 1], E[:, 0]]) / np.hypot(E[:, 0], E[:, 1])[:, None]
    B, B_pushed, corner, boundary_count = _boundary_points(P, h)
    interior = _lattice(P, inward, h)
    if boundary_count == P.shape[0] and interior.shape[0] == 0:
        area, centroid = _element_properties([P])
        return Mesh(area, centroid, [P.copy()], h)
    X = np.vstack([B_pushed, interior])
    if interior.shape[0]:
        X = _smooth(X, boundary_count, P, inward, h)
    T = Delaunay(X).simplices.astype(np.int64)
    X[:boundary_count] = B          # true coordinates: points exactly on the edges
    # Qhull's orientation is not fixed: make every triangle counter-clockwise
    d1, d2 = X[T[:, 1]] - X[T[:, 0]], X[T[:, 2]] - X[T[:, 0]]
    signed = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    T[signed < 0] = T[signed < 0][:, ::-1]
    if np.any(np.abs(signed) <= 1e-9 * h * h):
        raise RuntimeError("mesh_polygon made a degenerate triangle; please report the polygon")
    available = np.full(X.shape[0], 360.0)
    available[:boundary_count] = 180.0
    available[corner] = _interior_angles_deg(P)
    el = _Elements(T, _triangle_angles_deg(X, T), available)
    if element_kind == "quad":
        _recombine(el)
    _repair(el, X, h)
    vertices = [X[el.element_outline(e)[0]] for e in sorted(el.members)]
    area, centroid = _element_properties(vertices)
    return Mesh(area, centroid, vertices, h)


def mesh_quality(mesh: Mesh, polygon) -> dict:
    """Quality statistics of a mesh of ``polygon`` (the bound of the module docstring).

    Returns a dict: element_count; min_angle_deg and max_angle_deg over all element corners;
    min_angle_margin = min over element corners of angle / min(30 deg, polygon's angle there)
    (>= 1 when the bound holds); min/mean/max_area_ratio = element area / h^2;
    min_disc_fit = min over elements of (distance from centroid to the nearest element edge
    line) / (radius of the disc of equal area) (1 for a circle, 0.886 for a square: how far an
    element's disc reaches beyond its element); vertex_count_histogram {m: elements with m
    vertices}.
    """
    P = _as_polygon(polygon)
    scale = _diameter(P)
    corner_angle = _interior_angles_deg(P)
    E = np.roll(P, -1, axis=0) - P
    inward = np.column_stack([-E[:, 1], E[:, 0]]) / np.hypot(E[:, 0], E[:, 1])[:, None]
    min_angle, max_angle, margin, fit = 360.0, 0.0, np.inf, np.inf
    histogram: dict = {}
    for Q, c, a in zip(mesh.element_vertices, mesh.element_centroid, mesh.element_area):
        ang = _interior_angles_deg(Q)
        # the angle available at each element corner: polygon corner, edge point (180), inside (360)
        near_corner = np.hypot(*(Q[:, None, :] - P[None, :, :]).transpose(2, 0, 1))
        on_corner = np.min(near_corner, axis=1) <= 1e-9 * scale
        available = np.where(np.min(np.abs(_edge_distance(P, inward, Q)), axis=1) <= 1e-9 * scale,
                             180.0, 360.0)
        available = np.where(on_corner, corner_angle[np.argmin(near_corner, axis=1)], available)
        min_angle = min(min_angle, float(ang.min()))
        max_angle = max(max_angle, float(ang.max()))
        margin = min(margin, float(np.min(ang / np.minimum(MIN_ELEMENT_ANGLE_DEG, available))))
        Eq = np.roll(Q, -1, axis=0) - Q
        Lq = np.hypot(Eq[:, 0], Eq[:, 1])
        keep = Lq > 0
        dist = np.abs((c - Q)[keep, 0] * Eq[keep, 1] - (c - Q)[keep, 1] * Eq[keep, 0]) / Lq[keep]
        fit = min(fit, float(dist.min() / math.sqrt(a / math.pi)))
        histogram[len(Q)] = histogram.get(len(Q), 0) + 1
    ratio = mesh.element_area / mesh.element_size ** 2
    return {
        "element_count": mesh.element_count,
        "min_angle_deg": min_angle,
        "max_angle_deg": max_angle,
        "min_angle_margin": margin,
        "min_area_ratio": float(ratio.min()),
        "mean_area_ratio": float(ratio.mean()),
        "max_area_ratio": float(ratio.max()),
        "min_disc_fit": fit,
        "vertex_count_histogram": dict(sorted(histogram.items())),
    }


# --------------------------------------------------------------------------------------------
# clumps

@dataclass(frozen=True, eq=False)
class Clump:
    """A rigid particle made of overlapping discs (a single disc is a clump of one).

    disc_offset: disc centres relative to the clump's centroid [m], shape (k, 2).
    disc_radius: disc radii [m], shape (k,); disc area = its mesh element's area.
    area: the particle's area [m^2] (the polygon's, or pi r^2): mass per unit density per 1 m.
    centroid: the polygon's centroid in the frame the polygon was given in [m], shape (2,).
    inertia: polar second moment of area about the centroid [m^4]: moment of inertia per unit
        density per 1 m (the polygon's exactly, not a sum over the overlapping discs).
    polygon: polygon vertices relative to the centroid [m], shape (n, 2), CCW; None for a disc.
    edges: number of polygon edges n; 0 for a disc.
    circle_radius: radius of the circumscribed circle the polygon was drawn in [m] (alpha uses
        it); None when not known.
    """

    disc_offset: np.ndarray
    disc_radius: np.ndarray
    area: float
    centroid: np.ndarray
    inertia: float
    polygon: np.ndarray | None
    edges: int
    circle_radius: float | None = None

    @property
    def disc_count(self) -> int:
        """Number of discs."""
        return int(self.disc_radius.shape[0])

    @property
    def extent(self) -> float:
        """Largest distance from the centroid to a point of any disc [m]."""
        return float(np.max(np.hypot(self.disc_offset[:, 0], self.disc_offset[:, 1])
                            + self.disc_radius))


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def clump_from_polygon(polygon, h: float = DEFAULT_ELEMENT_SIZE, *, element_kind: str = "quad",
                       circle_radius: float | None = None) -> Clump:
    """Clump of discs for a convex polygon: one disc per mesh element (paper §2).

    polygon: CCW convex vertices [m], shape (n, 2). h: target element size [m] (see
    ``mesh_polygon``). Each disc has its element's area (r = sqrt(A_e / pi)) and sits at its
    element's centroid. Area, centroid and inertia are the polygon's, computed exactly.
    """
    P = _as_polygon(polygon)
    mesh = mesh_polygon(P, h, element_kind=element_kind)
    centroid = polygon_centroid(P)
    if circle_radius is not None:
        circle_radius = _check_positive("circle_radius", circle_radius)
    return Clump(
        disc_offset=_frozen(mesh.element_centroid - centroid),
        disc_radius=_frozen(np.sqrt(mesh.element_area / math.pi)),
        area=polygon_area(P),
        centroid=_frozen(centroid),
        inertia=polygon_second_moment(P),
        polygon=_frozen(P - centroid),
        edges=int(P.shape[0]),
        circle_radius=circle_radius,
    )


def disc_clump(radius: float) -> Clump:
    """A plain disc particle of radius ``radius`` [m]: one disc at offset 0, area pi r^2,
    inertia pi r^4 / 2, edges 0, polygon None."""
    r = _check_positive("radius", radius)
    return Clump(
        disc_offset=_frozen(np.zeros((1, 2))),
        disc_radius=_frozen(np.array([r])),
        area=math.pi * r * r,
        centroid=_frozen(np.zeros(2)),
        inertia=0.5 * math.pi * r ** 4,
        polygon=None,
        edges=0,
        circle_radius=r,
    )


def make_particle(edges: int, radius: float, rng: np.random.Generator,
                  h: float = DEFAULT_ELEMENT_SIZE, *, element_kind: str = "quad") -> Clump:
    """A particle of the paper: a disc (edges = 0) or a random polygon clump (edges >= 3).

    radius: circumscribed radius [m] (the disc's radius for edges = 0). rng: numpy Generator,
    used only for polygons (a disc draws nothing). h: target element size [m].
    """
    if (isinstance(edges, bool) or not isinstance(edges, numbers.Integral)
            or not (edges == 0 or edges >= 3)):
        raise ValueError(f"edges must be 0 (disc) or an integer >= 3; got {edges!r}")
    if edges == 0:
        return disc_clump(radius)
    polygon = random_polygon(int(edges), radius, rng)
    return clump_from_polygon(polygon, h, element_kind=element_kind, circle_radius=radius)


# --------------------------------------------------------------------------------------------
# outline error of a clump

def _merge_intervals(iv):
    """Union of intervals [(a, b)] with a <= b, sorted, as a list of [a, b]."""
    out = []
    for a, b in sorted(iv):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return out


def _uncovered_arcs(centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Arcs of each circle that no other disc covers: the outline of the union of the discs.

    Returns rows (disc index, theta1, theta2) with 0 <= theta1 < theta2 <= 2 pi, shape (m, 3);
    an arc across angle 0 comes as two rows.
    """
    k = radii.shape[0]
    index = np.arange(k)
    two_pi = 2.0 * math.pi
    rows = []
    for i in range(k):
        rel = centers - centers[i]
        d = np.hypot(rel[:, 0], rel[:, 1])
        ri, rj = radii[i], radii
        other = index != i
        # inside another disc; of two identical discs only the later one counts as covered
        if np.any(other & ((d + ri < rj) | ((d + ri <= rj) & (index < i)))):
            continue
        cut = other & (d < ri + rj) & (d + rj > ri) & (d + ri > rj)
        covered = []
        if np.any(cut):
            dj, rjj = d[cut], rj[cut]
            half = np.arccos(np.clip((dj * dj + ri * ri - rjj * rjj) / (2.0 * dj * ri), -1.0, 1.0))
            start = (np.arctan2(rel[cut, 1], rel[cut, 0]) - half) % two_pi
            for a, w in zip(start.tolist(), (2.0 * half).tolist()):
                if a + w <= two_pi:
                    covered.append((a, a + w))
                else:
                    covered += [(a, two_pi), (0.0, a + w - two_pi)]
        x = 0.0
        for a, b in _merge_intervals(covered):
            if a > x:
                rows.append((i, x, a))
            x = max(x, b)
        if x < two_pi:
            rows.append((i, x, two_pi))
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def _arc_points(arcs: np.ndarray, centers, radii, theta) -> np.ndarray:
    i = arcs[:, 0].astype(int)
    return centers[i] + radii[i, None] * np.column_stack([np.cos(theta), np.sin(theta)])


def _arc_area_terms(arcs: np.ndarray, centers, radii) -> np.ndarray:
    """(1/2) integral of (x dy - y dx) along each counter-clockwise arc, shape (m,)."""
    i = arcs[:, 0].astype(int)
    cx, cy, r = centers[i, 0], centers[i, 1], radii[i]
    a, b = arcs[:, 1], arcs[:, 2]
    return 0.5 * (r * r * (b - a) + r * cx * (np.sin(b) - np.sin(a))
                  - r * cy * (np.cos(b) - np.cos(a)))


def _outline_loops(arcs: np.ndarray, centers, radii):
    """Group the union's outline arcs into closed loops: each arc's end is the start of the
    arc whose start point lies nearest (one-to-one, nearest pairs first)."""
    from scipy.spatial import cKDTree

    m = arcs.shape[0]
    start = _arc_points(arcs, centers, radii, arcs[:, 1])
    end = _arc_points(arcs, centers, radii, arcs[:, 2])
    tree = cKDTree(start)
    gap, succ = tree.query(end, k=1)
    if np.unique(succ).size != m:            # ties where 3+ circles meet: match one-to-one
        near_gap, near = tree.query(end, k=min(m, 6))
        near_gap, near = near_gap.reshape(m, -1), near.reshape(m, -1)
        succ = np.full(m, -1)
        taken = np.zeros(m, dtype=bool)
        for flat in np.argsort(near_gap, axis=None, kind="stable"):
            e, j = divmod(int(flat), near.shape[1])
            s = int(near[e, j])
            if succ[e] < 0 and not taken[s]:
                succ[e], taken[s] = s, True
        for e in np.nonzero(succ < 0)[0]:    # left over (never seen): any free start
            s = int(np.nonzero(~taken)[0][np.argmin(np.hypot(*(start[~taken] - end[e]).T))])
            succ[e], taken[s] = s, True
    loops, seen = [], np.zeros(m, dtype=bool)
    for q in range(m):
        if seen[q]:
            continue
        loop = []
        while not seen[q]:
            seen[q] = True
            loop.append(q)
            q = int(succ[q])
        loops.append(loop)
    return loops


def _distance_to_segments(X: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Exact distance from points X (p, 2) to the boundary of polygon P, shape (p,)."""
    AB = np.roll(P, -1, axis=0) - P
    best = np.full(X.shape[0], np.inf)
    for lo in range(0, X.shape[0], 2048):
        x = X[lo:lo + 2048]
        rel = x[:, None, :] - P[None, :, :]
        t = np.clip(np.einsum("pkj,kj->pk", rel, AB) / np.sum(AB * AB, axis=1), 0.0, 1.0)
        off = rel - t[..., None] * AB[None, :, :]
        best[lo:lo + 2048] = np.hypot(off[..., 0], off[..., 1]).min(axis=1)
    return best


def _sup_on_curve(point_of, distance, pieces, spacing):
    """sup of distance(point) over curves; pieces: (lo, hi, length) of a parameter per piece.

    Samples every piece at spacing <= ``spacing`` and refines the best samples by bounded Brent
    maximisation on the bracket around each, so the result is a lower bound on the supremum,
    short of it by at most spacing / 2 (the distance is 1-Lipschitz) and in practice exact.
    """
    from scipy.optimize import minimize_scalar

    ids, params = [], []
    for q, (lo, hi, length) in enumerate(pieces):
        n = max(2, int(math.ceil(length / spacing)) + 1)
        ids.append(np.full(n, q))
        params.append(np.linspace(lo, hi, n))
    ids, params = np.concatenate(ids), np.concatenate(params)
    values = distance(point_of(ids, params))
    best = float(values.max())
    step = {q: (hi - lo) / max(1, int(math.ceil(length / spacing))) for q, (lo, hi, length)
            in enumerate(pieces)}
    for j in np.argsort(-values, kind="stable")[:12]:
        if values[j] < best - spacing:
            break
        q = int(ids[j])
        lo, hi, _ = pieces[q]
        bracket = (max(lo, params[j] - step[q]), min(hi, params[j] + step[q]))
        if bracket[1] <= bracket[0]:
            continue
        res = minimize_scalar(
            lambda s: -float(distance(point_of(np.array([q]), np.array([s])))[0]),
            bounds=bracket, method="bounded",
            options={"xatol": 1e-12 * max(1.0, abs(bracket[1] - bracket[0]))})
        best = max(best, -float(res.fun))
    return best


def _distance_to_union(X: np.ndarray, centers, radii) -> np.ndarray:
    """Distance from points X (p, 2) to the union of the discs (0 inside), shape (p,)."""
    out = np.empty(X.shape[0])
    for lo in range(0, X.shape[0], 2048):
        x = X[lo:lo + 2048]
        gap = np.hypot(x[:, None, 0] - centers[None, :, 0], x[:, None, 1] - centers[None, :, 1])
        out[lo:lo + 2048] = np.maximum(0.0, (gap - radii[None, :]).min(axis=1))
    return out


def _distance_to_convex(X: np.ndarray, P: np.ndarray, inward: np.ndarray) -> np.ndarray:
    """Distance from points X (p, 2) to the convex polygon P (0 inside), shape (p,)."""
    inside = _edge_distance(P, inward, X).min(axis=1) >= 0.0
    return np.where(inside, 0.0, _distance_to_segments(X, P))


def polygon_outline_error(polygon, disc_offset, disc_radius, *,
                          sample_spacing: float | None = None) -> dict:
    """How well a union of discs U reproduces a convex polygon P (both in the same frame).

    polygon: CCW convex vertices [m], shape (n, 2). disc_offset: disc centres [m], shape (k, 2).
    disc_radius: disc radii [m], shape (k,).
    Returns a dict:
      area_error: |P xor U| / |P| (the gaps between discs inside P count as missing area);
      hole_fraction: area of the gaps that the discs enclose (holes of U) / |P|, part of
        area_error; area_error - hole_fraction is the error of the outline alone when the holes
        lie inside P;
      protrusion: sup over U of the distance to P [m] (how far the discs reach out of P);
      uncovered: sup over P of the distance to U [m] (the largest part of P the discs miss);
      hausdorff: max(protrusion, uncovered) [m], the Hausdorff distance between P and U.

    Why the Hausdorff distance of the two regions and not of the two boundary curves: the
    boundary of a union of discs dips into every slit between neighbouring discs that opens to
    the outside, and a slit reaching the inner gaps puts boundary points a whole particle
    radius from P's edges; such slits are far too narrow for a contact to reach. The region
    distance measures what contacts see: discs sticking out, and corners left bare. (For U
    without holes and slits, e.g. one disc and its inscribed 512-gon, the two are equal.)

    Method (no raster). U's boundary is the set of circle arcs no other disc covers; chained end
    to start they form loops, and a loop of negative signed area edges a hole. Areas are exact
    to rounding by Green's theorem: |U| from the arcs, |P & U| from the arcs clipped to P plus
    the parts of P's edges inside U; |P xor U| = |P| + |U| - 2 |P & U|. The suprema use exact
    point-to-disc and point-to-polygon distances: protrusion sampled along every arc, uncovered
    along P's edges, at ``sample_spacing`` [m] (default 1e-3 x the polygon's diameter), each
    refined near its largest samples by bounded Brent maximisation; uncovered also inside P,
    from the 8 best of a grid of 10 x that spacing and of the holes' middles, refined by
    Nelder-Mead.
    Each is a lower bound of the supremum and in practice exact to ~1e-12 relative.
    """
    from scipy.optimize import minimize

    P = _as_polygon(polygon)
    _check_convex(P)
    centers = np.array(disc_offset, dtype=np.float64).reshape(-1, 2)
    radii = np.array(disc_radius, dtype=np.float64).reshape(-1)
    if centers.shape[0] != radii.shape[0] or radii.shape[0] == 0:
        raise ValueError("disc_offset (k, 2) and disc_radius (k,) must describe the same "
                         f"k >= 1 discs; got shapes {centers.shape} and {radii.shape}")
    if not (np.all(np.isfinite(centers)) and np.all(np.isfinite(radii)) and np.all(radii > 0)):
        raise ValueError("disc_offset must be finite and disc_radius finite and > 0")
    diameter = _diameter(P)
    spacing = _check_positive("sample_spacing",
                              1e-3 * diameter if sample_spacing is None else sample_spacing)

    E = np.roll(P, -1, axis=0) - P
    L = np.hypot(E[:, 0], E[:, 1])
    inward = np.column_stack([-E[:, 1], E[:, 0]]) / L[:, None]
    arcs = _uncovered_arcs(centers, radii)
    terms = _arc_area_terms(arcs, centers, radii)
    loops = _outline_loops(arcs, centers, radii)
    loop_area = [float(terms[lp].sum()) for lp in loops]
    hole_area = -sum(a for a in loop_area if a < 0)

    # |P & U|: arcs clipped to P (each edge's half-plane is an angle window on the circle) ...
    area_pu = 0.0
    owner = arcs[:, 0].astype(int)
    for q in range(arcs.shape[0]):
        c, r = centers[owner[q]], radii[owner[q]]
        pieces = [(arcs[q, 1], arcs[q, 2])]
        for k in range(P.shape[0]):
            s = float((c - P[k]) @ inward[k])      # inside half-plane k: s + r cos(t - phi) >= 0
            if s >= r:
                continue
            if s <= -r:
                pieces = []
                break
            phi = math.atan2(inward[k, 1], inward[k, 0])
            half = math.acos(-s / r)
            windows = [(phi - half + w, phi + half + w) for w in (-2 * math.pi, 0.0, 2 * math.pi)]
            pieces = [(max(a, lo), min(b, hi)) for a, b in pieces for lo, hi in windows
                      if min(b, hi) > max(a, lo)]
            if not pieces:
                break
        if pieces:
            sub = np.array([(owner[q], a, b) for a, b in pieces], dtype=np.float64)
            area_pu += float(_arc_area_terms(sub, centers, radii).sum())
    # ... plus the parts of P's edges inside U (union over discs of each chord's interval)
    for k in range(P.shape[0]):
        rel = P[k] - centers
        qa = float(E[k] @ E[k])
        qb = 2.0 * rel @ E[k]
        disc = qb * qb - 4.0 * qa * (np.sum(rel * rel, axis=1) - radii * radii)
        hit = disc > 0
        root = np.sqrt(disc[hit])
        lo = np.maximum(0.0, (-qb[hit] - root) / (2.0 * qa))
        hi = np.minimum(1.0, (-qb[hit] + root) / (2.0 * qa))
        for a, b in _merge_intervals([(x, y) for x, y in zip(lo.tolist(), hi.tolist()) if y > x]):
            p, q2 = P[k] + a * E[k], P[k] + b * E[k]
            area_pu += 0.5 * float(p[0] * q2[1] - p[1] * q2[0])
    area_p = _shoelace_area(P)
    area_error = (area_p + float(terms.sum()) - 2.0 * area_pu) / area_p

    # protrusion: the farthest point of U from P lies on U's boundary arcs
    arc_pieces = [(float(a), float(b), float(radii[int(j)] * (b - a))) for j, a, b in arcs]
    protrusion = _sup_on_curve(lambda q, t: _arc_points(arcs[q], centers, radii, t),
                               lambda X: _distance_to_convex(X, P, inward), arc_pieces, spacing)

    # uncovered: along P's edges, then inside P (grid and hole middles, refined)
    edge_pieces = [(0.0, 1.0, float(L[k])) for k in range(P.shape[0])]
    uncovered = _sup_on_curve(lambda q, t: P[q] + t[:, None] * E[q],
                              lambda X: _distance_to_union(X, centers, radii), edge_pieces, spacing)
    grid_step = 10.0 * spacing
    lo_xy, hi_xy = P.min(axis=0), P.max(axis=0)
    gx = np.arange(lo_xy[0] + 0.5 * grid_step, hi_xy[0], grid_step)
    gy = np.arange(lo_xy[1] + 0.5 * grid_step, hi_xy[1], grid_step)
    G = np.array(np.meshgrid(gx, gy)).reshape(2, -1).T
    G = G[_edge_distance(P, inward, G).min(axis=1) > 0.0] if G.size else G.reshape(0, 2)
    starts = [G] if G.shape[0] else []
    for lp, a in zip(loops, loop_area):
        if a < 0:
            ends = _arc_points(arcs[lp], centers, radii, arcs[lp, 1])
            starts.append(ends.mean(axis=0, keepdims=True))
    if starts:
        S0 = np.vstack(starts)
        f0 = _distance_to_union(S0, centers, radii)
        for j in np.argsort(-f0, kind="stable")[:8]:
            if f0[j] <= 0.0:
                break
            x0 = S0[j]
            # the search stays within a few grid steps: the nearest discs are enough for it
            near = np.argsort(np.hypot(*(centers - x0).T) - radii, kind="stable")[:32]
            c_near, r_near = centers[near], radii[near]

            def objective(x):
                x = x.reshape(1, 2)
                outside = max(0.0, -float(_edge_distance(P, inward, x).min()))
                # outside P the objective falls off, so the search stays in P
                return -(float(_distance_to_union(x, c_near, r_near)[0]) - 2.0 * outside)

            res = minimize(objective, x0, method="Nelder-Mead",
                           options={"xatol": 1e-12 * diameter, "fatol": 1e-15 * diameter,
                                    "initial_simplex": x0 + np.array([[0, 0], [1, 0], [0, 1]])
                                    * 0.5 * grid_step})
            x = res.x.reshape(1, 2)
            if _edge_distance(P, inward, x).min() >= 0.0:
                uncovered = max(uncovered, float(_distance_to_union(x, centers, radii)[0]))
    return {"area_error": float(area_error), "hole_fraction": float(hole_area / area_p),
            "protrusion": float(protrusion), "uncovered": float(uncovered),
            "hausdorff": float(max(protrusion, uncovered))}
