"""A Taichi offline-cache lock left by a killed process (a SIGKILL mid-dump) is cleared at
start-up: before, every later process warned on stderr "Lock ... ticache.lock failed" and did
not update its cache (seen here after the crash tests: an app's one-line error became four).
Processes that end together write the cache in turn (``runtime.write_cache_in_turn``)."""
import fcntl
import os
import subprocess
import sys
import time

from taichidem.engine.runtime import STALE_LOCK_AGE, WRITER_LOCK, clear_stale_lock

SCRIPT = """
import taichi as ti
import taichidem
taichidem.init()
f = ti.field(float, shape=4)

@ti.kernel
def fill():
    for i in f:
        f[i] = i * 0.5

fill()
print(float(f[3]), flush=True)
"""


def test_only_an_old_lock_is_removed(tmp_path):
    lock = tmp_path / "ticache.lock"
    lock.write_text("")
    assert not clear_stale_lock(str(tmp_path))           # fresh: another process may hold it
    assert lock.exists()
    old = time.time() - STALE_LOCK_AGE - 5
    os.utime(lock, (old, old))
    assert clear_stale_lock(str(tmp_path)) and not lock.exists()
    assert not clear_stale_lock(str(tmp_path))           # none left: nothing to do


def _folder(env) -> str:
    return subprocess.run([sys.executable, "-c", "from taichidem.engine.runtime import _cache_folder;"
                           "print(_cache_folder())"], env=env, capture_output=True, text=True).stdout.strip()


def test_a_process_that_ends_waits_its_turn_to_write_the_cache(tmp_path):
    """While another taichidem process holds the writer lock, a process that has finished its
    work waits at exit and writes nothing; once the lock is free it writes its kernel and ends
    without Taichi's lock warning (before, the second of two test workers ending together warned
    and lost its kernels)."""
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=str(tmp_path / "cache"), TI_SKIP_VERSION_CHECK="ON")
    folder = _folder(env)
    os.makedirs(folder)
    script = tmp_path / "kernel.py"
    script.write_text(SCRIPT)
    with open(os.path.join(folder, WRITER_LOCK), "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        proc = subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "1.5"     # its work is done
        time.sleep(2.0)
        assert proc.poll() is None                          # it waits for the lock
        assert not any(f.endswith(".tic") for f in os.listdir(folder))
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-2000:]
    assert "Lock" not in err, err[-2000:]
    assert any(f.endswith(".tic") for f in os.listdir(folder))


def test_a_process_after_a_killed_one_starts_quietly(tmp_path):
    """A cache folder with an hour-old lock: a taichidem process compiles, runs, writes its
    cache and says nothing on stderr about the lock; the lock is gone after it."""
    cache = tmp_path / "cache"
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=str(cache), TI_SKIP_VERSION_CHECK="ON")
    folder = _folder(env)
    assert folder.startswith(str(cache))  # the per-CPU sub-folder of this cache
    os.makedirs(folder)
    lock = os.path.join(folder, "ticache.lock")
    open(lock, "w").close()
    os.utime(lock, (time.time() - 3600,) * 2)
    script = tmp_path / "kernel.py"
    script.write_text(SCRIPT)
    res = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "1.5"
    assert "Lock" not in res.stderr, res.stderr[-2000:]
    assert not os.path.exists(lock)
