"""What the step does to the walls by itself: the wall controller's settings.

Owns: ``WallControl`` (which walls a stress servo holds, at what target, gain, speed cap and
update interval; the platens' strain-controlled speed and its start-up ramp), checked when it is
made. The simulation hands it to the step kernel (``Simulation.set_wall_control``), which applies the
law itself (``taichidem.engine.step``, "Wall control").
"""
from __future__ import annotations

from dataclasses import dataclass

from taichidem.scene.validate import check_range
from taichidem.scene.walls import WALL_NAMES


@dataclass(frozen=True)
class WallControl:
    """What the step does to the walls by itself.

    servo: wall indices (0 left, 1 right, 2 bottom, 3 top) held at ``target_stress`` [Pa] by the
    PFC servo (v = G (F_target - F), G = gain_factor / (K_c interval dt + C_c) with C_c the
    contacts' dashpots, capped at ``velocity_max`` [m/s]; ``approach_speed`` [m/s] inward while
    a wall has no contact), updated every ``interval`` steps (at step counts that are multiples
    of it). platen_speed [m/s]: if given, bottom and top move inward at this speed, reached by a
    linear ramp of ``ramp_time`` [s] from ``start_time`` [s]. Walls in neither keep the velocity they were given.
    """
    servo: tuple = ()
    target_stress: float = 0.0
    gain_factor: float = 0.5
    velocity_max: float = 1.0
    approach_speed: float | None = None
    interval: int = 1
    platen_speed: float | None = None
    start_time: float = 0.0
    ramp_time: float = 0.0

    def __post_init__(self):
        for wl in self.servo:
            if wl not in (0, 1, 2, 3):
                raise ValueError(f"WallControl.servo: wall {wl!r} is not one of 0..3 ({', '.join(WALL_NAMES)})")
        if self.servo:
            check_range("WallControl.target_stress", self.target_stress, low=0, low_open=True)
        check_range("WallControl.gain_factor", self.gain_factor, low=0, high=1, low_open=True, high_open=True)
        check_range("WallControl.velocity_max", self.velocity_max, low=0, low_open=True)
        if self.approach_speed is not None:
            check_range("WallControl.approach_speed", self.approach_speed, low=0, low_open=True)
        check_range("WallControl.interval", self.interval, low=1, integer=True)
        if self.platen_speed is not None:
            check_range("WallControl.platen_speed", self.platen_speed)
            if {2, 3} & set(self.servo):
                raise ValueError("WallControl: the platens (walls 2, 3) cannot be servoed and "
                                 "strain-controlled at once")
        check_range("WallControl.start_time", self.start_time)
        check_range("WallControl.ramp_time", self.ramp_time, low=0)
