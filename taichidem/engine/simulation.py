"""The simulation a user drives: a world and its stepper behind one small object.

Owns: ``Simulation`` (build from a ``WorldDescription``, step by steps or by simulated time,
optionally lowering dt as contacts stiffen, report bodies, discs, contacts, wall loads, energy
and the unbalanced-force ratio as typed objects, move the walls, save to and load from a
checkpoint file). Units and signs: ``taichidem.engine.results``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from taichidem.engine import checkpoint, diagnostics
from taichidem.engine.results import Bodies, Contacts, Discs, Energy, WallContacts, WallLoads
from taichidem.engine.stepper import Stepper
from taichidem.engine.world import World
from taichidem.scene.validate import check_range


class Simulation:
    """A world built from ``description`` and stepped in time.

    dt: time step [s] (default ``safety`` x the critical step, which must stay below 1); the
    critical step is that of the contacts at the start, so a scene whose contacts form later
    (a deposition, an impact) should pass ``adapt_dt=True``: ``run`` then lowers dt to ``safety``
    x the critical step of the contacts now every ``adapt_interval`` steps (as the biaxial
    protocol does). Further keyword options go to ``taichidem.engine.Stepper`` (``skin``: the
    Verlet margin [m], default 0.2 x the largest disc radius; ``mode``, ``parts``,
    ``allow_unstable_dt``). ``run(steps)`` or ``run(duration=...)`` advances; the report methods
    read the state now. Use it in a ``with`` block, or call ``destroy()``, to give its Taichi
    fields back (the next simulation of the same kind reuses them with kernels compiled).
    After that (or after a Taichi reset, ``ti.reset()``) every method that steps, reports or
    saves raises RuntimeError; the plain numbers ``time``, ``step_count``, ``dt`` and the
    ``description`` stay readable.
    """

    def __init__(self, description, *, dt=None, safety=0.5, adapt_dt=False, adapt_interval=500,
                 **options):
        self.safety = check_range("safety", safety, low=0, high=1, low_open=True)
        self.adapt_dt = bool(adapt_dt)
        self.adapt_interval = check_range("adapt_interval", adapt_interval, low=1, integer=True)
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
        data = checkpoint.load(path)
        world, stepper = checkpoint.restore(data)
        self = cls.__new__(cls)
        self.world, self.stepper = world, stepper
        settings = checkpoint.meta_of(data).get("simulation", {})
        self.safety = settings.get("safety", 0.5)
        self.adapt_dt = settings.get("adapt_dt", False)
        self.adapt_interval = settings.get("adapt_interval", 500)
        return self

    def save(self, path, *, meta: dict | None = None) -> Path:
        """Write the whole state (description, bodies, walls, neighbour list, contact history,
        step, time) to ``path``, a plain numpy ``.npz`` file, atomically. ``meta``: a JSON-able
        dict kept with it (``taichidem.engine.checkpoint.meta_of``; its key "simulation" holds the
        time-step settings)."""
        self._live()
        settings = dict(safety=self.safety, adapt_dt=self.adapt_dt, adapt_interval=self.adapt_interval)
        return checkpoint.save(path, self.stepper, dict(meta or {}, simulation=settings))

    # -- time ---------------------------------------------------------------------------
    def run(self, steps: int | None = None, *, duration: float | None = None) -> None:
        """Advance ``steps`` steps, or as many as cover ``duration`` [s] of simulated time
        (the last step may end past it by less than one dt)."""
        self._live()
        if (steps is None) == (duration is None):
            raise ValueError("run: give steps or duration, not both")
        if duration is not None:
            duration = check_range("duration", duration, low=0)
            end = self.stepper.time + duration
        else:
            steps = check_range("steps", steps, low=0, integer=True)
        while True:
            left = steps if duration is None else int(np.ceil((end - self.stepper.time) / self.stepper.dt - 1e-9))
            if left <= 0:
                return
            chunk = min(left, self.adapt_interval) if self.adapt_dt else left
            self.stepper.run(chunk)
            if duration is None:
                steps -= chunk
            if self.adapt_dt:
                self.stepper.dt = min(self.stepper.dt, self.safety * self.stepper.critical_dt())

    @property
    def dt(self) -> float:
        """Time step [s]."""
        return self.stepper.dt

    @dt.setter
    def dt(self, value: float) -> None:
        self._live()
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
        self._live()
        return self.stepper.critical_dt()

    # -- walls --------------------------------------------------------------------------
    def set_wall_velocity(self, velocity) -> None:
        """Wall velocities (4,) [m/s] along each wall's axis, world sign (left, right, bottom,
        top); the walls keep them until changed."""
        self._live()
        self.stepper.set_wall_velocity(velocity)

    # -- reports ------------------------------------------------------------------------
    def bodies(self) -> Bodies:
        s = self._live().state()
        return Bodies(position=s["body_position"], angle=s["body_angle"],
                      velocity=s["body_velocity"], spin=s["body_spin"])

    def discs(self) -> Discs:
        s = self._live().state()
        return Discs(position=s["disc_position"], radius=self.world.radius_np.copy(),
                     body=self.world.desc.disc_body.astype(np.int64), force=s["disc_force"])

    def unbalanced_ratio(self) -> float:
        """PFC's equilibrium ratio now: mean |unbalanced body force| (contacts and gravity) over
        the mean contact normal force; a packing at rest is below about 1e-2."""
        self._live()
        return diagnostics.unbalanced_ratio(self.stepper)

    def contacts(self) -> Contacts:
        self._live()
        return self.stepper.contacts()

    def wall_contacts(self) -> WallContacts:
        self._live()
        return self.stepper.wall_contacts()

    def wall_loads(self) -> WallLoads:
        self._live()
        return self.stepper.wall_loads()

    def energy(self) -> Energy:
        self._live()
        return self.stepper.energy()

    def box(self) -> tuple[float, float, float, float]:
        """Wall positions now (x_left, x_right, y_bottom, y_top) [m]."""
        return self._live().box()

    bodies.__doc__ = Bodies.__doc__
    discs.__doc__ = Discs.__doc__
    contacts.__doc__ = Contacts.__doc__
    wall_contacts.__doc__ = WallContacts.__doc__
    wall_loads.__doc__ = WallLoads.__doc__
    energy.__doc__ = Energy.__doc__

    # -- lifetime -----------------------------------------------------------------------
    @property
    def alive(self) -> bool:
        """True until ``destroy()`` (and while the Taichi runtime it was built in runs)."""
        return self.stepper.alive

    def _live(self) -> World:
        """The world, or RuntimeError if this simulation was destroyed (``destroy()``, the end
        of its ``with`` block) or the Taichi runtime was reset since it was built."""
        try:
            self.stepper._live()
        except RuntimeError as exc:
            raise RuntimeError(f"this Simulation can no longer be used ({exc}); build a new "
                               "Simulation, or Simulation.load a saved one") from None
        return self.world

    def destroy(self) -> None:
        """Give the Taichi fields back; the object is unusable afterwards."""
        self.stepper.destroy()
        self.world.destroy()

    def __enter__(self) -> "Simulation":
        return self

    def __exit__(self, *exc) -> None:
        if self.world.alive:
            self.destroy()
