"""Measures of a granular state against known answers: the force on every disc rebuilt from the
contact tables (it pins their sign conventions), the stress of a box at rest against its walls,
the kinetic stress of a gas, coordination numbers and fabric of hand-made contact sets."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taichidem as td
from taichidem import measure

W, H = 0.1, 0.1


def _packing(*, gravity=(0.0, 0.0), friction=0.5, wall_friction=None, n=60, seed=3, scale=1.0):
    rng = np.random.default_rng(seed)
    mat = td.Material(density=2650.0, kn=1e6, ks=1e6, friction=friction)
    mu_w = friction if wall_friction is None else wall_friction
    walls = td.box_walls(W, H, kn_lateral=1e6, kn_platen=1e6, ks=1e6 if mu_w else 0.0, friction=mu_w)
    b = td.WorldBuilder(materials=[mat], walls=walls)
    cols = 8
    for k in range(n):
        r = float(rng.uniform(0.0040, 0.0052)) * scale
        b.add_disc(radius=r, position=(0.008 + (k % cols) * 0.012, 0.008 + (k // cols) * 0.012))
    return b.finalize(gravity=gravity, local_damping=0.7)


@pytest.fixture(scope="module")
def settled():
    """A frictional packing at rest under gravity tilted by 20 degrees (shear forces on the
    floor, the walls and between discs), settled to an unbalanced ratio of 1e-7."""
    g = 9.81
    th = math.radians(20.0)
    with td.Simulation(_packing(gravity=(g * math.sin(th), -g * math.cos(th)))) as sim:
        sim.run_until(unbalanced=1e-7, steps=400_000, check_interval=2000)
        yield sim


@pytest.mark.slow
def test_the_contact_tables_rebuild_every_discs_force(settled):
    """Summing contact_forces per disc (the force on body a, its opposite on body b) gives the
    force the step applied to each disc (Discs.force): normal and shear, disc-disc and wall
    contacts, with the documented signs. At rest positions do not move between the step and
    the tables, so they agree to 1e-9 of the largest force."""
    cf = measure.contact_forces(settled)
    discs = settled.discs()
    assert settled.world.desc.body_count == discs.disc_count  # plain discs: body = disc
    total = np.zeros_like(discs.force)
    np.add.at(total, cf.body_a, cf.force)
    inner = cf.body_b >= 0
    np.add.at(total, cf.body_b[inner], -cf.force[inner])
    scale = np.abs(discs.force).max()
    assert np.abs(cf.force).max() > 0 and (cf.body_b < 0).sum() > 5
    assert np.abs(total - discs.force).max() < 1e-9 * scale, np.abs(total - discs.force).max() / scale
    walls = settled.wall_contacts()
    assert np.abs(walls.shear_force).max() > 1e-3 * np.abs(walls.normal_force).max()  # friction acts


def test_stress_of_a_box_at_rest_is_its_walls_stress():
    """No gravity, four frictionless servo walls pressing a frictional packing to 20 kPa, at
    rest: the Love-Weber stress over the box is the walls' mean stress, sigma_xx = (F_left +
    F_right) / (2 H), sigma_yy likewise over W, to 1e-6 (the remaining imbalance), symmetric.
    (Walls with friction add the moments of their shear tractions: then the box's stress is
    the walls' traction average, not F / H.)"""
    from taichidem.engine.control import WallControl
    with td.Simulation(_packing(friction=0.3, wall_friction=0.0)) as sim:
        sim.set_wall_control(WallControl(servo=(0, 1, 2, 3), target_stress=2e4, velocity_max=0.05))
        sim.run_until(unbalanced=1e-6, steps=400_000, check_interval=2000)
        sigma = measure.stress(sim)
        loads = sim.wall_loads()
        x0, x1, y0, y1 = sim.box()
        sxx = (loads.box_force[0] + loads.box_force[1]) / 2 / (y1 - y0)
        syy = (loads.box_force[2] + loads.box_force[3]) / 2 / (x1 - x0)
        assert sxx == pytest.approx(2e4, rel=1e-2) and syy == pytest.approx(2e4, rel=1e-2)
        assert sigma[0, 0] == pytest.approx(sxx, rel=1e-6)
        assert sigma[1, 1] == pytest.approx(syy, rel=1e-6)
        assert abs(sigma[0, 1] - sigma[1, 0]) < 1e-6 * sxx  # the bodies' moments balance
        # a region holding no body has no stress; a region must have an area
        assert np.all(measure.stress(sim, (x0, x0 + 1e-4, y0, y0 + 1e-4)) == 0.0)
        with pytest.raises(ValueError, match="region"):
            measure.stress(sim, (0.05, 0.05, 0.0, 0.1))


def test_kinetic_stress_of_a_gas():
    """Discs apart, each moving: the stress is the kinetic part alone, (1/A) sum m v' v'^T
    with v' the velocity less the mass-weighted mean, exactly (to rounding)."""
    rng = np.random.default_rng(9)
    mat = td.Material(density=2650.0, kn=1e6, ks=1e6, friction=0.0)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(W, H))
    v = rng.normal(0.0, 0.01, (9, 2))
    for k in range(9):
        b.add_disc(radius=0.003 + 0.0005 * (k % 3), position=(0.02 + 0.03 * (k % 3), 0.02 + 0.03 * (k // 3)),
                   velocity=tuple(v[k]))
    with td.Simulation(b.finalize()) as sim:
        m = sim.world.desc.body_mass
        vv = sim.bodies().velocity
        vp = vv - (m[:, None] * vv).sum(0) / m.sum()
        want = np.einsum("k,ki,kj->ij", m, vp, vp) / (W * H)
        assert measure.contact_forces(sim).contact_count == 0
        np.testing.assert_allclose(measure.stress(sim), want, rtol=1e-12, atol=0)
        assert np.all(measure.stress(sim, kinetic=False) == 0.0)


def test_coordination_of_hand_made_contacts():
    """A triangle of bodies 0-1-2 (with 0 and 1 touching at two discs), body 3 hanging on 2,
    body 4 alone, body 5 on a wall and on 2: Z = 2 x 5 / 6; the rattlers are 3 (one contact)
    and 4 (none); Z_m = 2 x 4 / 4 over bodies 0, 1, 2, 5 (5 keeps its wall contact)."""
    a = np.array([0, 1, 0, 1, 2, 3, 5, 5])
    b = np.array([1, 0, 2, 2, 3, 2, 2, -1])   # 0-1 twice (two disc contacts), 5 on wall 0 (-1)
    z = measure.coordination_of(a, b, 6)
    assert z.number == pytest.approx(2 * 5 / 6)
    assert list(z.rattlers) == [3, 4]
    assert z.mechanical == pytest.approx(2 * 4 / 4)
    # a chain of three: the ends are rattlers, then the middle one too: nothing left
    chain = measure.coordination_of([0, 1], [1, 2], 3)
    assert chain.number == pytest.approx(4 / 3) and math.isnan(chain.mechanical) and len(chain.rattlers) == 3
    # the same chain between two walls holds: every body has two contacts
    held = measure.coordination_of([0, 0, 1, 2], [-1, 1, 2, -2], 3)
    assert held.mechanical == pytest.approx(4 / 3) and held.rattlers.size == 0


def test_fabric_of_hand_made_normals():
    """All normals along one line: tensor diag(1, 0), anisotropy 2, direction that line; normals
    evenly spread over half a turn (either sign): isotropic, I/2 and anisotropy 0."""
    f = measure.fabric_of([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(f.tensor, [[1.0, 0.0], [0.0, 0.0]])
    assert f.anisotropy == pytest.approx(2.0) and f.direction == pytest.approx(0.0, abs=1e-12)
    th = np.pi * np.arange(12) / 12 + 0.3
    iso = measure.fabric_of(np.column_stack([np.cos(th), np.sin(th)]) * np.where(np.arange(12) % 2, 1, -1)[:, None])
    np.testing.assert_allclose(iso.tensor, np.eye(2) / 2, atol=1e-15)
    assert iso.anisotropy == pytest.approx(0.0, abs=1e-14) and iso.contact_count == 12
    tilted = measure.fabric_of([[math.cos(1.0), math.sin(1.0)]] * 3 + [[1.0, 0.0]])
    assert 0.0 < tilted.direction < 1.0 and tilted.anisotropy < 2.0
    assert math.isnan(measure.fabric_of(np.zeros((0, 2))).anisotropy)


def test_measures_of_a_settled_packing(settled):
    """On a real packing: every body with contacts counts, Z_m >= Z over the bodies kept, the
    fabric is a unit-trace tensor, the stress symmetric to its imbalance; gravity tilted right
    loads the right wall more than the left."""
    z = measure.coordination(settled)
    fab = measure.fabric(settled)
    assert 2.0 < z.number < 6.0 and z.mechanical >= z.number - 1e-12
    assert np.trace(fab.tensor) == pytest.approx(1.0) and 0.0 <= fab.anisotropy <= 2.0
    sigma = measure.stress(settled)
    assert sigma[0, 0] > 0 and sigma[1, 1] > 0
    loads = settled.wall_loads()
    assert loads.box_force[1] > loads.box_force[0]


@settings(max_examples=60, deadline=None)
@given(x0=st.floats(-1, 1), dx=st.floats(-1, 0), y0=st.floats(-1, 1), dy=st.floats(-1, 1))
def test_a_region_without_area_is_refused(gas, x0, dx, y0, dy):
    """A region whose x1 is not above x0 (or y1 not above y0, or not finite) is refused, naming
    the region; nothing else is computed."""
    with pytest.raises(ValueError, match="region"):
        measure.stress(gas, (x0, x0 + dx, y0, y0 + dy))


@settings(max_examples=40, deadline=None)
@given(minimum=st.one_of(st.integers(max_value=0), st.floats(0.1, 5).filter(lambda v: v != int(v))))
def test_a_rattler_threshold_below_one_or_fractional_is_refused(minimum):
    with pytest.raises(ValueError, match="minimum"):
        measure.coordination_of([0], [1], 2, minimum=minimum)


@pytest.fixture(scope="module")
def gas():
    mat = td.Material(density=2650.0, kn=1e6, ks=1e6, friction=0.0)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(W, H))
    b.add_disc(radius=0.003, position=(0.05, 0.05), velocity=(0.01, 0.0))
    with td.Simulation(b.finalize()) as sim:
        yield sim


def test_coarse_grained_fields_integrate_to_the_sums_they_smooth(settled):
    """On a grid reaching 5 kernel widths past the box, the fields summed over the grid cells
    give the total mass, the particles' total area and A x the Love-Weber stress of the box
    (to 1e-4: the Gaussian's tail and the quadrature), and the velocity of bodies at rest is
    ~0; the box's middle has a solid fraction between 0.6 and 0.95."""
    x0, x1, y0, y1 = settled.box()
    w = 0.01
    pad = 5 * w
    n = 121
    f = measure.coarse_grain(settled, (n, n), width=w, region=(x0 - pad, x1 + pad, y0 - pad, y1 + pad))
    cell = (f.x[1] - f.x[0]) * (f.y[1] - f.y[0])
    desc = settled.world.desc
    assert f.density.sum() * cell == pytest.approx(desc.body_mass.sum(), rel=1e-4)
    assert f.solid_fraction.sum() * cell == pytest.approx(desc.body_area.sum(), rel=1e-4)
    area = (x1 - x0) * (y1 - y0)
    want = measure.stress(settled) * area
    got = f.stress.sum(axis=(0, 1)) * cell
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4 * np.abs(want).max())
    assert np.nanmax(np.abs(f.velocity)) < 1e-3
    mid = f.solid_fraction[np.abs(f.y - 0.03).argmin(), np.abs(f.x - 0.05).argmin()]
    assert 0.6 < mid < 0.95, mid


def test_coarse_grained_velocity_of_a_translating_gas_is_its_velocity():
    """Bodies all moving at u: the velocity field is u wherever there is mass (to rounding) and
    the kinetic stress is zero (no fluctuation about the local velocity)."""
    mat = td.Material(density=2650.0, kn=1e6, ks=1e6, friction=0.0)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(W, H))
    for k in range(9):
        b.add_disc(radius=0.003, position=(0.02 + 0.03 * (k % 3), 0.02 + 0.03 * (k // 3)), velocity=(0.02, -0.01))
    with td.Simulation(b.finalize()) as sim:
        f = measure.coarse_grain(sim, (15, 15), width=0.01)
        with pytest.raises(ValueError, match="width"):
            measure.coarse_grain(sim, (5, 5), width=0.0)
        with pytest.raises(ValueError, match="cells"):
            measure.coarse_grain(sim, (0, 5))
    np.testing.assert_allclose(f.velocity[..., 0], 0.02, rtol=1e-12)
    np.testing.assert_allclose(f.velocity[..., 1], -0.01, rtol=1e-12)
    assert np.abs(f.stress).max() < 1e-12 * 2650 * 0.02 ** 2
