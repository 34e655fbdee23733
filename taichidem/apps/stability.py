"""``python -m taichidem.apps.stability``: run the hard cases of the stability suite.

Composes ``taichidem.studies.stability`` and ``taichidem.studies.ensemble``: each case is a task
(``stability.SuiteTask``: the case run at the default safety factor, dt = 0.5 x the critical
step, with its invariants checked every few steps, then ``unstable_factor`` finding the first
dt / critical-step factor at which it goes unstable), submitted through ``ensemble.run_tasks``
to local worker processes (``--workers``, default one per core up to the number of cases, each
Taichi single-threaded; ``--workers 1`` runs the cases in this process) or a Dask cluster
(``--scheduler``), longest first. The numbers do not depend on where a case ran. Prints one line
per finished case (and a progress bar) and, with ``--out``, writes the table as Markdown, in
the order of the cases.

Columns of the Markdown table: the invariants that held (and any broken); the largest and
smallest relative energy error (E - E_in) / E_in with the case's tolerance (+/- for a
conservative scene); the largest overlaps as fractions of the smaller radius (disc-disc) and of
the disc radius (disc-wall); the largest dt / critical_dt() seen at a check (the critical step
of the contacts then: dt is fixed from the contacts at the start); the first unstable factor
(blow-up) with the largest stable one and the first factor whose energy broke the tolerance;
steps and wall time of the invariant run.

The cases run without the apps' run guard: finding where each goes unstable is the point, and
the suite checks its own invariants. ``--out`` is checked before the first case and written
atomically at the end, with the cases finished so far also after Ctrl-C or SIGTERM (exit code
130); failures are one line (``taichidem.apps.cli.app_main``).
"""
from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import time
from pathlib import Path

from taichidem.apps.cli import Parser, add_executor_flags, app_main, check_output, ranged
from taichidem.engine import runtime
from taichidem.record.files import write_text

COLUMNS = ("case", "invariants checked", "energy error max / min (tol)",
           "max overlap disc / wall", "max dt / critical now", "first unstable factor", "steps",
           "wall time [s]")


def _safety(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--safety {text!r}: not a number") from None
    if not (math.isfinite(v) and 0.0 < v <= 4.0):
        raise argparse.ArgumentTypeError(f"--safety {text}: out of range, allowed (0, 4]")
    return v


def build_parser(case_names) -> Parser:
    p = Parser(
        prog="python -m taichidem.apps.stability",
        description="Run the hard cases of the numerical-stability suite (stiff and soft walls, "
                    "tiny discs, slivers, deep overlaps, 8 MPa servo loading, 20 m/s impacts, "
                    "friction and shear-stiffness extremes, a 10^6-step settled packing), check "
                    "their invariants (finite state, energy below what the scene put in, no "
                    "escape, bounded overlaps) and find the time-step factor at which each "
                    "first goes unstable.")
    p.add_argument("--cases", nargs="+", metavar="NAME", default=None,
                   help=f"cases to run (default: all): {', '.join(case_names)}")
    p.add_argument("--quick", action="store_true",
                   help="shorter runs (each case's quick step count; the settled packing 10^5 "
                        "steps instead of 10^6)")
    p.add_argument("--safety", type=_safety, default=0.5,
                   help="time-step factor dt / critical step of the invariant runs, in (0, 4] "
                        "(default 0.5, the library's default)")
    p.add_argument("--no-factor", action="store_true",
                   help="skip the search for the first unstable factor")
    p.add_argument("--out", default=None, metavar="PATH",
                   help="also write the table as Markdown to PATH (written once, at the end)")
    add_executor_flags(p, items="the cases",
                       workers_one="runs them one after another in this process")
    p.add_argument("--threads", type=ranged("--threads", 1, None, low_open=False, kind=int), default=None,
                   help="CPU threads of this process with --workers 1 (default: all cores)")
    return p


def _fmt(v, spec=".3g"):
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def row_of(res: dict, factor: dict | None) -> dict:
    """One table row (strings) from a run_case result and an unstable_factor result."""
    inv = res["invariants"]
    held = [k for k, v in inv.items() if v]
    broke = [k for k, v in inv.items() if not v]
    text = ", ".join(held) + ("" if not broke else "; BROKEN: " + ", ".join(broke))
    if factor is None:
        ftxt = "-"
    elif math.isinf(factor["factor"]):
        ftxt = f"> {factor['tries'][-1][0]:.3g}"
    else:
        ftxt = (f"{factor['factor']:.3g} (stable {factor['stable']:.3g}; energy tol. broken "
                f"from {_fmt(factor['energy_factor'])})")
    tol = res["bounds"]["energy"]
    lo = res["energy_min"]
    energy = (f"{res['energy_error']:+.3g} / {lo:+.3g} "
              f"({'+/-' if res.get('conservative') else '+'}{tol:g})")
    return {"case": res["case"], "invariants checked": text,
            "energy error max / min (tol)": energy,
            "max overlap disc / wall": f"{res['overlap_disc']:.3g} / {res['overlap_wall']:.3g}",
            "max dt / critical now": _fmt(res["measures"].get("dt_over_critical_max")),
            "first unstable factor": ftxt, "steps": str(res["steps"]),
            "wall time [s]": f"{res['wall_time']:.1f}"
                             + ("" if factor is None else f" (+{factor['wall_time']:.0f} search)")}


def markdown(rows, *, command: str, cases=None, header: str = "") -> str:
    """The table as Markdown, with the command that made it and each case's title and reason."""
    out = [header] if header else []
    out.append(f"Command: `{command}`")
    out.append("")
    out.append("| " + " | ".join(COLUMNS) + " |")
    out.append("|" + "|".join("---" for _ in COLUMNS) + "|")
    for r in rows:
        out.append("| " + " | ".join(r[c].replace("|", "/") for c in COLUMNS) + " |")
    if cases:
        out.append("")
        for r in rows:
            c = cases[r["case"]]
            out.append(f"- `{c.name}`: {c.title}. Tolerances: {c.reason}.")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    return app_main(_run, argv)


def _executor(args, count):
    """(executor, ExecutorInfo) of the cases: this process for --workers 1 without --scheduler."""
    from taichidem.studies import ensemble
    workers = args.workers or min(os.cpu_count() or 1, count)
    if workers == 1 and not args.scheduler:
        return contextlib.nullcontext((None, ensemble.IN_PROCESS))
    return ensemble.open_executor(workers=workers, scheduler=args.scheduler)


def _line(res: dict, factor: dict | None) -> str:
    held = sum(res["invariants"].values())
    fac = "-" if factor is None else (">4" if math.isinf(factor["factor"]) else f"{factor['factor']:.3g}")
    return (f": {held}/{len(res['invariants'])} held, energy {res['values']['energy']:+.3g}, overlap "
            f"{res['overlap_disc']:.3g}/{res['overlap_wall']:.3g}, unstable at {fac}, "
            f"{res['steps']} steps ({res['wall_time']:.1f} s)")


def _run(argv) -> int:
    from taichidem.studies import stability
    names = stability.case_names()
    parser = build_parser(names)
    args = parser.parse_args(argv)
    chosen = args.cases or names
    unknown = [c for c in chosen if c not in names]
    if unknown:
        parser.error(f"--cases: unknown case(s) {', '.join(unknown)}; choose from {', '.join(names)}")
    if args.out:
        check_output(args.out, folder=False)
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from taichidem.studies import ensemble  # imports Taichi: after the flags are checked
    tasks = [stability.SuiteTask(name, safety=args.safety, quick=args.quick, factor=not args.no_factor)
             for name in dict.fromkeys(chosen)]
    done: dict = {}
    failed = []
    interrupted = False
    progress = None
    t_all = time.perf_counter()
    try:
        with _executor(args, len(tasks)) as (executor, info):
            if executor is None:
                runtime.init(threads=args.threads)
            print(f"{len(tasks)} cases on {info}", flush=True)
            progress = ensemble.Progress(len(tasks), info.slots, desc="cases",
                                         detail=lambda out: _line(out["result"], out["factor"]))

            def on_done(task, out, reused):
                progress.finished(task, out, reused)
                done[task.name] = out
                for k, msg in out["result"]["failures"].items():
                    progress.write(f"    {k}: {msg}")

            ensemble.run_tasks(tasks, None, executor, function=stability.run_suite_task,
                               on_done=on_done, workers=info.workers)
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted: the cases finished so far are kept", flush=True)
    finally:  # also when a case failed: the table keeps the cases finished before
        if progress is not None:
            progress.close()
        rows = []
        for task in tasks:
            if task.name in done:
                res = done[task.name]["result"]
                rows.append(row_of(res, done[task.name]["factor"]))
                if not res["passed"]:
                    failed.append(task.name)
        print(f"wall time: {time.perf_counter() - t_all:.1f} s")
        if args.out and rows:
            cmd = " ".join(["python -m taichidem.apps.stability"] + argv)
            path = Path(args.out)
            path.parent.mkdir(parents=True, exist_ok=True)
            write_text(path, markdown(rows, command=cmd, cases=stability.CASES))
            print(f"table: {path}")
    if interrupted:
        return 130
    if failed:
        print(f"invariants broken in: {', '.join(failed)}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
