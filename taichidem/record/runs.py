"""Run folders: a new one, one used again, one resumed, and what resuming each sample means.

Owns: ``RunFolder`` (the layout of one kind of run folder: the format names of its run file
``run.json`` and of its finished-sample records ``S-x/done.json``, and the files its study
writes at the top and in each sample folder) with what a study does with one:
- ``new`` / ``fresh``: a new run takes a new or empty folder (a fresh default one is claimed
  atomically as ``run-YYYYmmdd-HHMMSS``, ``-2``, ``-3``, ...); ``overwrite`` first deletes what
  the study writes there and nothing else; ``clean_temps`` deletes the temporary files a killed
  run left;
- ``read_run_file`` / ``check_identity``: a resume checks the run file, the code version, the
  settings' fingerprint (``taichidem.record.identity``) and, for a fast-math run, the CPU;
- ``sample_plan``: per sample, kept (``done.json`` and a history of as many rows), continued
  from its checkpoint (whose rows the history begins with) or run again, after checking every
  file of it that is there.
Every refusal is a ValueError (``RunFolderError`` for what is in the folder,
``taichidem.record.files.writable_or_refuse`` for a folder that cannot be written; an app prints
it as one line and exits with code 2) naming the file and the fix; nothing is deleted or
written before it.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from taichidem.engine import checkpoint
from taichidem.engine.runtime import cpu_info
from taichidem.presets import PAPER_IDS
from taichidem.record.files import LOCK_NAME, clean_temps, read_json, writable_or_refuse
from taichidem.record.history import read_columns, read_history, read_history_meta
from taichidem.record.identity import code_version, describe_code, fingerprint

__all__ = ["RunFolder", "RunFolderError", "is_sample_folder", "one_line_short"]


class RunFolderError(ValueError):
    """A run folder refused: the message names the file, what is wrong with it and the fix."""


def one_line_short(exc, limit: int = 120) -> str:
    """``exc`` as one line of at most ``limit`` characters."""
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def is_sample_folder(name: str) -> bool:
    """A sample id (``taichidem.presets.sample_id``: S-1..S-4, S-nN), or a task folder of a run
    on workers: a sample id with -seedN."""
    base, _, seed = name.partition("-seed")
    if seed:
        return seed.isdigit() and is_sample_folder(base)
    return name in PAPER_IDS.values() or (name.startswith("S-n") and name[3:].isdigit())


def listing(folder: Path) -> list[str]:
    """What is in ``folder`` (folders with a trailing /), its lock file left out."""
    return sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir() if p.name != LOCK_NAME)


@dataclass(frozen=True)
class RunFolder:
    """The layout of one kind of run folder (see the module docstring)."""

    format: str
    done_format: str
    owned_files: tuple[str, ...]
    owned_sample_files: tuple[str, ...]

    # -- a new run ---------------------------------------------------------------------------
    def fresh(self, root: Path) -> Path:
        """A new folder root/run-YYYYmmdd-HHMMSS (or -2, -3, ...), created here (claimed atomically)."""
        writable_or_refuse(root, folder=True, flag="--out")
        root.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now().strftime("run-%Y%m%d-%H%M%S")
        for k in range(1, 1000):
            path = root / (stamp if k == 1 else f"{stamp}-{k}")
            with contextlib.suppress(FileExistsError):
                path.mkdir()
                return path
        raise RunFolderError(f"{root}: 999 run folders named {stamp}-* already; give --out")

    def new(self, out: Path | None, *, overwrite: bool, default_root: Path) -> Path:
        """The folder of a new run: a fresh one under ``default_root`` when ``out`` is None, or
        ``out`` if new or empty, or (``overwrite``) one of this layout's. Refused otherwise."""
        if out is None:
            return self.fresh(default_root)
        writable_or_refuse(out, folder=True, flag="--out")
        if out.is_dir():
            there = listing(out)
            if there and not overwrite:
                shown = ", ".join(there[:4]) + (", ..." if len(there) > 4 else "")
                raise RunFolderError(f"--out {out} is not empty ({shown}); a new run never mixes with "
                                     f"an earlier one: add --overwrite to replace what this app wrote "
                                     f"there, --resume {out} to continue it, or choose a new folder")
            if there and not self.ours(out / "run.json"):
                raise RunFolderError(f"--overwrite: {out / 'run.json'} is missing, damaged or not this "
                                     f"app's, so {out} is not known to be a run folder of this app and "
                                     "nothing there is deleted; empty the folder yourself or choose a new one")
        return out

    def ours(self, path: Path) -> bool:
        """Whether ``path`` is a readable run file of this layout."""
        try:
            return read_json(path).get("format") == self.format
        except ValueError:
            return False

    def sample_files(self, sdir: Path) -> tuple[str, ...]:
        return self.owned_sample_files + (f"{sdir.name}.gif",)

    def clean_temps(self, out: Path) -> None:
        """Delete the temporary files of this layout's files that a killed run left behind."""
        clean_temps(out, self.owned_files)
        for sdir in out.iterdir():
            if sdir.is_dir() and is_sample_folder(sdir.name):
                clean_temps(sdir, self.sample_files(sdir))

    def delete_owned(self, out: Path) -> list[str]:
        """--overwrite: delete this layout's files in ``out``, then sample folders left empty,
        and run.json last (a folder cleared half-way by a kill is still known as ours, and a
        --resume of it reruns what is gone). Returns what went."""
        gone = []
        for name in self.owned_files:
            p = out / name
            if p.is_file() and name != "run.json":
                p.unlink()
                gone.append(name)
        for sdir in sorted(out.iterdir()):
            if not (sdir.is_dir() and is_sample_folder(sdir.name)):
                continue
            for name in self.sample_files(sdir):
                p = sdir / name
                if p.is_file():
                    p.unlink()
                    gone.append(f"{sdir.name}/{name}")
            if not any(sdir.iterdir()):
                sdir.rmdir()
        if (out / "run.json").is_file():
            (out / "run.json").unlink()
            gone.append("run.json")
        return gone

    # -- a resumed run -----------------------------------------------------------------------
    def read_run_file(self, folder: Path) -> dict:
        """The run file of ``folder``, checked for this layout's format, flags and fingerprint."""
        path = folder / "run.json"
        if not folder.is_dir():
            raise RunFolderError(f"--resume {folder}: no such folder; give a folder written by this app")
        if not path.exists():
            raise RunFolderError(f"--resume {folder}: {path} is missing (no run.json: not a folder "
                                 "written by this app); give the folder of the interrupted run")
        try:
            doc = read_json(path, what="run file")
        except ValueError as exc:
            raise RunFolderError(f"{exc}; it cannot be resumed: start again with --out {folder} "
                                 "--overwrite") from None
        if (doc.get("format") != self.format or not isinstance(doc.get("argv"), list)
                or not all(isinstance(a, str) for a in doc["argv"]) or not isinstance(doc.get("fingerprint"), str)):
            raise RunFolderError(f"run file {path} is damaged or from an older taichidem (no {self.format} "
                                 f"format, flags and fingerprint); it cannot be resumed: start again "
                                 f"with --out {folder} --overwrite")
        return doc

    def check_identity(self, folder: Path, doc: dict, settings: dict) -> str:
        """The fingerprint of the run in ``folder``: refused when this code or these settings
        would not continue it bit for bit."""
        path = folder / "run.json"
        code = code_version()
        if doc.get("code") != code:
            was = describe_code(doc["code"]) if isinstance(doc.get("code"), dict) else "unknown code"
            raise RunFolderError(f"run file {path}: the run was made by {was}, this is "
                                 f"{describe_code(code)}; a resumed run would not continue bit for bit: "
                                 f"start again with --out {folder} --overwrite (or resume with that code)")
        if doc.get("settings") != settings or fingerprint(settings, code) != doc["fingerprint"]:
            raise RunFolderError(f"run file {path} is damaged: its fingerprint {doc['fingerprint']} does "
                                 f"not match its flags and settings; start again with --out {folder} "
                                 "--overwrite")
        cpu = (doc.get("conditions") or {}).get("cpu")
        if settings.get("fast_math") and cpu != cpu_info():
            where = (f"{cpu.get('model')} ({' '.join(cpu.get('isa', []))})" if isinstance(cpu, dict)
                     else "an unrecorded CPU")
            raise RunFolderError(f"run file {path}: this --fast-math run was made on {where}, this is "
                                 f"{cpu_info()['model']} ({' '.join(cpu_info()['isa'])}); fast-math bytes "
                                 f"depend on the CPU: resume it there, or start again with --out {folder} "
                                 "--overwrite")
        return doc["fingerprint"]

    def sample_plan(self, folder: Path, sid: str, fp: str) -> dict:
        """What a resume does with sample ``sid``: ``kind`` "done" (with its ``record`` and
        ``history``), "checkpoint" (with its ``path``) or "fresh", after checking every file of
        it that is there."""
        sdir = folder / sid
        done, ckpt, hist = sdir / "done.json", sdir / "checkpoint.npz", sdir / "history.csv"
        if done.exists():
            try:
                doc = read_json(done, what="sample record")
            except ValueError as exc:
                raise _refuse(done, f"is damaged ({exc})", folder) from None
            if doc.get("format") != self.done_format or not isinstance(doc.get("entry"), dict) \
                    or not isinstance(doc.get("table"), dict) or not isinstance(doc.get("rows"), int):
                raise _refuse(done, "is damaged (not a finished-sample record of this app)", folder)
            if doc.get("fingerprint") != fp or doc.get("id") != sid:
                raise _refuse(done, f"belongs to another run (fingerprint {doc.get('fingerprint')}, "
                              f"sample {doc.get('id')}; this run: {fp}, {sid})", folder)
            columns = _check_history(hist, fp, sid, folder)
            rows = len(next(iter(columns.values()))) if columns else 0
            if rows != doc["rows"]:
                raise _refuse(hist, f"has {rows} rows, {done.name} recorded {doc['rows']} (the history "
                              "is damaged)", folder)
            return dict(kind="done", record=doc, history=read_history(hist))
        if ckpt.exists():
            try:
                meta = checkpoint.meta_of(checkpoint.load(ckpt))
                kept = list(meta["rows"])
                meta["phase"], meta["protocol"]
            except Exception as exc:  # a damaged .npz fails in zipfile, numpy or json, in many ways
                raise _refuse(ckpt, f"is damaged ({type(exc).__name__}: {one_line_short(exc)})", folder) from None
            if meta.get("fingerprint") != fp or meta.get("sample_id") != sid:
                raise _refuse(ckpt, f"belongs to another run (fingerprint {meta.get('fingerprint')}, "
                              f"sample {meta.get('sample_id')}; this run: {fp}, {sid})", folder)
            columns = _check_history(hist, fp, sid, folder)
            have = len(next(iter(columns.values()))) if columns else 0
            if have < len(kept) or not _same_rows(columns, kept):
                raise _refuse(hist, f"has {have} rows that do not begin with the {len(kept)} rows of "
                              f"{ckpt.name} (the history is damaged or short)", folder)
            return dict(kind="checkpoint", path=ckpt)
        if hist.exists() or hist.with_suffix(".json").exists():
            _check_history(hist, fp, sid, folder)  # killed before consolidation: ours, run again
        return dict(kind="fresh")


def _refuse(path, what: str, folder: Path) -> RunFolderError:
    return RunFolderError(f"{path} {what}; the run in {folder} cannot be resumed as it is: delete "
                          f"that sample folder to run the sample again, or start again with --out "
                          f"{folder} --overwrite")


def _check_history(hist: Path, fp: str, sid: str, folder: Path) -> dict:
    """The history of a sample folder, checked: present, readable, with our fingerprint."""
    if not hist.is_file():
        raise _refuse(hist, "is missing", folder)
    try:
        meta = read_history_meta(hist)
        columns = read_columns(hist)
    except (ValueError, OSError) as exc:
        raise _refuse(hist, f"is damaged ({exc})", folder) from None
    if meta.get("fingerprint") != fp or meta.get("sample_id") != sid:
        raise _refuse(hist.with_suffix(".json"), f"belongs to another run (fingerprint "
                      f"{meta.get('fingerprint')}, sample {meta.get('sample_id')}; this run: {fp}, {sid})",
                      folder)
    return columns


def _same_rows(columns: dict, rows: list[dict]) -> bool:
    for name in rows[0] if rows else ():
        if name not in columns or len(columns[name]) < len(rows):
            return False
        want = np.array([r[name] for r in rows], dtype=np.float64)
        if not np.array_equal(np.asarray(columns[name][:len(rows)], dtype=np.float64), want, equal_nan=True):
            return False
    return True
