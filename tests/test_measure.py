"""Stress/strain bookkeeping of the biaxial test on hand-made configurations (no Taichi)."""
import math

import numpy as np
import pytest

from taichidem.protocol.measure import (
    HISTORY_COLUMNS,
    deviatoric,
    dilatancy_angle,
    friction_angle,
    history_row,
    inertial_number,
    mean_stress,
    peak_summary,
    porosity,
    strains,
    wall_stresses,
)

# The paper's box after consolidation: W = 0.3 m, H = 0.6 m, centred anywhere.
X_LEFT, X_RIGHT, Y_BOTTOM, Y_TOP = 0.1, 0.4, -0.2, 0.4


def test_isotropic_wall_stresses():
    """240 kN on top/bottom of a 0.3 m wide box and 480 kN on the 0.6 m high sides are
    sigma_1 = sigma_3 = 0.8 MPa (1e-12 relative: a few float operations)."""
    s1, s3 = wall_stresses([480e3, 480e3, 240e3, 240e3], X_LEFT, X_RIGHT, Y_BOTTOM, Y_TOP)
    assert s1 == pytest.approx(0.8e6, rel=1e-12)
    assert s3 == pytest.approx(0.8e6, rel=1e-12)
    assert deviatoric(s1, s3) == pytest.approx(0.0, abs=1e-6)
    assert friction_angle(s1, s3) == pytest.approx(0.0, abs=1e-12)


def test_thirty_degree_state():
    """sigma_3 = 0.8 MPa with q = 1.6 MPa (720 kN per platen) is phi = 30 deg
    (1e-12 deg: sin 30 = 1/2 is exact, asin adds round-off only)."""
    s1, s3 = wall_stresses([480e3, 480e3, 720e3, 720e3], X_LEFT, X_RIGHT, Y_BOTTOM, Y_TOP)
    assert deviatoric(s1, s3) == pytest.approx(1.6e6, rel=1e-12)
    assert mean_stress(s1, s3) == pytest.approx(1.6e6, rel=1e-12)
    assert friction_angle(s1, s3) == pytest.approx(30.0, abs=1e-12)


def test_unequal_opposite_walls_are_averaged():
    """Opposite walls with different forces give their mean over the current length (exact)."""
    s1, s3 = wall_stresses([400e3, 560e3, 200e3, 280e3], 0.0, 0.3, 0.0, 0.6)
    assert s1 == pytest.approx((200e3 + 280e3) / 0.6, rel=1e-15)
    assert s3 == pytest.approx((400e3 + 560e3) / 1.2, rel=1e-15)


def test_friction_angle_guards():
    """No confinement (s1 + s3 <= 0) gives NaN; a ratio past 1 is clipped to 90 deg; arrays work
    element by element (1e-12 deg)."""
    assert math.isnan(friction_angle(0.0, 0.0))
    assert math.isnan(friction_angle(-1.0, 0.5))
    assert friction_angle(1.0, -1e-18) == pytest.approx(90.0, abs=1e-12)
    phi = friction_angle(np.array([3.0, 1.0, 0.0]), np.array([1.0, 1.0, 0.0]))
    assert phi.shape == (3,)
    assert phi[0] == pytest.approx(30.0, abs=1e-12) and phi[1] == 0.0 and math.isnan(phi[2])


def test_strains_of_known_rectangle():
    """A 0.6 x 0.3 m box shortened to 0.57 m and widened to 0.306 m has eps_a = 5 % and
    eps_v = 1 - 0.57*0.306/0.18 = 3.1 % (1e-12: exact arithmetic up to round-off)."""
    eps_a, eps_v = strains(0.57, 0.306, 0.6, 0.3)
    assert eps_a == pytest.approx(0.05, abs=1e-12)
    assert eps_v == pytest.approx(1.0 - 0.57 * 0.306 / 0.18, abs=1e-12)
    assert eps_v == pytest.approx(0.031, abs=1e-12)
    # Dilatancy: the area grows, eps_v < 0.
    assert strains(0.57, 0.33, 0.6, 0.3)[1] < 0.0


def test_dilatancy_angle_of_known_curves():
    """A sample that contracts by 0.2 per unit eps_a up to 2 %, then dilates by 0.5 per unit
    eps_a has psi_max = asin(0.5 / 2.5) = 11.537 deg (1e-9 deg: exact slopes), found over a
    1 % window that straddles the kink only with a smaller slope; a sample that only contracts
    at 0.2 has psi = asin(-0.2 / 1.8) < 0; noise of 1e-5 on each row moves psi by < 0.2 deg."""
    a = np.linspace(0.0, 0.08, 81)
    v = np.where(a < 0.02, 0.2 * a, 0.004 - 0.5 * (a - 0.02))
    assert dilatancy_angle(a, v) == pytest.approx(math.degrees(math.asin(0.2)), abs=1e-9)
    assert dilatancy_angle(a, 0.2 * a) == pytest.approx(math.degrees(math.asin(-0.2 / 1.8)), abs=1e-9)
    noisy = v + np.random.default_rng(1).normal(0.0, 1e-5, a.size)
    assert abs(dilatancy_angle(a, noisy) - math.degrees(math.asin(0.2))) < 0.2
    assert math.isnan(dilatancy_angle(a[:5], v[:5]))   # 0.4 % of strain: no 1 % window
    with pytest.raises(ValueError, match="window"):
        dilatancy_angle(a, v, window=0.0)
    with pytest.raises(ValueError, match="one length"):
        dilatancy_angle(a, v[:-1])


def test_porosity():
    """Solid area 0.1494 m^2 in a 0.6 x 0.3 m box is porosity 0.17, the paper's (1e-12)."""
    assert porosity(0.18 * 0.83, 0.6, 0.3) == pytest.approx(0.17, abs=1e-12)


def test_inertial_number_of_the_paper():
    """eps_dot = 1.16 /s, d = 15 mm, rho = 2650, p = 0.8 MPa is I = 1.0e-3, the quasi-static
    limit of docs/physics.md (formula to 1e-12 relative, value to 1 %)."""
    i = inertial_number(1.16, 0.015, 2650.0, 0.8e6)
    assert i == pytest.approx(1.16 * 0.015 * math.sqrt(2650.0 / 0.8e6), rel=1e-12)
    assert i == pytest.approx(1.0e-3, rel=0.01)
    assert inertial_number(1.16, 0.015, 2650.0, 0.0) == math.inf
    assert inertial_number(0.0, 0.015, 2650.0, 0.0) == 0.0


def test_history_row():
    """A row built from raw wall positions and forces has every column and the values of the
    hand calculation: 30 deg state, 5 % axial strain, 1 % lateral servo error (1e-12)."""
    # Box shortened from 0.6 to 0.57 m; lateral forces 0.8 MPa * 0.57 m, one 1 % high.
    f_lat = 0.8e6 * 0.57
    row = history_row(step=1200, time=0.012, wall_position=[0.0, 0.3, 0.015, 0.585],
                      wall_force=[f_lat, 1.01 * f_lat, 720e3, 720e3], height_ref=0.6,
                      width_ref=0.3, solid_area=0.1494, coordination=3.9,
                      kinetic_energy=2.5e-3, strain_rate=0.1, mean_diameter=0.015,
                      density=2650.0, target_lateral_stress=0.8e6)
    assert tuple(row) == HISTORY_COLUMNS
    assert row["step"] == 1200 and isinstance(row["step"], int)
    assert row["eps_a"] == pytest.approx(0.05, abs=1e-12)
    assert row["eps_v"] == pytest.approx(0.05, abs=1e-12)
    assert row["sigma_1"] == pytest.approx(2.4e6, rel=1e-12)
    assert row["sigma_3"] == pytest.approx(0.8e6 * 2.01 / 2, rel=1e-12)
    assert row["q"] == pytest.approx(row["sigma_1"] - row["sigma_3"], rel=1e-12)
    assert row["lateral_error"] == pytest.approx(0.01, abs=1e-12)
    assert row["porosity"] == pytest.approx(1 - 0.1494 / (0.57 * 0.3), abs=1e-12)
    p = 0.5 * (row["sigma_1"] + row["sigma_3"])
    assert row["inertial_number"] == pytest.approx(0.1 * 0.015 * math.sqrt(2650 / p), rel=1e-12)
    assert row["phi"] == pytest.approx(friction_angle(row["sigma_1"], row["sigma_3"]), rel=1e-15)


def synthetic_curve():
    """A peak-and-soften shear curve: q peaks at 1.6 MPa at eps_a = 4 %, eps_v contracts to
    1 % then dilates to -2 %."""
    eps_a = np.linspace(0.0, 0.15, 151)
    q = 1.6e6 * (eps_a / 0.04) * np.exp(1.0 - eps_a / 0.04)
    eps_v = 0.01 * np.sin(np.pi * eps_a / 0.04) * (eps_a < 0.04) - 0.02 * (eps_a - 0.04) / 0.11 * (
        eps_a >= 0.04)
    s3 = 0.8e6
    rows = []
    for k, (ea, qk, ev) in enumerate(zip(eps_a, q, eps_v)):
        s1 = s3 + qk
        rows.append({"step": k, "eps_a": ea, "eps_v": ev, "sigma_1": s1, "sigma_3": s3, "q": qk,
                     "phi": friction_angle(s1, s3), "inertial_number": 1e-4 * (1 + ea)})
    return rows


def test_peak_summary():
    """peak_summary finds the synthetic peak: q 1.6 MPa at 4 %, phi 30 deg, contraction 1 %,
    final eps_v -2 %, max I at the end (1e-12: the peak lies on a sample point)."""
    rows = synthetic_curve()
    summary = peak_summary(rows)
    assert summary["peak_q"] == pytest.approx(1.6e6, rel=1e-12)
    assert summary["eps_a_at_peak"] == pytest.approx(0.04, abs=1e-12)
    assert summary["peak_phi"] == pytest.approx(30.0, abs=1e-9)
    assert summary["max_contraction"] == pytest.approx(0.01, abs=1e-12)
    assert summary["final_eps_v"] == pytest.approx(-0.02, abs=1e-12)
    assert summary["max_inertial_number"] == pytest.approx(1.15e-4, rel=1e-12)
    # The same from a dict of column arrays (what read_history returns).
    columns = {name: np.array([r[name] for r in rows]) for name in rows[0]}
    assert peak_summary(columns) == summary


@pytest.mark.parametrize("call, name", [
    (lambda: wall_stresses([1, 1, 1], 0, 1, 0, 1), "wall_force"),
    (lambda: wall_stresses([1, -1, 1, 1], 0, 1, 0, 1), "wall_force"),
    (lambda: wall_stresses([1, 1, 1, 1], 1, 1, 0, 1), "x_right - x_left"),
    (lambda: wall_stresses([1, 1, 1, 1], 0, 1, 1, 0), "y_top - y_bottom"),
    (lambda: strains(0.0, 0.3, 0.6, 0.3), "height"),
    (lambda: strains(0.6, 0.3, 0.6, -0.3), "width_ref"),
    (lambda: porosity(-1.0, 0.6, 0.3), "solid_area"),
    (lambda: porosity(0.1, 0.6, 0.0), "width"),
    (lambda: inertial_number(0.1, 0.0, 2650, 1e5), "mean_diameter"),
    (lambda: inertial_number(0.1, 0.015, -1, 1e5), "density"),
    (lambda: inertial_number(math.nan, 0.015, 2650, 1e5), "strain_rate"),
    (lambda: history_row(step=-1, time=0, wall_position=[0, 1, 0, 1], wall_force=[0] * 4,
                         height_ref=1, width_ref=1, solid_area=0.5, coordination=0,
                         kinetic_energy=0, strain_rate=0, mean_diameter=0.01, density=1,
                         target_lateral_stress=1), "step"),
    (lambda: history_row(step=0, time=0, wall_position=[0, 1, 0, 1], wall_force=[0] * 4,
                         height_ref=1, width_ref=1, solid_area=0.5, coordination=0,
                         kinetic_energy=0, strain_rate=0, mean_diameter=0.01, density=1,
                         target_lateral_stress=0), "target_lateral_stress"),
    (lambda: peak_summary([]), "empty"),
    (lambda: peak_summary([{"q": 1.0}]), "phi"),
    (lambda: peak_summary({"eps_a": [0.1]}), "q"),
    (lambda: wall_stresses(["a", 1, 1, 1], 0, 1, 0, 1), "wall_force"),
])
def test_bad_input(call, name):
    """Each invalid argument raises ValueError naming the parameter (message check, exact)."""
    with pytest.raises(ValueError, match=name):
        call()


@pytest.mark.slow
def test_body_forces_are_their_discs_summed_and_carry_a_resting_clump():
    """Bodies.force is per body (a clump one row): the sum of its discs' Discs.force; a square
    clump settled on the floor carries its weight, m g upward within 0.5 %."""
    import taichidem as td
    sq = td.clump_from_polygon(np.array([[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]]), 0.005)
    b = td.WorldBuilder(materials=[td.Material(friction=0.5)], walls=td.box_walls(0.1, 0.1))
    b.add_clump(sq, position=(0.05, 0.0115))
    b.add_disc(radius=0.004, position=(0.02, 0.0041))
    desc = b.finalize(gravity=(0.0, -9.81), local_damping=0.7)
    with td.Simulation(desc) as sim:
        sim.run(duration=0.3)
        bodies, discs = sim.bodies(), sim.discs()
        assert bodies.force.shape == (2, 2)
        for k in range(2):
            assert np.allclose(bodies.force[k], discs.force[discs.body == k].sum(axis=0), rtol=1e-12, atol=0)
        weight = desc.body_mass[0] * 9.81
        assert bodies.force[0, 1] == pytest.approx(weight, rel=5e-3)
