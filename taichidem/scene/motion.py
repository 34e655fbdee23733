"""Prescribed motion as a function of time, for segment walls and held bodies.

Owns: the time functions ``Sine`` and ``Table`` (a plain number is a constant), ``Motion`` (a
velocity and spin, or a displacement and rotation from the start, each component a number or a
time function), their validation, their closed forms on the host (``value``, ``integral``) and
the arrays the step reads them from (``pack_motions``).

The step evaluates each component's *displacement* D(t) since t = 0 in closed form (a velocity's
integral: a sine's is analytic, a table's is its trapezoids, exact for a piecewise-linear
velocity) and moves the wall or body by D(t + dt) - D(t) in the step from t, at the velocity
(D(t + dt) - D(t)) / dt: the motion does not drift with the number of steps (docs/physics.md,
"Motion as a function of time"). Time is the simulation's clock (``Simulation.time``), 0 at its
start, carried by checkpoints.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from taichidem.scene.validate import check_range

# kinds of a component in the arrays the step reads
CONSTANT, SINE, TABLE = 0, 1, 2
# most knots one table may have (a longer path: resample it)
MAX_KNOTS = 100_000


@dataclass(frozen=True)
class Sine:
    """offset + amplitude sin(2 pi frequency t + phase): t [s], frequency [Hz] > 0, phase
    [rad]; amplitude and offset in the unit of what it drives (m/s, rad/s; m, rad)."""
    amplitude: float
    frequency: float
    phase: float = 0.0
    offset: float = 0.0

    def __post_init__(self):
        check_range("Sine.amplitude", self.amplitude)
        check_range("Sine.frequency", self.frequency, low=0, high=1e12, low_open=True)
        check_range("Sine.phase", self.phase)
        check_range("Sine.offset", self.offset)
        for k in ("amplitude", "frequency", "phase", "offset"):
            object.__setattr__(self, k, float(getattr(self, k)))

    @property
    def omega(self) -> float:
        return 2.0 * math.pi * self.frequency

    def value(self, t: float) -> float:
        return self.offset + self.amplitude * math.sin(self.omega * t + self.phase)

    def integral(self, t: float) -> float:
        """The integral of ``value`` from 0 to t."""
        w = self.omega
        return self.offset * t + self.amplitude / w * (math.cos(self.phase) - math.cos(w * t + self.phase))

    def as_dict(self) -> dict:
        return dict(kind="sine", **self.__dict__)


@dataclass(frozen=True)
class Table:
    """Piecewise linear through (``times[k]``, ``values[k]``) [s, unit of what it drives],
    times strictly increasing (at least one knot), held at the first value before the first
    time and at the last value after the last."""
    times: tuple
    values: tuple

    def __post_init__(self):
        try:
            t = np.asarray(self.times, dtype=np.float64)
            v = np.asarray(self.values, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("Table: times and values must be sequences of numbers") from None
        if t.ndim != 1 or v.shape != t.shape or not 1 <= t.size <= MAX_KNOTS:
            raise ValueError(f"Table: times and values must be two 1-D sequences of the same length, "
                             f"1 to {MAX_KNOTS} knots; got shapes {t.shape} and {v.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError("Table: times and values must be finite")
        if np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0))
            raise ValueError(f"Table.times must increase strictly; times[{k}]={t[k]!r} and "
                             f"times[{k + 1}]={t[k + 1]!r}")
        with np.errstate(all="ignore"):
            slope = np.diff(v) / np.diff(t)
            area = 0.5 * (np.abs(v[1:]) + np.abs(v[:-1])) * np.diff(t)
        if not (np.all(np.isfinite(slope)) and np.isfinite(area.sum()) and np.isfinite(v * t).all()):
            k = int(np.argmax(~np.isfinite(slope))) if slope.size else 0
            raise ValueError(f"Table: the values are too large for their times (the slope or the "
                             f"integral is not finite near times[{k}]={t[k]!r})")
        object.__setattr__(self, "times", tuple(t.tolist()))
        object.__setattr__(self, "values", tuple(v.tolist()))

    def value(self, t: float) -> float:
        return float(np.interp(t, self.times, self.values))

    def _knot_integrals(self) -> np.ndarray:
        """The integral of ``value`` from the first knot's time to each knot's (trapezoids)."""
        t, v = np.asarray(self.times), np.asarray(self.values)
        f = np.zeros_like(t)
        f[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))
        return f

    def _from_first(self, t: float, f: np.ndarray) -> float:
        """The integral of ``value`` from the first knot's time to t (``f``: ``_knot_integrals``)."""
        times, v = np.asarray(self.times), np.asarray(self.values)
        if t <= times[0]:
            return float(v[0] * (t - times[0]))
        if t >= times[-1]:
            return float(f[-1] + v[-1] * (t - times[-1]))
        k = int(np.searchsorted(times, t, side="right")) - 1
        h = t - times[k]
        slope = (v[k + 1] - v[k]) / (times[k + 1] - times[k])
        return float(f[k] + v[k] * h + 0.5 * slope * h * h)

    def cumulative(self) -> np.ndarray:
        """The integral of ``value`` from 0 to each knot's time (negative for a knot before 0)."""
        f = self._knot_integrals()
        return f - self._from_first(0.0, f)

    def integral(self, t: float) -> float:
        """The integral of ``value`` from 0 to t."""
        f = self._knot_integrals()
        return self._from_first(t, f) - self._from_first(0.0, f)

    def as_dict(self) -> dict:
        return dict(kind="table", times=list(self.times), values=list(self.values))


def component(name: str, value):
    """A motion component: a finite number (returned as float), a ``Sine`` or a ``Table``;
    a ValueError naming ``name`` otherwise (a Python function cannot run in the compiled step)."""
    if isinstance(value, (Sine, Table)):
        return value
    if callable(value):
        raise ValueError(f"{name}: a Python function cannot run in the compiled step; give a number, "
                         f"td.Sine(amplitude, frequency, phase, offset) or td.Table(times, values)")
    return check_range(name, value)


def component_from_dict(value):
    """The inverse of ``as_dict`` for one component (a number stays a number)."""
    if isinstance(value, dict):
        d = {k: v for k, v in value.items() if k != "kind"}
        return Sine(**d) if value.get("kind") == "sine" else Table(**d)
    return float(value)


def component_dict(value):
    return value.as_dict() if isinstance(value, (Sine, Table)) else float(value)


def is_function(value) -> bool:
    return isinstance(value, (Sine, Table))


def value_at(value, t: float) -> float:
    return value.value(t) if is_function(value) else float(value)


def integral_at(value, t: float) -> float:
    return value.integral(t) if is_function(value) else float(value) * t


@dataclass(frozen=True)
class Motion:
    """How a wall's pivot or a held body moves: ``velocity`` (vx, vy) [m/s] and ``spin``
    [rad/s], or ``displacement`` (dx, dy) [m] from where it starts and ``rotation`` [rad] from
    its start angle (given: the motion is by position; each is 0 at t = 0, so nothing jumps).
    Each component is a number, a ``Sine`` or a ``Table`` of the simulation's time."""
    velocity: tuple = (0.0, 0.0)
    spin: object = 0.0
    displacement: tuple | None = None
    rotation: object = None

    def __post_init__(self):
        by_position = self.displacement is not None or self.rotation is not None
        vel = _pair("Motion.velocity", self.velocity)
        spin = component("Motion.spin", self.spin)
        if by_position:
            if any(is_function(c) or c != 0.0 for c in (*vel, spin)):
                raise ValueError("Motion: give a velocity and spin, or a displacement and rotation "
                                 "(by position), not both")
            disp = _pair("Motion.displacement", self.displacement if self.displacement is not None
                         else (0.0, 0.0))
            rot = component("Motion.rotation", self.rotation if self.rotation is not None else 0.0)
            for name, c in (("displacement x", disp[0]), ("displacement y", disp[1]), ("rotation", rot)):
                v0 = value_at(c, 0.0)
                scale = _scale(c)
                if abs(v0) > 1e-12 * scale:
                    raise ValueError(f"Motion.{name} is {v0!r} at t = 0; a displacement starts at 0 "
                                     f"(the wall or body would jump): shift it (Sine offset, Table "
                                     f"values) so that it is 0 at t = 0")
            object.__setattr__(self, "displacement", disp)
            object.__setattr__(self, "rotation", rot)
            object.__setattr__(self, "velocity", (0.0, 0.0))
            object.__setattr__(self, "spin", 0.0)
        else:
            object.__setattr__(self, "velocity", vel)
            object.__setattr__(self, "spin", spin)

    @property
    def by_position(self) -> bool:
        return self.displacement is not None

    @property
    def components(self) -> tuple:
        """(x, y, angle): what drives each (displacements by position, velocities otherwise)."""
        if self.displacement is not None:
            return (*self.displacement, self.rotation)
        return (*self.velocity, self.spin)

    @property
    def timed(self) -> bool:
        """Some component is a function of time (else the motion is a constant velocity)."""
        return any(is_function(c) for c in self.components)

    def displacement_at(self, t: float) -> np.ndarray:
        """(dx, dy, dangle) [m, m, rad] from t = 0 to t, in closed form."""
        f = value_at if self.by_position else integral_at
        return np.array([f(c, t) for c in self.components])

    def velocity_at(self, t: float) -> np.ndarray:
        """(vx, vy, spin) at t (by position: the displacement's slope, by a central difference
        of 1e-9 s)."""
        if self.by_position:
            h = 1e-9
            return (self.displacement_at(t + h) - self.displacement_at(max(t - h, 0.0))) / (t + h - max(t - h, 0.0))
        return np.array([value_at(c, t) for c in self.components])

    def as_dict(self) -> dict:
        if self.by_position:
            return dict(displacement=[component_dict(c) for c in self.displacement or ()],
                        rotation=component_dict(self.rotation))
        return dict(velocity=[component_dict(c) for c in self.velocity], spin=component_dict(self.spin))

    @classmethod
    def from_dict(cls, d: dict) -> Motion:
        if d.get("displacement") is not None or d.get("rotation") is not None:
            return cls(displacement=tuple(component_from_dict(c) for c in d["displacement"]),
                       rotation=component_from_dict(d["rotation"]))
        return cls(velocity=tuple(component_from_dict(c) for c in d["velocity"]),
                   spin=component_from_dict(d["spin"]))


def _pair(name: str, value) -> tuple:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{name}={value!r} must be two components (x, y), each a number, "
                         f"td.Sine or td.Table")
    return (component(f"{name}[0]", value[0]), component(f"{name}[1]", value[1]))


def _scale(c) -> float:
    if isinstance(c, Sine):
        return abs(c.amplitude) + abs(c.offset) + 1e-300
    if isinstance(c, Table):
        return float(np.max(np.abs(c.values))) + 1e-300
    return abs(float(c)) + 1e-300


def pack_motions(motions) -> dict:
    """The arrays the step reads for ``motions`` (a sequence of ``Motion``, one per mover):
    ``mode`` (M,) 0 by velocity, 1 by position; per component (3 M, in x, y, angle order)
    ``kind`` (CONSTANT, SINE, TABLE), ``param`` (3 M, 4) (a constant: its value; a sine:
    amplitude, omega, phase, offset), ``start``, ``count`` into the knots; the knots ``knot``
    (K, 3): time, value and the integral from 0 to the knot."""
    mode, kind, start, count = [], [], [], []
    param: list[list[float]] = []
    knots: list[tuple[float, float, float]] = []
    for m in motions:
        mode.append(1 if m.by_position else 0)
        for c in m.components:
            p = [0.0, 0.0, 0.0, 0.0]
            s = n = 0
            if isinstance(c, Sine):
                kind.append(SINE)
                p = [c.amplitude, c.omega, c.phase, c.offset]
            elif isinstance(c, Table):
                kind.append(TABLE)
                s, n = len(knots), len(c.times)
                knots.extend(zip(c.times, c.values, c.cumulative().tolist(), strict=True))
            else:
                kind.append(CONSTANT)
                p[0] = float(c)
            param.append(p)
            start.append(s)
            count.append(n)
    return dict(mode=np.array(mode, np.int32), kind=np.array(kind, np.int32),
                param=np.array(param, np.float64).reshape(-1, 4), start=np.array(start, np.int32),
                count=np.array(count, np.int32), knot=np.array(knots, np.float64).reshape(-1, 3))
