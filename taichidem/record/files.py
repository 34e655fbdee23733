"""Files of a results folder written so that no fault leaves a half-written one in place.

Owns: ``AtomicFile`` and ``atomic_write`` (a temporary file in the target's folder, fsynced,
then ``os.replace``d over the target: a reader sees the old file or the new one, never part of
one; the temporary file is removed on every exit path that Python sees, and by ``clean_temps``
the next time the folder is used after a ``kill -9``), ``write_text`` / ``write_json``,
``file_sha256``,
``named_os_error`` (an ``OSError`` that names the file the user asked for, not a temporary
one), ``check_writable`` (refuse an output path before any work), and ``FolderLock`` (one
process per results folder; the lock goes with the process, even a killed one). No Taichi.
"""
from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import tempfile
import weakref
from pathlib import Path

TEMP_SUFFIX = ".tmp"
LOCK_NAME = ".taichidem.lock"

_open_temps: weakref.WeakSet[AtomicFile] = weakref.WeakSet()
_umask = None


def _file_mode() -> int:
    """The mode ``open()`` would give a new file (0o666 less the umask): mkstemp makes 0o600."""
    global _umask
    if _umask is None:
        _umask = os.umask(0)
        os.umask(_umask)
    return 0o666 & ~_umask


def temp_name(path) -> str:
    """Prefix of the temporary files written for ``path`` (``.NAME.<random>.tmp``)."""
    return f".{Path(path).name}."


def named_os_error(exc: OSError, path) -> OSError:
    """``exc`` as an OSError naming ``path`` (the final file), with its errno and reason kept."""
    filename = exc.filename
    if filename is None or str(filename).endswith(TEMP_SUFFIX):
        filename = os.fspath(path)
    new = OSError(exc.errno, exc.strerror or str(exc), filename)
    new.__cause__ = exc
    return new


@contextlib.contextmanager
def naming(path):
    """Re-raise an OSError from the block as one that names ``path``."""
    try:
        yield
    except OSError as exc:
        if exc.filename is not None and not str(exc.filename).endswith(TEMP_SUFFIX):
            raise
        raise named_os_error(exc, path) from exc


class AtomicFile:
    """A file written under a temporary name beside ``path`` and put in place by ``commit()``.

    ``file``: the open binary file (write to it, or hand it to a library that writes to a file
    object). ``commit()`` flushes, fsyncs, closes and renames it over ``path`` (the same folder,
    so the rename is atomic); ``discard()`` closes and deletes it (a no-op after ``commit``).
    Any OSError names ``path``. A temporary file still open when the interpreter exits is
    deleted then.
    """

    def __init__(self, path):
        self.path = Path(path)
        folder = self.path.parent if str(self.path.parent) else Path(".")
        with naming(self.path):
            fd, name = tempfile.mkstemp(prefix=temp_name(self.path), suffix=TEMP_SUFFIX, dir=folder)
        self.temp = Path(name)
        with contextlib.suppress(AttributeError, OSError):  # no fchmod (Windows): the temp's mode stays
            os.fchmod(fd, _file_mode())
        self.file = os.fdopen(fd, "wb")
        self.done = False
        _open_temps.add(self)

    def commit(self) -> Path:
        if self.done:
            raise ValueError(f"{self.path}: already committed or discarded")
        try:
            with naming(self.path):
                self.file.flush()
                os.fsync(self.file.fileno())
                self.file.close()
                os.replace(self.temp, self.path)
        except BaseException:
            self.discard()
            raise
        self.done = True
        _open_temps.discard(self)
        return self.path

    def discard(self) -> None:
        if self.done:
            return
        self.done = True
        _open_temps.discard(self)
        with contextlib.suppress(OSError):  # the buffered bytes could not be written: dropped anyway
            self.file.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.temp)

    def __del__(self):
        with contextlib.suppress(Exception):
            self.discard()


@contextlib.contextmanager
def atomic_write(path):
    """``with atomic_write(path) as f: f.write(...)``: ``path`` gets the bytes written when
    the block ends normally; on any exception (KeyboardInterrupt included) it keeps what it
    had and no temporary file is left."""
    out = AtomicFile(path)
    try:
        yield out.file
    except BaseException:
        out.discard()
        raise
    out.commit()


def file_sha256(path) -> str:
    """The sha256 of a file's bytes (hex): what a run's records hold to prove their files."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path) as f, naming(path):
        f.write(data)
    return Path(path)


def write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def write_json(path, document, *, indent: int | None = 2) -> Path:
    """Write ``document`` as strict JSON (no NaN) to ``path`` atomically."""
    return write_text(path, json.dumps(document, indent=indent, allow_nan=False) + "\n")


def read_json(path, *, what: str = "file") -> dict:
    """Read a JSON object; a missing, unreadable or damaged file is a ValueError naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{what} {path} is missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} {path} cannot be read ({exc})") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what} {path} is damaged (not JSON: {exc.msg} at line {exc.lineno})") from None
    if not isinstance(document, dict):
        raise ValueError(f"{what} {path} is damaged (a JSON {type(document).__name__}, not an object)")
    return document


def clean_temps(folder, names) -> list[Path]:
    """Delete the temporary files a killed process left in ``folder`` for the files ``names``
    (this module's ``.NAME.*.tmp`` and the checkpoint writer's ``NAME.*.tmp``); returns them."""
    folder = Path(folder)
    gone: list[Path] = []
    if not folder.is_dir():
        return gone
    for name in names:
        for pattern in (f".{name}.*{TEMP_SUFFIX}", f"{name}.*{TEMP_SUFFIX}"):
            for p in folder.glob(pattern):
                if p.is_file():
                    with contextlib.suppress(FileNotFoundError):
                        p.unlink()
                    gone.append(p)
    return gone


def discard_open_temps() -> None:
    """Delete every temporary file not yet committed (the apps call it on their way out)."""
    for f in list(_open_temps):
        f.discard()


def check_writable(path, *, folder: bool) -> Path:
    """Refuse, before any work, an output that cannot be written: ``path`` a folder
    (``folder=True``) or a file, or the nearest part of it that exists, must be a folder we
    may write in, and a file path must not be a folder. Creates nothing. Raises OSError naming
    the path (NotADirectoryError, IsADirectoryError, PermissionError)."""
    path = Path(path)
    if path.exists():
        if folder and not path.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, "exists and is not a folder", os.fspath(path))
        if not folder and path.is_dir():
            raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", os.fspath(path))
        target = path if folder else path.parent
    else:
        target = path.parent
    while not target.exists() and target != target.parent:
        target = target.parent
    target = target if str(target) else Path(".")
    if not target.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"{target} is a file, not a folder", os.fspath(path))
    if not os.access(target, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, f"folder {target} is not writable", os.fspath(path))
    return path


def writable_or_refuse(path, *, folder: bool, flag: str) -> Path:
    """``check_writable``, its OSError turned into one ValueError naming ``flag`` and the fix
    (what the apps print for an ``--out`` they cannot write to)."""
    try:
        return check_writable(path, folder=folder)
    except OSError as exc:
        raise ValueError(f"{flag} {path}: {exc.strerror}; choose "
                         f"{'a folder' if folder else 'a file in a folder'} you may write to") from None


class FolderLock:
    """An exclusive lock on a results folder for as long as this process uses it.

    ``acquire()`` raises BlockingIOError naming the folder when another process holds it (an
    ``flock`` on ``LOCK_NAME``: the system drops it when the holder ends, killed or not).
    Where ``fcntl`` is missing (Windows) it locks nothing.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self._fd = None

    def acquire(self) -> FolderLock:
        try:
            import fcntl
        except ImportError:
            return self
        path = self.folder / LOCK_NAME
        with naming(path):
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise BlockingIOError(errno.EWOULDBLOCK, "in use by another running process",
                                  os.fspath(self.folder)) from None
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
