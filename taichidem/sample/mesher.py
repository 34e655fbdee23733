"""The mesher: a convex polygon cut into elements of a target size (each becomes one disc).

Owns the "shapes -> clumps" stage of a sample (docs/physics.md, paper §2), in plain numpy/scipy:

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
from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

from taichidem import paper
from taichidem.sample.polygons import _as_polygon, _check_convex, _diameter, _interior_angles_deg
from taichidem.scene import exact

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
    L = exact.length(E)
    inward = np.column_stack([-E[:, 1], E[:, 0]]) / L[:, None]
    # the 1e-9 slack keeps an edge of length exactly h (to rounding) in one piece
    segments = np.maximum(1, np.ceil(L / h - 1e-9)).astype(int)
    true_pts: list[np.ndarray] = []
    push_pts: list[np.ndarray] = []
    corner: list[int] = []
    for k in range(P.shape[0]):
        t = np.arange(segments[k]) / segments[k]
        pts = P[k] + t[:, None] * E[k]
        corner.append(sum(p.shape[0] for p in true_pts))
        true_pts.append(pts)
        push_pts.append(pts - (_BULGE * L[k] * 4.0 * t * (1.0 - t))[:, None] * inward[k])
    return np.vstack(true_pts), np.vstack(push_pts), np.array(corner), int(segments.sum())


def _edge_distance(P: np.ndarray, inward: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Signed distance of points to each edge line (positive inside), shape (len(X), k)."""
    return (X[:, None, 0] * inward[None, :, 0] + X[:, None, 1] * inward[None, :, 1]) - exact.dot2(P, inward)


def _lattice(P: np.ndarray, inward: np.ndarray, h: float) -> np.ndarray:
    E = np.roll(P, -1, axis=0) - P
    L = exact.length(E)
    k = int(np.argmax(L))
    ex, ey = E[k] / L[k], inward[k]
    rel = P - P[k]
    u, v = exact.dot2(rel, ex), exact.dot2(rel, ey)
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
        length = exact.length(vec)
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
                dm = np.minimum(d, 0.0)   # summed over the edges in order (no BLAS)
                trial = trial - np.column_stack([np.sum(dm * inward[None, :, 0], axis=1),
                                                 np.sum(dm * inward[None, :, 1], axis=1)])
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
        out[:, j] = np.degrees(exact.atan2(np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]),
                                           exact.dot2(u, v)))
    return out


class _Elements:
    """Elements as sets of triangles; merges keep each element a convex simple polygon."""

    def __init__(self, T: np.ndarray, angle: np.ndarray, available: np.ndarray):
        self.T = T
        self.T_list = T.tolist()
        self.angle = angle            # (t, 3) triangle angles [deg]
        self.angle_list = angle.tolist()
        self._outline_cache: dict = {}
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
                if ratio < 1.0 - 1e-9 and (e, v) not in stuck and (worst is None or ratio < worst[0]):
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
    inward = np.column_stack([-E[:, 1], E[:, 0]]) / exact.length(E)[:, None]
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
    inward = np.column_stack([-E[:, 1], E[:, 0]]) / exact.length(E)[:, None]
    min_angle, max_angle, margin, fit = 360.0, 0.0, np.inf, np.inf
    histogram: dict = {}
    for Q, c, a in zip(mesh.element_vertices, mesh.element_centroid, mesh.element_area):
        ang = _interior_angles_deg(Q)
        # the angle available at each element corner: polygon corner, edge point (180), inside (360)
        near_corner = exact.length(Q[:, None, :] - P[None, :, :])
        on_corner = np.min(near_corner, axis=1) <= 1e-9 * scale
        available = np.where(np.min(np.abs(_edge_distance(P, inward, Q)), axis=1) <= 1e-9 * scale,
                             180.0, 360.0)
        available = np.where(on_corner, corner_angle[np.argmin(near_corner, axis=1)], available)
        min_angle = min(min_angle, float(ang.min()))
        max_angle = max(max_angle, float(ang.max()))
        margin = min(margin, float(np.min(ang / np.minimum(MIN_ELEMENT_ANGLE_DEG, available))))
        Eq = np.roll(Q, -1, axis=0) - Q
        Lq = exact.length(Eq)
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
