"""Golden runs: a few small reference runs whose exact bytes are stored in the repository.

Owns: the golden cases (taichidem's exact sin + cos; the tiny biaxial preset for 4-, 6-, 8-gons and
discs; a clump sample
stepped 1000 steps in each launch mode; a segment-wall drum; the biaxial app end to end), their
digests (sha256 of the sample, history and final-state bytes, plus a few values written with
``repr`` for a readable diff) and the comparison with the stored file
(``tests/golden/runs.json``). The same inputs, versions, precision and thread count give the
same bytes on any x86-64 CPU (docs/reproducibility.md): a digest that moves means the code's
arithmetic moved, and the commit that moves it says why.

    python -m taichidem.studies.golden                 # compute, compare, exit 1 on a mismatch
    python -m taichidem.studies.golden --write         # regenerate the stored file (deliberate)
    python -m taichidem.studies.golden --case drum --json
    python -m taichidem.studies.golden --probe         # which sin/cos round by the CPU
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from taichidem.engine import runtime
from taichidem.engine.checkpoint import digest  # sha256 of named arrays: name, dtype, shape, bytes
from taichidem.protocol.measure import HISTORY_COLUMNS
from taichidem.record.identity import PACKAGE
from taichidem.scene import exact
from taichidem.scene.exact import sincos
from taichidem.scene.materials import Material
from taichidem.scene.segments import SegmentWall
from taichidem.scene.walls import box_walls

STORED = PACKAGE.parent / "tests" / "golden" / "runs.json"
#: the conditions the golden runs are made under (the bytes do not depend on the CPU with these)
PRECISION, THREADS, FAST_MATH = "f64", 1, False


def _description_arrays(desc) -> dict:
    return {k: v for k, v in vars(desc).items() if isinstance(v, np.ndarray)}


def _history_arrays(history) -> dict:
    return {k: np.asarray(getattr(history, k)) for k in HISTORY_COLUMNS}


def _sample(edges: int):
    from taichidem.protocol.preparation import make_sample
    from taichidem.sample.packing import SampleSpec
    return make_sample(SampleSpec(edges=edges, width=0.06, height=0.12, seed=1))


def case_biaxial(edges: int) -> dict:
    """The tiny preset's sample (60 x 120 mm, seed 1), consolidated and sheared to 1 %."""
    from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
    sample = _sample(edges)
    run = BiaxialRun(sample, BiaxialSpec(max_strain=0.01, servo_interval=10, record_strain=0.002))
    run.run()
    hist = run.history()
    state = run.simulation.world.state()
    summary = run.summary(f"S-{edges}")
    run.destroy()
    return {"sha256": {"sample": digest(_description_arrays(sample.description)),
                       "history": digest(_history_arrays(hist)), "state": digest(state)},
            "values": {"porosity": repr(float(sample.porosity)), "rows": hist.row_count,
                       "steps": int(hist.step[-1]),
                       "peak_q_Pa": repr(float(summary["peak_q_Pa"])),
                       "peak_phi_deg": repr(float(summary["peak_phi_deg"])),
                       "body0_x": repr(float(state["body_position"][0, 0]))}}


def case_clump_steps() -> dict:
    """The 6-gon tiny sample stepped 1000 steps from rest under gravity in each launch mode
    (serial, parts in 2, parallel loops), each mode's digest kept: the parallel step sums a
    disc's contact forces in another order (from both sides of each pair), so its bytes are its
    own. Serial and parts gave the same bytes on this sample in the builder's former order (by
    cells of 4 r_max); in rows by x (``row_order``) they do not (the cause is not found). The
    three stay within 1e-12 of each other (tests/test_engine_kernels.py::test_modes_agree).
    No mode's bytes depend on the thread count."""

    from taichidem.engine import Simulation
    desc = replace(_sample(6).description, gravity=np.array([0.0, -9.81]))
    out = {}
    for mode in ("serial", "parts", "parallel"):
        sim = Simulation(desc, safety=0.3, mode=mode, parts=2, max_overlap=None)
        sim.run(1000)
        state = sim.world.state()
        out[mode] = (digest(state), repr(float(state["body_position"][0, 1])),
                     repr(float(sim.wall_loads().box_force[2])))
        sim.destroy()
    return {"sha256": {f"state_{m}": v[0] for m, v in out.items()},
            "values": {"body0_y": out["serial"][1], "bottom_force": out["serial"][2]}}


def case_drum() -> dict:
    """A 24-segment drum (R = 40 mm) of 60 discs turning at 2 rad/s under gravity, 3000 steps."""
    from taichidem.engine import Simulation
    from taichidem.sample.builder import WorldBuilder
    R, c = 0.04, 0.042
    s, co = sincos(np.arange(24) * (2.0 * np.pi / 24))
    drum = SegmentWall(points=tuple(map(tuple, np.column_stack([c + R * co, c + R * s]))), closed=True, kn=1e6,
                       ks=1e6, friction=0.5, spin=2.0, pivot=(c, c), name="drum")
    b = WorldBuilder(materials=[Material(density=2650.0, kn=1e6, ks=1e6, friction=0.5,
                                         restitution=0.5)],
                     walls=box_walls(2 * c, 2 * c, kn_lateral=1e6, kn_platen=1e6))
    rng = np.random.default_rng(3)
    for i in range(60):
        x, y = c - 0.025 + 0.0075 * (i % 7), c - 0.03 + 0.0075 * (i // 7)
        b.add_disc(radius=float(rng.uniform(0.0025, 0.0035)), position=(x, y))
    desc = b.finalize(gravity=(0.0, -9.81), segment_walls=(drum,))
    sim = Simulation(desc, safety=0.3, max_overlap=None)  # the scene starts with discs in the drum wall
    sim.run(3000)
    state = sim.world.state()
    torque = float(sim.wall_loads().segment_walls.torque[0])
    sim.destroy()
    return {"sha256": {"state": digest(state)},
            "values": {"disc0_x": repr(float(state["body_position"][0, 0])), "torque": repr(torque)}}


def case_app() -> dict:
    """``python -m taichidem.apps.biaxial --preset tiny --edges 6 --max-strain 0.01`` in a child
    process: the bytes of its history.csv and the summary's peak. ``$TAICHIDEM_GOLDEN_PREFIX``
    (e.g. ``qemu-x86_64 -cpu SandyBridge-v1``) is put before the child's command: qemu-user
    emulates the process it starts, not the processes that one starts."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        env = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
        prefix = os.environ.get("TAICHIDEM_GOLDEN_PREFIX", "").split()
        cmd = [*prefix, sys.executable, "-m", "taichidem.apps.biaxial", "--preset", "tiny", "--edges", "6",
               "--max-strain", "0.01", "--workers", "1", "--out", str(out), "--quiet"]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr[-2000:]}")
        csv = (out / "S-2" / "history.csv").read_bytes()
        summary = json.loads((out / "summary.json").read_text())
    peak = next(s for s in summary["samples"] if s["id"] == "S-2")["peak_q_Pa"]
    return {"sha256": {"history_csv": hashlib.sha256(csv).hexdigest()},
            "values": {"csv_lines": csv.count(b"\n"), "peak_q_Pa": repr(float(peak))}}


def _sines() -> dict:
    """sin(x) + cos(x) at 100001 points of [0, 100]: by numpy, by Taichi's ti.sin/ti.cos (the
    C library's) and by taichidem's exact sincos (numpy and kernel)."""
    from taichidem.engine.exact import probe_sines
    x = np.linspace(0.0, 100.0, 100001)
    libm, kern = np.zeros_like(x), np.zeros_like(x)
    probe_sines(x, libm, kern)
    s, c = exact.sincos(x)
    return {"numpy_sin_cos": np.sin(x) + np.cos(x), "taichi_sin_cos": libm,
            "exact_numpy": s + c, "exact_kernel": kern}


def case_sincos() -> dict:
    """taichidem's exact sin + cos, numpy and kernel (the same bytes on every CPU)."""
    v = _sines()
    return {"sha256": {k: digest({"v": v[k]}) for k in ("exact_numpy", "exact_kernel")},
            "values": {"at_1": repr(float(v["exact_kernel"][1000]))}}


def probe(*, fast_math: bool = FAST_MATH) -> dict:
    """The first 16 hex digits of each ``_sines`` array's digest (run it on two CPUs, or under
    ``qemu-x86_64 -cpu MODEL``, to see which differ) and ``fma_fused``: of 1000 a * b - c with
    c = fl(a * b) in a kernel, how many came out non-zero (fused into one FMA rounding)."""
    from taichidem.engine.exact import probe_fma
    runtime.init("cpu", PRECISION, THREADS, fast_math=fast_math)
    out = {k: digest({"v": v})[:16] for k, v in _sines().items()}
    rng = np.random.default_rng(0)
    a, b = rng.random(1000), rng.random(1000)
    r = np.zeros(1000)
    probe_fma(a, b, a * b, r)
    return dict(out, fma_fused=int(np.count_nonzero(r)), fast_math=fast_math)


CASES = {"biaxial-4": lambda: case_biaxial(4), "biaxial-6": lambda: case_biaxial(6),
         "biaxial-8": lambda: case_biaxial(8), "biaxial-0": lambda: case_biaxial(0),
         "clump-steps": case_clump_steps, "drum": case_drum, "app": case_app,
         "sincos": case_sincos}


def compute(names=None, *, fast_math: bool = FAST_MATH) -> dict:
    """The digests of the named cases (default all), made under the golden conditions (with
    ``fast_math`` on, to see which cases it moves on this CPU)."""
    runtime.init("cpu", PRECISION, THREADS, fast_math=fast_math)
    return {name: CASES[name]() for name in (names or CASES)}


def compare(stored: dict, got: dict) -> list[str]:
    """Lines naming every digest or value of ``got`` that differs from ``stored``."""
    lines = []
    for case, res in got.items():
        want = stored.get(case)
        if want is None:
            lines.append(f"{case}: not in the stored file")
            continue
        for part in ("sha256", "values"):
            for key, value in res[part].items():
                if want[part].get(key) != value:
                    lines.append(f"{case}: {key} = {value} (stored {want[part].get(key)})")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m taichidem.studies.golden", description=__doc__.split("\n")[0])
    p.add_argument("--case", action="append", choices=sorted(CASES), help="one case (repeatable; default all)")
    p.add_argument("--file", type=Path, default=STORED, help=f"the stored digests (default {STORED})")
    p.add_argument("--write", action="store_true", help="write the digests to --file instead of comparing")
    p.add_argument("--json", action="store_true", help="print the computed digests as JSON")
    p.add_argument("--fast-math", action="store_true",
                   help="compute with Taichi's fast math on (to see what it moves on this CPU; "
                        "never with --write)")
    p.add_argument("--probe", action="store_true",
                   help="print (JSON) the digests of sin + cos by numpy, by Taichi (libm) and by "
                        "taichidem's exact functions, and stop")
    args = p.parse_args(argv)
    if args.probe:
        print(json.dumps(probe(fast_math=args.fast_math), indent=1))
        return 0
    if args.write and args.fast_math:
        p.error("--write stores the reproducible digests: drop --fast-math")
    got = compute(args.case, fast_math=args.fast_math)
    if args.json:
        print(json.dumps(got, indent=1, sort_keys=True))
    if args.write:
        stored = json.loads(args.file.read_text()) if args.file.exists() and args.case else {}
        stored.update(got)
        args.file.parent.mkdir(parents=True, exist_ok=True)
        args.file.write_text(json.dumps(stored, indent=1, sort_keys=True) + "\n")
        print(f"wrote {len(got)} cases to {args.file}", file=sys.stderr)
        return 0
    if not args.file.exists():
        print(f"golden: no stored file {args.file}; make it with --write", file=sys.stderr)
        return 2
    diff = compare(json.loads(args.file.read_text()), got)
    for line in diff:
        print(f"golden: {line}", file=sys.stderr)
    if not args.json:
        print(f"golden: {len(got)} cases, {'all match' if not diff else f'{len(diff)} differences'}")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
