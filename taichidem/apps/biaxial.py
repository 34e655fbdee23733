"""``python -m taichidem.apps.biaxial``: the paper's biaxial study in one command.

The flags, the checks before the disk is touched, and the run folder they choose; the study
itself is ``taichidem.studies.biaxial`` (samples -> consolidation -> shear -> summary ->
figures, in this process or as tasks on workers) and the run folder's layout, identity and
resume plan are ``taichidem.record.runs``.
With no flags: the paper preset (300 x 600 mm box) for n = 4, 6, 8 and discs (S-1..S-4), into
a new folder ``./taichidem-out/biaxial/run-YYYYmmdd-HHMMSS`` (``-2``, ``-3``, ... when taken).

Owns: the flags (``build_parser``), ``--resume DIR`` (the flags are read back from DIR/run.json
and every file of the run checked before any work: one that is missing, damaged or of another
fingerprint is refused with exit code 2, one line naming the file), ``--overwrite`` (deletes
what the study writes in --out and nothing else), one process at a time per folder
(``taichidem.record.files.FolderLock``), and the preflight: runtime settings, the extras the
flags need, the memory a sample needs, the GIF limits.
"""
from __future__ import annotations

import importlib.util
import os
import sys
from datetime import datetime
from pathlib import Path

from taichidem.apps.cli import (
    AppError,
    Parser,
    add_executor_flags,
    add_runtime_flags,
    add_sample_flags,
    app_main,
    edge_count,
    ranged,
    seed_list,
)
from taichidem.engine import runtime
from taichidem.presets import PRESETS, sample_id
from taichidem.record.files import FolderLock, write_json
from taichidem.record.identity import code_version, conditions, fingerprint
from taichidem.sample.packing import SampleSpec, check_memory
from taichidem.show.capture import (
    GIF_CONSOLIDATION_FRAMES,
    GIF_FORCE_FACTOR,
    GIF_FRAME_BYTES,
    GIF_HEIGHT,
    GIF_SIZE_CAP,
)

DEFAULT_ROOT = "./taichidem-out/biaxial"


def build_parser() -> Parser:
    p = Parser(
        prog="python -m taichidem.apps.biaxial",
        description="Biaxial compression of random polygon-clump samples (the paper's study): "
                    "make each sample at porosity 0.17, consolidate isotropically to 0.8 MPa by servo "
                    "walls, shear at a fixed axial strain rate with lateral servo walls, and write "
                    "history.csv per sample, summary.json and the paper's Fig. 5-6.")
    p.add_argument("--edges", type=edge_count, nargs="+", default=[4, 6, 8, 0], metavar="N",
                   help="polygon edge counts to run, 0 meaning discs (default: 4 6 8 0 = S-1..S-4)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="paper",
                   help="paper: the paper's 300 x 600 mm box; quick: a 100 x 200 mm box with the same "
                        "particle sizes (about a minute for all four samples); tiny: 60 x 120 mm, "
                        "for smoke tests (default: paper)")
    p.add_argument("--strain-rate", type=ranged("--strain-rate", 0.0, 100.0), default=None,
                   help="axial strain rate [1/s] (default 0.5; inertial number I < 1e-3 needs < 1.16)")
    p.add_argument("--confining-stress", type=ranged("--confining-stress", 0.0, 1e9), default=None,
                   help="isotropic consolidation stress, then the lateral stress while shearing [Pa], "
                        "in (0, 1e9] (default 8e5: the paper's 0.8 MPa)")
    p.add_argument("--max-strain", type=ranged("--max-strain", 0.0, 0.5), default=0.15,
                   help="final axial strain, a fraction in (0, 0.5] (default 0.15)")
    p.add_argument("--servo-interval", type=ranged("--servo-interval", 1, 1000, low_open=False, kind=int),
                   default=None,
                   help="steps between wall servo updates, in [1, 1000] (default: 1 for the paper "
                        "preset, 10 for quick and tiny; fewer steps: smaller lateral stress lag, more "
                        "kernel launches)")
    add_sample_flags(p)
    p.add_argument("--growth-friction", type=ranged("--growth-friction", 0.0, 10.0, low_open=False),
                   default=0.0,
                   help="particle friction while the samples are grown to the target porosity, in "
                        "[0, 10] (default 0: the densest random packing; shearing always uses the "
                        "paper's 0.5)")
    p.add_argument("--rolling-friction", type=ranged("--rolling-friction", 0.0, 10.0, low_open=False),
                   default=0.0, metavar="MU_R",
                   help="the particles' rolling friction mu_r, in [0, 10] (default 0: no rolling "
                        "resistance; the walls have none; growth runs without it)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help=f"output folder; it must be new or empty (or see --overwrite, --resume). "
                        f"Default: a new folder {DEFAULT_ROOT}/run-YYYYmmdd-HHMMSS for every run "
                        f"(-2, -3, ... added when taken), so running the command again never mixes "
                        f"with an earlier run")
    p.add_argument("--overwrite", action="store_true",
                   help="use a non-empty --out anyway: first delete what this app writes there "
                        "(run.json, summary.json, the figures, the S-* sample files and GIFs), "
                        "nothing else")
    add_runtime_flags(p)
    p.add_argument("--seeds", type=seed_list, default=None, metavar="SPEC",
                   help="run every sample for each of these seeds, e.g. 1-20 or 1,4,7 (default: "
                        "--seed); more than one seed adds the ensemble table (mean, std, 95 %% "
                        "interval per shape, paired comparisons) to summary.json")
    add_executor_flags(p, items="the samples",
                       workers_one="runs in this process, with checkpoints inside each sample, --gif and "
                                   "--resume from the last checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="continue an interrupted run in DIR with its original settings (from "
                        "DIR/run.json; only --quiet and --threads may be given with it): finished "
                        "samples are kept, a sample with a checkpoint (written after consolidation "
                        "and every 1 %% of axial strain) continues from it bit for bit, the others "
                        "start again (GIFs are not resumed). Refused, naming the file, when a file "
                        "there is missing, damaged, or from another run or code version")
    p.add_argument("--gif", action="store_true",
                   help="also write a force-chain animation per sample, OUT/S-x/S-x.gif: "
                        f"{GIF_CONSOLIDATION_FRAMES} frames of consolidation (as generated, two "
                        "during, consolidated) then --frames frames evenly over the shear strain "
                        f"range; {GIF_HEIGHT} px high, fixed view, force scale fixed per sample "
                        f"({GIF_FORCE_FACTOR:g} x the largest chain force when consolidated); about "
                        f"{GIF_FRAME_BYTES // 1000} kB per frame")
    p.add_argument("--frames", type=ranged("--frames", 1, 10000, low_open=False, kind=int), default=60,
                   help="shear frames per GIF (default 60), at most the history rows of the shear "
                        "(one every min(0.1 %%, --max-strain / 5) of axial strain: 150 for 15 %%); "
                        "frame k shows the first history row at or past k/N of --max-strain")
    p.add_argument("--vtk", action="store_true",
                   help="also write a ParaView time series per sample, OUT/S-x/vtk/S-x.pvd (one "
                        ".vtu per frame, the frames of --gif: discs with radius and velocity, "
                        "contacts with their forces, clump outlines, walls); docs/exports.md")
    p.add_argument("--fps", type=ranged("--fps", 0.0, 100.0), default=12.0,
                   help="GIF frames per second (default 12)")
    p.add_argument("--large-gif", action="store_true",
                   help=f"allow GIFs estimated above {GIF_SIZE_CAP // 1_000_000} MB each (frames x "
                        f"{GIF_FRAME_BYTES // 1000} kB)")
    p.add_argument("--interactive", action="store_true",
                   help="open a window that runs the test live with force chains instead "
                        "(python -m taichidem.apps.interactive --help lists the keys); it runs the "
                        "first --edges value, in the quick preset's box unless --preset is given "
                        "(paper is too slow to watch live); s/g write PNG/GIF files into --out")
    return p


RESUME_EXTRA_FLAGS = ("resume", "quiet", "threads", "argv")


def _resumed_args(parser, argv, given, study):
    """The arguments of the interrupted run in ``given.resume`` (from its run.json), resuming
    there; the flags it was started with decide everything but --quiet and --threads."""
    defaults = vars(parser.parse_args([]))
    extra = sorted(k for k, v in vars(given).items()
                   if k not in RESUME_EXTRA_FLAGS and v != defaults.get(k))
    if extra:
        flags = ", ".join("--" + k.replace("_", "-") for k in extra)
        raise AppError(f"--resume takes the settings from the run's run.json; drop {flags} "
                       f"(only --quiet and --threads may be given with --resume)")
    folder = Path(given.resume)
    doc = study.RUN_FOLDER.read_run_file(folder)
    parser.raise_errors = True
    try:
        args = parser.parse_args(doc["argv"])
    except ValueError as exc:
        raise AppError(f"run file {folder / 'run.json'} is damaged (its flags: {exc}); it cannot "
                       f"be resumed: start again with --out {folder} --overwrite") from None
    finally:
        parser.raise_errors = False
    args.out, args.resume, args.argv = str(folder), str(folder), list(doc["argv"])
    args.gif = False
    args.quiet = given.quiet or args.quiet
    if given.threads is not None:
        args.threads = given.threads
    return args, doc


def _preflight(args, study) -> None:
    """Everything that would refuse the run, checked before its folder or any file is made:
    the runtime settings, the flags that need one process, the extras the flags need."""
    try:
        runtime.check_settings(args.arch, "f64", args.threads, bool(args.fast_math))
    except ValueError as exc:
        raise AppError(f"--threads: {exc}") from None
    if study.parallel(args):
        for flag in ("gif", "vtk"):
            if getattr(args, flag, False):
                raise AppError(f"--{flag} captures frames inside a run: give --workers 1 (and one seed) "
                               f"with --{flag}")
    if getattr(args, "vtk", False) and importlib.util.find_spec("meshio") is None:
        raise AppError("--vtk needs meshio: pip install 'taichidem[export]' (or pip install meshio)")
    if args.scheduler and importlib.util.find_spec("distributed") is None:
        raise AppError("--scheduler needs Dask's distributed: pip install 'taichidem[cluster]'")
    preset = PRESETS[args.preset]
    for edges in args.edges:  # a sample that cannot fit in memory (a tiny --element-size)
        check_memory(SampleSpec(edges=edges, seed=study.seeds_of(args)[0], element_size=args.element_size,
                                growth_friction=args.growth_friction, **preset))  # the material: no matter


def _run(argv) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = [a for a in argv if a != "--overwrite"]
    if len(set(args.edges)) != len(args.edges):
        twice = sorted({e for e in args.edges if args.edges.count(e) > 1})
        parser.error(f"--edges: each edge count once (given more than once: {' '.join(map(str, twice))})")
    if args.out == "" or args.resume == "":
        parser.error(f"--{'out' if args.out == '' else 'resume'}: give a folder (an empty path would "
                     "mean the current directory)")
    if args.resume and args.overwrite:
        raise AppError("--resume and --overwrite: choose one (--resume continues the run in DIR, "
                       "--overwrite replaces it with a new one)")
    if args.interactive:
        # The window app picks its own default box: was --preset given (abbreviations too)?
        probe = build_parser()
        probe.set_defaults(preset=None)
        from taichidem.apps.interactive import DEFAULT_OUT, run_window  # the window's own app
        if args.out is None:
            args.out = DEFAULT_OUT
        return run_window(args, preset_given=probe.parse_args(argv).preset is not None)
    # Deferred: the study imports Taichi (1.2 s); a refused flag answers without it.
    from taichidem.studies import biaxial as study
    doc = None
    if args.resume:
        args, doc = _resumed_args(parser, argv, args, study)
    settings = study.settings_of(args)
    _preflight(args, study)
    folder = study.RUN_FOLDER
    if doc is not None:
        out = Path(args.resume)
        lock = FolderLock(out).acquire()
        fp = folder.check_identity(out, doc, settings)
        # tasks on workers: their folders say themselves whether they are done (run_tasks)
        plans = None if study.parallel(args) else {sample_id(e): folder.sample_plan(out, sample_id(e), fp)
                                                   for e in args.edges}
        folder.clean_temps(out)
    else:
        if args.gif:
            study.check_gif(settings, Path(args.out or DEFAULT_ROOT), frames=args.frames, large=args.large_gif)
        out = folder.new(None if args.out is None else Path(args.out), overwrite=args.overwrite,
                         default_root=Path(DEFAULT_ROOT))
        out.mkdir(parents=True, exist_ok=True)
        lock = FolderLock(out).acquire()
        if args.overwrite:
            folder.clean_temps(out)
            folder.delete_owned(out)
        plans = None
        code = code_version()
        fp = fingerprint(settings, code)
        write_json(out / "run.json", dict(format=folder.format, argv=args.argv, settings=settings,
                                          code=code, fingerprint=fp,
                                          conditions=conditions(fast_math=args.fast_math,
                                                                precision="f64", threads=args.threads),
                                          samples=[sample_id(e) for e in args.edges],
                                          created=datetime.now().isoformat(timespec="seconds")))
    watch = study.Watch(quiet=args.quiet, gif=args.gif, vtk=args.vtk, frames=args.frames, fps=args.fps,
                        command=" ".join(["python -m taichidem.apps.biaxial"] + (args.argv or [])))
    try:
        print(f"output: {out}", flush=True)
        os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
        if study.parallel(args):
            return study.run_as_tasks(settings, out, fp, workers=args.workers, scheduler=args.scheduler,
                                      watch=watch)
        runtime.init(arch=args.arch, threads=args.threads, fast_math=args.fast_math)
        return study.run_in_process(settings, out, fp, plans=plans, watch=watch)
    finally:
        lock.release()


def main(argv=None) -> int:
    return app_main(_run, argv)


if __name__ == "__main__":
    sys.exit(main())
