"""``python -m taichidem.apps.seeds DIR [DIR ...]``: mean and spread of biaxial runs over seeds.

Reads the ``summary.json`` of several runs of ``taichidem.apps.biaxial`` (one per seed, same
settings otherwise), and per sample id reports the mean, the sample standard deviation and the
range of peak q, peak phi, max contraction and final eps_v, and in how many runs the peak q
falls with the edge count (S-1 > S-2 > S-3 > S-4). Prints a table; ``--json`` writes it (e.g.
``assets/paper_seeds.json``, atomically). Reads files only: no simulation. A missing or damaged
summary is one line naming it (``taichidem.apps.cli.app_main``).
"""
from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

import numpy as np

from taichidem.apps.cli import Parser, app_main, check_output
from taichidem.record.files import write_json
from taichidem.record.summary import read_summary

QUANTITIES = (("peak_q_Pa", 1e-6, "peak q [MPa]"), ("peak_phi_deg", 1.0, "peak phi [deg]"),
              ("max_contraction", 100.0, "max contraction [%]"), ("final_eps_v", 100.0, "final eps_v [%]"),
              ("porosity_consolidated", 1.0, "porosity consolidated"))
ORDER = ("S-1", "S-2", "S-3", "S-4")
SETTINGS = ("preset", "strain_rate", "max_strain", "element_size", "servo_interval", "growth_friction")
SETTING_DEFAULTS = dict(servo_interval=10, growth_friction=0.0)  # for summaries written before these flags


def load(dirs) -> list[dict]:
    """The summary of each run folder (``DIR/summary.json``), with the folder it came from."""
    runs = []
    for d in dirs:
        path = Path(d) / "summary.json"
        if not path.is_file():
            raise ValueError(f"{path}: no summary.json (give folders written by taichidem.apps.biaxial)")
        doc = read_summary(path)
        samples = doc["samples"]
        if not all(isinstance(s, dict) and isinstance(s.get("id"), str) for s in samples):
            raise ValueError(f"summary {path} is damaged (a sample without an id); give folders "
                             "written by taichidem.apps.biaxial")
        meta = doc.get("meta", {})
        runs.append(dict(folder=str(d), meta=meta if isinstance(meta, dict) else {}, samples=samples))
    return runs


def aggregate(runs: list[dict]) -> dict:
    """Per sample id and quantity: values per run, mean, sample std (n-1), min, max."""
    settings = {k: runs[0]["meta"].get(k, SETTING_DEFAULTS.get(k)) for k in SETTINGS}
    for r in runs[1:]:
        other = {k: r["meta"].get(k, SETTING_DEFAULTS.get(k)) for k in settings}
        if other != settings:
            raise ValueError(f"{r['folder']}: settings {other} differ from {runs[0]['folder']}: {settings}")
    ids = []
    for r in runs:
        ids += [s["id"] for s in r["samples"] if s["id"] not in ids]
    table = {}
    for sid in ids:
        row = {}
        for key, _, _ in QUANTITIES:
            vals = [s[key] for r in runs for s in r["samples"] if s["id"] == sid and s.get(key) is not None]
            vals = [float(v) for v in vals if math.isfinite(float(v))]
            if not vals:
                continue
            row[key] = dict(values=vals, mean=float(np.mean(vals)),
                            std=float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0,
                            min=min(vals), max=max(vals))
        row["seeds"] = [r["meta"].get("seed") for r in runs for s in r["samples"] if s["id"] == sid]
        table[sid] = row
    ordered = 0
    for r in runs:
        q = {s["id"]: s["peak_q_Pa"] for s in r["samples"]}
        if all(k in q for k in ORDER) and all(q[a] > q[b] for a, b in itertools.pairwise(ORDER)):
            ordered += 1
    return dict(settings=settings, runs=[r["folder"] for r in runs],
                seeds=[r["meta"].get("seed") for r in runs], samples=table,
                runs_ordered_by_edges=ordered)


def format_table(agg: dict) -> str:
    lines = [f"{len(agg['runs'])} runs, seeds {agg['seeds']}, settings {agg['settings']}"]
    head = f"{'sample':8s}" + "".join(f"{t:>34s}" for _, _, t in QUANTITIES)
    lines += [head, "-" * len(head)]
    for sid, row in agg["samples"].items():
        cells = []
        for key, scale, _ in QUANTITIES:
            v = row.get(key)
            digits = 4 if key == "porosity_consolidated" else 2
            cells.append("-" if v is None else
                         f"{v['mean'] * scale:.{digits}f} +- {v['std'] * scale:.{digits}f} "
                         f"[{v['min'] * scale:.{digits}f}, {v['max'] * scale:.{digits}f}]")
        lines.append(f"{sid:8s}" + "".join(f"{c:>34s}" for c in cells))
    lines.append(f"runs with peak q S-1 > S-2 > S-3 > S-4: {agg['runs_ordered_by_edges']} of {len(agg['runs'])}")
    return "\n".join(lines)


def main(argv=None) -> int:
    return app_main(_run, argv)


def _run(argv) -> int:
    p = Parser(prog="python -m taichidem.apps.seeds",
               description="Mean, standard deviation and range over seeds of the peak values "
                           "of several taichidem.apps.biaxial runs.")
    p.add_argument("dirs", nargs="+", metavar="DIR", help="run folders (each with a summary.json)")
    p.add_argument("--json", metavar="PATH", default=None, help="also write the table as JSON to PATH")
    args = p.parse_args(argv)
    if args.json:
        check_output(args.json, folder=False, flag="--json")
    try:
        agg = aggregate(load(args.dirs))
    except (KeyError, TypeError) as exc:  # a summary that parses but lacks what a run writes
        raise ValueError(f"a summary.json of {', '.join(map(str, args.dirs))} lacks {exc}; give "
                         "folders written by taichidem.apps.biaxial") from None
    print(format_table(agg))
    if args.json:
        write_json(args.json, agg)
        print(f"written: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
