"""exp(x) for x <= 0 by table and polynomial, about 2.5x faster than libm's here.

x = -i / 8 + f with f in (-1/8, 0]: exp(x) = table[i] * p(f), where
table[i] = exp(-i / 8) and p is exp's Taylor polynomial of degree 6 (its
relative error is below f^7 / 7! < 1e-10). Nuklei likewise replaces exp by a
polynomial in its kernels. Arguments below -740 give 0 (exp underflows there).

:func:`vexp` computes the same without a table, for loops LLVM should vectorise.
"""

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from ._flags import JIT

TABLE_STEP = 8.0
TABLE_SIZE = 5921  # covers x down to -740


def make_table() -> np.ndarray:
    return np.exp(-np.arange(TABLE_SIZE) / TABLE_STEP)


@numba.njit(inline="always", **JIT)
def fast_exp(x, table):
    """exp(x) for x <= 0 (x slightly above 0 from rounding is fine)."""
    if x < -740.0:
        return 0.0
    i = np.int64(-x * TABLE_STEP)
    f = x + i / TABLE_STEP
    p = 1.0 + f * (1.0 + f * (0.5 + f * (1.0 / 6.0 + f * (1.0 / 24.0 + f * (
        1.0 / 120.0 + f * (1.0 / 720.0))))))
    return table[i] * p


# ------------------------------------------------------------ without a table
# The table's lookup is a gather, which keeps LLVM from vectorising a loop that
# calls fast_exp. vexp reduces by ln 2 instead: x = n ln 2 + f, |f| <= ln 2 / 2,
# exp(x) = 2^n p(f) with p exp's Taylor polynomial of degree 10 (relative error
# below 3e-13 over [-708, 0]) and 2^n written straight into a double's exponent
# bits. Every step is an arithmetic or bitwise operation with no branch, so a
# loop over it vectorises (packed AVX2 instructions on this machine's cores).

_LOG2E = 1.4426950408889634
_LN2_HI = 0.6931471803691238  # ln 2 split in two for an exact n * ln 2 (Cody and Waite)
_LN2_LO = 1.9082149292705877e-10
_ROUND = 6755399441055744.0  # 1.5 * 2^52: n + this holds n in its low mantissa bits
_ROUND_BITS = 0x4338000000000000
VEXP_MIN = -708.0  # exp(-708) ~ 3e-308, the smallest normal doubles' range


@intrinsic
def _bits_of(typingctx, x):
    """The 64 bits of a double as an int64 (a bit cast, no conversion)."""
    if not isinstance(x, types.Float):
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _double_of(typingctx, i):
    """The double whose 64 bits are the int64 ``i`` (a bit cast)."""
    if not isinstance(i, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@numba.njit(inline="always", **JIT)
def vexp(x):
    """exp(x) for x <= 0, branch-free; arguments below -708 give exp(-708)."""
    x = max(x, VEXP_MIN)
    n = np.floor(x * _LOG2E + 0.5)
    f = (x - n * _LN2_HI) - n * _LN2_LO
    p = 1.0 + f * (1.0 + f * (0.5 + f * (1.0 / 6.0 + f * (1.0 / 24.0 + f * (
        1.0 / 120.0 + f * (1.0 / 720.0 + f * (1.0 / 5040.0 + f * (1.0 / 40320.0 + f * (
            1.0 / 362880.0 + f * (1.0 / 3628800.0))))))))))
    return p * _double_of((_bits_of(n + _ROUND) - _ROUND_BITS + 1023) << 52)
