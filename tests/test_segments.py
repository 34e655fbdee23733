"""Segment walls, kinematic bodies, external loads and stop rules against known answers."""
import math

import numpy as np
import pytest

import taichidem as td
from taichidem.scene import SegmentWall
from taichidem.scene.segments import closest_points, flatten_segments

G = 9.81
R = 0.01
KN = 1e7  # disc and wall: series stiffness KN / 2


def _disc_world(positions, segment_walls, *, gravity=(0.0, -G), friction=0.5, ks=KN,
                box=1.2, **finalize):
    # one kind of scene (gravity, friction, segment shear) for most tests: compiled once
    mat = td.Material(density=2650.0, kn=KN, ks=ks, friction=friction)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(box, box))
    for p in positions:
        b.add_disc(radius=R, position=tuple(p))
    return b.finalize(gravity=gravity, segment_walls=segment_walls, **finalize)


@pytest.mark.slow
@pytest.mark.parametrize("theta_deg, mu, rolls", [(20.0, 0.5, True), (30.0, 0.1, False)])
def test_disc_on_tilted_segment_rolls_or_slides(theta_deg, mu, rolls):
    """A disc released on a tilted segment: (2/3) g sin(theta) when tan(theta) <= 3 mu (rolling
    without slip), g (sin - mu cos) otherwise. Tolerance 0.2 %: the contact's shear spring
    starts unloaded and oscillates about its static value (undamped), the only error of a
    0.41 s run (measured 0.02 % / 0.04 %)."""
    th = math.radians(theta_deg)
    assert (math.tan(th) <= 3 * mu) == rolls
    wall = SegmentWall(points=[(0.1, 0.1 + math.sin(th)), (0.1 + math.cos(th), 0.1)], kn=KN, ks=KN,
                       friction=mu)
    m = 2650.0 * math.pi * R * R
    delta = m * G * math.cos(th) / (KN / 2)  # the static overlap: no bounce at the start
    p = np.array([0.1 + 0.2 * math.cos(th), 0.1 + 0.8 * math.sin(th)])
    x0 = p + (R - delta) * np.array([math.sin(th), math.cos(th)])
    desc = _disc_world([x0], [wall], friction=mu)
    assert desc.effects().wall_shear
    with td.Simulation(desc) as sim:
        sim.run(4000)
        s = (sim.bodies().position[0] - x0) @ np.array([math.cos(th), -math.sin(th)])
        a = 2 * s / sim.time ** 2
        assert sim.wall_contacts().segment_walls.contact_count == 1
    expect = 2 / 3 * G * math.sin(th) if rolls else G * (math.sin(th) - mu * math.cos(th))
    assert a == pytest.approx(expect, rel=2e-3)


def _wall(points, closed=False):
    return SegmentWall(points=points, closed=closed, kn=KN, ks=KN, friction=0.5)


def _one_step_force(x, walls):
    """The contacts at the start (the shear springs unloaded) and the wall sums of one step from
    there."""
    desc = _disc_world([x], walls)
    with td.Simulation(desc, dt=1e-7, max_overlap=1.0) as sim:  # any depth: the geometry is tested
        c = sim.wall_contacts().segment_walls
        sim.run(1)
        return c, sim.wall_loads().segment_walls


def test_disc_on_a_free_end_gets_the_end_point_force():
    """A disc touching only the free end of a segment: one contact, force kn* delta along the
    line from the end point to the centre (kn* = KN/2 in series)."""
    end = np.array([0.5, 0.5])
    n = np.array([math.cos(0.7), math.sin(0.7)])
    delta = 1e-4
    x = end + (R - delta) * n
    c, loads = _one_step_force(x, [_wall([(0.2, 0.5), tuple(end)])])
    assert c.contact_count == 1
    np.testing.assert_allclose(c.force[0], KN / 2 * delta * n, rtol=1e-9)
    np.testing.assert_allclose(loads.force[0], -KN / 2 * delta * n, rtol=1e-9)


@pytest.mark.parametrize("where", ["wedge", "face"])
def test_outer_corner_is_one_contact(where):
    """At an outer corner of a polyline (a hopper's edge) a disc gets one contact: the corner
    point while its centre is in the corner's wedge, the next face once it is over that face."""
    corner = np.array([0.5, 0.5])
    walls = [_wall([(0.2, 0.5), tuple(corner), (0.8, 0.2)])]
    delta = 1e-4
    if where == "wedge":  # between the two face normals (0, 1) and (1, 2)/sqrt(5)
        n = np.array([math.cos(1.3), math.sin(1.3)])
        x = corner + (R - delta) * n
        expect = KN / 2 * delta * n
    else:
        # over the second face near the corner: within R of the corner point too
        t = np.array([0.3, -0.3]) / math.hypot(0.3, 0.3)
        nf = np.array([0.3, 0.3]) / math.hypot(0.3, 0.3)
        x = corner + 0.05 * R * t + (R - delta) * nf
        assert np.linalg.norm(x - corner) < R  # the corner point overlaps as well
        expect = KN / 2 * delta * nf
    c, _ = _one_step_force(x, walls)
    assert c.contact_count == 1
    np.testing.assert_allclose(c.force[0], expect, rtol=1e-8, atol=1e-12)


def test_inner_corner_two_faces():
    """A disc in an inner (concave) corner touches both faces: two contacts, each kn* delta
    along its face normal."""
    walls = [_wall([(0.2, 0.5), (0.5, 0.5), (0.5, 0.8)])]
    d1, d2 = 1e-4, 2e-4
    x = np.array([0.5 - (R - d2), 0.5 + (R - d1)])
    c, loads = _one_step_force(x, walls)
    assert c.contact_count == 2
    total = KN / 2 * np.array([-d2, d1])
    np.testing.assert_allclose(c.force.sum(axis=0), total, rtol=1e-9)
    np.testing.assert_allclose(loads.force[0], -total, rtol=1e-9)
    assert loads.contact_count[0] == 2


def test_closest_point_rule_numpy_matches_engine():
    """The numpy corner rule (for reports) and the kernel's agree on which contacts count."""
    walls = [_wall([(0.2, 0.5), (0.5, 0.5), (0.8, 0.2), (0.8, 0.6)], closed=True)]
    seg = flatten_segments(walls)
    a = seg["a0"] + seg["pivot"][seg["wall"]]
    b = seg["b0"] + seg["pivot"][seg["wall"]]
    rng = np.random.default_rng(3)
    x = rng.uniform(0.15, 0.85, (200, 2))
    p, counts = closest_points(x, a, b, seg["prev"], seg["next"])
    dist = np.linalg.norm(x[:, None] - p, axis=2)
    expected = counts & (dist < R)
    for k in np.flatnonzero(expected.any(axis=1))[:12]:
        c, _ = _one_step_force(x[k], walls)
        assert sorted(c.segment.tolist()) == sorted(np.flatnonzero(expected[k]).tolist())


@pytest.mark.slow
def test_drum_contact_point_velocity():
    """A disc at rest on the inside of a drum turning at omega: in the first step the shear
    spring grows by ks* omega rho dt, rho the distance of the contact point from the axis (the
    wall's velocity there is omega x (p - c))."""
    centre = np.array([0.6, 0.6])
    Rd = 0.3
    k = 64
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    pts = centre + Rd * np.column_stack([np.cos(ang), np.sin(ang)])
    omega = 2.0
    ks = 1e7
    drum = SegmentWall(points=pts, closed=True, kn=KN, ks=ks, friction=0.5, spin=omega,
                       pivot=tuple(centre))
    apothem = Rd * math.cos(math.pi / k)
    # below the centre, on the face between vertices k/4*3 - 1/2 ...: face normals at angles
    # (j + 1/2) 2 pi / k; pick the face at -pi/2 + pi/k
    phi = -math.pi / 2 + math.pi / k
    nf = -np.array([math.cos(phi), math.sin(phi)])  # from the wall into the drum
    delta = 1e-5
    x = centre - apothem * nf + (R - delta) * nf
    desc = _disc_world([x], [drum])
    dt = 1e-7
    with td.Simulation(desc, dt=dt) as sim:
        sim.run(1)
        c = sim.wall_contacts().segment_walls
        assert c.contact_count == 1
        rho = np.linalg.norm(c.point[0] - centre)
        assert abs(c.shear_force[0]) == pytest.approx(ks / 2 * omega * rho * dt, rel=1e-6)
        # the drum turned omega dt about its centre
        assert sim.wall_loads().segment_walls.angle[0] == pytest.approx(omega * dt, rel=1e-12)


@pytest.mark.slow
def test_hopper_at_rest_carries_the_weight():
    """A bed at rest in a hopper with a closed outlet: the segment walls carry its weight, to
    1e-6 relative (the rest of the unbalanced force)."""
    walls = [_wall([(0.1, 0.6), (0.1, 0.4), (0.45, 0.2), (0.55, 0.2), (0.9, 0.4), (0.9, 0.6)])]
    rng = np.random.default_rng(1)
    pos = []
    for row in range(4):
        for col in range(10):
            pos.append((0.2 + col * 0.06 + rng.uniform(-0.005, 0.005), 0.45 + row * 0.03))
    desc = _disc_world(pos, walls, local_damping=0.7)
    with td.Simulation(desc, adapt_dt=True) as sim:
        why = sim.run_until(unbalanced=1e-8, steps=400_000, check_interval=500)
        assert why == "unbalanced"
        weight = desc.body_mass.sum() * G
        fy = sim.wall_loads().segment_walls.force[0, 1]
        assert -fy == pytest.approx(weight, rel=1e-6)
        assert np.all(sim.wall_loads().contact_count[:4] == 0)  # the box carries nothing


def test_box_of_segments_is_the_box():
    """Four segments where the box walls were give the box walls' run (same forces in another
    summation order: the same positions to 1e-9 relative of the box after a short settle)."""
    rng = np.random.default_rng(5)
    pos = [(0.03 + 0.025 * i + rng.uniform(-0.002, 0.002), 0.02 + 0.023 * j)
           for i in range(8) for j in range(6)]
    mat = td.Material(density=2650.0, kn=KN, ks=KN, friction=0.3)

    def run(segments):
        b = td.WorldBuilder(materials=[mat], walls=td.box_walls(0.25, 0.2) if not segments else
                            td.box_walls(0.45, 0.4, x0=-0.1, y0=-0.1))
        for p in pos:
            b.add_disc(radius=R, position=p)
        seg = [SegmentWall(points=[(0, 0), (0.25, 0), (0.25, 0.2), (0, 0.2)], closed=True,
                           kn=td.paper.WALL_KN_LATERAL)] if segments else []
        walls = None if segments else (td.Wall(0.0, td.paper.WALL_KN_LATERAL),
                                       td.Wall(0.25, td.paper.WALL_KN_LATERAL),
                                       td.Wall(0.0, td.paper.WALL_KN_LATERAL),
                                       td.Wall(0.2, td.paper.WALL_KN_LATERAL))
        desc = b.finalize(gravity=(0.0, -G), local_damping=0.3, segment_walls=seg, walls=walls)
        with td.Simulation(desc, dt=2e-5) as sim:
            sim.run(3000)
            return sim.bodies().position
    a, b = run(False), run(True)
    assert np.max(np.abs(a - b)) < 1e-9 * 0.25


def test_the_box_is_four_walls_of_the_one_wall_system():
    """A box-only scene has four walls, each one segment with its exact inward normal, and a disc
    on the floor is a contact of wall 2 in the one contact table (no segment wall of its own)."""
    desc = _disc_world([(0.5, R - 1e-4)], [])
    with td.Simulation(desc, max_overlap=1.0) as sim:
        loads = sim.wall_loads()
        assert loads.names == ("left", "right", "bottom", "top") and loads.segments.shape == (4, 2, 2)
        normal = sim.world.segments["n0"]
        assert normal.tolist() == [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]
        c = sim.wall_contacts()
        assert c.wall.tolist() == [2] and c.normal.tolist() == [[0.0, 1.0]]
        assert c.overlap[0] == pytest.approx(1e-4, rel=1e-9)
        assert c.segment_walls.contact_count == 0 and c.box.contact_count == 1


@pytest.mark.slow
def test_kinematic_body_keeps_its_motion_and_a_held_body_stays():
    """A kinematic disc pushed by others keeps its velocity; a held one (zero velocity) stays
    put under gravity; free discs fall at g."""
    mat = td.Material(density=2650.0, kn=KN)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(1.0, 1.0))
    b.add_disc(radius=R, position=(0.2, 0.5), kinematic=True)
    b.add_disc(radius=R, position=(0.4, 0.5), velocity=(0.1, 0.0), kinematic=True)
    b.add_disc(radius=R, position=(0.6, 0.5))
    desc = b.finalize(gravity=(0.0, -G))
    assert desc.effects().kinematic
    with td.Simulation(desc) as sim:
        sim.run(1000)
        p = sim.bodies().position
        t = sim.time
        assert p[0] == pytest.approx([0.2, 0.5], abs=0)
        np.testing.assert_allclose(p[1], [0.4 + 0.1 * t, 0.5], rtol=1e-12)
        # leapfrog: the free disc's drop is g t^2 / 2 plus g dt t / 2 (velocities at half steps)
        assert 0.5 - p[2, 1] == pytest.approx(0.5 * G * t * (t + sim.dt), rel=1e-9)
        sim.set_body_motion([1], velocity=(0.0, 0.2))
        sim.run(100)
        assert sim.bodies().velocity[1] == pytest.approx([0.0, 0.2])


@pytest.mark.slow
def test_external_force_accelerates_a_body():
    b = td.WorldBuilder(materials=[td.Material()], walls=td.box_walls(1.0, 1.0))
    b.add_disc(radius=R, position=(0.5, 0.5))
    desc = b.finalize(effects={"external": True})
    with td.Simulation(desc, dt=1e-5) as sim:
        m = desc.body_mass[0]
        sim.set_external_load([[2.0 * m, 0.0]])
        sim.run(100)
        assert sim.bodies().velocity[0, 0] == pytest.approx(2.0 * 100 * 1e-5, rel=1e-12)
        with pytest.raises(ValueError, match="external load"):
            sim.set_external_load([[1.0, 0.0], [0.0, 0.0]])


def test_run_until_rules():
    desc = _disc_world([(0.5, 0.5)], [_wall([(0.1, 0.1), (0.9, 0.1)])])
    with td.Simulation(desc, dt=1e-4) as sim:
        assert sim.run_until(steps=250, check_interval=100) == "steps"
        assert sim.step_count == 250
        assert sim.run_until(duration=0.01) == "duration"
        assert sim.time == pytest.approx(0.035, abs=1e-4)
        # falling freely: kinetic energy grows, so only the time limit stops it
        assert sim.run_until(kinetic=0.0, duration=0.001) == "duration"
        with pytest.raises(ValueError, match="duration"):
            sim.run_until(unbalanced=1e-3)


def test_segment_wall_validation():
    with pytest.raises(ValueError, match="points"):
        SegmentWall(points=[(0, 0)])
    with pytest.raises(ValueError, match="zero length"):
        SegmentWall(points=[(0, 0), (0, 0), (1, 0)])
    with pytest.raises(ValueError, match="kn"):
        SegmentWall(points=[(0, 0), (1, 0)], kn=-1)
    with pytest.raises(ValueError, match="servo_force and servo_direction"):
        SegmentWall(points=[(0, 0), (1, 0)], servo_force=1.0)
    with pytest.raises(ValueError, match="closed"):
        SegmentWall(points=[(0, 0), (1, 0)], closed=True)


def test_segment_checkpoint_continues_bitwise(tmp_path):
    """Save a turning drum with friction mid-run, load it, continue: the same state as the
    uninterrupted run, bit for bit."""
    centre = (0.5, 0.5)
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    pts = np.array(centre) + 0.2 * np.column_stack([np.cos(ang), np.sin(ang)])
    drum = SegmentWall(points=pts, closed=True, kn=KN, ks=KN, friction=0.5, spin=3.0, pivot=centre)
    pos = [(0.42 + 0.025 * i, 0.36 + 0.025 * j) for i in range(6) for j in range(3)]
    desc = _disc_world(pos, [drum])
    with td.Simulation(desc) as a:
        a.run(700)
        a.save(tmp_path / "drum.npz")
        a.run(700)
        want = a.bodies().position, a.wall_loads().segment_walls.force
    with td.Simulation.load(tmp_path / "drum.npz") as b:
        b.run(700)
        assert np.array_equal(b.bodies().position, want[0])
        assert np.array_equal(b.wall_loads().segment_walls.force, want[1])


def test_insertion_into_a_running_scene():
    """Bodies added during a run: mass in = mass counted, no overlap at entry (the stated
    bound: none, max_overlap=0), refused bodies add nothing, no new fields (no recompile)."""
    from taichidem.engine import fields
    from taichidem.sample import free_positions
    mat = td.Material(density=2650.0, kn=KN, ks=KN, friction=0.5)
    hopper = [_wall([(0.1, 0.6), (0.1, 0.4), (0.45, 0.2), (0.55, 0.2), (0.9, 0.4), (0.9, 0.6)])]
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(1.2, 1.2))
    b.add_disc(radius=R, position=(0.5, 0.3))
    desc = b.finalize(gravity=(0.0, -G), segment_walls=hopper)
    rng = np.random.default_rng(2)
    with td.Simulation(desc, reserve=(200, 200)) as sim:
        created = fields.pool_info()["created"]
        mass = desc.body_mass.sum()
        for _batch in range(3):
            sim.run(300)
            d = sim.discs()
            pos = free_positions(np.full(20, R), (0.2, 0.8, 0.45, 0.6), d.position, d.radius, rng)
            new = td.WorldBuilder(materials=[mat])
            for p in pos[~np.isnan(pos[:, 0])]:
                new.add_disc(radius=R, position=tuple(p), velocity=(0.0, -0.5))
            added = sim.insert(new)
            mass += 2650.0 * math.pi * R * R * len(added)
            c = sim.contacts()
            fresh = np.isin(c.body_i, added) | np.isin(c.body_j, added)
            assert not np.any(c.overlap[fresh] > 0)  # no overlap at entry
        assert sim.description.body_mass.sum() == pytest.approx(mass, rel=1e-12)
        assert sim.world.body_count == 1 + 60
        sim.run(500)
        assert np.all(np.isfinite(sim.bodies().position))
        # a body on top of another is refused, and nothing is added
        over = td.WorldBuilder(materials=[mat])
        over.add_disc(radius=R, position=tuple(sim.bodies().position[5] + [0.5 * R, 0.0]))
        with pytest.raises(ValueError, match="overlaps"):
            sim.insert(over)
        assert sim.world.body_count == 61
        assert fields.pool_info()["created"] == created
        many = td.WorldBuilder(materials=[mat])
        cap = sim.world.slot.body_capacity  # reserve 200 rounds up to the capacity class
        for k in range(cap):
            many.add_disc(radius=R, position=(0.02 + 0.021 * (k % 55), 0.7 + 0.021 * (k // 55)))
        with pytest.raises(ValueError, match="reserve"):
            sim.insert(many)


def test_servo_segment_wall_holds_its_force():
    """A platen of one segment under a force servo presses a row of discs onto the floor: the
    discs' force on it settles at the target (1e-3), the floor carries target + weight."""
    target = 50.0  # N per m
    platen = SegmentWall(points=[(0.05, 0.05 + 2 * R + 0.001), (0.35, 0.05 + 2 * R + 0.001)], kn=KN,
                         ks=KN, friction=0.5, servo_force=target, servo_direction=(0.0, -1.0),
                         servo_speed=0.05)
    pos = [(0.07 + 2.2 * R * k, 0.05 + R) for k in range(12)]
    mat = td.Material(density=2650.0, kn=KN, ks=KN, friction=0.5)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(0.4, 0.4, y0=0.05 - 0.05, x0=0.0))
    for p in pos:
        b.add_disc(radius=R, position=p)
    walls = (td.Wall(0.0, KN), td.Wall(0.4, KN), td.Wall(0.05, KN), td.Wall(0.4, KN))
    desc = b.finalize(gravity=(0.0, -G), local_damping=0.7, segment_walls=[platen], walls=walls)
    with td.Simulation(desc) as sim:
        sim.run_until(unbalanced=1e-6, steps=200_000, check_interval=1000)
        load = sim.wall_loads().segment_walls
        assert load.force[0, 1] == pytest.approx(target, rel=1e-3)  # the discs push it up
        weight = desc.body_mass.sum() * G
        assert sim.wall_loads().box_force[2] == pytest.approx(target + weight, rel=1e-3)
        assert load.contact_count[0] == 12


@pytest.mark.slow
def test_bounce_on_a_segment_has_the_materials_restitution():
    """A disc dropped on a tilted segment rebounds with e of its material along the normal
    (damped contacts on segment walls; the default step: within 0.5 %)."""
    e = 0.5
    th = math.radians(10.0)
    n = np.array([math.sin(th), math.cos(th)])
    mat = td.Material(density=2650.0, kn=KN, ks=0.0, friction=0.0, restitution=e)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(1.2, 1.2))
    p = np.array([0.5, 0.5])
    b.add_disc(radius=R, position=tuple(p + (R + 0.002) * n), velocity=tuple(-1.0 * n))
    wall = SegmentWall(points=[tuple(p - 0.3 * np.array([n[1], -n[0]])),
                               tuple(p + 0.3 * np.array([n[1], -n[0]]))], kn=KN)
    with td.Simulation(b.finalize(segment_walls=[wall])) as sim:
        sim.run(duration=0.006)
        v = sim.bodies().velocity[0]
    assert v @ n == pytest.approx(e * 1.0, rel=5e-3)


@pytest.mark.slow
def test_a_new_simulation_reports_no_forces_of_an_earlier_one():
    """Fields are reused from world to world: a new simulation starts with no forces."""
    def scene(y):
        b = td.WorldBuilder(materials=[td.Material(kn=1e6, ks=1e6, friction=0.5)],
                            walls=td.box_walls(1, 1))
        for k in range(5):
            b.add_disc(radius=0.01, position=(0.1 + 0.05 * k, y))
        return b.finalize(gravity=(0, -9.81), local_damping=0.7)
    with td.Simulation(scene(0.0099)) as a:
        a.run(2000)
        assert np.any(a.discs().force != 0)
    with td.Simulation(scene(0.009)) as b:
        assert np.all(b.discs().force == 0)
        assert b.run_until(unbalanced=1e-2, duration=0.5) == "unbalanced" and b.step_count > 0
        b.set_local_damping(0.0)
        assert b.description.local_damping == 0.0 and b.effects.local_damping
        with pytest.raises(ValueError, match="local_damping"):
            b.set_local_damping(1.5)


def test_segment_contacts_are_reported_across_a_rebuild():
    """A rebuild keeps each near segment's last contact: the report right after it is the one
    before it."""
    walls = [_wall([(0.2, 0.5), (0.8, 0.5)])]
    x = np.array([0.5, 0.5 + R - 1e-4])
    desc = _disc_world([x], walls)
    with td.Simulation(desc, dt=1e-7) as sim:
        sim.run(1)
        before = sim.wall_contacts().segment_walls
        sim.rebuild()
        after = sim.wall_contacts().segment_walls
        assert before.contact_count == after.contact_count == 1
        np.testing.assert_array_equal(before.force, after.force)
        np.testing.assert_array_equal(before.point, after.point)


def test_a_centre_exactly_on_a_segment_is_pushed_off_finite():
    """A disc whose centre lies exactly on a segment (distance 0: the direction from the contact
    point to the centre is undefined) is pushed along the segment's normal, against its motion
    relative to the wall (thrown up, off it), and every value stays finite. (Before: 0 / 0, NaN
    positions after a few steps.)"""
    wall = _wall([(0.2, 0.5), (0.8, 0.5)])
    desc = _disc_world([(0.5, 0.5)], [wall])   # under gravity: the scene kind the tests share
    with pytest.raises(ValueError, match="centre lies 0 m from a segment wall"):
        td.Simulation(desc)                    # refused unless the scene is meant so
    with td.Simulation(desc, max_overlap=1.0) as sim:
        sim.set_body_motion([0], velocity=(0.0, -0.01))  # moving down into it: pushed back up
        sim.run(20)
        x, v = sim.bodies().position[0], sim.bodies().velocity[0]
        assert x[1] - 0.5 >= 0.5 * R and v[1] > 0   # thrown up, off the segment
        sim.run(2000)   # on through its flight (the box's lid, its fall back)
        assert np.all(np.isfinite(sim.bodies().position)) and np.all(np.isfinite(sim.bodies().velocity))
        assert np.all(np.isfinite(sim.wall_loads().segment_walls.force))


def test_insert_refuses_a_disc_on_a_segment_wall():
    """insert checks the segment walls as well as the discs: a disc centred on a segment (or
    overlapping one by more than max_overlap x its radius) is refused and nothing is added; one
    clear of it goes in."""
    mat = td.Material(density=2650.0, kn=KN, ks=KN, friction=0.5)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(1.2, 1.2))
    b.add_disc(radius=R, position=(0.5, 0.8))
    desc = b.finalize(gravity=(0.0, -G), segment_walls=[_wall([(0.2, 0.5), (0.8, 0.5)])])
    with td.Simulation(desc, reserve=(8, 8)) as sim:
        sim.run(10)
        for y, ok in ((0.5, False), (0.5 + 0.5 * R, False), (0.5 + 1.01 * R, True)):
            new = td.WorldBuilder(materials=[mat])
            new.add_disc(radius=R, position=(0.3, y))
            count = sim.world.body_count
            if ok:
                sim.insert(new)
                assert sim.world.body_count == count + 1
            else:
                with pytest.raises(ValueError, match="segment wall"):
                    sim.insert(new)
                assert sim.world.body_count == count
        new = td.WorldBuilder(materials=[mat])
        new.add_disc(radius=R, position=(0.6, 0.5 + 0.5 * R))
        sim.insert(new, max_overlap=0.6)   # half its radius inside: allowed at 0.6


def test_a_feed_of_larger_discs_needs_max_radius_and_then_rests_on_the_bed():
    """insert refuses a disc larger than the grid was made for, naming max_radius; with
    max_radius given it takes discs twice the scene's largest, and they come to rest on the
    bed (contacts found through the grid: a missed contact would let them sink through)."""
    from taichidem.sample import free_positions
    mat = td.Material(density=2650.0, kn=KN, ks=KN, friction=0.5)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(0.3, 0.3))
    for k in range(15):  # a bed of touching discs from wall to wall
        b.add_disc(radius=R, position=(R + 2 * R * k, R))
    desc = b.finalize(gravity=(0.0, -G), local_damping=0.7)
    big = td.WorldBuilder(materials=[mat])
    big.add_disc(radius=2 * R, position=(0.1, 0.1))
    with td.Simulation(desc, reserve=(20, 20)) as sim:
        with pytest.raises(ValueError, match="max_radius"):
            sim.insert(big)
        assert sim.world.body_count == 15
    with pytest.raises(ValueError, match="max_radius"):
        td.Simulation(desc, max_radius=-1.0)
    with td.Simulation(desc, reserve=(20, 20), max_radius=2 * R) as sim:
        rng = np.random.default_rng(4)
        d = sim.discs()
        pos = free_positions(np.full(4, 2 * R), (0.03, 0.25, 0.06, 0.2), d.position, d.radius, rng)
        feed = td.WorldBuilder(materials=[mat])
        for p in pos[~np.isnan(pos[:, 0])]:
            feed.add_disc(radius=2 * R, position=tuple(p))
        added = sim.insert(feed)
        assert len(added) >= 2
        sim.run_until(unbalanced=1e-4, steps=200_000, check_interval=1000)
        y = sim.bodies().position[added, 1]
        assert np.all(y > 2.5 * R), y   # on the bed of small discs (y ~ 3.8 R), not through it (2 R)
