"""Samples: counts, alpha and porosity of the paper's four samples; generation of a small one."""
import math

import numpy as np
import pytest

from taichidem.build.packing import SampleSpec, draw_shapes
from taichidem.protocol.preparation import make_sample

from taichidem import paper

PAPER = {n: (row["particles"], row["alpha"]) for n, row in paper.TABLE2.items()}


@pytest.fixture(scope="module")
def paper_draws():
    """The paper box's particle outlines and true areas, seed 1 (not meshed)."""
    return {n: draw_shapes(SampleSpec(edges=n, seed=1), np.random.default_rng(1)) for n in PAPER}


@pytest.mark.parametrize("edges", [4, 6, 8, 0])
def test_paper_box_counts_alpha_porosity(paper_draws, edges):
    """Paper box, seed 1: particle count within 5 % of Table 2, alpha within 0.02, porosity 0.170 +- 0.005
    (counts come from the true areas; the paper's used dbar = 15 mm, 3.6 % fewer is expected)."""
    polygons, radii, areas = paper_draws[edges]
    count, alpha_paper = PAPER[edges]
    area = float(np.sum(areas))
    alpha = area / float(np.sum(math.pi * radii ** 2))
    porosity = 1 - area / (0.3 * 0.6)
    assert abs(len(polygons) - count) / count < 0.05
    assert abs(alpha - alpha_paper) < 0.02
    assert abs(porosity - 0.17) <= 0.005
    assert np.all((2 * radii >= 0.010) & (2 * radii <= 0.020))


def test_diameters_uniform_by_number(paper_draws):
    """Circumscribed diameters are uniform on [10, 20] mm: mean 15 mm within 3 standard errors."""
    _, radii, _ = paper_draws[4]
    d = 2 * radii
    se = (0.010 / math.sqrt(12)) / math.sqrt(d.size)
    assert abs(d.mean() - 0.015) < 3 * se


@pytest.fixture(scope="module")
def small_sample():
    return make_sample(SampleSpec(edges=6, width=0.08, height=0.12, seed=3))


@pytest.mark.slow
def test_small_sample_settles_inside_box(small_sample):
    """A generated sample is at porosity 0.17 (+-0.01 in a small box: one particle is 0.6 % of it),
    in equilibrium (ratio < 1e-2), every disc centre inside the walls (no disc through a wall).
    Wall overlaps are not bounded tighter: the paper's lateral walls (3e7 N/m) take ~0.5 mm at
    0.8 MPa, a third of a 3-mm element's disc radius."""
    s = small_sample
    d = s.description
    assert abs(s.porosity - 0.17) < 0.01
    assert s.settle_ratio < 1e-2
    c, sn = np.cos(d.body_angle), np.sin(d.body_angle)
    b = d.disc_body
    x = d.body_position[b, 0] + c[b] * d.disc_offset[:, 0] - sn[b] * d.disc_offset[:, 1]
    y = d.body_position[b, 1] + sn[b] * d.disc_offset[:, 0] + c[b] * d.disc_offset[:, 1]
    assert np.all(x > 0) and np.all(x < 0.08) and np.all(y > 0) and np.all(y < 0.12)
    assert s.description.materials[0].friction == 0.5  # friction restored after growth


@pytest.mark.slow
def test_sample_is_deterministic_for_a_seed(small_sample):
    """The same spec and seed give bitwise the same sample."""
    again = make_sample(SampleSpec(edges=6, width=0.08, height=0.12, seed=3))
    assert np.array_equal(again.description.body_position, small_sample.description.body_position)
    assert np.array_equal(again.description.body_angle, small_sample.description.body_angle)


@pytest.mark.parametrize("kw, name", [
    (dict(edges=2), "edges"), (dict(edges=-1), "edges"), (dict(porosity=0.0), "porosity"),
    (dict(porosity=1.2), "porosity"), (dict(element_size=0.0), "element_size"),
    (dict(element_size=0.05), "element_size"), (dict(width=0.015), "box"),
    (dict(seed=-3), "seed")])
def test_bad_sample_spec(kw, name):
    """Bad sample parameters raise ValueError naming the parameter."""
    with pytest.raises(ValueError, match=name):
        SampleSpec(**kw)
