"""Wall controllers of the biaxial test: stress servo (PFC law) and axial strain control.

Owns: the servo gain G = alpha_s / (K_c dt) (docs/physics.md), the velocity a servoed wall is given each
step, and the platen speed that produces a prescribed axial strain rate (with an optional start-up
ramp). Pure Python on a few scalars: the engine measures, these functions decide, the engine moves
the kinematic walls. No Taichi here.

Sign convention (all of this module): a wall's speed is an *inward* speed, positive when the wall
moves into the sample (compressing it) and negative when it backs away. Walls are indexed
0 = left (inward normal +x), 1 = right (-x), 2 = bottom (+y), 3 = top (-y); ``wall_velocity``
turns an inward speed into the wall's (vx, vy) in the world frame.

Why the gain works: in contact, one step of inward speed v changes the wall force by about
K_c v dt, plus C_c v at once where the contacts have dashpots. With v = G (F_target - F) and
G = alpha_s / (K_c dt + C_c) the force error obeys e_{k+1} = (1 - alpha_s) e_k (undamped): it
decays monotonically for 0 < alpha_s < 1, decays while changing sign for 1 < alpha_s < 2, and
grows for alpha_s > 2. Hence the public range 0 < alpha_s < 1.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "WALL_INWARD_NORMAL",
    "StrainControl",
    "WallServo",
    "servo_gain",
    "wall_velocity",
]

from taichidem.scene.validate import check_range

#: Inward unit normal (nx, ny) of each wall, by wall index (left, right, bottom, top).
from taichidem.scene.walls import WALL_INWARD_NORMAL

#: Out-of-plane thickness of the 2D model [m] (docs/physics.md): stress = force / (length * 1 m).
THICKNESS = 1.0


def _check_gain_factor(gain_factor) -> float:
    a = check_range("gain_factor", gain_factor)
    if not 0.0 < a < 1.0:
        raise ValueError(
            f"gain_factor={gain_factor!r} must lie in the open range 0 < gain_factor < 1 "
            "(the servo error is multiplied by 1 - gain_factor each step)")
    return a


def _gain(gain_factor: float, contact_stiffness: float, dt: float, contact_damping: float = 0.0) -> float:
    """G = alpha_s / (K_c dt + C_c) without any check (tests use it to probe alpha_s >= 1)."""
    return gain_factor / (contact_stiffness * dt + contact_damping)


def servo_gain(gain_factor: float, contact_stiffness: float, dt: float, contact_damping: float = 0.0) -> float:
    """Servo gain G = alpha_s / (K_c dt + C_c) [m/(s N)] of the PFC wall servo (docs/physics.md).

    gain_factor: alpha_s, dimensionless, 0 < alpha_s < 1 (fraction of the force error removed
    per step). contact_stiffness: K_c [N/m], sum of the normal stiffnesses of the wall's
    contacts, > 0. dt: time step [s], > 0. contact_damping: C_c [N s/m], >= 0, the sum of the
    contacts' dashpots (``taichidem.engine.contact.servo_dashpot``; 0 undamped, PFC's law):
    a dashpot answers a change of wall speed within the step, so a gain that leaves it out
    corrects C_c / (K_c dt) too much each step and, past 1, locks into a period-2 cycle at
    +-velocity_max.
    """
    a = _check_gain_factor(gain_factor)
    k = check_range("contact_stiffness", contact_stiffness, low=0, low_open=True)
    h = check_range("dt", dt, low=0, low_open=True)
    c = check_range("contact_damping", contact_damping, low=0)
    return _gain(a, k, h, c)


def _inward_velocity(target_force: float, force: float, contact_stiffness: float, dt: float,
                     gain_factor: float, velocity_max: float, approach_speed: float,
                     contact_damping: float = 0.0) -> float:
    """Servo law without input checks: the body of ``WallServo.inward_velocity``.

    Kept separate so tests can run the discrete loop with alpha_s outside the public range.
    """
    error = target_force - force
    if contact_stiffness <= 0.0:
        # No contact: the gain is undefined (K_c = 0), so the wall closes in at a fixed speed
        # until it touches; it never backs away from nothing.
        return approach_speed if error > 0.0 else 0.0
    v = _gain(gain_factor, contact_stiffness, dt, contact_damping) * error
    return min(velocity_max, max(-velocity_max, v))


def wall_velocity(wall_index: int, inward_speed: float) -> tuple[float, float]:
    """World-frame velocity (vx, vy) [m/s] of wall ``wall_index`` moving inward at ``inward_speed``.

    wall_index: 0 = left, 1 = right, 2 = bottom, 3 = top. inward_speed [m/s], positive into the
    sample.
    """
    if wall_index not in (0, 1, 2, 3):
        raise ValueError(f"wall_index={wall_index!r} must be 0 (left), 1 (right), 2 (bottom) "
                         "or 3 (top)")
    v = check_range("inward_speed", inward_speed)
    nx, ny = WALL_INWARD_NORMAL[wall_index]
    return (nx * v + 0.0, ny * v + 0.0)  # + 0.0 turns -0.0 into 0.0


@dataclass(frozen=True, kw_only=True)
class WallServo:
    """Stress servo of one wall (PFC wall servo, docs/physics.md), 2D with unit thickness.

    target_stress: sigma_target [Pa], > 0 (compression positive); the target force is
    sigma_target * current wall length * 1 m, so it follows the wall as the sample deforms.
    gain_factor: alpha_s, 0 < alpha_s < 1 (default 0.5; PFC 6/7 use 0.8).
    velocity_max: cap on the wall speed [m/s], > 0, both inward and outward.
    velocity_min_approach: inward speed [m/s] when the wall has no contact (K_c = 0), in
    (0, velocity_max]; None (default) means velocity_max. A gap is closed at this fixed speed
    because the gain is undefined without contact stiffness; the first contact may then
    overshoot by at most K_c * velocity_min_approach * dt in force.
    """

    target_stress: float
    gain_factor: float = 0.5
    velocity_max: float
    velocity_min_approach: float | None = None

    def __post_init__(self):
        check_range("target_stress", self.target_stress, low=0, low_open=True)
        _check_gain_factor(self.gain_factor)
        vmax = check_range("velocity_max", self.velocity_max, low=0, low_open=True)
        if self.velocity_min_approach is not None:
            va = check_range("velocity_min_approach", self.velocity_min_approach, low=0, low_open=True)
            if va > vmax:
                raise ValueError(
                    f"velocity_min_approach={self.velocity_min_approach!r} must lie in "
                    f"(0, velocity_max={self.velocity_max!r}]")

    @property
    def approach_speed(self) -> float:
        """Inward speed [m/s] used while the wall has no contact."""
        if self.velocity_min_approach is None:
            return float(self.velocity_max)
        return float(self.velocity_min_approach)

    def target_force(self, wall_length: float) -> float:
        """Target normal force [N] (per 1 m thickness) on a wall of ``wall_length`` [m]."""
        length = check_range("wall_length", wall_length, low=0, low_open=True)
        return float(self.target_stress) * length * THICKNESS

    def inward_velocity(self, force: float, wall_length: float, contact_stiffness: float,
                        dt: float, contact_damping: float = 0.0) -> float:
        """Inward wall speed [m/s] for this step: G (F_target - F), capped to +-velocity_max.

        force: measured normal force on the wall [N], >= 0 (compressive). wall_length: current
        wall length [m], > 0. contact_stiffness: K_c [N/m], >= 0 (0: no contact, the wall then
        approaches at ``approach_speed``). dt: time step [s], > 0. contact_damping: C_c
        [N s/m], >= 0, the contacts' dashpots (``servo_gain``).
        Positive result: the wall moves into the sample (force too low); negative: it backs off.
        """
        f = check_range("force", force, low=0)
        k = check_range("contact_stiffness", contact_stiffness, low=0)
        h = check_range("dt", dt, low=0, low_open=True)
        c = check_range("contact_damping", contact_damping, low=0)
        return _inward_velocity(self.target_force(wall_length), f, k, h, float(self.gain_factor),
                                float(self.velocity_max), self.approach_speed, c)

    def stress_error(self, force: float, wall_length: float) -> float:
        """Signed relative stress error (sigma_wall - sigma_target) / sigma_target, dimensionless.

        force [N] >= 0, wall_length [m] > 0. Negative: the wall carries too little stress.
        """
        f = check_range("force", force, low=0)
        length = check_range("wall_length", wall_length, low=0, low_open=True)
        return (f / (length * THICKNESS) - float(self.target_stress)) / float(self.target_stress)


@dataclass(frozen=True, kw_only=True)
class StrainControl:
    """Axial strain control of the two platens (top and bottom walls) of the biaxial test.

    Both platens move inward at the same speed v = 0.5 * eps_dot * H0, so the gap closes at
    eps_dot * H0 and eps_a = (H0 - H) / H0 grows at eps_dot (docs/physics.md).

    ramp_strain: axial strain [-] over which the speed rises linearly in time from 0 to full
    speed, >= 0 (default 1e-4, i.e. 0.01 %; 0 = no ramp). Starting the platens at full speed
    sends a stress wave through a sample that was just in equilibrium; a short ramp avoids that
    shock. A linear speed ramp that covers ``ramp_strain`` lasts t_r = 2 ramp_strain / eps_dot,
    and after it the axial strain is eps_dot * t - ramp_strain (the ramp lags by t_r / 2).
    """

    ramp_strain: float = 1e-4

    def __post_init__(self):
        check_range("ramp_strain", self.ramp_strain, low=0)
        if not self.ramp_strain < 1.0:
            raise ValueError(f"ramp_strain={self.ramp_strain!r} must lie in [0, 1)")

    def ramp_time(self, strain_rate: float) -> float:
        """Duration t_r [s] of the start-up ramp at axial strain rate ``strain_rate`` [1/s] > 0."""
        rate = check_range("strain_rate", strain_rate, low=0, low_open=True)
        return 2.0 * float(self.ramp_strain) / rate

    def platen_speed(self, strain_rate: float, height_ref: float,
                     time: float | None = None) -> float:
        """Inward speed [m/s] of each platen (top and bottom alike).

        strain_rate: axial strain rate eps_dot [1/s], > 0 (compression). height_ref: H0 [m], the
        sample height at the start of shearing, > 0. time: time since shearing began [s], >= 0;
        None means after the ramp (full speed). For the integrated strain to follow the ramp
        exactly, evaluate at the middle of each step (t + dt/2), as leapfrog does.
        """
        rate = check_range("strain_rate", strain_rate, low=0, low_open=True)
        h0 = check_range("height_ref", height_ref, low=0, low_open=True)
        full = 0.5 * rate * h0
        if time is None:
            return full
        t = check_range("time", time, low=0)
        t_ramp = self.ramp_time(rate)
        if t >= t_ramp:
            return full
        return full * (t / t_ramp)

    def axial_strain(self, strain_rate: float, time: float) -> float:
        """Nominal axial strain eps_a [-] reached at ``time`` [s] >= 0 since shearing began."""
        rate = check_range("strain_rate", strain_rate, low=0, low_open=True)
        t = check_range("time", time, low=0)
        t_ramp = self.ramp_time(rate)
        if t >= t_ramp:
            return rate * t - float(self.ramp_strain)
        return 0.5 * rate * t * t / t_ramp
