"""Samples: the paper's polygon-clump (or disc) assemblies in a box at a target porosity.

Owns: ``SampleSpec`` (box, edge count, diameter range, porosity, element size, seed), the particle
draw (count from the target porosity with the true particle areas), the placement and the growth
to the target porosity, the settling, and the ``Sample`` summary (the paper's Table 2 columns).

Method (documented, deterministic for a seed):
1. Draw particles one by one (circumscribed diameter d ~ U(d_min, d_max) by number, then the
   polygon, Eq. 1-3) until their true areas fill (1 - porosity) of the box: that fixes the count.
2. Place their circumscribed circles, largest first, at random without overlap at a reduced scale
   s0 (random sequential addition on a grid), each polygon at a random orientation.
3. Radius expansion (as PFC): scale every clump (disc offsets and radii) from s0 to 1 in stages,
   cycling the DEM between stages with friction off (``growth_friction``, default 0) and local
   damping, walls fixed. Mass and inertia stay at their full-size values, so only geometry
   changes. Frictionless growth gives the densest random packing at the target porosity; a
   frictional one stays looser once stressed (a looser sample contracts more when sheared).
4. Settle at full size, with the growth friction, until the mean unbalanced force is a small fraction of
   the mean contact force (``settle_ratio``) or ``settle_steps_max`` is reached.
Porosity is 1 - (sum of polygon areas) / (box area), with the polygon (not disc) areas, as the paper.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from . import paper
from .scene import Material, WorldBuilder, WorldDescription, box_walls, check_range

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


@dataclass
class Sample:
    """A generated sample: its description (positions at full size, real materials) and its
    Table-2 summary."""
    spec: SampleSpec
    description: WorldDescription
    particle_count: int
    clump_count: int
    disc_count: int
    porosity: float
    alpha: float
    mean_discs_per_clump: float
    settle_ratio: float
    generation_steps: int
    generation_time: float
    circle_area: float = 0.0
    state: dict = field(default_factory=dict, repr=False)

    def table_row(self) -> dict:
        """The paper's Table 2 columns plus element size and mean discs per clump."""
        return dict(n=self.spec.edges, porosity=round(self.porosity, 4), particles=self.particle_count,
                    clumps=self.clump_count, discs=self.disc_count, alpha=round(self.alpha, 4),
                    element_size=self.spec.element_size,
                    discs_per_clump=round(self.mean_discs_per_clump, 2))


def draw_shapes(spec: SampleSpec, rng: np.random.Generator):
    """Particle outlines until their true areas fill (1 - porosity) of the box: the count is the
    one whose total area is closest to the target. Returns (polygons (k, 2) [m] about the
    circle centre, None for a disc; circumscribed radii [m]; true areas [m^2]). Nothing is
    meshed: the count and the porosity follow from the exact areas alone."""
    from . import shapes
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
    from . import shapes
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
    nx, ny = max(1, int(width / cell)), max(1, int(height / cell))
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


def unbalanced_ratio(stepper) -> float:
    """PFC's equilibrium ratio: mean |unbalanced body force| / mean contact normal force."""
    w = stepper.w
    now = w.state()
    fb = np.add.reduceat(now["disc_force"], w.desc.body_disc_start[:-1], axis=0)
    c = stepper.contacts(now)
    fn = c["normal_force"]
    wc = stepper.wall_contacts(now)["normal_force"]
    allf = np.concatenate([fn, wc])
    if allf.size == 0:
        return 0.0
    return float(np.mean(np.linalg.norm(fb, axis=1)) / np.mean(allf))


def make_sample(spec: SampleSpec, *, progress=None, stop=None) -> Sample:
    """Generate a sample (steps 1-4 of the module docstring). ``progress(phase, fraction, info)``
    is called now and then; ``stop()`` returning True aborts with KeyboardInterrupt."""
    from .engine import Stepper
    from .engine import World
    t0 = time.perf_counter()
    rng = np.random.default_rng(spec.seed)
    clumps, radii = draw_particles(spec, rng)
    angles = rng.uniform(0.0, 2 * math.pi, len(clumps))
    solid = sum(c.area for c in clumps)
    circle_fraction = float(np.sum(math.pi * radii ** 2)) / (spec.width * spec.height)
    scale0 = min(1.0, math.sqrt(0.42 / circle_fraction))
    centres = place_circles(radii, spec.width, spec.height, rng, scale=scale0)

    grow_mat = replace(spec.material, friction=spec.growth_friction)
    walls = box_walls(spec.width, spec.height, kn_lateral=spec.wall_kn_lateral,
                      kn_platen=spec.wall_kn_platen)
    b = WorldBuilder(materials=(grow_mat,), walls=walls)
    for c, p, a in zip(clumps, centres, angles):
        b.add_clump(c, position=p, angle=a)
    desc = b.finalize(local_damping=spec.local_damping, spatial_sort=True)
    full_radius = desc.disc_radius.copy()
    full_offset = desc.disc_offset.copy()
    world = World(desc)
    world.set_disc_radius(full_radius * scale0, full_offset * scale0)
    stepper = Stepper(world, safety=spec.safety)
    # the full-size contact network is denser than the loose one: fix dt from a full-size
    # estimate (dense packing, about 4 neighbours per body, each at several disc pairs)
    steps = 0
    for k in range(1, spec.growth_stages + 1):
        s = scale0 + (1.0 - scale0) * k / spec.growth_stages
        world.set_disc_radius(full_radius * s, full_offset * s)
        stepper.rebuild()
        stepper.dt = min(stepper.dt, spec.safety * stepper.critical_dt())
        stepper.run(spec.growth_steps)
        steps += spec.growth_steps
        if progress:
            progress("grow", k / spec.growth_stages, dict(scale=s, steps=steps))
        if stop and stop():
            raise KeyboardInterrupt
    ratio = unbalanced_ratio(stepper)
    settle = 0
    while ratio > spec.settle_ratio and settle < spec.settle_steps_max:
        stepper.dt = min(stepper.dt, spec.safety * stepper.critical_dt())
        stepper.run(500)
        settle += 500
        ratio = unbalanced_ratio(stepper)
        if progress:
            progress("settle", min(1.0, settle / spec.settle_steps_max), dict(ratio=ratio, steps=steps + settle))
        if stop and stop():
            raise KeyboardInterrupt
    state = world.state()
    final = desc.with_options(
        materials=(spec.material,),
        body_position=state["body_position"], body_angle=state["body_angle"],
        body_velocity=np.zeros_like(state["body_velocity"]), body_spin=np.zeros_like(state["body_spin"]))
    stepper.destroy()
    world.destroy()
    disc_counts = np.diff(desc.body_disc_start)
    return Sample(spec=spec, description=final, particle_count=len(clumps),
                  clump_count=len(clumps) if spec.edges else 0, disc_count=int(desc.disc_count),
                  porosity=1.0 - solid / (spec.width * spec.height),
                  alpha=solid / float(np.sum(math.pi * radii ** 2)),
                  mean_discs_per_clump=float(disc_counts.mean()), settle_ratio=ratio,
                  generation_steps=steps + settle, generation_time=time.perf_counter() - t0,
                  circle_area=float(np.sum(math.pi * radii ** 2)))
