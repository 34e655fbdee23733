"""The benchmark behind ``python -m taichidem.bench`` (its one entry point): throughput of
the DEM step in disc-steps per second.

Owns: the benchmark packings (settled patches of discs or of random hexagon clumps of about 22
discs, made by ``taichidem.protocol.preparation`` and copied side by side to the wanted size, the walls
between copies removed; friction 0.5 with shear history, PFC local damping 0.7 as in the
biaxial app), the timing (after a 1000-step relaxation of the seams and compilation, the median
of ``--repeats`` timed runs), the time split (``--profile``: contacts, walls, bodies, rebuilds,
from Taichi's kernel profiler), the launch modes (``--mode``: serial steps on one thread, the
world in parts over the threads, parallel loops), whether the thread pool runs a loop's tasks
at the same time (``--thread-probe``: ``taichidem.studies.thread_probe``), the start-up cost of a world
(``startup``: construction + first 10 steps of a 2.5k-disc clump world, then of a second world
of the same kind and another size; ``--cold-cache`` compiles without the offline cache), the
cost of reproducible arithmetic (``--compare-fast-math``: child processes with Taichi's fast
math off, taichidem's default, and on, interleaved round by round in one run, all timing the
packings made with fast math off, the median of each and their ratio), the cost of the step's
own checks (``--compare-step-checks``, the same with the checks compiled out), and the JSON output
(``--json``: one JSON document on stdout, nothing
else, with the ``conditions`` that decide the bytes: CPU, fast math, versions). Prints
figures; asserts nothing.
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import json
import math
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np

from taichidem.engine import runtime
from taichidem.engine.order import Layout
from taichidem.record.identity import conditions
from taichidem.scene.validate import check_range
from taichidem.scene.walls import box_walls


def _non_negative(text: str) -> float:
    """A flag value >= 0 (the rolling friction), checked as the scene checks its numbers."""
    try:
        return float(check_range("--rolling-friction", float(text), low=0))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


_TILES: dict = {}
_TILE_FILE: str | None = None   # --tiles: the patches kept in (or taken from) this file


def _tile(clumps: bool):
    """A settled 120 x 120 mm patch at porosity 0.17 made by taichidem.protocol.preparation (random hexagon
    clumps of ~22 discs at h = 3 mm, or discs; diameters 10-20 mm), cached per process."""
    if clumps not in _TILES and _TILE_FILE and os.path.exists(_TILE_FILE):
        with open(_TILE_FILE, "rb") as f:
            _TILES.update(pickle.load(f))
    if clumps not in _TILES:
        from taichidem.protocol.preparation import make_sample
        from taichidem.sample.packing import SampleSpec
        spec = SampleSpec(edges=6 if clumps else 0, width=0.12, height=0.12, seed=7)
        _TILES[clumps] = make_sample(spec).description
        if _TILE_FILE:  # this process's arithmetic made them: later processes time the same packings
            with open(_TILE_FILE + ".part", "wb") as f:
                pickle.dump(_TILES, f)
            os.replace(_TILE_FILE + ".part", _TILE_FILE)
    return _TILES[clumps]


def packing(disc_target: int, *, clumps: bool, rolling_friction: float = 0.0):
    """A dense packing of about ``disc_target`` discs: copies of one settled patch side by side
    (the walls between copies removed: the packing stays confined at the patch's stress), inside
    walls around the whole. Friction 0.5 with
    history, local damping 0.7, no gravity; ``rolling_friction`` > 0: the discs' mu_r (the
    rolling resistance law compiled in). Returns a WorldDescription."""

    from taichidem.sample.builder import WorldBuilder
    tile = _tile(clumps)
    per = tile.disc_count
    nx = max(1, int(round(math.sqrt(disc_target / per))))
    ny = max(1, int(round(disc_target / per / nx)))
    count = nx * ny
    size = tile.walls[1].position - tile.walls[0].position
    pitch = size
    mats = tuple(replace(m, rolling_friction=rolling_friction) for m in tile.materials)
    b = WorldBuilder(materials=mats, walls=box_walls(nx * pitch, ny * pitch, kn_lateral=1e8, kn_platen=1e8))
    tile_args = dict(disc_offset=tile.disc_offset, disc_radius=tile.disc_radius,
                     disc_count=np.diff(tile.body_disc_start), mass=tile.body_mass, inertia=tile.body_inertia,
                     angle=tile.body_angle, edges=tile.body_edges, area=tile.body_area)
    for k in range(count):
        j, i = divmod(k, nx)
        b.add_bodies(position=tile.body_position + np.array([i * pitch, j * pitch]), **tile_args)
    return b.finalize(spatial_sort=True, local_damping=0.7)


def shuffled(desc, seed: int = 0):
    """The bench packing ``desc`` with its bodies in a random order (what a long flow leaves of
    a sorted memory order; the packing has no held bodies, loads or timed motions)."""
    order = np.random.default_rng(seed).permutation(desc.body_count)
    lay = Layout(desc.body_disc_start, order)   # the discs of the bodies in that order
    counts = np.diff(desc.body_disc_start)
    start = lay.start.astype(np.int32)
    disc = np.arange(desc.disc_count) if lay.disc_order is None else lay.disc_order
    per_body = {k: np.asarray(getattr(desc, k))[order] for k in (
        "body_mass", "body_inertia", "body_position", "body_angle", "body_velocity", "body_spin",
        "body_edges", "body_area")}
    return replace(desc, disc_body=np.repeat(np.arange(desc.body_count, dtype=np.int32), counts[order]),
                   disc_offset=desc.disc_offset[disc], disc_radius=desc.disc_radius[disc],
                   disc_material=desc.disc_material[disc], body_disc_start=start,
                   body_outline=tuple(desc.body_outline[i] for i in order) if desc.body_outline else (),
                   **per_body)


# The parallel step kernel's loops, in source order (taichidem.engine.step.run_parallel).
_STEP_LOOPS = ("contacts", "walls", "bodies")


def time_split(run) -> dict:
    """Share of kernel time per phase (contacts, walls, bodies, rebuild, serial parts) while
    ``run()`` executes, from Taichi's kernel profiler (runtime.init(profile=True))."""
    import taichi as ti
    from taichi.profiler.kernel_profiler import get_default_kernel_profiler
    ti.profiler.clear_kernel_profiler_info()
    run()
    prof = get_default_kernel_profiler()
    prof._update_records()
    totals: dict = {}
    for rec in prof._traced_records:
        name = rec.name
        if name.startswith("run_serial"):
            key = "serial steps (one task: not split)"
        elif name.startswith("run_parallel"):
            if "range_for" in name:
                idx = int(name.split("_kernel_")[1].split("_")[0])
                order = sorted({int(r.name.split("_kernel_")[1].split("_")[0]) for r in prof._traced_records
                                if r.name.startswith("run_parallel") and "range_for" in r.name})
                key = _STEP_LOOPS[order.index(idx)] if order.index(idx) < len(_STEP_LOOPS) else "other"
            else:
                key = "wall sums and motion (serial)"
        elif name.startswith(("count_rows", "fill_rows")):
            key = "rebuild"
        else:
            key = "other"
        totals[key] = totals.get(key, 0.0) + rec.kernel_time
    whole = sum(totals.values()) or 1.0
    return {k: v / whole for k, v in sorted(totals.items(), key=lambda kv: -kv[1])}


def resident_bytes(held: bool = False) -> int:
    """This process's resident memory now [bytes] (``/proc/self/statm``; 0 where there is none).
    ``held``: what the process holds, not the freed heap its allocator keeps for reuse: a garbage
    collection and glibc's ``malloc_trim`` first (building a large scene frees hundreds of bytes
    per disc that glibc otherwise keeps resident; nothing to trim on another C library)."""
    if held:
        gc.collect()
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6").malloc_trim(0)
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def run_case(disc_target: int, *, clumps: bool, steps: int, repeats: int, threads: int,
             precision: str, profile: bool = False, mode: str = "serial", rolling_friction: float = 0.0,
             shuffle: bool = False, reorder_every: int | None = None) -> dict:
    """One timed case. Memory: the resident bytes the case holds (``resident_bytes(held=True)``
    from before its packing is built to after the relaxation: description, world, fields and
    kernels) per disc, and the
    field slot's bytes per disc. ``shuffle``: the bodies in a random order (``shuffled``); unless
    ``reorder_every`` is 0 the simulation then re-sorts them once before the relaxation, timed
    (``reorder_s``). ``reorder_every``: the simulation's (None: its default)."""
    from taichidem.engine import Simulation
    _tile(clumps)   # the patch is the bench's, not the case's
    rss0 = resident_bytes(held=True)
    desc = packing(disc_target, clumps=clumps, rolling_friction=rolling_friction)
    if shuffle:
        desc = shuffled(desc)
    sim = Simulation(desc, safety=0.3, mode=mode, max_overlap=None,
                     **({} if reorder_every is None else dict(reorder_every=reorder_every)))
    reorder_s = None
    if shuffle and sim.reorder_every:
        t0 = time.perf_counter()
        sim.reorder()
        reorder_s = time.perf_counter() - t0
    sim.run(1000)  # compile, and let the seams between copies relax
    rss_added = resident_bytes(held=True) - rss0
    times = []
    for _ in range(repeats):
        r0 = sim.rebuild_count
        t0 = time.perf_counter()
        sim.run(steps)
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(5):
        sim.rebuild()
    rebuild_s = (time.perf_counter() - t0) / 5
    rebuilds_per_run = (sim.rebuild_count - 5 - r0)
    med = statistics.median(times)
    c = sim.contacts()
    rolling = f"-rolling{rolling_friction:g}" if rolling_friction else ""
    order = "-shuffled" if shuffle else ""
    out = dict(name=f"{'clumps' if clumps else 'discs'}-{desc.disc_count}{rolling}{order}", discs=desc.disc_count,
               shuffled=shuffle, reorder_every=sim.reorder_every, reorder_s=reorder_s,
               mode=mode, parts=sim.parts,
               bodies=desc.body_count, clumps=clumps, threads=threads, precision=precision,
               steps=steps, disc_steps_per_s=desc.disc_count * steps / med,
               steps_per_s=steps / med, median_s=med,
               rebuilds_per_run=rebuilds_per_run, rebuild_s=rebuild_s,
               rebuild_share=min(1.0, rebuilds_per_run * rebuild_s / med),
               contacts_per_disc=2 * len(c.disc_i) / desc.disc_count,
               rows_per_disc=sim.neighbor_total / desc.disc_count, dt=sim.dt,
               rss_added_per_disc=rss_added / desc.disc_count,
               field_bytes_per_disc=sim.slot.nbytes() / desc.disc_count)
    if profile:
        out["time_split"] = time_split(lambda: sim.run(steps))
    sim.destroy()
    sim.destroy()
    return out


def startup(disc_target: int = 2500) -> dict:
    """Seconds to construct a clump world of about ``disc_target`` discs and run its first 10
    steps: the first world of its kind in this process, then a second one of the same kind with
    three quarters of its bodies (the first destroyed before), each with the field slots and
    compiled kernel instances it added."""
    from taichidem.engine import Simulation, compiled_kernel_count, fields
    from taichidem.sample.builder import WorldBuilder
    first = packing(disc_target, clumps=True)
    b = WorldBuilder(materials=first.materials, walls=first.walls)
    for body in range(int(0.75 * first.body_count)):
        d0, d1 = first.body_disc_start[body], first.body_disc_start[body + 1]
        b.add_body(disc_offset=first.disc_offset[d0:d1], disc_radius=first.disc_radius[d0:d1],
                   mass=first.body_mass[body], inertia=first.body_inertia[body],
                   position=first.body_position[body], angle=first.body_angle[body],
                   edges=int(first.body_edges[body]), area=first.body_area[body])
    second = b.finalize(local_damping=first.local_damping)
    out = {}
    for key, desc in (("first_world", first), ("second_world", second)):
        created, kernels = fields.pool_info()["created"], compiled_kernel_count()
        t0 = time.perf_counter()
        sim = Simulation(desc, safety=0.3, max_overlap=None)
        sim.run(10)
        out[f"{key}_s"] = time.perf_counter() - t0
        out[f"{key}_discs"] = desc.disc_count
        out[f"{key}_new_slots"] = fields.pool_info()["created"] - created
        out[f"{key}_new_kernels"] = compiled_kernel_count() - kernels
        sim.destroy()
    return out


#: the side-by-side comparisons: child flag, the names of the runs without and with it
COMPARISONS = {"fast_math": ("--fast-math", "reproducible", "fast_math"),
               "step_checks": ("--no-step-checks", "checked", "unchecked")}


def compare(args, what: str) -> dict:
    """Run this benchmark in child processes without and with the flag of ``COMPARISONS[what]``
    (fast math on; the step's own checks off), ``args.rounds`` times interleaved (so drift of the
    machine's speed falls on both alike), all timing the packings the first child made; return
    per case and mode the median disc-steps/s of each and the ratio without / with."""
    flag, without, with_ = COMPARISONS[what]
    tiles = os.path.join(tempfile.mkdtemp(prefix="taichidem-bench-"), "tiles.pickle")
    base = [sys.executable, "-m", "taichidem.bench", "--json", "--no-startup", "--repeats", "1",
            "--tiles", tiles,
            "--threads", str(args.threads), "--precision", args.precision, "--mode", args.mode,
            "--sizes", *map(str, args.sizes)]
    if args.steps:
        base += ["--steps", str(args.steps)]
    if args.no_clumps:
        base.append("--no-clumps")
    runs: dict = {}
    conditions = {}
    for r in range(args.rounds):
        for on in (False, True):
            out = subprocess.run(base + ([flag] if on else []), capture_output=True,
                                 text=True, check=True, env=dict(os.environ, TI_SKIP_VERSION_CHECK="ON"))
            doc = json.loads(out.stdout)
            conditions[on] = doc["conditions"]
            for c in doc["cases"]:
                by = runs.setdefault((c["name"], c["mode"]), {False: [], True: [], "contacts": {False: [], True: []}})
                by[on].append(c["disc_steps_per_s"])
                by["contacts"][on].append(c["contacts_per_disc"])
            if not args.json:
                print(f"round {r + 1}/{args.rounds}, {with_ if on else without}: " + ", ".join(
                    f"{c['name']} {c['mode']} {c['disc_steps_per_s']:.3g}" for c in doc["cases"]), flush=True)
    cases = []
    for (name, mode), by in runs.items():
        a, b = statistics.median(by[False]), statistics.median(by[True])
        cases.append({"name": name, "mode": mode, f"{without}_disc_steps_per_s": a,
                      f"{with_}_disc_steps_per_s": b, "ratio": a / b, f"{without}_runs": by[False],
                      f"{with_}_runs": by[True],
                      "contacts_per_disc": {without: statistics.median(by["contacts"][False]),
                                            with_: statistics.median(by["contacts"][True])}})
    return dict(rounds=args.rounds, compared=[without, with_], cases=cases, conditions=conditions[False])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m taichidem.bench",
                                description="DEM step throughput (disc-steps/s) on dense packings of discs and "
                                            "of ~20-disc clumps, friction 0.5 with history.")
    p.add_argument("--sizes", type=int, nargs="+", default=[1000, 25000, 100000],
                   help="disc counts (default 1000 25000 100000)")
    p.add_argument("--steps", type=int, default=None,
                   help="steps per timed run (default: 2e7 disc-steps / size, 200..2000)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per case; the median is reported (default 3)")
    p.add_argument("--threads", type=int, default=2, help="CPU threads (default 2)")
    p.add_argument("--precision", choices=["f64", "f32"], default="f64")
    p.add_argument("--arch", choices=["cpu", "cuda", "vulkan", "gpu"], default="cpu")
    p.add_argument("--no-clumps", action="store_true", help="discs only")
    p.add_argument("--rolling-friction", type=_non_negative, default=0.0, metavar="MU_R",
                   help="the discs' rolling friction mu_r (default 0: the rolling law compiled out)")
    p.add_argument("--mode", choices=["serial", "parts", "parallel", "cpu", "all"], default="cpu",
                   help="step kernels: serial (many steps per launch on one thread), parts (one launch "
                        "per step, the world split over the threads), parallel (one launch per step, loops "
                        "over threads: the GPU default), cpu (serial and parts, one after the other: the "
                        "default) or all three")
    p.add_argument("--shuffle", action="store_true",
                   help="the packing's bodies in a random order (what a long flow leaves); unless "
                        "--reorder-every is 0 the simulation re-sorts them once, timed")
    p.add_argument("--reorder-every", type=int, default=None, metavar="N",
                   help="neighbour rebuilds between the simulation's looks at its memory order "
                        "(default: the simulation's; 0: never re-sort)")
    p.add_argument("--profile", action="store_true",
                   help="also report where the kernel time goes (contacts, walls, bodies, rebuild)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON document {\"backend\", \"startup\", \"cases\": [...]} on stdout and "
                        "nothing else, instead of a table")
    p.add_argument("--cold-cache", action="store_true",
                   help="compile into an empty offline kernel cache (a first run on a fresh machine)")
    p.add_argument("--no-startup", action="store_true", help="skip the start-up measurement")
    p.add_argument("--fast-math", action="store_true",
                   help="Taichi's fast math on (CPU-dependent results; default off: reproducible)")
    p.add_argument("--compare-fast-math", action="store_true",
                   help="measure fast math off and on side by side in child processes (--rounds each, "
                        "interleaved) and report the medians and their ratio")
    p.add_argument("--no-step-checks", action="store_true",
                   help="compile the step without its own checks (non-finite pose, tunnelling speed), "
                        "to measure what they cost; runs so built stop at no NaN")
    p.add_argument("--compare-step-checks", action="store_true",
                   help="measure the step with and without its own checks side by side in child "
                        "processes (--rounds each, interleaved) and report the medians and their ratio")
    p.add_argument("--motion", action="store_true",
                   help="what a timed motion costs: a 2000-disc bed under a still cap and under a "
                        "sine-moved one, --rounds interleaved rounds (taichidem.studies.motion_bench)")
    p.add_argument("--thread-probe", action="store_true",
                   help="whether the tasks of one parallel loop run at the same time on this machine "
                        "(taichidem.studies.thread_probe: the parts mode is such a loop)")
    p.add_argument("--rounds", type=int, default=3,
                   help="rounds of --compare-fast-math / --compare-step-checks (default 3)")
    p.add_argument("--tiles", default=None, metavar="FILE",
                   help="take the settled patches from FILE, or make them and keep them there "
                        "(--compare-fast-math gives every child the patches its first child made, "
                        "with fast math off: both modes time the same packings)")
    args = p.parse_args(argv)
    if any(s < 1 for s in args.sizes) or args.repeats < 1 or args.threads < 1:
        p.error("--sizes, --repeats and --threads must be positive")
    if args.reorder_every is not None and args.reorder_every < 0:
        p.error(f"--reorder-every {args.reorder_every}: give 0 (never) or a positive count of rebuilds")
    if args.cold_cache:
        os.environ["TI_OFFLINE_CACHE_FILE_PATH"] = tempfile.mkdtemp(prefix="taichidem-cold-cache-")
    global _TILE_FILE
    _TILE_FILE = args.tiles
    if args.motion:
        if args.rounds < 1:
            p.error("--rounds must be positive")
        runtime.init(arch=args.arch, precision=args.precision, threads=args.threads)
        from taichidem.studies.motion_bench import motion_cost
        res = motion_cost(rounds=args.rounds)
        if args.json:
            print(json.dumps(dict(res, backend=runtime.runtime_info())))
        else:
            med = res["median_s_per_step"]
            print(f"2000-disc bed, cap still {med['still'] * 1e6:.1f} us/step, sine-moved "
                  f"{med['sine'] * 1e6:.1f} us/step: ratio {res['ratio_sine_over_still']:.3f} "
                  f"(median of {res['rounds']} interleaved rounds' ratios)")
        return 0
    if args.thread_probe:
        runtime.init(arch=args.arch, precision=args.precision, threads=args.threads)
        from taichidem.studies.thread_probe import probe
        res = probe(tasks=args.threads if args.threads >= 2 else 2)
        if args.json:
            print(json.dumps(dict(res, backend=runtime.runtime_info())))
        else:
            for r in res["rows"]:
                print(f"{res['tasks']} tasks of {r['task_us']:.0f} us: overlapped in {r['overlapped_launches']} of "
                      f"{r['launches']} launches; launch / (tasks x task) {r['launch_over_serial']:.2f}")
        return 0
    what = "fast_math" if args.compare_fast_math else "step_checks" if args.compare_step_checks else None
    if what:
        if args.rounds < 1:
            p.error("--rounds must be positive")
        res = compare(args, what)
        if args.json:
            print(json.dumps(res))
        else:
            a, b = res["compared"]
            for c in res["cases"]:
                print(f"{c['name']:>16} {c['mode']:>8}  {a} {c[a + '_disc_steps_per_s']:.3g}  "
                      f"{b} {c[b + '_disc_steps_per_s']:.3g} disc-steps/s  "
                      f"ratio {c['ratio']:.3f} (median of {res['rounds']}; contacts/disc "
                      f"{c['contacts_per_disc'][a]:.2f} and {c['contacts_per_disc'][b]:.2f})")
        return 0
    if args.no_step_checks:
        from taichidem.engine import step
        step.CHECKS = False
    try:
        info = runtime.init(arch=args.arch, precision=args.precision, threads=args.threads,
                            profile=args.profile, fast_math=args.fast_math)
    except ValueError as exc:  # e.g. more threads than 4 x the cores: the usage line and why
        p.error(str(exc))
    start = None
    if not args.no_startup:
        start = startup()
        if not args.json:
            print(f"start-up: first clump world ({start['first_world_discs']} discs) {start['first_world_s']:.3f} s, "
                  f"second of its kind ({start['second_world_discs']} discs, "
                  f"{start['second_world_new_kernels']} kernels compiled) {start['second_world_s']:.3f} s "
                  "(construction + 10 steps)", flush=True)
    cases = []
    for clumps in ([False] if args.no_clumps else [False, True]):
        for n in args.sizes:
            modes = {"cpu": ["serial", "parts"], "all": ["serial", "parts", "parallel"]}.get(args.mode, [args.mode])
            for mode in modes:
                steps = args.steps or int(min(2000, max(200, 2e7 / n)))
                cases.append(run_case(n, clumps=clumps, steps=steps, repeats=args.repeats,
                                      threads=args.threads, precision=args.precision, profile=args.profile,
                                      mode=mode, rolling_friction=args.rolling_friction,
                                      shuffle=args.shuffle, reorder_every=args.reorder_every))
                if not args.json:
                    c = cases[-1]
                    print(f"{c['name']:>16} {c['mode']:>8}  bodies={c['bodies']:>6}  "
                          f"{c['disc_steps_per_s']:.3g} disc-steps/s  "
                          f"{c['steps_per_s']:.0f} steps/s  contacts/disc={c['contacts_per_disc']:.2f}  "
                          f"rebuild share={c['rebuild_share']:.1%}  memory {c['rss_added_per_disc']:.0f} B/disc "
                          f"(fields {c['field_bytes_per_disc']:.0f})"
                          + (f"  re-sort {c['reorder_s']:.3f} s" if c["reorder_s"] is not None else ""), flush=True)
                    if args.profile:
                        print("                  time split: " + ", ".join(
                            f"{k} {v:.0%}" for k, v in c["time_split"].items()), flush=True)
    if args.json:
        from taichidem.engine import step
        print(json.dumps(dict(backend=info["backend"], conditions=conditions(), step_checks=step.CHECKS,
                              startup=start, cases=cases)))
    return 0
