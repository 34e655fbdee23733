"""Size distributions of a sample (issue 24, item 7): uniform (the paper's), lognormal and sieve
curves. Known answers, with the sampling error of 20 000 draws stated: the lognormal's draws
against its truncated CDF (Kolmogorov-Smirnov at the 1 % level), the sieve curve's area passing
each sieve, E[d^2] against the draws, the particle count estimated from the spec against the
count drawn."""
import math
from dataclasses import asdict

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taichidem as td
from taichidem.sample.packing import draw_shapes, estimate_counts
from taichidem.sample.sizes import SizeDistribution

D_MIN, D_MAX, N = 0.010, 0.020, 20000
LOGNORMAL = SizeDistribution.lognormal(median=0.013, sigma=0.25)
SIEVE = SizeDistribution.from_sieve([(0.010, 0.0), (0.012, 0.3), (0.015, 0.5), (0.018, 0.5), (0.020, 1.0)])


def draws(sizes, n=N, seed=11):
    rng = np.random.default_rng(seed)
    return np.array([sizes.draw(rng, D_MIN, D_MAX) for _ in range(n)])


def test_uniform_is_the_papers_draw():
    """The default spec's sizes are uniform and draw exactly what rng.uniform(d_min, d_max) draws
    (so a default sample keeps its bytes)."""
    assert td.SampleSpec().sizes == SizeDistribution()
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    got = [SizeDistribution().draw(rng_a, D_MIN, D_MAX) for _ in range(100)]
    assert got == [float(rng_b.uniform(D_MIN, D_MAX)) for _ in range(100)]


def _phi(x):
    return 0.5 * (1 + math.erf(x / math.sqrt(2)))


def test_lognormal_draws_follow_the_truncated_distribution():
    """KS distance of 20 000 draws to the truncated lognormal CDF below 1.63 / sqrt(N) (the 1 %
    critical value: this seed's draws sit at p = 0.04, 20 seeds gave p from 0.03 to 0.84, as
    draws of the right distribution do); every draw inside [d_min, d_max]."""
    d = np.sort(draws(LOGNORMAL))
    assert d.min() >= D_MIN and d.max() <= D_MAX
    mu, s = math.log(0.013), 0.25
    lo, hi = _phi((math.log(D_MIN) - mu) / s), _phi((math.log(D_MAX) - mu) / s)
    cdf = np.array([(_phi((math.log(x) - mu) / s) - lo) / (hi - lo) for x in d])
    ks = max(np.max(np.arange(1, N + 1) / N - cdf), np.max(cdf - np.arange(N) / N))
    assert ks < 1.63 / math.sqrt(N)


def test_sieve_draws_pass_each_sieve_as_the_curve_says():
    """The area share of the draws finer than each sieve is the curve's within 0.015 (the
    standard error of 20 000 draws is below 0.005), the flat stretch 15-18 mm holds none."""
    d = draws(SIEVE)
    area = d ** 2
    for size, passing in SIEVE.sieve:
        share = area[d <= size].sum() / area.sum()
        assert abs(share - passing) < 0.015, (size, share, passing)
    assert not np.any((d > 0.0150001) & (d < 0.0179999))


@pytest.mark.parametrize("sizes", [SizeDistribution(), LOGNORMAL, SIEVE], ids=["uniform", "lognormal", "sieve"])
def test_mean_and_mean_square_are_the_draws(sizes):
    """E[d] (the inertial number's mean diameter) and E[d^2] (the particle count's) by number,
    within 1 % of 20 000 draws' means (the draws' relative standard errors are below 0.3 %)."""
    d = draws(sizes)
    assert sizes.mean(D_MIN, D_MAX) == pytest.approx(float(np.mean(d)), rel=0.01)
    assert sizes.mean_square(D_MIN, D_MAX) == pytest.approx(float(np.mean(d ** 2)), rel=0.01)


@pytest.mark.parametrize("sizes", [SizeDistribution(), LOGNORMAL, SIEVE], ids=["uniform", "lognormal", "sieve"])
@pytest.mark.parametrize("edges", [0, 6])
def test_estimated_count_is_the_drawn_count(sizes, edges):
    """The particle count estimated from the spec alone (memory check) is within 5 % of the count
    drawn to fill a 0.3 x 0.6 m box at porosity 0.17."""
    spec = td.SampleSpec(edges=edges, sizes=sizes, element_size=0.005)
    particles, _ = estimate_counts(spec)
    _, radii, _ = draw_shapes(spec, np.random.default_rng(spec.seed))
    assert particles == pytest.approx(len(radii), rel=0.05)


@pytest.mark.parametrize("sizes", [SizeDistribution(), LOGNORMAL, SIEVE], ids=["uniform", "lognormal", "sieve"])
def test_a_checkpoints_json_gives_the_distribution_back(sizes):
    """asdict (what a checkpoint keeps as JSON) and from_dict round trip, lists for tuples."""
    import json
    assert SizeDistribution.from_dict(json.loads(json.dumps(asdict(sizes)))) == sizes


BAD = [
    (lambda: SizeDistribution(kind="gaussian"), "sizes.kind='gaussian' must be one of uniform, lognormal, sieve"),
    (lambda: SizeDistribution.lognormal(0.013, 0.0), "sizes.sigma=0.0"),
    (lambda: SizeDistribution.lognormal(-1.0, 0.2), "sizes.median=-1.0"),
    (lambda: SizeDistribution(median=0.01), "belong to kind='lognormal'"),
    (lambda: SizeDistribution.from_sieve([(0.01, 0.0)]), "at least two sieves"),
    (lambda: SizeDistribution.from_sieve([(0.02, 0.0), (0.01, 1.0)]), "positive and ascending"),
    (lambda: SizeDistribution.from_sieve([(0.01, 0.0), (0.02, 0.9)]), "rise from 0"),
    (lambda: SizeDistribution.from_sieve([(0.01, 0.0), ("big", 1.0)]), "pairs of numbers"),
    (lambda: td.SampleSpec(sizes=SizeDistribution.from_sieve([(0.005, 0.0), (0.02, 1.0)])),
     "it must run from diameter_min=0.01"),
    (lambda: td.SampleSpec(sizes=SizeDistribution.lognormal(0.001, 0.1)), "allowed: at least 0.001"),
    (lambda: td.SampleSpec(sizes="lognormal"), "must be a taichidem.sample.SizeDistribution"),
]


@pytest.mark.parametrize("make, words", BAD, ids=[w for _, w in BAD])
def test_bad_sizes_are_refused_naming_the_setting(make, words):
    with pytest.raises(ValueError) as info:
        make()
    assert words in str(info.value)


@settings(max_examples=80, deadline=None)
@given(table=st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 2)), max_size=5))
def test_any_sieve_table_is_taken_or_refused_naming_sizes(table):
    """Hypothesis: a sieve table is a distribution or a ValueError that names sizes.sieve."""
    try:
        SizeDistribution.from_sieve(table)
    except ValueError as exc:
        assert "sizes.sieve" in str(exc)
