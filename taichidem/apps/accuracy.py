"""``python -m taichidem.apps.accuracy``: what each accuracy knob costs in wall time.

Composes taichidem.studies.accuracy (the five experiments, the report, the figures): element size h,
time step / critical step, axial strain rate, precision f64/f32, neighbour-list skin. Writes
``accuracy.csv``, ``accuracy.md`` (tables, and the sentences that justify the biaxial app's
defaults) and ``accuracy.png`` / ``accuracy_knobs.png`` into ``--out``.

The files are written into a temporary folder inside ``--out`` and moved in one by one when all
are complete (``_staged``), so a full disk or a kill never leaves a truncated one; a temporary
folder left by ``kill -9`` is deleted the next time ``--out`` is used (one process at a time per
folder). A damaged ``study.pkl`` for ``--replot`` is one line naming it; failures are one line
(``taichidem.apps.cli.app_main``).
"""
from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import sys
import tempfile
from pathlib import Path

from taichidem.apps.cli import AppError, Parser, app_main, check_output, ranged

DEFAULT_OUT = "./taichidem-out/accuracy"


STAGE_PREFIX = ".accuracy-"
STAGE_SUFFIX = ".tmp"


@contextlib.contextmanager
def _staged(out: Path):
    """A temporary folder in ``out`` to write into; when the block ends normally its files are
    moved into ``out`` (each ``os.replace`` atomic); it is deleted on every way out."""
    stage = Path(tempfile.mkdtemp(prefix=STAGE_PREFIX, suffix=STAGE_SUFFIX, dir=out))
    try:
        yield stage
        for f in sorted(stage.iterdir()):
            os.replace(f, out / f.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def build_parser() -> Parser:
    p = Parser(
        prog="python -m taichidem.apps.accuracy",
        description="Accuracy against wall time for every accuracy knob of a biaxial run: element size h "
                    "(shape error, peak q/phi), time step (collision energy error, overlap, stability), "
                    "strain rate (peak q, eps_v curve, inertial number), precision f32/f64 (speed, peak q, "
                    "collision) and neighbour-list skin (speed, rebuilds, missed contacts against brute "
                    "force). Without --quick: the full study (100 x 200 mm hexagon samples sheared to 8 % "
                    "axial strain, 3 seeds; about 16-20 minutes on 2 shared cores).")
    p.add_argument("--quick", action="store_true",
                   help="a minutes-long version (7-15 minutes on 2 shared cores): 60 x 120 mm samples sheared "
                        "to 5 %% axial strain, 2 seeds")
    p.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # smoke tests only
    p.add_argument("--replot", action="store_true",
                   help="write accuracy.md and the figures again from OUT/study.pkl (no new runs)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--seeds", type=ranged("--seeds", 1, None, low_open=False, kind=int), default=None,
                   metavar="N",
                   help="samples (seeds 1..N) for the element-size and strain-rate sweeps, whose "
                        "sample-to-sample scatter is compared with each effect (default 3, --quick 2)")
    p.add_argument("--threads", type=ranged("--threads", 1, None, low_open=False, kind=int), default=2,
                   help="CPU threads for Taichi, in this process and the precision workers (default 2)")
    return p


def main(argv=None) -> int:
    return app_main(_run, argv)


def _run(argv) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_output(args.out, folder=True)
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from taichidem.engine import runtime
    from taichidem.record.files import FolderLock
    from taichidem.record.summary import output_dir
    from taichidem.studies import accuracy

    name = "tiny" if args.tiny else "quick" if args.quick else "full"
    config = accuracy.CONFIGS[name]
    out = output_dir(Path(args.out))
    with FolderLock(out):
        for old in out.glob(f"{STAGE_PREFIX}*{STAGE_SUFFIX}"):  # left by a killed run
            shutil.rmtree(old, ignore_errors=True)
        return _study(args, argv, out, accuracy, config, runtime)


def _study(args, argv, out, accuracy, config, runtime) -> int:
    if args.replot:
        pickled = out / "study.pkl"
        if not pickled.is_file():
            raise AppError(f"--replot: {pickled} is missing; run the study first (without --replot)")
        try:
            study = accuracy.load_study(pickled)
        except Exception as exc:  # a damaged pickle fails in many ways
            raise AppError(f"{pickled} is damaged ({type(exc).__name__}); run the study again "
                           "(without --replot)") from None
        command = study.facts.get("command", "python -m taichidem.apps.accuracy")
    else:
        runtime.init(arch="cpu", precision="f64", threads=args.threads)

        def log(msg):
            print(msg, file=sys.stderr, flush=True)

        study = accuracy.run_study(config, seeds=args.seeds, threads=args.threads, log=log)
        command = " ".join(["python -m taichidem.apps.accuracy"] + argv)
        study.facts["command"] = command
        with _staged(out) as stage:
            accuracy.save_study(study, stage / "study.pkl")
    with _staged(out) as stage:
        accuracy.write_csv(study, stage / "accuracy.csv")
        figures = [out / Path(f).name for f in accuracy.write_figures(study, stage)]
        accuracy.write_markdown(study, stage / "accuracy.md", command=command, figures=figures)
    for s in accuracy.default_sentences(study):
        print("- " + s.replace("**", ""))
    print(f"table:   {out / 'accuracy.csv'}")
    print(f"report:  {out / 'accuracy.md'}")
    for f in figures:
        print(f"figure:  {f}")
    print(f"wall time: {study.facts['wall_time_s']:.1f} s")
    if study.facts.get("interrupted"):
        print("interrupted: the results measured so far are written")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
