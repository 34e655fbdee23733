"""``python -m taichidem.apps.biaxial``: the paper's biaxial study in one command.

Composes library calls only: samples (taichidem.sample) -> consolidation and shearing
(taichidem.protocol) -> history/summary (taichidem.record) -> figures (taichidem.plots).
With no flags: the paper preset (300 x 600 mm box) for n = 4, 6, 8 and discs (S-1..S-4).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path

PRESETS = {
    # box [m]; the particle sizes are the paper's in every preset
    "paper": dict(width=0.3, height=0.6),
    "quick": dict(width=0.1, height=0.2),
    "tiny": dict(width=0.06, height=0.12),   # smoke tests: a few dozen particles
}
PAPER_IDS = {4: "S-1", 6: "S-2", 8: "S-3", 0: "S-4"}
DEFAULT_OUT = "./taichidem-out/biaxial"


def sample_id(edges: int) -> str:
    return PAPER_IDS.get(edges, f"S-n{edges}")


def _edges(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--edges {text!r}: must be 0 (discs) or an integer >= 3")
    if n != 0 and n < 3:
        raise argparse.ArgumentTypeError(f"--edges {n}: must be 0 (discs) or an integer >= 3")
    return n


def _ranged(name, low, high, *, low_open=True, high_open=False, kind=float):
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: not a number")
        if not math.isfinite(v) or (v <= low if low_open else v < low) or \
                (high is not None and (v >= high if high_open else v > high)):
            lo = "(" if low_open else "["
            hi = ")" if high_open else "]"
            raise argparse.ArgumentTypeError(
                f"{name} {text}: out of range, allowed {lo}{low}, {'inf' if high is None else high}{hi}")
        return v
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m taichidem.apps.biaxial",
        description="Biaxial compression of random polygon-clump samples (the paper's study): "
                    "make each sample at porosity 0.17, consolidate isotropically to 0.8 MPa by servo "
                    "walls, shear at a fixed axial strain rate with lateral servo walls, and write "
                    "history.csv per sample, summary.json and the paper's Fig. 5-6.")
    p.add_argument("--edges", type=_edges, nargs="+", default=[4, 6, 8, 0], metavar="N",
                   help="polygon edge counts to run, 0 meaning discs (default: 4 6 8 0 = S-1..S-4)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="paper",
                   help="paper: the paper's 300 x 600 mm box; quick: a 100 x 200 mm box with the same "
                        "particle sizes (about a minute for all four samples); tiny: 60 x 120 mm, "
                        "for smoke tests (default: paper)")
    p.add_argument("--strain-rate", type=_ranged("--strain-rate", 0.0, 100.0), default=None,
                   help="axial strain rate [1/s] (default 0.5; inertial number I < 1e-3 needs < 1.16)")
    p.add_argument("--max-strain", type=_ranged("--max-strain", 0.0, 0.5), default=0.15,
                   help="final axial strain, a fraction in (0, 0.5] (default 0.15)")
    p.add_argument("--element-size", type=_ranged("--element-size", 0.0, 0.02), default=0.003,
                   help="mesh element size h [m] of the polygon clumps, in (0, 0.02] (default 0.003)")
    p.add_argument("--seed", type=_ranged("--seed", 0, None, low_open=False, kind=int), default=1,
                   help="random seed of the samples (default 1)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--arch", choices=["cpu", "cuda", "vulkan", "gpu"], default="cpu",
                   help="Taichi backend (default cpu; gpu tries cuda then vulkan)")
    p.add_argument("--threads", type=_ranged("--threads", 1, None, low_open=False, kind=int), default=None,
                   help="CPU threads (default: all cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def run_study(args, *, out: Path, log=print) -> int:
    import numpy as np
    from tqdm import tqdm

    from .. import plots
    from ..protocol import BiaxialRun, BiaxialSpec
    from ..record import output_dir, read_history, write_summary
    from ..sample import SampleSpec, make_sample

    output_dir(out)
    preset = PRESETS[args.preset]
    proto = BiaxialSpec(max_strain=args.max_strain, record_strain=min(0.001, args.max_strain / 5),
                        **({"strain_rate": args.strain_rate} if args.strain_rate else {}))
    entries, histories, tables = [], [], []
    meta = dict(preset=args.preset, box=[preset["width"], preset["height"]], seed=args.seed,
                element_size=args.element_size, strain_rate=proto.strain_rate,
                max_strain=proto.max_strain, confining_stress=proto.confining_stress,
                command=" ".join(["python -m taichidem.apps.biaxial"] + (args.argv or [])))
    interrupted = False
    t_all = time.perf_counter()
    for edges in args.edges:
        sid = sample_id(edges)
        sdir = output_dir(out / sid)
        spec = SampleSpec(edges=edges, seed=args.seed, element_size=args.element_size, **preset)
        bar = tqdm(total=100, desc=f"{sid} generate", disable=args.quiet, leave=True, mininterval=0.5,
                   bar_format="{desc} |{bar}| {n:.0f}% [{elapsed}] {postfix}")
        run = None
        try:
            def gen_progress(phase, frac, info):
                bar.set_description(f"{sid} {phase}", refresh=False)
                bar.n = 100 * frac
                bar.set_postfix_str(f"steps={info.get('steps', 0)}", refresh=False)
                bar.update(0)
            sample = make_sample(spec, progress=gen_progress)
            last = {"t": time.perf_counter(), "steps": 0}

            def progress(phase, info):
                now = time.perf_counter()
                steps = run.stepper.step_count
                rate = (steps - last["steps"]) / max(now - last["t"], 1e-9)
                last.update(t=now, steps=steps)
                if phase == "consolidate":
                    bar.set_description(f"{sid} consolidate", refresh=False)
                    bar.n = 0
                    bar.set_postfix_str(f"stress err={info['stress_error']:.3%} ratio={info['ratio']:.2e} "
                                        f"{rate:.0f} steps/s", refresh=False)
                else:
                    bar.set_description(f"{sid} shear", refresh=False)
                    bar.n = min(100.0, 100 * info["eps_a"] / proto.max_strain)
                    bar.set_postfix_str(f"eps_a={100 * info['eps_a']:.2f}% q={info['q'] / 1e6:.3f} MPa "
                                        f"{rate:.0f} steps/s", refresh=False)
                bar.update(0)
            run = BiaxialRun(sample, proto, history_path=sdir / "history.csv", progress=progress)
            cons = run.consolidate()
            run.shear()
        except KeyboardInterrupt:
            interrupted = True
        finally:
            bar.close()
        if run is not None:
            entry = run.summary(sid)
            entry["consolidation_converged"] = bool(cons["converged"]) if not interrupted or run.height_ref else False
            entries.append(entry)
            histories.append(read_history(sdir / "history.csv") if (sdir / "history.csv").exists() else {})
            tables.append(sample.table_row())
            run.destroy()
        if interrupted:
            break
    meta["wall_time"] = time.perf_counter() - t_all
    meta["interrupted"] = interrupted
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
    log(f"wall time: {meta['wall_time']:.1f} s")
    if interrupted:
        log("interrupted: the rows recorded so far are kept")
        return 130
    return 0


def _print_table(entries, tables, log):
    head = f"{'sample':7} {'n':>3} {'porosity':>8} {'particles':>9} {'clumps':>6} {'discs':>6} {'alpha':>6} " \
           f"{'n_cons':>7} {'peak q [MPa]':>12} {'peak phi':>8} {'eps_a@pk':>8} {'I_max':>8} {'time [s]':>8}"
    log(head)
    log("-" * len(head))
    for e, t in zip(entries, tables):
        log(f"{e['id']:7} {t['n']:>3} {t['porosity']:8.3f} {t['particles']:9d} {t['clumps']:6d} {t['discs']:6d} "
            f"{t['alpha']:6.3f} {e['porosity_consolidated']:7.3f} {e['peak_q'] / 1e6:12.3f} "
            f"{e['peak_phi']:8.1f} {100 * e['eps_a_at_peak']:7.2f}% {e['inertial_number']:8.1e} "
            f"{e['wall_time']:8.1f}")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    import taichidem
    taichidem.init(arch=args.arch, threads=args.threads)
    try:
        return run_study(args, out=Path(args.out))
    except ValueError as exc:  # bad combination of settings found by the library
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
