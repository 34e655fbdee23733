"""Errors of a run that went wrong physically, shared by the engine and every layer above it.

Owns: ``SimulationError`` (a run stopped because its state is no longer physical: a non-finite
value, runaway energy, an escaped disc, a negative porosity, crossed platens), raised by the
step's own checks (``taichidem.engine.simulation``), the run guard (``taichidem.record.guard``) and by
the biaxial protocol's row checks
(``taichidem.protocol.biaxial``). It lives here, in the lowest layer that runs anything, so
that every layer can raise and catch the same class (and the warnings of the step's checks,
``TunnellingWarning``, ``DomainWarning`` and ``ServoWarning``, with ``one_line_warnings``, which
prints them as one line); ``taichidem.record.guard.SimulationError`` is the same object.
"""
from __future__ import annotations

import warnings


class SimulationError(RuntimeError):
    """A run stopped because its state is not physical. Attributes: step (the step count when
    it was found), body (the body concerned, or None), quantity (what was wrong, e.g.
    "porosity"), checkpoint (the path of the last good state written, or None)."""

    def __init__(self, message, *, step, body=None, quantity="", checkpoint=None):
        super().__init__(message)
        self.step, self.body, self.quantity, self.checkpoint = step, body, quantity, checkpoint

    def __reduce__(self):
        # picklable with its keywords: a worker process's error reaches the client whole
        return (_rebuild, (str(self), self.step, self.body, self.quantity, self.checkpoint))


def _rebuild(message, step, body, quantity, checkpoint) -> SimulationError:
    return SimulationError(message, step=step, body=body, quantity=quantity, checkpoint=checkpoint)


class TunnellingWarning(UserWarning):
    """A body (or a boundary) moves too far per step for its contacts to be resolved
    (``taichidem.engine.Simulation.speed_limit``)."""


class DomainWarning(UserWarning):
    """Discs have left the scene's domain, the box as built with its margin
    (``taichidem.engine.Simulation.outside_count``)."""


class ServoWarning(UserWarning):
    """A wall's servo (a box wall's stress servo, ``WallControl.velocity_max``, or a segment
    wall's force servo, ``SegmentWall.servo_speed``) ran at its speed cap most of the time it
    touched the particles after it had reached its target: it cannot hold the target at that
    speed."""


_OWN_WARNINGS = (TunnellingWarning, DomainWarning, ServoWarning)


def one_line_warnings() -> None:
    """Print the step's own warnings (``TunnellingWarning``, ``DomainWarning``, ``ServoWarning``)
    as one line, ``warning: ServoWarning: ...``, without the file and source line Python adds
    (they point into the engine, not at the caller's scene); every other warning keeps Python's
    format. The apps and their worker processes call it; a script may. Calling it again changes
    nothing."""
    previous = warnings.formatwarning
    if getattr(previous, "taichidem_one_line", False):
        return

    def formatwarning(message, category, filename, lineno, line=None):
        if issubclass(category, _OWN_WARNINGS):
            return f"warning: {category.__name__}: {message}\n"
        return previous(message, category, filename, lineno, line)

    formatwarning.taichidem_one_line = True  # type: ignore[attr-defined]
    warnings.formatwarning = formatwarning
