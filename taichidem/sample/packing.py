"""Packing: what sample to make and where its particles start (numpy only).

Owns: ``SampleSpec`` (box, edge count, diameter range and size distribution, porosity, element
size, seed) and the
limits it enforces before any sample is drawn (``POROSITY_MIN``, ``MAX_EDGES``, h <= d_min;
docs/physics.md, "Limits"), ``estimate_memory`` (bytes a sample will take, from the spec
alone) and ``available_memory`` (what the machine has free), ``PAPER_MATERIAL`` (Table 1), the
particle draw (count from the target porosity with the true particle areas: ``draw_shapes``
without meshing, ``draw_particles`` with clumps) and the random sequential placement of their
circumscribed circles at a reduced scale (``place_circles``). The growth to full size runs the
DEM and lives in ``taichidem.protocol.preparation``.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from taichidem import paper
from taichidem.sample.clumps import clump_from_polygon, disc_clump
from taichidem.sample.polygons import MAX_EDGES, _diameter, polygon_area, random_polygon
from taichidem.sample.sizes import UNIFORM, SizeDistribution
from taichidem.scene import Material, check_range, exact

PAPER_MATERIAL = Material(density=paper.DISC_DENSITY, kn=paper.DISC_KN, ks=paper.DISC_KS,
                          friction=paper.DISC_FRICTION)
"""Table 1 of the paper: disc density, kn, ks, friction."""

POROSITY_MIN = 0.12
"""Lowest porosity ``SampleSpec`` accepts. Random close packing of frictionless discs in 2D is
at porosity about 0.16; the generator reaches lower porosities only by pressing the particles
into each other. Measured (100 x 200 mm box, seed 1, discs and n = 4, 6, 8; docs/physics.md,
"Limits"): at 0.12 the generated samples carry 1.2-2.4 MPa with mean disc overlaps of 5-17 % of
the smaller disc radius (deepest 0.15-0.85 radius); at 0.10 a clump's disc sinks a whole radius
into another particle (n = 4: 1.25, n = 6: 1.0), which is interpenetration, not packing."""

# Bytes per item of the engine's field slot (taichidem.engine.fields.Slot of clumps of one
# material, float64, wall shear on; counted field by field, and a test holds them to the slot):
# per disc of capacity 18 floats (radius, offset 2, position 2, force 2, torque, build position 2,
# neighbour rows 2 x 4 shear springs) and 14 int32 (body, part, cell, neighbour count, list
# starts 2, neighbour rows 2 x 4; a disc's material only with several materials, its body and
# offset only with clumps: an upper bound); per wall candidate (fields.WallSlots, two buffers;
# a slot starts with fields.wall_slot_capacity of them) its disc and segment count, and 6 wall
# slots of a segment, an overlap, a force 2, a point 2, a normal 2 and a shear spring; per body
# 8 floats and 1 int32; per grid cell 3 int32. Capacities are powers of two (fields.capacity); a list that outgrows its
# 4 rows per disc grows (taichidem.engine.neighbors.grow_list), and so do the wall slots.
FIELD_BYTES_PER_DISC = 18 * 8 + 14 * 4
FIELD_BYTES_PER_WALL_CANDIDATE = 2 * (2 * 4 + 6 * (8 * 8 + 4))
FIELD_BYTES_PER_BODY = 8 * 8 + 4
FIELD_BYTES_PER_CELL = 3 * 4
HOST_BYTES_PER_DISC = 640
"""numpy working memory per disc while a sample is made: the largest traced (tracemalloc) peak
of make_sample was 540-610 bytes per disc (22 874 to 38 703 discs, h = 1-3 mm)."""
ELEMENT_AREA = 0.68
"""Mean mesh element area over h^2 (the mesher's measured 0.68-0.73, the low end: more discs)."""


@dataclass(frozen=True)
class SampleSpec:
    """What sample to make. Lengths in metres."""
    edges: int = 4                 # polygon edge count n >= 3, or 0 for discs
    width: float = paper.BOX_WIDTH
    height: float = paper.BOX_HEIGHT
    diameter_min: float = paper.DIAMETER_MIN  # circumscribed diameter range [m] ...
    diameter_max: float = paper.DIAMETER_MAX
    sizes: SizeDistribution = UNIFORM  # ... and how the diameters spread in it (the paper's: uniform)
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
        if isinstance(self.edges, bool) or not isinstance(self.edges, (int, np.integer)) or \
                not (self.edges == 0 or 3 <= self.edges <= MAX_EDGES):
            raise ValueError(f"edges={self.edges!r} must be 0 (discs) or an integer >= 3 and <= "
                             f"{MAX_EDGES} (beyond {MAX_EDGES} edges the mesh of a particle no "
                             "longer changes: docs/physics.md)")
        check_range("width", self.width, low=0, low_open=True)
        check_range("height", self.height, low=0, low_open=True)
        check_range("diameter_min", self.diameter_min, low=0, low_open=True)
        check_range("diameter_max", self.diameter_max, low=self.diameter_min)
        check_range("porosity", self.porosity, low=0, high=1, low_open=True, high_open=True)
        if self.porosity < POROSITY_MIN:
            raise ValueError(f"porosity={self.porosity!r} is below what random packing reaches: "
                             f"allowed [{POROSITY_MIN:g}, 1) (random close packing of discs is at "
                             f"about 0.16; below {POROSITY_MIN:g} the generator can only press "
                             "the particles into each other: docs/physics.md)")
        if self.edges == 0:  # discs are not meshed: h only has to be a length
            check_range("element_size", self.element_size, low=0, high=self.diameter_max,
                        low_open=True)
        else:
            check_range("element_size", self.element_size, low=0, high=self.diameter_min,
                        low_open=True)
        check_range("seed", self.seed, low=0, integer=True)
        if not isinstance(self.sizes, SizeDistribution):
            raise ValueError(f"sizes={self.sizes!r} must be a taichidem.sample.SizeDistribution")
        self.sizes.check(self.diameter_min, self.diameter_max)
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
        largest = math.pi * self.diameter_max ** 2 / 4.0
        if (1.0 - self.porosity) * self.width * self.height < largest:
            raise ValueError(f"porosity={self.porosity!r}: the solid area of a {self.width:g} x "
                             f"{self.height:g} m box at this porosity is smaller than one "
                             f"particle of diameter_max={self.diameter_max:g} m ({largest:.3g} "
                             "m^2); lower the porosity or enlarge the box")

    @property
    def label(self) -> str:
        return "discs" if self.edges == 0 else f"n={self.edges}"


def _mean_area_ratio(edges: int) -> float:
    """Mean area of the paper's random n-gon (Eq. 1-3) over its circumscribed circle's, from
    256 polygons of a fixed stream (deterministic, about 5 ms; 1 for discs)."""
    if edges == 0:
        return 1.0
    if edges not in _AREA_RATIO:
        rng = np.random.default_rng(12345)
        _AREA_RATIO[edges] = float(np.mean([polygon_area(random_polygon(edges, 1.0, rng))
                                            for _ in range(256)])) / math.pi
    return _AREA_RATIO[edges]


_AREA_RATIO: dict = {}


def _mean_particle_area(spec: SampleSpec) -> float:
    """Mean true particle area [m^2]: alpha_n pi E[d^2] / 4, d by number of ``spec.sizes``."""
    mean_d2 = spec.sizes.mean_square(spec.diameter_min, spec.diameter_max)
    return _mean_area_ratio(int(spec.edges)) * math.pi * mean_d2 / 4.0


def estimate_counts(spec: SampleSpec) -> tuple[float, float]:
    """(particles, discs) a sample of ``spec`` will have, from the spec alone: the box's solid
    area over the mean particle area, and per particle its area over ``ELEMENT_AREA`` h^2
    discs (at least one; one for a disc particle)."""
    mean_area = _mean_particle_area(spec)
    particles = max(1.0, (1.0 - spec.porosity) * spec.width * spec.height / mean_area)
    per_particle = 1.0 if spec.edges == 0 else max(1.0, mean_area / (ELEMENT_AREA * spec.element_size ** 2))
    return particles, particles * per_particle


def estimate_memory(spec: SampleSpec) -> int:
    """Bytes a sample of ``spec`` takes while it is made and run (an estimate from the spec
    alone, before anything is drawn): its disc count (particles from the box area, porosity and
    mean particle area; discs per particle from the element size: particle area over
    ``ELEMENT_AREA`` h^2) times the engine's bytes per disc in its power-of-two capacity class
    (``FIELD_BYTES_PER_DISC``), plus the numpy working memory per disc
    (``HOST_BYTES_PER_DISC``), the bodies and the grid cells. Within 10 % of the measured disc
    counts of the paper's samples; the real sample is drawn at random."""
    particles, discs = estimate_counts(spec)
    # largest disc radius: an element of up to ~2.1 h^2 (the mesher's largest), or the largest disc
    r_max = 0.5 * spec.diameter_max if spec.edges == 0 else \
        min(0.5 * spec.diameter_max, math.sqrt(2.1 / math.pi) * spec.element_size)
    cells = (1.5 * spec.width / (2 * r_max) + 2) * (1.5 * spec.height / (2 * r_max) + 2)
    if not math.isfinite(discs * cells) or discs > 2 ** 62 or cells > 2 ** 62:
        return 2 ** 63 - 1
    return int(FIELD_BYTES_PER_DISC * _capacity(discs, 1024) + HOST_BYTES_PER_DISC * discs
               + FIELD_BYTES_PER_WALL_CANDIDATE * max(1024, _capacity(discs, 1024) // 32)
               + FIELD_BYTES_PER_BODY * _capacity(particles, 1024)
               + FIELD_BYTES_PER_CELL * _capacity(cells, 4096))


def _capacity(n: float, minimum: int) -> int:
    """The next power of two at least ``n`` and ``minimum`` (taichidem.engine.fields.capacity)."""
    return max(int(minimum), 1 << max(0, math.ceil(math.log2(max(n, 1.0)))))


def available_memory() -> int | None:
    """Memory this machine can give a new sample now [bytes]: MemAvailable of /proc/meminfo
    (Linux), else the free physical pages (os.sysconf); None where neither is known."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def check_memory(spec: SampleSpec) -> int:
    """The estimate of ``estimate_memory``, or ValueError if it exceeds ``available_memory()``
    (naming both and what to change)."""
    need = estimate_memory(spec)
    free = available_memory()
    if free is not None and need > free:
        raise ValueError(
            f"SampleSpec(edges={spec.edges}, width={spec.width:g}, height={spec.height:g}, "
            f"element_size={spec.element_size:g}): the sample needs about {need / 2 ** 30:.3g} GiB "
            f"(estimate_memory: discs x {FIELD_BYTES_PER_DISC} + {HOST_BYTES_PER_DISC} bytes), more "
            f"than the {free / 2 ** 30:.3g} GiB of memory available; use a smaller box or a larger "
            "element_size")
    return need


def draw_shapes(spec: SampleSpec, rng: np.random.Generator):
    """Particle outlines until their true areas fill (1 - porosity) of the box: the count is the
    one whose total area is closest to the target. Returns (polygons (k, 2) [m] about the
    circle centre, None for a disc; circumscribed radii [m]; true areas [m^2]). Nothing is
    meshed: the count and the porosity follow from the exact areas alone."""
    target = (1.0 - spec.porosity) * spec.width * spec.height
    polygons, radii, areas, total = [], [], [], 0.0
    while True:
        d = spec.sizes.draw(rng, spec.diameter_min, spec.diameter_max)
        if spec.edges:
            polygon = random_polygon(int(spec.edges), 0.5 * d, rng)
            area = polygon_area(polygon)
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
    ``spec.element_size``; a thin random polygon whose own diameter is smaller than that - one
    in 10^4 random triangles is narrower than a quarter of its circle - is meshed at its own
    diameter instead, as one or two elements). Returns (clumps, circumscribed radii)."""
    polygons, radii, _ = draw_shapes(spec, rng)
    clumps = [disc_clump(r) if p is None else
              clump_from_polygon(p, min(spec.element_size, _diameter(p)), circle_radius=r)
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


def free_positions(reach, region, occupied_xy, occupied_r, rng: np.random.Generator, *,
                   attempts: int = 200) -> np.ndarray:
    """Positions for bodies of bounding radii ``reach`` (k,) [m] at random in ``region``
    (x0, x1, y0, y1) [m], clear of the discs at ``occupied_xy`` (n, 2) with radii
    ``occupied_r`` (n,) and of each other (no overlap at all): the placement for inserting
    particles into a running scene (``Simulation.insert``). Returns (k, 2), NaN rows for bodies
    that found no free place in ``attempts`` tries (a full region)."""
    reach = np.atleast_1d(np.asarray(reach, np.float64))
    x0, x1, y0, y1 = (float(v) for v in region)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"region={tuple(region)!r} must be (x0, x1, y0, y1) with x1 > x0, y1 > y0 [m]")
    occupied_xy = np.asarray(occupied_xy, np.float64).reshape(-1, 2)
    occupied_r = np.asarray(occupied_r, np.float64).reshape(-1)
    tree = cKDTree(occupied_xy) if occupied_xy.size else None
    r_occ = float(occupied_r.max()) if occupied_r.size else 0.0
    out = np.full((reach.size, 2), np.nan)
    for k, rk in enumerate(reach):
        lo, hi = np.array([x0 + rk, y0 + rk]), np.array([x1 - rk, y1 - rk])
        if np.any(hi < lo):
            continue
        for _ in range(attempts):
            p = rng.uniform(lo, hi)
            if tree is not None:
                near = tree.query_ball_point(p, rk + r_occ)
                if near and np.any(exact.length(occupied_xy[near] - p) < rk + occupied_r[near]):
                    continue
            placed = ~np.isnan(out[:k, 0])
            if np.any(exact.length(out[:k][placed] - p) < rk + reach[:k][placed]):
                continue
            out[k] = p
            break
    return out
