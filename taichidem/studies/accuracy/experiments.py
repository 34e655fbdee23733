"""The accuracy study's experiments: every run of the five knobs, and the study that chains them.

Owns: the knob sweeps (the rows of ``element_size_rows``, ``strain_rate_rows``,
``run_time_step``, ``skin_rows``, ``run_precision``) and ``run_study``; the runs they are made
of: the biaxial consolidate-and-shear (``biaxial``, the one place that drives ``BiaxialRun``),
the re-meshed packing (``remesh_sample``), the shape-error sweep, the collision ensemble, the
packing stability test, the interleaved timing of several worlds, the brute-force check of a
stepper's contact set; the study's sample making and shears as tasks (``StudyTask``,
``run_study_task``: run through ``taichidem.studies.ensemble`` on local worker processes or a
Dask cluster); the precision worker (one spawned process per precision: Taichi starts once per
process); the per-seed aggregation, the resolution of each knob's effect against the seed
scatter (``resolution``) and the cost of every row. The report of the full study:
docs/accuracy.md.

Over 500 lines because the five knobs' sweeps share the runs they are made of (the biaxial
shear, the interleaved timing, the collision ensemble); a split by knob needs those runs in a
module of their own first.

The knobs and what each error is measured against (the "reference"):

1. Element size h (mesh of the polygons into discs). Shape: the clump outline against the true
   polygon (``metrics.polygon_outline_error``: |P xor U|/|P| and Hausdorff distance /
   circumscribed radius r; analytic reference: the polygon itself) on a fixed set of random 4-, 6-, 8-gons;
   the mesh's own tiling error (``metrics.mesh_area_error``, zero to rounding). Mechanics: per
   seed one hexagon sample made at the default h, its packing re-meshed at every h
   (``remesh_sample``: same polygons at the same poses), consolidated and sheared; peak q and
   peak phi against the finest h of the same seed.
2. Time step as a fraction of the critical step (``Stepper.critical_dt``, the engine's own
   estimate). An ensemble of frictionless, undamped hexagon-clump collisions (off-centre, so the
   clumps spin up): kinetic energy after against before (analytic reference: exact conservation),
   largest overlap against the finest step; the dense study packing (end of the default shear,
   the app's friction and damping) run at fractions up to 3 (stable or not); the biaxial shear at
   safety 0.25..1 (peak q against the smallest safety). With damped contacts (2c,
   ``damped_collision_sweep``): head-on collisions of two equal discs of restitution e = 0.9,
   0.5, 0.1 at dt = t_c / N for N steps per contact and at the engine's default step, each over
   several start phases (the contact beginning at k / phases into a step): |e_measured / e - 1|
   largest and mean (analytic reference: e itself), against the engine's expected largest
   error (0.12 + 24 zeta^2) / N^2 (``diagnostics.restitution_error``); cost: N.
3. Axial strain rate. The same consolidated sample sheared at each rate: peak q and
   max |eps_v(eps_a) - eps_v_ref(eps_a)| against the slowest rate; the inertial number.
4. Precision f64 / f32. One worker process per precision on the same (f64-made) inputs: the
   collision ensemble, the biaxial shear of the same consolidated sample (peak q of f32 against
   f64), and the speed on a benchmark packing (disc-steps/s, timed runs alternating between the
   two processes, medians).
5. Neighbour-list skin. Speed from the interleaved timing (below) of one world per skin; the
   biaxial shear with each skin (peak q against the smallest skin: the level of summation-order
   noise, a floor for every comparison); after timed runs and along the shears, a brute-force
   check of the contact set (every disc pair of different bodies, all against all) against the
   list's contacts on the same state (a missed contact is one the brute force finds and the list
   lacks).

Cost. On a shared machine a single run's wall time can be off by a factor 2, so the cost of a
shear is its step count times the time per step of its world, measured by
``interleaved_timing`` (every h, every skin and the default world twice, platens closing, runs
interleaved in rounds, medians); the twice-timed default world gives the timing noise floor.

Seeds. Every shear of a sample (each h, rate, time-step safety and skin, and f32 against f64)
runs for every seed, each seed's runs against the same seed's reference (same packing). The
h and rate tables report mean +- standard deviation over seeds of the paired difference, and
the sample-to-sample scatter of peak q (standard deviation over seeds, pooled over the
settings); ``resolution`` says for every knob and setting whether the paired difference in peak
q is resolved against the seed scatter: its 95 % confidence interval over seeds (Student's t,
``taichidem.studies.ensemble.interval``) excludes zero. The time-step, skin and precision
tables show the first seed (the timing, the collision and stability tests are seed-free or
one-seed).

Where the runs run. Making the samples (one task per seed), the element-size runs (one per seed
and h) and the shears of the consolidated samples (one per seed and setting) are tasks of
``taichidem.studies.ensemble.run_tasks``: on local worker processes (one per core, each Taichi
single-threaded), a Dask cluster, or one after another in this process; results are bitwise the
same. The collision ensemble, the interleaved timing and the precision workers run here,
after the tasks, on an otherwise idle machine (they time things).
"""
from __future__ import annotations

import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls
from taichidem.studies import ensemble
from taichidem.studies.accuracy.config import (
    COLLISION_DIAMETER,
    COLLISION_GAP,
    COLLISION_SPEED,
    DAMPED_DIAMETER,
    DEFAULTS,
    KNOBS,
    UNSTABLE_ENERGY,
    UNSTABLE_KINETIC,
    Study,
    StudyConfig,
    is_default,
)
from taichidem.studies.accuracy.metrics import (
    brute_force_contacts,
    clump_shape_error,
    curve_difference,
    mesh_area_error,
)

# =============================================================================================
# shape errors (knob 1, no Taichi)
# =============================================================================================

def shape_polygons(per_edge_count: int, seed: int = 2024, edges=(4, 6, 8),
                   diameter=(0.010, 0.020)) -> list:
    """Fixed set of the paper's random polygons: per edge count, ``per_edge_count`` polygons with
    circumscribed diameter ~ U(diameter). Returns [(edges, r, vertices (n, 2))]."""
    from taichidem.sample.polygons import random_polygon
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
    from taichidem.sample.clumps import clump_from_polygon
    from taichidem.sample.mesher import mesh_polygon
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


# =============================================================================================
# engine helpers
# =============================================================================================

def missed_contacts(stepper) -> tuple[int, int]:
    """(missed, touching): disc pairs that touch by the brute force but are absent from the
    stepper's contact set (its neighbour list rows), and the number of touching pairs."""
    w = stepper.world
    c = stepper.contacts()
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
    st = run.world.state()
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
    excluded), plus ``consolidated``: the consolidated Sample, and ``after``: what
    ``after(run)`` returned, called at the end of the shear (before the run is freed)."""
    from taichidem.protocol.biaxial import BiaxialRun

    holder: dict = {}
    checks = dict(missed=0, touching=0, checks=0, time=0.0)

    def check():
        t0 = time.perf_counter()
        m, k = missed_contacts(holder["run"].stepper)
        checks["missed"] += m
        checks["touching"] += k
        checks["checks"] += 1
        checks["time"] += time.perf_counter() - t0

    def on_event(event):
        if event.kind == "row" and run.phase != "consolidate" and check_every \
                and len(run.rows) % check_every == 0:
            check()

    r_max = float(sample.description.disc_radius.max())
    run = BiaxialRun(sample, spec, stepper_options=None if skin_factor is None
                     else dict(skin=skin_factor * r_max))
    holder["run"] = run
    try:
        t0 = time.perf_counter()
        cons = run.consolidate(on_event=on_event)
        t1 = time.perf_counter()
        cons_sample = consolidated_sample(run)
        st = run.stepper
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
        out = dict(
            peak_q=summ["peak_q_Pa"], peak_phi=summ["peak_phi_deg"], eps_a_at_peak=summ["eps_a_at_peak"],
            inertial_number=summ["inertial_number"], max_contraction=summ["max_contraction"],
            eps_a=np.array([r["eps_a"] for r in rows]), eps_v=np.array([r["eps_v"] for r in rows]),
            q=np.array([r["q"] for r in rows]),
            consolidation_time_s=t1 - t0, consolidation_steps=cons.steps,
            consolidation_converged=bool(cons.converged),
            shear_time_s=shear_time, shear_steps=int(steps), sim_time_s=float(st.time - time0),
            time_per_step_s=shear_time / max(steps, 1),
            disc_steps_per_s=run.world.disc_count * steps / max(shear_time, 1e-12),
            steps_per_s=steps / max(shear_time, 1e-12),
            rebuilds=int(st.rebuild_count - rebuilds0),
            rows_per_disc=st.neighbor_total / run.world.disc_count,
            dt_s=float(st.dt), skin_m=float(st.skin), r_max=r_max, discs=int(run.world.disc_count),
            particles=int(run.sample.particle_count),
            discs_per_clump=float(run.sample.mean_discs_per_clump),
            porosity=float(run.porosity_consolidated),
            missed_contacts=checks["missed"], contacts_checked=checks["touching"],
            contact_checks=checks["checks"], consolidated=cons_sample)
        out["after"] = after(run) if after is not None else None
    finally:
        run.destroy()
    return out


# =============================================================================================
# collision ensemble (knobs 2 and 4)
# =============================================================================================

def _collision_builder(pairs: int, material):
    """The builder of a collision world: frictionless ``material``, walls far away (kn 1e8, so a
    lonely body's critical-step estimate is the disc-disc one), and the centres of ``pairs``
    collision sites on a grid 0.1 m apart (far apart from each other)."""
    from taichidem.sample.builder import WorldBuilder
    spacing = 0.1
    cols = int(math.ceil(math.sqrt(pairs)))
    size = spacing * (cols + 1)
    builder = WorldBuilder(materials=(material,), walls=box_walls(size, size, kn_lateral=1e8, kn_platen=1e8))
    return builder, [(spacing * (1 + k % cols), spacing * (1 + k // cols)) for k in range(pairs)]


def _add_pair(builder, centre, a, b, sep: float, dy: float = 0.0, angles=(0.0, 0.0)) -> None:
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
    A_0, B_0, A_1, B_1, ... (``_collision_builder``)."""
    from taichidem.sample.clumps import clump_from_polygon
    from taichidem.sample.polygons import random_polygon
    rng = np.random.default_rng(seed)
    a = clump_from_polygon(random_polygon(6, 0.5 * COLLISION_DIAMETER, rng), h)
    b = clump_from_polygon(random_polygon(6, 0.5 * COLLISION_DIAMETER, rng), h)
    builder, centres = _collision_builder(pairs, Material(density=2650.0, kn=1e8, ks=1e8, friction=0.0))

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
        _add_pair(builder, centres[k], a, b, sep, dy, (ang_a, ang_b))
    return builder.finalize()


def damped_collision_description(restitution: float, pairs: int):
    """``pairs`` head-on collisions of two equal discs (DAMPED_DIAMETER; kn 1e8, frictionless,
    material restitution e), in the layout of ``collision_description``: COLLISION_GAP apart,
    closing at 2 x COLLISION_SPEED; ``CollisionEnsemble.run``'s ``shift`` sets each pair's start
    phase."""
    from taichidem.sample.clumps import disc_clump
    mat = Material(density=2650.0, kn=1e8, ks=1e8, friction=0.0, restitution=restitution)
    builder, centres = _collision_builder(pairs, mat)
    disc = disc_clump(0.5 * DAMPED_DIAMETER)
    for c in centres:
        _add_pair(builder, c, disc, disc, DAMPED_DIAMETER + COLLISION_GAP)
    return builder.finalize()


class CollisionEnsemble:
    """The collision world and one stepper, reset between runs (one compile for every dt).
    With damped contacts a run goes on for ``tail`` steps after every pair has parted: such a
    contact still acts in the step after (``contact.damped_normal``)."""

    def __init__(self, desc):
        from taichidem.engine import Stepper, World
        self.desc = desc
        self.world = World(desc)
        self.stepper = Stepper(self.world, safety=0.5)
        self.pairs = desc.body_count // 2
        self.nd = int(desc.body_disc_start[1])                     # discs of clump A
        self.rad = desc.disc_radius.reshape(self.pairs, -1)
        self.mass = desc.body_mass.reshape(self.pairs, 2)
        self.inertia = desc.body_inertia.reshape(self.pairs, 2)
        self.dt_lonely = self.stepper.dt_critical
        self.dt_critical = self.dt_lonely
        self.dt_default = self.stepper.dt                          # the engine's default step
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
        self.stepper.rebuild()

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
        becomes the smallest engine estimate (Stepper.critical_dt) met during this run's
        contacts."""
        self.reset(shift)
        s = self.stepper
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
        self.stepper.destroy()
        self.world.destroy()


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


def damped_collision_sweep(restitution: float, steps_per_contact, phases: int) -> dict:
    """Knob 2c: the damped head-on collision (``damped_collision_description``: one pair per
    start phase) at dt = t_c / N for each N of ``steps_per_contact`` and at the engine's default
    step. t_c = pi sqrt(m_eff / kn) / sqrt(1 - zeta^2), the damped contact's duration, and zeta
    the engine's (``diagnostics.damped_contact_step``). Phase k of ``phases``: the pair's
    distance widened by k / phases x the closing speed x dt, so that the contact begins at that
    fraction of a step. Per pair e = (v_B - v_A) / (v_A0 - v_B0) along x after the collision.
    Returns dict(restitution, zeta, contact_time_s, dt_critical_s, default_steps (t_c / the
    default dt), runs: one per N ascending, the default's among them (``default``), each with
    steps_per_contact, dt_s, dt_fraction (of the lonely critical-step estimate), e_measured
    (per phase), e_error_max / e_error_mean (|e / restitution - 1| over phases), e_error_signed
    (the phase with the largest |error|, signed), e_bound (``diagnostics.restitution_error``),
    steps, wall_s)."""
    from taichidem.engine import diagnostics
    ens = CollisionEnsemble(damped_collision_description(restitution, phases))
    try:
        _, zeta, tc = diagnostics.damped_contact_step(ens.world)
        n_default = tc / ens.dt_default
        closing = 2.0 * COLLISION_SPEED
        runs = []
        for n in sorted({float(x) for x in steps_per_contact} | {n_default}):
            dt = tc / n
            r = ens.run(dt / ens.dt_critical, shift=np.arange(phases) / phases * closing * dt)
            v = r["velocity"][:, 0].reshape(phases, 2)
            e = (v[:, 1] - v[:, 0]) / closing
            err = e / restitution - 1.0
            worst = int(np.argmax(np.abs(err)))
            runs.append(dict(steps_per_contact=n, default=n == n_default, dt_s=dt,
                             dt_fraction=dt / ens.dt_critical, e_measured=e,
                             e_error_max=float(np.max(np.abs(err))), e_error_mean=float(np.mean(np.abs(err))),
                             e_error_signed=float(err[worst]), e_bound=diagnostics.restitution_error(zeta, n),
                             pairs_hit=r["pairs_hit"], steps=r["steps"], wall_s=r["wall_s"]))
        return dict(restitution=restitution, zeta=zeta, contact_time_s=tc, dt_critical_s=ens.dt_critical,
                    default_steps=n_default, phases=phases, runs=runs)
    finally:
        ens.destroy()


def error_order(steps, errors, floor: float = 1e-6) -> float:
    """Least-squares slope p of log(error) against -log(steps) (error ~ N^-p), over the errors
    above ``floor`` (below it rounding and the phase lottery dominate); nan with fewer than 3."""
    pts = [(math.log(n), math.log(e)) for n, e in zip(steps, errors) if np.isfinite(e) and e > floor]
    if len(pts) < 3:
        return math.nan
    x, y = np.array(pts).T
    return float(-np.polyfit(x, y, 1)[0])


def damped_collision_rows(study: Study, progress) -> None:
    """Knob 2c: ``damped_collision_sweep`` for every restitution of the config: rows of
    ("time_step", N steps per contact, test "damped"), the default step's row ``default``; per
    e the facts (zeta, t_c, default N, the fitted order of the largest error) in
    ``study.facts["damped"]``."""
    cfg = study.config
    facts = study.facts.setdefault("damped", {})
    for e in cfg.restitutions:
        progress(f"time_step: damped collision e = {e:g} ({len(cfg.contact_steps)} + 1 steps per contact, "
                 f"{cfg.contact_phases} phases)")
        sw = damped_collision_sweep(e, cfg.contact_steps, cfg.contact_phases)
        sweep = [r for r in sw["runs"] if not r["default"]]
        facts[e] = dict(zeta=sw["zeta"], contact_time_s=sw["contact_time_s"], dt_critical_s=sw["dt_critical_s"],
                        default_steps=sw["default_steps"], phases=sw["phases"],
                        order=error_order([r["steps_per_contact"] for r in sweep],
                                          [r["e_error_max"] for r in sweep]))
        for r in sw["runs"]:
            row = study.add("time_step", r["steps_per_contact"], seed="collision", test="damped",
                            restitution=e, zeta=sw["zeta"], contact_time_s=sw["contact_time_s"],
                            phases=sw["phases"], **{k: v for k, v in r.items() if k not in ("e_measured", "default")},
                            within_bound=bool(r["e_error_max"] <= r["e_bound"]),
                            error=r["e_error_max"], error_kind="|e_measured / e - 1|, largest over the start phases")
            row["default"] = r["default"]     # the engine's default step (is_default: of the biaxial app)


def run_damped_study(config: StudyConfig, *, threads=2, log=print) -> Study:
    """Only the damped collision (``damped_collision_rows``), here: a Study for the report and
    figures (``python -m taichidem.apps.accuracy --damped-only``). Taichi must be started."""
    study = Study(config=config, seeds=(), threads=threads, log=log)
    t_start = time.perf_counter()
    study.facts.update(started=time.strftime("%Y-%m-%d %H:%M:%S"), only="damped")

    def progress(msg):
        log(f"[accuracy {time.perf_counter() - t_start:7.1f} s] {msg}")
    try:
        damped_collision_rows(study, progress)
    except KeyboardInterrupt:
        study.facts["interrupted"] = True
    study.facts["wall_time_s"] = time.perf_counter() - t_start
    return study


# =============================================================================================
# packing stability (knob 2b) and skin timing (knob 5)
# =============================================================================================

def packing_stability(stepper, fractions, steps: int) -> tuple[list[dict], float]:
    """Run the packing of ``stepper`` (as it stands: dense, loaded, with the damping of its
    scene) ``steps`` steps from its current state at dt = fraction x its critical step (engine
    estimate on that state), for each fraction from the same state (shear springs reset).
    Unstable: non-finite, or kinetic energy (checked every 100 steps) above UNSTABLE_KINETIC x
    the initial elastic energy. Returns (runs, critical step [s])."""
    world = stepper.world
    start = {k: v for k, v in world.state().items() if k in world.STATE_FIELDS}
    start["wall_velocity"] = np.zeros(4)
    dtc = stepper.critical_dt()
    out = []
    for f in fractions:
        stepper.reset()  # no shear springs carried over from the last fraction
        world.set_state(start)
        stepper.rebuild()
        e0 = stepper.energy()
        ov0 = float(stepper.contacts().overlap.max())
        stepper.dt = f * dtc
        ok = True
        ratio = 0.0
        t0 = time.perf_counter()
        for _ in range(max(1, steps // 100)):
            stepper.run(100)
            with np.errstate(all="ignore"):
                kinetic = stepper.energy().kinetic
            if not np.isfinite(kinetic):
                ok = False
                break
            ratio = max(ratio, kinetic / max(e0.elastic, 1e-300))
        wall = time.perf_counter() - t0
        if not ok:
            ratio = math.inf
        with np.errstate(all="ignore"):
            ov1 = float(stepper.contacts().overlap.max()) if ok else math.inf
        out.append(dict(fraction=f, dt_s=f * dtc, stable=bool(ok and ratio < UNSTABLE_KINETIC),
                        kinetic_ratio=ratio, overlap_growth=ov1 / ov0, wall_s=wall))
    return out, dtc


def interleaved_timing(cases: dict, *, steps: int, rounds: int, strain_rate: float,
                       safety: float = 0.5) -> dict:
    """Time per step of several worlds measured the same way, interleaved in time.

    cases: {key: (sample, skin_factor or None)}. Each case: its own World (friction, local
    damping 0.7) and Stepper (dt = safety x critical, skin = skin_factor x the largest disc
    radius, default 0.2), platens closing at ``strain_rate`` (lateral walls fixed) so that discs
    move and lists get rebuilt; ``steps`` steps from the same state per run, ``rounds`` rounds
    (case 1, 2, ..., 1, 2, ...), so load changes of a shared machine fall on every case alike.
    After the first and the last run the contact set is checked against brute force. Returns {key: dict(
    time_per_step_s (median over rounds), steps_per_s, disc_steps_per_s, rebuilds_per_1000,
    rows_per_disc, missed_contacts, contacts_checked, contact_checks, timed_runs, discs)}."""
    from taichidem.engine import Stepper, World
    built = {}
    try:
        for key, (sample, skin_factor) in cases.items():
            desc = sample.description.with_options(local_damping=0.7)
            world = World(desc)
            r_max = float(desc.disc_radius.max())
            stepper = Stepper(world, safety=safety,
                              skin=None if skin_factor is None else skin_factor * r_max)
            stepper.run(20)      # compile before timing (the state is reset before each run)
            v = 0.5 * strain_rate * (desc.walls[3].position - desc.walls[2].position)
            start = dict(body_position=desc.body_position, body_angle=desc.body_angle,
                         body_velocity=desc.body_velocity, body_spin=desc.body_spin,
                         wall_position=np.array([wl.position for wl in desc.walls]),
                         wall_velocity=np.array([0.0, 0.0, v, -v]))
            built[key] = dict(world=world, stepper=stepper, start=start, dt=stepper.dt, times=[],
                              rebuilds=0, steps=0, missed=0, touching=0, checks=0)
        for rnd in range(rounds):
            for c in built.values():
                world, st = c["world"], c["stepper"]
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
                            timed_runs=len(c["times"]), skin_m=float(c["stepper"].skin))
        return out
    finally:
        for c in built.values():
            c["stepper"].destroy()
            c["world"].destroy()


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
    from taichidem.protocol.preparation import grow_and_settle
    from taichidem.sample.builder import WorldBuilder
    from taichidem.sample.clumps import clump_from_polygon, disc_clump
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


# =============================================================================================
# precision worker (knob 4): one spawned process per precision
# =============================================================================================

_bench: dict = {}
"""In a precision worker process: the benchmark world and stepper ``precision_start`` built,
which the ``precision_time`` calls run."""


def _stdout_to_stderr() -> None:
    """Start of a precision worker process: its stdout (Taichi may print there) goes to stderr,
    so that the app's stdout keeps the app's own results only."""
    sys.stdout.flush()
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())


def precision_start(job: dict) -> dict:
    """One precision's runs, in a fresh process of its own (Taichi starts once per process).

    ``job``: precision ("f64" or "f32"), threads, collision (pairs, fraction, dt_critical),
    bench (desc, steps) and, optionally, biaxial (samples, spec). Starts Taichi at that
    precision, runs the collision ensemble and the biaxial shear of each sample, then builds the
    benchmark world (compiled, 200 steps run) and keeps it in this process for
    ``precision_time``. Returns the results: precision, collision, biaxial (one per sample,
    without the consolidated sample), bench_discs, bench_steps, and bench_times (empty: the
    caller appends the ``precision_time`` results)."""
    from taichidem.engine import Stepper, World, runtime
    runtime.init(arch="cpu", precision=job["precision"], threads=job.get("threads"))
    out = dict(precision=job["precision"], bench_times=[])
    c = job["collision"]
    ens = CollisionEnsemble(collision_description(c["pairs"]))
    ens.dt_critical = c["dt_critical"]
    try:
        out["collision"] = ens.run(c["fraction"])
    finally:
        ens.destroy()
    if "biaxial" in job:
        b = job["biaxial"]
        out["biaxial"] = []
        for sample in b["samples"]:
            r = biaxial(sample, b["spec"])
            r.pop("consolidated")
            out["biaxial"].append(r)
    b = job["bench"]
    world = World(b["desc"])
    stepper = Stepper(world, safety=0.3)
    stepper.run(200)             # compile, and let the seams of the copied patch relax
    _bench.update(world=world, stepper=stepper, steps=b["steps"])
    out["bench_discs"] = int(world.disc_count)
    out["bench_steps"] = b["steps"]
    return out


def precision_time() -> float:
    """In a precision worker, after ``precision_start``: the wall time [s] of one run of the
    benchmark world (bench steps steps)."""
    t0 = time.perf_counter()
    _bench["stepper"].run(_bench["steps"])
    return time.perf_counter() - t0


def run_precision(study: Study, consolidated: dict, progress) -> None:
    """Knob 4: an f64 and an f32 worker process on the same inputs (made in f64 here): the
    collision ensemble at 0.1 x critical, the biaxial shear of every seed's consolidated sample,
    and the speed on a benchmark packing, timed in alternation (f64, f32, f64, ...; median of
    each). The rows are the first seed's; every seed's peak q goes to ``study.facts["peak_q"]``.

    Each worker is a ``ProcessPoolExecutor`` of one spawned process, alive from its set-up to
    the end of the timing rounds, so that both precisions are timed under the same load (not a
    task of ``taichidem.studies.ensemble``: a task's worker runs in f64, and the timing needs
    both processes side by side on this machine)."""
    cfg = study.config
    seeds = [s for s in study.seeds if s in consolidated]
    seed = seeds[0]
    job = dict(threads=study.threads)
    if cfg.bench_discs:
        from taichidem.studies.bench import packing
        progress(f"precision: benchmark packing of about {cfg.bench_discs} discs")
        job["bench"] = dict(desc=packing(cfg.bench_discs, clumps=True), steps=cfg.bench_steps)
    else:
        job["bench"] = dict(desc=consolidated[seed].description.with_options(local_damping=0.7),
                            steps=cfg.bench_steps)
    dtc = study.facts.get("collision_dt_critical")
    if dtc is None:
        _, dtc = collision_sweep(cfg.collision_pairs, (0.1,))
    job["collision"] = dict(pairs=cfg.collision_pairs, fraction=0.1, dt_critical=dtc)
    if cfg.precision_biaxial:
        job["biaxial"] = dict(samples=[consolidated[s] for s in seeds], spec=_biaxial_spec(cfg))
    results, workers = {}, {}
    try:
        for prec in ("f64", "f32"):      # one after the other: their set-up runs do not compete
            progress(f"precision: {prec} worker (collision"
                     + (f", biaxial of {len(seeds)} seed(s)" if cfg.precision_biaxial else "") + ", benchmark)")
            workers[prec] = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                                initializer=_stdout_to_stderr)
            results[prec] = workers[prec].submit(precision_start, dict(job, precision=prec)).result()
        progress(f"precision: {cfg.bench_rounds} alternating timing rounds of {cfg.bench_steps} steps")
        for _ in range(cfg.bench_rounds):
            for prec in ("f64", "f32"):
                results[prec]["bench_times"].append(workers[prec].submit(precision_time).result())
    finally:
        for w in workers.values():
            w.shutdown(cancel_futures=True)
    speed = {p: r["bench_discs"] * r["bench_steps"] / float(np.median(r["bench_times"]))
             for p, r in results.items()}
    ref_c = results["f64"]["collision"]
    vscale = np.max(np.abs(ref_c["velocity"]))
    for p in ("f64", "f32"):
        c = results[p]["collision"]
        row = dict(seed=seed, reference=p == "f64", bench_discs=results[p]["bench_discs"],
                   disc_steps_per_s=speed[p], speedup=speed[p] / speed["f64"],
                   timed_runs=len(results[p]["bench_times"]),
                   energy_error=c["energy_error"], energy_error_max=c["energy_error_max"],
                   velocity_diff_rel=float(np.max(np.abs(c["velocity"] - ref_c["velocity"])) / vscale))
        if "biaxial" in results[p]:
            b, ref_b = results[p]["biaxial"][0], results["f64"]["biaxial"][0]
            dq = (b["peak_q"] - ref_b["peak_q"]) / ref_b["peak_q"]
            row.update(peak_q=b["peak_q"], peak_phi=b["peak_phi"], dq_rel=dq,
                       dphi_deg=b["peak_phi"] - ref_b["peak_phi"],
                       eps_v_maxdiff=curve_difference(b["eps_a"], b["eps_v"], ref_b["eps_a"], ref_b["eps_v"]),
                       shear_time_s=b["shear_time_s"], shear_steps=b["shear_steps"], error=abs(dq),
                       error_kind="|peak q - peak q(f64)| / peak q(f64)")
        study.add("precision", p, **row)
    if "biaxial" in results["f64"]:
        _record_peaks(study, "precision", {p: dict(zip(seeds, results[p]["biaxial"])) for p in ("f64", "f32")})


# =============================================================================================
# the study's runs as tasks (taichidem.studies.ensemble)
# =============================================================================================

@dataclass
class StudyTask:
    """One run of the study, a task of ``taichidem.studies.ensemble.run_tasks``: ``kind``
    "sample" (make the seed's sample at the default h), "remesh" (that packing re-meshed at
    h = ``value``, consolidated and sheared) or "shear" (the seed's consolidated sample sheared
    with ``knob`` = ``value``; knob "default": the default run). ``inputs``: what the run needs
    (specs, samples); ``weight``: its relative cost, for the order (longest first)."""
    kind: str
    knob: str
    value: object
    seed: int
    inputs: dict = field(default_factory=dict, repr=False)
    weight: float = 1.0

    @property
    def key(self) -> tuple:
        return (self.knob, self.value, self.seed)

    @property
    def name(self) -> str:
        """Knob (or "sample"), value and seed, e.g. ``strain_rate-1-seed2``."""
        return self.knob + ("" if self.value is None else f"-{self.value:g}") + f"-seed{self.seed}"

    def cost(self) -> float:
        return self.weight


def run_study_task(task: StudyTask) -> dict:
    """What a worker does for a ``StudyTask`` (Taichi single-threaded unless this process
    started it already): returns value (the Sample made, or ``biaxial``'s result, with the
    consolidated sample for "remesh" only), ``ensemble.where`` it ran and its wall time [s]."""
    from taichidem.engine import runtime
    from taichidem.protocol.preparation import make_sample
    runtime.ensure_init(threads=1)
    t0 = time.perf_counter()
    i = task.inputs
    if task.kind == "sample":
        value = make_sample(i["spec"])
    elif task.kind == "remesh":
        sample = remesh_sample(i["sample"], task.value, settle_steps_max=i["settle_steps_max"])
        regrow = time.perf_counter() - t0
        value = dict(biaxial(sample, i["spec"]), regrow_time_s=regrow)
    else:
        stability = i.get("stability")
        value = biaxial(i["sample"], i["spec"], skin_factor=i.get("skin_factor"),
                        check_every=i.get("check_every", 0),
                        after=None if stability is None else
                        (lambda run: packing_stability(run.stepper, *stability)))
        value.pop("consolidated")
    return dict(value=value, **ensemble.where(), wall_time_s=time.perf_counter() - t0)


def _shear_plan(cfg: StudyConfig, seeds, knobs) -> list[tuple]:
    """The shears of the consolidated samples: (knob, value, seed, inputs without the sample,
    weight ~ shear steps relative to the default run)."""
    plan = []
    for seed in seeds:
        stability = (cfg.stability_fractions, cfg.stability_steps) \
            if seed == seeds[0] and "time_step" in knobs else None
        plan.append(("default", None, seed, dict(spec=_biaxial_spec(cfg), check_every=cfg.check_every,
                                                 stability=stability), 1.0))
        if "strain_rate" in knobs:
            plan += [("strain_rate", r, seed, dict(spec=_biaxial_spec(cfg, rate=r)), DEFAULTS["strain_rate"] / r)
                     for r in cfg.strain_rates if not is_default("strain_rate", r)]
        if "time_step" in knobs:
            plan += [("time_step", f, seed, dict(spec=_biaxial_spec(cfg, safety=f)), DEFAULTS["time_step"] / f)
                     for f in cfg.safeties if not is_default("time_step", f)]
        if "skin" in knobs and cfg.skin_biaxial:
            plan += [("skin", f, seed, dict(spec=_biaxial_spec(cfg), skin_factor=f,
                                            check_every=cfg.check_every), 1.0)
                     for f in cfg.skins if not is_default("skin", f)]
    return plan


def run_tasks_of(study: Study, res: dict, executor, progress, *, knobs=KNOBS, workers=None, bar=None) -> None:
    """Every sample and shear of the study that depends on the seed, as tasks on ``executor``
    (None: here, one after another), in three rounds: the samples (one per seed), the
    element-size runs (one per seed and h), the shears of the default-h consolidated samples.
    Fills ``res`` as results arrive: {("sample", None, seed): Sample, ("element_size", h,
    seed): result, ("default", None, seed): result, (knob, value, seed): result}; an
    interruption leaves what finished. ``bar``: an ``ensemble.Progress`` (its lines for each
    finished task)."""
    cfg = study.config
    seeds = study.seeds
    hs = sorted(cfg.element_sizes, reverse=True)

    def round_of(tasks, what):
        progress(f"{what}: {len(tasks)} tasks")

        def on_done(task, result, reused):
            if bar is not None:
                bar.finished(task, result, reused)
            res[task.key] = result["value"]
            study.facts.setdefault("tasks", {})[task.name] = {k: result[k] for k in ("host", "pid", "worker",
                                                                                      "wall_time_s")}

        ensemble.run_tasks(tasks, None, executor, on_done=on_done, function=run_study_task, workers=workers)

    round_of([StudyTask("sample", "sample", None, s, dict(spec=_sample_spec(cfg, DEFAULTS["element_size"], s)))
              for s in seeds], f"samples at h = {1e3 * DEFAULTS['element_size']:g} mm")
    round_of([StudyTask("remesh", "element_size", h, s,
                        dict(sample=res[("sample", None, s)], spec=_biaxial_spec(cfg),
                             settle_steps_max=cfg.settle_steps_max), 1.0 + DEFAULTS["element_size"] / h)
              for s in seeds for h in hs], "element_size: re-meshed, consolidated and sheared")
    round_of([StudyTask("shear", knob, value, s,
                        dict(inputs, sample=res[("element_size", DEFAULTS["element_size"], s)]["consolidated"]),
                        weight)
              for knob, value, s, inputs, weight in _shear_plan(cfg, seeds, knobs)],
             "shears of the consolidated samples (default, strain rates, time-step safeties, skins)")


def task_count(config: StudyConfig, seeds, knobs=KNOBS) -> int:
    """How many tasks ``run_tasks_of`` runs (for the progress bar)."""
    return len(seeds) * (1 + len(config.element_sizes)) + len(_shear_plan(config, tuple(seeds), knobs))


# =============================================================================================
# the study
# =============================================================================================

def _sample_spec(cfg: StudyConfig, h: float, seed: int):
    from taichidem.sample.packing import SampleSpec
    return SampleSpec(edges=cfg.edges, width=cfg.width, height=cfg.height, element_size=h,
                      seed=seed, growth_stages=cfg.growth_stages, growth_steps=cfg.growth_steps,
                      settle_steps_max=cfg.settle_steps_max)


def _biaxial_spec(cfg: StudyConfig, *, rate=None, safety=None):
    from taichidem.protocol.biaxial import BiaxialSpec
    return BiaxialSpec(strain_rate=DEFAULTS["strain_rate"] if rate is None else rate,
                       safety=DEFAULTS["time_step"] if safety is None else safety,
                       max_strain=cfg.max_strain, record_strain=cfg.record_strain)


def _mean(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(xs)) if xs else math.nan


def _median(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.median(xs)) if xs else math.nan


def _pooled_scatter(per_seed: dict) -> float:
    """Sample-to-sample scatter of peak q: the standard deviation over seeds at each setting,
    pooled over the settings (root mean variance), relative to the mean peak q; NaN for 1 seed."""
    var, means = [], []
    for rows in per_seed.values():
        q = [r["peak_q"] for r in rows]
        if len(q) > 1:
            var.append(np.var(q, ddof=1))
            means.append(np.mean(q))
    return float(math.sqrt(np.mean(var)) / np.mean(means)) if var else math.nan


def _aggregate(study: Study, knob: str, per_seed: dict, ref_value, keys_mean, keys_median):
    """Rows seed="all" from per-seed rows {value: [row, ...]}: means of keys_mean (and the
    standard deviation over seeds of the paired differences, ``ensemble.interval``), medians of
    keys_median. Returns the pooled sample-to-sample scatter of peak q."""
    scatter = _pooled_scatter(per_seed)
    for value, rows in per_seed.items():
        if not rows:
            continue
        agg = dict(seed="all", n_seeds=len(rows), reference=value == ref_value)
        for k in keys_mean:
            agg[k] = _mean([r.get(k) for r in rows])
        for k in keys_median:
            agg[k] = _median([r.get(k) for r in rows])
        agg["dq_rel_std"] = ensemble.interval([r["dq_rel"] for r in rows])["std"] if len(rows) > 1 else math.nan
        agg["abs_dq_rel"] = _mean([abs(r["dq_rel"]) for r in rows])
        agg["q_scatter_rel"] = scatter
        study.add(knob, value, **agg)
    return scatter


def _shear(res: dict, knob: str, value, seed):
    """The shear of ``seed``'s consolidated sample with ``knob`` = ``value`` (the default run
    at the knob's default), or None if it did not run."""
    return res.get(("default", None, seed) if is_default(knob, value) else (knob, value, seed))


def _record_peaks(study: Study, knob: str, runs: dict) -> None:
    """{value: {seed: result}} -> study.facts["peak_q"][knob] = {value: {seed: peak q}}."""
    study.facts.setdefault("peak_q", {})[knob] = {v: {s: r["peak_q"] for s, r in by_seed.items()}
                                                  for v, by_seed in runs.items()}


def element_size_rows(study: Study, res: dict, shape: dict) -> None:
    """Knob 1's rows from the element-size runs of every seed that has them all (per seed, each
    h against the finest), and their aggregate over seeds."""
    cfg = study.config
    hs = sorted(cfg.element_sizes, reverse=True)
    h_ref = min(hs)
    seeds = [s for s in study.seeds if all(("element_size", h, s) in res for h in hs)]
    per_seed = {h: [] for h in hs}
    for seed in seeds:
        results = {h: res[("element_size", h, seed)] for h in hs}
        ref = results[h_ref]
        for h in hs:
            r = results[h]
            if seed == study.seeds[0]:
                study.curves.setdefault("element_size", {})[h] = (r["eps_a"], r["q"], r["eps_v"])
            row = dict(seed=seed, reference=h == h_ref, discs=r["discs"],
                       sample_discs_per_clump=r["discs_per_clump"], particles=r["particles"],
                       peak_q=r["peak_q"], peak_phi=r["peak_phi"], eps_a_at_peak=r["eps_a_at_peak"],
                       dq_rel=(r["peak_q"] - ref["peak_q"]) / ref["peak_q"],
                       dphi_deg=r["peak_phi"] - ref["peak_phi"],
                       eps_v_maxdiff=curve_difference(r["eps_a"], r["eps_v"], ref["eps_a"], ref["eps_v"]),
                       shear_time_s=r["shear_time_s"], shear_steps=r["shear_steps"], dt_s=r["dt_s"],
                       generation_time_s=r["regrow_time_s"], consolidation_time_s=r["consolidation_time_s"],
                       inertial_number=r["inertial_number"], porosity=r["porosity"],
                       **{k: shape[h][k] for k in ("discs_per_clump", "area_error", "area_error_max",
                                                    "hole_fraction", "hausdorff_r", "hausdorff_r_max",
                                                    "mesh_area_error")})
            row["error"] = abs(row["dq_rel"])
            row["error_kind"] = "|peak q - peak q(h_min)| / peak q(h_min), this seed"
            study.add("element_size", h, **row)
            per_seed[h].append(row)
    _record_peaks(study, "element_size", {h: {s: res[("element_size", h, s)] for s in seeds} for h in hs})
    scatter = _aggregate(study, "element_size", per_seed, h_ref,
                         ["peak_q", "peak_phi", "eps_a_at_peak", "dq_rel", "dphi_deg", "eps_v_maxdiff", "discs",
                          "sample_discs_per_clump", "discs_per_clump", "area_error", "area_error_max",
                          "hole_fraction", "hausdorff_r", "hausdorff_r_max", "mesh_area_error",
                          "inertial_number", "porosity"],
                         ["shear_time_s", "shear_steps", "generation_time_s", "consolidation_time_s", "dt_s"])
    study.facts["q_scatter_rel"] = scatter
    for row in study.select("element_size", seed="all"):
        row["error"] = row["abs_dq_rel"]
        row["error_kind"] = "|peak q - peak q(h_min)| / peak q(h_min)"


def strain_rate_rows(study: Study, res: dict) -> None:
    """Knob 3's rows: the consolidated sample of each seed sheared at every rate, against the
    slowest rate of the same seed; and their aggregate over seeds."""
    rates = sorted(study.config.strain_rates, reverse=True)
    r_ref = min(rates)
    per_seed = {r: [] for r in rates}
    runs = {rate: {} for rate in rates}
    for seed in study.seeds:
        found = {rate: _shear(res, "strain_rate", rate, seed) for rate in rates}
        if any(r is None for r in found.values()):
            continue
        ref = found[r_ref]
        for rate in rates:
            r = runs[rate][seed] = found[rate]
            if seed == study.seeds[0]:
                study.curves.setdefault("strain_rate", {})[rate] = (r["eps_a"], r["q"], r["eps_v"])
            row = dict(seed=seed, reference=rate == r_ref, peak_q=r["peak_q"], peak_phi=r["peak_phi"],
                       eps_a_at_peak=r["eps_a_at_peak"],
                       dq_rel=(r["peak_q"] - ref["peak_q"]) / ref["peak_q"],
                       dphi_deg=r["peak_phi"] - ref["peak_phi"],
                       eps_v_maxdiff=curve_difference(r["eps_a"], r["eps_v"], ref["eps_a"], ref["eps_v"]),
                       inertial_number=r["inertial_number"], shear_time_s=r["shear_time_s"],
                       shear_steps=r["shear_steps"], dt_s=r["dt_s"])
            row["error"] = abs(row["dq_rel"])
            row["error_kind"] = "|peak q - peak q(slowest)| / peak q(slowest), this seed"
            study.add("strain_rate", rate, **row)
            per_seed[rate].append(row)
    _record_peaks(study, "strain_rate", runs)
    _aggregate(study, "strain_rate", per_seed, r_ref,
               ["peak_q", "peak_phi", "eps_a_at_peak", "dq_rel", "dphi_deg", "eps_v_maxdiff", "inertial_number"],
               ["shear_time_s", "shear_steps"])
    for row in study.select("strain_rate", seed="all"):
        row["error"] = row["abs_dq_rel"]
        row["error_kind"] = "|peak q - peak q(slowest)| / peak q(slowest)"


def run_time_step(study: Study, res: dict, progress) -> None:
    """Knob 2: the collision ensemble (run here), the packing stability (from the first seed's
    default run) and the biaxial shears at every safety (rows: the first seed; every seed's
    peak q to ``study.facts["peak_q"]``)."""
    cfg = study.config
    progress("time_step: collision ensemble")
    runs, dtc = collision_sweep(cfg.collision_pairs, cfg.dt_fractions)
    ref = runs[0]
    seed = study.seeds[0]
    stab, dtc_pack = res[("default", None, seed)]["after"]
    study.facts.update(collision_dt_critical=dtc, packing_dt_critical=dtc_pack,
                       collision_pairs=cfg.collision_pairs)
    for r in runs:
        ov = r["max_overlap"]
        unstable = (not r["finite"]) or r["energy_error"] > UNSTABLE_ENERGY
        study.add("time_step", r["fraction"], seed="collision", test="collision",
                  reference=r is ref, dt_fraction=r["fraction"], dt_s=r["dt_s"],
                  energy_error=r["energy_error"], energy_error_max=r["energy_error_max"],
                  max_overlap_r=float(np.max(ov) / r["mean_radius"]) if r["finite"] else math.inf,
                  overlap_rel_error=float(np.max(np.abs(ov - ref["max_overlap"]) / ref["max_overlap"]))
                  if r["finite"] else math.inf,
                  pairs_hit=r["pairs_hit"], stable=not unstable,
                  error=r["energy_error"], error_kind="collision |E_after - E_before| / E_before")
    if cfg.restitutions:
        damped_collision_rows(study, progress)
    for r in stab:
        study.add("time_step", r["fraction"], seed=seed, test="packing", dt_fraction=r["fraction"],
                  dt_s=r["dt_s"], stable=r["stable"], kinetic_ratio=r["kinetic_ratio"],
                  overlap_growth=r["overlap_growth"])
    safeties = sorted(cfg.safeties)
    found = {s: {seed_: _shear(res, "time_step", s, seed_) for seed_ in study.seeds} for s in safeties}
    _record_peaks(study, "time_step",
                  {s: {k: r for k, r in by.items() if r is not None} for s, by in found.items()})
    res_b = {s: found[s][seed] for s in safeties}
    ref_b = res_b[safeties[0]]
    for s in safeties:
        r = res_b[s]
        dq = (r["peak_q"] - ref_b["peak_q"]) / ref_b["peak_q"]
        study.add("time_step", s, seed=seed, test="biaxial", reference=s == safeties[0],
                  dt_fraction=s, dt_s=r["dt_s"], peak_q=r["peak_q"], peak_phi=r["peak_phi"],
                  dq_rel=dq, dphi_deg=r["peak_phi"] - ref_b["peak_phi"],
                  eps_v_maxdiff=curve_difference(r["eps_a"], r["eps_v"], ref_b["eps_a"], ref_b["eps_v"]),
                  shear_time_s=r["shear_time_s"], shear_steps=r["shear_steps"], sim_time_s=r["sim_time_s"],
                  error=abs(dq), error_kind="|peak q - peak q(safety_min)| / peak q(safety_min)")


def skin_rows(study: Study, res: dict, timing: dict) -> None:
    """Knob 5: speed from the interleaved timing (case ("skin", f)) of the first seed's
    consolidated sample, and (skin_biaxial) the biaxial shear with each skin of every seed
    (contacts checked along every shear; peak q against the smallest skin: the row's, the
    first seed's; every seed's to ``study.facts["peak_q"]``)."""
    cfg = study.config
    seed = study.seeds[0]
    skins = sorted(cfg.skins)
    found = {}
    if cfg.skin_biaxial:
        found = {s: {k: r for k in study.seeds if (r := _shear(res, "skin", s, k)) is not None} for s in skins}
        _record_peaks(study, "skin", found)
    ref = found.get(skins[0], {}).get(seed)
    for s in skins:
        t = timing[_skin_key(s)]
        row = dict(seed=seed, reference=s == skins[0], skin_m=t["skin_m"], steps_per_s=t["steps_per_s"],
                   disc_steps_per_s=t["disc_steps_per_s"], time_per_step_s=t["time_per_step_s"],
                   timed_runs=t["timed_runs"], rebuilds_per_1000=t["rebuilds_per_1000"],
                   rows_per_disc=t["rows_per_disc"], missed_contacts=t["missed_contacts"],
                   contacts_checked=t["contacts_checked"], contact_checks=t["contact_checks"])
        r = found.get(s, {}).get(seed)
        if r is not None and ref is not None:
            dq = (r["peak_q"] - ref["peak_q"]) / ref["peak_q"]
            row.update(peak_q=r["peak_q"], dq_rel=dq, shear_time_s=r["shear_time_s"],
                       shear_steps=r["shear_steps"],
                       shear_rebuilds_per_1000=1000 * r["rebuilds"] / max(r["shear_steps"], 1),
                       shear_steps_per_s=r["steps_per_s"], error=abs(dq),
                       error_kind="|peak q - peak q(smallest skin)| / peak q (summation-order level)")
        for other in found.get(s, {}).values():  # the brute-force checks of every seed's shear
            row["missed_contacts"] += other["missed_contacts"]
            row["contacts_checked"] += other["contacts_checked"]
            row["contact_checks"] += other["contact_checks"]
        study.add("skin", s, **row)


#: Each knob's reference setting (what its paired differences are taken against).
REFERENCES = dict(element_size=min, strain_rate=min, time_step=min, skin=min, precision=lambda values: "f64")


def resolution(study: Study) -> list[dict]:
    """For every knob and setting with peak q of the same seeds as its reference
    (``study.facts["peak_q"]``): the paired relative difference in peak q over seeds, its mean,
    standard deviation and 95 % confidence interval (``ensemble.interval``), whether that
    interval excludes zero (``ensemble.resolved``), and whether |mean| is below the
    sample-to-sample scatter of peak q. One seed: no interval, not resolved."""
    out = []
    scatter = study.facts.get("q_scatter_rel", math.nan)
    for knob in KNOBS:
        by_value = study.facts.get("peak_q", {}).get(knob)
        if not by_value:
            continue
        ref_value = REFERENCES[knob](list(by_value))
        ref = by_value[ref_value]
        for value, q in by_value.items():
            seeds = [s for s in study.seeds if s in q and s in ref]
            if value == ref_value or not seeds:
                continue
            iv = ensemble.interval([(q[s] - ref[s]) / ref[s] for s in seeds])
            out.append(dict(knob=knob, value=value, reference=ref_value, default=is_default(knob, value),
                            seeds=len(seeds), mean=iv["mean"], std=iv["std"], ci95=iv["ci95"],
                            resolved=len(seeds) > 1 and ensemble.resolved(iv),
                            below_scatter=bool(abs(iv["mean"]) < scatter) if np.isfinite(scatter) else None))
    return out


def _skin_key(f):
    return ("element_size", DEFAULTS["element_size"]) if is_default("skin", f) else ("skin", f)


def apply_costs(study: Study, timing: dict) -> None:
    """Cost of every shear = its steps x the interleaved median time per step of its world
    (wall_time_s); the measured single-run time stays in shear_time_s. The rate and time-step
    runs use the default world; the collision rows get wall s per simulated s of the default
    world at their dt fraction."""
    default = timing[("element_size", DEFAULTS["element_size"])]["time_per_step_s"]
    dtc = study.facts.get("packing_dt_critical", math.nan)
    prec = {r["value"]: r for r in study.select("precision")}
    for row in study.rows:
        knob = row["knob"]
        if knob == "element_size":
            t = timing[("element_size", row["value"])]
            row["time_per_step_s"] = t["time_per_step_s"]
            row["disc_steps_per_s"] = t["disc_steps_per_s"]
        elif knob == "skin":
            t = timing[_skin_key(row["value"])]
        elif knob == "precision" and row["value"] == "f32" and "f64" in prec:
            t = dict(time_per_step_s=default / row["speedup"])
        else:
            t = dict(time_per_step_s=default)
        if row.get("test") == "collision":
            row["wall_per_sim_s"] = row["wall_time_s"] = default / (row["value"] * dtc)
            row["cost_kind"] = "wall s per simulated s of the study sample at this dt"
        elif np.isfinite(row.get("shear_steps", math.nan)):
            row["wall_time_s"] = row["shear_steps"] * t["time_per_step_s"]
            row["cost_kind"] = "shear cost [s] = shear steps x interleaved median time per step"
            if row.get("sim_time_s"):
                row["wall_per_sim_s"] = row["wall_time_s"] / row["sim_time_s"]


def run_study(config: StudyConfig, *, seeds=None, threads=2, log=print, knobs=KNOBS,
              executor=None, info=None, workers=None, quiet=False) -> Study:
    """All five knobs. ``seeds``: the seeds (default 1..config.seeds). The samples and shears
    run as tasks on ``executor`` and its ``info`` (``taichidem.studies.ensemble.open_executor``'s;
    None: here, one after another; ``workers``: a fresh local pool's size after a worker died),
    with one progress bar (on stderr; ``quiet``: none) and one line per finished task; then,
    here, the collision ensemble, the interleaved timing and the precision workers. The
    executor and where each task ran go to ``facts["executor"]`` and ``facts["tasks"]``.
    Interrupted (Ctrl-C): the rows of what finished, and ``facts["interrupted"]``."""
    seeds = tuple(int(s) for s in seeds) if seeds else tuple(range(1, config.seeds + 1))
    info = info or ensemble.IN_PROCESS
    study = Study(config=config, seeds=seeds, threads=threads, log=log)
    study.facts["executor"] = info.to_json()
    t_start = time.perf_counter()

    def progress(msg):
        text = f"[accuracy {time.perf_counter() - t_start:7.1f} s] {msg}"
        if bar is not None:  # while the bar shows: above it, on stderr
            bar.write(text)
        else:
            log(text)

    bar = None
    study.facts["started"] = time.strftime("%Y-%m-%d %H:%M:%S")
    res: dict = {}
    try:
        progress("element_size: shape errors")
        hs = sorted(config.element_sizes, reverse=True)
        shape = {r["element_size"]: r for r in shape_error_sweep(hs, shape_polygons(config.shape_polygons))}
        bar = ensemble.Progress(task_count(config, seeds, knobs), info.slots, quiet=quiet, desc="accuracy runs",
                                file=sys.stderr)
        try:
            run_tasks_of(study, res, executor, progress, knobs=knobs, workers=workers, bar=bar)
        finally:
            bar.close()
            bar = None
    except KeyboardInterrupt:
        study.facts["interrupted"] = True
    try:
        if res:
            element_size_rows(study, res, shape)
            default = res.get(("default", None, seeds[0]))
            if default is not None:
                study.facts["default_run"] = {k: v for k, v in default.items() if np.isscalar(v)}
            if "strain_rate" in knobs:
                strain_rate_rows(study, res)
        if not study.facts.get("interrupted"):
            consolidated = {s: res[("element_size", DEFAULTS["element_size"], s)]["consolidated"] for s in seeds}
            if "time_step" in knobs:
                run_time_step(study, res, progress)
            cases = {("element_size", h): (res[("element_size", h, seeds[0])]["consolidated"], None) for h in hs}
            # the default world twice: how far two identical worlds timed alike differ (noise floor)
            if config.timing_repeat:
                cases[("repeat", DEFAULTS["element_size"])] = cases[("element_size", DEFAULTS["element_size"])]
            if "skin" in knobs:
                cases.update({("skin", f): (consolidated[seeds[0]], f) for f in config.skins
                              if not is_default("skin", f)})
            progress(f"interleaved timing of {len(cases)} worlds ({config.timing_rounds} rounds of "
                     f"{config.timing_steps} steps)")
            timing = interleaved_timing(cases, steps=config.timing_steps, rounds=config.timing_rounds,
                                        strain_rate=DEFAULTS["strain_rate"])
            study.facts["timing"] = timing
            if config.timing_repeat:
                a = timing[("element_size", DEFAULTS["element_size"])]["time_per_step_s"]
                b = timing[("repeat", DEFAULTS["element_size"])]["time_per_step_s"]
                study.facts["timing_noise"] = abs(a - b) / min(a, b)
            if "skin" in knobs:
                skin_rows(study, res, timing)
            if "precision" in knobs:
                run_precision(study, consolidated, progress)
    except KeyboardInterrupt:
        study.facts["interrupted"] = True
    study.facts["resolution"] = resolution(study)
    if "timing" in study.facts:
        apply_costs(study, study.facts["timing"])
    else:
        for row in study.rows:
            if np.isfinite(row.get("shear_time_s", math.nan)):
                row["wall_time_s"] = row["shear_time_s"]
                row["cost_kind"] = "measured single-run shear wall time [s]"
    study.facts["wall_time_s"] = time.perf_counter() - t_start
    return study
