"""What the apps share: flags and the one way they fail.

Owns: ``ranged`` / ``edge_count`` / ``seed_list`` (``--seeds 1-20`` or ``1,4,7``) argument
types and ``Parser`` (a bad flag is one line naming the flag and the allowed range, exit code
2), the flag groups ``add_sample_flags``, ``add_executor_flags`` and ``add_runtime_flags``;
``app_main`` (every app's ``main`` goes through it: a user-caused failure is one line
``error: ...`` and exit code 2, a run stopped by the run guard one line and exit code 1, Ctrl-C
and SIGTERM exit code 130 after the app has kept what it had; no traceback), ``AppError`` (a
failure an app finds itself) and ``check_output`` (an output path refused before any work).
The boxes and sample ids are ``taichidem.presets``'; the run guard the apps attach is
``taichidem.record.guard.run_guard``.
"""
from __future__ import annotations

import argparse
import errno
import math
import os
import signal
import sys

from taichidem import paper
from taichidem.engine.errors import one_line_warnings
from taichidem.record.files import discard_open_temps, writable_or_refuse
from taichidem.record.guard import SimulationError


def edge_count(text: str) -> int:
    """0 (discs) or 3..MAX_EDGES (the library's limit: beyond it a mesh no longer changes)."""
    from taichidem.sample.polygons import MAX_EDGES
    allowed = f"must be 0 (discs) or an integer >= 3 and <= {MAX_EDGES}"
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--edges {text!r}: {allowed}") from None
    if n != 0 and not 3 <= n <= MAX_EDGES:
        raise argparse.ArgumentTypeError(f"--edges {n}: {allowed}")
    return n


def ranged(name, low, high, *, low_open=True, high_open=False, kind=float):
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: not a number") from None
        if not math.isfinite(v) or (v <= low if low_open else v < low) or \
                (high is not None and (v >= high if high_open else v > high)):
            lo = "(" if low_open else "["
            hi = ")" if high_open else "]"
            raise argparse.ArgumentTypeError(
                f"{name} {text}: out of range, allowed {lo}{low}, {'inf' if high is None else high}{hi}")
        return v
    return parse


def seed_list(text: str) -> list[int]:
    """``1-20``, ``1,4,7`` or ``3``: the seeds, each an integer >= 0, at most 10,000 of them."""
    seeds: list[int] = []
    limit = argparse.ArgumentTypeError(f"--seeds {text!r}: 1 to 10000 distinct integers >= 0")
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            first, last = int(lo), int(hi) if hi else int(lo)
            if last - first + 1 > 10_000 - len(seeds):   # counted before any list is built
                raise limit
            seeds += range(first, last + 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds {text!r}: give seeds as 1-20 or 1,4,7") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise limit
    return seeds


def add_sample_flags(p: argparse.ArgumentParser) -> None:
    """--element-size and --seed, shared by the apps that make samples."""
    # the library's rule: h at most the smallest particle diameter (the paper's 10 mm)
    p.add_argument("--element-size", type=ranged("--element-size", 0.0, paper.DIAMETER_MIN),
                   default=paper.ELEMENT_SIZE,
                   help=f"mesh element size h [m] of the polygon clumps, in (0, {paper.DIAMETER_MIN:g}] "
                        f"(at most the smallest particle diameter; default {paper.ELEMENT_SIZE:g})")
    p.add_argument("--seed", type=ranged("--seed", 0, None, low_open=False, kind=int), default=1,
                   help="random seed of the samples (default 1)")


def add_executor_flags(p: argparse.ArgumentParser, *, items: str, workers_one: str) -> None:
    """--workers and --scheduler (also $TAICHIDEM_SCHEDULER): where ``items`` run
    (``taichidem.studies.ensemble.open_executor``); ``workers_one`` says what --workers 1 does."""
    p.add_argument("--workers", type=ranged("--workers", 1, None, low_open=False, kind=int), default=None,
                   help=f"local worker processes running {items} side by side, each Taichi "
                        f"single-threaded (default: one per core); --workers 1 {workers_one}")
    p.add_argument("--scheduler", default=os.environ.get("TAICHIDEM_SCHEDULER"), metavar="ADDRESS",
                   help=f"run {items} on a Dask cluster at ADDRESS (tcp://HOST:PORT; default "
                        "$TAICHIDEM_SCHEDULER) instead of local processes; see docs/cluster.md")


def add_runtime_flags(p: argparse.ArgumentParser) -> None:
    """--arch, --threads and --fast-math, shared by the apps that start Taichi."""
    p.add_argument("--arch", choices=["cpu", "cuda", "vulkan", "gpu"], default="cpu",
                   help="Taichi backend (default cpu; gpu tries cuda then vulkan)")
    p.add_argument("--threads", type=ranged("--threads", 1, None, low_open=False, kind=int), default=None,
                   help="CPU threads (default: all cores)")
    p.add_argument("--fast-math", action="store_true",
                   help="let LLVM reassociate and fuse floating-point operations: faster, but the "
                        "results then depend on the CPU (default off: the same bytes on every "
                        "x86-64 CPU; docs/reproducibility.md)")


# ---------------------------------------------------------------------------------------------
# One way to fail
# ---------------------------------------------------------------------------------------------
class AppError(Exception):
    """A user-caused failure an app found itself (a refused folder, a damaged input file):
    ``app_main`` prints it as one line ``error: <message>`` and exits with code 2. The message
    says what is wrong, with which file or flag, and the allowed values or the fix."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line: ``error: <what>; see <prog> --help``
    (exit code 2). With ``raise_errors = True`` it raises ValueError instead (for re-reading
    the flags a run folder stored)."""

    raise_errors = False

    def error(self, message):
        if self.raise_errors:
            raise ValueError(message)
        self.exit(2, f"error: {message}; see {self.prog} --help\n")


#: errno -> what the user can do about it
_OS_FIXES = {
    errno.ENOSPC: "free some disk space or choose another output folder",
    errno.EDQUOT: "free some of your disk quota or choose another output folder",
    errno.EACCES: "choose a folder you may write to (or fix its permissions)",
    errno.EPERM: "choose a folder you may write to (or fix its permissions)",
    errno.EROFS: "the file system is read-only: choose another output folder",
    errno.ENOENT: "check the path",
    errno.ENOTDIR: "a part of the path is a file, not a folder: choose another path",
    errno.EISDIR: "give a file name, not a folder",
    errno.EWOULDBLOCK: "wait for that run to end or choose another --out",
    errno.EFBIG: "the file grew past the size this system allows: choose another output folder",
}


def one_line(text) -> str:
    """``text`` with its line breaks folded into single spaces."""
    return " ".join(str(text).split())


def describe_os_error(exc: OSError) -> str:
    """``<file>: <reason> [errno N]; <fix>`` for an OSError."""
    where = exc.filename if exc.filename is not None else "(no file named)"
    reason = exc.strerror or str(exc)
    fix = _OS_FIXES.get(exc.errno, "check the path and the disk")
    code = f" [errno {exc.errno}]" if exc.errno is not None else ""
    return one_line(f"{where}: {reason}{code}; {fix}")


def _raise_interrupt(signum, frame):
    # SIGTERM behaves like Ctrl-C, once: a second SIGTERM while the app keeps what it has is
    # ignored (kill -9 still ends it).
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def app_main(run, argv=None) -> int:
    """Run an app's ``run(argv) -> exit code`` the way every app of the package ends.

    - a user-caused failure: ``AppError``, a ValueError (the library's validation, a damaged
      input file), an OSError (a read-only folder, a full disk, a missing file): one line
      ``error: ...`` on stderr, exit code 2;
    - a run stopped by the run guard (``taichidem.record.guard.SimulationError``): one line
      naming step, body and quantity, exit code 1 (a simulation failure, not a user error);
    - Ctrl-C or SIGTERM (a handler raises KeyboardInterrupt in the main thread): the app keeps
      what it has (its own handler) and the code is 130; one reaching here prints
      ``interrupted``;
    - on every way out, temporary files not yet put in place are deleted;
    - the step's own warnings print as one line (``taichidem.engine.errors.one_line_warnings``).
    With the environment variable TAICHIDEM_TRACEBACK=1 the failures are raised instead.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    except ValueError:  # not the main thread: leave signals alone
        previous = None
    debug = os.environ.get("TAICHIDEM_TRACEBACK", "") not in ("", "0")
    one_line_warnings()
    try:
        return run(argv)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except SimulationError as exc:
        if debug:
            raise
        print(f"error: simulation stopped by the run guard: {one_line(exc)}", file=sys.stderr)
        return 1
    except (AppError, ValueError, OSError) as exc:   # the user's to fix: one line, exit 2
        if debug:
            raise
        text = describe_os_error(exc) if isinstance(exc, OSError) else one_line(exc)
        print(f"error: {text}", file=sys.stderr)
        return 2
    finally:
        discard_open_temps()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def check_output(path, *, folder: bool, flag: str = "--out", suffix: str | None = None):
    """Refuse an output ``path`` that cannot be written (``taichidem.record.files.
    writable_or_refuse``: a ValueError), or a file path not ending in ``suffix`` (e.g. ".png":
    ``--out figdir`` is not a picture's name: an AppError), before any work, naming ``flag``."""
    checked = writable_or_refuse(path, folder=folder, flag=flag)
    if suffix is not None and not str(path).lower().endswith(suffix):
        raise AppError(f"{flag} {path}: give a file name ending in {suffix}")
    return checked
