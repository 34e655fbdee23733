"""History CSVs: one flushed line per row, read back into numpy arrays.

Owns: the crash-tolerant ``HistoryWriter`` (a killed run keeps every row it wrote; a resumed
run appends without a second header), ``read_columns`` (any such CSV as numpy columns) and
``read_history`` (a test's history as a ``History``). No Taichi.
"""
from __future__ import annotations

import csv
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from taichidem.protocol.measure import History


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
    against the machine losing power).
    Use as a context manager; ``close`` is idempotent.
    """

    def __init__(self, path, columns: Sequence[str], *, append: bool = False,
                 fsync_every: int | None = None):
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
        self._file = None
        self.path = Path(path)
        self.columns = columns
        self.fsync_every = fsync_every
        self.row_count = 0  # rows written by this writer (not counting rows already in the file)
        header = ",".join(columns)
        if append and self.path.exists():
            self._drop_partial_line()
        if append and self.path.exists() and self.path.stat().st_size > 0:
            with open(self.path, encoding="utf-8", newline="") as f:
                found = f.readline().rstrip("\r\n")
            if found != header:
                raise ValueError(f"cannot append to {self.path}: its header {found!r} differs "
                                 f"from columns {header!r}")
            self._file = open(self.path, "a", encoding="utf-8", newline="")
        else:
            self._file = open(self.path, "w", encoding="utf-8", newline="")
            self._file.write(header + "\n")
            self._file.flush()

    def _drop_partial_line(self) -> None:
        """Cut a last line that lacks its newline (the process died while writing it)."""
        with open(self.path, "rb+") as f:
            data = f.read()
            if data.endswith(b"\n"):
                return
            # rfind gives -1 when not even the header is complete: then nothing is kept.
            f.truncate(data.rfind(b"\n") + 1)

    def write(self, row: Mapping) -> None:
        """Append one row: a mapping with exactly the writer's columns (numbers only)."""
        if self._file is None:
            raise ValueError(f"history {self.path} is closed")
        missing = [c for c in self.columns if c not in row]
        extra = [k for k in row if k not in self.columns]
        if missing or extra:
            raise ValueError(f"history row for {self.path}: missing columns {missing}, "
                             f"unknown columns {extra}")
        line = ",".join(_format_value(c, row[c]) for c in self.columns) + "\n"
        # One write call per line, flushed at once: a killed process leaves whole rows behind.
        self._file.write(line)
        self._file.flush()
        self.row_count += 1
        if self.fsync_every is not None and self.row_count % self.fsync_every == 0:
            os.fsync(self._file.fileno())

    def close(self) -> None:
        """Flush, fsync and close the file (safe to call twice)."""
        if self._file is None:
            return
        try:
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
            self._file = None

    @property
    def closed(self) -> bool:
        return self._file is None

    def __enter__(self) -> "HistoryWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def __del__(self):
        # A writer dropped without close still leaves a complete file.
        try:
            self.close()
        except Exception:
            pass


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
