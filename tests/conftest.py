"""Test session set-up: Taichi is started once, on the CPU, in f64 with 2 threads.

``taichidem.init`` may be called only once per process with one setting, so every test that needs
another setting (the thread-count reproducibility test) runs a subprocess instead.

Taichi compiles with ``advanced_optimization`` off here (``TI_ADVANCED_OPTIMIZATION=0``, unless
the environment sets it; the apps and benchmarks the tests start inherit it): the tests spend
most of their time compiling, and the quick tests took 316 s with it off against 477 s on, both
with an empty kernel cache (docs/performance.md, "The tests"). The kernels compute the same
bytes either way: the golden runs are checked at Taichi's default and with it off
(tests/test_golden.py).
"""
import os

import pytest

os.environ.setdefault("TI_ADVANCED_OPTIMIZATION", "0")


@pytest.fixture(scope="session", autouse=True)
def taichi_runtime():
    """Start Taichi for the whole session (a no-op for tests that never touch it)."""
    import taichidem
    return taichidem.init(arch="cpu", precision="f64", threads=2)
