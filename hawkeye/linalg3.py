"""3x3 linear solves for compiled loops, bit-identical to the LAPACK solve they replace.

The stereo refinement and the tracker's gate solve thousands of 3x3 systems a second in
numba loops. ``np.linalg.solve`` there (numba's, and numpy's alike) goes to OpenBLAS's
``dgesv``: a copy to column order, two allocations and a library call for nine numbers.
:func:`solve3_inplace` is that ``dgesv`` written out for n = 3, one right-hand side:
OpenBLAS's ``getf2`` (left-looking LU with partial pivoting: the row's update as a gemv,
the pivot as the first largest magnitude, the column below it scaled by the pivot's
reciprocal) and ``getrs`` (row swaps, then unit-lower and upper triangular solves by
axpy, dividing by the diagonal). OpenBLAS's x86-64 (Haswell) kernels fuse each multiply-
add (FMA); so does this code (:func:`fma`). The same results to the bit as numba's and
numpy's ``np.linalg.solve`` on this build (tests/test_linalg3.py, 40 000 random general and
symmetric positive definite systems); a BLAS with other kernels may round differently.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

_DBL_MIN = 2.2250738585072014e-308  # getf2 neither swaps nor scales below this pivot


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c rounded once (LLVM's fma), for compiled code: float64 arguments."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@numba.njit(cache=True)
def _swap_rows(a, i, k, cols):
    """Swap rows i and k of a over its first ``cols`` columns (LAPACK's row interchange)."""
    if k != i:
        for c in range(cols):
            a[i, c], a[k, c] = a[k, c], a[i, c]


@numba.njit(cache=True)
def _pivot(a, j):
    """Row (>= j) of the first largest magnitude in column j (idamax)."""
    jp = j
    for i in range(j + 1, 3):
        if abs(a[i, j]) > abs(a[jp, j]):
            jp = i
    return jp


@numba.njit(cache=True)
def solve3_inplace(a, b):
    """Solve a x = b for (3, 3) a and (3,) b, in place: a becomes its LU factors, b the
    solution x. Raises np.linalg.LinAlgError on an exactly zero pivot, as numba's solve
    does; the inputs must be finite (numba's solve checks that, this does not)."""
    piv0 = piv1 = piv2 = 0
    singular = False
    for j in range(3):
        if j >= 1 and piv0 != 0:  # the earlier rows' interchanges, on this column
            a[0, j], a[piv0, j] = a[piv0, j], a[0, j]
        if j == 2:
            if piv1 != 1:
                a[1, j], a[piv1, j] = a[piv1, j], a[1, j]
            a[1, j] -= fma(a[1, 0], a[0, j], 0.0)  # the unit-lower solve above (a dot)
        if j > 0:  # gemv: a[j:, j] -= a[j:, :j] @ a[:j, j], each row's sum first
            for i in range(j, 3):
                t = 0.0
                for k in range(j):
                    t = fma(a[i, k], a[k, j], t)
                a[i, j] = fma(-1.0, t, a[i, j])
        jp = _pivot(a, j)
        if j == 0:
            piv0 = jp
        elif j == 1:
            piv1 = jp
        else:
            piv2 = jp
        p = a[jp, j]
        if p == 0.0:
            singular = True
        elif abs(p) >= _DBL_MIN:
            inv = 1.0 / p
            _swap_rows(a, j, jp, j + 1)
            for i in range(j + 1, 3):
                a[i, j] *= inv
    if singular:
        raise np.linalg.LinAlgError("Matrix is singular to machine precision.")
    for i, ip in ((0, piv0), (1, piv1), (2, piv2)):  # the interchanges, on b
        if ip != i:
            b[i], b[ip] = b[ip], b[i]
    for i in range(3):  # unit lower, forward
        for k in range(i + 1, 3):
            b[k] = fma(-b[i], a[k, i], b[k])
    for i in range(2, -1, -1):  # upper, backward
        b[i] /= a[i, i]
        for k in range(i):
            b[k] = fma(-b[i], a[k, i], b[k])
