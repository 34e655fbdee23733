"""The step kernels: compiled once per kind, the State round trip, the in-kernel wall control,
and the three launch modes against each other."""
import math

import numpy as np
import pytest

from taichidem.engine import Simulation, WallControl, compiled_kernel_count, fields
from taichidem.protocol.servo import WallServo
from taichidem.sample.builder import WorldBuilder
from taichidem.scene.materials import Material
from taichidem.scene.walls import INWARD_SIGN, box_walls


def compiled_instances() -> int:
    return compiled_kernel_count()


def pile(count: int, seed: int, *, clumps: bool = False, friction: float = 0.5):
    """A loose random pile of discs (or 3-disc clumps) with velocities in a 0.3 m box."""
    rng = np.random.default_rng(seed)
    b = WorldBuilder(materials=(Material(density=2650.0, kn=1e7, ks=1e7, friction=friction),),
                     walls=box_walls(0.3, 0.3, kn_lateral=1e7, kn_platen=2e7))
    side = int(math.ceil(math.sqrt(count)))
    pitch = 0.28 / side
    for k in range(count):
        pos = (0.01 + pitch * (k % side + 0.5), 0.01 + pitch * (k // side + 0.5))
        r = pitch * rng.uniform(0.3, 0.52)
        v = tuple(rng.normal(0.0, 0.3, 2))
        if clumps and k % 2:
            rr = 0.45 * r
            off = [[-rr, 0.0], [rr, 0.0], [0.0, rr]]
            m = 3 * 2650.0 * math.pi * rr ** 2
            b.add_body(disc_offset=off, disc_radius=[rr] * 3, mass=m, inertia=1.5 * m * rr ** 2,
                       position=pos, velocity=v, spin=rng.normal(0.0, 10.0))
        else:
            b.add_disc(radius=r, position=pos, velocity=v, spin=rng.normal(0.0, 10.0))
    return b.finalize(local_damping=0.1, spatial_sort=True)


@pytest.mark.slow
def test_second_world_of_a_kind_compiles_nothing():
    """A second world of the same kind and another size, after the first is destroyed, takes the
    first one's slot and compiles no kernel (counted over every engine kernel's instances)."""
    s1 = Simulation(pile(300, 1, clumps=True), safety=0.3)
    w1 = s1.world
    s1.run(50)
    s1.energy()
    s1.state_dict()
    w1.destroy()
    before, slots = compiled_instances(), fields.pool_info()["created"]
    s2 = Simulation(pile(420, 2, clumps=True), safety=0.3)
    w2 = s2.world
    s2.run(50)
    s2.energy()
    s2.state_dict()
    assert w2.disc_count != w1.disc_count
    assert fields.pool_info()["created"] == slots
    assert compiled_instances() == before
    w2.destroy()


def test_a_world_left_in_a_reference_cycle_gives_its_slot_to_the_next():
    """A simulation dropped while a reference cycle holds it (not destroyed, not yet collected):
    the next world of its kind takes its slot instead of making (and compiling) a new one."""
    import gc
    gc.collect()
    gc.disable()   # no collection between the drop and the lease but the one lease makes
    try:
        s1 = Simulation(pile(30, 1), safety=0.3)
        s1.run(5)
        holder = {"sim": s1}
        holder["self"] = holder          # the cycle
        slot = s1.world.slot
        del s1, holder
        assert slot.in_use                 # only a collection frees it
        slots = fields.pool_info()["created"]
        s2 = Simulation(pile(40, 2), safety=0.3)
        assert s2.world.slot is slot
        assert fields.pool_info()["created"] == slots
    finally:
        gc.enable()
    s2.world.destroy()


@pytest.mark.slow
def test_destroyed_world_raises():
    """Using a simulation after its world was destroyed raises RuntimeError (no crash)."""
    s = Simulation(pile(20, 3))
    w = s.world
    w.destroy()
    for call in (w.state, lambda: s.run(1), s.state_dict, lambda: w.set_state({})):
        with pytest.raises(RuntimeError, match="destroyed"):
            call()


@pytest.mark.parametrize("mode", ["serial", "parts", "parallel"])
def test_state_dict_round_trip_continues_bit_for_bit(mode):
    """state_dict() -> a new world -> load_state_dict() continues bit for bit: 200 + 300 steps
    equal 500 straight (poses, velocities, shear springs), through rebuilds."""
    desc = pile(200, 4, clumps=True)
    sa = Simulation(desc, safety=0.4, mode=mode, parts=2)
    wa = sa.world
    sa.run(200)
    saved = sa.state_dict()
    sa.run(300)
    ref = sa.state_dict()
    wa.destroy()
    sb = Simulation(desc, safety=0.4, mode=mode, parts=2)
    wb = sb.world
    sb.load_state_dict(saved)
    sb.run(300)
    got = sb.state_dict()
    assert got["rebuild_count"] > saved["rebuild_count"] + 2
    for key in ("body_position", "body_velocity", "body_angle", "body_spin", "list_shear", "wall_sums"):
        assert np.array_equal(got[key], ref[key]), key
    assert got["step_count"] == ref["step_count"] and got["time"] == ref["time"]
    wb.destroy()


def test_reset_is_the_description():
    """reset() puts a world back in its description with no history: the same 300 steps again."""
    s = Simulation(pile(150, 5), safety=0.4)
    w = s.world
    s.run(300)
    first = s.state_dict()
    s.reset()
    assert s.step_count == 0
    s.run(300)
    again = s.state_dict()
    for key in ("body_position", "body_velocity", "list_shear"):
        assert np.array_equal(first[key], again[key]), key
    w.destroy()


def test_modes_agree():
    """Serial (half list, one part), parts (half list, 2 parts) and parallel (full list) follow the
    same trajectory to 1e-12 of the state scale after 600 steps of a frictional clump pile
    (they differ only in summation order), and a 2-part run is the same on 1 thread as on 2
    (tests/_repro_run.py covers thread counts in separate processes)."""
    desc = pile(300, 6, clumps=True)
    out = {}
    for mode in ("serial", "parts", "parallel"):
        s = Simulation(desc, dt=2e-5, mode=mode, parts=2)
        w = s.world
        s.run(600)
        st = w.state()
        out[mode] = np.concatenate([st["body_position"].ravel(), st["body_velocity"].ravel(),
                                    st["body_spin"]])
        w.destroy()
    scale = np.abs(out["serial"]).max()
    for mode in ("parts", "parallel"):
        diff = np.abs(out[mode] - out["serial"]).max() / scale
        print(f"{mode} vs serial after 600 steps: {diff:.3g} of the state scale")
        assert diff < 1e-12


@pytest.mark.slow
def test_in_kernel_servo_is_the_numpy_law():
    """The servo applied inside the step sets each wall's velocity to WallServo's law
    (G (F_target - F), capped, from the last step's sums) to 1e-12, every step."""
    from taichidem.studies.bench import packing
    s = Simulation(packing(1000, clumps=False), safety=0.4, max_overlap=None)  # dense, against its walls
    w = s.world
    target = 2e5
    servo = WallServo(target_stress=target, gain_factor=0.5, velocity_max=0.05)
    s.set_wall_control(WallControl(servo=(0, 1, 2, 3), target_stress=target, gain_factor=0.5,
                                   velocity_max=0.05, interval=1))
    checked = 0
    for _ in range(40):
        before = s.wall_loads()
        s.run(1)
        after = s.wall_loads()
        width = before.box_position[1] - before.box_position[0]
        height = before.box_position[3] - before.box_position[2]
        for wl in range(4):
            length = height if wl < 2 else width
            v = servo.inward_velocity(float(before.box_force[wl]), length,
                                      float(before.stiffness[wl]), s.dt)
            expected = INWARD_SIGN[wl] * v
            assert after.box_velocity[wl] == pytest.approx(expected, rel=1e-12, abs=1e-15)
            checked += before.stiffness[wl] > 0
    assert checked > 120  # most updates were made in contact (156 of 160 here)
    w.destroy()


@pytest.mark.slow
def test_frictionless_spinning_disc_turns():
    """A frictionless disc given an initial spin turns: its angle grows as omega t (to 1e-12),
    its spin stays (no torque acts) - rotation is switched on by the initial state too."""
    b = WorldBuilder(materials=(Material(friction=0.0),), walls=box_walls(0.2, 0.2))
    b.add_disc(radius=0.01, position=(0.1, 0.1), spin=3.0)
    desc = b.finalize()
    assert desc.effects().rotation and not desc.effects().friction
    s = Simulation(desc, dt=5e-5)
    w = s.world
    s.run(1000)
    st = w.state()
    assert st["body_spin"][0] == 3.0
    assert st["body_angle"][0] == pytest.approx(3.0 * 1000 * 5e-5, rel=1e-12)
    w.destroy()


def test_gravity_must_be_two_components():
    """A 3-component gravity is refused with a message naming gravity (the model is 2D)."""
    b = WorldBuilder(walls=box_walls(0.2, 0.2))
    b.add_disc(radius=0.01, position=(0.1, 0.1))
    with pytest.raises(ValueError, match=r"gravity.*2 components"):
        b.finalize(gravity=(0.0, -9.81, 0.0))
