"""The paper's biaxial study: every sample of one settings dict run, recorded and drawn.

Owns: the study's run folder layout (``RUN_FOLDER``: ``run.json``, ``summary.json``, the
paper's Fig. 5-6 at the top, ``S-x/history.csv`` (+ ``history.json``), ``checkpoint.npz``,
``done.json``, ``last_good.npz`` and ``task.json`` per sample; ``taichidem.record.runs``
creates, clears and checks it), the protocol of the settings (``protocol_of``; history rows
every ``record_strain_for`` of the protocol), the GIF limits checked before any work (``check_gif``), and the two
ways of running a study:
- ``run_in_process``: sample after sample in this process, a checkpoint after consolidation
  and every ``CHECKPOINT_ROWS`` history rows (a resume continues bit for bit), the run guard
  on every sample (a blow-up ends the study with the summary of what ran kept), a progress bar
  per sample and the captures a ``Watch`` asks for (a force-chain GIF, a ParaView series);
- ``run_as_tasks``: every (sample, seed) a task on local worker processes or a Dask cluster
  (``taichidem.studies.ensemble``), each task folder written atomically, with the ensemble
  table for several seeds and the provenance of every task in run.json (``record_provenance``).
Both write ``summary.json`` and the figures of what ran, also when interrupted (code 130).
"""
from __future__ import annotations

import contextlib
import math
import os
import shutil
import sys
import time
import warnings
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path

from tqdm import tqdm

from taichidem.presets import PRESETS, SERVO_INTERVAL, sample_id
from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec, InertialNumberWarning, record_strain_for
from taichidem.protocol.measure import HISTORY_COLUMNS
from taichidem.protocol.preparation import make_sample
from taichidem.record.files import naming, read_json, write_json
from taichidem.record.guard import SimulationError, run_guard
from taichidem.record.history import HistoryWriter, read_history
from taichidem.record.identity import conditions
from taichidem.record.runs import RunFolder, one_line_short
from taichidem.record.summary import write_summary
from taichidem.record.vtk import VtkCapture
from taichidem.sample.packing import PAPER_MATERIAL, SampleSpec
from taichidem.show.capture import GIF_CONSOLIDATION_FRAMES, GIF_FRAME_BYTES, GIF_SIZE_CAP, GifCapture
from taichidem.studies import ensemble

FIGURES = ("fig5a_q_vs_eps_a.png", "fig5b_eps_v_vs_eps_a.png", "fig6a_peak_q.png", "fig6b_peak_phi.png")
RUN_FOLDER = RunFolder(
    format="taichidem-biaxial-run", done_format="taichidem-biaxial-done",
    owned_files=("run.json", "summary.json") + FIGURES,
    owned_sample_files=("history.csv", "history.json", "checkpoint.npz", "done.json", "last_good.npz",
                        "task.json"))
CHECKPOINT_ROWS = 10   # a checkpoint after consolidation and every 10 history rows


@dataclass(frozen=True)
class Watch:
    """What a study shows and writes besides its results: the progress bars (off when
    ``quiet``), a force-chain GIF and a ParaView series per sample (``frames`` over the shear,
    GIF at ``fps``; in-process runs only), and the ``command`` recorded in the summary."""

    quiet: bool = False
    gif: bool = False
    vtk: bool = False
    frames: int = 60
    fps: float = 12.0
    command: str = ""


def shear_rows(max_strain: float) -> int:
    """History rows of the shear (after the eps_a = 0 row)."""
    return int(math.floor(max_strain / record_strain_for(max_strain) + 1e-9))


def protocol_of(settings: dict) -> BiaxialSpec:
    """The biaxial protocol of a study's settings."""
    return BiaxialSpec(max_strain=settings["max_strain"], record_strain=settings["record_strain"],
                       servo_interval=settings["servo_interval"], strain_rate=settings["strain_rate"],
                       confining_stress=settings["confining_stress"])


def settings_of(args) -> dict:
    """Everything that decides the results of a run (physics and sampling) from the flags of
    ``python -m taichidem.apps.biaxial`` (an argparse Namespace), defaults filled in:
    the fingerprint is taken of this and of the code version. Not in it: --threads (results are
    bitwise equal for any thread count), --quiet, --out and the GIF flags (the GIF only
    watches). --fast-math is in it (its bytes depend on the CPU)."""
    box = PRESETS[args.preset]
    return dict(preset=args.preset, box=[box["width"], box["height"]], edges=[int(e) for e in args.edges],
                seed=int(args.seed), seeds=seeds_of(args), element_size=float(args.element_size),
                growth_friction=float(args.growth_friction),
                rolling_friction=float(getattr(args, "rolling_friction", 0.0)),
                strain_rate=float(args.strain_rate or BiaxialSpec.strain_rate),
                confining_stress=float(args.confining_stress or BiaxialSpec.confining_stress),
                max_strain=float(args.max_strain), record_strain=record_strain_for(args.max_strain),
                servo_interval=int(args.servo_interval or SERVO_INTERVAL[args.preset]),
                arch=args.arch, fast_math=bool(args.fast_math))


def material_of(settings: dict):
    """The particles' material of a run: the paper's, with the run's rolling friction (0: none)."""
    return replace(PAPER_MATERIAL, rolling_friction=float(settings.get("rolling_friction", 0.0)))


def seeds_of(args) -> list[int]:
    return list(args.seeds) if getattr(args, "seeds", None) else [int(args.seed)]


def parallel(args) -> bool:
    """Whether the samples run as tasks on worker processes or a cluster (else in this process)."""
    tasks = len(args.edges) * len(seeds_of(args))
    workers = args.workers or min(os.cpu_count() or 1, tasks)
    return bool(args.scheduler) or (workers > 1 and tasks > 1) or len(seeds_of(args)) > 1


def check_gif(settings: dict, out: Path, *, frames: int, large: bool) -> None:
    """GIF limits, before any work: frames <= history rows, the estimated size per file under
    GIF_SIZE_CAP (unless --large-gif), all of them under the free disk space."""
    rows = shear_rows(settings["max_strain"])
    if frames > rows:
        raise ValueError(f"--frames {frames}: more than the {rows} history rows of the shear "
                         f"(one every {100 * settings['record_strain']:g} % of axial strain up to "
                         f"--max-strain {settings['max_strain']:g}), and a GIF frame is a history row; "
                         f"allowed [1, {rows}]")
    per_gif = (GIF_CONSOLIDATION_FRAMES + frames) * GIF_FRAME_BYTES
    if per_gif > GIF_SIZE_CAP and not large:
        raise ValueError(f"--frames {frames}: each GIF would be about {per_gif / 1e6:.0f} MB "
                         f"({GIF_CONSOLIDATION_FRAMES + frames} frames x {GIF_FRAME_BYTES // 1000} "
                         f"kB), above the {GIF_SIZE_CAP // 1_000_000} MB cap; use --frames "
                         f"{GIF_SIZE_CAP // GIF_FRAME_BYTES - GIF_CONSOLIDATION_FRAMES} or fewer, or add "
                         "--large-gif")
    total = per_gif * len(settings["edges"])
    where = out
    while not where.exists() and where != where.parent:
        where = where.parent
    free = shutil.disk_usage(where).free
    if total > free:
        raise ValueError(f"--gif: the GIFs need about {total / 1e6:.0f} MB, {where} has "
                         f"{free / 1e6:.0f} MB free; use fewer --frames or another --out")


class Progress:
    """The progress bar of one sample, fed by generation callbacks and the run's events."""

    def __init__(self, sid: str, max_strain: float, quiet: bool):
        self.sid, self.max_strain = sid, max_strain
        self.bar = tqdm(total=100, desc=f"{sid} generate", disable=quiet, leave=True, mininterval=0.5,
                        bar_format="{desc} |{bar}| {n:.0f}% [{elapsed}] {postfix}")
        self.t, self.steps = time.perf_counter(), 0

    def generation(self, phase, fraction, info):
        self.bar.set_description(f"{self.sid} {phase}", refresh=False)
        self.bar.n = 100 * fraction
        self.bar.set_postfix_str(f"steps={info.get('steps', 0)}", refresh=False)
        self.bar.update(0)

    def event(self, event):
        if event.kind not in ("check", "row"):
            return
        now = time.perf_counter()
        rate = (event.step - self.steps) / max(now - self.t, 1e-9)
        self.t, self.steps = now, event.step
        if event.kind == "check":
            self.bar.set_description(f"{self.sid} consolidate", refresh=False)
            self.bar.n = 0
            self.bar.set_postfix_str(f"stress err={float(abs(event.stress_error).max()):.3%} "
                                     f"ratio={event.ratio:.2e} {rate:.0f} steps/s", refresh=False)
        else:
            row = event.row
            self.bar.set_description(f"{self.sid} shear", refresh=False)
            self.bar.n = min(100.0, 100 * row["eps_a"] / self.max_strain)
            self.bar.set_postfix_str(f"eps_a={100 * row['eps_a']:.2f}% q={row['q'] / 1e6:.3f} MPa "
                                     f"{rate:.0f} steps/s", refresh=False)
        self.bar.update(0)


def run_in_process(settings: dict, out: Path, fp: str, *, plans: dict | None = None, watch: Watch = Watch(),
                   log=print) -> int:
    """Run (or resume, with ``plans`` from ``RUN_FOLDER.sample_plan``) every sample of
    ``settings`` into ``out``, in this process, with checkpoints and the captures ``watch`` asks
    for; write the summary and figures of what ran, also when interrupted (code 130) or stopped
    by the run guard (the SimulationError is raised again after that)."""
    preset = PRESETS[settings["preset"]]
    proto = protocol_of(settings)
    entries, histories, tables = [], [], []
    gifs: list = []
    meta = dict(preset=settings["preset"], box=[preset["width"], preset["height"]], seed=settings["seed"],
                element_size=settings["element_size"], growth_friction=settings["growth_friction"],
                strain_rate=proto.strain_rate,
                max_strain=proto.max_strain, confining_stress=proto.confining_stress,
                servo_interval=proto.servo_interval, fingerprint=fp,
                conditions=conditions(), command=watch.command)
    interrupted = False
    failure = None
    t_all = time.perf_counter()
    for edges in settings["edges"]:
        sid = sample_id(edges)
        sdir = out / sid
        with naming(sdir):
            sdir.mkdir(exist_ok=True)
        plan = (plans or {}).get(sid, dict(kind="fresh"))
        if plan["kind"] == "done":  # finished before the interruption
            entries.append(plan["record"]["entry"])
            tables.append(plan["record"]["table"])
            histories.append(plan["history"])
            log(f"{sid}: finished before, kept")
            continue
        spec = SampleSpec(edges=edges, seed=settings["seed"], element_size=settings["element_size"],
                          growth_friction=settings["growth_friction"], material=material_of(settings), **preset)
        with warnings.catch_warnings():
            # the protocol's warnings arrive as events too, printed as one line each
            warnings.simplefilter("ignore", InertialNumberWarning)
            run, stop = _run_sample(spec, sdir, plan, proto, fp, watch, gifs, log)
        if run is not None:
            entry = run.summary(sid)
            entries.append(entry)
            histories.append(run.history())
            tables.append(run.sample.table_row())
            if run.phase == "done":
                write_json(sdir / "done.json", dict(format=RUN_FOLDER.done_format, fingerprint=fp, id=sid,
                                                    rows=len(run.rows), entry=plain(entry),
                                                    table=plain(tables[-1])))
            run.destroy()
        interrupted, failure = stop == "interrupted", stop if isinstance(stop, SimulationError) else None
        if stop is not None:
            break
    meta["wall_time_s"] = time.perf_counter() - t_all
    meta["interrupted"] = interrupted
    if failure is not None:
        meta["stopped_by_guard"] = " ".join(str(failure).split())
    summary = write_summary(out / "summary.json", entries, meta) if entries else None
    figs = []
    if entries:
        figs += _plots().stress_strain_figures(entries, histories, out)
        figs += _plots().peak_figures(entries, out)
    print_table(entries, tables, log)
    log("")
    if summary:
        log(f"summary: {summary}")
    for e in entries:
        log(f"history: {out / e['id'] / 'history.csv'}")
    for f in figs:
        log(f"figure:  {f}")
    for path, g in gifs:
        log(f"gif:     {path} ({g.frame_count} frames, {path.stat().st_size / 1e6:.2f} MB, "
            f"{1e3 * g.render_time / max(g.frame_count, 1):.0f} ms per frame to capture and draw)")
    log(f"wall time: {meta['wall_time_s']:.1f} s")
    if failure is not None:
        log("stopped by the run guard: the rows recorded so far are kept")
        raise failure
    if interrupted:
        log("interrupted: the rows recorded so far are kept")
        return 130
    return 0


def _run_sample(spec: SampleSpec, sdir: Path, plan: dict, proto: BiaxialSpec, fp: str, watch: Watch,
                gifs: list, log):
    """One sample of ``run_in_process``, made (or resumed from its checkpoint) and run to the
    end, its history written row by row, checkpointed and watched. Returns the run (None when
    it never started) and why it stopped early: None, "interrupted" or the SimulationError of
    the run guard. A finished GIF is added to ``gifs`` as (path, capture)."""
    sid = sdir.name
    progress = Progress(sid, proto.max_strain, watch.quiet)
    checkpoint_path = sdir / "checkpoint.npz"
    identity = dict(fingerprint=fp, sample_id=sid)
    run = gif = vtk = writer = None
    failed = False
    stop: str | SimulationError | None = None
    try:
        if plan["kind"] == "checkpoint":
            run = BiaxialRun.resume(checkpoint_path)
            log(f"{sid}: resumed from {checkpoint_path} ({len(run.rows)} history rows kept)")
            if watch.vtk:  # the series goes on from the checkpoint
                vtk = VtkCapture.resumed(sdir / "vtk", sid, max_strain=proto.max_strain, frames=watch.frames,
                                         sim=run.simulation,
                                         eps_a=float(run.rows[-1]["eps_a"]) if run.rows else 0.0,
                                         eps_before=float(run.rows[-2]["eps_a"]) if len(run.rows) > 1 else None)
                if vtk.frame_count == 0:
                    log(f"warning: {sid}: no ParaView frames from before the interruption were "
                        "found; the series starts at the resumed state")
        else:
            run = BiaxialRun(make_sample(spec, progress=progress.generation), proto)
            if watch.gif:
                gif = GifCapture(sdir / f"{sid}.gif", sid=sid, edges=spec.edges,
                                 box=(0.0, spec.width, 0.0, spec.height), max_strain=proto.max_strain,
                                 frames=watch.frames, fps=watch.fps, confining_stress=proto.confining_stress)
                gif.start(run.simulation)
            if watch.vtk:
                vtk = VtkCapture(sdir / "vtk", sid, max_strain=proto.max_strain, frames=watch.frames)
                vtk.start(run.simulation)
        guard = run_guard(run, checkpoint_path=sdir / "last_good.npz")
        # the history file holds exactly the rows of the run (a resumed run's kept rows)
        writer = HistoryWriter(sdir / "history.csv", HISTORY_COLUMNS, meta=identity)
        for row in run.rows:
            writer.write(row)

        def on_event(event):
            # the results first (row, then checkpoint), the GIF last: a GIF that cannot be
            # written loses no row
            progress.event(event)
            if event.kind == "warning":  # e.g. not quasi-static: one line, once per sample
                print(f"warning: {sid}: {one_line_short(event.message, 400)}", file=sys.stderr, flush=True)
            if event.kind == "row":
                writer.write(event.row)
            if event.kind == "consolidated" or (event.kind == "row" and run.phase == "shear"
                                                and len(run.rows) % CHECKPOINT_ROWS == 0):
                with naming(checkpoint_path):
                    run.save_checkpoint(checkpoint_path, meta=identity)
            if gif is not None:
                gif.on_event(event, run.simulation)
            if vtk is not None:
                vtk.on_event(event, run.simulation)

        run.run(on_event=on_event, stop=guard)
    except KeyboardInterrupt:
        stop = "interrupted"
    except SimulationError as exc:
        stop = exc
    except BaseException:
        failed = True  # a write failed (a full disk?): closing must not hide that error
        raise
    finally:
        progress.bar.close()
        with contextlib.suppress(*((OSError,) if failed else ())):
            if writer is not None:
                writer.close()
        with contextlib.suppress(*((OSError,) if failed else ())):
            if vtk is not None and vtk.close():
                log(f"vtk:     {vtk.path} ({vtk.frame_count} frames)")
        with contextlib.suppress(*((OSError,) if failed else ())):
            if gif is not None:
                gif_path = gif.close(finished=run is not None and run.phase == "done")
                if gif_path:
                    gifs.append((gif_path, gif))
    return run, stop


def run_as_tasks(settings: dict, out: Path, fp: str, *, workers: int | None = None, scheduler: str | None = None,
                 watch: Watch = Watch(), log=print) -> int:
    """Every (sample, seed) as a task on local worker processes or a Dask cluster
    (``taichidem.studies.ensemble``): longest first, each task folder (``S-x``, or ``S-x-seedN``
    with several seeds) written atomically when it finishes; a resume runs only the missing
    tasks. One progress bar over the tasks and one line per finished task (``ensemble.Progress``). Writes summary.json
    (one entry per task, the executor and where each task ran in its meta, the ensemble table
    with more than one seed), the figures (Fig. 5 of the first seed, Fig. 6 with 95 %
    intervals) and the provenance into run.json (``record_provenance``)."""
    preset = PRESETS[settings["preset"]]
    proto = protocol_of(settings)
    seeds = settings["seeds"]
    tasks = [ensemble.Task(sample_id(e), SampleSpec(edges=e, seed=seed, element_size=settings["element_size"],
                                                    growth_friction=settings["growth_friction"],
                                                    material=material_of(settings), **preset),
                           proto, folder=None if len(seeds) > 1 else sample_id(e),
                           fast_math=settings["fast_math"], arch=settings.get("arch", "cpu"))
             for seed in seeds for e in settings["edges"]]
    workers = workers or min(os.cpu_count() or 1, len(tasks))
    t_all = time.perf_counter()
    started = datetime.now().isoformat(timespec="seconds")
    ran = []
    interrupted = False
    info = None
    progress = None
    try:
        with ensemble.open_executor(workers=workers, scheduler=scheduler) as (executor, info):
            log(f"{len(tasks)} tasks on {info}")
            progress = ensemble.Progress(len(tasks), info.slots, quiet=watch.quiet, desc="samples",
                                         detail=lambda r: f", peak q {r['summary']['peak_q_Pa'] / 1e6:.3f} MPa")

            def on_done(task, result, reused):
                progress.finished(task, result, reused)
                if not reused:
                    ran.append(task.name)

            ensemble.run_tasks(tasks, out, executor, on_done=on_done, workers=workers,
                               on_damaged=lambda task, why: log(f"{task.name}: {why}; running it again"))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if progress is not None:
            progress.close()
    done = [ensemble.task_done(out, t) for t in tasks]
    entries = [dict(d["summary"], seed=t.sample.seed, host=d.get("host"), task=t.name)
               for t, d in zip(tasks, done) if d is not None]
    wall = time.perf_counter() - t_all
    if info is not None:
        record_provenance(out, info, dict(started=started, wall_time_s=wall, interrupted=interrupted, ran=ran),
                           {t.name: d for t, d in zip(tasks, done) if d is not None})
    meta = dict(settings, fingerprint=fp, executor=str(info) if info else None,
                workers=info.workers if info else workers,
                hosts={t.name: d.get("host") for t, d in zip(tasks, done) if d is not None},
                cpus=sorted({(d.get("conditions") or {}).get("cpu", {}).get("model", "?")
                             for d in done if d is not None}),
                # as a worker recorded them (it started Taichi; this process may not have)
                conditions=next((d["conditions"] for d in done if d is not None and d.get("conditions")),
                                conditions(fast_math=settings["fast_math"], precision="f64", threads=1)),
                wall_time_s=wall, interrupted=interrupted,
                command=watch.command)
    if len(seeds) > 1 and entries:
        table = ensemble.ensemble_table(entries, order=[sample_id(e) for e in settings["edges"]])
        meta["ensemble"] = table
        log(ensemble.format_table(table))
    summary = write_summary(out / "summary.json", entries, meta) if entries else None
    if entries:
        first = [(d["summary"], d) for t, d in zip(tasks, done) if d is not None and t.sample.seed == seeds[0]]
        _plots().stress_strain_figures([e for e, _ in first],
                                    [read_history(out / d["name"] / "history.csv") for _, d in first], out)
        shapes = meta.get("ensemble", {}).get("shapes", {})
        bars = []
        for e in settings["edges"]:
            sid = sample_id(e)
            rows = [x for x in entries if x["id"] == sid]
            if not rows:
                continue
            stats = shapes.get(sid, {})
            bars.append(dict(id=sid, edges=e, **{k: (stats[k]["mean"] if k in stats else rows[0][k])
                                                for k in ("peak_q_Pa", "peak_phi_deg")},
                             ci95={k: stats[k]["ci95"] for k in stats}))
        _plots().peak_figures(bars, out)
    if summary:
        log(f"summary: {summary}")
    log(f"wall time: {meta['wall_time_s']:.1f} s")
    if interrupted:
        log("interrupted: the finished tasks are kept; --resume runs the rest")
        return 130
    return 0


def record_provenance(out: Path, info, session: dict, done: dict) -> None:
    """Add to run.json (rewritten atomically) what ran the tasks: ``executions``, one entry per
    session on workers (a --resume adds one): the executor (kind, Dask scheduler address,
    worker processes, slots), when it started, its wall time, whether it was interrupted and
    the tasks it ran; ``tasks``: per finished task the host, pid, Dask worker and wall time it
    ran with (from its task.json) and the session that ran it (an index into executions)."""
    path = out / "run.json"
    doc = read_json(path, what="run file")
    executions = list(doc.get("executions", [])) + [dict(session, executor=info.to_json())]
    by_task = {name: k for k, e in enumerate(executions) for name in e.get("ran", [])}
    tasks = {name: dict(host=d.get("host"), pid=d.get("pid"), worker=d.get("worker"),
                        wall_time_s=d.get("wall_time_s"), execution=by_task.get(name))
             for name, d in done.items()}
    write_json(path, dict(doc, executions=executions, tasks=tasks))


def plain(d: dict) -> dict:
    """A flat dict as strict JSON values (numpy scalars as Python numbers, NaN as None)."""
    out = {}
    for k, v in d.items():
        v = v.item() if hasattr(v, "item") else v
        out[k] = None if isinstance(v, float) and not math.isfinite(v) else v
    return out


def print_table(entries, tables, log):
    def num(v):
        return float("nan") if v is None else v
    head = f"{'sample':7} {'n':>3} {'porosity':>8} {'particles':>9} {'clumps':>6} {'discs':>6} {'alpha':>6} " \
           f"{'n_cons':>7} {'peak q [MPa]':>12} {'peak phi':>8} {'eps_a@pk':>8} {'I_max':>8} {'steps':>7} " \
           f"{'steps/s':>7} {'time [s]':>8}"
    log(head)
    log("-" * len(head))
    for e, t in zip(entries, tables):
        log(f"{e['id']:7} {t['n']:>3} {num(t['porosity']):8.3f} {t['particles']:9d} {t['clumps']:6d} "
            f"{t['discs']:6d} {num(t['alpha']):6.3f} {num(e['porosity_consolidated']):7.3f} "
            f"{num(e['peak_q_Pa']) / 1e6:12.3f} {num(e['peak_phi_deg']):8.1f} "
            f"{100 * num(e['eps_a_at_peak']):7.2f}% {num(e['inertial_number']):8.1e} "
            f"{e['steps']:7d} {num(e.get('steps_per_s')):7.0f} {num(e['wall_time_s']):8.1f}")


def _plots():
    """``taichidem.show.plots``, imported when the figures are drawn (matplotlib: 0.5 s)."""
    from taichidem.show import plots
    return plots
