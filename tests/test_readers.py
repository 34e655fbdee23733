"""Particle files of other codes (issue 24): CSV tables, LAMMPS data files and dumps read into a
scene. Known answers: a LAMMPS export read back gives the state it was written from; a molecule
of two discs becomes one rigid body of their summed mass and inertia; a scaled dump is unscaled
by its box. Bad files are refused with one ValueError naming the line or column."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import taichidem as td
from taichidem.sample import readers


def small_scene():
    """12 discs of two materials with velocities and spins, and a three-disc clump."""
    b = td.WorldBuilder(materials=[td.Material(density=2000.0, friction=0.4), td.Material(density=3000.0)],
                        walls=td.box_walls(0.1, 0.1))
    rng = np.random.default_rng(4)
    for k in range(12):
        b.add_disc(radius=float(rng.uniform(0.002, 0.004)), position=(0.01 + 0.02 * (k % 4), 0.01 + 0.02 * (k // 4)),
                   velocity=tuple(rng.normal(0, 0.1, 2)), spin=float(rng.normal(0, 3)), material=k % 2)
    b.add_clump(td.make_particle(6, 0.01, np.random.default_rng(1)), position=(0.05, 0.08), angle=0.3,
                velocity=(0.05, -0.02), spin=1.5)
    return b.finalize()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from taichidem.record.lammps import write_lammps
    folder = tmp_path_factory.mktemp("lmp")
    with td.Simulation(small_scene()) as sim:
        write_lammps(folder, sim, synchronize=False, steps=0)
        discs, bodies, desc = sim.discs(), sim.bodies(), sim.description
    return folder, discs, bodies, desc


@pytest.mark.slow
def test_lammps_export_reads_back(exported):
    """read_lammps_data of taichidem's export: every disc's position and radius bit for bit, the
    molecule = body + 1, the type = material + 1, a free disc's mass, velocity and spin those of
    its body (mass to 1e-15: the file holds m / (4/3 pi r^3))."""
    folder, discs, bodies, desc = exported
    p = td.read_particles(folder / "data.lmp")
    assert p.count == len(discs.radius)
    np.testing.assert_array_equal(p.position, discs.position)
    np.testing.assert_array_equal(p.radius, discs.radius)
    np.testing.assert_array_equal(p.body, discs.body + 1)
    np.testing.assert_array_equal(p.type, desc.disc_material + 1)
    single = np.flatnonzero(np.bincount(discs.body)[discs.body] == 1)
    b = discs.body[single]
    np.testing.assert_allclose(p.mass[single], desc.body_mass[b], rtol=1e-15)
    np.testing.assert_array_equal(p.velocity[single], bodies.velocity[b])
    np.testing.assert_array_equal(p.spin[single], bodies.spin[b])


def test_builder_from_a_lammps_file_makes_the_free_discs(exported):
    """builder_from the export (two materials, taichidem's walls): the 12 free discs come back as
    bodies at their positions, with their materials, masses (1e-15) and velocities; the clump's
    discs as one rigid body of their summed mass (what fix rigid computes), moving as the clump."""
    folder, discs, bodies, desc = exported
    p = td.read_particles(folder / "data.lmp")
    again = td.builder_from(p, materials=desc.materials, walls=desc.walls, rigid=True).finalize()
    assert again.body_count == desc.body_count == 13
    np.testing.assert_array_equal(again.body_position[:12], desc.body_position[:12])
    np.testing.assert_array_equal(again.disc_material, desc.disc_material)
    np.testing.assert_allclose(again.body_mass[:12], desc.body_mass[:12], rtol=1e-15)
    clump = np.flatnonzero(discs.body == 12)
    assert again.body_mass[12] == pytest.approx(float(p.mass[clump].sum()), rel=1e-15)
    np.testing.assert_allclose(again.body_velocity[12], bodies.velocity[12], rtol=1e-12, atol=1e-15)
    assert again.body_spin[12] == pytest.approx(bodies.spin[12], rel=1e-12)


def test_a_molecule_is_the_rigid_body_of_its_discs(tmp_path):
    """A CSV molecule of two equal discs (mass m, radius r) at x = +-a about (0.05, 0.05): one
    body of mass 2m at their midpoint, inertia 2m (r^2 / 2 + a^2); a lone disc stays a disc."""
    m, r, a = 0.3, 0.004, 0.006
    path = tmp_path / "p.csv"
    path.write_text("# two molecules\nid,x,y,radius,mass,body\n"
                    f"1,{0.05 - a},0.05,{r},{m},7\n2,{0.05 + a},0.05,{r},{m},7\n3,0.02,0.02,{r},{m},8\n")
    p = td.read_particles(path)
    desc = td.builder_from(p, rigid=True).finalize()
    assert desc.body_count == 2
    assert desc.body_mass[0] == pytest.approx(2 * m, rel=1e-15)
    np.testing.assert_allclose(desc.body_position[0], (0.05, 0.05), rtol=1e-15)
    assert desc.body_inertia[0] == pytest.approx(2 * m * (r * r / 2 + a * a), rel=1e-12)
    assert desc.body_inertia[1] == pytest.approx(m * r * r / 2, rel=1e-15)
    apart = td.builder_from(p, rigid=False).finalize()
    assert apart.body_count == 3


def test_a_csv_without_mass_takes_the_material_density(tmp_path):
    """Whitespace columns, diameters, no mass: each disc gets rho pi r^2 of its material; walls
    enclose the discs with the largest radius (3 mm) to spare."""
    path = tmp_path / "p.txt"
    path.write_text("x y d vx\n0.01 0.02 0.004 0.5\n0.03 0.02 0.006 -0.5\n")
    p = readers.read_csv(path)
    np.testing.assert_array_equal(p.radius, [0.002, 0.003])
    desc = td.builder_from(p, materials=[td.Material(density=1500.0)]).finalize()
    np.testing.assert_allclose(desc.body_mass, 1500.0 * math.pi * np.array([0.002, 0.003]) ** 2, rtol=1e-15)
    assert [w.position for w in desc.walls] == pytest.approx([0.005, 0.036, 0.014, 0.026])
    np.testing.assert_array_equal(desc.body_velocity[:, 0], [0.5, -0.5])


DUMP = """ITEM: TIMESTEP
0
ITEM: NUMBER OF ATOMS
2
ITEM: BOX BOUNDS pp pp pp
0.0 0.2
-0.1 0.1
-0.5 0.5
ITEM: ATOMS id type xs ys radius vx vy omegaz c_ke
2 1 0.5 0.5 0.003 0 0 0 1.0
1 1 0.25 0.75 0.002 1 2 3 2.0
ITEM: TIMESTEP
100
ITEM: NUMBER OF ATOMS
2
ITEM: BOX BOUNDS pp pp pp
0.0 0.4
0.0 0.1
-0.5 0.5
ITEM: ATOMS id type xs ys radius vx vy omegaz c_ke
1 1 0.5 0.5 0.002 1 2 3 2.0
2 1 0.25 0.5 0.003 0 0 0 1.0
"""


def test_a_scaled_dump_is_unscaled_by_its_box(tmp_path):
    """Two frames with scaled coordinates: frame 0 and the last, each unscaled by its own box,
    rows in id order, the unknown column c_ke left out."""
    path = tmp_path / "run.dump"
    path.write_text(DUMP)
    first = td.read_particles(path, frame=0)
    np.testing.assert_array_equal(first.id, [1, 2])
    np.testing.assert_allclose(first.position, [[0.05, 0.05], [0.1, 0.0]], atol=1e-17)
    np.testing.assert_array_equal(first.spin, [3.0, 0.0])
    last = td.read_particles(path)
    np.testing.assert_allclose(last.position, [[0.2, 0.05], [0.1, 0.05]], atol=1e-17)
    assert last.box == (0.0, 0.4, 0.0, 0.1)


def test_molecule_zero_marks_free_discs(tmp_path):
    """LAMMPS's molecule 0 is no molecule: its discs stay single bodies under rigid=True."""
    path = tmp_path / "p.csv"
    path.write_text("id,x,y,radius,mol\n1,0.02,0.02,0.004,0\n2,0.04,0.02,0.004,0\n"
                    "3,0.06,0.02,0.004,5\n4,0.066,0.02,0.004,5\n")
    assert td.builder_from(td.read_particles(path), rigid=True).finalize().body_count == 3


BAD = [
    ("empty.csv", "", "empty"),
    ("nohead.csv", "x,y\n0.1,0.1\n", "no radius (or diameter) column"),
    ("unknown.csv", "x,y,radius,colour\n0.1,0.1,0.01,red\n", "unknown column(s) colour"),
    ("text.csv", "x,y,radius\n0.1,abc,0.01\n", "line 2: y='abc' is not a number"),
    ("short.csv", "x,y,radius\n0.1,0.1\n", "line 2: 2 values, 3 expected"),
    ("negative.csv", "x,y,radius\n0.1,0.1,-0.01\n", "radius -0.01; radii must be > 0"),
    ("nan.csv", "x,y,radius\nnan,0.1,0.01\n", "position of particle 1 is not finite"),
    ("twice.csv", "id,x,y,radius\n1,0.1,0.1,0.01\n1,0.2,0.1,0.01\n", "ids repeat"),
    ("style.data", "title\n\n1 atoms\n0 1 xlo xhi\n0 1 ylo yhi\n\nAtoms # full\n\n1 1 1 0 0.5 0.5 0\n",
     "atom style 'full' is not read"),
    ("frames.dump", DUMP, "frame=5: the dump has 2 frame(s)"),
    ("inf-id.csv", "id,x,y,r\ninf,0,0,1\n", "the id column must hold integers"),
    ("long.csv", "x,y,radius\n0.1,0.1,0.01,7\n", "line 2: 4 values, 3 expected"),
    ("box.data", "title\n\n1 atoms\nabc 1 xlo xhi\n0 1 ylo yhi\n\nAtoms # sphere\n\n1 1 0.1 1 0.5 0.5 0\n",
     "line 4: 'abc 1 xlo xhi': two numbers expected"),
    ("velocity.data", "title\n\n1 atoms\n0 1 xlo xhi\n0 1 ylo yhi\n\nAtoms # sphere\n\n1 1 0.1 1 0.5 0.5 0\n"
     "\nVelocities\n\ninf 0 0 0 0 0 0\n", "Velocities ids must be integers"),
    ("onebox.dump", DUMP.replace("0.0 0.2\n", "0.0\n"), "no readable 'ITEM: BOX BOUNDS'"),
]


@pytest.mark.parametrize("name, text, words", BAD, ids=[b[0] for b in BAD])
def test_bad_files_are_refused_in_one_line(tmp_path, name, text, words):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        td.read_particles(path, frame={"frames.dump": 5, "onebox.dump": 0}.get(name, -1))
    assert words in str(info.value)
    assert "\n" not in str(info.value)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(alphabet="0123456789.,-e xyrdiadmsITEM:\n#", max_size=200))
def test_any_text_is_read_or_refused_with_value_error(tmp_path, text):
    """Hypothesis: whatever the text, read_particles returns particles or raises ValueError."""
    path = tmp_path / "any.csv"
    path.write_text(text)
    try:
        p = td.read_particles(path)
    except ValueError:
        return
    assert p.count > 0 and np.all(p.radius > 0)
