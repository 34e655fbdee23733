"""Samples: counts, alpha and porosity of the paper's four samples; generation of a small one."""
import math

import numpy as np
import pytest

from taichidem import paper
from taichidem.protocol.preparation import make_sample
from taichidem.sample.packing import SampleSpec, draw_shapes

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


# ---- issue 13: limits a spec is checked against before any sample runs -----------------------
def _slot_bytes(**capacities):
    """Total bytes of every Taichi field of a field slot of the given capacities (clumps of one
    material, float64, wall shear on), counted from the fields themselves."""
    from taichidem.engine import fields
    from taichidem.scene.effects import Effects
    kind = fields.Kind(effects=Effects(friction=True, wall_shear=True, rotation=True, clumps=True),
                       multi_material=False)
    caps = dict(discs=1024, bodies=1024, cells=4096, materials=2)
    caps.update(capacities)
    slot = fields.Slot(kind, caps["discs"], caps["bodies"], caps["cells"], caps["materials"])
    return slot.nbytes()


def test_memory_estimate_counts_the_slot_fields():
    """The bytes per disc, body and grid cell that estimate_memory uses are those of the
    engine's field slot: doubling one capacity adds exactly that many bytes per item."""
    from taichidem.sample import packing
    base = _slot_bytes()
    assert (_slot_bytes(discs=2048) - base) / 1024 == packing.FIELD_BYTES_PER_DISC
    assert (_slot_bytes(bodies=2048) - base) / 1024 == packing.FIELD_BYTES_PER_BODY
    assert (_slot_bytes(cells=8192) - base) / 4096 == packing.FIELD_BYTES_PER_CELL
    from taichidem.engine import fields
    from taichidem.scene.effects import Effects
    on = Effects(friction=True, wall_shear=True, rotation=True)
    assert (fields.field_bytes(fields.WallSlots(on, 2048)) - fields.field_bytes(fields.WallSlots(on, 1024))) \
        / 1024 == packing.FIELD_BYTES_PER_WALL_CANDIDATE
    assert fields.wall_slot_capacity(1 << 20) == 32768 and fields.wall_slot_capacity(1024) == 1024


def test_static_disc_data_of_an_effect_that_is_off_takes_no_memory():
    """Without clumps a slot keeps no disc body, offset or body disc range (the step never reads
    them: 4 + 16 bytes per disc, 4 per body), and with one material no disc material (4 bytes
    per disc); each is one element instead."""
    from taichidem.engine import fields
    from taichidem.sample import packing
    from taichidem.scene.effects import Effects

    def per_disc(clumps: bool, multi: bool, discs: int = 1024, bodies: int = 1024) -> int:
        kind = fields.Kind(effects=Effects(friction=True, rotation=True, clumps=clumps), multi_material=multi)
        return fields.Slot(kind, discs, bodies, 4096, 2).nbytes()

    for clumps, multi in ((False, False), (True, False), (False, True)):
        assert (per_disc(clumps, multi, discs=2048) - per_disc(clumps, multi)) / 1024 == \
            packing.FIELD_BYTES_PER_DISC - (0 if clumps else 20) + (4 if multi else 0)
        assert (per_disc(clumps, multi, bodies=2048) - per_disc(clumps, multi)) / 1024 == \
            packing.FIELD_BYTES_PER_BODY - (0 if clumps else 4)


@pytest.mark.slow
def test_memory_estimate_matches_a_made_sample(small_sample):
    """estimate_counts predicts the small sample's particle and disc counts within 10 %, and
    estimate_memory is at least the fields of its slot plus the measured numpy working set."""
    from taichidem.sample import packing
    particles, discs = packing.estimate_counts(small_sample.spec)
    assert abs(particles / small_sample.particle_count - 1) < 0.10
    assert abs(discs / small_sample.disc_count - 1) < 0.10
    assert packing.estimate_memory(small_sample.spec) >= (
        packing.FIELD_BYTES_PER_DISC + packing.HOST_BYTES_PER_DISC) * small_sample.disc_count


def test_memory_estimate_refuses_the_issue_examples():
    """The issue's runaway inputs are refused from the spec alone: h = 1 um asks for about
    2e14 bytes (it grew to 7 GB before dying), the paper's samples for 20-40 MB."""
    from taichidem.sample import packing
    assert packing.estimate_memory(SampleSpec(element_size=1e-6)) > 1e14
    for edges in (0, 4, 6, 8):
        assert 0.5e6 < packing.estimate_memory(SampleSpec(edges=edges)) < 40e6


@pytest.mark.slow
def test_generated_sample_passes_the_overlap_limit_with_margin(small_sample):
    """make_sample's output (validated on the way) overlaps at most a quarter of the
    MAX_INITIAL_OVERLAP bound: the deepest body pair is below 0.125 of the smaller bounding
    radius (measured 0.03-0.10 at porosity 0.17)."""
    from taichidem.scene.description import MAX_INITIAL_OVERLAP
    d = small_sample.description
    pos, radius, reach = d._placed()
    i, j = np.triu_indices(d.disc_count, 1)
    other = d.disc_body[i] != d.disc_body[j]
    i, j = i[other], j[other]
    overlap = radius[i] + radius[j] - np.linalg.norm(pos[i] - pos[j], axis=1)
    frac = overlap / np.minimum(reach[d.disc_body[i]], reach[d.disc_body[j]])
    assert 0.0 < frac.max() < 0.25 * MAX_INITIAL_OVERLAP


def test_element_size_up_to_d_min_meshes_thin_triangles():
    """At h = d_min every triangle is meshed, even those narrower than h (meshed at their own
    diameter: the mesher refuses h above a polygon's diameter, which mid-sample was a crash);
    above d_min the spec is refused."""
    from taichidem.sample.packing import draw_particles
    from taichidem.sample.polygons import _diameter
    spec = SampleSpec(edges=3, width=0.08, height=0.08, element_size=0.01, seed=4)
    clumps, _radii = draw_particles(spec, np.random.default_rng(4))
    narrow = [c for c in clumps if _diameter(c.polygon) < spec.element_size]
    assert narrow and all(c.disc_count >= 1 for c in clumps)
    with pytest.raises(ValueError, match=r"element_size=0.0101 must be in \(0, 0.01\]"):
        SampleSpec(edges=3, element_size=0.0101)
    SampleSpec(edges=0, element_size=0.02)   # discs are not meshed: h up to d_max is harmless


@pytest.mark.parametrize("porosity", [0.12, 0.17, 0.5])
def test_reachable_porosities_are_accepted(porosity):
    """Porosities from POROSITY_MIN up are accepted (the paper's 0.17 among them)."""
    from taichidem.sample.packing import POROSITY_MIN
    assert POROSITY_MIN == 0.12
    assert SampleSpec(porosity=porosity).porosity == porosity
