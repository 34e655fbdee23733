"""History CSVs: one flushed line per row, read back into numpy arrays.

Owns: the crash-tolerant ``HistoryWriter`` (a killed run keeps every row it wrote, a full disk
leaves whole rows only; a resumed run appends without a second header; an optional JSON
sidecar, e.g. the run's fingerprint), ``read_columns`` (any such CSV as numpy columns),
``read_history`` (a test's history as a ``History``) and ``read_history_meta`` (the sidecar).
No Taichi.
"""
from __future__ import annotations

import contextlib
import csv
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from taichidem.protocol.measure import UNDEFINED_COLUMNS, History
from taichidem.record.files import named_os_error, naming, read_json, write_json


def _format_value(column: str, value) -> str:
    """A CSV cell that reads back to the same number (ints as ints, floats by repr)."""
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))  # shortest string that round-trips; 'nan', 'inf' as such
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return _format_value(column, value.item())
    raise ValueError(f"history column {column!r}: value {value!r} is not a number")


class HistoryWriter:
    """CSV history of one sample: a header line, then one line per ``write``.

    path: the CSV file. columns: column names, in file order (no commas, quotes or line
    breaks). append: False (default) starts a new file (replacing one that is there); True
    continues an existing file without a second header, after checking that its header matches
    ``columns`` (a trailing partial line left by a killed run is dropped first); a missing or
    empty file is started fresh. fsync_every: also ``os.fsync`` every N rows (None: never;
    each row is flushed to the OS anyway, which survives the process being killed; fsync guards
    against the machine losing power). meta: a JSON-able dict written beside the CSV as its
    sidecar (``history.csv`` -> ``history.json``, atomically, with the columns) when the file is
    started; when appending, the sidecar there must hold the same (``read_history_meta`` reads
    it back).
    Each row is one unbuffered write: a killed process leaves whole rows (and at most one partial
    last line, which the readers drop); a write that fails (a full disk) is cut back to the last
    whole row and raises an OSError naming the file.
    Use as a context manager; ``close`` is idempotent.
    """

    def __init__(self, path, columns: Sequence[str], *, append: bool = False,
                 fsync_every: int | None = None, meta: Mapping | None = None):
        columns = tuple(columns)
        if not columns:
            raise ValueError("columns must name at least one column")
        for name in columns:
            if not isinstance(name, str) or not name or any(c in name for c in ',"\r\n'):
                raise ValueError(f"column name {name!r} must be a non-empty string without "
                                 "commas, quotes or line breaks")
        if len(set(columns)) != len(columns):
            raise ValueError(f"columns {columns!r} contain a duplicate name")
        if fsync_every is not None and (isinstance(fsync_every, bool)
                                        or not isinstance(fsync_every, int) or fsync_every < 1):
            raise ValueError(f"fsync_every={fsync_every!r} must be a positive integer or None")
        if meta is not None and not isinstance(meta, Mapping):
            raise ValueError(f"meta must be a dict or None, got {type(meta).__name__}")
        self._file = None
        self.path = Path(path)
        self.columns = columns
        self.fsync_every = fsync_every
        self.row_count = 0  # rows written by this writer (not counting rows already in the file)
        header = ",".join(columns)
        sidecar = None if meta is None else dict(meta, columns=list(columns))
        with naming(self.path):
            if append and self.path.exists():
                self._drop_partial_line()
            if append and self.path.exists() and self.path.stat().st_size > 0:
                with open(self.path, encoding="utf-8", newline="") as f:
                    found = f.readline().rstrip("\r\n")
                if found != header:
                    raise ValueError(f"cannot append to {self.path}: its header {found!r} differs "
                                     f"from columns {header!r}")
                if sidecar is not None:
                    there = read_history_meta(self.path)
                    if there != json.loads(json.dumps(sidecar)):
                        raise ValueError(f"cannot append to {self.path}: its sidecar "
                                         f"{sidecar_path(self.path)} holds {there}, not {sidecar}")
                self._file = open(self.path, "ab", buffering=0)  # noqa: SIM115 (the writer owns it until close)
                self._size = self.path.stat().st_size
            else:
                if sidecar is not None:
                    write_json(sidecar_path(self.path), sidecar)
                self._file = open(self.path, "wb", buffering=0)  # noqa: SIM115 (the writer owns it until close)
                self._size = 0
                self._write_line(header + "\n")

    def _drop_partial_line(self) -> None:
        """Cut a last line that lacks its newline (the process died while writing it)."""
        with open(self.path, "rb+") as f:
            data = f.read()
            if data.endswith(b"\n"):
                return
            # rfind gives -1 when not even the header is complete: then nothing is kept.
            f.truncate(data.rfind(b"\n") + 1)

    def _write_line(self, line: str) -> None:
        data = line.encode("utf-8")
        assert self._file is not None, "write after close"
        fd = self._file.fileno()
        try:
            done = 0
            while done < len(data):
                done += os.write(fd, data[done:])
        except OSError as exc:
            # Whole rows only: cut what part of this line got written (freeing space is
            # possible on a full disk), then say which file could not take it.
            try:
                os.ftruncate(fd, self._size)
                os.lseek(fd, self._size, os.SEEK_SET)  # else the next row leaves a hole
            except OSError:
                pass
            raise named_os_error(exc, self.path) from exc
        self._size += len(data)

    def write(self, row: Mapping) -> None:
        """Append one row: a mapping with exactly the writer's columns (numbers only)."""
        if self._file is None:
            raise ValueError(f"history {self.path} is closed")
        missing = [c for c in self.columns if c not in row]
        extra = [k for k in row if k not in self.columns]
        if missing or extra:
            raise ValueError(f"history row for {self.path}: missing columns {missing}, "
                             f"unknown columns {extra}")
        for c in self.columns:  # a state that blew up is not written: NaN only where undefined
            v = row[c]
            if isinstance(v, (float, np.floating)) and not math.isfinite(v) and \
                    not (math.isnan(v) and c in UNDEFINED_COLUMNS):
                raise ValueError(f"history {self.path}: row {self.row_count + 1}, column {c!r} is {v!r}; "
                                 f"only {', '.join(UNDEFINED_COLUMNS)} may be NaN (undefined), "
                                 "nothing is infinite; the row was not written")
        line = ",".join(_format_value(c, row[c]) for c in self.columns) + "\n"
        # One write call per line: a killed process leaves whole rows behind.
        self._write_line(line)
        self.row_count += 1
        if self.fsync_every is not None and self.row_count % self.fsync_every == 0:
            with naming(self.path):
                os.fsync(self._file.fileno())

    def close(self) -> None:
        """Fsync and close the file (safe to call twice)."""
        if self._file is None:
            return
        try:
            with naming(self.path):
                os.fsync(self._file.fileno())
        finally:
            self._file.close()
            self._file = None

    @property
    def closed(self) -> bool:
        return self._file is None

    def __enter__(self) -> HistoryWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def __del__(self):
        # A writer dropped without close still leaves a complete file.
        with contextlib.suppress(Exception):
            self.close()


def sidecar_path(path) -> Path:
    """The sidecar JSON of a history CSV (``history.csv`` -> ``history.json``)."""
    return Path(path).with_suffix(".json")


def read_history_meta(path) -> dict:
    """The ``meta`` a ``HistoryWriter`` wrote beside the CSV at ``path`` (with its columns); a
    missing or damaged sidecar is a ValueError naming it."""
    return read_json(sidecar_path(path), what="history sidecar")


def _parse_column(tokens: list[str]) -> np.ndarray:
    try:
        return np.array([int(t) for t in tokens], dtype=np.int64)
    except ValueError:
        return np.array([float(t) for t in tokens], dtype=np.float64)


def read_columns(path) -> dict[str, np.ndarray]:
    """Read a CSV of numbers written by ``HistoryWriter`` into {column: numpy array}, shape
    (row_count,) each.

    A column whose every cell is an integer is int64 (e.g. ``step``), others float64. A trailing
    partial line (a run killed mid-write) is ignored; any other malformed line is an error.
    """
    path = Path(path)
    with open(path, encoding="utf-8", newline="") as f:
        text = f.read()
    if not text:
        raise ValueError(f"history {path} is empty (no header)")
    complete = text.endswith("\n")
    lines = text.splitlines()
    if not complete:
        if len(lines) <= 1:
            raise ValueError(f"history {path} has no complete header line")
        lines = lines[:-1]  # the row the process was writing when it died
    header, *body = list(csv.reader(lines))
    for number, row in enumerate(body, start=2):
        if len(row) != len(header):
            raise ValueError(f"history {path} line {number}: {len(row)} cells, expected {len(header)}")
    return {name: (_parse_column([row[k] for row in body]) if body else np.zeros(0, dtype=np.float64))
            for k, name in enumerate(header)}


def read_history(path) -> History:
    """Read a test's ``history.csv`` (the columns of ``HISTORY_COLUMNS``) as a ``History``."""
    try:
        return History.from_columns(read_columns(path))
    except ValueError as exc:
        raise ValueError(f"history {path}: {exc}") from None
