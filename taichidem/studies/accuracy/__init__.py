"""The accuracy-vs-time study: what each accuracy knob costs in wall time and buys in accuracy.

Owns: the study configurations (``CONFIGS``: tiny for tests, quick, full), the five experiments,
the shape-error measures, the brute-force contact check, the collision ensemble, the precision
worker (one subprocess per precision: ``taichidem.init`` may run once per process), the result
rows, the Markdown report with the sentences that justify the biaxial app's defaults, and the
figures. ``python -m taichidem.apps.accuracy`` composes these; ``python -m taichidem.accuracy
JOB OUT`` is the precision worker (internal).

The knobs and what each error is measured against (the "reference"):

1. Element size h (mesh of the polygons into discs). Shape: the clump outline against the true
   polygon (``shapes.polygon_outline_error``: |P xor U|/|P| and Hausdorff distance / circumscribed
   radius r; analytic reference: the polygon itself) on a fixed set of random 4-, 6-, 8-gons;
   the mesh's own tiling error (``mesh_area_error``, zero to rounding). Mechanics: per seed one
   hexagon sample made at the default h, its packing re-meshed at every h (``remesh_sample``:
   same polygons at the same poses), consolidated and sheared; peak q and peak phi against the
   finest h of the same seed.
2. Time step as a fraction of the critical step (``Stepper.critical_dt``, the engine's own
   estimate). An ensemble of frictionless, undamped hexagon-clump collisions (off-centre, so the
   clumps spin up): kinetic energy after against before (analytic reference: exact conservation),
   largest overlap against the finest step; the dense study packing (end of the default shear,
   the app's friction and damping) run at fractions up to 3 (stable or not); the biaxial shear at
   safety 0.25..1 (peak q against the smallest safety).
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

Scatter. Where several seeds run, the h and rate knobs report mean +- standard deviation over
seeds of the paired difference, and the sample-to-sample scatter of peak q (standard deviation
over seeds, pooled over the settings); the report says whether an effect is smaller than that
scatter and whether the paired comparison resolves it (|mean| >= 2 standard errors).
"""
from __future__ import annotations

import csv
import math
import os
import pickle
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from taichidem import paper

KNOBS = ("element_size", "time_step", "strain_rate", "precision", "skin")
"""The five knobs, in report order (the ``knob`` column of accuracy.csv)."""

DEFAULTS = dict(element_size=paper.ELEMENT_SIZE, time_step=0.5, strain_rate=0.5, precision="f64", skin=0.2)
"""The biaxial app's defaults: h [m], dt / critical dt, axial strain rate [1/s], precision,
Verlet skin / largest disc radius."""

KNOB_TITLES = {"element_size": "element size h", "time_step": "time step / critical",
               "strain_rate": "axial strain rate", "precision": "precision",
               "skin": "neighbour skin / r_max"}


@dataclass(frozen=True)
class StudyConfig:
    """One size of the study. Lengths in metres, rates in 1/s."""
    name: str
    width: float                     # box of the biaxial sample
    height: float
    max_strain: float                # axial strain at the end of each shear
    record_strain: float             # history row interval (peak q is read on these rows)
    element_sizes: tuple             # h sweep [m]; the finest is the reference
    strain_rates: tuple              # [1/s]; the slowest is the reference
    safeties: tuple                  # biaxial runs at dt = safety x critical; smallest = reference
    dt_fractions: tuple              # collision ensemble; the smallest is the overlap reference
    stability_fractions: tuple       # packing stability test
    stability_steps: int
    skins: tuple                     # skin / r_max
    seeds: int = 1                   # default number of seeds (1..seeds) for h and rate
    edges: int = 6                   # hexagons: the middle of the paper's shapes
    shape_polygons: int = 4          # polygons per edge count (4, 6, 8) for the shape error
    collision_pairs: int = 8
    bench_discs: int = 4000          # benchmark packing for f32/f64 speed (0: the study sample)
    bench_steps: int = 300           # steps per timed run
    bench_rounds: int = 10           # alternating timed runs f64, f32, f64, f32, ...
    growth_stages: int = 40          # sample generation (SampleSpec); smaller only in tiny
    growth_steps: int = 150
    settle_steps_max: int = 20000
    check_every: int = 5             # brute-force contact check every this many history rows
    skin_biaxial: bool = True        # also shear the sample with each skin (contacts, peak q)
    timing_steps: int = 500          # interleaved timing (time per step of each world): steps per run
    timing_rounds: int = 10          # ... and rounds
    precision_biaxial: bool = True   # the precision workers also shear the sample
    timing_repeat: bool = True       # time the default world twice (the timing noise floor)


CONFIGS = {
    # smoke test of the whole pipeline (tests/test_accuracy.py): every knob, tiny numbers
    "tiny": StudyConfig(
        name="tiny", width=0.05, height=0.1, max_strain=0.004, record_strain=0.001,
        element_sizes=(0.006, 0.003), strain_rates=(1.0, 0.5), safeties=(0.5, 1.0),
        dt_fractions=(0.05, 0.5, 2.0), stability_fractions=(0.5, 3.0), stability_steps=200,
        skins=(0.1, 0.2), seeds=1, shape_polygons=1, collision_pairs=2,
        bench_discs=0, bench_steps=50, bench_rounds=2,
        growth_stages=6, growth_steps=60, settle_steps_max=1000, check_every=2,
        skin_biaxial=False, timing_steps=100, timing_rounds=1, precision_biaxial=False,
        timing_repeat=False),
    "quick": StudyConfig(
        name="quick", width=0.06, height=0.12, max_strain=0.05, record_strain=0.001,
        element_sizes=(0.006, 0.0045, 0.003, 0.002, 0.0015),
        strain_rates=(4.0, 2.0, 1.0, 0.5, 0.25), safeties=(0.25, 0.5, 0.8, 1.0),
        dt_fractions=(0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8),
        stability_fractions=(0.5, 0.8, 1.0, 1.2, 1.5, 2.0, 3.0), stability_steps=1000,
        skins=(0.05, 0.1, 0.2, 0.4, 0.8), seeds=2, shape_polygons=3, collision_pairs=8,
        bench_discs=4000, bench_steps=300, bench_rounds=10),
    "full": StudyConfig(
        name="full", width=0.1, height=0.2, max_strain=0.08, record_strain=0.001,
        element_sizes=(0.006, 0.0045, 0.003, 0.002, 0.0015),
        strain_rates=(4.0, 2.0, 1.0, 0.5, 0.25), safeties=(0.25, 0.5, 0.8, 1.0),
        dt_fractions=(0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8),
        stability_fractions=(0.5, 0.8, 1.0, 1.2, 1.5, 2.0, 3.0), stability_steps=2000,
        skins=(0.05, 0.1, 0.2, 0.4, 0.8), seeds=3, shape_polygons=6, collision_pairs=12,
        bench_discs=16000, bench_steps=200, bench_rounds=10),
}

COLLISION_SPEED = 1.0        # each clump's approach speed [m/s] (relative 2 m/s)
COLLISION_DIAMETER = 0.015   # circumscribed diameter of the collision hexagons [m] (paper mean)
COLLISION_GAP = 2e-4         # initial gap between the nearest discs of a pair [m]
UNSTABLE_ENERGY = 0.1        # collision: |energy error| above this (or non-finite) = unstable
UNSTABLE_KINETIC = 0.01      # packing: kinetic / initial elastic energy above this = unstable
# (stable runs stay near 1e-5; unstable ones reach 0.05 to inf within 1000 steps)


# =============================================================================================
# shape errors (no Taichi)
# =============================================================================================

def _clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: part of convex polygon ``subject`` inside convex CCW ``clip``."""
    out = subject
    for k in range(clip.shape[0]):
        if out.shape[0] == 0:
            break
        a, b = clip[k], clip[(k + 1) % clip.shape[0]]
        e = b - a
        side = e[0] * (out[:, 1] - a[1]) - e[1] * (out[:, 0] - a[0])  # >= 0 inside
        pts = []
        m = out.shape[0]
        for i in range(m):
            p, q = out[i], out[(i + 1) % m]
            sp, sq = side[i], side[(i + 1) % m]
            if sp >= 0:
                pts.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                pts.append(p + t * (q - p))
        out = np.array(pts).reshape(-1, 2)
    return out


def _area(P: np.ndarray) -> float:
    if P.shape[0] < 3:
        return 0.0
    q = P - P.mean(axis=0)
    return 0.5 * float(np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]))


def mesh_area_error(element_vertices, polygon) -> dict:
    """How exactly convex mesh elements tile a convex polygon P (areas [m^2] relative to |P|).

    element_vertices: sequence of (m_i, 2) CCW convex elements [m]; polygon: (n, 2) CCW [m].
    Returns area_sum_error = |sum |E_i| - |P|| / |P|; overlap = sum over element pairs of
    |E_i & E_j| / |P|; outside = sum |E_i \\ P| / |P|; area_error = |P xor union E_i| / |P|,
    exact when no point is covered by three elements (then union = sum - pairwise overlaps),
    in any case bounded by area_sum_error + 2 (overlap + outside). All three are zero (to
    rounding) exactly when the elements tile P.
    """
    P = np.asarray(polygon, dtype=np.float64)
    els = [np.asarray(E, dtype=np.float64) for E in element_vertices]
    area_p = _area(P)
    areas = np.array([_area(E) for E in els])
    inside = np.array([_area(_clip_convex(E, P)) for E in els])
    lo = np.array([E.min(axis=0) for E in els])
    hi = np.array([E.max(axis=0) for E in els])
    overlap = 0.0
    for i in range(len(els)):
        cand = np.nonzero(np.all(lo[i + 1:] < hi[i], axis=1) & np.all(hi[i + 1:] > lo[i], axis=1))[0] + i + 1
        for j in cand:
            overlap += _area(_clip_convex(els[i], els[j]))
    outside = float(np.sum(areas - inside))
    union = float(areas.sum()) - overlap
    union_in_p = float(inside.sum()) - overlap
    area_error = (area_p + union - 2.0 * union_in_p) / area_p
    return dict(area_sum_error=abs(float(areas.sum()) - area_p) / area_p, overlap=overlap / area_p,
                outside=outside / area_p, area_error=abs(area_error))


def clump_shape_error(clump) -> dict:
    """Outline error of a clump against its polygon (``shapes.polygon_outline_error``) with the
    Hausdorff distance also divided by the circumscribed radius r (the polygon's farthest vertex
    from its centroid when the clump does not know r)."""
    from taichidem.studies.accuracy.metrics import polygon_outline_error
    e = polygon_outline_error(clump.polygon, clump.disc_offset, clump.disc_radius)
    r = clump.circle_radius or float(np.max(np.hypot(clump.polygon[:, 0], clump.polygon[:, 1])))
    e["hausdorff_r"] = e["hausdorff"] / r
    e["disc_count"] = clump.disc_count
    return e


def shape_polygons(per_edge_count: int, seed: int = 2024, edges=(4, 6, 8),
                   diameter=(0.010, 0.020)) -> list:
    """Fixed set of the paper's random polygons: per edge count, ``per_edge_count`` polygons with
    circumscribed diameter ~ U(diameter). Returns [(edges, r, vertices (n, 2))]."""
    from taichidem.build.polygons import random_polygon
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
    from taichidem.build.clumps import clump_from_polygon
    from taichidem.build.mesher import mesh_polygon
    rows = []
    for h in element_sizes:
        t0 = time.perf_counter()
        errs, counts, tiling, skipped = [], [], [], 0
        for n, r, P in polygons:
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

def brute_force_contacts(position, radius, body) -> np.ndarray:
    """Every touching disc pair (i < j, different bodies, r_i + r_j - |x_j - x_i| > 0), all
    against all. Returns pair codes i * N + j, sorted, int64."""
    pos = np.asarray(position, dtype=np.float64)
    rad = np.asarray(radius, dtype=np.float64)
    body = np.asarray(body)
    n = rad.shape[0]
    codes = []
    for lo in range(0, n, 512):
        i = np.arange(lo, min(n, lo + 512))
        d = pos[None, :, :] - pos[i, None, :]
        dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
        touch = (rad[i, None] + rad[None, :] - dist > 0) & (body[i, None] != body[None, :]) \
            & (np.arange(n)[None, :] > i[:, None])
        ii, jj = np.nonzero(touch)
        codes.append(i[ii].astype(np.int64) * n + jj)
    return np.sort(np.concatenate(codes)) if codes else np.zeros(0, np.int64)


def missed_contacts(stepper) -> tuple[int, int]:
    """(missed, touching): disc pairs that touch by the brute force but are absent from the
    stepper's contact set (its neighbour list rows), and the number of touching pairs."""
    w = stepper.w
    c = stepper.contacts()
    n = w.disc_count
    listed = np.sort(np.minimum(c["disc_i"], c["disc_j"]).astype(np.int64) * n
                     + np.maximum(c["disc_i"], c["disc_j"]))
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
    from taichidem.engine import Stepper

    holder: dict = {}
    checks = dict(missed=0, touching=0, checks=0, time=0.0)

    def check():
        t0 = time.perf_counter()
        m, k = missed_contacts(holder["run"].stepper)
        checks["missed"] += m
        checks["touching"] += k
        checks["checks"] += 1
        checks["time"] += time.perf_counter() - t0

    def progress(phase, info):
        if phase == "shear" and check_every and len(holder["run"].rows) % check_every == 0:
            check()

    run = BiaxialRun(sample, spec, progress=progress)
    holder["run"] = run
    r_max = float(run.world.desc.disc_radius.max())
    if skin_factor is not None:
        old = run.stepper
        run.stepper = Stepper(run.world, safety=spec.safety, skin=skin_factor * r_max)
        old.destroy()
    try:
        t0 = time.perf_counter()
        cons = run.consolidate()
        t1 = time.perf_counter()
        cons_sample = consolidated_sample(run)
        st = run.stepper
        steps0, time0, rebuilds0 = st.step_count, st.time, st.rebuild_count
        checks_before = checks["time"]
        t2 = time.perf_counter()
        run.shear()
        shear_time = time.perf_counter() - t2 - (checks["time"] - checks_before)
        if check_every:
            check()
        rows = run.rows
        summ = run.summary("accuracy")
        steps = st.step_count - steps0
        out = dict(
            peak_q=summ["peak_q"], peak_phi=summ["peak_phi"], eps_a_at_peak=summ["eps_a_at_peak"],
            inertial_number=summ["inertial_number"], max_contraction=summ["max_contraction"],
            eps_a=np.array([r["eps_a"] for r in rows]), eps_v=np.array([r["eps_v"] for r in rows]),
            q=np.array([r["q"] for r in rows]),
            consolidation_time_s=t1 - t0, consolidation_steps=cons["steps"],
            consolidation_converged=bool(cons["converged"]),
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


def curve_difference(eps_a, eps_v, eps_a_ref, eps_v_ref) -> float:
    """max |eps_v(eps_a) - eps_v_ref(eps_a)| over the reference's rows within both ranges
    (linear interpolation of the first curve)."""
    eps_a, eps_v = np.asarray(eps_a), np.asarray(eps_v)
    ref_a, ref_v = np.asarray(eps_a_ref), np.asarray(eps_v_ref)
    keep = ref_a <= min(eps_a.max(), ref_a.max()) + 1e-12
    return float(np.max(np.abs(np.interp(ref_a[keep], eps_a, eps_v) - ref_v[keep])))


# =============================================================================================
# collision ensemble (knobs 2 and 4)
# =============================================================================================

def collision_description(pairs: int, seed: int = 5, h: float = 0.003):
    """``pairs`` frictionless, undamped collisions of two random hexagon clumps (15 mm
    circumscribed diameter, mesh h), all in one world, far apart from each other: per pair,
    random orientations and a random sideways offset (up to 0.4 x the clump's extent), the
    nearest discs COLLISION_GAP apart along x, closing at 2 x COLLISION_SPEED. Body order
    A_0, B_0, A_1, B_1, ... Walls far away (kn 1e8, so a lonely body's critical-step estimate
    is the disc-disc one)."""
    from taichidem.scene.materials import Material
    from taichidem.build.builder import WorldBuilder
    from taichidem.scene.walls import box_walls
    from taichidem.build.clumps import clump_from_polygon
    from taichidem.build.polygons import random_polygon
    rng = np.random.default_rng(seed)
    a = clump_from_polygon(random_polygon(6, 0.5 * COLLISION_DIAMETER, rng), h)
    b = clump_from_polygon(random_polygon(6, 0.5 * COLLISION_DIAMETER, rng), h)
    spacing = 0.1
    cols = int(math.ceil(math.sqrt(pairs)))
    size = spacing * (cols + 1)
    mat = Material(density=2650.0, kn=1e8, ks=1e8, friction=0.0)
    builder = WorldBuilder(materials=(mat,), walls=box_walls(size, size, kn_lateral=1e8, kn_platen=1e8))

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
        cx, cy = spacing * (1 + k % cols), spacing * (1 + k // cols)
        builder.add_clump(a, position=(cx - 0.5 * sep, cy - 0.5 * dy), angle=ang_a,
                          velocity=(COLLISION_SPEED, 0.0))
        builder.add_clump(b, position=(cx + 0.5 * sep, cy + 0.5 * dy), angle=ang_b,
                          velocity=(-COLLISION_SPEED, 0.0))
    return builder.finalize()


class CollisionEnsemble:
    """The collision world and one stepper, reset between runs (one compile for every dt)."""

    def __init__(self, desc):
        from taichidem.engine import Stepper
        from taichidem.engine import World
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

    def reset(self):
        d = self.desc
        self.world.set_state(dict(body_position=d.body_position, body_angle=d.body_angle,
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

    def run(self, fraction: float, *, calibrate: bool = False) -> dict:
        """Run every collision at dt = fraction x dt_critical until all pairs have separated
        (at most 200 critical steps). With ``calibrate``, dt_critical becomes the smallest
        engine estimate (Stepper.critical_dt) met during this run's contacts."""
        self.reset()
        s = self.stepper
        s.dt = fraction * self.dt_critical
        e0 = self._kinetic()
        worst = np.full(self.pairs, -np.inf)
        steps, t_end = 0, 200 * self.dt_critical
        crit = [self.dt_lonely]
        t0 = time.perf_counter()
        touched = False
        while steps * s.dt < t_end:
            s.run(1)
            steps += 1
            ov = self._overlap()
            worst = np.maximum(worst, ov)
            if not np.all(np.isfinite(ov)):
                break
            if np.any(ov > 0):
                touched = True
                if calibrate and steps % 3 == 0:
                    crit.append(s.critical_dt())
            elif touched and np.all(worst > 0):
                break                            # every pair met and none touches now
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


# =============================================================================================
# packing stability (knob 2b) and skin timing (knob 5)
# =============================================================================================

def packing_stability(stepper, fractions, steps: int) -> tuple[list[dict], float]:
    """Run the packing of ``stepper`` (as it stands: dense, loaded, with the damping of its
    scene) ``steps`` steps from its current state at dt = fraction x its critical step (engine
    estimate on that state), for each fraction from the same state (shear springs reset).
    Unstable: non-finite, or kinetic energy (checked every 100 steps) above UNSTABLE_KINETIC x
    the initial elastic energy. Returns (runs, critical step [s])."""
    world = stepper.w
    start = {k: v for k, v in world.state().items() if k in world.STATE_FIELDS}
    start["wall_velocity"] = np.zeros(4)
    dtc = stepper.critical_dt()
    out = []
    for f in fractions:
        stepper.reset()  # no shear springs carried over from the last fraction
        world.set_state(start)
        stepper.rebuild()
        e0 = stepper.energy()
        ov0 = float(stepper.contacts()["overlap"].max())
        stepper.dt = f * dtc
        ok = True
        ratio = 0.0
        t0 = time.perf_counter()
        for _ in range(max(1, steps // 100)):
            stepper.run(100)
            with np.errstate(all="ignore"):
                kinetic = stepper.energy()["kinetic"]
            if not np.isfinite(kinetic):
                ok = False
                break
            ratio = max(ratio, kinetic / max(e0["elastic"], 1e-300))
        wall = time.perf_counter() - t0
        if not ok:
            ratio = math.inf
        with np.errstate(all="ignore"):
            ov1 = float(stepper.contacts()["overlap"].max()) if ok else math.inf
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
    from taichidem.engine import Stepper
    from taichidem.engine import World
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
            for key, c in built.items():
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
            t = statistics.median(c["times"]) / steps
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
    then settled to ``settle_ratio`` (as taichidem.sample does). Isolates the effect of h from
    the packing lottery of a new sample. Returns a new Sample (real materials, at rest)."""
    from taichidem.protocol.preparation import unbalanced_ratio
    from taichidem.build.builder import WorldBuilder
    from taichidem.build.clumps import clump_from_polygon, disc_clump
    from taichidem.engine import Stepper
    from taichidem.engine import World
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
    world = World(grow)
    full_r, full_o = grow.disc_radius.copy(), grow.disc_offset.copy()
    world.set_disc_radius(full_r * scale0, full_o * scale0)
    stepper = Stepper(world, safety=0.5)
    steps = 0
    try:
        for k in range(1, stages + 1):
            f = scale0 + (1.0 - scale0) * k / stages
            world.set_disc_radius(full_r * f, full_o * f)
            stepper.rebuild()
            stepper.dt = min(stepper.dt, 0.5 * stepper.critical_dt())
            stepper.run(stage_steps)
            steps += stage_steps
        ratio = unbalanced_ratio(stepper)
        settle = 0
        while ratio > settle_ratio and settle < settle_steps_max:
            stepper.dt = min(stepper.dt, 0.5 * stepper.critical_dt())
            stepper.run(500)
            settle += 500
            ratio = unbalanced_ratio(stepper)
        st = world.state()
    finally:
        stepper.destroy()
        world.destroy()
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
# precision worker (knob 4): one process per precision
# =============================================================================================

def precision_worker(job: dict, *, commands=None, reply=None) -> dict:
    """One precision's tasks in this (fresh) process. ``job``: precision, threads, and any of
    collision (pairs, fraction, dt_critical), biaxial (sample, spec), bench (desc, steps).
    With a bench and ``commands`` (an iterator of lines) it then serves timing requests: on
    "time" it runs the bench world ``steps`` steps and calls ``reply(seconds)``; on "quit" it
    stops. The parent alternates requests between the f64 and f32 processes, so both see the
    same machine load. Returns the results (bench_times: every timed run)."""
    from taichidem.engine import runtime
    runtime.init(arch="cpu", precision=job["precision"], threads=job.get("threads"))
    out = dict(precision=job["precision"], bench_times=[])
    if "collision" in job:
        c = job["collision"]
        ens = CollisionEnsemble(collision_description(c["pairs"]))
        ens.dt_critical = c["dt_critical"]
        try:
            out["collision"] = ens.run(c["fraction"])
        finally:
            ens.destroy()
    if "biaxial" in job:
        b = job["biaxial"]
        r = biaxial(b["sample"], b["spec"])
        r.pop("consolidated")
        out["biaxial"] = r
    if "bench" in job:
        from taichidem.engine import Stepper
        from taichidem.engine import World
        b = job["bench"]
        world = World(b["desc"])
        stepper = Stepper(world, safety=0.3)
        stepper.run(200)             # compile, and let the seams of the copied patch relax
        out["bench_discs"] = int(world.disc_count)
        out["bench_steps"] = b["steps"]
        try:
            reply("ready")
            for line in commands:
                if line.strip() != "time":
                    break
                t0 = time.perf_counter()
                stepper.run(b["steps"])
                dt = time.perf_counter() - t0
                out["bench_times"].append(dt)
                reply(f"{dt!r}")
        finally:
            stepper.destroy()
            world.destroy()
    return out


class PrecisionWorker:
    """A ``precision_worker`` in its own process (``python -m taichidem.accuracy JOB OUT``),
    talking over stdin/stdout lines that start with "@@" (Taichi prints to stdout too)."""

    def __init__(self, job: dict, workdir):
        workdir = Path(workdir)
        fd, self.job_path = tempfile.mkstemp(suffix=".pkl", dir=workdir)
        os.close(fd)
        self.out_path = self.job_path[:-4] + ".out.pkl"
        with open(self.job_path, "wb") as f:
            pickle.dump(job, f)
        self.precision = job["precision"]
        self.has_bench = "bench" in job
        self.log = tempfile.TemporaryFile(mode="w+")
        env = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
        self.proc = subprocess.Popen([sys.executable, "-m", "taichidem.studies.accuracy", self.job_path, self.out_path],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                     text=True, env=env, bufsize=1)

    def _read(self) -> str:
        for line in self.proc.stdout:
            if line.startswith("@@"):
                return line[2:].strip()
        self._fail()

    def _fail(self):
        self.proc.wait()
        self.log.seek(0)
        raise RuntimeError(f"precision worker ({self.precision}) failed with exit code "
                           f"{self.proc.returncode}:\n{self.log.read()[-3000:]}")

    def wait_ready(self):
        if self.has_bench and self._read() != "ready":
            self._fail()

    def time_once(self) -> float:
        self.proc.stdin.write("time\n")
        self.proc.stdin.flush()
        return float(self._read())

    def finish(self) -> dict:
        try:
            if self.proc.poll() is None:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.close()
            self.proc.stdout.read()
            if self.proc.wait() != 0:
                self._fail()
            with open(self.out_path, "rb") as f:
                return pickle.load(f)
        finally:
            self.close()

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.log.close()
        for path in (self.job_path, self.out_path):
            if os.path.exists(path):
                os.remove(path)


# =============================================================================================
# the study
# =============================================================================================

@dataclass
class Study:
    """Rows (one dict per knob setting, per seed or aggregated: seed == "all"), curves for the
    figures, and facts for the report."""
    config: StudyConfig
    seeds: tuple
    threads: int | None = 2
    rows: list = field(default_factory=list)
    curves: dict = field(default_factory=dict)
    facts: dict = field(default_factory=dict)
    log: object = print

    def add(self, knob, value, **kw):
        row = dict(knob=knob, value=value, default=_is_default(knob, value), **kw)
        self.rows.append(row)
        return row


def save_study(study: Study, path) -> Path:
    """Pickle the study's data (config, seeds, rows, curves, facts) for ``--replot``."""
    data = dict(config=study.config, seeds=study.seeds, threads=study.threads, rows=study.rows,
                curves=study.curves, facts={k: v for k, v in study.facts.items()})
    with open(path, "wb") as f:
        pickle.dump(data, f)
    return Path(path)


def load_study(path) -> Study:
    """A Study from ``save_study``'s file (figures and report only: nothing is run)."""
    with open(path, "rb") as f:
        data = pickle.load(f)
    return Study(config=data["config"], seeds=data["seeds"], threads=data["threads"], rows=data["rows"],
                 curves=data["curves"], facts=data["facts"])


def _is_default(knob, value) -> bool:
    d = DEFAULTS[knob]
    return value == d if isinstance(d, str) else bool(abs(float(value) - d) <= 1e-9 * abs(d))


def _sample_spec(cfg: StudyConfig, h: float, seed: int):
    from taichidem.build.packing import SampleSpec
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


def _std(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.std(xs, ddof=1)) if len(xs) > 1 else math.nan


def _median(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(statistics.median(xs)) if xs else math.nan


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
    standard deviation over seeds of the paired differences), medians of keys_median.
    Returns the pooled sample-to-sample scatter of peak q."""
    scatter = _pooled_scatter(per_seed)
    for value, rows in per_seed.items():
        agg = dict(seed="all", n_seeds=len(rows), reference=value == ref_value)
        for k in keys_mean:
            agg[k] = _mean([r.get(k) for r in rows])
        for k in keys_median:
            agg[k] = _median([r.get(k) for r in rows])
        agg["dq_rel_std"] = _std([r["dq_rel"] for r in rows])
        agg["abs_dq_rel"] = _mean([abs(r["dq_rel"]) for r in rows])
        agg["q_scatter_rel"] = scatter
        study.add(knob, value, **agg)
    return scatter


def run_element_size(study: Study, progress) -> tuple[dict, dict]:
    """Knob 1. Per seed: one sample made at the default h, then its packing re-meshed at every h
    (``remesh_sample``), consolidated and sheared. Returns ({seed: consolidated Sample at the
    default h}, {h: consolidated Sample of the first seed}) for the other knobs and the timing."""
    from taichidem.protocol.preparation import make_sample
    cfg = study.config
    hs = sorted(cfg.element_sizes, reverse=True)
    h_ref = min(hs)
    progress("element_size: shape errors")
    shape = {r["element_size"]: r for r in shape_error_sweep(hs, shape_polygons(cfg.shape_polygons))}
    consolidated, timing_samples = {}, {}
    per_seed = {h: [] for h in hs}
    for seed in study.seeds:
        progress(f"element_size: seed {seed}, sample at h = {1e3 * DEFAULTS['element_size']:g} mm")
        generated = make_sample(_sample_spec(cfg, DEFAULTS["element_size"], seed))
        results = {}
        for h in hs:
            progress(f"element_size: seed {seed}, re-meshed at h = {1e3 * h:g} mm")
            t0 = time.perf_counter()
            sample = remesh_sample(generated, h, settle_steps_max=cfg.settle_steps_max)
            regrow = time.perf_counter() - t0
            r = biaxial(sample, _biaxial_spec(cfg))
            r["regrow_time_s"] = regrow
            results[h] = r
            if _is_default("element_size", h):
                consolidated[seed] = r["consolidated"]
            if seed == study.seeds[0]:
                timing_samples[h] = r["consolidated"]
                study.curves.setdefault("element_size", {})[h] = (r["eps_a"], r["q"], r["eps_v"])
        ref = results[h_ref]
        for h in hs:
            r = results[h]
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
    scatter = _aggregate(study, "element_size", per_seed, h_ref,
                         ["peak_q", "peak_phi", "eps_a_at_peak", "dq_rel", "dphi_deg", "eps_v_maxdiff", "discs",
                          "sample_discs_per_clump", "discs_per_clump", "area_error", "area_error_max",
                          "hole_fraction", "hausdorff_r", "hausdorff_r_max", "mesh_area_error",
                          "inertial_number", "porosity"],
                         ["shear_time_s", "shear_steps", "generation_time_s", "consolidation_time_s", "dt_s"])
    study.facts["q_scatter_rel"] = scatter
    for row in _rows(study, "element_size", seed="all"):
        row["error"] = row["abs_dq_rel"]
        row["error_kind"] = "|peak q - peak q(h_min)| / peak q(h_min)"
    return consolidated, timing_samples


def run_time_step(study: Study, consolidated: dict, default_runs: dict, progress) -> None:
    """Knob 2: collision ensemble, packing stability, biaxial at several safeties (first seed)."""
    cfg = study.config
    progress("time_step: collision ensemble")
    runs, dtc = collision_sweep(cfg.collision_pairs, cfg.dt_fractions)
    ref = runs[0]
    seed = study.seeds[0]
    sample = consolidated[seed]
    stab, dtc_pack = default_runs[seed]["after"]
    study.facts.update(collision_dt_critical=dtc, packing_dt_critical=dtc_pack,
                       collision_pairs=cfg.collision_pairs)
    default = default_runs[seed]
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
    for r in stab:
        study.add("time_step", r["fraction"], seed=seed, test="packing", dt_fraction=r["fraction"],
                  dt_s=r["dt_s"], stable=r["stable"], kinetic_ratio=r["kinetic_ratio"],
                  overlap_growth=r["overlap_growth"])
    safeties = sorted(cfg.safeties)
    res = {}
    for s in safeties:
        if _is_default("time_step", s):
            res[s] = default
            continue
        progress(f"time_step: biaxial at safety {s:g}")
        res[s] = biaxial(sample, _biaxial_spec(cfg, safety=s))
    ref_b = res[safeties[0]]
    for s in safeties:
        r = res[s]
        dq = (r["peak_q"] - ref_b["peak_q"]) / ref_b["peak_q"]
        study.add("time_step", s, seed=seed, test="biaxial", reference=s == safeties[0],
                  dt_fraction=s, dt_s=r["dt_s"], peak_q=r["peak_q"], peak_phi=r["peak_phi"],
                  dq_rel=dq, dphi_deg=r["peak_phi"] - ref_b["peak_phi"],
                  eps_v_maxdiff=curve_difference(r["eps_a"], r["eps_v"], ref_b["eps_a"], ref_b["eps_v"]),
                  shear_time_s=r["shear_time_s"], shear_steps=r["shear_steps"], sim_time_s=r["sim_time_s"],
                  error=abs(dq), error_kind="|peak q - peak q(safety_min)| / peak q(safety_min)")


def run_strain_rate(study: Study, consolidated: dict, default_runs: dict, progress) -> None:
    """Knob 3: the consolidated sample of each seed sheared at every rate."""
    cfg = study.config
    rates = sorted(cfg.strain_rates, reverse=True)
    r_ref = min(rates)
    per_seed = {r: [] for r in rates}
    for seed in study.seeds:
        res = {}
        for rate in rates:
            if _is_default("strain_rate", rate):
                res[rate] = default_runs[seed]
                continue
            progress(f"strain_rate: seed {seed}, {rate:g} /s")
            res[rate] = biaxial(consolidated[seed], _biaxial_spec(cfg, rate=rate))
        ref = res[r_ref]
        for rate in rates:
            r = res[rate]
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
    _aggregate(study, "strain_rate", per_seed, r_ref,
               ["peak_q", "peak_phi", "eps_a_at_peak", "dq_rel", "dphi_deg", "eps_v_maxdiff", "inertial_number"],
               ["shear_time_s", "shear_steps"])
    for row in _rows(study, "strain_rate", seed="all"):
        row["error"] = row["abs_dq_rel"]
        row["error_kind"] = "|peak q - peak q(slowest)| / peak q(slowest)"


def run_skin(study: Study, consolidated: dict, default_runs: dict, timing: dict, progress) -> None:
    """Knob 5 (first seed): speed from the interleaved timing (case ("skin", f)), and
    (skin_biaxial) the biaxial shear with each skin (contacts checked along the shear, peak q
    against the smallest skin)."""
    cfg = study.config
    seed = study.seeds[0]
    skins = sorted(cfg.skins)
    res = {}
    if cfg.skin_biaxial:
        for s in skins:
            if _is_default("skin", s):
                res[s] = default_runs[seed]
                continue
            progress(f"skin: biaxial with {s:g} r_max")
            res[s] = biaxial(consolidated[seed], _biaxial_spec(cfg), skin_factor=s,
                             check_every=cfg.check_every)
    ref = res.get(skins[0])
    for s in skins:
        t = timing[_skin_key(s)]
        row = dict(seed=seed, reference=s == skins[0], skin_m=t["skin_m"], steps_per_s=t["steps_per_s"],
                   disc_steps_per_s=t["disc_steps_per_s"], time_per_step_s=t["time_per_step_s"],
                   timed_runs=t["timed_runs"], rebuilds_per_1000=t["rebuilds_per_1000"],
                   rows_per_disc=t["rows_per_disc"], missed_contacts=t["missed_contacts"],
                   contacts_checked=t["contacts_checked"], contact_checks=t["contact_checks"])
        if s in res:
            r = res[s]
            dq = (r["peak_q"] - ref["peak_q"]) / ref["peak_q"]
            row.update(peak_q=r["peak_q"], dq_rel=dq, shear_time_s=r["shear_time_s"],
                       shear_steps=r["shear_steps"],
                       shear_rebuilds_per_1000=1000 * r["rebuilds"] / max(r["shear_steps"], 1),
                       shear_steps_per_s=r["steps_per_s"], error=abs(dq),
                       error_kind="|peak q - peak q(smallest skin)| / peak q (summation-order level)")
            row["missed_contacts"] += r["missed_contacts"]
            row["contacts_checked"] += r["contacts_checked"]
            row["contact_checks"] += r["contact_checks"]
        study.add("skin", s, **row)


def _skin_key(f):
    return ("element_size", DEFAULTS["element_size"]) if _is_default("skin", f) else ("skin", f)


def apply_costs(study: Study, timing: dict) -> None:
    """Cost of every shear = its steps x the interleaved median time per step of its world
    (wall_time_s); the measured single-run time stays in shear_time_s. The rate and time-step
    runs use the default world; the collision rows get wall s per simulated s of the default
    world at their dt fraction."""
    default = timing[("element_size", DEFAULTS["element_size"])]["time_per_step_s"]
    dtc = study.facts.get("packing_dt_critical", math.nan)
    prec = {r["value"]: r for r in _rows(study, "precision")}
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


def run_precision(study: Study, consolidated: dict, workdir, progress) -> None:
    """Knob 4: an f64 and an f32 worker process on the same inputs (made in f64 here): the
    collision ensemble at 0.1 x critical, the biaxial shear of the consolidated sample, and the
    speed on a benchmark packing, timed in alternation (f64, f32, f64, ...; median of each)."""
    cfg = study.config
    seed = study.seeds[0]
    sample = consolidated[seed]
    job = dict(threads=study.threads)
    if cfg.bench_discs:
        from taichidem.studies.bench import packing
        progress(f"precision: benchmark packing of about {cfg.bench_discs} discs")
        job["bench"] = dict(desc=packing(cfg.bench_discs, clumps=True), steps=cfg.bench_steps)
    else:
        job["bench"] = dict(desc=sample.description.with_options(local_damping=0.7), steps=cfg.bench_steps)
    dtc = study.facts.get("collision_dt_critical")
    if dtc is None:
        _, dtc = collision_sweep(cfg.collision_pairs, (0.1,))
    job["collision"] = dict(pairs=cfg.collision_pairs, fraction=0.1, dt_critical=dtc)
    if cfg.precision_biaxial:
        job["biaxial"] = dict(sample=sample, spec=_biaxial_spec(cfg))
    workers = {}
    try:
        for prec in ("f64", "f32"):      # one after the other: their set-up runs do not compete
            progress(f"precision: {prec} worker (collision" + (", biaxial" if cfg.precision_biaxial else "")
                     + ", benchmark)")
            workers[prec] = PrecisionWorker(dict(job, precision=prec), workdir)
            workers[prec].wait_ready()
        progress(f"precision: {cfg.bench_rounds} alternating timing rounds of {cfg.bench_steps} steps")
        for _ in range(cfg.bench_rounds):
            for prec in ("f64", "f32"):
                workers[prec].time_once()
        results = {prec: w.finish() for prec, w in workers.items()}
    finally:
        for w in workers.values():
            w.close()
    speed = {p: r["bench_discs"] * r["bench_steps"] / statistics.median(r["bench_times"])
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
            b, ref_b = results[p]["biaxial"], results["f64"]["biaxial"]
            dq = (b["peak_q"] - ref_b["peak_q"]) / ref_b["peak_q"]
            row.update(peak_q=b["peak_q"], peak_phi=b["peak_phi"], dq_rel=dq,
                       dphi_deg=b["peak_phi"] - ref_b["peak_phi"],
                       eps_v_maxdiff=curve_difference(b["eps_a"], b["eps_v"], ref_b["eps_a"], ref_b["eps_v"]),
                       shear_time_s=b["shear_time_s"], shear_steps=b["shear_steps"], error=abs(dq),
                       error_kind="|peak q - peak q(f64)| / peak q(f64)")
        study.add("precision", p, **row)


def run_study(config: StudyConfig, *, seeds=None, threads=2, workdir, log=print,
              knobs=KNOBS) -> Study:
    """All five knobs (h first: it makes the consolidated samples the others start from)."""
    seeds = tuple(range(1, (seeds or config.seeds) + 1))
    study = Study(config=config, seeds=seeds, threads=threads, log=log)
    t_start = time.perf_counter()

    def progress(msg):
        log(f"[accuracy {time.perf_counter() - t_start:7.1f} s] {msg}")

    study.facts["started"] = time.strftime("%Y-%m-%d %H:%M:%S")
    try:
        consolidated, timing_samples = run_element_size(study, progress)
        default_runs = {}
        for seed in seeds:
            progress(f"default run from the consolidated sample, seed {seed}"
                     + (" (then the packing stability test)" if seed == seeds[0] else ""))
            after = None
            if seed == seeds[0] and "time_step" in knobs:
                def after(run):
                    return packing_stability(run.stepper, config.stability_fractions,
                                             config.stability_steps)
            default_runs[seed] = biaxial(consolidated[seed], _biaxial_spec(config),
                                         check_every=config.check_every, after=after)
        study.facts["default_run"] = {k: v for k, v in default_runs[seeds[0]].items()
                                      if np.isscalar(v)}
        if "strain_rate" in knobs:
            run_strain_rate(study, consolidated, default_runs, progress)
        if "time_step" in knobs:
            run_time_step(study, consolidated, default_runs, progress)
        cases = {("element_size", h): (smp, None) for h, smp in timing_samples.items()}
        # the default world twice: how far two identical worlds timed alike differ (noise floor)
        if config.timing_repeat:
            cases[("repeat", DEFAULTS["element_size"])] = (timing_samples[DEFAULTS["element_size"]], None)
        if "skin" in knobs:
            cases.update({("skin", f): (consolidated[seeds[0]], f) for f in config.skins
                          if not _is_default("skin", f)})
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
            run_skin(study, consolidated, default_runs, timing, progress)
        if "precision" in knobs:
            run_precision(study, consolidated, workdir, progress)
    except KeyboardInterrupt:
        study.facts["interrupted"] = True
    if "timing" in study.facts:
        apply_costs(study, study.facts["timing"])
    else:
        for row in study.rows:
            if np.isfinite(row.get("shear_time_s", math.nan)):
                row["wall_time_s"] = row["shear_time_s"]
                row["cost_kind"] = "measured single-run shear wall time [s]"
    study.facts["wall_time_s"] = time.perf_counter() - t_start
    return study


# =============================================================================================
# output: CSV, Markdown, figures
# =============================================================================================

CSV_COLUMNS = [
    "knob", "value", "default", "reference", "seed", "n_seeds", "test", "error", "error_kind",
    "wall_time_s", "cost_kind",
    "discs", "particles", "discs_per_clump", "sample_discs_per_clump", "area_error",
    "area_error_max", "hole_fraction", "hausdorff_r", "hausdorff_r_max", "mesh_area_error",
    "peak_q", "peak_phi", "eps_a_at_peak", "dq_rel", "dq_rel_std", "abs_dq_rel", "q_scatter_rel", "dphi_deg",
    "eps_v_maxdiff", "inertial_number",
    "dt_fraction", "dt_s", "energy_error", "energy_error_max", "max_overlap_r", "overlap_rel_error",
    "pairs_hit", "stable", "kinetic_ratio", "overlap_growth", "wall_per_sim_s",
    "bench_discs", "disc_steps_per_s", "speedup", "timed_runs", "velocity_diff_rel",
    "skin_m", "steps_per_s", "rebuilds", "rebuilds_per_1000", "rows_per_disc", "contact_checks",
    "contacts_checked", "missed_contacts", "shear_steps_per_s", "shear_rebuilds_per_1000",
    "shear_time_s", "time_per_step_s", "shear_steps", "generation_time_s", "consolidation_time_s",
    "porosity",
]


def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "" if math.isnan(v) else f"{float(v):.6g}"
    return str(v)


def write_csv(study: Study, path) -> Path:
    path = Path(path)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for row in study.rows:
            w.writerow([_fmt(row.get(c, "")) for c in CSV_COLUMNS])
    return path


def _rows(study, knob, **match):
    return [r for r in study.rows if r["knob"] == knob and all(r.get(k) == v for k, v in match.items())]


def _table(header, rows) -> list[str]:
    def cell(x):
        return str(x).replace("|", "\\|")
    out = ["| " + " | ".join(map(cell, header)) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return out


def _pct(x, digits=2):
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.{digits}f} %"


def _g(x, fmt=".3g"):
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def _pm(mean, std):
    return _pct(mean) + ("" if std is None or not np.isfinite(std) else f" ± {100 * std:.2f}")


def machine_info(threads) -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        import taichi
        ti_version = ".".join(str(v) for v in taichi.__version__)
    except Exception:  # pragma: no cover
        ti_version = "?"
    return (f"{cpu}, {os.cpu_count()} logical cores, {threads or 'all'} Taichi threads, "
            f"Python {platform.python_version()}, Taichi {ti_version} (CPU backend), {platform.system()}")


def _resolution(row, scatter, n_seeds) -> str:
    """How a paired mean difference compares with the sample-to-sample scatter and with its own
    standard error (from the spread of the paired differences over seeds)."""
    d = row.get("dq_rel", math.nan)
    if n_seeds < 2 or not np.isfinite(scatter):
        return "; 1 seed: the sample-to-sample scatter is not measured (run --seeds 3)"
    se = row.get("dq_rel_std", math.nan) / math.sqrt(n_seeds)
    txt = f"; sample-to-sample scatter of peak q {_pct(scatter)}, paired difference {_pct(d)} ± {_pct(se)} (s.e.)"
    resolved = np.isfinite(se) and abs(d) >= 2 * se
    if abs(d) < scatter:
        txt += ": the effect is smaller than the scatter between samples"
        txt += (", but the paired comparison (same packings) resolves it" if resolved
                else f", and {n_seeds} seeds do not resolve it (within 2 s.e.)")
    elif resolved:
        txt += ": resolved, and larger than the scatter between samples"
    else:
        txt += f": larger than the scatter, but {n_seeds} seeds do not resolve it (within 2 s.e.)"
    return txt


def default_sentences(study: Study) -> list[str]:
    """The sentences that justify the biaxial app's defaults, from the measured rows. Costs are
    shear costs (shear steps x interleaved median time per step) of the study sample."""
    out = []
    cfg = study.config
    n_seeds = len(study.seeds)
    scatter = study.facts.get("q_scatter_rel", math.nan)
    agg = {r["value"]: r for r in _rows(study, "element_size", seed="all")}
    d = agg.get(DEFAULTS["element_size"])
    if d:
        h_ref = min(agg)
        out.append(
            f"**Element size h = {1e3 * DEFAULTS['element_size']:g} mm** costs {d['wall_time_s']:.1f} s per "
            f"biaxial shear of the study sample ({1e3 * d['time_per_step_s']:.3f} ms per step, "
            f"{d['discs_per_clump']:.1f} discs per clump) against {agg[h_ref]['wall_time_s']:.1f} s at the finest "
            f"h = {1e3 * h_ref:g} mm, and its peak q is within {_pct(abs(d['dq_rel']))} (peak phi within "
            f"{abs(d['dphi_deg']):.2f} deg) of h = {1e3 * h_ref:g} mm (same packings re-meshed, mean over "
            f"{n_seeds} seed(s){_resolution(d, scatter, n_seeds)}). Its clump outline differs from the polygon "
            f"by {_pct(d['area_error'], 1)} of the area (Hausdorff distance {_pct(d['hausdorff_r'], 1)} of r), "
            f"against {_pct(agg[h_ref]['area_error'], 1)} ({_pct(agg[h_ref]['hausdorff_r'], 1)} of r) at "
            f"h = {1e3 * h_ref:g} mm.")
        finer = sorted(agg)[1] if len(agg) > 2 else None
        if finer is not None and finer != DEFAULTS["element_size"] \
                and abs(agg[finer]["dq_rel"]) > 0.5 * abs(d["dq_rel"]):
            out[-1] += (f" Convergence is not shown: h = {1e3 * finer:g} mm already differs from "
                        f"h = {1e3 * h_ref:g} mm by {_pct(agg[finer]['dq_rel'])}, so these are differences "
                        f"from the finest h tried, not from a converged answer.")
    coll = {r["value"]: r for r in _rows(study, "time_step", test="collision")}
    bia = {r["value"]: r for r in _rows(study, "time_step", test="biaxial")}
    pack = {r["value"]: r for r in _rows(study, "time_step", test="packing")}
    d = bia.get(DEFAULTS["time_step"])
    if d:
        s_ref = min(bia)
        text = (f"**Time step {DEFAULTS['time_step']:g} x critical** costs {d['wall_per_sim_s']:.0f} s of "
                f"wall time per simulated second of the study sample ({d['wall_time_s']:.1f} s per shear, "
                f"against {bia[s_ref]['wall_time_s']:.1f} s at {s_ref:g} x critical) and its peak q is within "
                f"{_pct(abs(d['dq_rel']))} of {s_ref:g} x critical")
        c = coll.get(DEFAULTS["time_step"])
        if c:
            text += (f"; in the undamped collision test it keeps the energy to {_pct(c['energy_error'], 2)} "
                     f"(mean; worst pair {_pct(c['energy_error_max'], 2)}; analytic: exactly conserved) and "
                     f"the largest overlap within {_pct(c['overlap_rel_error'], 2)} of the "
                     f"dt = {min(coll):g} x critical answer")
        text += ". "
        unstable_c = [f for f, r in sorted(coll.items()) if not r["stable"]]
        unstable_p = [f for f, r in sorted(pack.items()) if not r["stable"]]
        if unstable_c:
            text += f"The collision energy error passes {UNSTABLE_ENERGY:.0%} from {unstable_c[0]:g} x critical"
        elif coll:
            text += f"No collision run up to {max(coll):g} x critical passed {UNSTABLE_ENERGY:.0%} energy error"
        if pack:
            if unstable_p:
                stable_below = [f for f, r in sorted(pack.items()) if r["stable"] and f < unstable_p[0]]
                text += (f"; the dense packing (friction, local damping 0.7) is stable up to "
                         f"{max(stable_below, default=0):g} and unstable from {unstable_p[0]:g} x critical")
            else:
                text += f"; the dense packing stays stable up to {max(pack):g} x critical"
        first_bad = min(unstable_p[:1] + unstable_c[:1], default=math.nan)
        if np.isfinite(first_bad):
            text += f": the default keeps a factor {first_bad / DEFAULTS['time_step']:.1f} from the first failure"
        out.append(text + ".")
    agg = {r["value"]: r for r in _rows(study, "strain_rate", seed="all")}
    d = agg.get(DEFAULTS["strain_rate"])
    if d:
        r_ref = min(agg)
        out.append(
            f"**Strain rate {DEFAULTS['strain_rate']:g} /s** costs {d['wall_time_s']:.1f} s per shear to "
            f"{100 * cfg.max_strain:g} % (the slowest, {r_ref:g} /s, {agg[r_ref]['wall_time_s']:.1f} s; cost "
            f"is inversely proportional to the rate) and its peak q is within {_pct(abs(d['dq_rel']))} and "
            f"its eps_v curve within {100 * d['eps_v_maxdiff']:.3f} % (absolute strain) of {r_ref:g} /s, at "
            f"inertial number I = {d['inertial_number']:.1e} (same consolidated samples, mean over "
            f"{n_seeds} seed(s){_resolution(d, scatter, n_seeds)}).")
    prec = {r["value"]: r for r in _rows(study, "precision")}
    if "f64" in prec and "f32" in prec:
        a, b = prec["f64"], prec["f32"]
        out.append(
            f"**Precision f64** runs at {a['disc_steps_per_s']:.3g} disc-steps/s on the benchmark packing "
            f"({a['bench_discs']} discs; median of {a['timed_runs']} interleaved runs) against "
            f"{b['disc_steps_per_s']:.3g} for f32 ({b['speedup']:.2f} x the f64 speed); "
            f"f32 changes peak q by {_pct(b.get('dq_rel', math.nan))}, and its collision energy error is "
            f"{_pct(b['energy_error'], 3)} against {_pct(a['energy_error'], 3)} in f64 (post-collision velocities "
            f"differ by {_pct(b['velocity_diff_rel'], 3)} of the largest).")
    skin = {r["value"]: r for r in _rows(study, "skin")}
    if DEFAULTS["skin"] in skin:
        d = skin[DEFAULTS["skin"]]
        fastest = max(skin.values(), key=lambda r: r["steps_per_s"])
        missed = sum(r["missed_contacts"] for r in skin.values())
        checked = sum(r["contacts_checked"] for r in skin.values())
        slowest = min(skin.values(), key=lambda r: r["steps_per_s"])
        noise = study.facts.get("timing_noise", math.nan)
        text = (f"**Skin {DEFAULTS['skin']:g} r_max** runs {d['steps_per_s']:.0f} steps/s on the study sample "
                f"under compression ({d['rebuilds_per_1000']:.1f} rebuilds per 1000 steps; median of "
                f"{d['timed_runs']} interleaved runs), {d['steps_per_s'] / fastest['steps_per_s']:.0%} of the "
                f"fastest skin tried ({fastest['value']:g} r_max, {fastest['steps_per_s']:.0f} steps/s)")
        spread = fastest["steps_per_s"] / slowest["steps_per_s"] - 1
        if np.isfinite(noise):
            text += (f"; the skins span {_pct(spread, 0)} in speed against a timing noise of {_pct(noise, 1)}"
                     + (" (not resolved)" if spread <= noise else ""))
        text += (f"; every skin finds the same contacts: {missed} missed of {checked} touching pairs "
                 f"checked against brute force")
        dqs = [abs(r["dq_rel"]) for r in skin.values() if np.isfinite(r.get("dq_rel", math.nan))]
        if len(dqs) > 1:
            text += (f", and peak q varies between skins by at most {_pct(max(dqs), 3)} (the level at which a "
                     f"change in summation order alone moves the result: a floor for every other comparison)")
        out.append(text + ".")
    return out


def write_markdown(study: Study, path, *, command: str, figures=()) -> Path:
    cfg = study.config
    f = study.facts
    L = ["# Accuracy against time: the price of each digit",
         "",
         f"Output of `{command}` ({cfg.name} configuration), started {f.get('started', '?')}, "
         f"total wall time {f.get('wall_time_s', math.nan):.0f} s"
         + (" (**interrupted**: partial results)" if f.get("interrupted") else "") + ".",
         f"Machine: {machine_info(study.threads)}.",
         "",
         f"Study sample: random {cfg.edges}-gon clumps (circumscribed diameter 10-20 mm), "
         f"{1e3 * cfg.width:g} x {1e3 * cfg.height:g} mm box at porosity 0.17, consolidated to 0.8 MPa and "
         f"sheared to eps_a = {100 * cfg.max_strain:g} % (history row every {100 * cfg.record_strain:g} %); "
         f"seeds {', '.join(map(str, study.seeds))}. Defaults (the biaxial app's): h = 3 mm, dt = 0.5 x "
         f"critical, 0.5 /s, f64, skin 0.2 r_max; every knob is varied alone from them.",
         "",
         "Cost. The machine is shared with other jobs, so a single run's wall time can be off by a "
         "factor 2. Every cost below is therefore *shear steps x time per step*, the time per step "
         f"being the median of {cfg.timing_rounds} interleaved runs of {cfg.timing_steps} steps of each "
         "world (every h and every skin, platens closing at 0.5 /s); the rate and time-step runs share "
         "the default world. The measured single-run times are in the CSV (shear_time_s)."
         + (f" Timing noise: the default world, built twice and timed alike, gave times per step "
            f"{_pct(f['timing_noise'], 1)} apart; smaller speed differences are not resolved."
            if np.isfinite(f.get("timing_noise", math.nan)) else ""),
         ""]
    dr = f.get("default_run")
    if dr:
        L += [f"The default run (seed {study.seeds[0]}): {dr['particles']} particles, {dr['discs']} discs, "
              f"dt = {dr['dt_s']:.3g} s, {dr['shear_steps']} shear steps, peak q = {dr['peak_q'] / 1e6:.3f} MPa, "
              f"peak phi = {dr['peak_phi']:.2f} deg, inertial number {dr['inertial_number']:.1e}.", ""]
    L += ["## What the defaults cost and buy", ""]
    L += [f"- {s}" for s in default_sentences(study)]
    L += ["", "## Summary: error against cost, every knob", "",
          "Error: each knob's main error against its reference (the reference row has error 0); "
          "cost: one biaxial shear of the study sample.", ""]
    rows = []
    for knob in KNOBS:
        for r in study.rows:
            if r["knob"] != knob or "error" not in r or r.get("test") == "collision" \
                    or (knob in ("element_size", "strain_rate") and r["seed"] != "all"):
                continue
            rows.append([KNOB_TITLES[knob], _value(knob, r["value"]) + (" **(default)**" if r["default"] else "")
                         + (" (ref.)" if r.get("reference") else ""),
                         _pct(r["error"], 3), _g(r.get("wall_time_s", math.nan)), r.get("error_kind", "")])
    L += _table(["knob", "setting", "error", "cost [s]", "error measured as"], rows)
    L += ["", "![error against cost](accuracy.png)", ""]
    L += _knob_sections(study)
    for extra in figures[1:]:
        L += [f"![{Path(extra).stem}]({Path(extra).name})", ""]
    Path(path).write_text("\n".join(L) + "\n")
    return Path(path)


def _value(knob, v):
    if knob == "element_size":
        return f"h = {1e3 * v:g} mm"
    if knob == "time_step":
        return f"{v:g} x dt_crit"
    if knob == "strain_rate":
        return f"{v:g} /s"
    if knob == "skin":
        return f"{v:g} r_max"
    return str(v)


def _knob_sections(study: Study) -> list[str]:
    L = []
    n_seeds = len(study.seeds)
    scatter = study.facts.get("q_scatter_rel", math.nan)
    agg = _rows(study, "element_size", seed="all")
    if agg:
        L += ["## 1. Element size h", "",
              "Shape error: over a fixed set of random 4-, 6- and 8-gons (10-20 mm), the clump's union of "
              "discs against the true polygon (area of the symmetric difference / polygon area, mean and "
              "max; Hausdorff distance / circumscribed radius r, mean and max). Part of the area error is "
              "the gaps the equal-area discs enclose inside the polygon, which do not vanish as h falls "
              "(a property of the paper's construction, not of the mesh). The mesh itself tiles the "
              "polygon exactly (mesh area error column: elements against polygon). Mechanics: per seed, "
              "one sample made at h = 3 mm, then its packing re-meshed at every h (same polygons at the "
              "same poses, clumps shrunk to 0.9 and grown back with friction off, settled), consolidated "
              "and sheared; peak q and phi against the finest h of the same seed (mean ± std over "
              f"{n_seeds} seed(s)); "
              + (f"sample-to-sample scatter of peak q (std over seeds, pooled over h): {_pct(scatter)}."
                 if np.isfinite(scatter) else "one seed: the scatter is not measured."), ""]
        L += _table(["h [mm]", "discs/clump (shape set)", "discs/clump (sample)", "area error", "area error max",
                     "of which enclosed gaps", "Hausdorff/r", "Hausdorff/r max", "mesh area error", "peak q [MPa]", "d peak q", "d peak phi [deg]",
                     "max |d eps_v|", "porosity (consolidated)", "time/step [ms]", "cost [s]", "measured [s]"],
                    [[f"{1e3 * r['value']:g}" + (" *" if r["default"] else ""), f"{r['discs_per_clump']:.1f}",
                      f"{r['sample_discs_per_clump']:.1f}", _pct(r["area_error"]), _pct(r["area_error_max"]),
                      _pct(r["hole_fraction"]), _pct(r["hausdorff_r"]), _pct(r["hausdorff_r_max"]), f"{r['mesh_area_error']:.1e}",
                      f"{r['peak_q'] / 1e6:.3f}", _pm(r["dq_rel"], r["dq_rel_std"]), f"{r['dphi_deg']:+.2f}",
                      f"{100 * r['eps_v_maxdiff']:.3f} %", f"{r['porosity']:.4f}", f"{1e3 * r['time_per_step_s']:.3f}",
                      _g(r.get("wall_time_s", math.nan)), f"{r['shear_time_s']:.1f}"] for r in agg])
        L += [""]
    coll = _rows(study, "time_step", test="collision")
    if coll:
        f = study.facts
        L += ["## 2. Time step", "",
              f"Collision test: {f.get('collision_pairs')} off-centre collisions of two hexagon clumps "
              f"(15 mm, h = 3 mm, 2 m/s closing speed), frictionless and undamped; dt as a fraction of the "
              f"engine's critical-step estimate met during the contacts ({f.get('collision_dt_critical', 0):.3g} s). "
              f"Energy error = |E_after - E_before| / E_before per pair, mean and max (analytic reference: 0); "
              f"largest overlap against the smallest dt. Wall time per simulated second of the study sample: "
              f"its time per step / (fraction x its critical step, {f.get('packing_dt_critical', 0):.3g} s). "
              f"Fails: energy error > {UNSTABLE_ENERGY:.0%} or non-finite.", ""]
        L += _table(["dt / dt_crit", "energy error (mean)", "energy error (max)", "max overlap / r",
                     "overlap vs finest", "energy within 10 %", "wall s per simulated s"],
                    [[f"{r['value']:g}" + (" *" if r["default"] else ""), _pct(r["energy_error"], 4),
                      _pct(r["energy_error_max"], 4), _g(r["max_overlap_r"]), _pct(r["overlap_rel_error"], 3),
                      _fmt(r["stable"]), f"{r['wall_per_sim_s']:.0f}"] for r in coll])
        pack = _rows(study, "time_step", test="packing")
        if pack:
            L += ["", "Stability: the study packing at the end of the default shear (seed "
                  f"{study.seeds[0]}; friction 0.5, local damping 0.7, walls stopped), "
                  f"{study.config.stability_steps} steps at each dt from that state (critical step there "
                  f"{study.facts.get('packing_dt_critical', 0):.3g} s); unstable when the kinetic energy exceeds "
                  f"{UNSTABLE_KINETIC:g} x the initial elastic energy or anything is non-finite.", ""]
            L += _table(["dt / dt_crit", "stable", "kinetic / initial elastic", "largest overlap growth"],
                        [[f"{r['value']:g}", _fmt(r["stable"]), _g(r["kinetic_ratio"]), _g(r["overlap_growth"])]
                         for r in pack])
        bia = _rows(study, "time_step", test="biaxial")
        if bia:
            L += ["", "Biaxial shear of the consolidated sample (seed "
                  f"{study.seeds[0]}) at each safety factor, against the smallest:", ""]
            L += _table(["safety", "dt [s]", "peak q [MPa]", "d peak q", "max |d eps_v|", "cost [s]",
                         "measured [s]", "wall s per simulated s"],
                        [[f"{r['value']:g}" + (" *" if r["default"] else ""), f"{r['dt_s']:.3g}",
                          f"{r['peak_q'] / 1e6:.3f}", _pct(r["dq_rel"]), f"{100 * r['eps_v_maxdiff']:.3f} %",
                          _g(r.get("wall_time_s", math.nan)), f"{r['shear_time_s']:.1f}",
                          _g(r.get("wall_per_sim_s", math.nan), ".0f")] for r in bia])
        L += [""]
    agg = _rows(study, "strain_rate", seed="all")
    if agg:
        L += ["## 3. Axial strain rate", "",
              f"The consolidated sample of each seed sheared at each rate; against the slowest rate "
              f"(mean ± std over {n_seeds} seed(s) of the paired differences). I: the largest inertial "
              f"number of the shear (docs/physics.md).", ""]
        L += _table(["rate [1/s]", "peak q [MPa]", "d peak q", "d peak phi [deg]", "max |d eps_v|", "I",
                     "shear steps", "cost [s]", "measured [s]"],
                    [[f"{r['value']:g}" + (" *" if r["default"] else ""), f"{r['peak_q'] / 1e6:.3f}",
                      _pm(r["dq_rel"], r["dq_rel_std"]), f"{r['dphi_deg']:+.2f}",
                      f"{100 * r['eps_v_maxdiff']:.3f} %", f"{r['inertial_number']:.1e}",
                      f"{r['shear_steps']:.0f}", _g(r.get("wall_time_s", math.nan)),
                      f"{r['shear_time_s']:.1f}"] for r in agg])
        L += [""]
    prec = _rows(study, "precision")
    if prec:
        L += ["## 4. Precision", "",
              "Each precision in its own process on the same inputs (made in f64): speed on the benchmark "
              "packing (median of every timed run, rounds interleaved f64, f32, f64, ...), the collision "
              "ensemble at 0.1 x critical, and the biaxial shear of the same consolidated sample.", ""]
        L += _table(["precision", "bench discs", "disc-steps/s", "speed vs f64", "timed runs",
                     "collision energy error", "velocity difference", "peak q [MPa]", "d peak q",
                     "max |d eps_v|", "measured shear [s]"],
                    [[r["value"] + (" *" if r["default"] else ""), str(r["bench_discs"]),
                      f"{r['disc_steps_per_s']:.3g}", f"{r['speedup']:.2f}", str(r["timed_runs"]),
                      _pct(r["energy_error"], 4), _pct(r["velocity_diff_rel"], 4),
                      _g(r.get("peak_q", math.nan) / 1e6, ".3f"), _pct(r.get("dq_rel", math.nan)),
                      _pct(r.get("eps_v_maxdiff", math.nan), 3), _g(r.get("shear_time_s", math.nan), ".1f")]
                     for r in prec])
        L += [""]
    skin = _rows(study, "skin")
    if skin:
        cfg = study.config
        L += ["## 5. Neighbour-list skin", "",
              f"Speed: one stepper per skin (x the largest disc radius) on the consolidated sample (seed "
              f"{study.seeds[0]}), platens closing at {DEFAULTS['strain_rate']:g} /s, lateral walls fixed, "
              f"{cfg.timing_steps} steps from the same state, {cfg.timing_rounds} interleaved round(s) "
              "together with the element-size worlds, median. "
              "Contacts: after each timed run"
              + (f", and in the biaxial shear with each skin at every {cfg.check_every}th history row and at "
                 "the end" if cfg.skin_biaxial else "")
              + ", the list's contact set against a brute-force all-pairs search on the same state (check "
              "time excluded from the wall time). d peak q: the biaxial shear against the smallest skin.", ""]
        L += _table(["skin / r_max", "steps/s", "rebuilds / 1000 steps", "list rows / disc", "checks",
                     "touching pairs checked", "missed", "shear steps/s (single run)", "peak q [MPa]",
                     "d peak q"],
                    [[f"{r['value']:g}" + (" *" if r["default"] else ""), f"{r['steps_per_s']:.0f}",
                      f"{r['rebuilds_per_1000']:.2f}", f"{r['rows_per_disc']:.1f}", str(r["contact_checks"]),
                      str(r["contacts_checked"]), str(r["missed_contacts"]),
                      _g(r.get("shear_steps_per_s", math.nan), ".0f"),
                      _g(r.get("peak_q", math.nan) / 1e6, ".3f"), _pct(r.get("dq_rel", math.nan), 3)]
                     for r in skin])
        L += [""]
    return L


KNOB_STYLE = {"element_size": ("#c0392b", "o"), "time_step": ("#2980b9", "s"),
              "strain_rate": ("#27ae60", "^"), "precision": ("#8e44ad", "D"), "skin": ("#7f8c8d", "v")}


def write_figures(study: Study, out_dir) -> list[Path]:
    """accuracy.png (every knob: error against wall time, log axes, defaults starred) and
    accuracy_knobs.png (each knob's own measures)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    floor = 1e-5
    fig, ax = plt.subplots(figsize=(8.2, 4.6))
    for knob in KNOBS:
        pts = [r for r in study.rows if r["knob"] == knob and "error" in r and r.get("test") != "collision"
               and not (knob in ("element_size", "strain_rate") and r["seed"] != "all")
               and np.isfinite(r.get("wall_time_s", math.nan))]
        if not pts:
            continue
        pts.sort(key=lambda r: r["wall_time_s"])
        color, marker = KNOB_STYLE[knob]
        x = np.array([r["wall_time_s"] for r in pts])
        y = np.array([max(r["error"], floor) for r in pts])
        ax.plot(x, y, marker=marker, color=color, label=KNOB_TITLES[knob], lw=1.3, ms=5)
        for r, xi, yi in zip(pts, x, y):
            ax.annotate(_short(knob, r["value"]), (xi, yi), textcoords="offset points", xytext=(3, 3),
                        fontsize=6, color=color)
            if r["default"]:
                ax.plot([xi], [yi], marker="*", ms=15, mfc="none", mec="k", mew=1.0, zorder=5)
    sc = study.facts.get("q_scatter_rel", math.nan)
    if np.isfinite(sc):
        ax.axhline(sc, color="k", ls="--", lw=0.8, label=f"sample-to-sample scatter\n({len(study.seeds)} seeds)")
    ax.axhline(floor, color="0.6", lw=0.6, ls=":", label=f"reference setting\n(error 0, drawn at {floor:g})")
    ax.plot([], [], "*", ms=12, mfc="none", mec="k", label="default")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cost of one biaxial shear of the study sample [s]\n(shear steps x interleaved median time per step)")
    ax.set_ylabel("relative error of peak q\nagainst the knob's reference")
    ax.set_title(f"taichidem accuracy study ({study.config.name}): peak q error against cost, one curve per knob",
                 fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    main = out_dir / "accuracy.png"
    fig.savefig(main, dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.6))
    axes = axes.ravel()
    # (a) shape error against time per step
    ax = axes[0]
    agg = sorted(_rows(study, "element_size", seed="all"), key=lambda r: r["time_per_step_s"])
    if agg:
        t = [1e3 * r["time_per_step_s"] for r in agg]
        for key, lab, m in (("area_error", "area error |P xor U|/|P|", "o"),
                            ("hausdorff_r", "Hausdorff / r", "s"), ("abs_dq_rel", "|d peak q| (vs finest)", "^")):
            ax.plot(t, [max(r[key], floor) for r in agg], marker=m, label=lab)
        for r, ti in zip(agg, t):
            ax.annotate(f"{1e3 * r['value']:g} mm", (ti, max(r["area_error"], floor)), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
            if r["default"]:
                for key in ("area_error", "hausdorff_r", "abs_dq_rel"):
                    ax.plot([ti], [max(r[key], floor)], "k*", ms=12, mfc="none")
    ax.set(xscale="log", yscale="log", xlabel="time per step [ms]", ylabel="error",
           title="1. element size h: shape and peak q")
    ax.legend(fontsize=7)
    # (b) collision energy error against wall time per simulated second
    ax = axes[1]
    coll = _rows(study, "time_step", test="collision")
    if coll:
        x = [r["wall_per_sim_s"] for r in coll]
        ax.plot(x, [min(max(r["energy_error"], floor), 1e2) for r in coll], "o-", color="#2980b9",
                label="collision energy error")
        ax.plot(x, [min(max(r["overlap_rel_error"], floor), 1e2) for r in coll], "s--", color="#e67e22",
                label="largest overlap vs finest dt")
        for r, xi in zip(coll, x):
            yi = min(max(r["energy_error"], floor), 1e2)
            ax.annotate(f"{r['value']:g}", (xi, yi), fontsize=7, xytext=(3, 3), textcoords="offset points")
            if not r["stable"]:
                ax.plot([xi], [yi], "rx", ms=10)
            if r["default"]:
                ax.plot([xi], [yi], "k*", ms=12, mfc="none")
    ax.set(xscale="log", yscale="log", xlabel="wall s per simulated s (study sample)",
           ylabel="relative error", title="2. time step (x critical; red x = unstable)")
    ax.legend(fontsize=7)
    # (c) strain rate: eps_v curve difference and peak q against shear time
    ax = axes[2]
    agg = sorted(_rows(study, "strain_rate", seed="all"), key=lambda r: r.get("wall_time_s", math.nan))
    if agg:
        x = [r.get("wall_time_s", math.nan) for r in agg]
        ax.plot(x, [max(r["eps_v_maxdiff"], floor) for r in agg], "o-", label="max |d eps_v| (absolute)")
        ax.plot(x, [max(r["abs_dq_rel"], floor) for r in agg], "^-", label="|d peak q| / peak q")
        ax.plot(x, [r["inertial_number"] for r in agg], "s:", label="inertial number I")
        for r, xi in zip(agg, x):
            ax.annotate(f"{r['value']:g}/s", (xi, max(r["eps_v_maxdiff"], floor)), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
            if r["default"]:
                ax.plot([xi], [max(r["eps_v_maxdiff"], floor)], "k*", ms=12, mfc="none")
    ax.set(xscale="log", yscale="log", xlabel="shear cost [s]", ylabel="error / I",
           title="3. strain rate (vs slowest)")
    ax.legend(fontsize=7)
    # (d) precision
    ax = axes[3]
    prec = _rows(study, "precision")
    if prec:
        x = [1e9 / r["disc_steps_per_s"] for r in prec]
        for key, lab, m in (("energy_error", "collision energy error", "o"),
                            ("abs_dq", "|d peak q| vs f64", "^")):
            ys = [max(abs(r.get("dq_rel", math.nan)) if key == "abs_dq" else r[key], floor) for r in prec]
            if not np.all(np.isfinite(ys)):
                continue
            ax.plot(x, ys, m, ms=8, label=lab)
            for r, xi, yi in zip(prec, x, ys):
                ax.annotate(r["value"], (xi, yi), fontsize=7, xytext=(4, 3), textcoords="offset points")
                if r["default"]:
                    ax.plot([xi], [yi], "k*", ms=12, mfc="none")
    ax.set(yscale="log", xlabel="ns per disc-step (benchmark packing)", ylabel="error",
           title="4. precision f64 / f32")
    if prec:
        lo, hi = min(x), max(x)
        ax.set_xlim(lo - 0.3 * (hi - lo + 1e-3), hi + 0.3 * (hi - lo + 1e-3))
    ax.legend(fontsize=7)
    # (e) skin: speed and rebuilds
    ax = axes[4]
    skin = _rows(study, "skin")
    if skin:
        x = [r["value"] for r in skin]
        ax.plot(x, [r["steps_per_s"] for r in skin], "o-", color="#7f8c8d", label="steps/s")
        for r in skin:
            if r["default"]:
                ax.plot([r["value"]], [r["steps_per_s"]], "k*", ms=12, mfc="none")
        ax2 = ax.twinx()
        ax2.plot(x, [r["rebuilds_per_1000"] for r in skin], "s--", color="#e67e22", label="rebuilds / 1000 steps")
        ax2.set_ylabel("rebuilds per 1000 steps", color="#e67e22")
        if all(r["rebuilds_per_1000"] > 0 for r in skin):
            ax2.set_yscale("log")
        missed = sum(r["missed_contacts"] for r in skin)
        checked = sum(r["contacts_checked"] for r in skin)
        ax.text(0.03, 0.04, f"missed contacts: {missed} of {checked} checked", transform=ax.transAxes, fontsize=8)
    ax.set(xscale="log", xlabel="skin / r_max", ylabel="steps/s", title="5. neighbour skin")
    # (f) eps_v and q curves per strain rate (first seed)
    ax = axes[5]
    curves = study.curves.get("strain_rate", {})
    for k, (rate, (ea, q, ev)) in enumerate(sorted(curves.items())):
        c = plt.cm.viridis(k / max(1, len(curves) - 1))
        ax.plot(100 * ea, 100 * ev, color=c, label=f"{rate:g} /s")
    ax.set(xlabel="eps_a [%]", ylabel="eps_v [%] (+ contraction)",
           title=f"eps_v(eps_a) per strain rate (seed {study.seeds[0]})")
    if curves:
        ax.legend(fontsize=7)
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter
    for a in axes:
        a.grid(alpha=0.3, which="both")
        for axis, (lo, hi) in ((a.xaxis, a.get_xlim()), (a.yaxis, a.get_ylim())):
            if axis.get_scale() != "log":
                continue
            if lo > 0 and hi / lo < 10:      # within one decade: label a few minor ticks
                axis.set_minor_locator(LogLocator(subs=(2.0, 3.0, 5.0)))
                axis.set_minor_formatter(FormatStrFormatter("%g"))
            else:
                axis.set_minor_formatter(NullFormatter())
    fig.tight_layout()
    knobs = out_dir / "accuracy_knobs.png"
    fig.savefig(knobs, dpi=80)
    plt.close(fig)
    return [main, knobs]


def _short(knob, v):
    if knob == "element_size":
        return f"{1e3 * v:g}mm"
    if knob == "strain_rate":
        return f"{v:g}/s"
    if knob == "precision":
        return v
    return f"{v:g}"


def _worker_main(argv) -> int:
    job_path, out_path = argv
    with open(job_path, "rb") as f:
        job = pickle.load(f)

    def reply(text):
        sys.stdout.write(f"@@{text}\n")
        sys.stdout.flush()

    result = precision_worker(job, commands=sys.stdin, reply=reply)
    with open(out_path, "wb") as f:
        pickle.dump(result, f)
    return 0


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
