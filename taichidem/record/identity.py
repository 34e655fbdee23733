"""Run identity: which code made a result, and one fingerprint of everything that decides it.

Owns: ``code_version()`` (the package version, the ``git rev-parse HEAD`` of the checkout the
package is imported from when there is one, else a hash of the package's source files, and the
Python, Taichi and numpy versions, which change results bit for bit), ``fingerprint(settings,
code)`` (a short hash of the settings that decide a run's results and of the code version) and
``conditions()`` (what decides the bytes besides the inputs: the CPU and the instruction-set
flags the kernels are compiled for, fast math, precision, threads, the versions; run.json, the
bench's JSON and the study reports carry it). A results file that carries a fingerprint belongs
to the run with that fingerprint only. No Taichi import.
"""
from __future__ import annotations

import hashlib
import json
import platform
import subprocess
import sys
from functools import lru_cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from taichidem.engine.runtime import cpu_info, runtime_info

PACKAGE = Path(__file__).resolve().parents[1]


def _distribution_version(name: str) -> str | None:
    try:
        return version(name)
    except PackageNotFoundError:
        return None


def _git_head(package: Path) -> str | None:
    """HEAD of the git checkout whose top folder holds the package (not of a repository the
    package merely lies inside, such as a project that vendors a virtual environment)."""
    try:
        top = subprocess.run(["git", "-C", str(package), "rev-parse", "--show-toplevel", "HEAD"],
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    lines = top.stdout.split()
    if top.returncode != 0 or len(lines) != 2:
        return None
    if Path(lines[0]).resolve() != package.parent:
        return None
    return lines[1]


def source_hash(package: Path = PACKAGE) -> str:
    """sha256 (first 16 hex digits) of every ``.py`` file of the package, by relative path."""
    h = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        h.update(str(path.relative_to(package)).encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def code_version() -> dict:
    """{"taichidem": version, "git": HEAD or None, "source": hash or None (given when git is
    not), "python": version, "taichi": version, "numpy": version}."""
    # the root package is loaded before any of its modules: its __version__ is there already
    version = getattr(sys.modules.get("taichidem"), "__version__", None) or _distribution_version("taichidem")
    head = _git_head(PACKAGE)
    return {"taichidem": version, "git": head, "source": None if head else source_hash(),
            "python": platform.python_version(), "taichi": _distribution_version("taichi"),
            "numpy": _distribution_version("numpy")}


def conditions(*, fast_math: bool | None = None, precision: str | None = None,
               threads: int | None = None) -> dict:
    """What decides a run's bytes besides its inputs and code: ``cpu`` (model, vendor, machine
    and the instruction-set flags LLVM compiles for, ``taichidem.engine.runtime.cpu_info``),
    ``fast_math``, ``precision``, ``threads`` (each as given, else as Taichi was started in
    this process, else taichidem's default), and the Python/Taichi/numpy versions. With
    fast_math off the CPU does not change the bytes; it is recorded so that a fast-math run
    can say where it ran."""
    started = runtime_info() or {}
    code = code_version()
    return {"cpu": cpu_info(),
            "fast_math": bool(started.get("fast_math", False) if fast_math is None else fast_math),
            "precision": precision or started.get("precision", "f64"),
            "threads": threads if threads is not None else started.get("threads"),
            "backend": started.get("backend"),
            **{k: code[k] for k in ("python", "taichi", "numpy")}}


def describe_code(code: dict) -> str:
    """One phrase naming a code version, e.g. ``taichidem 0.1.0 at git 1a2b3c4d``."""
    where = f"git {code['git'][:12]}" if code.get("git") else f"source {code.get('source')}"
    return f"taichidem {code.get('taichidem')} at {where}, taichi {code.get('taichi')}"


def fingerprint(settings: dict, code: dict | None = None) -> str:
    """First 16 hex digits of the sha256 of ``settings`` and ``code`` (default: this code) as
    canonical JSON (sorted keys)."""
    code = code_version() if code is None else code
    text = json.dumps({"settings": settings, "code": code}, sort_keys=True, allow_nan=False,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
