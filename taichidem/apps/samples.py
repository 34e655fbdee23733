"""``python -m taichidem.apps.samples``: make the paper's samples, print Table 2, draw Fig. 4.

Composes taichidem.protocol.preparation (generation) and taichidem.show.plots (the figure). Writes
``table2.json`` and ``fig4_samples.png`` into ``--out`` (default ./taichidem-out/samples), both
atomically; the output paths are checked before any sample is made. Ctrl-C or SIGTERM writes
the table and figure of the samples made so far (exit code 130); failures are one line
(``taichidem.apps.cli.app_main``).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from taichidem import paper
from taichidem.apps.cli import Parser, add_sample_flags, app_main, check_output, edge_count
from taichidem.engine import runtime
from taichidem.presets import PRESETS, sample_id
from taichidem.record.files import write_json
from taichidem.record.summary import output_dir, to_json

PAPER_TABLE2 = paper.TABLE2


def main(argv=None) -> int:
    return app_main(_run, argv)


def _run(argv) -> int:
    p = Parser(prog="python -m taichidem.apps.samples",
               description="Generate the samples of the paper (porosity 0.17, diameters 10-20 mm) "
                           "and report them beside the paper's Table 2; draw Fig. 4.")
    p.add_argument("--edges", type=edge_count, nargs="+", default=[4, 6, 8, 0], metavar="N",
                   help="edge counts, 0 meaning discs (default 4 6 8 0)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="paper", help="box size preset (default paper)")
    add_sample_flags(p)
    p.add_argument("--out", default="./taichidem-out/samples", help="output folder")
    p.add_argument("--figure", default=None, help="also write Fig. 4 to this path (e.g. assets/fig4_samples.png)")
    args = p.parse_args(argv)
    check_output(args.out, folder=True)
    if args.figure:
        check_output(args.figure, folder=False, flag="--figure", suffix=".png")
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from taichidem.protocol.preparation import make_sample
    from taichidem.sample.packing import SampleSpec
    from taichidem.show import plots
    runtime.init()
    out = output_dir(Path(args.out))
    rows, descs, titles = [], [], []
    print(f"{'sample':7} {'n':>3} {'porosity':>8} {'particles':>9} {'paper':>6} {'discs':>6} {'paper':>6} "
          f"{'alpha':>6} {'paper':>6} {'discs/clump':>11} {'ratio':>8} {'time [s]':>8}")
    interrupted = False
    try:
        _make_rows(args, rows, descs, titles, make_sample, SampleSpec)
    except KeyboardInterrupt:
        interrupted = True
    if rows:
        write_json(out / "table2.json", to_json(rows, "table2"))
        fig = plots.sample_figure(descs, titles, out / "fig4_samples.png")
        print(f"table:  {out / 'table2.json'}\nfigure: {fig}")
        if args.figure:
            plots.sample_figure(descs, titles, args.figure, dpi=80)
            print(f"figure: {args.figure}")
    if interrupted:
        print("interrupted: the samples made so far are written")
        return 130
    return 0


def _make_rows(args, rows, descs, titles, make_sample, SampleSpec) -> None:
    for edges in args.edges:
        s = make_sample(SampleSpec(edges=edges, seed=args.seed, element_size=args.element_size,
                                   **PRESETS[args.preset]))
        row = dict(id=sample_id(edges), **s.table_row(), settle_ratio=s.settle_ratio,
                   generation_time=s.generation_time, generation_steps=s.generation_steps)
        ref = PAPER_TABLE2.get(edges) if args.preset == "paper" else None
        row["paper"] = ref
        rows.append(row)
        descs.append(s.description)
        titles.append(f"{row['id']} ({'discs' if edges == 0 else f'n = {edges}'})")
        print(f"{row['id']:7} {edges:>3} {s.porosity:8.3f} {s.particle_count:9d} "
              f"{ref['particles'] if ref else '-':>6} {s.disc_count:6d} {ref['discs'] if ref else '-':>6} "
              f"{s.alpha:6.3f} {ref['alpha'] if ref else '-':>6} {s.mean_discs_per_clump:11.2f} "
              f"{s.settle_ratio:8.1e} {s.generation_time:8.1f}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
