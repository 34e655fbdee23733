"""``python -m taichidem.apps.biaxial``: the paper's biaxial study in one command.

Composes library calls only: samples (``taichidem.protocol.preparation``) -> the biaxial test
(``taichidem.protocol.biaxial.BiaxialRun``, driven to the end; its events feed the progress bar,
the history CSV, checkpoints and the optional GIF) -> summary (``taichidem.record``) -> figures
(``taichidem.show.plots``).
With no flags: the paper preset (300 x 600 mm box) for n = 4, 6, 8 and discs (S-1..S-4), into
a new folder ``./taichidem-out/biaxial/run-YYYYmmdd-HHMMSS`` (``-2``, ``-3``, ... when taken).

Owns the run folder and its identity:
- ``run.json``: the flags, the settings that decide the results (``settings_of``), the code
  version and their fingerprint (``taichidem.record.identity``); ``S-x/history.csv`` (with its
  sidecar ``S-x/history.json``), ``S-x/checkpoint.npz`` (in its meta) and ``S-x/done.json``
  each carry the fingerprint and the sample id;
- ``--resume DIR`` checks every one of them before any work and refuses (exit code 2, one line
  naming the file) one that is missing, damaged, or of another fingerprint;
- a new run takes a new or empty folder; ``--overwrite`` first deletes what this app writes
  there (``OWNED_FILES``, ``OWNED_SAMPLE_FILES`` in ``S-*`` folders) and nothing else;
- one process at a time per folder (``taichidem.record.files.FolderLock``); temporary files a
  killed run left there are deleted when the folder is used again;
- the GIF limits (frames <= history rows, an estimated size cap, the free disk space) and the
  run guard on every sample (``taichidem.apps.cli.run_guard``: a blow-up ends the study with
  one line and exit code 1, the summary of what ran kept).

Over 500 lines because the app's contract is checked here end to end: the flags, the checks
before the disk is touched, the run folder, the resume plan and identity checks, and the two
ways of running (in this process with checkpoints, or as tasks on workers).
"""
from __future__ import annotations

import contextlib
import importlib.util
import math
import os
import shutil
import sys
import time
import warnings
from datetime import datetime
from pathlib import Path

from taichidem.apps.cli import (
    PRESETS,
    SERVO_INTERVAL,
    AppError,
    Parser,
    add_executor_flags,
    add_runtime_flags,
    add_sample_flags,
    app_main,
    check_output,
    edge_count,
    ranged,
    run_guard,
    sample_id,
    seed_list,
)
from taichidem.record.files import LOCK_NAME, FolderLock, clean_temps, naming, read_json, write_json
from taichidem.show.capture import GIF_CONSOLIDATION_FRAMES, GIF_FORCE_FACTOR, GIF_HEIGHT

DEFAULT_ROOT = "./taichidem-out/biaxial"
RUN_FORMAT = "taichidem-biaxial-run"
DONE_FORMAT = "taichidem-biaxial-done"
FIGURES = ("fig5a_q_vs_eps_a.png", "fig5b_eps_v_vs_eps_a.png", "fig6a_peak_q.png", "fig6b_peak_phi.png")
#: What this app writes at the top of a run folder (deleted by --overwrite, nothing else is).
OWNED_FILES = ("run.json", "summary.json") + FIGURES
#: What it writes in each sample folder S-x (and S-x.gif); a sample folder left empty goes too.
OWNED_SAMPLE_FILES = ("history.csv", "history.json", "checkpoint.npz", "done.json", "last_good.npz",
                      "task.json")
CHECKPOINT_ROWS = 10   # a checkpoint after consolidation and every 10 history rows
#: Bytes per 800-px GIF frame, for the size estimate: 141 kB measured on the paper preset's
#: hexagons (assets/biaxial_paper.gif: 1.70 MB, 12 frames), 63 kB on the quick preset's
#: (assets/biaxial_quick.gif: 1.75 MB, 28 frames); rounded up to the larger.
GIF_FRAME_BYTES = 150_000
#: Largest estimated GIF per sample without --large-gif: 50 MB, where GitHub starts warning
#: about a file and most image viewers and browsers slow to a crawl.
GIF_SIZE_CAP = 50_000_000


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


# ---------------------------------------------------------------------------------------------
# Settings and identity
# ---------------------------------------------------------------------------------------------
def record_strain(max_strain: float) -> float:
    """Axial strain between history rows: 0.1 %, or a fifth of a shorter test."""
    return min(0.001, max_strain / 5)


def shear_rows(max_strain: float) -> int:
    """History rows of the shear (after the eps_a = 0 row)."""
    return int(math.floor(max_strain / record_strain(max_strain) + 1e-9))


def settings_of(args) -> dict:
    """Everything that decides the results of a run (physics and sampling), defaults filled in:
    the fingerprint is taken of this and of the code version. Not in it: --threads (results are
    bitwise equal for any thread count), --quiet, --out and the GIF flags (the GIF only
    watches). --fast-math is in it (its bytes depend on the CPU)."""
    from taichidem.protocol.biaxial import BiaxialSpec
    box = PRESETS[args.preset]
    return dict(preset=args.preset, box=[box["width"], box["height"]], edges=[int(e) for e in args.edges],
                seed=int(args.seed), seeds=seeds_of(args), element_size=float(args.element_size),
                growth_friction=float(args.growth_friction),
                strain_rate=float(args.strain_rate or BiaxialSpec.strain_rate),
                confining_stress=float(args.confining_stress or BiaxialSpec.confining_stress),
                max_strain=float(args.max_strain), record_strain=record_strain(args.max_strain),
                servo_interval=int(args.servo_interval or SERVO_INTERVAL[args.preset]),
                arch=args.arch, fast_math=bool(args.fast_math))


def seeds_of(args) -> list[int]:
    return list(args.seeds) if getattr(args, "seeds", None) else [int(args.seed)]


def parallel(args) -> bool:
    """Whether the samples run as tasks on worker processes or a cluster (else in this process)."""
    tasks = len(args.edges) * len(seeds_of(args))
    workers = args.workers or min(os.cpu_count() or 1, tasks)
    return bool(args.scheduler) or (workers > 1 and tasks > 1) or len(seeds_of(args)) > 1


def protocol_of(settings: dict):
    from taichidem.protocol.biaxial import BiaxialSpec
    return BiaxialSpec(max_strain=settings["max_strain"], record_strain=settings["record_strain"],
                       servo_interval=settings["servo_interval"], strain_rate=settings["strain_rate"],
                       confining_stress=settings["confining_stress"])


# ---------------------------------------------------------------------------------------------
# The run folder: a new one, a reused one, a resumed one
# ---------------------------------------------------------------------------------------------
def _listing(folder: Path) -> list[str]:
    return sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir() if p.name != LOCK_NAME)


def _is_sample_folder(name: str) -> bool:
    base, _, seed = name.partition("-seed")  # a task folder of a run on workers: S-x-seedN
    if seed:
        return seed.isdigit() and _is_sample_folder(base)
    return name.startswith("S-") and (name[2:] in ("1", "2", "3", "4")
                                      or (name[2:3] == "n" and name[3:].isdigit()))


def _owned_sample_files(sdir: Path) -> tuple[str, ...]:
    return OWNED_SAMPLE_FILES + (f"{sdir.name}.gif",)


def _clean_temps(out: Path) -> None:
    """Delete the temporary files of this app's files that a killed run left behind."""
    clean_temps(out, OWNED_FILES)
    for sdir in out.iterdir():
        if sdir.is_dir() and _is_sample_folder(sdir.name):
            clean_temps(sdir, _owned_sample_files(sdir))


def _delete_owned(out: Path) -> list[str]:
    """--overwrite: delete this app's files in ``out``, then sample folders left empty, and
    run.json last (a folder cleared half-way by a kill is still known as ours, and a --resume of
    it reruns what is gone). Returns what went."""
    gone = []
    for name in OWNED_FILES:
        p = out / name
        if p.is_file() and name != "run.json":
            p.unlink()
            gone.append(name)
    for sdir in sorted(out.iterdir()):
        if not (sdir.is_dir() and _is_sample_folder(sdir.name)):
            continue
        for name in _owned_sample_files(sdir):
            p = sdir / name
            if p.is_file():
                p.unlink()
                gone.append(f"{sdir.name}/{name}")
        if not any(sdir.iterdir()):
            sdir.rmdir()
    if (out / "run.json").is_file():
        (out / "run.json").unlink()
        gone.append("run.json")
    return gone


def _fresh_folder(root: Path) -> Path:
    """A new folder root/run-YYYYmmdd-HHMMSS (or -2, -3, ...), created here (claimed atomically)."""
    check_output(root, folder=True)
    root.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now().strftime("run-%Y%m%d-%H%M%S")
    for k in range(1, 1000):
        path = root / (stamp if k == 1 else f"{stamp}-{k}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise AppError(f"{root}: 999 run folders named {stamp}-* already; give --out")


def _new_run_folder(args) -> Path:
    """The folder of a new run: a fresh default one, or --out if new or empty, or with
    --overwrite after deleting what this app wrote there. Refused otherwise."""
    if args.out is None:
        return _fresh_folder(Path(DEFAULT_ROOT))
    out = Path(args.out)
    check_output(out, folder=True)
    if out.is_dir():
        there = _listing(out)
        if there and not args.overwrite:
            shown = ", ".join(there[:4]) + (", ..." if len(there) > 4 else "")
            raise AppError(f"--out {out} is not empty ({shown}); a new run never mixes with "
                           f"an earlier one: add --overwrite to replace what this app wrote "
                           f"there, --resume {out} to continue it, or choose a new folder")
        if there and not _ours(out / "run.json"):
            raise AppError(f"--overwrite: {out / 'run.json'} is missing, damaged or not this app's, "
                           f"so {out} is not known to be a run folder of this app and nothing "
                           "there is deleted; empty the folder yourself or choose a new one")
    return out


def _ours(path: Path) -> bool:
    try:
        return read_json(path).get("format") == RUN_FORMAT
    except ValueError:
        return False


def _read_run_file(folder: Path) -> dict:
    path = folder / "run.json"
    if not folder.is_dir():
        raise AppError(f"--resume {folder}: no such folder; give a folder written by this app")
    if not path.exists():
        raise AppError(f"--resume {folder}: {path} is missing (no run.json: not a folder written "
                       "by this app); give the folder of the interrupted run")
    try:
        doc = read_json(path, what="run file")
    except ValueError as exc:
        raise AppError(f"{exc}; it cannot be resumed: start again with --out {folder} --overwrite") from None
    if (doc.get("format") != RUN_FORMAT or not isinstance(doc.get("argv"), list)
            or not all(isinstance(a, str) for a in doc["argv"]) or not isinstance(doc.get("fingerprint"), str)):
        raise AppError(f"run file {path} is damaged or from an older taichidem (no {RUN_FORMAT} "
                       f"format, flags and fingerprint); it cannot be resumed: start again with "
                       f"--out {folder} --overwrite")
    return doc


RESUME_EXTRA_FLAGS = ("resume", "quiet", "threads", "argv")


def _resumed_args(parser, argv, given):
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
    doc = _read_run_file(folder)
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


def _check_run_identity(folder: Path, doc: dict, settings: dict) -> str:
    """The fingerprint of the run in ``folder``: refused when this code or these settings would
    not continue it bit for bit."""
    from taichidem.record.identity import code_version, describe_code, fingerprint
    path = folder / "run.json"
    code = code_version()
    if doc.get("code") != code:
        was = describe_code(doc["code"]) if isinstance(doc.get("code"), dict) else "unknown code"
        raise AppError(f"run file {path}: the run was made by {was}, this is {describe_code(code)}; "
                       f"a resumed run would not continue bit for bit: start again with --out "
                       f"{folder} --overwrite (or resume with that code)")
    if doc.get("settings") != settings or fingerprint(settings, code) != doc["fingerprint"]:
        raise AppError(f"run file {path} is damaged: its fingerprint {doc['fingerprint']} does not "
                       f"match its flags and settings; start again with --out {folder} --overwrite")
    from taichidem.engine.runtime import cpu_info
    was = (doc.get("conditions") or {}).get("cpu")
    if settings.get("fast_math") and was != cpu_info():
        where = f"{was.get('model')} ({' '.join(was.get('isa', []))})" if isinstance(was, dict) else "an unrecorded CPU"
        raise AppError(f"run file {path}: this --fast-math run was made on {where}, this is "
                       f"{cpu_info()['model']} ({' '.join(cpu_info()['isa'])}); fast-math bytes depend on "
                       f"the CPU: resume it there, or start again with --out {folder} --overwrite")
    return doc["fingerprint"]


def _refuse(path, what: str, folder: Path):
    return AppError(f"{path} {what}; the run in {folder} cannot be resumed as it is: delete that "
                    f"sample folder to run the sample again, or start again with --out {folder} "
                    "--overwrite")


def _check_history(hist: Path, fp: str, sid: str, folder: Path):
    """The history of a sample folder, checked: present, readable, with our fingerprint."""
    from taichidem.record.history import read_columns, read_history_meta
    if not hist.is_file():
        raise _refuse(hist, "is missing", folder)
    try:
        meta = read_history_meta(hist)
        columns = read_columns(hist)
    except (ValueError, OSError) as exc:
        raise _refuse(hist, f"is damaged ({exc})", folder) from None
    if meta.get("fingerprint") != fp or meta.get("sample_id") != sid:
        raise _refuse(hist.with_suffix(".json"), f"belongs to another run (fingerprint "
                      f"{meta.get('fingerprint')}, sample {meta.get('sample_id')}; this run: {fp}, {sid})",
                      folder)
    return columns


def _same_rows(columns: dict, rows: list[dict]) -> bool:
    import numpy as np
    for name in rows[0] if rows else ():
        if name not in columns or len(columns[name]) < len(rows):
            return False
        want = np.array([r[name] for r in rows], dtype=np.float64)
        if not np.array_equal(np.asarray(columns[name][:len(rows)], dtype=np.float64), want, equal_nan=True):
            return False
    return True


def _sample_plan(folder: Path, sid: str, fp: str) -> dict:
    """What --resume does with a sample (kept, continued from its checkpoint, or run again),
    after checking every file of it that is there."""
    from taichidem.engine import checkpoint
    from taichidem.record.history import read_history
    sdir = folder / sid
    done, ckpt, hist = sdir / "done.json", sdir / "checkpoint.npz", sdir / "history.csv"
    if done.exists():
        try:
            doc = read_json(done, what="sample record")
        except ValueError as exc:
            raise _refuse(done, f"is damaged ({exc})", folder) from None
        if doc.get("format") != DONE_FORMAT or not isinstance(doc.get("entry"), dict) \
                or not isinstance(doc.get("table"), dict) or not isinstance(doc.get("rows"), int):
            raise _refuse(done, "is damaged (not a finished-sample record of this app)", folder)
        if doc.get("fingerprint") != fp or doc.get("id") != sid:
            raise _refuse(done, f"belongs to another run (fingerprint {doc.get('fingerprint')}, "
                          f"sample {doc.get('id')}; this run: {fp}, {sid})", folder)
        columns = _check_history(hist, fp, sid, folder)
        rows = len(next(iter(columns.values()))) if columns else 0
        if rows != doc["rows"]:
            raise _refuse(hist, f"has {rows} rows, {done.name} recorded {doc['rows']} (the history "
                          "is damaged)", folder)
        return dict(kind="done", record=doc, history=read_history(hist))
    if ckpt.exists():
        try:
            meta = checkpoint.meta_of(checkpoint.load(ckpt))
            rows = list(meta["rows"])
            meta["phase"], meta["protocol"]
        except Exception as exc:  # a damaged .npz fails in zipfile, numpy or json, in many ways
            raise _refuse(ckpt, f"is damaged ({type(exc).__name__}: {one_line_short(exc)})", folder) from None
        if meta.get("fingerprint") != fp or meta.get("sample_id") != sid:
            raise _refuse(ckpt, f"belongs to another run (fingerprint {meta.get('fingerprint')}, "
                          f"sample {meta.get('sample_id')}; this run: {fp}, {sid})", folder)
        columns = _check_history(hist, fp, sid, folder)
        have = len(next(iter(columns.values()))) if columns else 0
        if have < len(rows) or not _same_rows(columns, rows):
            raise _refuse(hist, f"has {have} rows that do not begin with the {len(rows)} rows of "
                          f"{ckpt.name} (the history is damaged or short)", folder)
        return dict(kind="checkpoint", path=ckpt)
    if hist.exists() or hist.with_suffix(".json").exists():
        _check_history(hist, fp, sid, folder)  # killed before consolidation: ours, run again
    return dict(kind="fresh")


def one_line_short(exc, limit: int = 120) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _check_gif(args, settings: dict, out: Path) -> None:
    """GIF limits, before any work: frames <= history rows, the estimated size per file under
    GIF_SIZE_CAP (unless --large-gif), all of them under the free disk space."""
    rows = shear_rows(settings["max_strain"])
    if args.frames > rows:
        raise AppError(f"--frames {args.frames}: more than the {rows} history rows of the shear "
                       f"(one every {100 * settings['record_strain']:g} % of axial strain up to "
                       f"--max-strain {settings['max_strain']:g}), and a GIF frame is a history row; "
                       f"allowed [1, {rows}]")
    per_gif = (GIF_CONSOLIDATION_FRAMES + args.frames) * GIF_FRAME_BYTES
    if per_gif > GIF_SIZE_CAP and not args.large_gif:
        raise AppError(f"--frames {args.frames}: each GIF would be about {per_gif / 1e6:.0f} MB "
                       f"({GIF_CONSOLIDATION_FRAMES + args.frames} frames x {GIF_FRAME_BYTES // 1000} "
                       f"kB), above the {GIF_SIZE_CAP // 1_000_000} MB cap; use --frames "
                       f"{GIF_SIZE_CAP // GIF_FRAME_BYTES - GIF_CONSOLIDATION_FRAMES} or fewer, or add "
                       "--large-gif")
    total = per_gif * len(settings["edges"])
    where = out
    while not where.exists() and where != where.parent:
        where = where.parent
    free = shutil.disk_usage(where).free
    if total > free:
        raise AppError(f"--gif: the GIFs need about {total / 1e6:.0f} MB, {where} has "
                       f"{free / 1e6:.0f} MB free; use fewer --frames or another --out")


# ---------------------------------------------------------------------------------------------
# The study
# ---------------------------------------------------------------------------------------------
class _Progress:
    """The progress bar of one sample, fed by generation callbacks and the run's events."""

    def __init__(self, sid: str, max_strain: float, quiet: bool):
        from tqdm import tqdm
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


def run_study(args, *, out: Path, settings: dict, fp: str, plans: dict | None = None, log=print) -> int:
    """Run (or resume, with ``plans`` from ``_sample_plan``) every sample of ``settings`` into
    ``out``; write the summary and figures of what ran, also when interrupted (code 130) or
    stopped by the run guard (the SimulationError is raised again after that)."""
    from taichidem.protocol.biaxial import BiaxialRun
    from taichidem.protocol.measure import HISTORY_COLUMNS
    from taichidem.protocol.preparation import make_sample
    from taichidem.record.guard import SimulationError
    from taichidem.record.history import HistoryWriter
    from taichidem.record.identity import conditions
    from taichidem.record.summary import write_summary
    from taichidem.sample.packing import SampleSpec
    from taichidem.show import plots
    from taichidem.show.capture import GifCapture

    preset = PRESETS[args.preset]
    proto = protocol_of(settings)
    entries, histories, tables = [], [], []
    gifs = []
    meta = dict(preset=args.preset, box=[preset["width"], preset["height"]], seed=args.seed,
                element_size=args.element_size, growth_friction=args.growth_friction,
                strain_rate=proto.strain_rate,
                max_strain=proto.max_strain, confining_stress=proto.confining_stress,
                servo_interval=proto.servo_interval, fingerprint=fp,
                conditions=conditions(), command=" ".join(["python -m taichidem.apps.biaxial"] + (args.argv or [])))
    interrupted = False
    failure = None
    t_all = time.perf_counter()
    for edges in args.edges:
        sid = sample_id(edges)
        sdir = out / sid
        with naming(sdir):
            sdir.mkdir(exist_ok=True)
        plan = (plans or {}).get(sid, dict(kind="fresh"))
        spec = SampleSpec(edges=edges, seed=args.seed, element_size=args.element_size,
                          growth_friction=args.growth_friction, **preset)
        done = sdir / "done.json"
        if plan["kind"] == "done":  # finished before the interruption
            entries.append(plan["record"]["entry"])
            tables.append(plan["record"]["table"])
            histories.append(plan["history"])
            log(f"{sid}: finished before, kept")
            continue
        progress = _Progress(sid, proto.max_strain, args.quiet)
        checkpoint_path = sdir / "checkpoint.npz"
        identity = dict(fingerprint=fp, sample_id=sid)
        run = gif = vtk = writer = None
        failed = False
        try:
            if plan["kind"] == "checkpoint":
                run = BiaxialRun.resume(checkpoint_path)
                log(f"{sid}: resumed from {checkpoint_path} ({len(run.rows)} history rows kept)")
                if getattr(args, "vtk", False):  # the series goes on from the checkpoint
                    from taichidem.record.vtk import VtkCapture
                    vtk = VtkCapture.resumed(sdir / "vtk", sid, max_strain=proto.max_strain, frames=args.frames,
                                             stepper=run.stepper,
                                             eps_a=float(run.rows[-1]["eps_a"]) if run.rows else 0.0,
                                             eps_before=float(run.rows[-2]["eps_a"]) if len(run.rows) > 1 else None)
                    if vtk.frame_count == 0:
                        log(f"warning: {sid}: no ParaView frames from before the interruption were "
                            "found; the series starts at the resumed state")
            else:
                run = BiaxialRun(make_sample(spec, progress=progress.generation), proto)
                if getattr(args, "gif", False):
                    gif = GifCapture(sdir / f"{sid}.gif", sid=sid, edges=edges,
                                     box=(0.0, spec.width, 0.0, spec.height), max_strain=proto.max_strain,
                                     frames=args.frames, fps=args.fps,
                                     confining_stress=proto.confining_stress)
                    gif.start(run.stepper)
                if getattr(args, "vtk", False):
                    from taichidem.record.vtk import VtkCapture
                    vtk = VtkCapture(sdir / "vtk", sid, max_strain=proto.max_strain, frames=args.frames)
                    vtk.start(run.stepper)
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
                    print(f"warning: {sid}: {one_line_short(event.message, 400)}", file=sys.stderr,
                          flush=True)
                if event.kind == "row":
                    writer.write(event.row)
                if event.kind == "consolidated" or (event.kind == "row" and run.phase == "shear"
                                                    and len(run.rows) % CHECKPOINT_ROWS == 0):
                    with naming(checkpoint_path):
                        run.save_checkpoint(checkpoint_path, meta=identity)
                if gif is not None:
                    gif.on_event(event, run.stepper)
                if vtk is not None:
                    vtk.on_event(event, run.stepper)

            run.run(on_event=on_event, stop=guard)
        except KeyboardInterrupt:
            interrupted = True
        except SimulationError as exc:
            failure = exc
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
        if run is not None:
            entry = run.summary(sid)
            entries.append(entry)
            histories.append(run.history())
            tables.append(run.sample.table_row())
            if run.phase == "done":
                write_json(done, dict(format=DONE_FORMAT, fingerprint=fp, id=sid, rows=len(run.rows),
                                      entry=_plain(entry), table=_plain(tables[-1])))
            run.destroy()
        if interrupted or failure is not None:
            break
    meta["wall_time_s"] = time.perf_counter() - t_all
    meta["interrupted"] = interrupted
    if failure is not None:
        meta["stopped_by_guard"] = " ".join(str(failure).split())
    summary = write_summary(out / "summary.json", entries, meta) if entries else None
    figs = []
    if entries:
        figs += plots.stress_strain_figures(entries, histories, out)
        figs += plots.peak_figures(entries, out)
    _print_table(entries, tables, log)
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


def run_tasks_study(args, *, out: Path, settings: dict, fp: str, log=print) -> int:
    """Every (sample, seed) as a task on local worker processes or a Dask cluster
    (``taichidem.studies.ensemble``): longest first, each task folder (``S-x``, or ``S-x-seedN``
    with several seeds) written
    atomically when it finishes; ``--resume`` runs only the missing tasks. One progress bar over
    the tasks and one line per finished task (``ensemble.Progress``). Writes summary.json
    (one entry per task, the executor and where each task ran in its meta, the ensemble table
    with more than one seed), the figures (Fig. 5 of the first seed, Fig. 6 with 95 %
    intervals) and the provenance into run.json (``_record_provenance``)."""
    from taichidem.record.history import read_history
    from taichidem.record.identity import conditions
    from taichidem.record.summary import write_summary
    from taichidem.sample.packing import SampleSpec
    from taichidem.show import plots
    from taichidem.studies import ensemble

    preset = PRESETS[settings["preset"]]
    proto = protocol_of(settings)
    seeds = settings["seeds"]
    tasks = [ensemble.Task(sample_id(e), SampleSpec(edges=e, seed=seed, element_size=settings["element_size"],
                                                    growth_friction=settings["growth_friction"], **preset),
                           proto, folder=None if len(seeds) > 1 else sample_id(e),
                           fast_math=settings["fast_math"])
             for seed in seeds for e in settings["edges"]]
    workers = args.workers or min(os.cpu_count() or 1, len(tasks))
    t_all = time.perf_counter()
    started = datetime.now().isoformat(timespec="seconds")
    ran = []
    interrupted = False
    info = None
    progress = None
    try:
        with ensemble.open_executor(workers=workers, scheduler=args.scheduler) as (executor, info):
            log(f"{len(tasks)} tasks on {info}")
            progress = ensemble.Progress(len(tasks), info.slots, quiet=args.quiet, desc="samples",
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
        _record_provenance(out, info, dict(started=started, wall_time_s=wall, interrupted=interrupted, ran=ran),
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
                command=" ".join(["python -m taichidem.apps.biaxial"] + (args.argv or [])))
    if len(seeds) > 1 and entries:
        table = ensemble.ensemble_table(entries, order=[sample_id(e) for e in settings["edges"]])
        meta["ensemble"] = table
        log(ensemble.format_table(table))
    summary = write_summary(out / "summary.json", entries, meta) if entries else None
    if entries:
        first = [(d["summary"], d) for t, d in zip(tasks, done) if d is not None and t.sample.seed == seeds[0]]
        plots.stress_strain_figures([e for e, _ in first],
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
        plots.peak_figures(bars, out)
    if summary:
        log(f"summary: {summary}")
    log(f"wall time: {meta['wall_time_s']:.1f} s")
    if interrupted:
        log("interrupted: the finished tasks are kept; --resume runs the rest")
        return 130
    return 0


def _record_provenance(out: Path, info, session: dict, done: dict) -> None:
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


def _plain(d: dict) -> dict:
    """A flat dict as strict JSON values (numpy scalars as Python numbers, NaN as None)."""
    out = {}
    for k, v in d.items():
        v = v.item() if hasattr(v, "item") else v
        out[k] = None if isinstance(v, float) and not math.isfinite(v) else v
    return out


def _print_table(entries, tables, log):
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


def _preflight(args) -> None:
    """Everything that would refuse the run, checked before its folder or any file is made:
    the runtime settings, the flags that need one process, the extras the flags need."""

    from taichidem.engine import runtime
    try:
        runtime.check_settings(args.arch, "f64", args.threads, bool(args.fast_math))
    except ValueError as exc:
        raise AppError(f"--threads: {exc}") from None
    if parallel(args):
        for flag in ("gif", "vtk"):
            if getattr(args, flag, False):
                raise AppError(f"--{flag} captures frames inside a run: give --workers 1 (and one seed) "
                               f"with --{flag}")
    if getattr(args, "vtk", False) and importlib.util.find_spec("meshio") is None:
        raise AppError("--vtk needs meshio: pip install 'taichidem[export]' (or pip install meshio)")
    if args.scheduler and importlib.util.find_spec("distributed") is None:
        raise AppError("--scheduler needs Dask's distributed: pip install 'taichidem[cluster]'")
    from taichidem.sample.packing import SampleSpec, check_memory
    preset = PRESETS[args.preset]
    for edges in args.edges:  # a sample that cannot fit in memory (a tiny --element-size)
        check_memory(SampleSpec(edges=edges, seed=seeds_of(args)[0], element_size=args.element_size,
                                growth_friction=args.growth_friction, **preset))


def _run(argv) -> int:
    from taichidem.record.identity import code_version, conditions, fingerprint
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
        from taichidem.apps.interactive import DEFAULT_OUT, run_window
        if args.out is None:
            args.out = DEFAULT_OUT
        return run_window(args, preset_given=probe.parse_args(argv).preset is not None)
    doc = None
    if args.resume:
        args, doc = _resumed_args(parser, argv, args)
    settings = settings_of(args)
    _preflight(args)
    if doc is not None:
        out = Path(args.resume)
        lock = FolderLock(out).acquire()
        fp = _check_run_identity(out, doc, settings)
        # tasks on workers: their folders say themselves whether they are done (run_tasks)
        plans = None if parallel(args) else {sample_id(e): _sample_plan(out, sample_id(e), fp)
                                             for e in args.edges}
        _clean_temps(out)
    else:
        if args.gif:
            _check_gif(args, settings, Path(args.out or DEFAULT_ROOT))
        out = _new_run_folder(args)
        out.mkdir(parents=True, exist_ok=True)
        lock = FolderLock(out).acquire()
        if args.overwrite:
            _clean_temps(out)
            _delete_owned(out)
        plans = None
        code = code_version()
        fp = fingerprint(settings, code)
        write_json(out / "run.json", dict(format=RUN_FORMAT, argv=args.argv, settings=settings,
                                          code=code, fingerprint=fp,
                                          conditions=conditions(fast_math=args.fast_math,
                                                                precision="f64", threads=args.threads),
                                          samples=[sample_id(e) for e in args.edges],
                                          created=datetime.now().isoformat(timespec="seconds")))
    try:
        print(f"output: {out}", flush=True)
        os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
        if parallel(args):
            return run_tasks_study(args, out=out, settings=settings, fp=fp)
        from taichidem.engine import runtime
        runtime.init(arch=args.arch, threads=args.threads, fast_math=args.fast_math)
        from taichidem.protocol import biaxial as protocol
        with warnings.catch_warnings():
            # the protocol's warnings arrive as events too, printed as one line each
            category = getattr(protocol, "InertialNumberWarning", None)
            if category is not None:
                warnings.simplefilter("ignore", category)
            return run_study(args, out=out, settings=settings, fp=fp, plans=plans)
    finally:
        lock.release()


def main(argv=None) -> int:
    return app_main(_run, argv)


if __name__ == "__main__":
    sys.exit(main())
