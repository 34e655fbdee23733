"""The CPU-independent elementary functions (taichidem.scene.exact, taichidem.engine.exact):
within 1 ulp of the C library's correctly rounded or nearly so results, the numpy and Taichi
versions bit for bit equal in f64, and the special values right."""
import math

import numpy as np
import pytest
import taichi as ti

from taichidem.engine.exact import sincos
from taichidem.scene import exact


def _ulps(got, want):
    got, want = np.asarray(got, float), np.asarray(want, float)
    return np.abs(got - want) / np.spacing(np.maximum(np.abs(want), 1e-200))


@pytest.fixture(scope="module")
def angles():
    rng = np.random.default_rng(5)
    return np.concatenate([rng.uniform(-10.0, 10.0, 20000), rng.uniform(-1e5, 1e5, 2000),
                           np.arange(-16, 17) * (math.pi / 4), [0.0, -0.0, 1e-300, 1.5e6]])


def test_sincos_within_one_ulp(angles):
    s, c = exact.sincos(angles)
    assert _ulps(s, [math.sin(x) for x in angles]).max() <= 1.0
    assert _ulps(c, [math.cos(x) for x in angles]).max() <= 1.0
    assert exact.sincos(0.0) == (0.0, 1.0)


def test_asin_atan2_log_within_one_ulp():
    rng = np.random.default_rng(6)
    x = np.concatenate([rng.uniform(-1, 1, 20000), rng.uniform(0.97, 1.0, 2000), [0.0, 0.5, -0.5, 0.975, 1.0, -1.0]])
    assert _ulps(exact.asin(x), [math.asin(v) for v in x]).max() <= 1.0
    assert np.isnan(exact.asin(np.array([1.0 + 1e-15, -2.0, np.nan]))).all()
    y, z = rng.normal(size=(2, 20000)) * np.exp(rng.uniform(-5, 5, (2, 20000)))
    assert _ulps(exact.atan2(y, z), [math.atan2(a, b) for a, b in zip(y, z)]).max() <= 1.0
    for a, b in [(0.0, 0.0), (0.0, -1.0), (-0.0, -1.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0)]:
        assert float(exact.atan2(a, b)) == math.atan2(a, b)
    v = np.exp(rng.uniform(-40, 40, 5000))
    assert _ulps([exact.log(t) for t in v], np.log(v)).max() <= 1.0
    assert exact.log(1.0) == 0.0
    with pytest.raises(ValueError, match="positive"):
        exact.log(0.0)


@ti.kernel
def _sincos_kernel(x: ti.types.ndarray(), s: ti.types.ndarray(), c: ti.types.ndarray()):
    for i in x:
        s[i], c[i] = sincos(x[i])


def test_taichi_sincos_equals_numpy_bit_for_bit(angles, taichi_runtime):
    s, c = np.zeros_like(angles), np.zeros_like(angles)
    _sincos_kernel(angles, s, c)
    ws, wc = exact.sincos(angles)
    assert np.array_equal(s, ws) and np.array_equal(c, wc)
