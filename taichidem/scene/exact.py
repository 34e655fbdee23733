"""Elementary functions with the same bytes on every x86-64 CPU (numpy side).

Owns: ``sincos``, ``asin``, ``atan2`` (float64 arrays), ``log`` (a float), ``length``
(Euclidean length of 2-vectors) and ``dot2`` (row-wise dot product of 2-vectors), computed from
IEEE additions, multiplications, divisions, square roots and ``floor`` only. Each of these is
correctly rounded on any CPU and in
any SIMD width, and every expression here is one numpy operation at a time, so no compiler can
fuse or reorder them.

Why not ``np.sin`` / ``np.hypot`` / ``np.einsum`` / ``@``: numpy picks its loops by the CPU it
runs on (SVML or Highway kernels on AVX-512, glibc's FMA variants of ``sin``/``cos``/``hypot``
elsewhere, OpenBLAS kernels per core type behind ``@``), so their last bits depend on the CPU
(docs/reproducibility.md has the measurement). The scene, the sample and the engine's Taichi
kernels (``taichidem.engine.exact``, the same algorithm and constants) use these instead.

Method (fdlibm's ``__sin``/``__cos`` kernels, as in musl): reduce x by the nearest multiple n of
pi/2 with pi/2 split in three parts (Cody-Waite; the first two are 33-bit, so n x part is exact
for |n| < 2^20, |x| < 1.6e6 rad), evaluate the degree-13 sine and degree-14 cosine minimax
polynomials on [-pi/4, pi/4], and pick the quadrant from n mod 4. Error within 1 ulp of the
true value for |x| < 1.6e6 (checked against ``math.sin`` in tests/test_exact.py); beyond it the
reduction loses accuracy gradually, and the bytes stay the same on every CPU. ``asin``,
``atan2`` and ``log`` are fdlibm's ``__ieee754_asin``, ``atan``/``__ieee754_atan2`` and
``__ieee754_log`` (rational and polynomial
approximations, error below 1 ulp).
"""
from __future__ import annotations

import math

import numpy as np

# pi/2 in three parts: PIO2_1 and PIO2_2 have 33 significant bits (n * part exact for |n| < 2^20)
INV_PIO2 = 6.36619772367581382433e-01
PIO2_1 = 1.57079632673412561417e+00
PIO2_2 = 6.07710050630396597660e-11
PIO2_2T = 2.02226624879595063154e-21
# sin(x) = x + x^3 (S1 + x^2 S2 + ...), cos(x) = 1 - x^2/2 + x^4 (C1 + ...) on [-pi/4, pi/4]
S1, S2, S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
S4, S5, S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
C1, C2, C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
C4, C5, C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


def _kernels(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """sin and cos of r in [-pi/4, pi/4] (fdlibm's polynomials, tail term zero)."""
    z = r * r
    w = z * z
    ps = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6)
    s = r + z * r * (S1 + z * ps)
    pc = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6))
    hz = 0.5 * z
    one_minus = 1.0 - hz
    c = one_minus + (((1.0 - one_minus) - hz) + z * pc)
    return s, c


def sincos(x) -> tuple[np.ndarray, np.ndarray]:
    """(sin x, cos x) of a float64 array (or scalar) [rad], the same bytes on every CPU."""
    x = np.asarray(x, dtype=np.float64)
    n = np.floor(x * INV_PIO2 + 0.5)
    r = ((x - n * PIO2_1) - n * PIO2_2) - n * PIO2_2T
    s, c = _kernels(r)
    q = (n - 4.0 * np.floor(n * 0.25)).astype(np.int64)  # n mod 4, exact for integer-valued n
    sin = np.choose(q, [s, c, -s, -c])
    cos = np.choose(q, [c, -s, -c, s])
    return sin, cos


def dot2(a, b) -> np.ndarray:
    """Row-wise dot product of (..., 2) arrays: a0 b0 + a1 b1, two products and one sum."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def length(x, y=None) -> np.ndarray:
    """Euclidean length sqrt(x^2 + y^2) of (..., 2) vectors (``length(v)``) or of components
    (``length(x, y)``); no overflow guard (lengths here are metres)."""
    if y is None:
        v = np.asarray(x, dtype=np.float64)
        x, y = v[..., 0], v[..., 1]
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return np.sqrt(x * x + y * y)


# fdlibm __ieee754_asin: asin(x) = x + x^3 R(x^2) on |x| < 0.5, R = P/Q
PIO2_HI, PIO2_LO, PIO4_HI = 1.57079632679489655800e+00, 6.12323399573676603587e-17, 7.85398163397448278999e-01
_PS = (1.66666666666666657415e-01, -3.25565818622400915405e-01, 2.01212532134862925881e-01,
       -4.00555345006794114027e-02, 7.91534994289814532176e-04, 3.47933107596021167570e-05)
_QS = (-2.40339491173441421878e+00, 2.02094576023350569471e+00, -6.88283971605453293030e-01,
       7.70381505559019352791e-02)


def _asin_pq(t):
    p = t * (_PS[0] + t * (_PS[1] + t * (_PS[2] + t * (_PS[3] + t * (_PS[4] + t * _PS[5])))))
    q = 1.0 + t * (_QS[0] + t * (_QS[1] + t * (_QS[2] + t * _QS[3])))
    return p, q


def asin(x) -> np.ndarray:
    """asin x [rad] of a float64 array (or scalar) in [-1, 1] (NaN outside and for NaN), the
    same bytes on every CPU."""
    x = np.asarray(x, dtype=np.float64)
    a = np.abs(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        # |x| < 0.5
        p, q = _asin_pq(x * x)
        small = x + x * (p / q)
        # 0.5 <= |x| < 1: asin |x| = pi/2 - 2 asin sqrt((1 - |x|) / 2)
        t = (1.0 - a) * 0.5
        p, q = _asin_pq(t)
        s = np.sqrt(t)
        r = p / q
        near_one = PIO2_HI - (2.0 * (s + s * r) - PIO2_LO)
        w = (s.view(np.uint64) & np.uint64(0xFFFFFFFF00000000)).view(np.float64)
        c = (t - w * w) / (s + w)
        mid = PIO4_HI - ((2.0 * s * r - (PIO2_LO - 2.0 * c)) - (PIO4_HI - 2.0 * w))
        big = np.copysign(np.where(a >= 0.975, near_one, mid), x)
        one = x * PIO2_HI + x * PIO2_LO
        out = np.where(a < 0.5, small, np.where(a < 1.0, big, np.where(a == 1.0, one, np.nan)))
    return out


# fdlibm __ieee754_log: log(2^k (1 + f)) = k ln2 + log(1 + f), sqrt(2)/2 <= 1 + f < sqrt(2)
LN2_HI, LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_LG = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01,
       2.222219843214978396e-01, 1.818357216161805012e-01, 1.531383769920937332e-01,
       1.479819860511658591e-01)


def log(x: float) -> float:
    """Natural logarithm of a positive finite float, the same bytes on every CPU."""
    x = float(x)
    if not (x > 0.0 and math.isfinite(x)):
        raise ValueError(f"log: x = {x!r} must be positive and finite")
    m, e = math.frexp(x)             # x = m 2^e, 0.5 <= m < 1 (exact)
    if m < 0.7071067811865476:       # 1 + f in [sqrt(2)/2, sqrt(2))
        m, e = 2.0 * m, e - 1
    f, k = m - 1.0, float(e)
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (_LG[1] + w * (_LG[3] + w * _LG[5]))
    t2 = z * (_LG[0] + w * (_LG[2] + w * (_LG[4] + w * _LG[6])))
    hfsq = 0.5 * f * f
    return k * LN2_HI - ((hfsq - (s * (hfsq + (t2 + t1)) + k * LN2_LO)) - f)


# fdlibm atan: reduce |x| to [0, 7/16] about atan(0.5), atan(1), atan(1.5), atan(inf)
_ATAN_HI = np.array([4.63647609000806093515e-01, 7.85398163397448278999e-01,
                     9.82793723247329054082e-01, 1.57079632679489655800e+00, 0.0])
_ATAN_LO = np.array([2.26987774529616870924e-17, 3.06161699786838301793e-17,
                     1.39033110312309984516e-17, 6.12323399573676603587e-17, 0.0])
_AT = (3.33333333333329318027e-01, -1.99999999998764832476e-01, 1.42857142725034663711e-01,
       -1.11111104054623557880e-01, 9.09088713343650656196e-02, -7.69187620504482999495e-02,
       6.66107313738753120669e-02, -5.83357013379057348645e-02, 4.97687799461593236017e-02,
       -3.65315727442169155270e-02, 1.62858201153657823623e-02)
PI_LO = 1.2246467991473531772e-16


def _atan_abs(a: np.ndarray) -> np.ndarray:
    """atan of a >= 0 (inf allowed)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        band = np.select([a < 0.4375, a < 0.6875, a < 1.1875, a < 2.4375], [4, 0, 1, 2], 3)
        x = np.select([band == 0, band == 1, band == 2, band == 3],
                      [(2.0 * a - 1.0) / (2.0 + a), (a - 1.0) / (a + 1.0),
                       (a - 1.5) / (1.0 + 1.5 * a), -1.0 / a], a)
        z = x * x
        w = z * z
        s1 = z * (_AT[0] + w * (_AT[2] + w * (_AT[4] + w * (_AT[6] + w * (_AT[8] + w * _AT[10])))))
        s2 = w * (_AT[1] + w * (_AT[3] + w * (_AT[5] + w * (_AT[7] + w * _AT[9]))))
        direct = x - x * (s1 + s2)
        reduced = _ATAN_HI[band] - ((x * (s1 + s2) - _ATAN_LO[band]) - x)
    return np.where(band == 4, direct, reduced)


def atan2(y, x) -> np.ndarray:
    """atan2(y, x) [rad] in [-pi, pi] of float64 arrays (or scalars), the same bytes on every
    CPU (finite inputs; atan2(0, 0) = 0 and atan2(0, -1) = pi as in C)."""
    y, x = np.broadcast_arrays(np.asarray(y, dtype=np.float64), np.asarray(x, dtype=np.float64))
    with np.errstate(invalid="ignore", divide="ignore"):
        z = _atan_abs(np.abs(y / x))
        z = np.where(y == 0.0, 0.0, np.where(x == 0.0, PIO2_HI + PIO2_LO, z))
        z = np.where(np.signbit(x) & (x != 0.0) | (x == 0.0) & (y == 0.0) & np.signbit(x),
                     np.pi - (z - PI_LO), z)
    return np.copysign(z, y)
