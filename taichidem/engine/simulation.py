"""The simulation a user drives: a world and its stepper behind one small object.

Owns: ``Simulation`` (build from a ``WorldDescription``, step by steps or by simulated time,
report bodies, contacts, wall loads and energy as typed objects, move the walls, save to and
load from a checkpoint file) and ``Bodies``. Units and signs: ``taichidem.engine.results``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from taichidem.engine import checkpoint
from taichidem.engine.results import Contacts, Energy, WallContacts, WallLoads
from taichidem.engine.stepper import Stepper
from taichidem.engine.world import World
from taichidem.scene.validate import check_range


@dataclass(frozen=True)
class Bodies:
    """Body state now. position: centroid (body_count, 2) [m]; angle (body_count,) [rad],
    counter-clockwise; velocity (body_count, 2) [m/s]; spin: angular velocity (body_count,)
    [rad/s], counter-clockwise positive."""
    position: np.ndarray
    angle: np.ndarray
    velocity: np.ndarray
    spin: np.ndarray

    @property
    def body_count(self) -> int:
        return int(self.angle.shape[0])


class Simulation:
    """A world built from ``description`` and stepped in time.

    dt: time step [s] (default ``safety`` x the critical step, which must stay below 1);
    further keyword options go to ``taichidem.engine.Stepper`` (``skin``, ``mode``, ``parts``,
    ``allow_unstable_dt``). ``run(steps)`` or ``run(duration=...)`` advances; the report methods
    read the state now. Use it in a ``with`` block, or call ``destroy()``, to give its Taichi
    fields back (the next simulation of the same kind reuses them with kernels compiled).
    """

    def __init__(self, description, *, dt=None, safety=0.5, **options):
        self.world = World(description)
        try:
            self.stepper = Stepper(self.world, dt=dt, safety=safety, **options)
        except BaseException:
            self.world.destroy()
            raise

    @classmethod
    def load(cls, path) -> "Simulation":
        """The simulation saved at ``path`` (by ``save``), in exactly its saved state: it
        continues bit for bit as the saved run would have."""
        world, stepper = checkpoint.restore(checkpoint.load(path))
        self = cls.__new__(cls)
        self.world, self.stepper = world, stepper
        return self

    def save(self, path, *, meta: dict | None = None) -> Path:
        """Write the whole state (description, bodies, walls, neighbour list, contact history,
        step, time) to ``path``, a plain numpy ``.npz`` file, atomically. ``meta``: a JSON-able
        dict kept with it (``taichidem.engine.checkpoint.meta_of``)."""
        return checkpoint.save(path, self.stepper, meta)

    # -- time ---------------------------------------------------------------------------
    def run(self, steps: int | None = None, *, duration: float | None = None) -> None:
        """Advance ``steps`` steps, or as many as cover ``duration`` [s] of simulated time
        (rounded up to whole steps)."""
        if (steps is None) == (duration is None):
            raise ValueError("run: give steps or duration, not both")
        if duration is not None:
            duration = check_range("duration", duration, low=0)
            steps = int(np.ceil(duration / self.stepper.dt - 1e-9))
        if steps:
            self.stepper.run(steps)

    @property
    def dt(self) -> float:
        """Time step [s]."""
        return self.stepper.dt

    @dt.setter
    def dt(self, value: float) -> None:
        self.stepper.dt = value

    @property
    def time(self) -> float:
        """Simulated time since the start [s]."""
        return self.stepper.time

    @property
    def step_count(self) -> int:
        return self.stepper.step_count

    @property
    def description(self):
        """The ``WorldDescription`` the simulation was built from (its initial state)."""
        return self.world.desc

    @property
    def effects(self):
        """The compile-time effects of the step (``taichidem.scene.Effects``)."""
        return self.world.effects

    def critical_dt(self) -> float:
        """The critical time step now [s] (min over bodies of sqrt(m/K) and sqrt(I/K_r))."""
        return self.stepper.critical_dt()

    # -- walls --------------------------------------------------------------------------
    def set_wall_velocity(self, velocity) -> None:
        """Wall velocities (4,) [m/s] along each wall's axis, world sign (left, right, bottom,
        top); the walls keep them until changed."""
        self.stepper.set_wall_velocity(velocity)

    # -- reports ------------------------------------------------------------------------
    def bodies(self) -> Bodies:
        s = self.world.state()
        return Bodies(position=s["body_position"], angle=s["body_angle"],
                      velocity=s["body_velocity"], spin=s["body_spin"])

    def contacts(self) -> Contacts:
        return self.stepper.contacts()

    def wall_contacts(self) -> WallContacts:
        return self.stepper.wall_contacts()

    def wall_loads(self) -> WallLoads:
        return self.stepper.wall_loads()

    def energy(self) -> Energy:
        return self.stepper.energy()

    def box(self) -> tuple[float, float, float, float]:
        """Wall positions now (x_left, x_right, y_bottom, y_top) [m]."""
        return self.world.box()

    contacts.__doc__ = Contacts.__doc__
    wall_contacts.__doc__ = WallContacts.__doc__
    wall_loads.__doc__ = WallLoads.__doc__
    energy.__doc__ = Energy.__doc__

    # -- lifetime -----------------------------------------------------------------------
    def destroy(self) -> None:
        """Give the Taichi fields back; the object is unusable afterwards."""
        self.stepper.destroy()
        self.world.destroy()

    def __enter__(self) -> "Simulation":
        return self

    def __exit__(self, *exc) -> None:
        if self.world.alive:
            self.destroy()
