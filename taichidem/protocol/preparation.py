"""Sample preparation: the paper's polygon-clump (or disc) assemblies in a box at a target porosity.

Owns: ``SampleSpec`` (box, edge count, diameter range, porosity, element size, seed), the particle
draw (count from the target porosity with the true particle areas), the placement and the growth
to the target porosity, the settling, and the ``Sample`` summary (the paper's Table 2 columns).

Method (documented, deterministic for a seed):
1. Draw particles one by one (circumscribed diameter d ~ U(d_min, d_max) by number, then the
   polygon, Eq. 1-3) until their true areas fill (1 - porosity) of the box: that fixes the count.
2. Place their circumscribed circles, largest first, at random without overlap at a reduced scale
   s0 (random sequential addition on a grid), each polygon at a random orientation.
3. Radius expansion (as PFC): scale every clump (disc offsets and radii) from s0 to 1 in stages,
   cycling the DEM between stages with friction off (``growth_friction``, default 0; no rolling
   resistance) and local
   damping, walls fixed. Mass and inertia stay at their full-size values, so only geometry
   changes. Frictionless growth gives the densest random packing at the target porosity; a
   frictional one stays looser once stressed (a looser sample contracts more when sheared).
4. Settle at full size, with the growth friction, until the mean unbalanced force is a small fraction of
   the mean contact force (``settle_ratio``) or ``settle_steps_max`` is reached.
Porosity is 1 - (sum of polygon areas) / (box area), with the polygon (not disc) areas, as the paper.

The growth and settling run under the sample's run guard (``check_growth``, after every stage and
every settling chunk; it only reads the state, so a guarded sample is bit for bit an unguarded
one): a non-finite body state, a disc escaped through a wall or a runaway kinetic energy raises
``SimulationError`` naming the step, the body and the quantity, instead of a bad sample. (The
guard of the later layers, ``taichidem.record.guard``, sits above this one and is not imported.)
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from taichidem.engine.diagnostics import unbalanced_ratio
from taichidem.engine.errors import SimulationError
from taichidem.engine.simulation import Simulation
from taichidem.sample import WorldBuilder, box_walls
from taichidem.sample.packing import SampleSpec, check_memory, draw_particles, place_circles
from taichidem.scene import WorldDescription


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


def growth_energy_limit(desc: WorldDescription) -> float:
    """Kinetic energy [J/m] that no growth reaches: the spring energy of every disc overlapping
    by the largest disc radius in the stiffest spring of the scene (disc kn or ks, wall kn),
    1/2 k r_max^2 per disc. The walls are fixed, so the growth's overlaps are the only energy
    source; a made sample's overlaps of a few % of a radius store well under 1 % of it, and
    the kinetic energy of the growths measured peaked at 2e-4 of it (7, 597 and 2473 discs)."""
    k = max([max(m.kn, m.ks) for m in desc.materials] + [w.kn for w in desc.walls])
    return 0.5 * k * float(desc.disc_radius.max()) ** 2 * int(desc.disc_count)


def check_growth(sim, *, energy_limit: float, where: str) -> None:
    """The sample's run guard: SimulationError, naming ``where`` (the phase), the step, the
    body and the quantity, if a body's position, velocity or spin is not finite,
    the kinetic energy exceeds ``energy_limit`` [J/m] (``growth_energy_limit``), or a disc
    centre is beyond a wall by more than the largest disc diameter (the checks and their order
    of ``taichidem.record.guard``). Reads the state only."""
    desc = sim.world.desc
    now = sim.world.state()
    x, v, om = now["body_position"], now["body_velocity"], now["body_spin"]
    head = f"sample generation, {where}, step {sim.step_count}"
    bad = ~(np.isfinite(x).all(axis=1) & np.isfinite(v).all(axis=1) & np.isfinite(om))
    if bad.any():
        b = int(np.argmax(bad))
        what = "position" if not np.isfinite(x[b]).all() else "velocity" if not np.isfinite(v[b]).all() else "spin"
        raise SimulationError(f"{head}: body {b} has a non-finite {what} (x={x[b].tolist()}, "
                              f"v={v[b].tolist()}, omega={float(om[b])}); the time step or the "
                              "stiffness is beyond what the step can integrate",
                              step=sim.step_count, body=b, quantity=what)
    ke_b = 0.5 * desc.body_mass * np.einsum("ij,ij->i", v, v) + 0.5 * desc.body_inertia * om ** 2
    if float(ke_b.sum()) > energy_limit:
        b = int(np.argmax(ke_b))
        raise SimulationError(f"{head}: kinetic energy {float(ke_b.sum()):.4g} J/m exceeds the "
                              f"limit {energy_limit:.4g} J/m of any growth (fastest body {b}: "
                              f"|v| = {float(np.linalg.norm(v[b])):.4g} m/s)",
                              step=sim.step_count, body=b, quantity="kinetic energy")
    xl, xr, yb, yt = now["wall_position"]
    d = now["disc_position"]
    margin = 2.0 * float(desc.disc_radius.max())
    out = (d[:, 0] < xl - margin) | (d[:, 0] > xr + margin) | (d[:, 1] < yb - margin) | (d[:, 1] > yt + margin)
    if out.any():
        k = int(np.argmax(out))
        b = int(desc.disc_body[k])
        raise SimulationError(f"{head}: disc {k} of body {b} escaped the box at {d[k].tolist()} "
                              f"(walls x {xl:.4g}..{xr:.4g}, y {yb:.4g}..{yt:.4g})",
                              step=sim.step_count, body=b, quantity="escaped disc")


def grow_and_settle(desc: WorldDescription, *, scale0: float, stages: int, stage_steps: int,
                    settle_ratio: float, settle_steps_max: int, safety: float = 0.5,
                    progress=None, stop=None):
    """Radius expansion and settling (steps 3-4 of the module docstring) of ``desc``, walls
    fixed: every clump (disc offsets and radii) shrunk about its centroid to ``scale0`` and grown
    back to full size in ``stages`` stages of ``stage_steps`` steps, then stepped in chunks of 500
    until the unbalanced-force ratio is at most ``settle_ratio`` or ``settle_steps_max`` steps.
    dt = ``safety`` x the critical step, re-estimated at every stage and chunk (the full-size
    contact network is stiffer than the loose one). ``progress(phase, fraction, info)`` is
    called after each stage and chunk; ``stop()`` returning True aborts with KeyboardInterrupt.
    The state is checked after each stage and chunk (``check_growth``: SimulationError on a
    blow-up). Returns (the bodies' and discs' state at the end as ``World.state()`` gives it,
    growth steps, settling steps, final ratio)."""
    limit = growth_energy_limit(desc)
    # the run starts at scale0: its first time step is that of the shrunk packing
    start = desc if desc.start_scale == scale0 else desc.with_options(start_scale=scale0)
    sim = Simulation(start, safety=safety, max_overlap=None)
    world = sim.world
    try:
        full_radius, full_offset = desc.disc_radius.copy(), desc.disc_offset.copy()
        steps = 0
        for k in range(1, stages + 1):
            s = scale0 + (1.0 - scale0) * k / stages
            world.set_disc_radius(full_radius * s, full_offset * s)
            sim.rebuild()
            sim.dt = min(sim.dt, safety * sim.critical_dt())
            sim.run(stage_steps)
            steps += stage_steps
            check_growth(sim, energy_limit=limit, where=f"growth stage {k} of {stages}")
            if progress:
                progress("grow", k / stages, dict(scale=s, steps=steps))
            if stop and stop():
                raise KeyboardInterrupt
        ratio = unbalanced_ratio(sim)
        settle = 0
        while ratio > settle_ratio and settle < settle_steps_max:
            sim.dt = min(sim.dt, safety * sim.critical_dt())
            sim.run(500)
            settle += 500
            check_growth(sim, energy_limit=limit, where="settling")
            ratio = unbalanced_ratio(sim)
            if progress:
                progress("settle", min(1.0, settle / settle_steps_max), dict(ratio=ratio, steps=steps + settle))
            if stop and stop():
                raise KeyboardInterrupt
        return world.state(), steps, settle, ratio
    finally:
        sim.destroy()


def make_sample(spec: SampleSpec, *, progress=None, stop=None) -> Sample:
    """Generate a sample (steps 1-4 of the module docstring). ``progress(phase, fraction, info)``
    is called now and then; ``stop()`` returning True aborts with KeyboardInterrupt. A spec
    whose estimated memory (``taichidem.sample.packing.estimate_memory``) exceeds the memory
    available is refused with ValueError before anything is drawn. A growth or settling that
    blows up raises SimulationError (``check_growth``)."""
    check_memory(spec)
    t0 = time.perf_counter()
    rng = np.random.default_rng(spec.seed)
    clumps, radii = draw_particles(spec, rng)
    angles = rng.uniform(0.0, 2 * math.pi, len(clumps))
    solid = sum(c.area for c in clumps)
    circle_fraction = float(np.sum(math.pi * radii ** 2)) / (spec.width * spec.height)
    scale0 = min(1.0, math.sqrt(0.42 / circle_fraction))
    centres = place_circles(radii, spec.width, spec.height, rng, scale=scale0)

    grow_mat = replace(spec.material, friction=spec.growth_friction, rolling_friction=0.0)
    walls = box_walls(spec.width, spec.height, kn_lateral=spec.wall_kn_lateral,
                      kn_platen=spec.wall_kn_platen)
    b = WorldBuilder(materials=(grow_mat,), walls=walls)
    for c, p, a in zip(clumps, centres, angles):
        b.add_clump(c, position=p, angle=a)
    # the placement is checked at scale0, where it was made (at full size the clumps overlap)
    desc = b.finalize(local_damping=spec.local_damping, spatial_sort=True, start_scale=scale0)
    state, steps, settle, ratio = grow_and_settle(
        desc, scale0=scale0, stages=spec.growth_stages, stage_steps=spec.growth_steps,
        settle_ratio=spec.settle_ratio, settle_steps_max=spec.settle_steps_max, safety=spec.safety,
        progress=progress, stop=stop)
    final = desc.with_options(
        materials=(spec.material,), start_scale=1.0,
        body_position=state["body_position"], body_angle=state["body_angle"],
        body_velocity=np.zeros_like(state["body_velocity"]), body_spin=np.zeros_like(state["body_spin"]))
    disc_counts = np.diff(desc.body_disc_start)
    return Sample(spec=spec, description=final, particle_count=len(clumps),
                  clump_count=len(clumps) if spec.edges else 0, disc_count=int(desc.disc_count),
                  porosity=1.0 - solid / (spec.width * spec.height),
                  alpha=solid / float(np.sum(math.pi * radii ** 2)),
                  mean_discs_per_clump=float(disc_counts.mean()), settle_ratio=ratio,
                  generation_steps=steps + settle, generation_time=time.perf_counter() - t0,
                  circle_area=float(np.sum(math.pi * radii ** 2)))
