"""WorldBuilder.add_bodies: n bodies given as arrays make the description n add_body calls make,
to the bit, in any mix with add_body; a bad value raises one ValueError naming the parameter and
its body, and leaves the builder as it was."""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from taichidem.sample.builder import WorldBuilder
from taichidem.scene import Material, box_walls


def _bodies(seed: int, n: int) -> dict:
    """n random bodies of 1 to 11 discs (some of 8 or more: their default area is numpy's
    pairwise sum), as add_bodies takes them."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(1, 12, n)
    m = int(counts.sum())
    return dict(disc_offset=rng.normal(0, 2e-3, (m, 2)), disc_radius=rng.uniform(1e-3, 3e-3, m),
                disc_count=counts, mass=rng.uniform(0.1, 1, n), inertia=rng.uniform(1e-6, 1e-5, n),
                position=rng.uniform(0.02, 0.98, (n, 2)), angle=rng.uniform(-3, 3, n),
                velocity=rng.normal(0, 0.1, (n, 2)), spin=rng.normal(0, 1, n),
                material=rng.integers(0, 2, n), edges=rng.integers(0, 9, n))


def _one_by_one(b: WorldBuilder, bodies: dict, area=None) -> None:
    start = np.concatenate([[0], np.cumsum(bodies["disc_count"])])
    for k in range(len(bodies["disc_count"])):
        b.add_body(disc_offset=bodies["disc_offset"][start[k]:start[k + 1]],
                   disc_radius=bodies["disc_radius"][start[k]:start[k + 1]],
                   mass=bodies["mass"][k], inertia=bodies["inertia"][k], position=bodies["position"][k],
                   angle=bodies["angle"][k], velocity=bodies["velocity"][k], spin=bodies["spin"][k],
                   material=int(bodies["material"][k]), edges=int(bodies["edges"][k]),
                   area=None if area is None else area[k])


def _builder() -> WorldBuilder:
    return WorldBuilder(materials=(Material(), Material(friction=0.3)), walls=box_walls(1.0, 1.0))


def _same(a, b) -> None:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), f.name
        elif f.name == "body_outline":
            assert len(x) == len(y), f.name
            for u, v in zip(x, y):
                assert (u is None and v is None) or np.array_equal(u, v), f.name
        else:
            assert x == y, f.name


@pytest.mark.parametrize("spatial_sort", [False, True])
def test_add_bodies_makes_what_add_body_makes_to_the_bit(spatial_sort):
    """Bodies one by one, and the same bodies in blocks between single ones (one with an
    outline, one held), give equal descriptions: every array equal in dtype and bits."""
    first, block, area_block = _bodies(1, 3), _bodies(2, 40), _bodies(3, 25)
    area = np.random.default_rng(4).uniform(1e-5, 2e-5, 25)
    square = np.array([[-1e-3, -1e-3], [1e-3, -1e-3], [1e-3, 1e-3], [-1e-3, 1e-3]])

    def singles(b):
        b.add_disc(radius=2e-3, position=(0.5, 0.01), kinematic=True)
        b.add_body(disc_offset=[[0.0, 0.0]], disc_radius=[1e-3], mass=0.2, inertia=1e-7,
                   position=(0.3, 0.3), edges=4, outline=square)

    one = _builder()
    _one_by_one(one, first)
    _one_by_one(one, block)
    singles(one)
    _one_by_one(one, area_block, area=area)
    many = _builder()
    _one_by_one(many, first)
    assert many.add_bodies(**block) == range(3, 43)
    singles(many)
    assert many.add_bodies(**area_block, area=area) == range(45, 70)
    assert one.body_count == many.body_count == 70
    _same(one.finalize(spatial_sort=spatial_sort), many.finalize(spatial_sort=spatial_sort))


def test_add_bodies_takes_one_value_for_all():
    """A single mass, angle, velocity, material ... is every body's."""
    b, one = _builder(), _builder()
    bodies = _bodies(5, 6)
    shared = dict(mass=0.5, inertia=2e-6, angle=0.25, velocity=(0.1, -0.2), spin=0.0, material=1, edges=6)
    b.add_bodies(**{**bodies, **shared})
    _one_by_one(one, {**bodies, **{k: np.array([v] * 6) if np.ndim(v) == 0 else np.tile(v, (6, 1))
                                   for k, v in shared.items()}})
    _same(one.finalize(), b.finalize())


# parameter, a bad value, the words the message must hold
_BAD = [("mass", -1.0, "mass of body"), ("mass", np.nan, "mass of body"), ("inertia", 0.0, "inertia of body"),
        ("angle", np.inf, "angle of body"), ("spin", np.nan, "spin of body"),
        ("material", 2, "material of body"), ("material", -1, "material of body"),
        ("edges", -3, "edges of body"), ("area", 0.0, "area of body"),
        ("position", np.nan, "body_position of body"), ("velocity", np.inf, "body_velocity of body"),
        ("disc_radius", -1e-3, "disc_radius"), ("disc_radius", 0.0, "disc_radius"),
        ("disc_offset", np.nan, "disc_offset")]


@settings(max_examples=60, deadline=None)
@given(case=st.sampled_from(_BAD), where=st.integers(0, 7), before=st.integers(0, 3))
def test_a_bad_value_names_its_parameter_and_body(case, where, before):
    """One bad value among 8 bodies is one ValueError naming the parameter and the body it
    belongs to (counted over the builder), and the builder keeps what it had."""
    name, value, words = case
    b = _builder()
    if before:
        _one_by_one(b, _bodies(6, before))
    bodies = _bodies(7, 8)
    bodies["area"] = np.full(8, 1e-5)
    if name in ("disc_radius", "disc_offset"):
        d = int(np.sum(bodies["disc_count"][:where]))   # the body's first disc
        arr = bodies[name].copy()
        arr[d] = value
        bodies[name] = arr
    else:
        arr = bodies[name].astype(type(value)) if np.ndim(bodies[name]) == 1 else bodies[name].copy()
        arr[where] = value
        bodies[name] = arr
    with pytest.raises(ValueError, match=words) as err:
        b.add_bodies(**bodies)
    assert f"body {before + where}" in str(err.value)
    assert b.body_count == before


@pytest.mark.parametrize("change, words", [
    (dict(disc_count=np.array([1, 0, 2])), "disc_count of body 1"),
    (dict(disc_count=np.array([1, 2])), "must describe the sum of disc_count"),
    (dict(disc_count=np.array([1.5, 1, 1])), "disc_count"),
    (dict(disc_count=np.array([], int)), "at least one body"),
    (dict(mass=np.array([1.0, 1.0])), "one value or one per body"),
    (dict(position=np.zeros((3, 3))), "one pair"),
    (dict(disc_radius="x"), "must be numbers")])
def test_bad_shapes_are_named(change, words):
    """Counts that do not match the discs, a per-body array of the wrong length, a non-number:
    each one ValueError naming it."""
    bodies = dict(disc_offset=np.zeros((4, 2)), disc_radius=np.full(4, 1e-3), disc_count=np.array([1, 2, 1]),
                  mass=1.0, inertia=1e-6, position=np.full((3, 2), 0.5))
    b = _builder()
    with pytest.raises(ValueError, match=words):
        b.add_bodies(**{**bodies, **change})
    assert b.body_count == 0
