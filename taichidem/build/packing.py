"""Packing: what sample to make and where its particles start (numpy only).

Owns: ``SampleSpec`` (box, edge count, diameter range, porosity, element size, seed),
``PAPER_MATERIAL`` (Table 1), the particle draw (count from the target porosity with the true
particle areas: ``draw_shapes`` without meshing, ``draw_particles`` with clumps) and the random
sequential placement of their circumscribed circles at a reduced scale (``place_circles``). The
growth to full size runs the DEM and lives in ``taichidem.protocol.preparation``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import paper
from ..scene import Material, check_range

PAPER_MATERIAL = Material(density=paper.DISC_DENSITY, kn=paper.DISC_KN, ks=paper.DISC_KS,
                          friction=paper.DISC_FRICTION)
"""Table 1 of the paper: disc density, kn, ks, friction."""


@dataclass(frozen=True)
class SampleSpec:
    """What sample to make. Lengths in metres."""
    edges: int = 4                 # polygon edge count n >= 3, or 0 for discs
    width: float = paper.BOX_WIDTH
    height: float = paper.BOX_HEIGHT
    diameter_min: float = paper.DIAMETER_MIN  # circumscribed diameter range, uniform by number
    diameter_max: float = paper.DIAMETER_MAX
    porosity: float = paper.POROSITY
    element_size: float = paper.ELEMENT_SIZE  # mesh target size h
    seed: int = 1
    material: Material = PAPER_MATERIAL
    wall_kn_lateral: float = paper.WALL_KN_LATERAL
    wall_kn_platen: float = paper.WALL_KN_PLATEN
    growth_stages: int = 40
    growth_steps: int = 150        # steps per growth stage
    settle_ratio: float = 1e-2     # mean unbalanced force / mean contact force
    settle_steps_max: int = 20000
    growth_friction: float = 0.0   # particle friction during growth and settling
    local_damping: float = 0.7
    safety: float = 0.5            # time step safety factor during generation

    def __post_init__(self):
        if not (isinstance(self.edges, (int, np.integer)) and (self.edges == 0 or self.edges >= 3)):
            raise ValueError(f"edges={self.edges!r} must be 0 (discs) or an integer >= 3")
        check_range("width", self.width, low=0, low_open=True)
        check_range("height", self.height, low=0, low_open=True)
        check_range("diameter_min", self.diameter_min, low=0, low_open=True)
        check_range("diameter_max", self.diameter_max, low=self.diameter_min)
        check_range("porosity", self.porosity, low=0, high=1, low_open=True, high_open=True)
        check_range("element_size", self.element_size, low=0, high=self.diameter_max, low_open=True)
        check_range("seed", self.seed, low=0, integer=True)
        if self.diameter_max > min(self.width, self.height):
            raise ValueError(f"width={self.width!r}, height={self.height!r}: the box is smaller than a "
                             f"particle; allowed: width and height >= diameter_max={self.diameter_max:g} m")
        check_range("growth_stages", self.growth_stages, low=1, integer=True)
        check_range("growth_steps", self.growth_steps, low=1, integer=True)
        check_range("settle_ratio", self.settle_ratio, low=0, low_open=True)
        check_range("local_damping", self.local_damping, low=0, high=1, high_open=True)
        check_range("settle_steps_max", self.settle_steps_max, low=0, integer=True)
        check_range("growth_friction", self.growth_friction, low=0)
        check_range("wall_kn_lateral", self.wall_kn_lateral, low=0, low_open=True)
        check_range("wall_kn_platen", self.wall_kn_platen, low=0, low_open=True)
        check_range("safety", self.safety, low=0, high=1, low_open=True)
        if not isinstance(self.material, Material):
            raise ValueError(f"material={self.material!r} must be a taichidem.scene.Material")

    @property
    def label(self) -> str:
        return "discs" if self.edges == 0 else f"n={self.edges}"


def draw_shapes(spec: SampleSpec, rng: np.random.Generator):
    """Particle outlines until their true areas fill (1 - porosity) of the box: the count is the
    one whose total area is closest to the target. Returns (polygons (k, 2) [m] about the
    circle centre, None for a disc; circumscribed radii [m]; true areas [m^2]). Nothing is
    meshed: the count and the porosity follow from the exact areas alone."""
    from taichidem import build as shapes
    target = (1.0 - spec.porosity) * spec.width * spec.height
    polygons, radii, areas, total = [], [], [], 0.0
    while True:
        d = rng.uniform(spec.diameter_min, spec.diameter_max)
        if spec.edges:
            polygon = shapes.random_polygon(int(spec.edges), 0.5 * d, rng)
            area = shapes.polygon_area(polygon)
        else:
            polygon, area = None, math.pi * (0.5 * d) ** 2
        if total + area > target and abs(total + area - target) > abs(total - target):
            break
        polygons.append(polygon)
        radii.append(0.5 * d)
        areas.append(area)
        total += area
        if total >= target:
            break
    return polygons, np.array(radii), np.array(areas)


def draw_particles(spec: SampleSpec, rng: np.random.Generator):
    """The particles of ``draw_shapes``, each meshed into its clump (element size
    ``spec.element_size``). Returns (clumps, circumscribed radii)."""
    from taichidem import build as shapes
    polygons, radii, _ = draw_shapes(spec, rng)
    clumps = [shapes.disc_clump(r) if p is None else
              shapes.clump_from_polygon(p, spec.element_size, circle_radius=r)
              for p, r in zip(polygons, radii)]
    return clumps, radii


def place_circles(radii: np.ndarray, width: float, height: float, rng: np.random.Generator,
                  *, scale: float, attempts: int = 2000) -> np.ndarray:
    """Random sequential addition of circles of radius scale*radii in the box, largest first.
    Returns centres (k, 2) in the input order; raises if a circle finds no place."""
    r = radii * scale
    order = np.argsort(-r, kind="stable")
    cell = 2 * r.max()
    grid: dict = {}
    centres = np.zeros((len(r), 2))
    for idx in order:
        ri = r[idx]
        for _ in range(attempts):
            p = np.array([rng.uniform(ri, width - ri), rng.uniform(ri, height - ri)])
            cx, cy = int(p[0] / cell), int(p[1] / cell)
            ok = True
            for gx in range(cx - 1, cx + 2):
                for gy in range(cy - 1, cy + 2):
                    for j in grid.get((gx, gy), ()):
                        if np.sum((centres[j] - p) ** 2) < (ri + r[j]) ** 2:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                centres[idx] = p
                grid.setdefault((cx, cy), []).append(idx)
                break
        else:
            raise RuntimeError(f"could not place particle {idx} at scale {scale:.3f}: box too full")
    return centres
