"""The run guard: stop a run that has gone wrong, say what and where, keep the last good state.

Owns: ``Guard`` (checked by ``Simulation.run`` every ``interval`` steps, cheaply, from numpy copies
of body state): non-finite positions or velocities (the step stops at one itself, every step,
through ``fail`` here: ``taichidem.engine.checks``; the guard sees a state changed between
chunks), runaway kinetic energy (above ``energy_limit`` or ``energy_growth`` x the largest
value seen at a good check) and escaped discs (a disc centre outside the walls by more than
``escape_margin``). On failure it writes
the last good state (kept in memory at each good check) to ``checkpoint_path`` when one is
given, and raises ``SimulationError`` naming the step, the body and the quantity. ``run_guard``
attaches one to a ``BiaxialRun``, checked between its chunks (as every app runs it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from taichidem.engine import checkpoint
from taichidem.engine.checkpoint import step_count_of
from taichidem.engine.errors import SimulationError
from taichidem.scene.walls import wall_gaps

__all__ = ["Guard", "SimulationError", "run_guard"]


@dataclass
class Guard:
    interval: int = 1000
    energy_limit: float = math.inf      # J per m: absolute cap on kinetic energy
    energy_growth: float = math.inf     # cap relative to the largest kinetic energy seen so far
    escape_margin: float | None = None  # m; default: the largest disc diameter
    checkpoint_path: object = None
    keep_last_good: bool = True
    last_good: dict | None = field(default=None, repr=False)
    kinetic_max: float = 0.0

    def start(self, sim) -> None:
        """Take the state the guard is attached in as the first good state."""
        if self.keep_last_good:
            self.last_good = checkpoint.capture(sim)

    def check(self, sim) -> None:
        w = sim.world
        desc = w.desc
        now = w.state()
        x, v, om = now["body_position"], now["body_velocity"], now["body_spin"]
        step = sim.step_count
        # the step stops at a non-finite pose itself; this sees a state changed between chunks
        bad = ~np.isfinite(x).all(axis=1) | ~np.isfinite(v).all(axis=1) | ~np.isfinite(om)
        if bad.any():
            b = int(np.argmax(bad))
            what = "position" if not np.isfinite(x[b]).all() else "velocity"
            self.fail(sim, f"step {step}: body {b} has a non-finite {what} "
                               f"(x={x[b].tolist()}, v={v[b].tolist()}, omega={float(om[b])})", b, what)
        ke_b = 0.5 * desc.body_mass * np.einsum("ij,ij->i", v, v) + 0.5 * desc.body_inertia * om ** 2
        ke = float(ke_b.sum())
        limit = min(self.energy_limit, self.energy_growth * self.kinetic_max if self.kinetic_max > 0 else math.inf)
        if ke > limit:
            b = int(np.argmax(ke_b))
            self.fail(sim, f"step {step}: kinetic energy {ke:.4g} J/m exceeds the limit {limit:.4g} J/m "
                                f"(fastest body {b}: |v| = {float(np.linalg.norm(v[b])):.4g} m/s)", b,
                       "kinetic energy")
        xl, xr, yb, yt = now["wall_position"]
        margin = self.escape_margin if self.escape_margin is not None else 2 * float(desc.disc_radius.max())
        d = now["disc_position"]
        out = (wall_gaps(d, now["wall_position"]) < -margin).any(axis=1)
        if out.any():
            k = int(np.argmax(out))
            b = int(desc.disc_body[k])
            self.fail(sim, f"step {step}: disc {k} of body {b} escaped the box at {d[k].tolist()} "
                                f"(walls x {xl:.4g}..{xr:.4g}, y {yb:.4g}..{yt:.4g})", b, "escaped disc")
        self.kinetic_max = max(self.kinetic_max, ke)
        if self.keep_last_good:
            self.last_good = checkpoint.capture(sim)

    def fail(self, sim, message, body, quantity):
        """Stop the run: write the last good state (if kept and a path is given) and raise
        SimulationError with ``message`` naming ``body`` and ``quantity``."""
        path = None
        if self.checkpoint_path is not None and self.last_good is not None:
            path = checkpoint.save(self.checkpoint_path, data=self.last_good)
            message += f"; last good state (step {int(_step_of(self.last_good))}) written to {path}"
        raise SimulationError(message, step=sim.step_count, body=body, quantity=quantity, checkpoint=path)


def _step_of(data) -> int:
    return step_count_of(data)


# ---------------------------------------------------------------------------------------------
# The guard of a biaxial run, as the apps attach it
# ---------------------------------------------------------------------------------------------
#: Kinetic energy limit: the whole sample moving at this many times the fastest wall the
#: protocol drives (the servo's speed cap or the platens' strain-rate speed); a quasi-static
#: test stays orders of magnitude below it.
GUARD_SPEED_FACTOR = 10.0


def run_guard(run, *, checkpoint_path=None):
    """The run guard (``taichidem.record.guard.Guard``) of a ``BiaxialRun``, as a function
    ``check(*ignored) -> False`` to call between the run's chunks: pass it as
    ``run.run(stop=check)`` or ``consolidate(on_event=check)``, or call it after ``advance()``.
    A non-finite state, a disc escaped through a wall or a runaway kinetic energy raises
    SimulationError naming step, body and quantity; the last good state goes to
    ``checkpoint_path`` when given. ``check.guard`` is the Guard.

    Checked between chunks (every consolidation check, every history row) rather than set as
    ``run.simulation.guard``: the sim hook splits ``Simulation.run`` at the guard's interval, and
    the time summed per piece then differs from the unsplit run's in the last bit (measured on a
    tiny run: t = 0.010690991243462282 against ...284 s at the fourth row), which the platen
    ramp turns into other results. Between chunks the guard only reads: a guarded run is bit for
    bit the unguarded one."""
    spec = run.spec
    _xl, _xr, yb, yt = (float(v) for v in run.simulation.box())
    speed = GUARD_SPEED_FACTOR * max(spec.velocity_max, spec.strain_rate * (yt - yb))
    mass = float(run.simulation.description.body_mass.sum())
    guard = Guard(energy_limit=0.5 * mass * speed ** 2, checkpoint_path=checkpoint_path)
    guard.start(run.simulation)

    def check(*ignored) -> bool:
        guard.check(run.simulation)
        return False

    check.guard = guard
    return check
