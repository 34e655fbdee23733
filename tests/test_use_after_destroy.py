"""Using a Simulation (or its World) or a BiaxialRun after ``destroy()`` - or after a Taichi
runtime reset (``ti.reset()``, then ``taichidem.init()`` again) - raises a clear RuntimeError,
never a segmentation fault.

Each probe calls one public method of a dead object and checks the error type and that the
message says what happened (destroyed / reset) and what to do instead. The
reset probes run in a subprocess (a reset in the test process would take every other test's
fields with it): it prints one JSON line per probe, and a crash there (rc 139) fails the test.
"""
import json
import os
import subprocess
import sys
import textwrap

import pytest

from taichidem.sample.builder import WorldBuilder
from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls

ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")


def small_scene():
    """Nine discs resting in a 60 x 60 mm box, with friction and local damping: the same slot
    kind for the Simulation and BiaxialRun probes (one compilation)."""
    b = WorldBuilder(materials=(Material(friction=0.5),), walls=box_walls(0.06, 0.06))
    for k in range(9):
        b.add_disc(radius=0.008, position=(0.012 + 0.018 * (k % 3), 0.0119 + 0.018 * (k // 3)))
    return b.finalize(local_damping=0.7)


def simulation_calls(sim, saved, folder):
    """name -> call of every public Simulation method and property that touches the fields."""
    from taichidem.engine import WallControl
    from taichidem.record.guard import Guard
    return {
        "run-steps": lambda: sim.run(10),
        "run-duration": lambda: sim.run(duration=1e-4),
        "run_until": lambda: sim.run_until(steps=10),
        "dt-setter": lambda: setattr(sim, "dt", 1e-7),
        "save": lambda: sim.save(folder / "after.npz"),
        "bodies": lambda: sim.bodies(),
        "discs": lambda: sim.discs(),
        "set_wall_velocity": lambda: sim.set_wall_velocity([0.0, 0.0, 0.0, 0.0]),
        "set_wall_control": lambda: sim.set_wall_control(WallControl(servo=(0,), target_stress=1e5)),
        "set_body_motion": lambda: sim.set_body_motion([0], velocity=(0.0, 0.0)),
        "set_segment_servo": lambda: sim.set_segment_servo(0, force=1.0),
        "wall_loads": lambda: sim.wall_loads(),
        "contacts": lambda: sim.contacts(),
        "wall_contacts": lambda: sim.wall_contacts(),
        "energy": lambda: sim.energy(),
        "unbalanced_ratio": lambda: sim.unbalanced_ratio(),
        "critical_dt": lambda: sim.critical_dt(),
        "box": lambda: sim.box(),
        "state_dict": lambda: sim.state_dict(),
        "load_state_dict": lambda: sim.load_state_dict(saved),
        "rebuild": lambda: sim.rebuild(),
        "reset": lambda: sim.reset(),
        "neighbor_rows": lambda: sim.neighbor_rows(),
        "neighbor_total": lambda: sim.neighbor_total,
        "outside_count": lambda: sim.outside_count,
        "pack_walls": lambda: sim.pack_walls(),
        "guard-setter": lambda: setattr(sim, "guard", Guard(interval=10)),
    }


def world_calls(world, state):
    return {
        "World.state": lambda: world.state(),
        "World.wall_state": lambda: world.wall_state(),
        "World.set_wall_motion": lambda: world.set_wall_motion(spin=[0.0] * world.wall_count),
        "World.set_state": lambda: world.set_state(state),
        "World.box": lambda: world.box(),
        "World.set_disc_radius": lambda: world.set_disc_radius(world.desc.disc_radius),
        "World.refresh_discs": lambda: world.refresh_discs(),
    }


def assert_runtime_error(call, *words):
    with pytest.raises(RuntimeError) as info:
        call()
    msg = str(info.value)
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"


# ---- Simulation -----------------------------------------------------------------------------
SIMULATION_NAMES = list(simulation_calls(None, None, None))
WORLD_NAMES = list(world_calls(None, None))


@pytest.fixture(scope="module")
def closed_simulation(tmp_path_factory):
    """A Simulation that ran 10 steps, after its with block (which destroyed it)."""
    from taichidem.engine.simulation import Simulation
    with Simulation(small_scene()) as sim:
        sim.run(10)
        time, steps, dt = sim.time, sim.step_count, sim.dt
        saved, state = sim.state_dict(), sim.world.state()
    return sim, (time, steps, dt), saved, state, tmp_path_factory.mktemp("sim")


@pytest.mark.parametrize("name", SIMULATION_NAMES)
def test_simulation_after_destroy(closed_simulation, name):
    """Every Simulation method that steps, reports or saves after its with block: RuntimeError
    saying it can no longer be used because it was destroyed; nothing is written."""
    sim, _, saved, _, folder = closed_simulation
    assert not sim.alive
    assert_runtime_error(simulation_calls(sim, saved, folder)[name], "Simulation can no longer be used",
                         "destroyed", "build a new Simulation")
    assert not (folder / "after.npz").exists()


@pytest.mark.parametrize("name", WORLD_NAMES)
def test_world_after_destroy(closed_simulation, name):
    """Every method of the destroyed simulation's World: RuntimeError."""
    sim, _, _, state, _ = closed_simulation
    assert_runtime_error(world_calls(sim.world, state)[name], "World was destroyed", "build a new World")


def test_destroy_twice_is_harmless(closed_simulation):
    """destroy() again does nothing (no error, no double release of the slot)."""
    from taichidem.engine import fields
    sim = closed_simulation[0]
    before = fields.pool_info()["in_use"]
    sim.destroy()
    sim.world.destroy()
    assert fields.pool_info()["in_use"] == before


def test_simulation_numbers_stay_readable(closed_simulation):
    """The plain numbers of a destroyed Simulation (time, step_count, dt, description) stay
    what they were: they are Python copies, not fields."""
    sim, (time, steps, dt), _, _, _ = closed_simulation
    assert (sim.time, sim.step_count, sim.dt) == (time, steps, dt) and steps == 10
    assert sim.description.body_count == 9


def test_snapshot_of_destroyed_simulation(closed_simulation):
    """taichidem.snapshot_of on a destroyed Simulation: RuntimeError, not a crash."""
    from taichidem.show.snapshot import snapshot_of
    sim = closed_simulation[0]
    assert_runtime_error(lambda: snapshot_of(sim), "destroyed")
    assert_runtime_error(lambda: snapshot_of(sim, chains=False), "destroyed")


# ---- BiaxialRun -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def destroyed_run(tmp_path_factory):
    """A BiaxialRun of the small scene that ran one consolidation check, then destroy()."""
    from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
    run = BiaxialRun(small_scene(), BiaxialSpec(confining_stress=1e5, check_interval=50,
                                                max_strain=0.002, record_strain=0.001))
    run.advance()
    rows = list(run.rows)
    run.destroy()
    return run, rows, tmp_path_factory.mktemp("run")


RUN_CALLS = {
    "advance": lambda r, p: r.advance(),
    "run": lambda r, p: r.run(),
    "consolidate": lambda r, p: r.consolidate(),
    "shear": lambda r, p: r.shear(),
    "stress_errors": lambda r, p: r.stress_errors(),
}


@pytest.mark.parametrize("name", list(RUN_CALLS))
def test_biaxial_run_after_destroy(destroyed_run, name):
    """Every BiaxialRun method that steps or reads the fields after destroy(): RuntimeError
    saying the run was destroyed and what stays readable."""
    run, _, folder = destroyed_run
    assert_runtime_error(lambda: RUN_CALLS[name](run, folder), "BiaxialRun was destroyed",
                         "history()", "BiaxialRun.resume")


def test_biaxial_checkpoint_after_destroy(destroyed_run):
    """save_checkpoint after destroy(): RuntimeError (the simulation was destroyed) and no file."""
    run, _, folder = destroyed_run
    assert_runtime_error(lambda: run.save_checkpoint(folder / "late.npz"), "destroyed")
    assert not (folder / "late.npz").exists()


def test_biaxial_records_stay_readable(destroyed_run):
    """rows, history() and summary() of a destroyed run are what was recorded."""
    run, rows, _ = destroyed_run
    assert run.rows == rows and len(run.history().eps_a) == len(rows)
    assert run.summary("S-x")["steps"] == 50


# ---- a Taichi runtime reset -----------------------------------------------------------------
RESET_SCRIPT = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {tests!r})
    import taichi as ti
    import taichidem
    from test_use_after_destroy import small_scene, simulation_calls, world_calls, RUN_CALLS
    from taichidem.engine.simulation import Simulation
    from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
    from taichidem.show.snapshot import snapshot_of
    from pathlib import Path
    taichidem.init(arch="cpu", threads=1)
    sim = Simulation(small_scene())
    sim.run(5)
    saved, state = sim.state_dict(), sim.world.state()
    run = BiaxialRun(small_scene(), BiaxialSpec(confining_stress=1e5, check_interval=50))
    ti.reset()
    taichidem.init(arch="cpu", threads=1)
    folder = Path({folder!r})
    calls = {{"Simulation." + k: f for k, f in simulation_calls(sim, saved, folder).items()}}
    calls.update(world_calls(sim.world, state))
    calls.update({{"BiaxialRun." + k: (lambda f=f: f(run, folder)) for k, f in RUN_CALLS.items()}})
    calls["snapshot_of"] = lambda: snapshot_of(sim)
    for name, call in calls.items():
        try:
            call()
            out = dict(name=name, error=None, message="")
        except Exception as exc:
            out = dict(name=name, error=type(exc).__name__, message=str(exc))
        print(json.dumps(out), flush=True)
    # and the runtime works again: a new simulation steps
    with Simulation(small_scene()) as fresh:
        fresh.run(20)
        print(json.dumps(dict(name="fresh", error=None, message=str(fresh.step_count))), flush=True)
""")


@pytest.fixture(scope="module")
def after_reset(tmp_path_factory):
    """Run RESET_SCRIPT in a subprocess; its return code and probe results by name."""
    folder = tmp_path_factory.mktemp("reset")
    tests = os.path.dirname(os.path.abspath(__file__))
    res = subprocess.run([sys.executable, "-c", RESET_SCRIPT.format(tests=tests, folder=str(folder))],
                         capture_output=True, text=True, timeout=600, env=ENV)
    probes = {}
    for line in res.stdout.splitlines():
        if line.startswith("{"):
            item = json.loads(line)
            probes[item["name"]] = item
    return res, probes, folder


RESET_NAMES = (["Simulation." + k for k in SIMULATION_NAMES] + WORLD_NAMES
               + ["BiaxialRun." + k for k in RUN_CALLS] + ["snapshot_of"])


@pytest.mark.slow
def test_reset_process_did_not_crash(after_reset):
    """The process that used every object after ti.reset() exits 0 (no segfault: rc 139 before)
    and a new Simulation steps after the reset."""
    res, probes, _ = after_reset
    assert res.returncode == 0, res.stderr[-3000:]
    assert probes["fresh"]["message"] == "20"
    assert set(RESET_NAMES) <= set(probes), sorted(set(RESET_NAMES) - set(probes))


@pytest.mark.parametrize("name", RESET_NAMES)
def test_use_after_taichi_reset(after_reset, name):
    """Each method after ti.reset() and taichidem.init(): RuntimeError saying the Taichi runtime
    was reset (ti.reset()) and to build a new object; nothing written."""
    res, probes, folder = after_reset
    assert res.returncode == 0, res.stderr[-3000:]
    probe = probes[name]
    assert probe["error"] == "RuntimeError", probe
    assert "reset (ti.reset())" in probe["message"] and "build a new" in probe["message"], probe
    assert not any(folder.iterdir())
