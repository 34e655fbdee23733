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

from taichidem import paper

PRESETS = {
    # box [m]; the particle sizes are the paper's in every preset
    "paper": dict(width=paper.BOX_WIDTH, height=paper.BOX_HEIGHT),
    "quick": dict(width=0.1, height=0.2),
    "tiny": dict(width=0.06, height=0.12),   # smoke tests: a few dozen particles
}
# Steps between servo updates per preset. Every step for the paper preset: with an update every
# 10 steps the lateral walls lag behind the dilating sample and sigma_3 runs 2-5 % above
# sigma_0 (measured, README); every step holds it within ~0.6 % on average for ~12-17 % more
# time. The quick preset keeps 10 (each update is a kernel launch: 2.2x the time there).
SERVO_INTERVAL = {"paper": 1, "quick": 10, "tiny": 10}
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


def add_sample_flags(p: argparse.ArgumentParser) -> None:
    """--element-size and --seed, shared by the apps that make samples."""
    p.add_argument("--element-size", type=_ranged("--element-size", 0.0, 0.02), default=paper.ELEMENT_SIZE,
                   help="mesh element size h [m] of the polygon clumps, in (0, 0.02] (default 0.003)")
    p.add_argument("--seed", type=_ranged("--seed", 0, None, low_open=False, kind=int), default=1,
                   help="random seed of the samples (default 1)")


def add_runtime_flags(p: argparse.ArgumentParser) -> None:
    """--arch and --threads, shared by the apps that start Taichi."""
    p.add_argument("--arch", choices=["cpu", "cuda", "vulkan", "gpu"], default="cpu",
                   help="Taichi backend (default cpu; gpu tries cuda then vulkan)")
    p.add_argument("--threads", type=_ranged("--threads", 1, None, low_open=False, kind=int), default=None,
                   help="CPU threads (default: all cores)")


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
    p.add_argument("--confining-stress", type=_ranged("--confining-stress", 0.0, 1e9), default=None,
                   help="isotropic consolidation stress, then the lateral stress while shearing [Pa], "
                        "in (0, 1e9] (default 8e5: the paper's 0.8 MPa)")
    p.add_argument("--max-strain", type=_ranged("--max-strain", 0.0, 0.5), default=0.15,
                   help="final axial strain, a fraction in (0, 0.5] (default 0.15)")
    p.add_argument("--servo-interval", type=_ranged("--servo-interval", 1, 1000, low_open=False, kind=int),
                   default=None,
                   help="steps between wall servo updates, in [1, 1000] (default: 1 for the paper "
                        "preset, 10 for quick and tiny; fewer steps: smaller lateral stress lag, more "
                        "kernel launches)")
    add_sample_flags(p)
    p.add_argument("--growth-friction", type=_ranged("--growth-friction", 0.0, 10.0, low_open=False),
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
    p.add_argument("--frames", type=_ranged("--frames", 1, 10000, low_open=False, kind=int), default=60,
                   help="shear frames per GIF (default 60); frame k shows the first history row at or "
                        "past k/N of --max-strain, so the history rows are made at least as fine")
    p.add_argument("--fps", type=_ranged("--fps", 0.0, 100.0), default=12.0,
                   help="GIF frames per second (default 12)")
    p.add_argument("--interactive", action="store_true",
                   help="open a window that runs the test live with force chains instead "
                        "(python -m taichidem.apps.interactive --help lists the keys); it runs the "
                        "first --edges value, in the quick preset's box unless --preset is given "
                        "(paper is too slow to watch live); s/g write PNG/GIF files into --out")
    return p


# ---------------------------------------------------------------------------------------------
# --gif: frames captured from the progress callback (only when --gif is given)
# ---------------------------------------------------------------------------------------------
GIF_HEIGHT = 800                # frame height [px]
GIF_CONSOLIDATION_FRAMES = 4    # as generated, two during consolidation, consolidated (eps_a = 0)
GIF_FORCE_FACTOR = 3.0          # force scale = this x the largest chain force when consolidated


def frame_view(box, max_strain: float, pad: float = 0.02) -> tuple:
    """Fixed world rectangle (x0, x1, y0, y1) [m] for every frame of a run in the box
    (x_left, x_right, y_bottom, y_top) [m] at its start: the box padded by ``pad`` x its larger
    side, and sideways by a further 0.9 x max_strain x width, room for the lateral walls moving
    out as the sample dilates (a quick-preset hexagon sample widened 19 % at eps_a = 15 %)."""
    x0, x1, y0, y1 = (float(v) for v in box)
    p = pad * max(x1 - x0, y1 - y0)
    side = p + 0.9 * float(max_strain) * (x1 - x0)
    return (x0 - side, x1 + side, y0 - p, y1 + p)


def frame_caption(sid: str, edges: int, *, eps_a=None, q=None, note: str = "") -> str:
    """Caption of a frame: sample id and shape, then axial strain and deviator stress."""
    text = f"{sid} ({'discs' if edges == 0 else f'n = {edges}'})"
    if eps_a is not None:
        text += f"   \u03b5a = {100 * eps_a:.2f} %   q = {q / 1e6:.3f} MPa"
    return text + (f"   {note}" if note else "")


class GifCapture:
    """One sample's GIF: GIF_CONSOLIDATION_FRAMES frames of consolidation, then ``frames``
    frames of shearing, so a finished run's file has exactly GIF_CONSOLIDATION_FRAMES + frames.

    Consolidation: the state as generated (``start``), two states during consolidation and the
    consolidated state (the eps_a = 0 history row). The checks seen are thinned to at most 16
    snapshots (keep every stride-th, double the stride when full), so memory stays bounded and the
    two picked lie at about 1/3 and 2/3 of the checks; a consolidation of one or two checks
    repeats the consolidated frame. Shearing: frame k = 1..frames is the first history row with
    eps_a >= k / frames x max_strain (1e-9 tolerance); a run stopped early holds its last frame.
    Force scale: GIF_FORCE_FACTOR x the largest chain force of the consolidated state, fixed
    for the whole file, so widths and colours compare between frames (chains above it draw at
    the widest and darkest). View and height are fixed too.
    """

    def __init__(self, path, *, sid: str, edges: int, box, max_strain: float, frames: int,
                 fps: float, confining_stress: float):
        self.path = Path(path)
        self.sid, self.edges = sid, edges
        self.view = frame_view(box, max_strain)
        self.targets = [max_strain * k / frames for k in range(1, frames + 1)]
        self.frames, self.fps = int(frames), float(fps)
        self.confining_stress = confining_stress
        self.force_scale = None
        self.shear_frames = 0
        self.frame_count = 0
        self.render_time = 0.0
        self._initial = None
        self._kept, self._stride, self._checks = [], 1, 0
        self._writer = None
        self._last = None

    def _snapshot(self, stepper, caption):
        from taichidem.show import snapshot_of
        return snapshot_of(stepper, caption=caption)

    def _append(self, snapshot):
        from taichidem import show
        t0 = time.perf_counter()
        image = show.render_frame(snapshot, height=GIF_HEIGHT, view=self.view,
                                    force_scale=self.force_scale)
        self._writer.append(image)
        self._last = image
        self.frame_count += 1
        self.render_time += time.perf_counter() - t0

    def start(self, stepper) -> None:
        """The sample as generated, before the servo starts."""
        self._initial = self._snapshot(stepper, frame_caption(self.sid, self.edges,
                                                              note="as generated"))

    def progress(self, phase: str, info: dict, stepper) -> None:
        """Called from the protocol's progress callback."""
        if phase == "consolidate":
            self._checks += 1
            if (self._checks - 1) % self._stride == 0:
                note = (f"consolidating to {self.confining_stress / 1e6:g} MPa: step {info['steps']}, "
                        f"stress error {100 * info['stress_error']:.1f} %")
                self._kept.append(self._snapshot(stepper, frame_caption(self.sid, self.edges,
                                                                        note=note)))
                if len(self._kept) > 16:
                    self._kept, self._stride = self._kept[::2], 2 * self._stride
            return
        eps = float(info["eps_a"])
        if self._writer is None:  # the eps_a = 0 row: consolidated
            from taichidem import show
            final = self._snapshot(stepper, frame_caption(self.sid, self.edges, eps_a=eps,
                                                          q=info["q"], note="consolidated"))
            force = final.contact_force
            self.force_scale = GIF_FORCE_FACTOR * float(force.max()) if force.size and force.max() > 0 else None
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = show.GifWriter(self.path, fps=self.fps).__enter__()
            # The last check is the consolidated state itself: pick the middle frames before it.
            during = self._kept[:-1]
            picks = [during[int(round(f * (len(during) - 1)))] for f in (1 / 3, 2 / 3)] if during else []
            sequence = [self._initial or final] + picks
            sequence += [final] * (GIF_CONSOLIDATION_FRAMES - len(sequence))
            for snapshot in sequence:
                self._append(snapshot)
            self._kept = []
            return
        if self.shear_frames < self.frames and eps >= self.targets[self.shear_frames] - 1e-9:
            self._append(self._snapshot(stepper, frame_caption(self.sid, self.edges, eps_a=eps,
                                                               q=info["q"])))
            self.shear_frames += 1
            while self.shear_frames < self.frames and eps >= self.targets[self.shear_frames] - 1e-9:
                self.shear_frames += 1  # a row past several targets: one frame (rows are finer)

    def close(self, *, finished: bool) -> Path | None:
        """Write the file; a finished run whose last row fell short of a target holds its last
        frame so the count stays exact. Returns the path, or None when no frame was made."""
        if self._writer is None:
            return None
        if finished:
            while self.frame_count < GIF_CONSOLIDATION_FRAMES + self.frames and self._last is not None:
                self._writer.append(self._last)
                self.frame_count += 1
        self._writer.__exit__(None, None, None)
        self._writer = None
        return self.path


def run_study(args, *, out: Path, log=print) -> int:
    import numpy as np
    from tqdm import tqdm

    from taichidem.show import plots
    from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
    from taichidem.record.summary import output_dir, write_summary
    from taichidem.record.history import read_history
    from taichidem.build.packing import SampleSpec
    from taichidem.protocol.preparation import make_sample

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
        bar = tqdm(total=100, desc=f"{sid} generate", disable=args.quiet, leave=True, mininterval=0.5,
                   bar_format="{desc} |{bar}| {n:.0f}% [{elapsed}] {postfix}")
        run = None
        gif, sheared = None, False
        done = sdir / "done.json"
        if args.resume and done.exists():  # finished before the interruption
            kept = json.loads(done.read_text())
            entries.append(kept["entry"])
            tables.append(kept["table"])
            histories.append(read_history(sdir / "history.csv"))
            log(f"{sid}: finished before, kept")
            continue
        try:
            def gen_progress(phase, frac, info):
                bar.set_description(f"{sid} {phase}", refresh=False)
                bar.n = 100 * frac
                bar.set_postfix_str(f"steps={info.get('steps', 0)}", refresh=False)
                bar.update(0)
            last = {"t": time.perf_counter(), "steps": 0}
            resume = bool(args.resume) and (sdir / "checkpoint.npz").exists()
            if not resume:
                sample = make_sample(spec, progress=gen_progress)
            if getattr(args, "gif", False) and not resume:
                gif = GifCapture(sdir / f"{sid}.gif", sid=sid, edges=edges,
                                 box=(0.0, spec.width, 0.0, spec.height), max_strain=proto.max_strain,
                                 frames=args.frames, fps=args.fps,
                                 confining_stress=proto.confining_stress)

            def progress(phase, info):
                if gif is not None:
                    gif.progress(phase, info, run.stepper)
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
            if resume:
                run = BiaxialRun.resume(sdir / "checkpoint.npz", history_path=sdir / "history.csv",
                                        progress=progress)
                log(f"{sid}: resumed from {sdir / 'checkpoint.npz'} ({len(run.rows)} history rows kept)")
                run.shear()
                sheared = True
                raise _SampleDone
            run = BiaxialRun(sample, proto, history_path=sdir / "history.csv", progress=progress,
                             checkpoint_path=sdir / "checkpoint.npz")
            if gif is not None:
                gif.start(run.stepper)
            run.consolidate()
            run.shear()
            sheared = True
        except _SampleDone:
            pass
        except KeyboardInterrupt:
            interrupted = True
        finally:
            bar.close()
            if gif is not None:
                gif_path = gif.close(finished=sheared)
                if gif_path:
                    gifs.append((gif_path, gif))
        if run is not None:
            entry = run.summary(sid)
            entries.append(entry)
            histories.append(read_history(sdir / "history.csv") if (sdir / "history.csv").exists() else {})
            tables.append(run.sample.table_row())
            if sheared:
                done.write_text(json.dumps(dict(entry=_plain(entry), table=_plain(tables[-1]))))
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
    for path, g in gifs:
        log(f"gif:     {path} ({g.frame_count} frames, {path.stat().st_size / 1e6:.2f} MB, "
            f"{1e3 * g.render_time / max(g.frame_count, 1):.0f} ms per frame to capture and draw)")
    log(f"wall time: {meta['wall_time']:.1f} s")
    if interrupted:
        log("interrupted: the rows recorded so far are kept")
        return 130
    return 0


class _SampleDone(Exception):
    """A resumed sample has finished (skips generation in run_study)."""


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
            f"{t['alpha']:6.3f} {e['porosity_consolidated']:7.3f} {e['peak_q'] / 1e6:12.3f} "
            f"{e['peak_phi']:8.1f} {100 * e['eps_a_at_peak']:7.2f}% {e['inertial_number']:8.1e} "
            f"{e['steps']:7d} {e.get('steps_per_s', float('nan')):7.0f} {e['wall_time']:8.1f}")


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
