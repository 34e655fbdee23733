"""The periodic cell with Lees-Edwards boundaries (docs/shear.md) against known answers: a disc
crossing each boundary keeps its momentum and energy (and, across a sheared boundary, its
velocity relative to the mean flow); two discs in contact across a boundary feel the force they
feel inside; a lattice moving with the mean shear flow stays in it; a dilute gas's stress is
its kinetic stress plus the Enskog collisional part; the stress servo holds its pressure;
checkpoints continue bit for bit; bad settings are refused."""
import math

import numpy as np
import pytest

import taichidem as td

R = 0.004
KN = 1e7
RHO = 2650.0


def _cell_world(bodies, *, width=0.1, height=0.1, shear_rate=0.0, pressure=None, friction=0.5,
                restitution=None, clumps=(), max_strain_rate=1.0):
    """A periodic cell of discs ``bodies`` [(x, y, vx, vy, r)], and two-disc clumps [(r, x, y)]."""
    mat = td.Material(density=RHO, kn=KN, ks=KN, friction=friction, restitution=restitution)
    b = td.WorldBuilder(materials=[mat], cell=td.PeriodicCell(width, height, shear_rate=shear_rate,
                                                               pressure=pressure, max_strain_rate=max_strain_rate))
    for x, y, vx, vy, r in bodies:
        b.add_disc(radius=r, position=(x, y), velocity=(vx, vy))
    for r, x, y in clumps:
        m = RHO * 2 * math.pi * (0.7 * r) ** 2
        b.add_body(disc_offset=[(-0.6 * r, 0.0), (0.6 * r, 0.0)], disc_radius=[0.7 * r, 0.7 * r], mass=m,
                   inertia=m * ((0.6 * r) ** 2 + 0.5 * (0.7 * r) ** 2), position=(x, y), angle=float(x * 100))
    return b.finalize()


@pytest.mark.slow
def test_disc_crossing_each_boundary_keeps_momentum_and_energy():
    """One disc alone, moving diagonally: after crossing the right and the top boundary many
    times its velocity is the same bytes, its energy the same, and its position the straight
    line's modulo the cell (1e-12 m)."""
    v = np.array([3.1, 2.3])
    with td.Simulation(_cell_world([(0.05, 0.05, *v, R)]), dt=1e-5) as sim:
        sim.run(20000)   # 0.2 s: 6 crossings in x, 4 in y
        b = sim.bodies()
        assert np.array_equal(b.velocity[0], v)
        expect = np.mod(0.05 + v * sim.time, 0.1)
        assert np.allclose(np.mod(b.position[0], 0.1), expect, atol=1e-12)
        assert sim.energy().kinetic == pytest.approx(0.5 * RHO * math.pi * R * R * v.dot(v), rel=1e-14)
        assert sim.rebuild_count > 10


def test_disc_crossing_a_sheared_boundary_keeps_its_velocity_in_the_mean_flow():
    """Under Lees-Edwards shear a disc crossing the top comes in at the bottom with its x
    velocity less shear_rate x H (u(top) - u(bottom)): its velocity relative to the mean flow
    u(y) across the boundary is kept; the shift D grows at shear_rate x H."""
    rate, h = 20.0, 0.1
    u = lambda y: rate * (y - 0.5 * h)   # noqa: E731
    y0 = 0.09
    v = np.array([u(y0) + 0.3, 1.7])
    with td.Simulation(_cell_world([(0.05, y0, *v, R)], shear_rate=rate), dt=1e-5) as sim:
        sim.run(3000)   # crosses the top once (at 0.0059 s), and wraps at a rebuild after that
        sim.rebuild()
        b = sim.bodies()
        y = b.position[0, 1]
        assert y < 0.5 * h
        assert b.velocity[0, 0] == pytest.approx(v[0] - rate * h, abs=1e-12)
        assert b.velocity[0, 1] == v[1]
        cell = sim.cell()
        assert cell.strain == pytest.approx(rate * sim.time, rel=1e-12)
        assert cell.shift == pytest.approx(np.mod(rate * h * sim.time, 0.1), abs=1e-12)


def _pair_forces(x0, y0, *, width=0.1, height=0.1, shear_rate=0.0, steps=30):
    """Two frictional discs pressed together and sliding, centred at (x0, y0) (disc 1 to the
    upper right of disc 0); their forces and spins after ``steps`` steps."""
    d = np.array([0.6, 0.8]) * (2 * R - 0.0002)
    vrel = np.array([0.05, -0.02])
    bodies = [(x0 - d[0] / 2, y0 - d[1] / 2, 0.0, 0.0, R), (x0 + d[0] / 2, y0 + d[1] / 2, *vrel, R)]
    if shear_rate:   # the same relative motion seen through the top boundary's moving image
        bodies = [(x, y, vx + shear_rate * (y - height / 2), vy, r) for x, y, vx, vy, r in bodies]
    with td.Simulation(_cell_world(bodies, width=width, height=height, shear_rate=shear_rate), dt=1e-6,
                       max_overlap=None) as sim:
        sim.run(steps)
        c = sim.contacts()
        return sim.discs().force, sim.bodies().spin, c


@pytest.mark.parametrize("where", ["right", "top", "corner"])
def test_a_contact_across_a_boundary_is_the_contact_inside(where):
    """A pair across the right boundary, the top one or the corner is the same contact as
    inside the cell: the same normal and shear force, the same torques (1e-9 relative)."""
    inside_f, inside_w, inside_c = _pair_forces(0.05, 0.05)
    x0, y0 = {"right": (0.1, 0.05), "top": (0.05, 0.1), "corner": (0.1, 0.1)}[where]
    f, w, c = _pair_forces(x0, y0)
    assert len(inside_c.disc_i) == len(c.disc_i) == 1
    assert np.allclose(f, inside_f, rtol=1e-9, atol=1e-9 * np.abs(inside_f).max())
    assert np.allclose(w, inside_w, rtol=1e-9, atol=1e-9 * np.abs(inside_w).max())
    assert c.normal_force[0] == pytest.approx(inside_c.normal_force[0], rel=1e-9)
    assert np.allclose(c.normal, inside_c.normal, atol=1e-9)


def test_a_contact_across_a_sheared_boundary_sees_the_image_velocity():
    """Across the top of a sheared cell, two discs moving with the mean flow plus the same
    relative velocity feel the force of the unsheared pair (the image carries shear_rate x H)."""
    inside_f, _, _ = _pair_forces(0.05, 0.05, steps=30)
    f, _, c = _pair_forces(0.05, 0.1, shear_rate=5.0, steps=30)
    assert len(c.disc_i) == 1
    # the mean flow's own shear between the two centres adds rate x dy to their relative
    # velocity: small against vrel but not zero, so a looser tolerance than the unsheared case
    assert np.allclose(f, inside_f, rtol=0.05, atol=0.05 * np.abs(inside_f).max())


def test_a_lattice_in_the_mean_shear_flow_stays_in_it():
    """Discs on a lattice with rows far enough apart to pass each other, each moving at the mean
    flow u(y): after the rows have slid past each other and crossed the boundaries for a
    shear strain of 2, every disc still moves at u(y) of where it is (1e-9 m/s) and the kinetic
    stress about the mean flow stays 0."""
    rate, h = 50.0, 0.1
    bodies = []
    for iy in range(5):
        for ix in range(5):
            y = (iy + 0.5) * h / 5
            bodies.append(((ix + 0.5) * 0.02, y, rate * (y - h / 2), 0.0, 0.004))
    with td.Simulation(_cell_world(bodies, shear_rate=rate), dt=2e-5) as sim:
        sim.run(2000)    # strain 2
        sim.rebuild()
        b = sim.bodies()
        assert sim.contacts().disc_i.size == 0
        assert np.allclose(b.velocity[:, 0], rate * (b.position[:, 1] - h / 2), atol=1e-9)
        assert np.all(b.velocity[:, 1] == 0.0)
        assert np.abs(sim.cell().kinetic_stress).max() < 1e-12
        assert sim.cell().strain == pytest.approx(2.0, rel=1e-9)


@pytest.mark.slow
def test_dilute_gas_stress_is_kinetic_plus_enskog():
    """An elastic gas at area fraction 0.05 in a periodic cell: the kinetic stress is
    sum m v v / A of the bodies (1e-12), and the collisional part of the pressure, time
    averaged, is the Enskog value 2 phi g(phi) of the kinetic one (g of Henderson's
    equation of state, (1 - 7 phi / 16) / (1 - phi)^2) within 25 %."""
    rng = np.random.default_rng(3)
    n, r, L = 200, 0.002, 0.1
    phi = n * math.pi * r * r / L ** 2
    pos = []
    while len(pos) < n:
        p = rng.uniform(0, L, 2)
        if all(np.hypot(*((p - q + L / 2) % L - L / 2)) > 2.2 * r for q in pos):
            pos.append(p)
    vel = rng.normal(0, 1.0, (n, 2))
    vel -= vel.mean(axis=0)
    bodies = [(*p, *v, r) for p, v in zip(pos, vel)]
    with td.Simulation(_cell_world(bodies, width=L, height=L, friction=0.0), dt=2e-6) as sim:
        ratios = []
        sim.run(2000)
        for _ in range(200):
            sim.run(100)
            c = sim.cell()
            ratios.append(np.trace(c.contact_stress) / np.trace(c.kinetic_stress))
        b = sim.bodies()
        m = RHO * math.pi * r * r
        kin = (m * b.velocity[:, :, None] * b.velocity[:, None, :]).sum(axis=0) / L ** 2
        assert np.allclose(sim.cell().kinetic_stress, kin, rtol=1e-12, atol=1e-12 * np.abs(kin).max())
    g = (1 - 7 * phi / 16) / (1 - phi) ** 2
    assert np.mean(ratios) == pytest.approx(2 * phi * g, rel=0.25)


def _dense_cell(seed=1, n=120, *, pressure=1e5, shear_rate=0.0, clumps=False):
    """n discs (radius 2 mm +- 20 %; every third a two-disc clump) on a loose lattice in an 80 mm
    cell, the servo compressing it to ``pressure`` at up to 20 /s."""
    rng = np.random.default_rng(seed)
    L = 0.08
    r = rng.uniform(0.8, 1.2, n) * 0.002
    side = int(math.ceil(math.sqrt(n)))
    bodies, cl = [], []
    for k in range(n):
        x, y = (k % side + 0.5) * L / side, (k // side + 0.5) * L / side
        if clumps and k % 3 == 0:
            cl.append((r[k], x, y))
        else:
            bodies.append((x, y, *rng.normal(0, 0.05, 2), r[k]))
    return _cell_world(bodies, width=L, height=L, pressure=pressure, shear_rate=shear_rate,
                       restitution=0.5, clumps=cl, max_strain_rate=20.0)


@pytest.mark.slow
def test_the_servo_holds_the_cell_at_its_pressure():
    """A gas compressed by the servo to 1e5 Pa settles into a packing whose sigma_yy is the
    target within 1 % (averaged over the last 2000 steps); compressed along y alone, its
    sigma_xx is the smaller, at an at-rest ratio K0 between 0.3 and 1."""
    with td.Simulation(_dense_cell()) as sim:
        sim.run(15000)
        syy, sxx = [], []
        for _ in range(20):
            sim.run(100)
            s = sim.cell().stress
            syy.append(s[1, 1])
            sxx.append(s[0, 0])
        assert np.mean(syy) == pytest.approx(1e5, rel=0.01)
        assert 0.3 < np.mean(sxx) / np.mean(syy) < 1.0
        assert sim.cell().size[1] < 0.08


@pytest.mark.slow
def test_checkpoint_of_a_sheared_cell_continues_bit_for_bit(tmp_path):
    """A sheared cell of discs and clumps under the pressure servo, saved and restored halfway,
    ends in the same bytes as the run straight through (positions, velocities, the cell)."""
    desc = _dense_cell(seed=2, n=60, shear_rate=5.0, clumps=True)
    with td.Simulation(desc) as sim:
        sim.run(3000)
        sim.save(tmp_path / "c.npz")
        sim.run(3000)
        whole = sim.state_dict()
    with td.Simulation.load(tmp_path / "c.npz") as sim:
        sim.run(3000)
        part = sim.state_dict()
    for k in ("body_position", "body_velocity", "body_spin", "cell", "list_image", "list_shear"):
        assert np.array_equal(whole[k], part[k]), k


@pytest.mark.slow
def test_parts_mode_sums_the_cell_stress_from_every_part():
    """The parts mode (2 parts) gives the serial mode's cell stress (1e-9 relative: the sums
    are taken in another order)."""
    out = []
    for mode, parts in (("serial", None), ("parts", 2)):
        with td.Simulation(_dense_cell(seed=4, n=80, shear_rate=2.0), mode=mode, parts=parts) as sim:
            sim.run(500)
            out.append(sim.cell().stress)
    assert np.allclose(out[0], out[1], rtol=1e-9, atol=1e-9 * np.abs(out[0]).max())


@pytest.mark.parametrize("kw, name", [
    (dict(width=-1.0, height=1.0), "cell.width"),
    (dict(width=1.0, height=0.0), "cell.height"),
    (dict(width=1.0, height=1.0, shear_rate=-2.0), "cell.shear_rate"),
    (dict(width=1.0, height=1.0, pressure=-5.0), "cell.pressure"),
    (dict(width=1.0, height=1.0, gain=1.5), "cell.gain"),
    (dict(width=1.0, height=1.0, max_strain_rate=0.0), "cell.max_strain_rate"),
])
def test_bad_cell_settings_are_refused(kw, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        td.PeriodicCell(**kw)


def test_a_cell_under_three_contact_cells_is_refused():
    with pytest.raises(ValueError, match="3 contact cells"):
        td.Simulation(_cell_world([(0.005, 0.005, 0, 0, R)], width=0.02, height=0.1))


def test_walls_and_cell_together_are_refused():
    with pytest.raises(ValueError, match="periodic cell has no walls"):
        td.WorldBuilder(walls=td.box_walls(1, 1), cell=td.PeriodicCell(1, 1))


def test_a_frame_draws_the_cell_now_and_no_chain_across_it():
    """A snapshot of a periodic scene has the cell's outline now as its walls and leaves out the
    force chains across the boundary (their centroids lie on opposite sides)."""
    with td.Simulation(_dense_cell(seed=5, n=60)) as sim:
        sim.run(4000)
        snap = td.snapshot_of(sim)
        c = sim.cell()
        assert snap.walls == pytest.approx((c.origin[0], c.origin[0] + c.size[0], c.origin[1],
                                            c.origin[1] + c.size[1]))
        pos = snap.body_position
        gap = np.abs(pos[snap.contact_body[:, 0]] - pos[snap.contact_body[:, 1]])
        assert len(gap) and np.all(gap < 0.5 * c.size)


def test_lammps_export_of_a_cell_refuses_its_servo_and_writes_a_tilted_box(tmp_path):
    """The LAMMPS deck of a periodic cell is a triclinic periodic box sheared by fix deform; the
    pressure servo has no counterpart there and is refused with one line (drop it: constant
    volume)."""
    with td.Simulation(_dense_cell(seed=6, n=40, shear_rate=2.0)) as sim:
        sim.run(200)
        with pytest.raises(ValueError, match="pressure servo"):
            td.write_lammps(tmp_path / "a", sim, drop=("viscous_damping",))
        ex = td.write_lammps(tmp_path / "b", sim, drop=("cell_servo", "viscous_damping"))
        deck = ex.deck.read_text()
        assert "boundary p p p" in deck and "fix shear all deform 1 xy erate 2.0 remap v" in deck
        assert " xy xz yz" in ex.data.read_text()


def test_paraview_frame_draws_contacts_to_the_images(tmp_path):
    """A ParaView frame of a sheared cell: every contact line is shorter than the two discs'
    radii (a contact across a boundary ends at an image point, point data image = 1), and the
    walls file is the cell's outline now."""
    meshio = pytest.importorskip("meshio")
    with td.Simulation(_dense_cell(seed=7, n=60, shear_rate=5.0)) as sim:
        sim.run(4000)
        files = td.save_vtk(tmp_path / "f.vtu", sim)
        c = sim.cell()
        n = sim.world.disc_count
    m = meshio.read(files[0])
    image, radius = m.point_data["image"], m.point_data["radius"]
    lines = m.cells[0].data
    length = np.linalg.norm(m.points[lines[:, 1]] - m.points[lines[:, 0]], axis=1)
    assert np.all(length < radius[lines[:, 0]] + radius[lines[:, 1]])
    assert image.sum() > 0 and np.all(image[:n] == 0) and np.all(image[n:] == 1)
    w = meshio.read(files[1]).points[:, :2]
    assert w.min(axis=0) == pytest.approx(c.origin) and w.max(axis=0) - w.min(axis=0) == pytest.approx(c.size)
