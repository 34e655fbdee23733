"""The runs the accuracy knobs are made of, shared by their sweeps.

Owns: the biaxial consolidate-and-shear (``biaxial``, the one place that drives ``BiaxialRun``),
the re-meshed packing (``remesh_sample``: the same polygons at the same poses at another element
size), the shape-error sweep and its polygons (``shape_error_sweep``, ``shape_polygons``; no
Taichi), the collision ensemble (``CollisionEnsemble``, ``collision_sweep``), the interleaved
timing of several worlds (``interleaved_timing``), the brute-force check of a simulation's contact
set (``missed_contacts``), and the sample and protocol of a study's settings (``sample_spec``,
``biaxial_spec``).

Cost. On a shared machine a single run's wall time can be off by a factor 2, so the cost of a
shear is its step count times the time per step of its world, measured by ``interleaved_timing``
(every h, every skin and the default world twice, platens closing, runs interleaved in rounds,
medians); the twice-timed default world gives the timing noise floor.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from taichidem.engine import Simulation
from taichidem.measure import fabric
from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
from taichidem.protocol.measure import dilatancy_angle
from taichidem.protocol.preparation import grow_and_settle
from taichidem.sample.builder import WorldBuilder
from taichidem.sample.clumps import clump_from_polygon, disc_clump
from taichidem.sample.mesher import mesh_polygon
from taichidem.sample.packing import SampleSpec
from taichidem.sample.polygons import random_polygon
from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls
from taichidem.studies.accuracy.config import (
    COLLISION_DIAMETER,
    COLLISION_GAP,
    COLLISION_SPEED,
    DEFAULTS,
    StudyConfig,
)
from taichidem.studies.accuracy.metrics import (
    brute_force_contacts,
    clump_shape_error,
    mesh_area_error,
)


def shape_polygons(per_edge_count: int, seed: int = 2024, edges=(4, 6, 8),
                   diameter=(0.010, 0.020)) -> list:
    """Fixed set of the paper's random polygons: per edge count, ``per_edge_count`` polygons with
    circumscribed diameter ~ U(diameter). Returns [(edges, r, vertices (n, 2))]."""
    rng = np.random.default_rng(seed)
    out = []
    for n in edges:
        for _ in range(per_edge_count):
            r = 0.5 * rng.uniform(*diameter)
            out.append((n, r, random_polygon(n, r, rng)))
    return out


def shape_error_sweep(element_sizes, polygons) -> list[dict]:
    """Per h: mean and max over ``polygons`` of the outline errors, mean discs per clump, mesh
    tiling error (max), and the meshing + measuring time."""
    rows = []
    for h in element_sizes:
        t0 = time.perf_counter()
        errs, counts, tiling, skipped = [], [], [], 0
        for _n, r, P in polygons:
            try:
                clump = clump_from_polygon(P, h, circle_radius=r)
            except ValueError:          # h larger than this polygon's diameter
                skipped += 1
                continue
            errs.append(clump_shape_error(clump))
            counts.append(clump.disc_count)
            tiling.append(mesh_area_error(mesh_polygon(P, h).element_vertices, P)["area_error"])
        rows.append(dict(
            element_size=h, polygons=len(errs), skipped=skipped,
            discs_per_clump=float(np.mean(counts)),
            area_error=float(np.mean([e["area_error"] for e in errs])),
            area_error_max=float(np.max([e["area_error"] for e in errs])),
            hole_fraction=float(np.mean([e["hole_fraction"] for e in errs])),
            hausdorff_r=float(np.mean([e["hausdorff_r"] for e in errs])),
            hausdorff_r_max=float(np.max([e["hausdorff_r"] for e in errs])),
            mesh_area_error=float(np.max(tiling)), shape_time_s=time.perf_counter() - t0))
    return rows


def missed_contacts(sim) -> tuple[int, int]:
    """(missed, touching): disc pairs that touch by the brute force but are absent from the
    simulation's contact set (its neighbour list rows), and the number of touching pairs."""
    w = sim.world
    c = sim.contacts()
    n = w.disc_count
    listed = np.sort(np.minimum(c.disc_i, c.disc_j).astype(np.int64) * n
                     + np.maximum(c.disc_i, c.disc_j))
    brute = brute_force_contacts(w.state()["disc_position"], w.radius_np.copy(),
                                 w.desc.disc_body)
    return int(np.setdiff1d(brute, listed, assume_unique=True).size), int(brute.size)


def consolidated_sample(run):
    """The sample of a consolidated BiaxialRun, as a Sample whose description holds the
    consolidated poses, velocities and wall positions (walls at rest). Shear springs are not part
    of a description: a run from it re-consolidates briefly (one check interval) to rebuild them."""
    st = run.simulation.world.state()
    walls = tuple(replace(wl, position=float(p), velocity=0.0)
                  for wl, p in zip(run.sample.description.walls, st["wall_position"]))
    f64 = {k: np.asarray(st[k], dtype=np.float64)
           for k in ("body_position", "body_angle", "body_velocity", "body_spin")}
    desc = run.sample.description.with_options(walls=walls, **f64)
    return replace(run.sample, description=desc)


def biaxial(sample, spec, *, skin_factor=None, check_every=0, after=None) -> dict:
    """Consolidate and shear ``sample`` with BiaxialSpec ``spec`` (optionally with the Verlet
    skin = skin_factor x the largest disc radius, and a brute-force contact check every
    ``check_every`` history rows and at the end). Returns the results and the timings (check time
    excluded), the peak dilatancy angle [deg] (``dilatancy_angle`` of the eps_v curve), the
    coordination number at the peak of q and the fabric anisotropy of the contact normals at the
    end (``taichidem.measure.fabric``), plus ``consolidated``: the consolidated Sample, and
    ``after``: what ``after(run)`` returned, called at the end of the shear (before the run is
    freed)."""

    holder: dict = {}
    checks = dict(missed=0, touching=0, checks=0, time=0.0)

    def check():
        t0 = time.perf_counter()
        m, k = missed_contacts(holder["run"].simulation)
        checks["missed"] += m
        checks["touching"] += k
        checks["checks"] += 1
        checks["time"] += time.perf_counter() - t0

    def on_event(event):
        if event.kind == "row" and run.phase != "consolidate" and check_every \
                and len(run.rows) % check_every == 0:
            check()

    r_max = float(sample.description.disc_radius.max())
    run = BiaxialRun(sample, spec, simulation_options=None if skin_factor is None
                     else dict(skin=skin_factor * r_max))
    holder["run"] = run
    try:
        t0 = time.perf_counter()
        cons = run.consolidate(on_event=on_event)
        t1 = time.perf_counter()
        cons_sample = consolidated_sample(run)
        st = run.simulation
        steps0, time0, rebuilds0 = st.step_count, st.time, st.rebuild_count
        checks_before = checks["time"]
        t2 = time.perf_counter()
        run.shear(on_event=on_event)
        shear_time = time.perf_counter() - t2 - (checks["time"] - checks_before)
        if check_every:
            check()
        rows = run.rows
        summ = run.summary("accuracy")
        steps = st.step_count - steps0
        q = np.array([r["q"] for r in rows])
        eps_a, eps_v = np.array([r["eps_a"] for r in rows]), np.array([r["eps_v"] for r in rows])
        peak_row = rows[int(np.nanargmax(q))] if np.any(np.isfinite(q)) else None
        out = dict(
            peak_q=summ["peak_q_Pa"], peak_phi=summ["peak_phi_deg"], eps_a_at_peak=summ["eps_a_at_peak"],
            inertial_number=summ["inertial_number"], max_contraction=summ["max_contraction"],
            eps_a=eps_a, eps_v=eps_v, q=q, dilatancy_deg=dilatancy_angle(eps_a, eps_v),
            coordination_at_peak=math.nan if peak_row is None else float(peak_row["coordination"]),
            anisotropy_end=float(fabric(st).anisotropy),
            consolidation_time_s=t1 - t0, consolidation_steps=cons.steps,
            consolidation_converged=bool(cons.converged),
            shear_time_s=shear_time, shear_steps=int(steps), sim_time_s=float(st.time - time0),
            time_per_step_s=shear_time / max(steps, 1),
            disc_steps_per_s=run.simulation.world.disc_count * steps / max(shear_time, 1e-12),
            steps_per_s=steps / max(shear_time, 1e-12),
            rebuilds=int(st.rebuild_count - rebuilds0),
            rows_per_disc=st.neighbor_total / run.simulation.world.disc_count,
            dt_s=float(st.dt), skin_m=float(st.skin), r_max=r_max, discs=int(run.simulation.world.disc_count),
            particles=int(run.sample.particle_count),
            discs_per_clump=float(run.sample.mean_discs_per_clump),
            porosity=float(run.porosity_consolidated),
            missed_contacts=checks["missed"], contacts_checked=checks["touching"],
            contact_checks=checks["checks"], consolidated=cons_sample)
        out["after"] = after(run) if after is not None else None
    finally:
        run.destroy()
    return out


def collision_builder(pairs: int, material):
    """The builder of a collision world: frictionless ``material``, walls far away (kn 1e8, so a
    lonely body's critical-step estimate is the disc-disc one), and the centres of ``pairs``
    collision sites on a grid 0.1 m apart (far apart from each other)."""
    spacing = 0.1
    cols = int(math.ceil(math.sqrt(pairs)))
    size = spacing * (cols + 1)
    builder = WorldBuilder(materials=(material,), walls=box_walls(size, size, kn_lateral=1e8, kn_platen=1e8))
    return builder, [(spacing * (1 + k % cols), spacing * (1 + k // cols)) for k in range(pairs)]


def add_pair(builder, centre, a, b, sep: float, dy: float = 0.0, angles=(0.0, 0.0)) -> None:
    """Clumps a and b about ``centre``, B at (+sep, dy) from A, closing at 2 x COLLISION_SPEED
    along x."""
    cx, cy = centre
    builder.add_clump(a, position=(cx - 0.5 * sep, cy - 0.5 * dy), angle=angles[0],
                      velocity=(COLLISION_SPEED, 0.0))
    builder.add_clump(b, position=(cx + 0.5 * sep, cy + 0.5 * dy), angle=angles[1],
                      velocity=(-COLLISION_SPEED, 0.0))


def collision_description(pairs: int, seed: int = 5, h: float = 0.003):
    """``pairs`` frictionless, undamped collisions of two random hexagon clumps (15 mm
    circumscribed diameter, mesh h), all in one world, far apart from each other: per pair,
    random orientations and a random sideways offset (up to 0.4 x the clump's extent), the
    nearest discs COLLISION_GAP apart along x, closing at 2 x COLLISION_SPEED. Body order
    A_0, B_0, A_1, B_1, ... (``collision_builder``)."""
    rng = np.random.default_rng(seed)
    a = clump_from_polygon(random_polygon(6, 0.5 * COLLISION_DIAMETER, rng), h)
    b = clump_from_polygon(random_polygon(6, 0.5 * COLLISION_DIAMETER, rng), h)
    builder, centres = collision_builder(pairs, Material(density=2650.0, kn=1e8, ks=1e8, friction=0.0))

    def placed(clump, angle):
        c, s = math.cos(angle), math.sin(angle)
        o = clump.disc_offset
        return np.column_stack([c * o[:, 0] - s * o[:, 1], s * o[:, 0] + c * o[:, 1]])

    for k in range(pairs):
        ang_a, ang_b = rng.uniform(0, 2 * math.pi, 2)
        dy = rng.uniform(-0.4, 0.4) * a.extent
        pa, pb = placed(a, ang_a), placed(b, ang_b)
        # separation along x at which the first disc pair touches, B at (+X, dy) from A
        rsum = a.disc_radius[:, None] + b.disc_radius[None, :]
        ddy = dy + pb[None, :, 1] - pa[:, None, 1]
        reach = np.where(np.abs(ddy) < rsum, pa[:, None, 0] - pb[None, :, 0]
                         + np.sqrt(np.clip(rsum ** 2 - ddy ** 2, 0, None)), -np.inf)
        sep = float(reach.max()) + COLLISION_GAP
        add_pair(builder, centres[k], a, b, sep, dy, (ang_a, ang_b))
    return builder.finalize()


class CollisionEnsemble:
    """The collision world and its simulation, reset between runs (one compile for every dt).
    With damped contacts a run goes on for ``tail`` steps after every pair has parted: such a
    contact still acts in the step after (``contact.damped_normal``)."""

    def __init__(self, desc):
        self.desc = desc
        self.sim = Simulation(desc, safety=0.5, max_overlap=None)
        self.world = self.sim.world
        self.pairs = desc.body_count // 2
        self.nd = int(desc.body_disc_start[1])                     # discs of clump A
        self.rad = desc.disc_radius.reshape(self.pairs, -1)
        self.mass = desc.body_mass.reshape(self.pairs, 2)
        self.inertia = desc.body_inertia.reshape(self.pairs, 2)
        self.dt_lonely = self.sim.dt_critical
        self.dt_critical = self.dt_lonely
        self.dt_default = self.sim.dt                          # the engine's default step
        self.tail = 2 if self.world.effects.viscous else 0

    def reset(self, shift=None):
        """The description's state; ``shift`` [m] (one per pair): each pair's separation along
        x widened by that much, A and B each moved by half."""
        d = self.desc
        pos = d.body_position
        if shift is not None:
            pos = pos.copy()
            pos[0::2, 0] -= 0.5 * np.asarray(shift, np.float64)
            pos[1::2, 0] += 0.5 * np.asarray(shift, np.float64)
        self.world.set_state(dict(body_position=pos, body_angle=d.body_angle,
                                  body_velocity=d.body_velocity, body_spin=d.body_spin,
                                  wall_position=np.array([wl.position for wl in d.walls]),
                                  wall_velocity=np.zeros(4)))
        self.sim.rebuild()

    def _kinetic(self) -> np.ndarray:
        v = self.world.state()["body_velocity"].astype(np.float64).reshape(self.pairs, 2, 2)
        om = self.world.state()["body_spin"].astype(np.float64).reshape(self.pairs, 2)
        return 0.5 * np.sum(self.mass * np.sum(v * v, axis=-1) + self.inertia * om * om, axis=1)

    def _overlap(self) -> np.ndarray:
        p = self.world.state()["disc_position"].astype(np.float64).reshape(self.pairs, -1, 2)
        pa, pb = p[:, :self.nd], p[:, self.nd:]
        ra, rb = self.rad[:, :self.nd], self.rad[:, self.nd:]
        d = np.linalg.norm(pa[:, :, None, :] - pb[:, None, :, :], axis=-1)
        return np.max(ra[:, :, None] + rb[:, None, :] - d, axis=(1, 2))

    def run(self, fraction: float, *, calibrate: bool = False, shift=None) -> dict:
        """Run every collision at dt = fraction x dt_critical until all pairs have separated
        (at most 200 critical steps), from ``reset(shift)``. With ``calibrate``, dt_critical
        becomes the smallest engine estimate (Simulation.critical_dt) met during this run's
        contacts."""
        self.reset(shift)
        s = self.sim
        s.dt = fraction * self.dt_critical
        e0 = self._kinetic()
        worst = np.full(self.pairs, -np.inf)
        steps, t_end = 0, 200 * self.dt_critical
        crit = [self.dt_lonely]
        t0 = time.perf_counter()
        touched = False
        apart = 0
        while steps * s.dt < t_end:
            s.run(1)
            steps += 1
            ov = self._overlap()
            worst = np.maximum(worst, ov)
            if not np.all(np.isfinite(ov)):
                break
            if np.any(ov > 0):
                touched = True
                apart = 0
                if calibrate and steps % 3 == 0:
                    crit.append(s.critical_dt())
            elif touched and np.all(worst > 0):
                apart += 1
                if apart > self.tail:
                    break                        # every pair met and none touches now
        wall = time.perf_counter() - t0
        e1 = self._kinetic()
        if calibrate:
            self.dt_critical = float(min(crit))
        with np.errstate(invalid="ignore", over="ignore"):
            err = (e1 - e0) / e0
        finite = bool(np.all(np.isfinite(err)) and np.all(np.isfinite(worst)))
        hit = worst > 0
        return dict(fraction=fraction, dt_s=float(s.dt), steps=steps, wall_s=wall,
                    pairs_hit=int(hit.sum()), finite=finite,
                    energy_error=float(np.mean(np.abs(err[hit]))) if finite and hit.any() else math.inf,
                    energy_error_max=float(np.max(np.abs(err[hit]))) if finite and hit.any() else math.inf,
                    energy_error_signed=float(np.sum(e1 - e0) / np.sum(e0)) if finite else math.inf,
                    max_overlap=worst.astype(np.float64), mean_radius=float(self.rad.mean()),
                    velocity=self.world.state()["body_velocity"].astype(np.float64),
                    spin=self.world.state()["body_spin"].astype(np.float64))

    def destroy(self):
        self.sim.destroy()


def collision_sweep(pairs: int, fractions) -> tuple[list[dict], float]:
    """Knob 2a: the ensemble at each dt fraction (a calibration run at 0.01 first fixes the
    critical step). Returns (runs, dt_critical [s])."""
    ens = CollisionEnsemble(collision_description(pairs))
    try:
        ens.run(0.01, calibrate=True)
        runs = [ens.run(f) for f in sorted(fractions)]
    finally:
        ens.destroy()
    return runs, ens.dt_critical


def interleaved_timing(cases: dict, *, steps: int, rounds: int, strain_rate: float,
                       safety: float = 0.5) -> dict:
    """Time per step of several worlds measured the same way, interleaved in time.

    cases: {key: (sample, skin_factor or None)}. Each case: its own Simulation (friction, local
    damping 0.7, dt = safety x critical, skin = skin_factor x the largest disc
    radius, default 0.2), platens closing at ``strain_rate`` (lateral walls fixed) so that discs
    move and lists get rebuilt; ``steps`` steps from the same state per run, ``rounds`` rounds
    (case 1, 2, ..., 1, 2, ...), so load changes of a shared machine fall on every case alike.
    After the first and the last run the contact set is checked against brute force. Returns {key: dict(
    time_per_step_s (median over rounds), steps_per_s, disc_steps_per_s, rebuilds_per_1000,
    rows_per_disc, missed_contacts, contacts_checked, contact_checks, timed_runs, discs)}."""
    built = {}
    try:
        for key, (sample, skin_factor) in cases.items():
            desc = sample.description.with_options(local_damping=0.7)
            r_max = float(desc.disc_radius.max())
            sim = Simulation(desc, safety=safety, max_overlap=None,
                             skin=None if skin_factor is None else skin_factor * r_max)
            world = sim.world
            sim.run(20)      # compile before timing (the state is reset before each run)
            v = 0.5 * strain_rate * (desc.walls[3].position - desc.walls[2].position)
            start = dict(body_position=desc.body_position, body_angle=desc.body_angle,
                         body_velocity=desc.body_velocity, body_spin=desc.body_spin,
                         wall_position=np.array([wl.position for wl in desc.walls]),
                         wall_velocity=np.array([0.0, 0.0, v, -v]))
            built[key] = dict(world=world, sim=sim, start=start, dt=sim.dt, times=[],
                              rebuilds=0, steps=0, missed=0, touching=0, checks=0)
        for rnd in range(rounds):
            for c in built.values():
                world, st = c["world"], c["sim"]
                st.reset()
                world.set_state(c["start"])
                st.dt = c["dt"]
                st.rebuild()
                r0 = st.rebuild_count
                t0 = time.perf_counter()
                st.run(steps)
                c["times"].append(time.perf_counter() - t0)
                c["rebuilds"] += st.rebuild_count - r0
                c["steps"] += steps
                c["rows_per_disc"] = st.neighbor_total / world.disc_count
                if 0 < rnd < rounds - 1:
                    continue
                m, k = missed_contacts(st)
                c["missed"] += m
                c["touching"] += k
                c["checks"] += 1
        out = {}
        for key, c in built.items():
            t = float(np.median(c["times"])) / steps
            n = c["world"].disc_count
            out[key] = dict(time_per_step_s=t, steps_per_s=1.0 / t, disc_steps_per_s=n / t, discs=n,
                            rebuilds_per_1000=1000 * c["rebuilds"] / c["steps"],
                            rows_per_disc=c["rows_per_disc"], missed_contacts=c["missed"],
                            contacts_checked=c["touching"], contact_checks=c["checks"],
                            timed_runs=len(c["times"]), skin_m=float(c["sim"].skin))
        return out
    finally:
        for c in built.values():
            c["sim"].destroy()


def remesh_sample(sample, h: float, *, scale0: float = 0.9, stages: int = 10,
                  stage_steps: int = 150, settle_ratio: float = 1e-2, settle_steps_max: int = 10000):
    """The packing of a generated ``sample`` with every polygon meshed again at element size h.

    Same polygons at the same poses (mass, centroid and inertia are the polygon's, so they do not
    change); only the discs do. Because a coarser or finer union of discs reaches out by a
    different amount, the clumps are shrunk about their centroids to ``scale0`` and grown back
    to full size in ``stages`` stages of ``stage_steps`` steps, friction off, local damping 0.7,
    then settled to ``settle_ratio`` (``taichidem.protocol.preparation.grow_and_settle``, as
    ``make_sample`` does). Isolates the effect of h from
    the packing lottery of a new sample. Returns a new Sample (real materials, at rest)."""
    t0 = time.perf_counter()
    d = sample.description
    material = d.materials[0]
    builder = WorldBuilder(materials=(replace(material, friction=0.0),), walls=d.walls)
    for k in range(d.body_count):
        outline = d.body_outline[k] if d.body_outline else None
        if outline is None:
            clump = disc_clump(float(d.disc_radius[d.body_disc_start[k]]))
        else:
            clump = clump_from_polygon(outline, h)
        builder.add_clump(clump, position=d.body_position[k], angle=float(d.body_angle[k]))
    grow = builder.finalize(local_damping=0.7)
    st, steps, settle, ratio = grow_and_settle(grow, scale0=scale0, stages=stages, stage_steps=stage_steps,
                                               settle_ratio=settle_ratio, settle_steps_max=settle_steps_max,
                                               safety=0.5)
    final = grow.with_options(
        materials=(material,), body_position=np.asarray(st["body_position"], np.float64),
        body_angle=np.asarray(st["body_angle"], np.float64),
        body_velocity=np.zeros_like(grow.body_velocity), body_spin=np.zeros_like(grow.body_spin),
        local_damping=0.0)
    counts = np.diff(grow.body_disc_start)
    return replace(sample, spec=replace(sample.spec, element_size=h), description=final,
                   disc_count=int(grow.disc_count),
                   mean_discs_per_clump=float(counts.mean()), settle_ratio=ratio,
                   generation_steps=sample.generation_steps + steps + settle,
                   generation_time=sample.generation_time + time.perf_counter() - t0)


def sample_spec(cfg: StudyConfig, h: float, seed: int):
    return SampleSpec(edges=cfg.edges, width=cfg.width, height=cfg.height, element_size=h,
                      seed=seed, growth_stages=cfg.growth_stages, growth_steps=cfg.growth_steps,
                      settle_steps_max=cfg.settle_steps_max)


def biaxial_spec(cfg: StudyConfig, *, rate=None, safety=None):
    return BiaxialSpec(strain_rate=DEFAULTS["strain_rate"] if rate is None else rate,
                       safety=DEFAULTS["time_step"] if safety is None else safety,
                       max_strain=cfg.max_strain, record_strain=cfg.record_strain)
