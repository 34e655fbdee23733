"""``python -m taichidem.apps.export_lammps RUN_DIR/S-x --out DIR``: a finished biaxial sample as
a LAMMPS run (data file, rigid bodies, input deck; ``taichidem.record.lammps``).

Owns: the checks that a folder is a sample of a finished biaxial run (its ``done.json`` and
``checkpoint.npz``, of the same run), the refusal of what LAMMPS cannot reproduce (PFC local
damping, viscous damping, moving walls) unless ``--drop-unsupported`` names them as dropped,
and the report of what was exported. Reads the checkpoint with numpy (no Taichi runtime is started). Every
refusal is one line ``error: ...`` and exit code 2 (``taichidem.apps.cli.app_main``).
The state exported is the sample's last checkpoint (the biaxial app writes one at the end of
consolidation and every 10 history rows). How to run the deck: docs/exports.md.
"""
from __future__ import annotations

import sys
from pathlib import Path

from taichidem.apps.cli import AppError, Parser, app_main, check_output
from taichidem.engine import checkpoint
from taichidem.record import lammps
from taichidem.record.files import read_json


def main(argv=None) -> int:
    return app_main(_run, argv)


def _parser() -> Parser:
    p = Parser(prog="python -m taichidem.apps.export_lammps",
               description="Export the last checkpoint of a finished biaxial sample (RUN_DIR/S-x of "
                           "python -m taichidem.apps.biaxial) as a LAMMPS data file, rigid-body file "
                           "and input deck reproducing taichidem's contact law (docs/exports.md).")
    p.add_argument("sample", help="a sample folder of a biaxial run, e.g. taichidem-out/biaxial/S-2")
    p.add_argument("--out", required=True, help="output folder (created; its data.lmp, bodies.txt "
                                                "and in.deck are replaced)")
    p.add_argument("--drop-unsupported", action="store_true",
                   help="export without what LAMMPS cannot reproduce (PFC local damping, viscous "
                        "damping, moving walls), naming each in the deck; without it such a run "
                        "is refused")
    p.add_argument("--unfinished", action="store_true",
                   help="accept a sample without done.json (an interrupted run): its last checkpoint")
    p.add_argument("--steps", type=int, default=1000, help="steps the deck runs by default (1000)")
    p.add_argument("--every", type=int, default=100, help="steps between rows of walls.txt (100)")
    return p


def _run(argv) -> int:
    args = _parser().parse_args(argv)
    if args.steps < 0 or args.every < 1:
        raise AppError(f"--steps {args.steps} / --every {args.every}: need steps >= 0 and every >= 1")
    sample = Path(args.sample)
    data, meta = _load_sample(sample, unfinished=args.unfinished)
    check_output(args.out, folder=True)
    found = lammps.unsupported_features(checkpoint.description_of(data), checkpoint.state_of(data))
    if found and not args.drop_unsupported:
        raise AppError(f"{sample}: not exported, LAMMPS cannot reproduce: " + "; ".join(found.values())
                       + "; pass --drop-unsupported to export without them")
    ex = lammps.write_lammps(args.out, data, drop=tuple(found), steps=args.steps, every=args.every,
                             name=f"{sample.name} of {sample.parent}")
    rows = meta.get("rows") or []
    eps = rows[-1]["eps_a"] if rows else None
    where = f"phase {meta.get('phase')!r}, step {ex.step}" + (f", eps_a = {eps:.4g}" if eps is not None else "")
    print(f"{sample.name}: exported {ex.atoms} discs ({ex.bodies_rigid} clumps as rigid bodies) at {where} "
          f"to {ex.folder}")
    for path in (ex.data, ex.bodies, ex.deck):
        if path is not None:
            print(f"  {path}")
    for note in ex.notes:
        print(f"  {note}")
    print(f"run it: cd {ex.folder} && mpirun -np 2 lmp -in {ex.deck.name}")
    return 0


def _load_sample(sample: Path, *, unfinished: bool):
    """(checkpoint data, its meta) of a biaxial sample folder, or AppError saying what it lacks."""
    from taichidem.studies.biaxial import RUN_FOLDER
    if not sample.is_dir():
        raise AppError(f"{sample}: not a folder (give a sample folder of a biaxial run, e.g. "
                       "taichidem-out/biaxial/S-2)")
    ckpt = sample / "checkpoint.npz"
    if not ckpt.is_file():
        raise AppError(f"{sample}: not a biaxial sample folder (no checkpoint.npz)")
    try:
        data = checkpoint.load(ckpt)
        meta = checkpoint.meta_of(data)
    except (OSError, ValueError, KeyError) as exc:
        raise AppError(f"{ckpt}: not a readable taichidem checkpoint ({' '.join(str(exc).split())})") from None
    if "phase" not in meta or "protocol" not in meta:
        raise AppError(f"{ckpt}: a checkpoint, but not of a biaxial run (no protocol state in it)")
    done = sample / "done.json"
    if not done.exists():
        if not unfinished:
            raise AppError(f"{sample}: not a finished run (no done.json; its checkpoint is at phase "
                           f"{meta['phase']!r}, step {checkpoint.step_count_of(data)}); pass --unfinished "
                           "to export that checkpoint")
    else:
        try:
            doc = read_json(done, what="sample record")
        except ValueError as exc:
            raise AppError(str(exc)) from None
        if doc.get("format") != RUN_FOLDER.done_format:
            raise AppError(f"{done}: not a finished-sample record of the biaxial app")
        fp = meta.get("fingerprint")
        if fp is not None and doc.get("fingerprint") not in (None, fp):
            raise AppError(f"{done}: belongs to another run (fingerprint {doc.get('fingerprint')}, the "
                           f"checkpoint's {fp})")
    return data, meta


if __name__ == "__main__":
    sys.exit(main())
