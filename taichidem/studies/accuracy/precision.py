"""Knob 4 of the accuracy study: precision f64 / f32.

Owns: the precision worker (``precision_start``, ``precision_time``: one spawned process per
precision, Taichi starts once per process) and ``run_precision``.

Precision f64 / f32. One worker process per precision on the same (f64-made) inputs: the
collision ensemble, the biaxial shear of the same consolidated sample (peak q of f32 against
f64), and the speed on a benchmark packing (disc-steps/s, timed runs alternating between the two
processes, medians).
"""
from __future__ import annotations

import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from taichidem.engine import Simulation, runtime
from taichidem.studies.accuracy.config import (
    Study,
)
from taichidem.studies.accuracy.metrics import (
    curve_difference,
)
from taichidem.studies.accuracy.rows import record_peaks
from taichidem.studies.accuracy.runs import (
    CollisionEnsemble,
    biaxial,
    biaxial_spec,
    collision_description,
    collision_sweep,
)
from taichidem.studies.bench import packing

_bench: dict = {}
"""In a precision worker process: the benchmark simulation ``precision_start`` built,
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
    sim = Simulation(b["desc"], safety=0.3, max_overlap=None)
    sim.run(200)             # compile, and let the seams of the copied patch relax
    _bench.update(sim=sim, steps=b["steps"])
    out["bench_discs"] = int(sim.world.disc_count)
    out["bench_steps"] = b["steps"]
    return out


def precision_time() -> float:
    """In a precision worker, after ``precision_start``: the wall time [s] of one run of the
    benchmark world (bench steps steps)."""
    t0 = time.perf_counter()
    _bench["sim"].run(_bench["steps"])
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
        job["biaxial"] = dict(samples=[consolidated[s] for s in seeds], spec=biaxial_spec(cfg))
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
        record_peaks(study, "precision", {p: dict(zip(seeds, results[p]["biaxial"])) for p in ("f64", "f32")})
