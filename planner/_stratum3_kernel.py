"""Compiled kernels of the three-finger stratum F_123 (numba, cached on disk beside this package).

Why numba: speed. The PLIST's quartics were solved by batched companion-matrix eigenvalues and the oriented
tangent took seven batched 6 x 6 determinants; both are a few hundred flops per row that numpy spends in
per-call overhead and general LAPACK paths. Here, per row:

* :func:`real_roots_unit`: the real roots in a window of a polynomial of degree <= 4, isolated by the real
  roots of its derivatives (linear -> quadratic -> cubic -> quartic: each monotone piece between two
  critical points holds at most one root, found by safeguarded Newton / bisection), with a local extremum
  where |p| is within what an imaginary part of ``imag_tol`` means also taken (a near-double root);
* :func:`tangents`: the generalised cross product of the six rows of a 6 x 7 Jacobian (its direction: the
  null vector by one Gaussian elimination with complete pivoting, the sign of the omitted minor), unit in
  (s0, s1, s2);
* :func:`equations`: the six equations ``fingers - r(s)`` of F_123 and their 6 x 7 Jacobian from the
  gripper's local finger positions and their sigma derivatives (evaluated by the gripper in numpy);
* :func:`solve_rows`: the small linear solves of the Newton iterations, many rows in one call;
  :func:`fixed_iteration`, :func:`fixed_slope_iteration`: one whole iteration of the Newton with one
  parameter held (the PLIST's polish; the critical points', with the slope).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["real_roots_unit", "tangents", "equations", "solve_rows", "fixed_slope_iteration", "fixed_iteration",
           "warm_up"]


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


# ====================================================================== tangent: generalised cross product
@njit(cache=True, error_model="numpy")
def tangents(J):
    """Oriented tangents (m, 7) of F_123 from the equations' Jacobians J (m, 6, 7): the direction of
    t_c = (-1)^c det(J without column c) (the generalised cross product of the six rows), divided by |t_{4:7}|
    (unit length in the contact parameters; inf / NaN where that is 0, NaN where J is rank deficient).

    One Gaussian elimination with complete pivoting per row: the column never pivoted, c*, gives the null
    vector v (v_c* = 1, back substitution) and t = (-1)^c* det(J without c*) v, the determinant being the
    product of the pivots times the signs of the row swaps and of the order of the pivot columns; only its
    sign matters after the normalisation."""
    m = J.shape[0]
    out = np.empty((m, 7))
    A = np.empty((6, 7))
    perm = np.empty(7, np.int64)
    w = np.empty(7)
    for r in range(m):
        for i in range(6):
            for j in range(7):
                A[i, j] = J[r, i, j]
        for j in range(7):
            perm[j] = j
        sgn = 1.0
        ok = True
        for k in range(6):
            pi, pj = k, k
            big = -1.0
            for i in range(k, 6):
                for j in range(k, 7):
                    if abs(A[i, j]) > big:
                        big = abs(A[i, j])
                        pi, pj = i, j
            if not big > 0.0:
                ok = False
                break
            if pi != k:
                for j in range(7):
                    t = A[k, j]
                    A[k, j] = A[pi, j]
                    A[pi, j] = t
                sgn = -sgn
            if pj != k:
                for i in range(6):
                    t = A[i, k]
                    A[i, k] = A[i, pj]
                    A[i, pj] = t
                t2 = perm[k]
                perm[k] = perm[pj]
                perm[pj] = t2
            piv = A[k, k]
            if piv < 0.0:
                sgn = -sgn
            for i in range(k + 1, 6):
                f = A[i, k] / piv
                if f != 0.0:
                    for j in range(k + 1, 7):
                        A[i, j] -= f * A[k, j]
        if not ok:
            for c in range(7):
                out[r, c] = np.nan
            continue
        # null vector: U[:, :6] w[:6] = -U[:, 6], w[6] = 1
        w[6] = 1.0
        for i in range(5, -1, -1):
            acc = -A[i, 6]
            for j in range(i + 1, 6):
                acc -= A[i, j] * w[j]
            w[i] = acc / A[i, i]
        cs = perm[6]
        if cs % 2:
            sgn = -sgn
        for i in range(6):                  # parity of the pivot columns' order
            for j in range(i + 1, 6):
                if perm[i] > perm[j]:
                    sgn = -sgn
        for j in range(7):
            out[r, perm[j]] = sgn * w[j]
        nrm = math.sqrt(out[r, 4] ** 2 + out[r, 5] ** 2 + out[r, 6] ** 2)
        for c in range(7):
            out[r, c] = out[r, c] / nrm
    return out


# ====================================================================== the equations and Newton solves
@njit(cache=True)
def equations(z, L, Ls, a, b, c, n, jac):
    """E = fingers(x, y, theta, sigma) - r(s) (m, 6: finger k's x, y in rows 2k, 2k+1; m) of F_123 at states z
    (m, 7), from the local finger positions L (m, 3, 2; m) and their sigma derivatives Ls (m, 3, 2), with the
    quadratic spans r_i(u) = a_i + b_i u + c_i u^2 (n, 2 each); with ``jac`` also dE / dz (m, 6, 7), else a
    (0, 6, 7) array. The same operations as :meth:`planner.grippers.Gripper.fingers`, ``finger_jacobian`` and
    :meth:`planner.contour.Contour.eval`, ``d1``."""
    m = z.shape[0]
    E = np.empty((m, 6))
    J = np.zeros((m if jac else 0, 6, 7))
    for r in range(m):
        th = z[r, 2]
        co = math.cos(th)
        si = math.sin(th)
        for k in range(3):
            s = np.mod(z[r, 4 + k], n)
            i = min(int(math.floor(s)), n - 1)
            u = s - i
            lx = L[r, k, 0]
            ly = L[r, k, 1]
            rx = co * lx + -si * ly
            ry = si * lx + co * ly
            E[r, 2 * k] = (z[r, 0] + rx) - (a[i, 0] + b[i, 0] * u + c[i, 0] * u * u)
            E[r, 2 * k + 1] = (z[r, 1] + ry) - (a[i, 1] + b[i, 1] * u + c[i, 1] * u * u)
            if jac:
                J[r, 2 * k, 0] = 1.0
                J[r, 2 * k + 1, 1] = 1.0
                J[r, 2 * k, 2] = -ry
                J[r, 2 * k + 1, 2] = rx
                J[r, 2 * k, 3] = co * Ls[r, k, 0] + -si * Ls[r, k, 1]
                J[r, 2 * k + 1, 3] = si * Ls[r, k, 0] + co * Ls[r, k, 1]
                J[r, 2 * k, 4 + k] = -(b[i, 0] + 2.0 * c[i, 0] * u)
                J[r, 2 * k + 1, 4 + k] = -(b[i, 1] + 2.0 * c[i, 1] * u)
    return E, J


@njit(cache=True)
def solve_rows(M, rhs):
    """Solutions x (m, k) of M x = rhs for square M (m, k, k) and rhs (m, k) by LU with partial pivoting (as
    LAPACK's gesv), and a flag (m,) True where M is exactly singular (x then undefined)."""
    m, k, _ = M.shape
    x = np.empty((m, k))
    sing = np.zeros(m, np.bool_)
    A = np.empty((k, k))
    y = np.empty(k)
    for r in range(m):
        for i in range(k):
            y[i] = rhs[r, i]
            for j in range(k):
                A[i, j] = M[r, i, j]
        for q in range(k):
            p = q
            big = abs(A[q, q])
            for i in range(q + 1, k):
                if abs(A[i, q]) > big:
                    big = abs(A[i, q])
                    p = i
            if big == 0.0:
                sing[r] = True
                break
            if p != q:
                for j in range(k):
                    t = A[q, j]
                    A[q, j] = A[p, j]
                    A[p, j] = t
                t = y[q]
                y[q] = y[p]
                y[p] = t
            piv = A[q, q]
            for i in range(q + 1, k):
                f = A[i, q] / piv
                if f != 0.0:
                    for j in range(q + 1, k):
                        A[i, j] -= f * A[q, j]
                    y[i] -= f * y[q]
        if sing[r]:
            continue
        for i in range(k - 1, -1, -1):
            acc = y[i]
            for j in range(i + 1, k):
                acc -= A[i, j] * x[r, j]
            x[r, i] = acc / A[i, i]
    return x, sing


@njit(cache=True)
def _add_clipped_step(z, r, x, t, c, clip, st):
    """z[r] += the Newton step x[t] (6 values: the 7 state coordinates but the held column c, which gets 0),
    scaled so that its largest contact-parameter component (4..6) is at most ``clip``; a NaN there makes the
    whole row NaN. ``st`` is a (7,) scratch array."""
    q = 0
    for j in range(7):
        if j == c:
            st[j] = 0.0
        else:
            st[j] = x[t, q]
            q += 1
    big = 0.0
    nan = False
    for j in range(4, 7):
        v = abs(st[j])
        if v != v:
            nan = True
        elif v > big:
            big = v
    f = np.nan if nan else min(1.0, clip / max(big, 1e-300))
    for j in range(7):
        z[r, j] += st[j] * f


@njit(cache=True)
def fixed_slope_iteration(z, col, L, Ls, a, b, c, n, step, clip):
    """One iteration of :meth:`planner.stratum3_equations.Equations.solve_fixed_slope` at states z (m, 7), column
    col (m,) held: E and J by :func:`equations`, the reduced Jacobian (the six free columns) solved by
    :func:`solve_rows` for -E (the Newton step) and for -J[:, col] (the curve's slope). Returns (max |E| (m,;
    NaN where E is), d sigma / d z_col (m,), Newton steps (m, 6, the free columns), singular (m,) bool,
    stepped). With ``step`` and no singular row, z is moved in place by the Newton step, scaled so that no
    contact parameter moves more than ``clip`` (and stepped is True); as the numpy version, to the bit."""
    m = z.shape[0]
    E, J = equations(z, L, Ls, a, b, c, n, True)
    err = np.empty(m)
    M = np.empty((m, 6, 6))
    R1 = np.empty((m, 6))
    R2 = np.empty((m, 6))
    for r in range(m):
        mx = 0.0
        nan = False
        for i in range(6):
            v = abs(E[r, i])
            if v != v:
                nan = True
            elif v > mx:
                mx = v
        err[r] = np.nan if nan else mx
        cr = col[r]
        for i in range(6):
            q = 0
            for j in range(7):
                if j != cr:
                    M[r, i, q] = J[r, i, j]
                    q += 1
            R1[r, i] = -E[r, i]
            R2[r, i] = -J[r, i, cr]
    x1, s1 = solve_rows(M, R1)
    x2, s2 = solve_rows(M, R2)
    slope = np.empty(m)
    sing = np.zeros(m, np.bool_)
    anys = False
    for r in range(m):
        slope[r] = x2[r, 3]
        sing[r] = s1[r] or s2[r]
        anys = anys or sing[r]
    if not step or anys:
        return err, slope, x1, sing, False
    st = np.empty(7)
    for r in range(m):
        _add_clipped_step(z, r, x1, r, col[r], clip, st)
    return err, slope, x1, sing, True


@njit(cache=True)
def fixed_iteration(z, col, L, Ls, a, b, c, n, tol, clip):
    """One iteration of :meth:`planner.stratum3_equations.Equations.solve_fixed` at states z (m, 7), column col
    (m,) held: E and J by :func:`equations`, max |E| per row (NaN where E is), converged where that is below
    ``tol`` (m); the other rows' reduced Newton systems by :func:`solve_rows`. Returns (max |E| (m,), converged
    (m,) bool, stepped). When no unconverged row is singular, those rows of z are moved in place by their
    Newton step, scaled so that no contact parameter moves more than ``clip`` (stepped True); as the numpy
    version, to the bit."""
    m = z.shape[0]
    E, J = equations(z, L, Ls, a, b, c, n, True)
    err = np.empty(m)
    conv = np.zeros(m, np.bool_)
    rows = np.empty(m, np.int64)
    k = 0
    for r in range(m):
        mx = 0.0
        nan = False
        for i in range(6):
            v = abs(E[r, i])
            if v != v:
                nan = True
            elif v > mx:
                mx = v
        err[r] = np.nan if nan else mx
        conv[r] = err[r] < tol
        if not conv[r]:
            rows[k] = r
            k += 1
    M = np.empty((k, 6, 6))
    R = np.empty((k, 6))
    for t in range(k):
        r = rows[t]
        cr = col[r]
        for i in range(6):
            q = 0
            for j in range(7):
                if j != cr:
                    M[t, i, q] = J[r, i, j]
                    q += 1
            R[t, i] = -E[r, i]
    x, sing = solve_rows(M, R)
    for t in range(k):
        if sing[t]:
            return err, conv, False
    st = np.empty(7)
    for t in range(k):
        r = rows[t]
        _add_clipped_step(z, r, x, t, col[r], clip, st)
    return err, conv, True


def warm_up() -> None:
    """Compile the kernels of F_123 (this module's and :func:`planner._plist_kernel.overlapping_triples`), or
    load them from numba's on-disk cache: to be called before the timed analysis."""
    from ._plist_kernel import overlapping_triples
    overlapping_triples(np.zeros((1, 2)), np.zeros((1, 3, 2)), np.zeros((1, 2, 2)))
    real_roots_unit(np.array([[0.25, -1.5, 1.0, 0.0, 0.0], [-0.1, 1.0, -1.0, 0.2, 0.1]]), 1e-7, 1e-6)
    J = np.zeros((1, 6, 7))
    J[0, :, :6] = np.eye(6)
    J[0, 0, 6] = 1.0
    tangents(J)
    z = np.array([[0.0, 0.0, 0.1, 0.05, 0.5, 1.5, 2.5]])
    L = np.ones((1, 3, 2))
    co = np.ones((3, 2))
    equations(z, L, L, co, co, co, 3, True)
    equations(z, L, L, co, co, co, 3, False)
    solve_rows(np.eye(6)[None], np.ones((1, 6)))
    solve_rows(np.eye(7)[None], np.ones((1, 7)))
    fixed_slope_iteration(z.copy(), np.array([4]), L, L, co, co, co, 3, True, 0.25)
    fixed_iteration(z.copy(), np.array([4]), L, L, co, co, co, 3, 1e-16, 0.25)
