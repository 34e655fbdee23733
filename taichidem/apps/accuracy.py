"""``python -m taichidem.apps.accuracy``: what each accuracy knob costs in wall time.

Composes taichidem.studies.accuracy (the six experiments, the report, the figures): element size h,
time step / critical step, axial strain rate, precision f64/f32, neighbour-list skin and the
particle representation (clumps, or one disc with rolling resistance), with the element-size
check at the paper's box (``--add PART``: add either to a finished study), each for every seed
of ``--seeds``, and whether each knob's effect is resolved against the seed scatter; and the
damped head-on collision (restitution error against steps per contact; ``--damped-only``: that
alone, in seconds).
The samples and shears run as tasks (``taichidem.studies.ensemble``) on local worker processes
(``--workers``, default one per core; 1: in this process) or a Dask cluster (``--scheduler``).
Writes ``accuracy.csv``, ``accuracy.md`` (tables, and the sentences that justify the biaxial
app's defaults), ``accuracy.png`` / ``accuracy_knobs.png`` / ``accuracy_damped.png`` and
``study.pkl`` into ``--out``,
each atomically (``taichidem.record.files``), so a full disk or a kill never leaves a truncated
one; a temporary file left by ``kill -9`` is deleted the next time ``--out`` is used (one process
at a time per folder). A damaged ``study.pkl`` for ``--replot`` is one line naming it; failures
are one line (``taichidem.apps.cli.app_main``).
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from taichidem.apps.cli import AppError, Parser, add_executor_flags, app_main, check_output, ranged, seed_list
from taichidem.engine import runtime
from taichidem.record.files import FolderLock, clean_temps
from taichidem.record.summary import output_dir

DEFAULT_OUT = "./taichidem-out/accuracy"
#: the folder in --out of the finished runs (``taichidem.studies.accuracy.store``)
RUNS = "runs"
#: What the study writes into --out (their temporaries are deleted when --out is used again).
OUTPUTS = ("study.pkl", "accuracy.csv", "accuracy.md", "accuracy.png", "accuracy_knobs.png",
           "accuracy_damped.png", "accuracy_pareto.png")


def build_parser() -> Parser:
    p = Parser(
        prog="python -m taichidem.apps.accuracy",
        description="Accuracy against wall time for every accuracy knob of a biaxial run: element size h "
                    "(shape error, peak q/phi), time step (collision energy error, overlap, stability), "
                    "strain rate (peak q, eps_v curve, inertial number), precision f32/f64 (speed, peak q, "
                    "collision), neighbour-list skin (speed, rebuilds, missed contacts against brute "
                    "force) and the particle representation (clumps, or one disc with rolling resistance), "
                    "each for every seed, and whether each knob's effect on peak q is resolved "
                    "against the seed scatter; and the damped head-on collision (restitution e = 0.9, 0.5, "
                    "0.1: error against steps per contact). Without --quick: the full study (220 x 440 mm "
                    "hexagon samples sheared to 8 %% axial strain, h down to 1 mm, seeds 1-10 and more "
                    "until each setting is decided, up to --max-seeds). Finished runs are kept in OUT/runs: "
                    "the same command again (after a kill, or with more seeds) runs only what is missing.")
    p.add_argument("--quick", action="store_true",
                   help="a smaller version: 60 x 120 mm samples sheared to 5 %% axial strain, seeds 1-2")
    p.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # smoke tests only
    p.add_argument("--damped-only", action="store_true",
                   help="run only the damped collision (restitution error against steps per contact, "
                        "a few seconds): accuracy.md, accuracy.csv and accuracy_damped.png of that alone")
    p.add_argument("--replot", action="store_true",
                   help="write accuracy.md and the figures again from OUT/study.pkl (no new runs; the "
                        "converged answer is computed again)")
    p.add_argument("--add", action="append", choices=("representation", "paper-box"), metavar="PART",
                   help="add a part to the finished study in OUT/study.pkl (made by another version of the "
                        "code) without running its other tasks again, then write the report again: "
                        "representation (clumps, and one disc per particle with and without rolling "
                        "resistance) or paper-box (the default and the finest h in the paper's 300 x 600 mm "
                        "box); may be given twice. A study run by this version has both already")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--seeds", type=seed_list, default=None, metavar="SPEC",
                   help="the seeds of the study samples, e.g. 1-3 or 1,4,7 (default 1-10, --quick 1-2): "
                        "every knob's shears run for each, and each knob's effect is compared with the "
                        "seed scatter (resolved when the 95 %% interval of the paired difference over "
                        "seeds excludes zero)")
    p.add_argument("--max-seeds", type=ranged("--max-seeds", 2, 10_000, low_open=False, kind=int), default=None,
                   metavar="N",
                   help="add seeds (the next integers after --seeds) while a setting of the element size, time "
                        "step or strain rate has an error against the converged answer whose 95 %% interval "
                        "neither excludes 0 nor lies within +-2 %%, up to N seeds in all (default: the "
                        "configuration's, full 40, --quick none)")
    add_executor_flags(p, items="the samples and shears",
                       workers_one="runs them in this process. The timing, collision and precision runs "
                                   "always run here, after them")
    p.add_argument("--threads", type=ranged("--threads", 1, None, low_open=False, kind=int), default=2,
                   help="CPU threads for Taichi in this process (the timing, and the tasks with "
                        "--workers 1) and the precision workers (default 2)")
    return p


def main(argv=None) -> int:
    return app_main(_run, argv)


def _run(argv) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_output(args.out, folder=True)
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from taichidem.studies import accuracy

    name = "tiny" if args.tiny else "quick" if args.quick else "full"
    config = accuracy.CONFIGS[name]
    out = output_dir(Path(args.out))
    with FolderLock(out):
        clean_temps(out, OUTPUTS)  # left by a killed run
        accuracy.RunStore.clean(out / RUNS)
        return _study(args, argv, out, accuracy, config, runtime)


def _executor(args):
    """The executor of the tasks: None (this process) for --workers 1 without --scheduler."""
    from taichidem.studies import ensemble
    if args.workers == 1 and not args.scheduler:
        return contextlib.nullcontext((None, ensemble.IN_PROCESS))
    return ensemble.open_executor(workers=args.workers, scheduler=args.scheduler)


def _study(args, argv, out, accuracy, config, runtime) -> int:
    if args.replot or args.add:
        flag = "--replot" if args.replot else "--add"
        if args.replot and args.add:
            raise AppError("--replot and --add: give one (--add writes the report too)")
        pickled = out / "study.pkl"
        if not pickled.is_file():
            raise AppError(f"{flag}: {pickled} is missing; run the study first (without {flag})")
        try:
            study = accuracy.load_study(pickled)
        except Exception as exc:  # a damaged pickle fails in many ways
            raise AppError(f"{pickled} is damaged ({type(exc).__name__}); run the study again "
                           f"(without {flag})") from None
        command = study.facts.get("command", "python -m taichidem.apps.accuracy")
        if args.replot:
            study.facts["converged"] = accuracy.converged(study)   # by this code's analysis (no runs)
        else:   # add_parts computes the converged answer again
            parts = list(dict.fromkeys(a.replace("-", "_") for a in args.add))
            runtime.init(arch="cpu", precision="f64", threads=args.threads)
            with _executor(args) as (executor, info):
                accuracy.add_parts(study, parts, executor=executor, info=info, workers=args.workers,
                                   store=accuracy.RunStore(out / RUNS, study.config, parts),
                                   log=lambda msg: print(msg, file=sys.stderr, flush=True))
            then = " ".join(["python -m taichidem.apps.accuracy"] + argv)
            if not command.endswith(then):   # the same command again adds no "then"
                command = f"{command}, then {then}"
            study.facts["command"] = command
            accuracy.save_study(study, out / "study.pkl")
    else:
        runtime.init(arch="cpu", precision="f64", threads=args.threads)

        def log(msg):
            print(msg, file=sys.stderr, flush=True)

        if args.damped_only:
            study = accuracy.run_damped_study(config, threads=args.threads, log=log)
        else:
            with _executor(args) as (executor, info):
                log(f"tasks on {info}")
                study = accuracy.run_study(config, seeds=args.seeds, threads=args.threads, log=log,
                                           executor=executor, info=info, workers=args.workers,
                                           store=accuracy.RunStore(out / RUNS, config, accuracy.KNOBS),
                                           max_seeds=config.max_seeds if args.max_seeds is None
                                           else args.max_seeds)
        command = " ".join(["python -m taichidem.apps.accuracy"] + argv)
        study.facts["command"] = command
        accuracy.save_study(study, out / "study.pkl")
    accuracy.write_csv(study, out / "accuracy.csv")
    figures = accuracy.write_figures(study, out)
    accuracy.write_markdown(study, out / "accuracy.md", command=command, figures=figures)
    for s in accuracy.default_sentences(study):
        print("- " + s.replace("**", ""))
    for line in accuracy.resolution_lines(study):
        print("resolution: " + line)
    print(f"table:   {out / 'accuracy.csv'}")
    print(f"report:  {out / 'accuracy.md'}")
    for f in figures:
        print(f"figure:  {f}")
    print(f"wall time: {study.facts['wall_time_s']:.1f} s"
          + "".join(f"; {part} added in {a['wall_time_s']:.1f} s" for part, a in study.facts.get("added", {}).items()))
    if study.facts.get("interrupted"):
        print("interrupted: the results measured so far are written")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
