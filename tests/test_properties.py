"""Property-based tests (Hypothesis) of bad input: whatever value a user gives, the answer is
the value accepted as meant or one clear error naming it - never another exception, never a
NaN state from a scene that was accepted."""
import argparse
import contextlib
import io
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import taichidem as td
from taichidem.apps.biaxial import build_parser
from taichidem.apps.cli import ranged, seed_list

build_parser()  # its imports happen here, not inside the first example's captured stderr

SEED_TEXT = st.text(alphabet="0123456789-, x", max_size=16)


@given(SEED_TEXT)
@settings(max_examples=300, deadline=None)
def test_seed_lists_are_what_they_say_or_refused(text):
    """--seeds: the seeds the text spells (each range expanded, each seed once, at most 10,000,
    all >= 0) or an ArgumentTypeError naming --seeds."""
    try:
        seeds = seed_list(text)
    except argparse.ArgumentTypeError as exc:
        assert "--seeds" in str(exc)
        return
    assert 1 <= len(seeds) <= 10_000 and len(set(seeds)) == len(seeds) and min(seeds) >= 0
    spelled = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        spelled += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    assert seeds == spelled


@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=8)),
       st.floats(-1e6, 1e6), st.floats(0, 1e6), st.booleans())
@settings(deadline=None)
def test_ranged_flags_accept_only_finite_values_in_range(text, low, width, low_open):
    """A range-checked flag returns a finite float inside its range, or an ArgumentTypeError
    naming the flag (NaN, infinities, words and values outside all refused)."""
    parse = ranged("--knob", low, low + width, low_open=low_open)
    try:
        v = parse(text)
    except argparse.ArgumentTypeError as exc:
        assert str(exc).startswith("--knob")
        return
    assert math.isfinite(v) and (v > low if low_open else v >= low) and v <= low + width


FLAGS = ["--strain-rate", "--max-strain", "--element-size", "--confining-stress", "--servo-interval",
         "--workers", "--threads", "--seed", "--edges", "--frames"]


@given(st.sampled_from(FLAGS), st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10**12, 10**12).map(str),
    st.text(alphabet="0123456789.-e+naif", max_size=10)))
@example("--strain-rate", "--e")   # found by Hypothesis: a value that is itself an option
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_biaxial_flags_are_parsed_or_refused_in_one_line(flag, value):
    """The biaxial app's parser takes any value of its numeric flags either as a valid setting
    or refuses it with exit code 2 and one line naming the flag (no traceback); a value that is
    itself an option (``--e``: an abbreviation of --edges and --element-size) is named instead,
    as argparse reads it as one."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            args = build_parser().parse_args([flag, value])
    except SystemExit as exc:
        assert exc.code == 2
        lines = err.getvalue().strip().splitlines()
        named = flag in lines[0] or (value.startswith("--") and value in lines[0])
        assert len(lines) == 1 and lines[0].startswith("error: ") and named, lines
        return
    got = getattr(args, flag[2:].replace("-", "_"))
    got = got[0] if isinstance(got, list) else got
    assert isinstance(got, (int, float)) and math.isfinite(got)


FINITE = st.floats(-1e3, 1e3, allow_nan=False)
ANY = st.one_of(FINITE, st.sampled_from([float("nan"), float("inf"), -float("inf"), 0.0, -1e-3]))


@pytest.mark.slow
@given(st.lists(st.tuples(st.floats(1e-3, 2e-2) | ANY,
                          st.tuples(st.floats(0.0, 0.2), st.floats(0.0, 0.2)) | st.tuples(ANY, ANY),
                          st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)) | st.tuples(ANY, ANY)),
                min_size=1, max_size=5))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_random_scenes_run_finite_or_are_refused(discs):
    """A scene of a few discs with any radius, position and velocity: refused with a ValueError
    (a non-positive or non-finite value, a disc outside the box or overlapping another) or
    accepted - and an accepted scene steps with every position and velocity finite."""
    b = td.WorldBuilder(materials=[td.Material(density=2650.0, kn=1e6, ks=1e6, friction=0.5)],
                        walls=td.box_walls(0.2, 0.2))
    try:
        for radius, position, velocity in discs:
            b.add_disc(radius=radius, position=position, velocity=velocity)
        desc = b.finalize(gravity=(0.0, -9.81))
        sim = td.Simulation(desc)   # refuses, e.g., a radius too small for the box's contact grid
    except ValueError as exc:
        assert str(exc)
        return
    with sim:
        sim.run(200)
        bodies = sim.bodies()
        assert np.all(np.isfinite(bodies.position)) and np.all(np.isfinite(bodies.velocity))


@pytest.mark.parametrize("bodies", [[0.5], [True], ["0"], [[0]], [-1], [10]])
def test_set_body_motion_indices_by_example(bodies):
    """The body indices of set_body_motion: only integers of the scene (a few pointed examples
    beside the Hypothesis cases above)."""
    b = td.WorldBuilder(materials=[td.Material()], walls=td.box_walls(0.2, 0.2))
    b.add_disc(radius=0.01, position=(0.1, 0.1))
    with td.Simulation(b.finalize()) as sim, pytest.raises(ValueError, match="bodies"):
        sim.set_body_motion(bodies, velocity=(0.0, 0.0))


def test_a_radius_too_small_for_its_box_is_refused_before_any_field():
    """The case Hypothesis found: one disc of radius 1e-70 m in a 0.2 m box asks for a contact
    grid of ~1e138 cells; it is one ValueError naming disc_radius, and Taichi is still usable."""
    b = td.WorldBuilder(materials=[td.Material()], walls=td.box_walls(0.2, 0.2))
    b.add_disc(radius=1e-70, position=(0.1, 0.07))
    with pytest.raises(ValueError, match="disc_radius"):
        td.Simulation(b.finalize())
    ok = td.WorldBuilder(materials=[td.Material()], walls=td.box_walls(0.2, 0.2))
    ok.add_disc(radius=0.01, position=(0.1, 0.1))
    with td.Simulation(ok.finalize()) as sim:
        sim.run(5)
