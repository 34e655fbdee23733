"""Segment walls: walls made of line segments (a polyline, open or closed) that move as rigid
bodies - a drum, a hopper, an inclined chute, a footing, a shear box half.

Owns: ``SegmentWall`` (points, closed or not, kn, ks, friction, and a prescribed motion:
velocity of its pivot and spin about the pivot, or displacement and rotation from the start,
each a number or a function of time (``taichidem.scene.motion``), or a force servo along a
direction) with its
validation, and ``flatten_segments`` (the segments of all segment walls as numpy arrays: end
points relative to their wall's pivot, the wall of each segment, and the segment joined at each
end, which decides who owns a shared corner: docs/physics.md, "Walls: one system").

A disc touches a segment at the segment's closest point to the disc centre (face or end). At a
corner shared by two segments of one polyline, the corner point is one contact: it belongs to
the segment that ends there, and only while the disc centre is outside the next segment's face
region (otherwise that face is the contact). A free end (the outlet of a hopper) is a contact
point of its own.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from taichidem.scene import exact
from taichidem.scene.motion import Motion
from taichidem.scene.validate import check_range


def _xy(name: str, value) -> tuple[float, float]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.array([np.nan])
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}={value!r} must be two finite numbers (x, y)")
    return float(arr[0]), float(arr[1])


@dataclass(frozen=True)
class SegmentWall:
    """A rigid wall of line segments through ``points`` ((x, y) [m], at least 2; ``closed``
    joins the last point to the first, at least 3 then).

    kn, ks [N/m], friction [-]: the wall's contact properties (in series with the disc's, as
    the box walls). Motion, rigid: ``velocity`` (vx, vy) [m/s] of the pivot and ``spin``
    [rad/s] about the pivot (counter-clockwise positive; default pivot: the mean of the points),
    each a number or a function of time (``td.Sine``, ``td.Table``); or by position:
    ``displacement`` (dx, dy) [m] of the pivot from its start and ``rotation`` [rad], functions
    of time that are 0 at t = 0 (``taichidem.scene.motion.Motion``); or a force servo:
    ``servo_force`` [N per m of thickness] held along the unit ``servo_direction`` (the
    direction the wall moves to push into the particles; the load is the particles' force on
    the wall against it), at most ``servo_speed`` [m/s]. ``name``: a
    label for reports."""
    points: tuple
    closed: bool = False
    kn: float = 1.0e8
    ks: float = 0.0
    friction: float = 0.0
    velocity: tuple = (0.0, 0.0)
    spin: float = 0.0
    pivot: tuple | None = None
    displacement: tuple | None = None
    rotation: object = None
    servo_force: float | None = None
    servo_direction: tuple | None = None
    servo_speed: float = 1.0
    name: str = ""
    rolling_friction: float = 0.0

    def __post_init__(self):
        try:
            pts = np.asarray(self.points, dtype=np.float64)
        except (TypeError, ValueError):
            pts = np.zeros((0,))
        need = 3 if self.closed else 2
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < need or not np.all(np.isfinite(pts)):
            raise ValueError(f"SegmentWall.points must be (k, 2) finite (x, y) points [m] with "
                             f"k >= {need} ({'closed' if self.closed else 'open'} polyline); got "
                             f"shape {np.shape(pts)}")
        ends = np.roll(pts, -1, axis=0) if self.closed else pts[1:]
        length = exact.length(ends - pts[:len(ends)])
        if np.any(length <= 0):
            k = int(np.argmax(length <= 0))
            raise ValueError(f"SegmentWall.points: segment {k} has zero length (points {k} and "
                             f"{(k + 1) % len(pts)} are equal); every segment needs length > 0")
        object.__setattr__(self, "points", tuple(map(tuple, pts.tolist())))
        check_range("SegmentWall.kn", self.kn, low=0, low_open=True)
        check_range("SegmentWall.ks", self.ks, low=0)
        check_range("SegmentWall.friction", self.friction, low=0)
        check_range("SegmentWall.rolling_friction", self.rolling_friction, low=0)
        try:
            motion = Motion(velocity=self.velocity, spin=self.spin, displacement=self.displacement,
                            rotation=self.rotation)
        except ValueError as exc:
            raise ValueError(str(exc).replace("Motion", "SegmentWall")) from None
        for k in ("velocity", "spin", "displacement", "rotation"):
            object.__setattr__(self, k, getattr(motion, k))
        if self.pivot is not None:
            object.__setattr__(self, "pivot", _xy("SegmentWall.pivot", self.pivot))
        if (self.servo_force is None) != (self.servo_direction is None):
            raise ValueError("SegmentWall: servo_force and servo_direction go together (a force "
                             "servo needs both), or neither")
        if self.servo_force is not None:
            check_range("SegmentWall.servo_force", self.servo_force, low=0, low_open=True)
            d = np.array(_xy("SegmentWall.servo_direction", self.servo_direction))
            if exact.length(d) == 0:
                raise ValueError("SegmentWall.servo_direction must be a non-zero vector")
            object.__setattr__(self, "servo_direction", tuple((d / exact.length(d)).tolist()))
            if motion.timed or self.spin != 0 or self.velocity != (0.0, 0.0):
                raise ValueError("SegmentWall: a servo wall moves by its servo; give it no "
                                 "velocity, spin, displacement or rotation")
        check_range("SegmentWall.servo_speed", self.servo_speed, low=0, low_open=True)

    @property
    def segment_count(self) -> int:
        return len(self.points) if self.closed else len(self.points) - 1

    @property
    def pivot_point(self) -> tuple[float, float]:
        """The point the wall turns about [m] (``pivot`` or the mean of the points)."""
        if self.pivot is not None:
            return self.pivot
        return tuple(np.mean(np.asarray(self.points), axis=0).tolist())

    @property
    def motion(self) -> Motion:
        """The wall's prescribed motion (a servo wall: at rest until its servo moves it)."""
        return Motion(velocity=self.velocity, spin=self.spin, displacement=self.displacement,
                      rotation=self.rotation)

    def as_dict(self) -> dict:
        return dict(self.__dict__, points=[list(p) for p in self.points], **self.motion.as_dict())

    @classmethod
    def from_dict(cls, d: dict) -> SegmentWall:
        """The inverse of ``as_dict`` (a checkpoint's scene)."""
        d = dict(d)
        motion = Motion.from_dict(d)
        for k in ("velocity", "spin", "displacement", "rotation"):
            d[k] = getattr(motion, k)
        for k in ("pivot", "servo_direction"):
            if d.get(k) is not None:
                d[k] = tuple(d[k])
        return cls(**d)


def flatten_segments(walls) -> dict:
    """The segments of ``walls`` as arrays: ``a0``, ``b0`` (S, 2) end points relative to their
    wall's pivot [m]; ``wall`` (S,) the wall index; ``prev``, ``next`` (S,) the segment joined
    at the start / end (-1 for a free end); and per wall ``pivot`` (W, 2) [m]."""
    a0, b0, wall, prev, nxt, pivots = [], [], [], [], [], []
    first = 0
    for w, sw in enumerate(walls):
        pts = np.asarray(sw.points, dtype=np.float64)
        piv = np.asarray(sw.pivot_point, dtype=np.float64)
        pivots.append(piv)
        k = sw.segment_count
        ends = np.roll(pts, -1, axis=0)[:k]
        a0.append(pts[:k] - piv)
        b0.append(ends - piv)
        wall += [w] * k
        idx = np.arange(first, first + k)
        p = idx - 1
        q = idx + 1
        if sw.closed:
            p[0], q[-1] = first + k - 1, first
        else:
            p[0], q[-1] = -1, -1
        prev += p.tolist()
        nxt += q.tolist()
        first += k
    if not walls:
        z = np.zeros((0, 2))
        return dict(a0=z, b0=z, wall=np.zeros(0, np.int32), prev=np.zeros(0, np.int32),
                    next=np.zeros(0, np.int32), pivot=z)
    return dict(a0=np.concatenate(a0), b0=np.concatenate(b0), wall=np.array(wall, np.int32),
                prev=np.array(prev, np.int32), next=np.array(nxt, np.int32),
                pivot=np.array(pivots).reshape(-1, 2))


def segment_points(a0, b0, wall, pivot, angle) -> tuple[np.ndarray, np.ndarray]:
    """World end points (S, 2) of every segment, given each wall's pivot (W, 2) [m] and angle
    (W,) [rad] now: p = pivot + R(angle) p0."""
    s, c = exact.sincos(angle)
    s, c = s[wall], c[wall]

    def place(p):
        return pivot[wall] + np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]])
    return place(np.asarray(a0)), place(np.asarray(b0))


def closest_points(x, a, b, prev, nxt) -> tuple[np.ndarray, np.ndarray]:
    """For discs at x (N, 2) against every segment (a, b (S, 2)): the closest point (N, S, 2)
    and whether the contact counts (N, S) under the corner rule (module docstring). The same
    rule as the engine's kernel, in numpy, for reports and tests."""
    ab = b - a
    t = exact.dot2(x[:, None, :] - a[None], ab[None]) / exact.dot2(ab, ab)
    tc = np.clip(t, 0.0, 1.0)
    p = a[None] + tc[..., None] * ab[None]
    counts = np.ones(t.shape, bool)
    counts &= ~((t <= 0) & (prev[None] >= 0))
    # an end joined to the next segment: the corner is this segment's only while the centre is
    # not over the next segment's face
    q = np.where(nxt >= 0, nxt, 0)
    tn = exact.dot2(x[:, None, :] - a[q][None], ab[q][None]) / exact.dot2(ab[q], ab[q])
    counts &= ~((t >= 1) & (nxt[None] >= 0) & (tn > 0))
    return p, counts
