"""The public API: ``import taichidem as td`` names, the Simulation object and its typed results."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import taichidem as td

ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")


def test_import_starts_nothing():
    """Importing taichidem imports neither Taichi nor matplotlib; the first use of a name does."""
    code = ("import sys, taichidem as td; assert 'taichi' not in sys.modules, 'taichi imported';"
            "assert 'matplotlib' not in sys.modules; td.Material(); assert 'taichi' not in sys.modules;"
            "td.Simulation; assert 'taichi' in sys.modules")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]


def test_every_public_name_resolves():
    """Every name in td.__all__ is there; an unknown one is an AttributeError naming it."""
    for name in td.__all__:
        assert getattr(td, name) is not None, name
    with pytest.raises(AttributeError, match="no_such_name"):
        _ = td.no_such_name


def _resting_disc(**finalize):
    """One disc of radius 5 mm resting on the bottom wall of a 50 x 50 mm box."""
    b = td.WorldBuilder(materials=[td.Material(density=2650.0, kn=1e7, friction=0.0)],
                        walls=td.box_walls(0.05, 0.05, kn_platen=1e8))
    b.add_disc(radius=0.005, position=(0.025, 0.005))
    return b.finalize(**finalize)


def test_resting_disc_presses_its_weight_on_the_floor():
    """A disc settled on the floor under gravity (local damping 0.7) presses m g on the bottom
    wall and nothing on the others (1e-6 relative: the rest state of a damped spring), with
    the overlap m g / k_series; the energy it reports is finite and the kinetic part tiny."""
    desc = _resting_disc(gravity=(0.0, -9.81), local_damping=0.7)
    with td.Simulation(desc) as sim:
        assert sim.effects.gravity and sim.effects.local_damping and not sim.effects.friction
        sim.run(duration=0.05)
        weight = desc.body_mass[0] * 9.81
        loads = sim.wall_loads()
        assert isinstance(loads, td.WallLoads)
        assert loads.box_force[2] == pytest.approx(weight, rel=1e-6)
        assert loads.box_force[[0, 1, 3]].tolist() == [0.0, 0.0, 0.0]
        assert loads.contact_count.tolist() == [0, 0, 1, 0]
        wc = sim.wall_contacts()
        k_series = 1e7 * 1e8 / (1e7 + 1e8)  # disc kn in series with the platen's kn
        assert wc.contact_count == 1 and wc.overlap[0] == pytest.approx(weight / k_series, rel=1e-6)
        assert sim.contacts().contact_count == 0
        e = sim.energy()
        assert isinstance(e, td.Energy) and e.kinetic < 1e-12 * weight * 0.05
        assert sim.time == pytest.approx(sim.step_count * sim.dt, rel=1e-12)
        assert sim.bodies().position[0, 1] == pytest.approx(0.005 - wc.overlap[0], abs=1e-12)
        discs = sim.discs()
        assert discs.disc_count == 1 and np.array_equal(discs.position, sim.bodies().position)
        assert discs.force[0, 1] == pytest.approx(weight, rel=1e-6)   # the floor pushes up
        assert sim.unbalanced_ratio() < 1e-6                         # contact force balances gravity
        assert e.potential == pytest.approx(weight * sim.bodies().position[0, 1], rel=1e-12)
        assert e.total == pytest.approx(e.kinetic + e.elastic + e.potential, rel=1e-12)


def test_adapt_dt_follows_the_contacts_that_form():
    """A column of 8 discs falling onto each other gains contacts, so its critical step falls;
    with adapt_dt the step ends at or below safety x the critical step now, without it stays
    above (the step of the lonely discs at the start)."""
    def column():
        b = td.WorldBuilder(materials=[td.Material(kn=1e7, friction=0.0)],
                            walls=td.box_walls(0.02, 0.2, kn_platen=1e7))
        for k in range(8):
            b.add_disc(radius=0.005, position=(0.01, 0.0051 + 0.0102 * k))
        return b.finalize(gravity=(0.0, -9.81), local_damping=0.7)
    for adapt in (True, False):
        with td.Simulation(column(), adapt_dt=adapt) as sim:
            sim.run(duration=0.2)
            assert sim.contacts().contact_count == 7
            limit = 0.5 * sim.critical_dt()
            assert (sim.dt <= limit) if adapt else (sim.dt > limit)


@pytest.mark.slow
def test_simulation_saves_and_continues_bit_for_bit(tmp_path):
    """A simulation saved mid-flight and loaded continues exactly as the uninterrupted one."""
    b = td.WorldBuilder(materials=[td.Material(friction=0.5)], walls=td.box_walls(0.05, 0.05))
    rng = np.random.default_rng(3)
    for k in range(6):
        b.add_clump(td.make_particle(6, 0.004, rng), position=(0.01 + 0.01 * (k % 3), 0.012 + 0.01 * (k // 3)),
                    velocity=(0.1, -0.2))
    desc = b.finalize(gravity=(0.0, -9.81))
    with td.Simulation(desc) as ref:
        ref.run(300)
        want = ref.bodies()
    with td.Simulation(desc) as sim:
        sim.run(120)
        path = sim.save(tmp_path / "mid.npz", meta=dict(note="halfway"))
    with td.Simulation.load(path) as cont:
        assert cont.step_count == 120
        cont.run(180)
        got = cont.bodies()
    np.testing.assert_array_equal(got.position, want.position)
    np.testing.assert_array_equal(got.spin, want.spin)


@pytest.mark.slow
def test_effects_can_be_forced():
    """A frictionless disc has no rotation effect; forcing rotation on compiles it, a forced-off
    gravity drops gravity from the step (the disc stays where it is), unknown names are refused."""
    spinning = _resting_disc(effects={"rotation": True})
    with td.Simulation(spinning) as sim:
        assert sim.effects.rotation and not sim.effects.friction
    floating = _resting_disc(gravity=(0.0, -9.81), effects={"gravity": False})
    b = td.WorldBuilder(walls=td.box_walls(0.05, 0.05))
    b.add_disc(radius=0.005, position=(0.025, 0.025))
    with td.Simulation(b.finalize(gravity=(0.0, -9.81), effects={"gravity": False})) as sim:
        assert not sim.effects.gravity
        sim.run(1000)
        assert sim.bodies().position[0].tolist() == [0.025, 0.025]
    assert floating.effects().gravity is False
    with pytest.raises(ValueError, match="effects"):
        _resting_disc(effects={"warp_drive": True})
    with pytest.raises(ValueError, match="clumps"):
        b2 = td.WorldBuilder(walls=td.box_walls(0.05, 0.05))
        b2.add_clump(td.make_particle(4, 0.005, np.random.default_rng(1)), position=(0.025, 0.025))
        b2.finalize(effects={"clumps": False})


@pytest.mark.slow
def test_simulation_refuses_bad_run_arguments():
    """run() takes steps or a non-negative duration, not both and not neither."""
    with td.Simulation(_resting_disc()) as sim:
        for kwargs in ({}, dict(steps=3, duration=1.0)):
            with pytest.raises(ValueError, match="steps or duration"):
                sim.run(**kwargs)
        with pytest.raises(ValueError, match="duration"):
            sim.run(duration=-1.0)
        with pytest.raises(ValueError, match="duration"):
            sim.run(duration=math.nan)


@pytest.mark.parametrize("speed", [0.3, 1.3, 2.0])
def test_restitution_one_rebounds_elastically_at_the_default_step(speed):
    """Material(restitution=1.0) asks for restitution-accurate contacts: they take the damped
    contact's integration (zeta = 0: the spring acts over the part of a step in contact), so a
    head-on collision rebounds with e = 1 within 0.5 % at the default step, whatever the phase
    at which the contact begins (before: the plain spring, 0.980-1.028 over these speeds)."""
    m = td.Material(density=2650.0, kn=1e8, ks=1e8, friction=0.0, restitution=1.0)
    b = td.WorldBuilder(materials=[m], walls=td.box_walls(1.0, 1.0))
    b.add_disc(radius=0.01, position=(0.45, 0.5), velocity=(speed, 0.0))
    b.add_disc(radius=0.015, position=(0.55, 0.5), velocity=(-1.0, 0.0))
    desc = b.finalize()
    assert desc.effects().viscous
    with td.Simulation(desc) as sim:
        v0 = sim.bodies().velocity.copy()
        sim.run(duration=0.09)
        v1 = sim.bodies().velocity
    ratio = -(v1[1, 0] - v1[0, 0]) / (v0[1, 0] - v0[0, 0])
    assert ratio == pytest.approx(1.0, rel=0.005)


def test_type_checkers_see_every_lazy_name():
    """The TYPE_CHECKING imports of taichidem/__init__.py (what editors complete after ``td.``)
    are exactly the lazy names, each from the module it is loaded from."""
    import ast
    from pathlib import Path
    tree = ast.parse(Path(td.__file__).read_text())
    block = next(n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", "") == "TYPE_CHECKING")
    seen = {}
    for node in block.body:
        for alias in node.names:
            seen[alias.name] = node.module if alias.name != "paper" else "taichidem"
    assert seen == td._NAMES
