"""Wall servo and strain control against a Python model of a linear elastic bed (no Taichi)."""
import math

import numpy as np
import pytest

from taichidem.protocol import servo
from taichidem.protocol.servo import StrainControl, WallServo, servo_gain, wall_velocity

# Paper-scale numbers (docs/physics.md worked example): a lateral wall of a 0.6 m high sample
# with ~40 contacts of series stiffness 2.31e7 N/m, target 0.8 MPa, dt = 1e-6 s.
BED_STIFFNESS = 9.2e8      # K_bed [N/m]
WALL_LENGTH = 0.6          # [m]
TARGET_STRESS = 0.8e6      # [Pa]
TARGET_FORCE = TARGET_STRESS * WALL_LENGTH  # 480 kN
DT = 1e-6                  # [s]


def bed_force(position):
    """Force [N] of the linear elastic bed on a wall pushed ``position`` [m] into it."""
    return BED_STIFFNESS * max(0.0, position)


def run_bed(velocity_of, position0, step_count):
    """March x += v dt against the bed; return (force history [N], speed history [m/s])."""
    x = position0
    forces, speeds = [], []
    for _ in range(step_count):
        f = bed_force(x)
        k_c = BED_STIFFNESS if x > 0.0 else 0.0
        v = velocity_of(f, k_c)
        forces.append(f)
        speeds.append(v)
        x += v * DT
    forces.append(bed_force(x))
    return np.array(forces), np.array(speeds)


def unchecked_velocity(alpha, velocity_max=1e9):
    """Servo law with any alpha_s (bypasses the public 0 < alpha_s < 1 check)."""
    def velocity_of(f, k_c):
        return servo._inward_velocity(TARGET_FORCE, f, k_c, DT, alpha, velocity_max,
                                      velocity_max)
    return velocity_of


def test_gain_formula():
    """G = alpha_s / (K_c dt) exactly (1e-15 relative: one division, one product)."""
    g = servo_gain(0.5, BED_STIFFNESS, DT)
    assert g == pytest.approx(0.5 / (BED_STIFFNESS * DT), rel=1e-15)
    # docs/physics.md: G = 5.4e-4 m/(s N) for alpha = 0.5, K_c = 9.2e8 N/m, dt = 1e-6 s.
    assert g == pytest.approx(5.4e-4, rel=0.01)


@pytest.mark.parametrize("alpha", [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9])
def test_servo_reaches_target_and_stays(alpha):
    """A servoed wall on a linear bed reaches the target force within 0.5 % (the consolidation
    tolerance) and the error envelope of the last 200 steps does not grow (1e-9 N slack for
    round-off on a 480 kN force)."""
    wall = WallServo(target_stress=TARGET_STRESS, gain_factor=alpha, velocity_max=0.5)
    # Start 0.1 mm away from the bed: approach, first contact, then servo.
    forces, speeds = run_bed(
        lambda f, k_c: wall.inward_velocity(f, WALL_LENGTH, k_c, DT), -1e-4, 3000)
    error = np.abs(forces - TARGET_FORCE) / TARGET_FORCE
    assert error[-1] < 0.005
    assert abs(wall.stress_error(forces[-1], WALL_LENGTH)) < 0.005
    late, before = np.abs(forces[-200:] - TARGET_FORCE), np.abs(forces[-400:-200] - TARGET_FORCE)
    assert late.max() <= before.max() + 1e-9
    # alpha_s < 1: monotone approach, the force never passes the target (1e-9 relative: round-off).
    assert forces.max() <= TARGET_FORCE * (1 + 1e-9)
    assert np.all(np.abs(speeds) <= 0.5)


@pytest.mark.parametrize("alpha", [0.3, 0.9, 1.5])
def test_error_contracts_by_one_minus_alpha(alpha):
    """In contact and below the cap, e_{k+1} = (1 - alpha_s) e_k (1e-6 relative: the error
    shrinks to ~1e-3 of 480 kN, where float spacing of the force is ~1e-10 N)."""
    x0 = 0.9 * TARGET_FORCE / BED_STIFFNESS  # in contact, 10 % short of the target
    forces, _ = run_bed(unchecked_velocity(alpha), x0, 8)
    e = TARGET_FORCE - forces
    np.testing.assert_allclose(e[1:] / e[:-1], 1.0 - alpha, rtol=1e-6)


def test_gain_limit_is_real():
    """With alpha_s = 2 the error only changes sign (never settles within 0.5 %), and with
    alpha_s = 2.5 it grows 1.5x per step: the limit alpha_s < 2 of e_{k+1} = (1 - alpha) e_k is
    real, not a convention (1e-6 relative, round-off on ~1e5 N forces)."""
    x0 = 0.9 * TARGET_FORCE / BED_STIFFNESS
    forces, _ = run_bed(unchecked_velocity(2.0), x0, 200)
    e = TARGET_FORCE - forces
    assert np.all(np.abs(e) / TARGET_FORCE > 0.005)
    np.testing.assert_allclose(e[1:6] / e[:5], -1.0, rtol=1e-6)

    forces, _ = run_bed(unchecked_velocity(2.5), x0, 200)
    e = TARGET_FORCE - forces
    np.testing.assert_allclose(e[1:4] / e[:3], -1.5, rtol=1e-6)  # growing while in contact
    assert np.abs(e[-50:]).max() / TARGET_FORCE > 0.5           # never settles

    # Contrast: alpha_s = 1.9 is stable but oscillating (non-monotone), 0.9 is monotone.
    forces, _ = run_bed(unchecked_velocity(1.9), x0, 400)
    assert abs(forces[-1] - TARGET_FORCE) / TARGET_FORCE < 1e-9
    assert forces.max() > TARGET_FORCE * 1.05


def test_velocity_cap_and_no_overshoot():
    """Asked for 100x the present stress, the wall speed never exceeds velocity_max (exact: the
    cap is a min/max) and the force never passes the target by more than one uncapped step
    would allow, K_c v_max dt (here it does not pass it at all, 1e-9 relative round-off)."""
    velocity_max = 0.05
    wall = WallServo(target_stress=TARGET_STRESS, gain_factor=0.8, velocity_max=velocity_max)
    x0 = 0.01 * TARGET_FORCE / BED_STIFFNESS  # 1 % of the target: 100x short
    forces, speeds = run_bed(
        lambda f, k_c: wall.inward_velocity(f, WALL_LENGTH, k_c, DT), x0, 20000)
    assert np.all(np.abs(speeds) <= velocity_max)
    assert speeds[0] == velocity_max  # far from target: capped
    overshoot_bound = BED_STIFFNESS * velocity_max * DT
    assert forces.max() - TARGET_FORCE <= overshoot_bound
    assert forces.max() <= TARGET_FORCE * (1 + 1e-9)
    assert abs(forces[-1] - TARGET_FORCE) / TARGET_FORCE < 0.005
    # Capped phase: the wall moved at exactly v_max until the servo speed fell below it.
    capped = np.flatnonzero(speeds == velocity_max)
    assert capped.size > 100 and np.all(np.diff(capped) == 1)


def test_no_contact_approach_speed():
    """With K_c = 0 the wall closes in at velocity_min_approach (or velocity_max when None),
    and never backs away from nothing (exact values)."""
    wall = WallServo(target_stress=1e5, velocity_max=0.2, velocity_min_approach=0.05)
    assert wall.inward_velocity(0.0, 0.3, 0.0, DT) == 0.05
    assert WallServo(target_stress=1e5, velocity_max=0.2).inward_velocity(0.0, 0.3, 0.0, DT) == 0.2


def test_outward_when_overloaded():
    """A wall carrying more than its target backs off (negative inward speed), capped at -v_max."""
    wall = WallServo(target_stress=TARGET_STRESS, velocity_max=0.1)
    assert wall.inward_velocity(1.001 * TARGET_FORCE, WALL_LENGTH, BED_STIFFNESS, DT) < 0.0
    assert wall.inward_velocity(10 * TARGET_FORCE, WALL_LENGTH, BED_STIFFNESS, DT) == -0.1


def test_target_follows_wall_length():
    """The target force is sigma * current length * 1 m (2D unit thickness; exact)."""
    wall = WallServo(target_stress=0.8e6, velocity_max=1.0)
    assert wall.target_force(0.6) == pytest.approx(480e3, rel=1e-15)
    assert wall.target_force(0.3) == pytest.approx(240e3, rel=1e-15)
    assert wall.stress_error(240e3, 0.3) == pytest.approx(0.0, abs=1e-15)
    assert wall.stress_error(0.0, 0.3) == -1.0


def test_wall_velocity_signs():
    """Inward speed maps to +x, -x, +y, -y for left, right, bottom, top (exact)."""
    assert wall_velocity(0, 0.5) == (0.5, 0.0)
    assert wall_velocity(1, 0.5) == (-0.5, 0.0)
    assert wall_velocity(2, 0.5) == (0.0, 0.5)
    assert wall_velocity(3, 0.5) == (0.0, -0.5)


def integrate_platens(control, strain_rate, height_ref, t_end, step_count):
    """Move both platens by leapfrog (speed at mid-step); return axial strains at step ends."""
    dt = t_end / step_count
    gap_change = 0.0
    eps = []
    for k in range(step_count):
        v = control.platen_speed(strain_rate, height_ref, time=(k + 0.5) * dt)
        gap_change += 2.0 * v * dt  # top down and bottom up by v dt each
        eps.append(gap_change / height_ref)
    return np.array(eps), dt * np.arange(1, step_count + 1)


def test_strain_control_no_ramp():
    """Without a ramp, integrated platen speeds give eps_a = eps_dot t (1e-12: round-off of
    ~1e3 additions)."""
    control = StrainControl(ramp_strain=0.0)
    eps, t = integrate_platens(control, 0.1, 0.6, 0.5, 1000)
    np.testing.assert_allclose(eps, 0.1 * t, rtol=0, atol=1e-12)
    assert control.platen_speed(0.1, 0.6) == pytest.approx(0.03, rel=1e-15)


def test_strain_control_ramp():
    """With a ramp covering eps_r, eps_a = eps_dot t - eps_r after the ramp and the rate is
    eps_dot (1e-12: leapfrog is exact for a piecewise-linear speed with the kink on a step
    boundary, leaving round-off only)."""
    strain_rate, ramp = 0.1, 1e-3
    control = StrainControl(ramp_strain=ramp)
    t_ramp = control.ramp_time(strain_rate)
    assert t_ramp == pytest.approx(0.02, rel=1e-15)
    eps, t = integrate_platens(control, strain_rate, 0.6, 0.2, 1000)  # kink at step 100
    after = t >= t_ramp * (1 - 1e-12)
    np.testing.assert_allclose(eps[after], strain_rate * t[after] - ramp, rtol=0, atol=1e-12)
    before = ~after
    expected = np.array([control.axial_strain(strain_rate, ti) for ti in t[before]])
    np.testing.assert_allclose(eps[before], expected, rtol=0, atol=1e-12)
    assert control.platen_speed(strain_rate, 0.6, time=0.0) == 0.0
    assert control.platen_speed(strain_rate, 0.6, time=t_ramp / 2) == pytest.approx(0.015)


@pytest.mark.parametrize("call, name", [
    (lambda: servo_gain(0.0, 1e8, 1e-6), "gain_factor"),
    (lambda: servo_gain(1.0, 1e8, 1e-6), "gain_factor"),
    (lambda: servo_gain(0.5, 0.0, 1e-6), "contact_stiffness"),
    (lambda: servo_gain(0.5, 1e8, 0.0), "dt"),
    (lambda: servo_gain(0.5, 1e8, math.nan), "dt"),
    (lambda: WallServo(target_stress=0.0, velocity_max=1.0), "target_stress"),
    (lambda: WallServo(target_stress=1.0, velocity_max=-1.0), "velocity_max"),
    (lambda: WallServo(target_stress=1.0, gain_factor=1.2, velocity_max=1.0), "gain_factor"),
    (lambda: WallServo(target_stress=1.0, velocity_max=1.0, velocity_min_approach=2.0),
     "velocity_min_approach"),
    (lambda: WallServo(target_stress=1.0, velocity_max=1.0).inward_velocity(-1.0, 1, 1, 1),
     "force"),
    (lambda: WallServo(target_stress=1.0, velocity_max=1.0).inward_velocity(1, 0.0, 1, 1),
     "wall_length"),
    (lambda: WallServo(target_stress=1.0, velocity_max=1.0).inward_velocity(1, 1, -1.0, 1),
     "contact_stiffness"),
    (lambda: WallServo(target_stress=1.0, velocity_max=1.0).inward_velocity(1, 1, 1, 0.0),
     "dt"),
    (lambda: WallServo(target_stress=1.0, velocity_max=1.0).stress_error(1, -1.0),
     "wall_length"),
    (lambda: StrainControl(ramp_strain=-1e-3), "ramp_strain"),
    (lambda: StrainControl().platen_speed(0.0, 0.6), "strain_rate"),
    (lambda: StrainControl().platen_speed(0.1, 0.0), "height_ref"),
    (lambda: StrainControl().platen_speed(0.1, 0.6, time=-1.0), "time"),
    (lambda: wall_velocity(4, 1.0), "wall_index"),
])
def test_bad_input(call, name):
    """Each invalid argument raises ValueError naming the parameter (message check, exact)."""
    with pytest.raises(ValueError, match=name):
        call()


def test_gain_factor_message_states_range():
    """The gain_factor error states the allowed range 0 < gain_factor < 1."""
    with pytest.raises(ValueError, match=r"0 < gain_factor < 1"):
        servo_gain(1.5, 1e8, 1e-6)



@pytest.mark.parametrize("interval", [1, 10])
def test_lag_behind_a_receding_bed(interval):
    """A bed whose surface recedes at speed u (a lateral wall behind a widening sample), the servo
    updated every ``interval`` steps with G = alpha_s / (K_c interval dt) (as BiaxialRun does):
    at each update the wall force sits below the target by u K interval dt / alpha_s, the lag of
    a proportional servo, proportional to the update interval (README, "Lateral servo").
    Known answer to 1e-6 of the lag once the start-up error has decayed ((1 - alpha_s) per
    update, over 400+ updates)."""
    alpha, u = 0.5, 0.05  # u [m/s]: about the lateral wall speed of the paper preset at 0.5 /s
    wall = WallServo(target_stress=TARGET_STRESS, gain_factor=alpha, velocity_max=10.0)
    x, surface, v = TARGET_FORCE / BED_STIFFNESS, 0.0, 0.0  # start at the target force
    at_update = []
    for step in range(4000):
        f = BED_STIFFNESS * max(0.0, x - surface)
        if step % interval == 0:
            at_update.append(f)
            v = wall.inward_velocity(f, WALL_LENGTH, BED_STIFFNESS, interval * DT)
        x += v * DT
        surface += u * DT
    lag = u * BED_STIFFNESS * interval * DT / alpha
    err = TARGET_FORCE - np.array(at_update[-20:])
    np.testing.assert_allclose(err, lag, rtol=1e-6)
