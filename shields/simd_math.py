"""exp, log, asinh, sinh and cosh as plain arithmetic that LLVM vectorises (numba).

numba calls libm for math.exp and friends, one element at a time: without Intel's
SVML no loop that calls them is vectorised. These are branch-free (selects only) and
call nothing, so a loop over them runs on SIMD lanes. Accuracy within 2 ulp of the
correctly rounded result on the ranges the field kernel uses (tests/shields/
test_simd_math.py holds them to numpy): exp by Cody-Waite reduction and a degree-13
Taylor polynomial (in Estrin's form), log by fdlibm's reduction and polynomial, asinh
by fdlibm's formulas through that log, sinh and cosh by their Taylor series below 1/2
and from exp above. Compiled with the caller (inline), no fastmath: the reductions rely on
exact IEEE rounding.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

LN2_HI = 6.93147180369123816490e-01  # ln 2 split so that k * LN2_HI is exact (|k| < 2^20)
LN2_LO = 1.90821492927058770002e-10
LOG2E = 1.4426950408889634
SQRT2 = 1.4142135623730951
EXP_MAX = 700.0  # |x| clamp of exp: 2^k stays a normal number
# fdlibm's log polynomial in s^2, s = f / (2 + f)
LG1, LG2, LG3, LG4 = (6.666666666666735130e-01, 3.999999999940941908e-01,
                      2.857142874366239149e-01, 2.222219843214978396e-01)
LG5, LG6, LG7 = 1.818357216161805012e-01, 1.531383769920937332e-01, 1.479819860511658591e-01
SMALL = 0.5  # sinh and cosh from their series below this argument
#: 1.5 * 2^52: x + MAGIC rounds x to an integer held in the low bits of the sum, so that
#: float <-> int64 conversions need only integer arithmetic (AVX2 has no vector form
#: of either conversion); exact for |x| < 2^51.
MAGIC = 6755399441055744.0


@intrinsic
def _as_float(typingctx, bits):
    """The float64 with the bit pattern of an int64."""
    if bits != types.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def _as_bits(typingctx, x):
    """The int64 bit pattern of a float64."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


_MAGIC_BITS = int(np.float64(MAGIC).view(np.int64))


# 1 / k! for k = 2 .. 13: e^r = 1 + r + r^2 (E2 + E3 r + ... + E13 r^11)
E2, E3, E4, E5, E6, E7, E8, E9, E10, E11, E12, E13 = (1.0 / math.factorial(k)
                                                      for k in range(2, 14))


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def exp(x: float) -> float:
    """e^x for |x| <= EXP_MAX (clamped), within 2 ulp.

    The degree-13 polynomial in Estrin's form (pairs, then powers r^2, r^4, r^8): its
    longest chain of dependent operations is 6 deep instead of Horner's 13, and the
    field kernel's node loops wait on that chain (their lanes are independent)."""
    x = min(max(x, -EXP_MAX), EXP_MAX)
    t = x * LOG2E + MAGIC  # k = the nearest integer to x / ln 2, in t's low bits
    k = t - MAGIC
    r = (x - k * LN2_HI) - k * LN2_LO  # |r| <= 0.347
    r2 = r * r
    r4 = r2 * r2
    q0 = (E2 + E3 * r) + (E4 + E5 * r) * r2
    q1 = (E6 + E7 * r) + (E8 + E9 * r) * r2
    q2 = (E10 + E11 * r) + (E12 + E13 * r) * r2
    p = ((q0 + q1 * r4) + q2 * (r4 * r4)) * r2 + r  # r + r^2 / 2 + ...: the small part first
    return (1.0 + p) * _as_float((_as_bits(t) - _MAGIC_BITS + 1023) << 52)


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def log(x: float) -> float:
    """ln x for normal x > 0 (fdlibm's e_log), within 1 ulp."""
    bits = _as_bits(x)
    k = (bits >> 52) - 1023
    m = _as_float((bits & 0x000FFFFFFFFFFFFF) | 0x3FF0000000000000)  # in [1, 2)
    big = m > SQRT2
    m = m * 0.5 if big else m
    k = k + 1 if big else k
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (LG2 + w * (LG4 + w * LG6))
    t2 = z * (LG1 + w * (LG3 + w * (LG5 + w * LG7)))
    hfsq = 0.5 * f * f
    dk = _as_float(k + _MAGIC_BITS) - MAGIC
    return dk * LN2_HI - ((hfsq - (s * (hfsq + (t1 + t2)) + dk * LN2_LO)) - f)


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def asinh(x: float) -> float:
    """asinh x (fdlibm's s_asinh through log), within 2 ulp, for |x| < 1e150."""
    a = abs(x)
    a2 = a * a
    root = math.sqrt(a2 + 1.0)
    large = a > 2.0
    # |x| > 2: ln(2a + 1 / (sqrt(a^2 + 1) + a)); else log1p(a + a^2 / (1 + sqrt(1 + a^2)))
    # as ln(u) + (y - (u - 1)) / u with u = 1 + y, which keeps y's low bits
    y = a + a2 / (1.0 + root)
    u = 1.0 + y
    arg = 2.0 * a + 1.0 / (root + a) if large else u
    out = log(arg) + (0.0 if large else (y - (u - 1.0)) / u)
    return out if x >= 0.0 else -out


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def sinh_cosh(x: float) -> tuple[float, float]:
    """(sinh x, cosh x) for |x| <= EXP_MAX, within 2 ulp: Taylor below SMALL (where
    e^x - e^-x cancels), exp above."""
    x2 = x * x
    ps = 1.0 / 1307674368000.0  # 1 / 15!
    ps = ps * x2 + 1.0 / 6227020800.0
    ps = ps * x2 + 1.0 / 39916800.0
    ps = ps * x2 + 1.0 / 362880.0
    ps = ps * x2 + 1.0 / 5040.0
    ps = ps * x2 + 1.0 / 120.0
    ps = ps * x2 + 1.0 / 6.0
    s_small = x + x * x2 * ps
    pc = 1.0 / 87178291200.0  # 1 / 14!
    pc = pc * x2 + 1.0 / 479001600.0
    pc = pc * x2 + 1.0 / 3628800.0
    pc = pc * x2 + 1.0 / 40320.0
    pc = pc * x2 + 1.0 / 720.0
    pc = pc * x2 + 1.0 / 24.0
    pc = pc * x2 + 0.5
    c_small = 1.0 + x2 * pc
    e = exp(x)
    inv = 1.0 / e
    small = abs(x) < SMALL
    return (s_small if small else 0.5 * (e - inv)), (c_small if small else 0.5 * (e + inv))
