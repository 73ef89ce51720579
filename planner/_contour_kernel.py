"""Compiled evaluators of a quadratic B-spline contour (numba, cached on disk beside this package).

``Contour.eval`` / ``d1`` / ``d2`` / ``split`` are called thousands of times per analysis, mostly on a few
to a few hundred parameters (the Newton loops of the strata, the descents' contact checks): with numpy each
call was a dozen small ufunc calls and three fancy-index gathers, some 30-60 us of overhead. These kernels
do the same arithmetic, element by element in the same order (``np.mod`` is Python's float ``%``, which
numba implements the same way; no fused multiply-adds), so they return the numpy formulas' floats bit for
bit (tests/planner/test_contour.py). Non-finite parameters are reported (``ok`` False) so that the caller
keeps numpy's behaviour for them.

Units: ``s`` curve parameter in [0, n) (periodic), points in metres, derivatives in m per unit parameter.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["split", "curve"]


@njit(cache=True)
def split(s, n):
    """Span index (int64) and local parameter u of the flat parameters s (m,): ``np.mod(s, n)``, its floor
    clamped to n - 1, and the remainder. Returns (i, u, ok); ok is False if some s is not finite."""
    m = s.shape[0]
    idx = np.empty(m, np.int64)
    loc = np.empty(m)
    nf = float(n)
    for t in range(m):
        if not math.isfinite(s[t]):
            return idx, loc, False
        x = s[t] % nf
        i = int(math.floor(x))
        if i > n - 1:
            i = n - 1
        idx[t] = i
        loc[t] = x - i
    return idx, loc, True


@njit(cache=True)
def curve(abc, s, n, order):
    """r(s) (order 0), r'(s) (1) or r''(s) (2), (m, 2), at the flat parameters s (m,) of the curve with
    span coefficients ``abc`` (n, 3, 2) = (a, b, c): ``a + b u + c u^2``, ``b + 2 c u``, ``2 c`` (numpy's
    operation order). Returns (values, ok); ok is False if some s is not finite."""
    m = s.shape[0]
    out = np.empty((m, 2))
    nf = float(n)
    for t in range(m):
        if not math.isfinite(s[t]):
            return out, False
        x = s[t] % nf
        i = int(math.floor(x))
        if i > n - 1:
            i = n - 1
        u = x - i
        for d in range(2):
            if order == 0:
                out[t, d] = abc[i, 0, d] + abc[i, 1, d] * u + abc[i, 2, d] * u * u
            elif order == 1:
                out[t, d] = abc[i, 1, d] + 2.0 * abc[i, 2, d] * u
            else:
                out[t, d] = 2.0 * abc[i, 2, d]
    return out, True
