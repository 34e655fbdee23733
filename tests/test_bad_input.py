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
from taichidem import build as shapes
from taichidem.protocol.biaxial import BiaxialSpec
from taichidem.build.packing import SampleSpec
from taichidem.scene.materials import Material
from taichidem.scene.walls import Wall, box_walls
from taichidem.build.builder import WorldBuilder
from taichidem.protocol.servo import WallServo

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
     ["element_size", "0.05", "(0, 0.02]"]),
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
    ("polygon-n-2", lambda: shapes.random_polygon(2, 0.01, _rng()), ValueError, ["n (polygon vertex count)", "[3, inf]"]),
    ("polygon-negative-radius", lambda: shapes.random_polygon(4, -0.01, _rng()), ValueError,
     ["radius", "(0, inf"]),
    ("particle-edges-2", lambda: shapes.make_particle(2, 0.01, _rng()), ValueError,
     ["edges", "0", ">= 3"]),
    ("particle-element-too-big", lambda: shapes.make_particle(4, 0.01, _rng(), h=1.0), ValueError,
     ["h (element size)", "(0, "]),
    ("builder-material-index", lambda: WorldBuilder(walls=box_walls(0.1, 0.1)).add_disc(
        radius=0.01, position=(0.05, 0.05), material=3), ValueError, ["material=3", "[0, 0]"]),
    ("init-arch-tpu", lambda: taichidem.init(arch="tpu"), ValueError,
     ["arch", "tpu", "cpu, cuda, vulkan, gpu"]),
    ("init-precision-f16", lambda: taichidem.init(precision="f16"), ValueError,
     ["precision", "f64, f32"]),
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
    from taichidem.engine import Stepper
    from taichidem.engine import World
    b = WorldBuilder(walls=box_walls(0.1, 0.1))
    b.add_disc(radius=0.01, position=(0.05, 0.0099))
    world = World(b.finalize())
    stepper = Stepper(world)
    yield world, stepper
    stepper.destroy()
    world.destroy()


@pytest.mark.parametrize("kw, words", [
    (dict(dt=0.0), ["dt=0", "(0, inf]"]),
    (dict(dt=-1e-6), ["dt=-1e-06", "(0, inf]"]),
    (dict(dt=1.0), ["dt=1", "exceeds the critical time step", "allow_unstable_dt"]),
    (dict(safety=1.5), ["safety=1.5", "(0, 1]"]),
    (dict(skin=-0.001), ["skin=-0.001", "(0, inf]"]),
], ids=["dt-zero", "dt-negative", "dt-above-critical", "safety-above-1", "skin-negative"])
def test_stepper_rejects_bad_time_step(lone_disc_world, kw, words):
    """Stepper refuses dt <= 0, dt above the critical step (unless allow_unstable_dt), a safety
    factor outside (0, 1] and a negative skin, with a ValueError naming the value and range."""
    from taichidem.engine import Stepper
    world, _ = lone_disc_world
    with pytest.raises(ValueError) as info:
        Stepper(world, **kw)
    for w in words:
        assert w in str(info.value), f"{w!r} not in {str(info.value)!r}"


def test_dt_above_critical_allowed_explicitly(lone_disc_world):
    """allow_unstable_dt=True overrides the refusal (the stability study needs it): dt is used
    as given."""
    from taichidem.engine import Stepper
    world, stepper = lone_disc_world
    s2 = Stepper(world, dt=2 * stepper.dt_critical, allow_unstable_dt=True)
    assert s2.dt == 2 * stepper.dt_critical
    s2.destroy()


# ---- apps as subprocesses -------------------------------------------------------------------
def run_app(app, *args, timeout=120):
    return subprocess.run([sys.executable, "-m", f"taichidem.apps.{app}", *args],
                          capture_output=True, text=True, timeout=timeout, env=ENV)


@pytest.mark.parametrize("args, words", [
    (["--edges", "2"], ["--edges", ">= 3"]),
    (["--strain-rate", "-1"], ["--strain-rate", "(0.0, 100.0]"]),
    (["--max-strain", "2"], ["--max-strain", "(0.0, 0.5]"]),
    (["--seed", "-1"], ["--seed", "[0, inf]"]),
    (["--element-size", "0.5"], ["--element-size", "(0.0, 0.02]"]),
    (["--threads", "0"], ["--threads", "[1, inf]"]),
    (["--growth-friction", "-0.5"], ["--growth-friction", "[0.0, 10.0]"]),
    (["--servo-interval", "0"], ["--servo-interval", "[1, 1000]"]),
    (["--bogus"], ["unrecognized arguments", "--bogus"]),
], ids=["edges-2", "strain-rate-negative", "max-strain-2", "seed-negative", "element-size-big",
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
], ids=["unknown-case", "safety-5", "safety-text"])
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
