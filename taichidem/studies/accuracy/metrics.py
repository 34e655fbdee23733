"""The accuracy study's measures that need no Taichi: shape errors, contact sets, curve distances.

Owns: ``polygon_outline_error`` (area of the symmetric difference and Hausdorff distance between
a polygon and the union of its clump's discs, computed exactly on arcs and segments rather than on
a raster), ``clump_shape_error`` (the same for a clump, Hausdorff distance also relative to the
circumscribed radius), ``mesh_area_error`` (how exactly mesh elements tile a polygon),
``brute_force_contacts`` (every touching disc pair, all against all), ``curve_difference``
(largest distance between two eps_v(eps_a) curves) and ``curve_rms`` (their RMS distance).
Plain numpy/scipy on plain arrays.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize, minimize_scalar
from scipy.spatial import cKDTree

from taichidem.sample.mesher import _edge_distance
from taichidem.sample.polygons import _as_polygon, _check_convex, _diameter, _shoelace_area
from taichidem.scene.validate import check_range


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

    m = arcs.shape[0]
    start = _arc_points(arcs, centers, radii, arcs[:, 1])
    end = _arc_points(arcs, centers, radii, arcs[:, 2])
    tree = cKDTree(start)
    _gap, succ = tree.query(end, k=1)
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
            lambda s, q=q: -float(distance(point_of(np.array([q]), np.array([s])))[0]),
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
    spacing = check_range("sample_spacing", 1e-3 * diameter if sample_spacing is None else sample_spacing,
                          low=0, low_open=True)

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

            def objective(x, c_near=c_near, r_near=r_near):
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


def _clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: part of convex polygon ``subject`` inside convex CCW ``clip``."""
    out = subject
    for k in range(clip.shape[0]):
        if out.shape[0] == 0:
            break
        a, b = clip[k], clip[(k + 1) % clip.shape[0]]
        e = b - a
        side = e[0] * (out[:, 1] - a[1]) - e[1] * (out[:, 0] - a[0])  # >= 0 inside
        pts = []
        m = out.shape[0]
        for i in range(m):
            p, q = out[i], out[(i + 1) % m]
            sp, sq = side[i], side[(i + 1) % m]
            if sp >= 0:
                pts.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                pts.append(p + t * (q - p))
        out = np.array(pts).reshape(-1, 2)
    return out


def _area(P: np.ndarray) -> float:
    if P.shape[0] < 3:
        return 0.0
    q = P - P.mean(axis=0)
    return 0.5 * float(np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]))


def mesh_area_error(element_vertices, polygon) -> dict:
    """How exactly convex mesh elements tile a convex polygon P (areas [m^2] relative to |P|).

    element_vertices: sequence of (m_i, 2) CCW convex elements [m]; polygon: (n, 2) CCW [m].
    Returns area_sum_error = |sum |E_i| - |P|| / |P|; overlap = sum over element pairs of
    |E_i & E_j| / |P|; outside = sum |E_i \\ P| / |P|; area_error = |P xor union E_i| / |P|,
    exact when no point is covered by three elements (then union = sum - pairwise overlaps),
    in any case bounded by area_sum_error + 2 (overlap + outside). All three are zero (to
    rounding) exactly when the elements tile P.
    """
    P = np.asarray(polygon, dtype=np.float64)
    els = [np.asarray(E, dtype=np.float64) for E in element_vertices]
    area_p = _area(P)
    areas = np.array([_area(E) for E in els])
    inside = np.array([_area(_clip_convex(E, P)) for E in els])
    lo = np.array([E.min(axis=0) for E in els])
    hi = np.array([E.max(axis=0) for E in els])
    overlap = 0.0
    for i in range(len(els)):
        cand = np.nonzero(np.all(lo[i + 1:] < hi[i], axis=1) & np.all(hi[i + 1:] > lo[i], axis=1))[0] + i + 1
        for j in cand:
            overlap += _area(_clip_convex(els[i], els[j]))
    outside = float(np.sum(areas - inside))
    union = float(areas.sum()) - overlap
    union_in_p = float(inside.sum()) - overlap
    area_error = (area_p + union - 2.0 * union_in_p) / area_p
    return dict(area_sum_error=abs(float(areas.sum()) - area_p) / area_p, overlap=overlap / area_p,
                outside=outside / area_p, area_error=abs(area_error))


def clump_shape_error(clump) -> dict:
    """Outline error of a clump against its polygon (``polygon_outline_error``) with the
    Hausdorff distance also divided by the circumscribed radius r (the polygon's farthest vertex
    from its centroid when the clump does not know r)."""
    e = polygon_outline_error(clump.polygon, clump.disc_offset, clump.disc_radius)
    r = clump.circle_radius or float(np.max(np.hypot(clump.polygon[:, 0], clump.polygon[:, 1])))
    e["hausdorff_r"] = e["hausdorff"] / r
    e["disc_count"] = clump.disc_count
    return e


def brute_force_contacts(position, radius, body) -> np.ndarray:
    """Every touching disc pair (i < j, different bodies, r_i + r_j - |x_j - x_i| > 0), all
    against all. Returns pair codes i * N + j, sorted, int64."""
    pos = np.asarray(position, dtype=np.float64)
    rad = np.asarray(radius, dtype=np.float64)
    body = np.asarray(body)
    n = rad.shape[0]
    codes = []
    for lo in range(0, n, 512):
        i = np.arange(lo, min(n, lo + 512))
        d = pos[None, :, :] - pos[i, None, :]
        dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
        touch = (rad[i, None] + rad[None, :] - dist > 0) & (body[i, None] != body[None, :]) \
            & (np.arange(n)[None, :] > i[:, None])
        ii, jj = np.nonzero(touch)
        codes.append(i[ii].astype(np.int64) * n + jj)
    return np.sort(np.concatenate(codes)) if codes else np.zeros(0, np.int64)


def _against_reference(eps_a, y, eps_a_ref, y_ref) -> np.ndarray:
    """y(eps_a) - y_ref(eps_a) on the reference's rows within both ranges (linear
    interpolation of the first curve)."""
    eps_a, y = np.asarray(eps_a), np.asarray(y)
    ref_a, ref_y = np.asarray(eps_a_ref), np.asarray(y_ref)
    keep = ref_a <= min(eps_a.max(), ref_a.max()) + 1e-12
    return np.interp(ref_a[keep], eps_a, y) - ref_y[keep]


def curve_difference(eps_a, eps_v, eps_a_ref, eps_v_ref) -> float:
    """max |eps_v(eps_a) - eps_v_ref(eps_a)| over the reference's rows within both ranges
    (linear interpolation of the first curve)."""
    return float(np.max(np.abs(_against_reference(eps_a, eps_v, eps_a_ref, eps_v_ref))))


def curve_rms(eps_a, y, eps_a_ref, y_ref) -> float:
    """The RMS of y(eps_a) - y_ref(eps_a) over the reference's rows within both ranges (the
    study's rows are evenly spaced in eps_a: the RMS over [0, the shear's end]); for q divide
    by the reference's peak q for a relative error."""
    return float(np.sqrt(np.mean(_against_reference(eps_a, y, eps_a_ref, y_ref) ** 2)))
