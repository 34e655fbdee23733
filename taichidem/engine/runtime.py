"""Taichi start-up: the one place in taichidem that calls ``ti.init``.

Owns: backend selection (names -> Taichi archs, never ``ti.gpu``), precision, thread count,
the offline kernel cache, and the record of what was started (``runtime_info()``).
Nothing here runs at import time; ``taichidem.init`` is called by apps, tests and benchmarks.
"""
from __future__ import annotations

import contextlib
import io
import os

_ARCH_NAMES = ("cpu", "cuda", "vulkan", "gpu")
_PRECISIONS = ("f64", "f32")

_state: dict | None = None
_program = None      # the Taichi runtime object init() started (ti.reset() replaces it)
_generation = 0


def runtime_generation() -> int:
    """A number that changes whenever the Taichi runtime is replaced (``ti.reset()`` and a new
    ``init``): fields made before belong to a runtime that is gone."""
    import taichi.lang.impl as impl
    global _generation, _program
    if impl.get_runtime() is not _program:
        _generation += 1
        _program = impl.get_runtime()
    return _generation


def _reset_detected() -> bool:
    import taichi.lang.impl as impl
    return _state is not None and (impl.get_runtime() is not _program or impl.get_runtime().prog is None)


def init(arch: str = "cpu", precision: str = "f64", threads: int | None = None,
         *, quiet: bool = True, debug: bool = False, profile: bool = False) -> dict:
    """Start Taichi once for this process and return what was started.

    arch: "cpu" (x64/arm64 LLVM backend), "cuda", "vulkan", or "gpu" (tries cuda then vulkan;
    Taichi falls back to the CPU where neither works). precision: "f64" or "f32" for every float
    field and kernel. threads: CPU worker threads (None: all cores).
    Calling it again with the same settings is a no-op; with other settings it is an error
    (Taichi cannot be restarted without losing every field).
    """
    global _state
    if arch not in _ARCH_NAMES:
        raise ValueError(f"arch={arch!r} is not one of {', '.join(_ARCH_NAMES)}")
    if precision not in _PRECISIONS:
        raise ValueError(f"precision={precision!r} is not one of {', '.join(_PRECISIONS)}")
    limit = 4 * (os.cpu_count() or 1)
    if threads is not None and (not isinstance(threads, int) or isinstance(threads, bool)
                                or not 1 <= threads <= limit):
        raise ValueError(f"threads={threads!r} must be an integer in [1, {limit}] (4 x the "
                         f"{os.cpu_count()} cores of this machine) or None")
    wanted = {"arch": arch, "precision": precision, "threads": threads}
    if _state is not None and _reset_detected():  # ti.reset() since: start again
        _state = None
    if _state is not None:
        if {k: _state[k] for k in wanted} != wanted:
            raise RuntimeError(
                f"taichidem.init was already called with {_state_settings()}; "
                f"cannot restart Taichi with {wanted} in the same process")
        return dict(_state)

    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    import taichi as ti

    archs = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan,
             "gpu": [ti.cuda, ti.vulkan]}[arch]
    kwargs = dict(arch=archs, default_fp=ti.f64 if precision == "f64" else ti.f32,
                  default_ip=ti.i32, offline_cache=True, random_seed=0, debug=debug,
                  log_level=ti.WARN if quiet else ti.INFO, kernel_profiler=profile)
    if threads is not None:
        kwargs["cpu_max_num_threads"] = threads
    # ti.init prints a banner to stdout; apps keep stdout for their own tables.
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink) if quiet else contextlib.nullcontext():
        ti.init(**kwargs)
    actual = ti.lang.impl.current_cfg().arch
    _state = dict(wanted, backend=str(actual).split(".")[-1])
    runtime_generation()
    return dict(_state)


def _state_settings() -> dict:
    return {k: _state[k] for k in ("arch", "precision", "threads")} if _state else {}


def runtime_info() -> dict | None:
    """What ``init`` started (arch asked for, backend obtained, precision, threads), or None."""
    return dict(_state) if _state is not None else None


def ensure_init(**kwargs) -> dict:
    """Start Taichi with default settings unless it was started already (used by library code)."""
    if _state is not None and not _reset_detected():
        return dict(_state)
    return init(**kwargs)
