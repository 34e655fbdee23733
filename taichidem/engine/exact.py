"""Elementary functions with the same bytes on every x86-64 CPU (Taichi side).

Owns: ``sincos(x)`` as a ``ti.func``, from additions, multiplications and ``floor`` only, and
``finite(x)`` (from the bits, whatever the arithmetic mode).
Taichi lowers ``ti.sin`` / ``ti.cos`` to the C library's ``sin`` / ``cos``, and glibc picks its
implementation by the CPU (an FMA variant where the CPU has FMA): the last bit of a clump's disc
positions then depends on the machine, and a trajectory with it. This is the algorithm and the
constants of ``taichidem.scene.exact`` (fdlibm's kernels with a three-part pi/2 reduction), so the
numpy side and the kernels agree bit for bit in f64. In f32 it uses Cephes' single-precision
polynomials with a pi/2 split whose first part has 8 bits (n x part exact for |n| < 2^16).
With ``fast_math`` off (taichidem's default) LLVM neither fuses nor reorders these operations.
"""
import taichi as ti
import taichi.lang.impl as impl

from taichidem.scene import exact as _np

# f32: pi/2 = P1 + P2 + P3 (Cephes' DP1..DP3 doubled), sin/cos minimax on [-pi/4, pi/4]
_F32_P = (1.5703125, 4.837512969970703125e-4, 7.549789948768648e-8)
_F32_S = (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1)
_F32_C = (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2)


def _is_f32() -> bool:
    return impl.get_runtime().default_fp == ti.f32


@ti.func
def _quadrant(s, c, n):
    q = ti.cast(n - 4.0 * ti.floor(n * 0.25), ti.i32)
    sn, cs = s, c
    if q == 1:
        sn, cs = c, -s
    elif q == 2:
        sn, cs = -s, -c
    elif q == 3:
        sn, cs = -c, s
    return sn, cs


@ti.func
def sincos(x):
    """(sin x, cos x) of an angle x [rad] in the default float type."""
    sn, cs = 0.0, 0.0
    if ti.static(_is_f32()):
        n = ti.floor(x * _np.INV_PIO2 + 0.5)
        r = ((x - n * _F32_P[0]) - n * _F32_P[1]) - n * _F32_P[2]
        z = r * r
        s = ((_F32_S[0] * z + _F32_S[1]) * z + _F32_S[2]) * z * r + r
        c = ((_F32_C[0] * z + _F32_C[1]) * z + _F32_C[2]) * z * z - 0.5 * z + 1.0
        sn, cs = _quadrant(s, c, n)
    else:
        n = ti.floor(x * _np.INV_PIO2 + 0.5)
        r = ((x - n * _np.PIO2_1) - n * _np.PIO2_2) - n * _np.PIO2_2T
        z = r * r
        w = z * z
        ps = _np.S2 + z * (_np.S3 + z * _np.S4) + z * w * (_np.S5 + z * _np.S6)
        s = r + z * r * (_np.S1 + z * ps)
        pc = z * (_np.C1 + z * (_np.C2 + z * _np.C3)) + w * w * (_np.C4 + z * (_np.C5 + z * _np.C6))
        hz = 0.5 * z
        one_minus = 1.0 - hz
        c = one_minus + (((1.0 - one_minus) - hz) + z * pc)
        sn, cs = _quadrant(s, c, n)
    return sn, cs


@ti.kernel
def probe_sines(x: ti.types.ndarray(), libm: ti.types.ndarray(), exact: ti.types.ndarray()):
    """libm[i] = ti.sin(x[i]) + ti.cos(x[i]) (the C library's) and exact[i] = the same by
    ``sincos``: ``python -m taichidem.studies.golden --probe`` compares their bytes across CPUs."""
    for i in range(x.shape[0]):
        libm[i] = ti.sin(x[i]) + ti.cos(x[i])
        s, c = sincos(x[i])
        exact[i] = s + c


@ti.kernel
def probe_fma(a: ti.types.ndarray(), b: ti.types.ndarray(), c: ti.types.ndarray(), out: ti.types.ndarray()):
    """out[i] = a[i] * b[i] - c[i]: with c = fl(a * b), zero unless the compiler fused the
    product and the difference into one FMA (``python -m taichidem.studies.golden --probe``)."""
    for i in range(a.shape[0]):
        out[i] = a[i] * b[i] - c[i]


@ti.func
def finite(x):
    """Whether x (the default float type) is neither infinite nor NaN, read from its exponent
    bits: the test holds with fast math on too, where LLVM may fold ``x != x`` to False."""
    ok = True
    if ti.static(_is_f32()):
        ok = (ti.bit_cast(x, ti.i32) >> 23) & 0xFF != 0xFF
    else:
        ok = (ti.bit_cast(x, ti.i64) >> 52) & 0x7FF != 0x7FF
    return ok
