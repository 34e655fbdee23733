"""``python -m taichidem.apps.accuracy``: what each accuracy knob costs in wall time.

Composes taichidem.studies.accuracy (the five experiments, the report, the figures): element size h,
time step / critical step, axial strain rate, precision f64/f32, neighbour-list skin. Writes
``accuracy.csv``, ``accuracy.md`` (tables, and the sentences that justify the biaxial app's
defaults) and ``accuracy.png`` / ``accuracy_knobs.png`` into ``--out``.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

DEFAULT_OUT = "./taichidem-out/accuracy"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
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
    p.add_argument("--seeds", type=int, default=None, metavar="N",
                   help="samples (seeds 1..N) for the element-size and strain-rate sweeps, whose "
                        "sample-to-sample scatter is compared with each effect (default 3, --quick 2)")
    p.add_argument("--threads", type=int, default=2,
                   help="CPU threads for Taichi, in this process and the precision workers (default 2)")
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.seeds is not None and args.seeds < 1:
        parser.error("--seeds must be at least 1")
    if args.threads < 1:
        parser.error("--threads must be at least 1")
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from taichidem.engine import runtime
    from taichidem.studies import accuracy
    from taichidem.record.summary import output_dir

    name = "tiny" if args.tiny else "quick" if args.quick else "full"
    config = accuracy.CONFIGS[name]
    out = output_dir(Path(args.out))
    if args.replot:
        study = accuracy.load_study(out / "study.pkl")
        command = study.facts.get("command", "python -m taichidem.apps.accuracy")
    else:
        runtime.init(arch="cpu", precision="f64", threads=args.threads)

        def log(msg):
            print(msg, file=sys.stderr, flush=True)

        study = accuracy.run_study(config, seeds=args.seeds, threads=args.threads, log=log)
        command = " ".join(["python -m taichidem.apps.accuracy"] + argv)
        study.facts["command"] = command
        accuracy.save_study(study, out / "study.pkl")
    csv_path = accuracy.write_csv(study, out / "accuracy.csv")
    figures = accuracy.write_figures(study, out)
    md_path = accuracy.write_markdown(study, out / "accuracy.md", command=command, figures=figures)
    for s in accuracy.default_sentences(study):
        print("- " + s.replace("**", ""))
    print(f"table:   {csv_path}")
    print(f"report:  {md_path}")
    for f in figures:
        print(f"figure:  {f}")
    print(f"wall time: {study.facts['wall_time_s']:.1f} s")
    if study.facts.get("interrupted"):
        print("interrupted: the results measured so far are written")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
