"""Bad input to user-facing parameters stops at the boundary with a clear error.

Each case feeds one bad value and checks the error type and that the message names the parameter
and the allowed range (so a user can fix it without reading the code). The apps are run as
subprocesses: a bad flag exits with code 2 before any work, and a file already in ``--out`` is
left exactly as it was (nothing already written is lost).
"""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import taichidem
from taichidem.protocol.biaxial import BiaxialSpec
from taichidem.protocol.servo import WallServo
from taichidem.sample import clump_from_polygon, make_particle, polygon_area, random_polygon
from taichidem.sample.builder import WorldBuilder
from taichidem.sample.packing import SampleSpec
from taichidem.scene.materials import Material
from taichidem.scene.walls import Wall, box_walls

ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
NAN = float("nan")


def _rng():
    return np.random.default_rng(0)


def _one_disc(**finalize):
    b = WorldBuilder(walls=box_walls(0.1, 0.1))
    b.add_disc(radius=0.01, position=(0.05, 0.05))
    return b.finalize(**finalize)


def _disc_at(position, velocity=(0.0, 0.0)):
    b = WorldBuilder(walls=box_walls(0.1, 0.1))
    b.add_disc(radius=0.01, position=position, velocity=velocity)
    return b.finalize()


def _body(**kw):
    """WorldBuilder.add_body of one disc body with the given arguments replaced."""
    args = dict(disc_offset=[[0.0, 0.0]], disc_radius=[0.01], mass=1.0, inertia=1e-4,
                position=(0.05, 0.05))
    args.update(kw)
    return WorldBuilder(walls=box_walls(0.1, 0.1)).add_body(**args)


def _two_discs(distance, r1=0.01, r2=0.01):
    """Two disc bodies whose centres are ``distance`` apart."""
    b = WorldBuilder(walls=box_walls(0.1, 0.1))
    b.add_disc(radius=r1, position=(0.05, 0.05))
    b.add_disc(radius=r2, position=(0.05 + distance, 0.05))
    return b.finalize()


def _clump_on_disc():
    """A hexagon clump (circumscribed radius 10 mm) and a 5 mm disc at its centroid."""
    b = WorldBuilder(walls=box_walls(0.1, 0.1))
    b.add_clump(make_particle(6, 0.01, _rng()), position=(0.05, 0.05))
    b.add_disc(radius=0.005, position=(0.05, 0.05))
    return b.finalize()


def _nan_offset_description():
    import dataclasses
    d = _one_disc()
    return dataclasses.replace(d, disc_offset=np.array([[NAN, 0.0]])).validate()


def _pentagram(radius=0.01):
    k = np.arange(5)
    return np.column_stack([radius * np.cos(math.pi / 2 + 4 * math.pi * k / 5),
                            radius * np.sin(math.pi / 2 + 4 * math.pi * k / 5)])


BOW_TIE = [(0.0, 0.01), (0.02, 0.0), (0.02, 0.02), (0.0, 0.0)]   # positive signed area
SQUARE_CW = [(0.0, 0.0), (0.0, 0.01), (0.01, 0.01), (0.01, 0.0)]
DART = [(0.0, 0.0), (0.02, 0.0), (0.01, 0.005), (0.02, 0.02), (0.0, 0.02)]  # reflex at vertex 2


def _memory_refused_sample():
    from taichidem.protocol.preparation import make_sample
    return make_sample(SampleSpec(element_size=1e-6))


# (id, call, error type, substrings the message must contain: the parameter and the range)
LIBRARY_CASES = [
    ("material-negative-kn", lambda: Material(kn=-1.0), ValueError, ["kn", "-1", "(0, inf]"]),
    ("material-negative-friction", lambda: Material(friction=-0.1), ValueError,
     ["friction", "-0.1", "[0, inf]"]),
    ("material-negative-ks", lambda: Material(ks=-5.0), ValueError, ["ks", "[0, inf]"]),
    ("material-nan-density", lambda: Material(density=NAN), ValueError, ["density", "(0, inf]"]),
    ("wall-zero-kn", lambda: Wall(0.0, kn=0.0), ValueError, ["wall.kn", "(0, inf]"]),
    ("wall-inf-position", lambda: Wall(math.inf), ValueError, ["wall.position", "[-inf, inf]"]),
    ("wall-negative-friction", lambda: Wall(0.0, friction=-1.0), ValueError,
     ["wall.friction", "[0, inf]"]),
    ("box-negative-width", lambda: box_walls(-0.3, 0.6), ValueError, ["width", "(0, inf]"]),
    ("box-negative-kn-lateral", lambda: box_walls(0.3, 0.6, kn_lateral=-1.0), ValueError,
     ["kn_lateral", "(0, inf]"]),
    ("box-zero-kn-platen", lambda: box_walls(0.3, 0.6, kn_platen=0.0), ValueError,
     ["kn_platen", "(0, inf]"]),
    ("walls-swapped", lambda: _one_disc(walls=(Wall(0.1), Wall(0.0), Wall(0.0), Wall(0.1))),
     ValueError, ["left wall", "x=0.1", "right wall"]),
    ("disc-outside-box", lambda: _disc_at((0.5, 0.05)), ValueError,
     ["body_position", "outside the box", "x 0..0.1"]),
    ("disc-nan-velocity", lambda: _disc_at((0.05, 0.05), velocity=(NAN, 0.0)), ValueError,
     ["body_velocity", "finite"]),
    ("damping-one", lambda: _one_disc(local_damping=1.0), ValueError,
     ["local_damping", "[0, 1)"]),
    ("sample-porosity-above-1", lambda: SampleSpec(porosity=1.2), ValueError,
     ["porosity", "1.2", "(0, 1)"]),
    ("sample-porosity-zero", lambda: SampleSpec(porosity=0.0), ValueError, ["porosity", "(0, 1)"]),
    ("sample-edges-2", lambda: SampleSpec(edges=2), ValueError, ["edges", "0", ">= 3"]),
    ("sample-element-size-too-big", lambda: SampleSpec(element_size=0.05), ValueError,
     ["element_size", "0.05", "(0, 0.01]"]),
    ("sample-box-smaller-than-particle", lambda: SampleSpec(width=0.015, height=0.6), ValueError,
     ["width=0.015", "diameter_max=0.02"]),
    ("sample-diameters-swapped", lambda: SampleSpec(diameter_min=0.02, diameter_max=0.01),
     ValueError, ["diameter_max", "[0.02, inf]"]),
    ("sample-negative-seed", lambda: SampleSpec(seed=-1), ValueError, ["seed", "[0, inf]"]),
    ("sample-safety-above-1", lambda: SampleSpec(safety=2.0), ValueError, ["safety", "(0, 1]"]),
    ("sample-negative-growth-friction", lambda: SampleSpec(growth_friction=-0.1), ValueError,
     ["growth_friction", "[0, inf]"]),
    ("sample-negative-wall-kn", lambda: SampleSpec(wall_kn_lateral=-1.0), ValueError,
     ["wall_kn_lateral", "(0, inf]"]),
    ("sample-material-not-material", lambda: SampleSpec(material="steel"), ValueError,
     ["material", "Material"]),
    ("biaxial-negative-strain-rate", lambda: BiaxialSpec(strain_rate=-1.0), ValueError,
     ["strain_rate", "(0, 100]"]),
    ("biaxial-max-strain-2", lambda: BiaxialSpec(max_strain=2.0), ValueError,
     ["max_strain", "(0, 0.5]"]),
    ("biaxial-gain-1.5", lambda: BiaxialSpec(gain_factor=1.5), ValueError,
     ["gain_factor", "(0, 1)"]),
    ("biaxial-servo-interval-0", lambda: BiaxialSpec(servo_interval=0), ValueError,
     ["servo_interval", "[1, inf]"]),
    ("servo-gain-1.5", lambda: WallServo(target_stress=8e5, gain_factor=1.5, velocity_max=0.2),
     ValueError, ["gain_factor", "0 < gain_factor < 1"]),
    ("servo-zero-velocity-cap", lambda: WallServo(target_stress=8e5, velocity_max=0.0), ValueError,
     ["velocity_max", "(0, inf"]),
    ("polygon-n-2", lambda: random_polygon(2, 0.01, _rng()), ValueError, ["n (polygon vertex count)", "[3, inf]"]),
    ("polygon-negative-radius", lambda: random_polygon(4, -0.01, _rng()), ValueError,
     ["radius", "(0, inf"]),
    ("particle-edges-2", lambda: make_particle(2, 0.01, _rng()), ValueError,
     ["edges", "0", ">= 3"]),
    ("particle-element-too-big", lambda: make_particle(4, 0.01, _rng(), h=1.0), ValueError,
     ["h (element size)", "(0, "]),
    ("builder-material-index", lambda: WorldBuilder(walls=box_walls(0.1, 0.1)).add_disc(
        radius=0.01, position=(0.05, 0.05), material=3), ValueError, ["material=3", "[0, 0]"]),
    ("init-arch-tpu", lambda: taichidem.init(arch="tpu"), ValueError,
     ["arch", "tpu", "cpu, cuda, vulkan, gpu"]),
    ("init-precision-f16", lambda: taichidem.init(precision="f16"), ValueError,
     ["precision", "f64, f32"]),
    # ---- issue 13: limits from the machine ----
    ("init-threads-100000", lambda: taichidem.init(threads=100000), ValueError,
     ["threads=100000", f"[1, {4 * (os.cpu_count() or 1)}]", "4 x the"]),
    ("init-threads-float", lambda: taichidem.init(threads=2.5), ValueError, ["threads=2.5", "integer"]),
    ("sample-memory-h-1e-6", _memory_refused_sample, ValueError,
     ["element_size=1e-06", "needs about", "GiB", "more than the", "memory available"]),
    # ---- issue 13: limits from the physics and the mesher ----
    ("sample-porosity-0.01", lambda: SampleSpec(porosity=0.01), ValueError,
     ["porosity=0.01", "below what random packing reaches", "[0.12, 1)"]),
    ("sample-porosity-0.11", lambda: SampleSpec(porosity=0.11), ValueError,
     ["porosity=0.11", "[0.12, 1)"]),
    ("sample-box-holds-no-particle", lambda: SampleSpec(width=0.02, height=0.02, porosity=0.5),
     ValueError, ["porosity=0.5", "smaller than one particle", "diameter_max=0.02"]),
    ("sample-edges-65", lambda: SampleSpec(edges=65), ValueError, ["edges=65", ">= 3 and <= 64"]),
    ("sample-edges-100000", lambda: SampleSpec(edges=100000), ValueError,
     ["edges=100000", ">= 3 and <= 64"]),
    ("sample-edges-bool", lambda: SampleSpec(edges=True), ValueError, ["edges=True", "0 (discs)"]),
    ("sample-element-size-above-d-min", lambda: SampleSpec(element_size=0.011), ValueError,
     ["element_size=0.011", "(0, 0.01]"]),
    ("particle-edges-65", lambda: make_particle(65, 0.01, _rng()), ValueError,
     ["edges", ">= 3 and <= 64", "65"]),
    # ---- issue 13: polygons simple, convex, counter-clockwise ----
    ("polygon-bow-tie-area", lambda: polygon_area(BOW_TIE), ValueError,
     ["polygon must be simple", "edges 0 and 2", "cross"]),
    ("polygon-bow-tie-clump", lambda: clump_from_polygon(
        [(0.0, 0.0), (0.01, 0.01), (0.01, 0.0), (0.0, 0.01)]), ValueError,
     ["polygon must be simple", "cross"]),
    ("polygon-pentagram-clump", lambda: clump_from_polygon(_pentagram()), ValueError,
     ["polygon must be simple", "a bow-tie or a star"]),
    ("polygon-clockwise", lambda: clump_from_polygon(SQUARE_CW), ValueError,
     ["counter-clockwise", "reverse the vertex order"]),
    ("polygon-reflex", lambda: clump_from_polygon(DART), ValueError,
     ["must be convex", "vertex 2"]),
    ("polygon-repeated-vertex", lambda: clump_from_polygon(
        [(0.0, 0.0), (0.01, 0.0), (0.01, 0.0), (0.01, 0.01), (0.0, 0.01)]), ValueError,
     ["repeated vertices"]),
    ("polygon-nan", lambda: polygon_area([(0.0, 0.0), (NAN, 0.0), (0.0, 1.0)]), ValueError,
     ["polygon", "finite coordinates"]),
    # ---- issue 13: state given through the builder ----
    ("builder-nan-offset", lambda: _body(disc_offset=[[NAN, 0.0]]), ValueError,
     ["disc_offset of disc 0", "finite"]),
    ("builder-inf-offset", lambda: _body(disc_offset=[[0.0, 0.0], [math.inf, 0.0]],
                                         disc_radius=[0.01, 0.01]), ValueError,
     ["disc_offset of disc 1", "finite"]),
    ("builder-offset-shape", lambda: _body(disc_offset=[[0.0, 0.0, 0.0]]), ValueError,
     ["disc_offset", "shapes (k, 2) and (k,)"]),
    ("builder-offset-radius-count", lambda: _body(disc_offset=[[0.0, 0.0], [0.01, 0.0]]),
     ValueError, ["same k >= 1 discs"]),
    ("builder-negative-radius", lambda: _body(disc_radius=[-0.01]), ValueError,
     ["disc_radius[0]=-0.01", "(0, inf]"]),
    ("builder-nan-radius", lambda: _body(disc_radius=[NAN]), ValueError,
     ["disc_radius[0]=nan", "(0, inf]"]),
    ("builder-inf-radius", lambda: _body(disc_offset=[[0.0, 0.0], [0.01, 0.0]],
                                         disc_radius=[0.01, math.inf]), ValueError,
     ["disc_radius[1]=inf", "(0, inf]"]),
    ("builder-nan-position", lambda: _body(position=(NAN, 0.05)), ValueError,
     ["position=(nan, 0.05)", "body_position of body 0", "two finite numbers"]),
    ("builder-3d-position", lambda: _body(position=(0.05, 0.05, 0.0)), ValueError,
     ["position=", "two finite numbers (x, y) [m]"]),
    ("builder-inf-velocity", lambda: _body(velocity=(math.inf, 0.0)), ValueError,
     ["velocity=(inf, 0.0)", "two finite numbers (x, y) [m/s]"]),
    ("builder-nan-angle", lambda: _body(angle=NAN), ValueError, ["angle=nan", "[-inf, inf]"]),
    ("builder-inf-spin", lambda: WorldBuilder(walls=box_walls(0.1, 0.1)).add_disc(
        radius=0.01, position=(0.05, 0.05), spin=math.inf), ValueError, ["spin=inf", "[-inf, inf]"]),
    ("builder-negative-mass", lambda: _body(mass=-1.0), ValueError, ["mass=-1.0", "(0, inf]"]),
    ("builder-negative-edges", lambda: _body(edges=-1), ValueError, ["edges=-1", "[0, inf]"]),
    ("builder-zero-area", lambda: _body(area=0.0), ValueError, ["area=0.0", "(0, inf]"]),
    ("builder-float-material", lambda: _body(material=0.5), ValueError, ["material=0.5", "[0, 0]"]),
    ("builder-negative-density", lambda: WorldBuilder(walls=box_walls(0.1, 0.1)).add_disc(
        radius=0.01, position=(0.05, 0.05), density=-1.0), ValueError, ["density=-1.0", "(0, inf]"]),
    ("builder-clump-not-a-clump", lambda: WorldBuilder(walls=box_walls(0.1, 0.1)).add_clump(
        "hexagon", position=(0.05, 0.05)), ValueError, ["clump=str", "taichidem Clump"]),
    ("builder-start-scale-0", lambda: _one_disc(start_scale=0.0), ValueError,
     ["start_scale=0.0", "(0, 1]"]),
    # ---- issue 13: initial overlaps and descriptions ----
    ("overlap-60-percent", lambda: _two_discs(0.014), ValueError,
     ["bodies 0 and 1 overlap by 0.006 m", "0.6 of the smaller body's bounding radius", "at most 0.5"]),
    ("overlap-small-disc-inside", lambda: _two_discs(0.0075, r2=0.004), ValueError,
     ["bodies 0 and 1", "at most 0.5"]),
    ("overlap-disc-in-clump", _clump_on_disc, ValueError, ["bodies 0 and 1", "at most 0.5"]),
    ("description-nan-offset", _nan_offset_description, ValueError,
     ["disc_offset of disc 0", "finite"]),
]


@pytest.mark.parametrize("call, error, words", [c[1:] for c in LIBRARY_CASES],
                         ids=[c[0] for c in LIBRARY_CASES])
def test_library_rejects_bad_value(call, error, words):
    """A bad parameter raises the documented error type; its message names the parameter and
    the allowed range (each listed word appears verbatim)."""
    with pytest.raises(error) as info:
        call()
    msg = str(info.value)
    for w in words:
        assert w in msg, f"{w!r} not in message {msg!r}"


@pytest.fixture(scope="module")
def lone_disc_world():
    """One disc resting on the bottom wall (the smallest world: compiles in about a second)."""
    from taichidem.engine import Simulation
    b = WorldBuilder(walls=box_walls(0.1, 0.1))
    b.add_disc(radius=0.01, position=(0.05, 0.0099))
    sim = Simulation(b.finalize())
    world = sim.world
    yield world, sim
    sim.destroy()


@pytest.mark.slow
@pytest.mark.parametrize("kw, words", [
    (dict(dt=0.0), ["dt=0", "(0, inf]"]),
    (dict(dt=-1e-6), ["dt=-1e-06", "(0, inf]"]),
    (dict(dt=1.0), ["dt=1", "exceeds the critical time step", "allow_unstable_dt"]),
    (dict(safety=1.5), ["safety=1.5", "(0, 1]"]),
    (dict(skin=-0.001), ["skin=-0.001", "(0, inf]"]),
], ids=["dt-zero", "dt-negative", "dt-above-critical", "safety-above-1", "skin-negative"])
def test_simulation_rejects_bad_time_step(lone_disc_world, kw, words):
    """Simulation refuses dt <= 0, dt above the critical step (unless allow_unstable_dt), a safety
    factor outside (0, 1] and a negative skin, with a ValueError naming the value and range."""
    from taichidem.engine import Simulation
    world, _ = lone_disc_world
    with pytest.raises(ValueError) as info:
        Simulation(world.desc, **kw)
    for w in words:
        assert w in str(info.value), f"{w!r} not in {str(info.value)!r}"


def test_dt_above_critical_allowed_explicitly(lone_disc_world):
    """allow_unstable_dt=True overrides the refusal (the stability study needs it): dt is used
    as given."""
    from taichidem.engine import Simulation
    world, sim = lone_disc_world
    s2 = Simulation(world.desc, dt=2 * sim.dt_critical, allow_unstable_dt=True)
    assert s2.dt == 2 * sim.dt_critical
    s2.destroy()


def _state_of(world, **changes):
    """The world's settable state with some fields replaced."""
    st = {k: v for k, v in world.state().items() if k in world.STATE_FIELDS}
    st.update(changes)
    return st


# (id, call(world, sim), words): state set through the API after construction
STATE_CASES = [
    ("dt-setter-negative", lambda w, s: setattr(s, "dt", -1e-6), ["dt=-1e-06", "(0, inf]"]),
    ("dt-setter-zero", lambda w, s: setattr(s, "dt", 0.0), ["dt=0.0", "(0, inf]"]),
    ("dt-setter-nan", lambda w, s: setattr(s, "dt", NAN), ["dt=nan", "a number in (0, inf]"]),
    ("dt-setter-inf", lambda w, s: setattr(s, "dt", math.inf), ["dt=inf", "a number in (0, inf]"]),
    ("dt-setter-text", lambda w, s: setattr(s, "dt", "1e-6"), ["dt='1e-6'", "a number"]),
    ("run-negative", lambda w, s: s.run(-5), ["steps=-5", "[0, inf]"]),
    ("run-float", lambda w, s: s.run(2.5), ["steps=2.5", "an integer in [0, inf]"]),
    ("run-whole-float", lambda w, s: s.run(10.0), ["steps=10.0", "an integer"]),
    ("run-bool", lambda w, s: s.run(True), ["steps=True", "an integer"]),
    ("wall-velocity-nan", lambda w, s: s.set_wall_velocity([NAN, 0.0, 0.0, 0.0]),
     ["wall velocity", "4 finite values [m/s]"]),
    ("wall-velocity-inf", lambda w, s: s.set_wall_velocity([0.0, 0.0, math.inf, 0.0]),
     ["wall velocity", "4 finite values [m/s]"]),
    ("wall-velocity-three", lambda w, s: s.set_wall_velocity([0.0, 0.0, 0.0]),
     ["wall velocity", "4 finite values"]),
    ("run-wall-velocity-nan", lambda w, s: s.run(1, wall_velocity=[0.0, NAN, 0.0, 0.0]),
     ["wall velocity", "4 finite values"]),
    ("set-state-nan-position", lambda w, s: w.set_state(_state_of(w, body_position=np.array([[NAN, 0.05]]))),
     ["body_position", "non-finite", "must be finite"]),
    ("set-state-inf-velocity", lambda w, s: w.set_state({"body_velocity": np.array([[math.inf, 0.0]])}),
     ["body_velocity", "non-finite"]),
    ("set-state-nan-wall", lambda w, s: w.set_state({"wall_position": np.array([0.0, NAN, 0.0, 0.1])}),
     ["wall_position", "non-finite"]),
    ("set-state-walls-inverted-x", lambda w, s: w.set_state({"wall_position": np.array([0.1, 0.0, 0.0, 0.1])}),
     ["wall_position", "left < right"]),
    ("set-state-walls-inverted-y", lambda w, s: w.set_state({"wall_position": np.array([0.0, 0.1, 0.1, 0.0])}),
     ["wall_position", "bottom < top"]),
    ("set-state-wrong-size", lambda w, s: w.set_state({"body_angle": np.zeros(3)}),
     ["body_angle", "wrong sizes", "expected [1]"]),
    ("set-state-unknown-field", lambda w, s: w.set_state({"body_colour": np.zeros(1)}),
     ["unknown fields", "body_colour", "allowed"]),
    ("set-disc-radius-negative", lambda w, s: w.set_disc_radius(np.array([-0.01])),
     ["set_disc_radius", "positive finite"]),
    ("set-disc-radius-nan-offset", lambda w, s: w.set_disc_radius(np.array([0.01]), np.array([[NAN, 0.0]])),
     ["set_disc_radius", "offset", "finite"]),
    ("wall-control-interval-0", lambda w, s: s.set_wall_control(
        __import__("taichidem.engine", fromlist=["WallControl"]).WallControl(interval=0)),
     ["WallControl.interval=0", "[1, inf]"]),
]


@pytest.fixture(scope="module")
def api_world():
    """One disc on the bottom wall, its own Simulation."""
    from taichidem.engine import Simulation
    sim = Simulation(_disc_at((0.05, 0.0099)))
    world = sim.world
    sim.run(3)
    yield world, sim
    sim.destroy()


@pytest.mark.slow
@pytest.mark.parametrize("call, words", [c[1:] for c in STATE_CASES], ids=[c[0] for c in STATE_CASES])
def test_state_set_through_the_api_is_validated(api_world, call, words):
    """A bad time step, step count, wall velocity or state given to a live Simulation or its World
    raises ValueError naming the value and what is allowed, and changes nothing: the state,
    dt and step count after the refusal are bitwise those before it."""
    world, sim = api_world
    before, dt, steps = world.state(), sim.dt, sim.step_count
    with pytest.raises(ValueError) as info:
        call(world, sim)
    for w in words:
        assert w in str(info.value), f"{w!r} not in {str(info.value)!r}"
    after = world.state()
    assert sim.dt == dt and sim.step_count == steps
    for key in before:
        assert np.array_equal(before[key], after[key]), key


@pytest.mark.parametrize("kw, words", [
    (dict(steps=-1), ["steps=-1", "[0, inf]"]),
    (dict(duration=NAN), ["duration=nan", "[0, inf]"]),
    (dict(duration=-1.0), ["duration=-1.0", "[0, inf]"]),
    (dict(steps=5, duration=1.0), ["give steps or duration"]),
    (dict(), ["give steps or duration"]),
], ids=["steps-negative", "duration-nan", "duration-negative", "both", "neither"])
def test_simulation_run_rejects_bad_length(kw, words):
    """Simulation.run refuses a negative step count, a NaN or negative duration, and both or
    neither given, before any step."""
    from taichidem.engine.simulation import Simulation
    with Simulation(_disc_at((0.05, 0.0099))) as sim:
        with pytest.raises(ValueError) as info:
            sim.run(**kw)
        for w in words:
            assert w in str(info.value), f"{w!r} not in {str(info.value)!r}"
        assert sim.step_count == 0


def test_sample_refused_when_memory_is_short(monkeypatch):
    """make_sample refuses, before drawing anything, a spec whose estimated memory exceeds what
    the machine has free (here a 1 MiB machine for the paper's 28 MB sample), naming both."""
    from taichidem.protocol.preparation import make_sample
    from taichidem.sample import packing
    spec = SampleSpec(edges=6)
    need = packing.estimate_memory(spec)
    assert 10e6 < need < 100e6   # the paper's hexagon sample: 23k discs in a 32k-disc slot
    monkeypatch.setattr(packing, "available_memory", lambda: 2 ** 20)
    drawn = []
    monkeypatch.setattr(packing, "draw_shapes", lambda *a, **k: drawn.append(1))
    with pytest.raises(ValueError) as info:
        make_sample(spec)
    assert "more than the 0.000977 GiB of memory available" in str(info.value)
    assert f"{need / 2 ** 30:.3g} GiB" in str(info.value) and not drawn


def test_overlap_limit_counts_only_other_bodies():
    """A clump's own discs overlap each other by design and are accepted; two bodies at 40 %
    of the radius (below MAX_INITIAL_OVERLAP) are accepted; at 60 % refused (LIBRARY_CASES)."""
    from taichidem.scene.description import MAX_INITIAL_OVERLAP
    b = WorldBuilder(walls=box_walls(0.1, 0.1))
    clump = make_particle(6, 0.01, _rng(), h=0.002)
    assert clump.disc_count > 20   # discs of one clump overlap their neighbours
    b.add_clump(clump, position=(0.05, 0.05))
    b.finalize().validate()
    assert MAX_INITIAL_OVERLAP == 0.5
    _two_discs(0.016).validate()   # overlap 0.004 m = 0.4 r
    with pytest.raises(ValueError):
        _two_discs(0.0139)


# ---- apps as subprocesses -------------------------------------------------------------------
def run_app(app, *args, timeout=120):
    return subprocess.run([sys.executable, "-m", f"taichidem.apps.{app}", *args],
                          capture_output=True, text=True, timeout=timeout, env=ENV)


@pytest.mark.parametrize("args, words", [
    (["--edges", "2"], ["--edges", ">= 3"]),
    (["--edges", "65"], ["--edges", "<= 64"]),
    (["--strain-rate", "-1"], ["--strain-rate", "(0.0, 100.0]"]),
    (["--max-strain", "2"], ["--max-strain", "(0.0, 0.5]"]),
    (["--seed", "-1"], ["--seed", "[0, inf]"]),
    (["--element-size", "0.5"], ["--element-size", "(0.0, 0.01]"]),
    (["--threads", "0"], ["--threads", "[1, inf]"]),
    (["--growth-friction", "-0.5"], ["--growth-friction", "[0.0, 10.0]"]),
    (["--servo-interval", "0"], ["--servo-interval", "[1, 1000]"]),
    (["--bogus"], ["unrecognized arguments", "--bogus"]),
], ids=["edges-2", "edges-65", "strain-rate-negative", "max-strain-2", "seed-negative", "element-size-big",
        "threads-0", "growth-friction-negative", "servo-interval-0", "unknown-flag"])
def test_biaxial_app_bad_flag_keeps_existing_output(tmp_path, args, words):
    """A bad flag of the biaxial app exits with code 2 and a message naming the flag and its
    range, before any work: files already in --out are untouched (same bytes and mtime) and
    nothing new is written there."""
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "summary.json"
    keep.write_text('{"samples": ["from an earlier run"]}')
    stat0 = keep.stat()
    res = run_app("biaxial", *args, "--out", str(out), "--quiet")
    assert res.returncode == 2, res.stderr[-2000:]
    for w in words:
        assert w in res.stderr, f"{w!r} not in {res.stderr!r}"
    assert keep.read_text() == '{"samples": ["from an earlier run"]}'
    assert keep.stat().st_mtime_ns == stat0.st_mtime_ns
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


@pytest.mark.parametrize("args, words", [
    (["--cases", "no_such_case"], ["--cases", "no_such_case", "walls_100x"]),
    (["--safety", "5"], ["--safety", "(0, 4]"]),
    (["--safety", "abc"], ["--safety", "not a number"]),
    (["--workers", "0"], ["--workers", "[1, inf]"]),
], ids=["unknown-case", "safety-5", "safety-text", "workers-0"])
def test_stability_app_bad_flag_keeps_existing_output(tmp_path, args, words):
    """A bad flag of the stability app exits with code 2 naming the flag and the allowed values;
    an existing table at --out is left as it was."""
    table = tmp_path / "stability.md"
    table.write_text("old table\n")
    res = run_app("stability", *args, "--out", str(table))
    assert res.returncode == 2, res.stderr[-2000:]
    for w in words:
        assert w in res.stderr, f"{w!r} not in {res.stderr!r}"
    assert table.read_text() == "old table\n"


def _blocker(tmp_path):
    """A regular file to put output paths under (a path no folder can be made at)."""
    f = tmp_path / "a-file"
    f.write_text("earlier content\n")
    return f


def _damaged_summary(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text('{"meta": {}, "samples": [')
    return run


def _damaged_study(tmp_path):
    out = tmp_path / "acc"
    out.mkdir()
    (out / "study.pkl").write_bytes(b"\x80\x04not a pickle")
    return out


# (id, app, arguments given tmp_path, path the message must name, words)
OUTPUT_CASES = [
    ("biaxial-out-under-file", "biaxial", lambda t: ["--out", _blocker(t) / "run", "--preset", "tiny"],
     lambda t: t / "a-file" / "run", ["is a file, not a folder"]),
    ("samples-out-under-file", "samples", lambda t: ["--out", _blocker(t) / "s", "--preset", "tiny"],
     lambda t: t / "a-file" / "s", ["is a file, not a folder"]),
    ("samples-figure-under-file", "samples",
     lambda t: ["--out", t / "s", "--figure", _blocker(t) / "f.png", "--preset", "tiny"],
     lambda t: t / "a-file" / "f.png", ["--figure", "is a file, not a folder"]),
    ("gallery-out-under-file", "gallery", lambda t: ["--out", _blocker(t) / "g.png", "--preset", "tiny"],
     lambda t: t / "a-file" / "g.png", ["is a file, not a folder"]),
    ("gallery-out-is-folder", "gallery", lambda t: ["--out", t, "--preset", "tiny"],
     lambda t: t, ["is a folder, not a file"]),
    ("seeds-json-under-file", "seeds", lambda t: [t, "--json", _blocker(t) / "x.json"],
     lambda t: t / "a-file" / "x.json", ["--json", "is a file, not a folder"]),
    ("seeds-damaged-summary", "seeds", lambda t: [_damaged_summary(t)],
     lambda t: t / "run" / "summary.json", ["is damaged", "not JSON"]),
    ("seeds-missing-summary", "seeds", lambda t: [t],
     lambda t: t / "summary.json", ["no summary.json"]),
    ("stability-out-under-file", "stability",
     lambda t: ["--cases", "walls_100x", "--quick", "--no-factor", "--out", _blocker(t) / "s.md"],
     lambda t: t / "a-file" / "s.md", ["is a file, not a folder"]),
    ("shapes-figure-out-under-file", "shapes_figure", lambda t: ["--out", _blocker(t) / "f3.png"],
     lambda t: t / "a-file" / "f3.png", ["is a file, not a folder"]),
    ("shapes-figure-out-not-png", "shapes_figure", lambda t: ["--out", t / "figdir"],
     lambda t: t / "figdir", ["--out", "ending in .png"]),
    ("accuracy-out-under-file", "accuracy", lambda t: ["--quick", "--out", _blocker(t) / "acc"],
     lambda t: t / "a-file" / "acc", ["is a file, not a folder"]),
    ("accuracy-replot-damaged", "accuracy", lambda t: ["--replot", "--out", _damaged_study(t)],
     lambda t: t / "acc" / "study.pkl", ["is damaged", "run the study again"]),
    ("accuracy-replot-missing", "accuracy", lambda t: ["--replot", "--out", t],
     lambda t: t / "study.pkl", ["is missing"]),
    ("accuracy-add-missing", "accuracy", lambda t: ["--add", "paper-box", "--out", t],
     lambda t: t / "study.pkl", ["--add", "is missing"]),
    ("accuracy-add-damaged", "accuracy", lambda t: ["--add", "representation", "--out", _damaged_study(t)],
     lambda t: t / "acc" / "study.pkl", ["is damaged", "run the study again"]),
    ("interactive-out-under-file", "interactive", lambda t: ["--out", _blocker(t) / "live"],
     lambda t: t / "a-file" / "live", ["is a file, not a folder"]),
]


@pytest.mark.parametrize("app, args, named, words", [c[1:] for c in OUTPUT_CASES],
                         ids=[c[0] for c in OUTPUT_CASES])
def test_app_output_error_is_one_line(tmp_path, app, args, named, words):
    """Every app refuses an output it cannot write, or a damaged input file, before any work:
    exit code 2, exactly one line ``error: ...`` on stderr naming the path and what is wrong,
    no traceback; files already there are untouched."""
    argv = [str(a) for a in args(tmp_path)]
    blocker = tmp_path / "a-file"
    res = run_app(app, *argv, timeout=120)
    assert res.returncode == 2, res.stdout[-1000:] + res.stderr[-2000:]
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert str(named(tmp_path)) in lines[0], lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    if blocker.exists():
        assert blocker.read_text() == "earlier content\n"


def test_bench_bad_thread_count_is_a_usage_error():
    """The benchmark refuses a thread count above 4 x the cores as its other flags: the usage
    line and one error line naming the value and the range, exit code 2, no traceback."""
    r = subprocess.run([sys.executable, "-m", "taichidem.bench", "--threads", "100000"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert "threads=100000" in lines[-1] and "4 x the" in lines[-1]
    assert "Traceback" not in r.stderr


def test_bench_on_a_gpu_that_is_not_there_says_so():
    """``--arch cuda`` runs on CUDA, or, where Taichi finds no CUDA device (it would fall back to
    the CPU), is one error line naming the arch, exit code 2: never CPU figures under a GPU
    request."""
    r = subprocess.run([sys.executable, "-m", "taichidem.bench", "--arch", "cuda", "--sizes", "200",
                        "--no-clumps", "--mode", "parallel", "--repeats", "1", "--steps", "20",
                        "--no-startup", "--json"], capture_output=True, text=True, timeout=300)
    if r.returncode == 0:
        import json
        assert json.loads(r.stdout)["backend"] == "cuda"
    else:
        assert r.returncode == 2, r.stderr
        assert "arch='cuda'" in r.stderr.strip().splitlines()[-1] and "no cuda device" in r.stderr
        assert "Traceback" not in r.stderr


@pytest.mark.parametrize("kw, words", [
    (dict(bodies=[0.7], velocity=(0.1, 0.0)), ["bodies [0.7]", "integer body indices"]),
    (dict(bodies=[1], velocity=(0.1, 0.0)), ["bodies [1]", "out of range [0, 0]"]),
    (dict(bodies=[0], velocity=(NAN, 0.0)), ["velocity", "finite"]),
    (dict(bodies=[0], velocity=(0.1, 0.0, 0.2)), ["velocity", "(k, 2) or (2,)"]),
    (dict(bodies=[0], spin=[1.0, 2.0]), ["spin", "(k,) or a scalar"]),
], ids=["fractional-index", "out-of-range", "nan-velocity", "velocity-shape", "spin-shape"])
def test_set_body_motion_refuses_what_it_cannot_mean(kw, words):
    """set_body_motion takes integer body indices and finite values of the bodies' shape: a
    fractional index (0.7 is not body 0), a NaN or a wrong shape is one ValueError naming it, and
    the state is unchanged."""
    import taichidem as td
    with td.Simulation(_disc_at((0.05, 0.0099))) as sim:
        before = sim.world.state()
        bodies = kw.pop("bodies")
        with pytest.raises(ValueError) as info:
            sim.set_body_motion(bodies, **kw)
        for w in words:
            assert w in str(info.value), f"{w!r} not in {str(info.value)!r}"
        after = sim.world.state()
        for key in before:
            np.testing.assert_array_equal(after[key], before[key])
