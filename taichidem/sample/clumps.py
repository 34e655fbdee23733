"""Clumps: rigid particles made of overlapping discs, from a polygon's mesh or a single disc.

Owns: the frozen ``Clump`` record the world is built from, ``clump_from_polygon`` (each mesh
element becomes one disc of the element's area at its centroid; mass properties from the
polygon), ``disc_clump`` and ``make_particle`` (a particle of the paper: disc or random polygon).
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from taichidem.sample.mesher import DEFAULT_ELEMENT_SIZE, mesh_polygon
from taichidem.sample.polygons import (
    MAX_EDGES,
    _as_polygon,
    polygon_area,
    polygon_centroid,
    polygon_second_moment,
    random_polygon,
)
from taichidem.scene import exact
from taichidem.scene.validate import check_range


@dataclass(frozen=True, eq=False)
class Clump:
    """A rigid particle made of overlapping discs (a single disc is a clump of one).

    disc_offset: disc centres relative to the clump's centroid [m], shape (k, 2).
    disc_radius: disc radii [m], shape (k,); disc area = its mesh element's area.
    area: the particle's area [m^2] (the polygon's, or pi r^2): mass per unit density per 1 m.
    centroid: the polygon's centroid in the frame the polygon was given in [m], shape (2,).
    inertia: polar second moment of area about the centroid [m^4]: moment of inertia per unit
        density per 1 m (the polygon's exactly, not a sum over the overlapping discs).
    polygon: polygon vertices relative to the centroid [m], shape (n, 2), CCW; None for a disc.
    edges: number of polygon edges n; 0 for a disc.
    circle_radius: radius of the circumscribed circle the polygon was drawn in [m] (alpha uses
        it); None when not known.
    """

    disc_offset: np.ndarray
    disc_radius: np.ndarray
    area: float
    centroid: np.ndarray
    inertia: float
    polygon: np.ndarray | None
    edges: int
    circle_radius: float | None = None

    @property
    def disc_count(self) -> int:
        """Number of discs."""
        return int(self.disc_radius.shape[0])

    @property
    def extent(self) -> float:
        """Largest distance from the centroid to a point of any disc [m]."""
        return float(np.max(exact.length(self.disc_offset)
                            + self.disc_radius))


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def clump_from_polygon(polygon, h: float = DEFAULT_ELEMENT_SIZE, *, element_kind: str = "quad",
                       circle_radius: float | None = None) -> Clump:
    """Clump of discs for a convex polygon: one disc per mesh element (paper §2).

    polygon: CCW convex vertices [m], shape (n, 2). h: target element size [m] (see
    ``mesh_polygon``). Each disc has its element's area (r = sqrt(A_e / pi)) and sits at its
    element's centroid. Area, centroid and inertia are the polygon's, computed exactly.
    """
    P = _as_polygon(polygon)
    mesh = mesh_polygon(P, h, element_kind=element_kind)
    centroid = polygon_centroid(P)
    if circle_radius is not None:
        circle_radius = check_range("circle_radius", circle_radius, low=0, low_open=True)
    return Clump(
        disc_offset=_frozen(mesh.element_centroid - centroid),
        disc_radius=_frozen(np.sqrt(mesh.element_area / math.pi)),
        area=polygon_area(P),
        centroid=_frozen(centroid),
        inertia=polygon_second_moment(P),
        polygon=_frozen(P - centroid),
        edges=int(P.shape[0]),
        circle_radius=circle_radius,
    )


def disc_clump(radius: float) -> Clump:
    """A plain disc particle of radius ``radius`` [m]: one disc at offset 0, area pi r^2,
    inertia pi r^4 / 2, edges 0, polygon None."""
    r = check_range("radius", radius, low=0, low_open=True)
    return Clump(
        disc_offset=_frozen(np.zeros((1, 2))),
        disc_radius=_frozen(np.array([r])),
        area=math.pi * r * r,
        centroid=_frozen(np.zeros(2)),
        inertia=0.5 * math.pi * r ** 4,
        polygon=None,
        edges=0,
        circle_radius=r,
    )


def make_particle(edges: int, radius: float, rng: np.random.Generator,
                  h: float = DEFAULT_ELEMENT_SIZE, *, element_kind: str = "quad") -> Clump:
    """A particle of the paper: a disc (edges = 0) or a random polygon clump (edges >= 3).

    radius: circumscribed radius [m] (the disc's radius for edges = 0). rng: numpy Generator,
    used only for polygons (a disc draws nothing). h: target element size [m].
    """
    if (isinstance(edges, bool) or not isinstance(edges, numbers.Integral)
            or not (edges == 0 or 3 <= edges <= MAX_EDGES)):
        raise ValueError(f"edges must be 0 (disc) or an integer >= 3 and <= {MAX_EDGES} (beyond "
                         f"that the mesh no longer changes: docs/physics.md); got {edges!r}")
    if edges == 0:
        return disc_clump(radius)
    polygon = random_polygon(int(edges), radius, rng)
    return clump_from_polygon(polygon, h, element_kind=element_kind, circle_radius=radius)


# --------------------------------------------------------------------------------------------
# outline error of a clump
