"""Tests of taichidem.sample: random polygons, exact polygon properties, mesher, clumps,
outline error, and the Fig. 3 app. Pure numpy/scipy (no Taichi)."""
from __future__ import annotations

import math
import re
import subprocess
import sys

import numpy as np
import pytest

from taichidem.sample.clumps import clump_from_polygon, disc_clump, make_particle
from taichidem.sample.mesher import DEFAULT_ELEMENT_SIZE, mesh_polygon, mesh_quality
from taichidem.sample.polygons import polygon_area, polygon_centroid, polygon_second_moment, random_polygon
from taichidem.studies.accuracy.metrics import polygon_outline_error

H = DEFAULT_ELEMENT_SIZE


def _regular(n, radius, phase=0.0, center=(0.0, 0.0)):
    t = phase + 2.0 * np.pi * np.arange(n) / n
    return np.column_stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)])


def _random_set(count, seed, n_values=range(3, 13), d_range=(0.010, 0.020)):
    """`count` random polygons: n cycling through n_values, circumscribed diameter uniform."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        n = list(n_values)[i % len(n_values)]
        out.append(random_polygon(n, 0.5 * rng.uniform(*d_range), rng))
    return out


def _inside_convex(P, X):
    """Signed distance of points X to convex CCW polygon P (positive inside), shape (len(X),)."""
    E = np.roll(P, -1, axis=0) - P
    inward = np.column_stack([-E[:, 1], E[:, 0]]) / np.hypot(E[:, 0], E[:, 1])[:, None]
    return np.min(np.einsum("pkj,kj->pk", X[:, None, :] - P[None, :, :], inward), axis=1)


# --------------------------------------------------------------------------------------------
# random polygons

def test_random_polygon_inscribed_ccw_convex_closed():
    """Vertices on the circle (1e-12 rel: cos/sin rounding), strictly convex CCW, once round."""
    for seed in range(40):
        rng = np.random.default_rng(seed)
        for n in range(3, 13):
            r = rng.uniform(0.005, 0.010)
            P = random_polygon(n, r, rng)
            assert P.shape == (n, 2) and P.dtype == np.float64
            np.testing.assert_allclose(np.hypot(P[:, 0], P[:, 1]), r, rtol=1e-12, atol=0)
            E = np.roll(P, -1, axis=0) - P
            cross = E[:, 0] * np.roll(E[:, 1], -1) - E[:, 1] * np.roll(E[:, 0], -1)
            assert np.all(cross > 0)
            polar = np.arctan2(P[:, 1], P[:, 0])
            step = (np.roll(polar, -1) - polar) % (2 * np.pi)    # includes last -> first
            assert np.all(step > 0)
            assert abs(step.sum() - 2 * np.pi) < 1e-12


def test_random_polygon_follows_eq_1_3_with_fixed_draw_order():
    """Vertices equal Eq. 1-3 by hand, draws delta, b, alpha0 (1e-15 rel: same arithmetic)."""
    n, r = 7, 0.0075
    P = random_polygon(n, r, np.random.default_rng(123))
    rng = np.random.default_rng(123)
    delta, b, alpha0 = rng.random(), rng.random(n), 0.5 * np.pi * rng.random()
    theta = 2 * np.pi * (1 + (2 * b - 1) * delta) / n
    theta = theta * 2 * np.pi / theta.sum()
    angle = alpha0 + np.cumsum(theta)
    np.testing.assert_allclose(P, r * np.column_stack([np.cos(angle), np.sin(angle)]),
                               rtol=0, atol=1e-15 * r)
    np.testing.assert_array_equal(P, random_polygon(n, r, np.random.default_rng(123)))


def test_mean_area_ratio_matches_design_and_paper_alpha():
    """Mean A/(pi r^2) is 0.570/0.782/0.872 within 0.005 (~8 s.e.), paper alpha within 0.015."""
    rng = np.random.default_rng(2024)
    for n, design, paper in ((4, 0.570, 0.575), (6, 0.782, 0.780), (8, 0.872, 0.862)):
        P = np.stack([random_polygon(n, 1.0, rng) for _ in range(20000)])
        x, y = P[..., 0], P[..., 1]
        area = 0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)
        ratio = area.mean() / np.pi
        assert abs(ratio - design) < 0.005, (n, ratio)
        assert abs(ratio - paper) < 0.015, (n, ratio)


# --------------------------------------------------------------------------------------------
# exact polygon properties

@pytest.mark.parametrize("name, P, area, centroid, moment", [
    ("unit square", np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) + [3.0, -2.0],
     1.0, [3.5, -1.5], 1.0 / 6.0),
    ("rectangle 2 x 0.5", np.array([[0, 0], [2, 0], [2, 0.5], [0, 0.5]]) + [-1.0, 4.0],
     1.0, [0.0, 4.25], 2 * 0.5 * (4 + 0.25) / 12),
    ("regular hexagon s = 0.3", _regular(6, 0.3, 0.2, (0.1, 0.7)),
     1.5 * math.sqrt(3) * 0.09, [0.1, 0.7], 5 * math.sqrt(3) / 8 * 0.3 ** 4),
    ("triangle", np.array([[0.0, 0.0], [4.0, 0.0], [1.0, 3.0]]),
     6.0, [5.0 / 3.0, 1.0], 6.0 * (16 + 10 + 18) / 36),
])
def test_polygon_properties_of_known_shapes(name, P, area, centroid, moment):
    """Area, centroid, polar moment match closed forms to 1e-12 relative (rounding only)."""
    assert polygon_area(P) == pytest.approx(area, rel=1e-12)
    np.testing.assert_allclose(polygon_centroid(P), centroid, rtol=1e-12, atol=1e-12)
    assert polygon_second_moment(P) == pytest.approx(moment, rel=1e-12)


def test_polygon_properties_reject_bad_shapes():
    """Clockwise, < 3 vertices or 3 columns raise ValueError naming the polygon (exact check)."""
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    for bad in (square[::-1], square[:2], np.ones((4, 3))):
        with pytest.raises(ValueError, match="polygon"):
            polygon_area(bad)


# --------------------------------------------------------------------------------------------
# mesher

def test_mesh_tiles_polygon_with_quality_bound():
    """Areas sum to A (1e-12 rel), elements inside (1e-12 D), convex, angles >= min(30, corner)."""
    # 120 random polygons, n = 3..12, d = 10-20 mm, h = 3 mm, every 4th meshed as "tri";
    # 1e-9 slack on the angle margin for rounding in the angle sums
    for i, P in enumerate(_random_set(120, seed=7)):
        kind = "tri" if i % 4 == 3 else "quad"
        mesh = mesh_polygon(P, H, element_kind=kind)
        diameter = np.max(np.hypot(*(P[:, None] - P[None]).transpose(2, 0, 1)))
        assert mesh.element_area.sum() == pytest.approx(polygon_area(P), rel=1e-12)
        assert np.all(mesh.element_area > 0)
        for Q, a, c in zip(mesh.element_vertices, mesh.element_area, mesh.element_centroid):
            assert np.min(_inside_convex(P, Q)) >= -1e-12 * diameter
            assert polygon_area(Q) == pytest.approx(a, rel=1e-12)
            np.testing.assert_allclose(polygon_centroid(Q), c, rtol=0, atol=1e-12 * diameter)
        q = mesh_quality(mesh, P)
        assert q["min_angle_margin"] >= 1.0 - 1e-9, (i, q)
        assert q["max_angle_deg"] <= 180.0 + 1e-6, (i, q)


def test_mesh_elements_do_not_overlap():
    """Random points in the polygon lie in exactly one element (exact; edge points skipped)."""
    # 3 polygons x 3000 points; points within 1e-9 of an element edge belong to two
    rng = np.random.default_rng(5)
    for P in _random_set(3, seed=11, n_values=(4, 6, 8)):
        mesh = mesh_polygon(P, H)
        lo, hi = P.min(axis=0), P.max(axis=0)
        X = lo + rng.random((6000, 2)) * (hi - lo)
        X = X[_inside_convex(P, X) > 1e-9][:3000]
        dist = np.stack([_inside_convex(Q, X) for Q in mesh.element_vertices])
        clear = np.all(np.abs(dist) > 1e-9, axis=0)
        assert clear.sum() > 2500
        np.testing.assert_array_equal((dist[:, clear] > 0).sum(axis=0), 1)


def test_mesh_element_count_scales_with_area_over_h_squared():
    """count h^2/A in [1.0, 2.5] at h = 6/3/1.5 mm, [1.0, 1.6] at h <= 3 mm (boundary effect)."""
    # boundary elements are smaller than interior ones, the more so at coarse h; halving h
    # should multiply the count by about 4 (area law), allowed 3-5
    rng = np.random.default_rng(3)
    for n in (4, 6, 8):
        P = random_polygon(n, 0.010, rng)
        area = polygon_area(P)
        counts = [mesh_polygon(P, h).element_count for h in (6e-3, 3e-3, 1.5e-3)]
        density = [c * h * h / area for c, h in zip(counts, (6e-3, 3e-3, 1.5e-3))]
        assert all(1.0 <= d <= 2.5 for d in density), density
        assert all(1.0 <= d <= 1.6 for d in density[1:]), density
        assert 3.0 <= counts[2] / counts[1] <= 5.0, counts


def test_mesh_polygon_smaller_than_h_is_one_element():
    """With h = the polygon diameter (largest allowed) the one element is the polygon (exact)."""
    P = np.array([[0.0, 0.0], [0.002, 0.0], [0.0015, 0.0012]])
    diameter = 0.002
    mesh = mesh_polygon(P, diameter)
    assert mesh.element_count == 1
    np.testing.assert_array_equal(mesh.element_vertices[0], P)
    assert mesh.element_area[0] == pytest.approx(polygon_area(P), rel=1e-12)


def test_mesh_is_deterministic():
    """The same polygon and h give the same mesh, bit for bit (no randomness in the mesher)."""
    P = random_polygon(8, 0.0075, np.random.default_rng(9))
    a, b = mesh_polygon(P, H), mesh_polygon(P, H)
    np.testing.assert_array_equal(a.element_area, b.element_area)
    np.testing.assert_array_equal(a.element_centroid, b.element_centroid)


# --------------------------------------------------------------------------------------------
# clumps

def test_clump_mass_properties_are_the_polygons():
    """Clump area/centroid/inertia and disc area sum equal the polygon's (1e-12 rel: rounding)."""
    for P in _random_set(20, seed=21):
        shifted = P + [0.3, -0.1]             # a polygon away from its circle's centre
        c = clump_from_polygon(shifted, H)
        assert c.edges == P.shape[0]
        assert c.area == pytest.approx(polygon_area(shifted), rel=1e-12)
        np.testing.assert_allclose(c.centroid, polygon_centroid(shifted), rtol=1e-12)
        assert c.inertia == pytest.approx(polygon_second_moment(P), rel=1e-12)
        np.testing.assert_allclose(c.polygon, shifted - polygon_centroid(shifted), atol=1e-15)
        disc_area = np.pi * c.disc_radius ** 2
        assert disc_area.sum() == pytest.approx(c.area, rel=1e-12)
        np.testing.assert_allclose(disc_area @ c.disc_offset / c.area, 0.0, atol=1e-12 * 0.02)
        assert not c.disc_offset.flags.writeable


def test_disc_clump_and_make_particle():
    """A disc: area pi r^2, inertia pi r^4/2 (1e-15 rel), no rng draw; edges >= 3 -> polygon."""
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    c = make_particle(0, 0.0075, rng, H)
    assert rng.bit_generator.state == state
    assert c.edges == 0 and c.polygon is None and c.disc_count == 1
    np.testing.assert_array_equal(c.disc_offset, [[0.0, 0.0]])
    assert c.area == pytest.approx(np.pi * 0.0075 ** 2, rel=1e-15)
    assert c.inertia == pytest.approx(np.pi * 0.0075 ** 4 / 2, rel=1e-15)
    assert disc_clump(0.0075).disc_radius[0] == 0.0075
    p = make_particle(6, 0.0075, rng, H)
    assert p.edges == 6 and p.polygon.shape == (6, 2) and p.disc_count > 1
    assert p.circle_radius == 0.0075


# --------------------------------------------------------------------------------------------
# outline error

def test_outline_error_disc_against_inscribed_512_gon():
    """Disc vs inscribed 512-gon: exact area error (1e-6 rel, cancellation) and sagitta (1e-9)."""
    R = 0.01
    P = _regular(512, R)
    e = polygon_outline_error(P, [[0.0, 0.0]], [R])
    area = 0.5 * 512 * R * R * math.sin(2 * math.pi / 512)
    assert e["area_error"] == pytest.approx((math.pi * R * R - area) / area, rel=1e-6)
    assert e["hausdorff"] == pytest.approx(R * (1 - math.cos(math.pi / 512)), rel=1e-9)
    assert e["uncovered"] < 1e-15 and e["hole_fraction"] == 0.0


def test_outline_error_square_with_inscribed_disc():
    """Square with inscribed disc: area error 1 - pi/4, Hausdorff a/sqrt2 - a/2 (1e-12 rel)."""
    a = 0.01
    P = np.array([[0, 0], [a, 0], [a, a], [0, a]], float)
    e = polygon_outline_error(P, [[a / 2, a / 2]], [a / 2])
    assert e["area_error"] == pytest.approx(1 - math.pi / 4, rel=1e-12)
    assert e["hausdorff"] == pytest.approx(a / math.sqrt(2) - a / 2, rel=1e-12)
    assert e["protrusion"] < 1e-12 * a


def test_outline_error_counts_an_enclosed_hole():
    """Three discs enclose the analytic hole area, to 1e-9 relative (exact arcs; rounding)."""
    # s/2 < r < s/sqrt(3): pairwise overlaps, no triple overlap, so the hole is
    # sqrt(3)/4 s^2 - pi r^2 / 2 + 3/2 lens
    s, r = 0.004, 0.0022
    centers = np.array([[0, 0], [s, 0], [s / 2, s * math.sqrt(3) / 2]])
    P = np.array([[-0.01, -0.01], [0.015, -0.01], [0.015, 0.015], [-0.01, 0.015]])
    lens = 2 * r * r * math.acos(s / (2 * r)) - 0.5 * s * math.sqrt(4 * r * r - s * s)
    hole = math.sqrt(3) / 4 * s * s - math.pi * r * r / 2 + 1.5 * lens
    e = polygon_outline_error(P, centers, [r, r, r])
    assert e["hole_fraction"] * polygon_area(P) == pytest.approx(hole, rel=1e-9)


def test_outline_error_falls_with_h_for_a_regular_hexagon():
    """Hexagon clumps at h = 6, 3, 1.5 mm: Hausdorff and outline area error fall strictly."""
    # the outline area error is area_error - hole_fraction: the gaps between equal-area discs
    # inside the polygon do not shrink with h (a fixed fraction of the area)
    P = _regular(6, 0.010)
    errors = []
    for h in (6e-3, 3e-3, 1.5e-3):
        c = clump_from_polygon(P, h)
        errors.append(polygon_outline_error(c.polygon, c.disc_offset, c.disc_radius))
    hausdorff = [e["hausdorff"] for e in errors]
    outline = [e["area_error"] - e["hole_fraction"] for e in errors]
    assert hausdorff[0] > hausdorff[1] > hausdorff[2], hausdorff
    assert outline[0] > outline[1] > outline[2], outline


# --------------------------------------------------------------------------------------------
# bad input

@pytest.mark.parametrize("call, name", [
    (lambda: random_polygon(2, 0.01, np.random.default_rng()), "n"),
    (lambda: random_polygon(2.5, 0.01, np.random.default_rng()), "n"),
    (lambda: random_polygon(True, 0.01, np.random.default_rng()), "n"),
    (lambda: random_polygon(5, 0.0, np.random.default_rng()), "radius"),
    (lambda: random_polygon(5, -1e-3, np.random.default_rng()), "radius"),
    (lambda: random_polygon(5, float("nan"), np.random.default_rng()), "radius"),
    (lambda: mesh_polygon(_regular(6, 0.01), 0.0), "h"),
    (lambda: mesh_polygon(_regular(6, 0.01), -1e-3), "h"),
    (lambda: mesh_polygon(_regular(6, 0.01), float("inf")), "h"),
    (lambda: mesh_polygon(_regular(6, 0.01), 0.05), "h"),
    (lambda: make_particle(4, 1e-3, np.random.default_rng(), 3e-3), "h"),
    (lambda: make_particle(2, 0.01, np.random.default_rng()), "edges"),
    (lambda: make_particle(1, 0.01, np.random.default_rng()), "edges"),
    (lambda: make_particle(-3, 0.01, np.random.default_rng()), "edges"),
    (lambda: make_particle(0, -0.01, np.random.default_rng()), "radius"),
    (lambda: disc_clump(0.0), "radius"),
])
def test_bad_input_raises_value_error_naming_the_parameter(call, name):
    """Bad n, radius, h or edges raise ValueError starting with the name and its allowed range."""
    with pytest.raises(ValueError, match=rf"^{re.escape(name)}\b.*must be"):
        call()


def test_edges_message_is_the_documented_one():
    """edges = 2 gives 'edges must be 0 (disc) or an integer >= 3' (exact text)."""
    with pytest.raises(ValueError, match=r"edges must be 0 \(disc\) or an integer >= 3"):
        make_particle(2, 0.01, np.random.default_rng())


# --------------------------------------------------------------------------------------------
# the Fig. 3 app

def test_shapes_figure_writes_small_png(tmp_path):
    """The app writes a PNG of about 1000 x 300 px under 150 kB and returns 0."""
    from taichidem.apps import shapes_figure

    out = tmp_path / "fig3.png"
    assert shapes_figure.main(["--out", str(out), "--seed", "3"]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) < 150_000
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert 900 <= width <= 1100 and 250 <= height <= 350


def test_shapes_figure_cli_help_and_bad_flag():
    """--help exits 0 and names the flags; an unknown flag exits 2 with a usage message."""
    ok = subprocess.run([sys.executable, "-m", "taichidem.apps.shapes_figure", "--help"],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "--out" in ok.stdout and "--seed" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "taichidem.apps.shapes_figure", "--no-such"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "unrecognized arguments" in bad.stderr


# ---- issue 13: the edge bound and simple polygons --------------------------------------------
def test_disc_count_stops_changing_with_the_edge_count():
    """The measurement behind MAX_EDGES = 64 (docs/physics.md, "Limits"), small: at h = 3 mm
    and d = 15 mm the mean disc count of 16 random polygons changes by more than 25 % from
    n = 4 to n = 16, and by less than 10 % from n = MAX_EDGES to 2 x MAX_EDGES."""
    from taichidem.sample.polygons import MAX_EDGES

    def mean_discs(n):
        rng = np.random.default_rng(100 + n)
        return np.mean([clump_from_polygon(random_polygon(n, 0.0075, rng), 0.003).disc_count
                        for _ in range(16)])

    few, many = mean_discs(4), mean_discs(16)
    at_bound, beyond = mean_discs(MAX_EDGES), mean_discs(2 * MAX_EDGES)
    assert many / few > 1.25
    assert abs(beyond / at_bound - 1) < 0.10


def test_star_with_only_left_turns_is_not_convex():
    """A pentagram turns left at every vertex (the old convexity test passed it) but winds
    twice: the convexity check names the winding, polygon_area the crossing edges."""
    from taichidem.sample.polygons import _check_convex
    k = np.arange(5)
    star = np.column_stack([np.cos(np.pi / 2 + 4 * np.pi * k / 5), np.sin(np.pi / 2 + 4 * np.pi * k / 5)])
    with pytest.raises(ValueError, match="turns 2 times around"):
        _check_convex(star)
    with pytest.raises(ValueError, match="must be simple: its edges 0 and 2"):
        polygon_area(star)


def test_random_polygons_stay_valid_and_a_simple_concave_one_has_an_area():
    """Every random polygon of Eq. 1-3 (n = 3..64) passes as simple and convex; a simple
    concave polygon still has its shoelace area (only a clump needs convexity)."""
    from taichidem.sample.polygons import _as_polygon, _check_convex
    rng = np.random.default_rng(9)
    for n in list(range(3, 13)) + [32, 64]:
        for _ in range(20):
            _check_convex(_as_polygon(random_polygon(n, 0.01, rng)))
    dart = [(0.0, 0.0), (2.0, 0.0), (1.0, 0.5), (2.0, 2.0), (0.0, 2.0)]
    assert polygon_area(dart) == pytest.approx(3.0, rel=1e-12)
