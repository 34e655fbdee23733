"""Test session set-up: Taichi is started once, on the CPU, in f64 with 2 threads.

``taichidem.init`` may be called only once per process with one setting, so every test that needs
another setting (the thread-count reproducibility test) runs a subprocess instead.
"""
import pytest


@pytest.fixture(scope="session", autouse=True)
def taichi_runtime():
    """Start Taichi for the whole session (a no-op for tests that never touch it)."""
    import taichidem
    return taichidem.init(arch="cpu", precision="f64", threads=2)
