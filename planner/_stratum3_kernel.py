"""Compiled kernels of the three-finger stratum F_123 (numba, cached on disk beside this package).

Why numba: speed. The PLIST's quartics were solved by batched companion-matrix eigenvalues: a few hundred
flops per row that numpy spent in per-call overhead and a general LAPACK eigen-solver. Here, per row,
:func:`real_roots_unit`: the real roots in a window of a polynomial of degree <= 4, isolated by the real roots
of its derivatives (linear -> quadratic -> cubic -> quartic: each monotone piece between two critical points
holds at most one root, found by safeguarded Newton / bisection), with a local extremum where |p| is within
what an imaginary part of ``imag_tol`` means also taken (a near-double root).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["real_roots_unit"]


# ====================================================================== polynomial roots
@njit(cache=True)
def _horner(c, d, x):
    """p(x) = sum_{k <= d} c[k] x^k."""
    v = c[d]
    for k in range(d - 1, -1, -1):
        v = v * x + c[k]
    return v


@njit(cache=True)
def _newton(c, d, x):
    """(p(x), p'(x)) for p = sum_{k <= d} c[k] x^k."""
    f = c[d]
    df = 0.0
    for k in range(d - 1, -1, -1):
        df = df * x + f
        f = f * x + c[k]
    return f, df


@njit(cache=True)
def _bracketed(c, d, a, b, fa):
    """The root of p (degree d, coefficients c) in [a, b], where p is monotone and changes sign (fa = p(a)):
    Newton, bisection where Newton would leave the bracket or converges slowly (rtsafe); to rounding."""
    if fa < 0.0:
        xl, xh = a, b
    else:
        xl, xh = b, a
    x = 0.5 * (a + b)
    dxold = abs(b - a)
    dx = dxold
    f, df = _newton(c, d, x)
    for _ in range(200):
        if f == 0.0:
            return x
        if ((x - xh) * df - f) * ((x - xl) * df - f) > 0.0 or abs(2.0 * f) > abs(dxold * df):
            dxold = dx
            dx = 0.5 * (xh - xl)
            x = xl + dx
            if x == xl:
                return x
        else:
            dxold = dx
            dx = f / df
            t = x
            x -= dx
            if x == t:
                return x
        if abs(dx) <= 1e-16 * max(1.0, abs(x)):
            return x
        f, df = _newton(c, d, x)
        if f < 0.0:
            xl = x
        else:
            xh = x
    return x


@njit(cache=True)
def _roots_window(c, d, lo, hi, imag_tol, out):
    """Real roots in [lo, hi] of p = sum_{k <= d} c[k] x^k (2 <= d <= 4, c[d] != 0), ascending, into out;
    returns their number. Each derivative's real roots split the window into pieces on which the next lower
    derivative is monotone (one root at most, by :func:`_bracketed`). A local extremum x_e of p inside the
    window that stays on the far side of 0 but by |p(x_e)| <= 4 imag_tol^2 |p''(x_e)| + rounding (a root pair
    x_e +- i b, |b| <~ 2.8 imag_tol), or is within rounding of 0, gives x_e and x_e +- b as candidates."""
    D = np.zeros((5, 5))                     # D[l, k]: coefficient k of the l-th derivative
    for k in range(d + 1):
        D[0, k] = c[k]
    for lev in range(1, d):
        for k in range(d - lev + 1):
            D[lev, k] = (k + 1) * D[lev - 1, k + 1]
    crit = np.empty(4)
    ncrit = 0
    roots = np.empty(8)
    nr = 0
    for lev in range(d - 1, -1, -1):      # the lev-th derivative, of degree d - lev
        q = D[lev]
        dq = d - lev
        nr = 0
        if dq == 1:
            r = -q[0] / q[1]
            if lo < r < hi:
                roots[0] = r
                nr = 1
        else:
            a = lo
            fa = _horner(q, dq, a)
            for p in range(ncrit + 1):
                b = crit[p] if p < ncrit else hi
                fb = _horner(q, dq, b)
                if fa == 0.0:
                    if lev == 0 or p > 0:          # a derivative's root must be interior
                        roots[nr] = a
                        nr += 1
                elif fb != 0.0 and (fa < 0.0) != (fb < 0.0):
                    roots[nr] = _bracketed(q, dq, a, b, fa)
                    nr += 1
                a, fa = b, fb
            if lev == 0 and fa == 0.0:
                roots[nr] = hi
                nr += 1
        if lev == 0:
            break
        for t in range(nr):
            crit[t] = roots[t]
        ncrit = nr
    cnt = 0
    for t in range(nr):
        out[cnt] = roots[t]
        cnt += 1
    # near-double roots: extrema of p just short of 0 (a min slightly above, a max slightly below), or closer
    # to 0 than p's rounding: x_e and x_e +- b, b the half-gap of the local quadratic (real or imaginary)
    tol2 = 4.0 * imag_tol * imag_tol
    for p in range(ncrit):
        xe = crit[p]
        pe = _horner(D[0], d, xe)
        p2 = _horner(D[2], d - 2, xe)
        noise = 0.0
        for k in range(d + 1):
            noise += abs(D[0, k]) * abs(xe) ** k
        noise *= 8.0 * 2.220446049250313e-16
        if p2 == 0.0 or abs(pe) > tol2 * abs(p2) + noise or (pe * p2 < 0.0 and abs(pe) > noise):
            continue
        b = math.sqrt(2.0 * (abs(pe) + noise) / abs(p2))
        for x in (xe - b, xe, xe + b):
            if lo <= x <= hi:
                j = cnt                               # insert in order
                while j > 0 and out[j - 1] > x:
                    out[j] = out[j - 1]
                    j -= 1
                out[j] = x
                cnt += 1
    return cnt


@njit(cache=True)
def real_roots_unit(coef, window, imag_tol):
    """Real roots in [-window, 1 + window] of the polynomials with ascending coefficients ``coef`` (m, d+1),
    d <= 4 (dimensionless). Returns (row index int64, root) arrays sorted by row, then root.

    As the companion-matrix version before it: each row is scaled by its largest |coefficient|; rows whose
    Bernstein coefficients on [0, 1] are all > 1e-12 or all < -1e-12 are skipped; coefficients <= 1e-12
    above the lowest give the effective degree. A near-double root (a root pair with |Im| <= ~imag_tol) is
    given once, at the local extremum of p between the pair (Newton downstream decides)."""
    m, d1 = coef.shape
    dmax = d1 - 1
    # Bernstein transform T[k, i] = C(k, i) / C(dmax, i)
    T = np.zeros((d1, d1))
    for k in range(d1):
        for i in range(k + 1):
            T[k, i] = _comb(k, i) / _comb(dmax, i)
    cap = 4 * m + 16
    rows = np.empty(cap, np.int64)
    vals = np.empty(cap)
    cnt = 0
    c = np.zeros(5)
    buf = np.empty(20)
    lo = -window
    hi = 1.0 + window
    for r in range(m):
        scale = 0.0
        for k in range(d1):
            scale = max(scale, abs(coef[r, k]))
        if not scale > 0.0:
            scale = 1.0
        for k in range(d1):
            c[k] = coef[r, k] / scale
        allpos = True
        allneg = True
        for k in range(d1):
            bk = 0.0
            for i in range(k + 1):
                bk += T[k, i] * c[i]
            if not bk > 1e-12:
                allpos = False
            if not bk < -1e-12:
                allneg = False
        if allpos or allneg:
            continue
        d = 0
        for k in range(d1 - 1, -1, -1):
            if abs(c[k]) > 1e-12:
                d = k
                break
        if d == 0:
            continue
        if d == 1:
            x = -(c[0] / c[1])
            if lo <= x <= hi:
                buf[0] = x
                nr = 1
            else:
                nr = 0
        else:
            nr = _roots_window(c, d, lo, hi, imag_tol, buf)
        for t in range(nr):
            if cnt == cap:
                cap *= 2
                nrw = np.empty(cap, np.int64)
                nvl = np.empty(cap)
                nrw[:cnt] = rows[:cnt]
                nvl[:cnt] = vals[:cnt]
                rows, vals = nrw, nvl
            rows[cnt] = r
            vals[cnt] = buf[t]
            cnt += 1
    return rows[:cnt], vals[:cnt]


@njit(cache=True)
def _comb(k, i):
    v = 1.0
    for t in range(i):
        v = v * (k - t) / (t + 1)
    return v
