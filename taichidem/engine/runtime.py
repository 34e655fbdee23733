"""Taichi start-up: the one place in taichidem that calls ``ti.init``.

Owns: backend selection (names -> Taichi archs, never ``ti.gpu``), precision, thread count,
the arithmetic mode (``fast_math``), the offline kernel cache (one folder per CPU kind, since
Taichi compiles for the host's instruction set: a home folder shared by the machines of a
cluster must not hand one CPU's kernels to another; a lock a killed process left in it is
cleared, ``clear_stale_lock``; its size cap, ``CACHE_MAX_BYTES``; and its writing at exit one
process at a time, ``write_cache_in_turn``), the CPU the kernels are compiled for
(``cpu_info()``) and the record of what was started (``runtime_info()``).

Reproducible by default: ``fast_math=False`` keeps LLVM from reassociating, contracting to FMA
and assuming no NaN/inf, so every floating-point operation of a kernel is the IEEE operation
written, whatever instruction set Taichi compiles for on this CPU (AVX-512, AVX2, AVX). With
the kernels' own ``sin``/``cos`` (``taichidem.engine.exact``) a run gives the same bytes on any
x86-64 CPU for the same inputs, versions, precision and thread count (docs/reproducibility.md).
``fast_math=True`` is the opt-in fast mode: results then depend on the CPU.
Nothing here runs at import time; ``taichidem.init`` is called by apps, tests and benchmarks.
"""
from __future__ import annotations

import atexit
import contextlib
import hashlib
import io
import os
import platform
import time
from functools import lru_cache

try:
    import fcntl
except ImportError:   # not on Windows: the processes there write the cache as Taichi does
    fcntl = None  # type: ignore[assignment]

_ARCH_NAMES = ("cpu", "cuda", "vulkan", "gpu")
_PRECISIONS = ("f64", "f32")

_state: dict | None = None
_program = None      # the Taichi runtime object init() started (ti.reset() replaces it)
_generation = 0
_writer_registered = False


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


#: CPU flags that decide which vector instructions LLVM compiles the kernels for (its host
#: detection reads the same CPUID bits); with fast_math off they do not change the results
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "bmi2", "avx512f", "avx512dq", "avx512cd",
             "avx512bw", "avx512vl", "avx512_vnni", "avx512_bf16", "avx512_fp16", "amx_tile",
             "asimd", "sve")


@lru_cache(maxsize=1)
def cpu_info() -> dict:
    """The CPU this process compiles for: ``model`` (the model name), ``vendor``, ``machine``
    (e.g. x86_64) and ``isa`` (the ``ISA_FLAGS`` it has), from /proc/cpuinfo where there is
    one."""
    model = vendor = ""
    flags: set = set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "Model") and not model:
                    model = value.strip()
                elif key in ("vendor_id", "CPU implementer") and not vendor:
                    vendor = value.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = set(value.split())
                    if model:
                        break
    except OSError:
        pass
    return {"model": model or platform.processor() or "unknown", "vendor": vendor or "unknown",
            "machine": platform.machine(), "isa": [f for f in ISA_FLAGS if f in flags]}


def _cache_folder() -> str:
    """Taichi's offline-cache folder ($TI_OFFLINE_CACHE_FILE_PATH or its default) / one
    sub-folder per CPU kind (machine and ISA flags)."""
    base = os.environ.get("TI_OFFLINE_CACHE_FILE_PATH") or os.path.join(
        os.path.expanduser("~"), ".cache", "taichi", "ticache")
    cpu = cpu_info()
    kind = hashlib.sha256(" ".join([cpu["machine"], *cpu["isa"]]).encode()).hexdigest()[:12]
    return os.path.join(base, f"taichidem-{cpu['machine']}-{kind}")


#: a Taichi offline-cache lock older than this [s] is taken as left by a killed process
STALE_LOCK_AGE = 60.0


def clear_stale_lock(folder: str, age: float = STALE_LOCK_AGE) -> bool:
    """Remove ``folder``/ticache.lock if it is older than ``age`` seconds; True if removed.
    Taichi holds the lock only while it reads or writes the cache index (well under a second);
    a process killed meanwhile (a SIGKILL, a crash) leaves it, and every later process then
    warns on stderr that the lock failed and does not update the cache."""
    lock = os.path.join(folder, "ticache.lock")
    try:
        if time.time() - os.path.getmtime(lock) > age:
            os.remove(lock)
            return True
    except OSError:   # no lock, or another process removed it first
        pass
    return False


#: Taichi's offline cache keeps at most this many bytes of kernels (least recently used go
#: first). Taichi's default, 100 MiB, is about what the test suite compiles (the quick tests
#: alone wrote 92 MB into an empty cache): its cleaning then dropped kernels that the next run
#: compiled again
CACHE_MAX_BYTES = 1 << 30

#: the lock file (in the cache folder) that taichidem processes take in turn to write the cache
WRITER_LOCK = "taichidem-writer.lock"


def write_cache_in_turn(folder: str) -> None:
    """Write this process's new kernels into Taichi's offline cache ``folder`` (``ti.reset()``
    writes them) while holding an flock on ``folder``/``WRITER_LOCK``, so that taichidem
    processes write one after another. Run at exit (``init`` registers it). Taichi writes at
    exit under its own lock file, which it tries 5 times in 200 ms: when two processes ended
    together (the test workers, an ensemble's workers), the later one warned "Lock ...
    ticache.lock failed" and its kernels were lost, to be compiled again by the next run."""
    if _state is None or _reset_detected():
        return
    import taichi as ti
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, WRITER_LOCK), "a") as f:
        if fcntl is not None:
            fcntl.flock(f, fcntl.LOCK_EX)    # released when the file closes
        ti.reset()


def check_settings(arch: str = "cpu", precision: str = "f64", threads: int | None = None,
                   fast_math: bool = False) -> None:
    """ValueError naming the first of ``init``'s settings out of its range (nothing started):
    apps call it before they write anything."""
    if arch not in _ARCH_NAMES:
        raise ValueError(f"arch={arch!r} is not one of {', '.join(_ARCH_NAMES)}")
    if precision not in _PRECISIONS:
        raise ValueError(f"precision={precision!r} is not one of {', '.join(_PRECISIONS)}")
    limit = 4 * (os.cpu_count() or 1)
    if threads is not None and (not isinstance(threads, int) or isinstance(threads, bool)
                                or not 1 <= threads <= limit):
        raise ValueError(f"threads={threads!r} must be an integer in [1, {limit}] (4 x the "
                         f"{os.cpu_count()} cores of this machine) or None")
    if not isinstance(fast_math, bool):
        raise ValueError(f"fast_math={fast_math!r} must be True or False")


def init(arch: str = "cpu", precision: str = "f64", threads: int | None = None,
         *, fast_math: bool = False, quiet: bool = True, debug: bool = False,
         profile: bool = False) -> dict:
    """Start Taichi once for this process and return what was started.

    arch: "cpu" (x64/arm64 LLVM backend), "cuda", "vulkan", or "gpu" (tries cuda then vulkan;
    Taichi falls back to the CPU where neither works). "cuda" or "vulkan" where Taichi finds no
    such device is a ValueError naming it (Taichi would run on the CPU, and figures asked of the
    GPU would be the CPU's). precision: "f64" or "f32" for every float
    field and kernel. threads: CPU worker threads (None: all cores). fast_math: let LLVM
    reassociate and fuse (faster; the results then depend on the CPU; default off: the same
    bytes on every x86-64 CPU).
    Calling it again with the same settings is a no-op; with other settings it is an error
    (Taichi cannot be restarted without losing every field).
    """
    global _state
    check_settings(arch, precision, threads, fast_math)
    wanted = {"arch": arch, "precision": precision, "threads": threads, "fast_math": fast_math}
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
    cache = _cache_folder()
    clear_stale_lock(cache)
    kwargs = dict(arch=archs, default_fp=ti.f64 if precision == "f64" else ti.f32,
                  default_ip=ti.i32, offline_cache=True, offline_cache_file_path=cache,
                  offline_cache_max_size_of_files=CACHE_MAX_BYTES,
                  random_seed=0, debug=debug, fast_math=fast_math, log_level=ti.WARN if quiet else ti.INFO,
                  kernel_profiler=profile)
    if threads is not None:
        kwargs["cpu_max_num_threads"] = threads
    # ti.init prints a banner to stdout; apps keep stdout for their own tables.
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink) if quiet else contextlib.nullcontext():
        ti.init(**kwargs)
    backend = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    if arch in ("cuda", "vulkan") and backend != arch:
        raise ValueError(f"arch={arch!r}: Taichi found no {arch} device on this machine (it would run "
                         f"on the CPU, {backend}); use arch 'cpu', or 'gpu' to take a GPU where there is one")
    _state = dict(wanted, backend=backend, cpu=cpu_info())
    runtime_generation()
    global _writer_registered
    if not _writer_registered:
        atexit.register(write_cache_in_turn, cache)
        _writer_registered = True
    return dict(_state)


def _state_settings() -> dict:
    return {k: _state[k] for k in ("arch", "precision", "threads", "fast_math")} if _state else {}


def runtime_info() -> dict | None:
    """What ``init`` started (arch asked for, backend obtained, precision, threads, fast_math,
    the ``cpu`` compiled for), or None."""
    return dict(_state) if _state is not None else None


def ensure_init(**kwargs) -> dict:
    """Start Taichi with default settings unless it was started already (used by library code)."""
    if _state is not None and not _reset_detected():
        return dict(_state)
    return init(**kwargs)
