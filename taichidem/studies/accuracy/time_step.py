"""Knob 2 of the accuracy study: the time step.

Owns: ``run_time_step`` (the collision ensemble, the packing stability test
``packing_stability`` and the shears at each safety), the damped collisions
(``damped_collision_description``, ``damped_collision_sweep``, ``error_order``,
``damped_collision_rows``) and ``run_damped_study`` (the damped collisions alone).

Time step as a fraction of the critical step (``Simulation.critical_dt``, the engine's own
estimate). An ensemble of frictionless, undamped hexagon-clump collisions (off-centre, so the
clumps spin up): kinetic energy after against before (analytic reference: exact conservation),
largest overlap against the finest step; the dense study packing (end of the default shear, the
app's friction and damping) run at fractions up to 3 (stable or not); the biaxial shear at
safety 0.25..1 (peak q against the smallest safety). With damped contacts (2c,
``damped_collision_sweep``): head-on collisions of two equal discs of restitution e = 0.9, 0.5,
0.1 at dt = t_c / N for N steps per contact and at the engine's default step, each over several
start phases (the contact beginning at k / phases into a step): |e_measured / e - 1| largest and
mean (analytic reference: e itself), against the engine's expected largest error (0.12 + 24
zeta^2) / N^2 (``diagnostics.restitution_error``); cost: N.
"""
from __future__ import annotations

import math
import time

import numpy as np

from taichidem.engine import diagnostics
from taichidem.engine.errors import SimulationError
from taichidem.sample.clumps import disc_clump
from taichidem.scene.materials import Material
from taichidem.studies.accuracy.config import (
    COLLISION_GAP,
    COLLISION_SPEED,
    DAMPED_DIAMETER,
    DEFAULTS,
    UNSTABLE_ENERGY,
    UNSTABLE_KINETIC,
    Study,
    StudyConfig,
)
from taichidem.studies.accuracy.metrics import (
    curve_difference,
)
from taichidem.studies.accuracy.rows import failed_shears, record_peaks, shear_key, shear_of
from taichidem.studies.accuracy.runs import CollisionEnsemble, add_pair, collision_builder, collision_sweep


def damped_collision_description(restitution: float, pairs: int):
    """``pairs`` head-on collisions of two equal discs (DAMPED_DIAMETER; kn 1e8, frictionless,
    material restitution e), in the layout of ``collision_description``: COLLISION_GAP apart,
    closing at 2 x COLLISION_SPEED; ``CollisionEnsemble.run``'s ``shift`` sets each pair's start
    phase."""
    mat = Material(density=2650.0, kn=1e8, ks=1e8, friction=0.0, restitution=restitution)
    builder, centres = collision_builder(pairs, mat)
    disc = disc_clump(0.5 * DAMPED_DIAMETER)
    for c in centres:
        add_pair(builder, c, disc, disc, DAMPED_DIAMETER + COLLISION_GAP)
    return builder.finalize()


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


def packing_stability(sim, fractions, steps: int) -> tuple[list[dict], float]:
    """Run the packing of ``sim`` (as it stands: dense, loaded, with the damping of its
    scene) ``steps`` steps from its current state at dt = fraction x its critical step (engine
    estimate on that state), for each fraction from the same state (shear springs reset).
    Unstable: non-finite (the step's own check stops the run, ``SimulationError``, or the
    energy is), or kinetic energy (checked every 100 steps) above UNSTABLE_KINETIC x the
    initial elastic energy. Returns (runs, critical step [s])."""
    world = sim.world
    start = {k: v for k, v in world.state().items() if k in world.STATE_FIELDS}
    start["wall_velocity"] = np.zeros(4)
    dtc = sim.critical_dt()
    out = []
    for f in fractions:
        sim.reset()  # no shear springs carried over from the last fraction
        world.set_state(start)
        sim.rebuild()
        e0 = sim.energy()
        ov0 = float(sim.contacts().overlap.max())
        sim.dt = f * dtc
        ok = True
        ratio = 0.0
        t0 = time.perf_counter()
        for _ in range(max(1, steps // 100)):
            try:
                sim.run(100)
            except SimulationError:   # the step's own check: a pose turned non-finite
                ok = False
                break
            with np.errstate(all="ignore"):
                kinetic = sim.energy().kinetic
            if not np.isfinite(kinetic):
                ok = False
                break
            ratio = max(ratio, kinetic / max(e0.elastic, 1e-300))
        wall = time.perf_counter() - t0
        if not ok:
            ratio = math.inf
        with np.errstate(all="ignore"):
            ov1 = float(sim.contacts().overlap.max()) if ok else math.inf
        out.append(dict(fraction=f, dt_s=f * dtc, stable=bool(ok and ratio < UNSTABLE_KINETIC),
                        kinetic_ratio=ratio, overlap_growth=ov1 / ov0, wall_s=wall))
    return out, dtc


def run_time_step(study: Study, res: dict, progress) -> None:
    """Knob 2: the collision ensemble (run here), the packing stability (from the first seed's
    default run) and the biaxial shears at every safety (rows: the first seed; every seed's
    peak q to ``study.facts["peak_q"]``)."""
    cfg = study.config
    progress("time_step: collision ensemble")
    runs, dtc = collision_sweep(cfg.collision_pairs, cfg.dt_fractions)
    ref = runs[0]
    seed = study.seeds[0]
    default = shear_of(res, "time_step", DEFAULTS["time_step"], seed)
    stab, dtc_pack = default["after"] if default is not None else ([], math.nan)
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
    found = {s: {seed_: shear_of(res, "time_step", s, seed_) for seed_ in study.seeds} for s in safeties}
    record_peaks(study, "time_step",
                  {s: {k: r for k, r in by.items() if r is not None} for s, by in found.items()})
    failed = failed_shears(res)
    res_b = {s: found[s][seed] for s in safeties}
    ref_b = res_b[safeties[0]]
    for s in safeties:
        r = res_b[s]
        if r is None or ref_b is None:   # the run guard stopped it (or its reference): unstable
            why = failed.get(shear_key("time_step", s, seed), "")
            study.add("time_step", s, seed=seed, test="biaxial", reference=s == safeties[0], dt_fraction=s,
                      stable=False, failed=why)
            continue
        dq = (r["peak_q"] - ref_b["peak_q"]) / ref_b["peak_q"]
        study.add("time_step", s, seed=seed, test="biaxial", reference=s == safeties[0],
                  dt_fraction=s, dt_s=r["dt_s"], peak_q=r["peak_q"], peak_phi=r["peak_phi"],
                  dq_rel=dq, dphi_deg=r["peak_phi"] - ref_b["peak_phi"],
                  eps_v_maxdiff=curve_difference(r["eps_a"], r["eps_v"], ref_b["eps_a"], ref_b["eps_v"]),
                  shear_time_s=r["shear_time_s"], shear_steps=r["shear_steps"], sim_time_s=r["sim_time_s"],
                  error=abs(dq), error_kind="|peak q - peak q(safety_min)| / peak q(safety_min)")
