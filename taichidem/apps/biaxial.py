"""``python -m taichidem.apps.biaxial``: the paper's biaxial study in one command.

Composes library calls only: samples (``taichidem.protocol.preparation``) -> the biaxial test
(``taichidem.protocol.biaxial.BiaxialRun``, driven to the end; its events feed the progress bar,
the history CSV, checkpoints and the optional GIF) -> summary (``taichidem.record``) -> figures
(``taichidem.show.plots``).
With no flags: the paper preset (300 x 600 mm box) for n = 4, 6, 8 and discs (S-1..S-4).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from taichidem.apps.cli import (PRESETS, SERVO_INTERVAL, add_runtime_flags, add_sample_flags, edge_count,
                                 ranged, sample_id)
from taichidem.show.capture import GIF_CONSOLIDATION_FRAMES, GIF_FORCE_FACTOR, GIF_HEIGHT

DEFAULT_OUT = "./taichidem-out/biaxial"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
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
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    add_runtime_flags(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="continue an interrupted run in DIR with its original settings: finished "
                        "samples are kept, a sample with a checkpoint (written after consolidation "
                        "and every 1 %% of axial strain) continues from it bit for bit, the others "
                        "start again (GIFs are not resumed)")
    p.add_argument("--gif", action="store_true",
                   help="also write a force-chain animation per sample, OUT/S-x/S-x.gif: "
                        f"{GIF_CONSOLIDATION_FRAMES} frames of consolidation (as generated, two "
                        "during, consolidated) then --frames frames evenly over the shear strain "
                        f"range; {GIF_HEIGHT} px high, fixed view, force scale fixed per sample "
                        f"({GIF_FORCE_FACTOR:g} x the largest chain force when consolidated)")
    p.add_argument("--frames", type=ranged("--frames", 1, 10000, low_open=False, kind=int), default=60,
                   help="shear frames per GIF (default 60); frame k shows the first history row at or "
                        "past k/N of --max-strain, so the history rows are made at least as fine")
    p.add_argument("--fps", type=ranged("--fps", 0.0, 100.0), default=12.0,
                   help="GIF frames per second (default 12)")
    p.add_argument("--interactive", action="store_true",
                   help="open a window that runs the test live with force chains instead "
                        "(python -m taichidem.apps.interactive --help lists the keys); it runs the "
                        "first --edges value, in the quick preset's box unless --preset is given "
                        "(paper is too slow to watch live); s/g write PNG/GIF files into --out")
    return p


CHECKPOINT_ROWS = 10   # a checkpoint after consolidation and every 10 history rows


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


def run_study(args, *, out: Path, log=print) -> int:
    from taichidem.build.packing import SampleSpec
    from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
    from taichidem.protocol.measure import HISTORY_COLUMNS
    from taichidem.protocol.preparation import make_sample
    from taichidem.record.history import HistoryWriter, read_history
    from taichidem.record.summary import output_dir, write_summary
    from taichidem.show import plots
    from taichidem.show.capture import GifCapture

    output_dir(out)
    if not args.resume:
        (out / "run.json").write_text(json.dumps(dict(argv=args.argv)))
    preset = PRESETS[args.preset]
    record = min(0.001, args.max_strain / 5)
    if getattr(args, "gif", False):  # every GIF frame is a recorded row
        record = min(record, args.max_strain / args.frames)
    proto = BiaxialSpec(max_strain=args.max_strain, record_strain=record,
                        servo_interval=args.servo_interval or SERVO_INTERVAL[args.preset],
                        **({"strain_rate": args.strain_rate} if args.strain_rate else {}),
                        **({"confining_stress": args.confining_stress} if args.confining_stress else {}))
    entries, histories, tables = [], [], []
    gifs = []
    meta = dict(preset=args.preset, box=[preset["width"], preset["height"]], seed=args.seed,
                element_size=args.element_size, growth_friction=args.growth_friction,
                strain_rate=proto.strain_rate,
                max_strain=proto.max_strain, confining_stress=proto.confining_stress,
                servo_interval=proto.servo_interval,
                command=" ".join(["python -m taichidem.apps.biaxial"] + (args.argv or [])))
    interrupted = False
    t_all = time.perf_counter()
    for edges in args.edges:
        sid = sample_id(edges)
        sdir = output_dir(out / sid)
        spec = SampleSpec(edges=edges, seed=args.seed, element_size=args.element_size,
                          growth_friction=args.growth_friction, **preset)
        done = sdir / "done.json"
        if args.resume and done.exists():  # finished before the interruption
            kept = json.loads(done.read_text())
            entries.append(kept["entry"])
            tables.append(kept["table"])
            histories.append(read_history(sdir / "history.csv"))
            log(f"{sid}: finished before, kept")
            continue
        progress = _Progress(sid, proto.max_strain, args.quiet)
        checkpoint_path = sdir / "checkpoint.npz"
        run = gif = writer = None
        try:
            if args.resume and checkpoint_path.exists():
                run = BiaxialRun.resume(checkpoint_path)
                log(f"{sid}: resumed from {checkpoint_path} ({len(run.rows)} history rows kept)")
            else:
                run = BiaxialRun(make_sample(spec, progress=progress.generation), proto)
                if getattr(args, "gif", False):
                    gif = GifCapture(sdir / f"{sid}.gif", sid=sid, edges=edges,
                                     box=(0.0, spec.width, 0.0, spec.height), max_strain=proto.max_strain,
                                     frames=args.frames, fps=args.fps,
                                     confining_stress=proto.confining_stress)
                    gif.start(run.stepper)
            # the history file holds exactly the rows of the run (a resumed run's kept rows)
            writer = HistoryWriter(sdir / "history.csv", HISTORY_COLUMNS)
            for row in run.rows:
                writer.write(row)

            def on_event(event):
                progress.event(event)
                if gif is not None:
                    gif.on_event(event, run.stepper)
                if event.kind == "row":
                    writer.write(event.row)
                if event.kind == "consolidated" or (event.kind == "row" and run.phase == "shear"
                                                    and len(run.rows) % CHECKPOINT_ROWS == 0):
                    run.save_checkpoint(checkpoint_path)

            run.run(on_event=on_event)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            progress.bar.close()
            if writer is not None:
                writer.close()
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
                done.write_text(json.dumps(dict(entry=_plain(entry), table=_plain(tables[-1]))))
            run.destroy()
        if interrupted:
            break
    meta["wall_time_s"] = time.perf_counter() - t_all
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
    for path, g in gifs:
        log(f"gif:     {path} ({g.frame_count} frames, {path.stat().st_size / 1e6:.2f} MB, "
            f"{1e3 * g.render_time / max(g.frame_count, 1):.0f} ms per frame to capture and draw)")
    log(f"wall time: {meta['wall_time_s']:.1f} s")
    if interrupted:
        log("interrupted: the rows recorded so far are kept")
        return 130
    return 0


def _plain(d: dict) -> dict:
    return {k: (v.item() if hasattr(v, "item") else v) for k, v in d.items()}


def _resumed_args(parser, folder: str):
    """The arguments of the interrupted run in ``folder`` (from its run.json), resuming there."""
    path = Path(folder) / "run.json"
    if not path.exists():
        parser.error(f"--resume {folder}: no run.json there (not a folder written by this app)")
    argv = [a for a in json.loads(path.read_text())["argv"]]
    args = parser.parse_args(argv)
    args.out, args.resume, args.argv, args.gif = folder, folder, argv, False
    return args


def _print_table(entries, tables, log):
    head = f"{'sample':7} {'n':>3} {'porosity':>8} {'particles':>9} {'clumps':>6} {'discs':>6} {'alpha':>6} " \
           f"{'n_cons':>7} {'peak q [MPa]':>12} {'peak phi':>8} {'eps_a@pk':>8} {'I_max':>8} {'steps':>7} " \
           f"{'steps/s':>7} {'time [s]':>8}"
    log(head)
    log("-" * len(head))
    for e, t in zip(entries, tables):
        log(f"{e['id']:7} {t['n']:>3} {t['porosity']:8.3f} {t['particles']:9d} {t['clumps']:6d} {t['discs']:6d} "
            f"{t['alpha']:6.3f} {e['porosity_consolidated']:7.3f} {e['peak_q_Pa'] / 1e6:12.3f} "
            f"{e['peak_phi_deg']:8.1f} {100 * e['eps_a_at_peak']:7.2f}% {e['inertial_number']:8.1e} "
            f"{e['steps']:7d} {e.get('steps_per_s', float('nan')):7.0f} {e['wall_time_s']:8.1f}")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv
    if args.resume:
        args = _resumed_args(parser, args.resume)
    if args.interactive:
        # The window app picks its own default box: was --preset given (abbreviations too)?
        probe = build_parser()
        probe.set_defaults(preset=None)
        from taichidem.apps.interactive import run_window
        return run_window(args, preset_given=probe.parse_args(argv).preset is not None)
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from taichidem.engine import runtime
    runtime.init(arch=args.arch, threads=args.threads)
    try:
        return run_study(args, out=Path(args.out))
    except ValueError as exc:  # bad combination of settings found by the library
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
