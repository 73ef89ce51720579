"""Compiled kernel of the double-normal root isolation (numba, cached on disk beside this package).

:func:`planner.strata2.double_normals` writes F1, F2 of every span pair as bicubic polynomials, subdivides
their Bernstein boxes and seeds Newton's method from the surviving boxes. With numpy this was some 700
small ``einsum`` / ``stack`` / ``concatenate`` calls per analysis (a few thousand span pairs of 16
coefficients each, eleven subdivision levels, thirty lock-step Newton iterations): the call overheads,
not the arithmetic, were the cost. :func:`isolate_and_seed` does the same arithmetic in one pass, in the
same order (each sum accumulates its terms in the order numpy's ``einsum`` does, checked bit for bit by
tests/planner/test_strata2_kernel.py), keeps the boxes in the order of the numpy subdivision
(breadth first, quadrant blocks) and runs the same lock-step Newton iteration, so its roots are the numpy
code's, bit for bit.

Units: curve parameters are span-local (u, v in [0, 1]); F1, F2 are m^2 per unit parameter.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["power_coefficients", "to_bernstein", "isolate_and_seed", "newton_local"]

# power -> Bernstein (degree 3), de Casteljau halves, Bernstein basis and derivative at t = 1/2: the same
# matrices as planner.strata2's (_P2B, _SL, _SR, _E_MID, _DE_MID)
_P2B = np.array([[math.comb(i, k) / math.comb(3, k) if k <= i else 0.0 for k in range(4)] for i in range(4)])
_SL = np.array([[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0], [0.25, 0.5, 0.25, 0.0], [0.125, 0.375, 0.375, 0.125]])
_SR = _SL[::-1, ::-1].copy()
_E_MID = np.array([1.0, 3.0, 3.0, 1.0]) / 8.0
_DE_MID = np.array([-3.0, -3.0, 3.0, 3.0]) / 4.0


@njit(cache=True)
def power_coefficients(a, b, c, P, Q, kind):
    """Power-basis coefficients M[t, k, l] (of u^k v^l), (m, 4, 4) each, of F1 = D . r_p'(u) and
    F2 = D . r_q'(v), D = r_p(u) - r_q(v), for span pairs (P[t], Q[t]) (kind 1: p == q, then of F1 / (u - v)
    and F2 / (u - v)); a, b, c (n, 2) the contour's span coefficients (m, m per parameter, per parameter^2)."""
    m = P.shape[0]
    M1 = np.zeros((m, 4, 4))
    M2 = np.zeros((m, 4, 4))
    Dt = np.zeros((4, 4, 2))
    for t in range(m):
        p = P[t]
        q = Q[t]
        Dt[:] = 0.0
        for x in range(2):
            if kind[t] == 1:       # D = (u - v) E, E = b + c u + c v
                Dt[0, 0, x] = b[p, x]
                Dt[1, 0, x] = c[p, x]
                Dt[0, 1, x] = c[p, x]
            else:
                Dt[0, 0, x] = a[p, x] - a[q, x]
                Dt[1, 0, x] = b[p, x]
                Dt[2, 0, x] = c[p, x]
                Dt[0, 1, x] = -b[q, x]
                Dt[0, 2, x] = -c[q, x]
        for k in range(4):
            for l in range(4):
                M1[t, k, l] = Dt[k, l, 0] * b[p, 0] + Dt[k, l, 1] * b[p, 1]
                M2[t, k, l] = Dt[k, l, 0] * b[q, 0] + Dt[k, l, 1] * b[q, 1]
        for k in range(1, 4):
            for l in range(4):
                M1[t, k, l] += 2.0 * (Dt[k - 1, l, 0] * c[p, 0] + Dt[k - 1, l, 1] * c[p, 1])
        for k in range(4):
            for l in range(1, 4):
                M2[t, k, l] += 2.0 * (Dt[k, l - 1, 0] * c[q, 0] + Dt[k, l - 1, 1] * c[q, 1])
    return M1, M2


@njit(cache=True)
def to_bernstein(M):
    """Tensor Bernstein coefficients (m, 4, 4) on [0, 1]^2 of power-basis coefficients M (m, 4, 4)."""
    T = _P2B
    m = M.shape[0]
    B = np.empty((m, 4, 4))
    for t in range(m):
        for i in range(4):
            for j in range(4):
                acc = 0.0
                for k in range(4):
                    for l in range(4):
                        acc += T[i, k] * M[t, k, l] * T[j, l]
                B[t, i, j] = acc
    return B


@njit(cache=True)
def _one_sign(X):
    """All 16 coefficients > 0 or all < 0 (no root in the box, convex-hull property)."""
    pos = True
    neg = True
    for i in range(4):
        for j in range(4):
            x = X[i, j]
            if not x > 0.0:
                pos = False
            if not x < 0.0:
                neg = False
    return pos or neg


@njit(cache=True)
def _mid_jacobian(B, a, b):
    """sum_ij a[i] B[i, j] b[j] (einsum's order)."""
    acc = 0.0
    for i in range(4):
        for j in range(4):
            acc += a[i] * B[i, j] * b[j]
    return acc


@njit(cache=True)
def _split(B, out, t, N):
    """The four halves of box B (4, 4) into out[t], out[t + N], out[t + 2N], out[t + 3N] (u left / right,
    then v lower / upper: the numpy subdivision's block order)."""
    U = np.empty((2, 4, 4))
    for h in range(2):
        S = _SL if h == 0 else _SR
        for i in range(4):
            for l in range(4):
                acc = 0.0
                for k in range(4):
                    acc += S[i, k] * B[k, l]
                U[h, i, l] = acc
    for g in range(2):
        S = _SL if g == 0 else _SR
        for h in range(2):
            dst = t + (2 * g + h) * N
            for k in range(4):
                for j in range(4):
                    # einsum's pairwise order for this contraction (lanes 0 + 2, 1 + 3)
                    out[dst, k, j] = ((U[h, k, 0] * S[j, 0] + U[h, k, 2] * S[j, 2])
                                      + (U[h, k, 1] * S[j, 1] + U[h, k, 3] * S[j, 3]))


@njit(cache=True)
def isolate(B1, B2, corner_w0, max_depth, max_boxes):
    """Bernstein subdivision of all span pairs (B1, B2 (m, 4, 4) Bernstein coefficients of F1, F2), breadth
    first exactly as ``planner.strata2._isolate``: returns the surviving boxes' pair index (k,), boxes (k, 4) =
    (u0, u1, v0, v1), the live boxes per depth and the depth at which the subdivision stopped early because of
    ``max_boxes`` (-1 if it did not)."""
    m = B1.shape[0]
    pair = np.arange(m)
    box = np.empty((m, 4))
    for t in range(m):
        box[t, 0] = 0.0
        box[t, 1] = 1.0
        box[t, 2] = 0.0
        box[t, 3] = 1.0
    counts = np.zeros(max_depth + 1, np.int64)
    early = -1
    depth = 0
    G = np.empty((4, 4))
    while True:
        N = 0
        for t in range(pair.shape[0]):
            b1 = B1[t]
            b2 = B2[t]
            drop = _one_sign(b1) or _one_sign(b2)
            if not drop:     # preconditioning by the adjugate of the Jacobian at the box centre
                J11 = _mid_jacobian(b1, _DE_MID, _E_MID)
                J12 = _mid_jacobian(b1, _E_MID, _DE_MID)
                J21 = _mid_jacobian(b2, _DE_MID, _E_MID)
                J22 = _mid_jacobian(b2, _E_MID, _DE_MID)
                for i in range(4):
                    for j in range(4):
                        G[i, j] = J22 * b1[i, j] - J12 * b2[i, j]
                drop = _one_sign(G)
            if not drop:
                for i in range(4):
                    for j in range(4):
                        G[i, j] = -J21 * b1[i, j] + J11 * b2[i, j]
                drop = _one_sign(G)
            if not drop:
                drop = (1.0 - box[t, 0]) + box[t, 3] < corner_w0[pair[t]]
            if not drop:   # compact in place (order kept)
                if N != t:
                    B1[N] = B1[t]
                    B2[N] = B2[t]
                    pair[N] = pair[t]
                    box[N] = box[t]
                N += 1
        counts[depth] = N
        if depth == max_depth or N == 0:
            break
        if 4 * N > max_boxes:
            early = depth
            break
        nB1 = np.empty((4 * N, 4, 4))
        nB2 = np.empty((4 * N, 4, 4))
        npair = np.empty(4 * N, np.int64)
        nbox = np.empty((4 * N, 4))
        for t in range(N):
            _split(B1[t], nB1, t, N)
            _split(B2[t], nB2, t, N)
            u0 = box[t, 0]
            u1 = box[t, 1]
            v0 = box[t, 2]
            v1 = box[t, 3]
            um = 0.5 * (u0 + u1)
            vm = 0.5 * (v0 + v1)
            for q in range(4):
                d = t + q * N
                npair[d] = pair[t]
                if q % 2 == 0:
                    nbox[d, 0] = u0
                    nbox[d, 1] = um
                else:
                    nbox[d, 0] = um
                    nbox[d, 1] = u1
                if q < 2:
                    nbox[d, 2] = v0
                    nbox[d, 3] = vm
                else:
                    nbox[d, 2] = vm
                    nbox[d, 3] = v1
        B1, B2, pair, box = nB1, nB2, npair, nbox
        depth += 1
    return pair[:N].copy(), box[:N].copy(), counts[:depth + 1].copy(), early


@njit(cache=True)
def _eval_poly(M, u, v):
    """Value and partial derivatives of sum M[k, l] u^k v^l (einsum's order; u^3 = pow(u, 3) as numpy)."""
    U = (1.0, u, u * u, math.pow(u, 3.0))
    V = (1.0, v, v * v, math.pow(v, 3.0))
    dU = (0.0, 1.0, 2.0 * u, 3.0 * u * u)
    dV = (0.0, 1.0, 2.0 * v, 3.0 * v * v)
    f = 0.0
    fu = 0.0
    fv = 0.0
    for k in range(4):
        for l in range(4):
            f += M[k, l] * U[k] * V[l]
            fu += M[k, l] * dU[k] * V[l]
            fv += M[k, l] * U[k] * dV[l]
    return f, fu, fv


@njit(cache=True)
def _nan_max(x, y):
    """np.maximum (NaN if either is NaN)."""
    if x != x or y != y:
        return math.nan
    return x if x >= y else y


@njit(cache=True)
def newton_local(M1, M2, pair, u, v, iters):
    """Lock-step Newton on the span-pair polynomials M1[pair], M2[pair] from (u, v) (k,), exactly
    ``planner.strata2._newton_local``: every point iterates until all have converged (step < 1e-14) or gone
    non-finite, at most ``iters`` times. Returns (u, v, converged)."""
    k = u.shape[0]
    u = u.copy()
    v = v.copy()
    du = np.zeros(k)
    dv = np.zeros(k)
    conv = np.zeros(k, np.bool_)
    for _ in range(iters):
        done = True
        for t in range(k):
            p = pair[t]
            f1, f1u, f1v = _eval_poly(M1[p], u[t], v[t])
            f2, f2u, f2v = _eval_poly(M2[p], u[t], v[t])
            det = f1u * f2v - f1v * f2u
            if abs(det) > 1e-300:
                a = (f2v * f1 - f1v * f2) / det
                b = (-f2u * f1 + f1u * f2) / det
            else:
                a = 0.0
                b = 0.0
            du[t] = a
            dv[t] = b
            step = _nan_max(abs(a), abs(b))
            lim = 1.0
            if step > 0.25:
                lim = 0.25 / step
            u[t] = u[t] - a * lim
            v[t] = v[t] - b * lim
            conv[t] = step < 1e-14
            if not (conv[t] or not math.isfinite(step)):
                done = False
        if done:
            break
    for t in range(k):
        c = conv[t] or _nan_max(abs(du[t]), abs(dv[t])) < 1e-11
        conv[t] = c and math.isfinite(u[t]) and math.isfinite(v[t])
    return u, v, conv


@njit(cache=True)
def isolate_and_seed(a, b, c, P, Q, kind, corner_w0, max_depth, max_boxes, iters):
    """The whole span-pair stage of :func:`planner.strata2.double_normals`: power and Bernstein coefficients,
    subdivision (:func:`isolate`) and Newton from the surviving boxes' centres (:func:`newton_local`).
    Returns (pair (k,), u, v, converged, live boxes per depth, early-stop depth or -1)."""
    M1, M2 = power_coefficients(a, b, c, P, Q, kind)
    B1 = to_bernstein(M1)
    B2 = to_bernstein(M2)
    pair, box, counts, early = isolate(B1, B2, corner_w0, max_depth, max_boxes)
    k = pair.shape[0]
    u = np.empty(k)
    v = np.empty(k)
    for t in range(k):
        u[t] = 0.5 * (box[t, 0] + box[t, 1])
        v[t] = 0.5 * (box[t, 2] + box[t, 3])
    u, v, conv = newton_local(M1, M2, pair, u, v, iters)
    return pair, u, v, conv, counts, early


@njit(cache=True)
def _point(abc, n, s):
    """(r, r', r'') components at curve parameter s: Contour.eval / d1 / d2's arithmetic."""
    x = s % float(n)
    i = int(math.floor(x))
    if i > n - 1:
        i = n - 1
    u = x - i
    rx = abc[i, 0, 0] + abc[i, 1, 0] * u + abc[i, 2, 0] * u * u
    ry = abc[i, 0, 1] + abc[i, 1, 1] * u + abc[i, 2, 1] * u * u
    dx = abc[i, 1, 0] + 2.0 * abc[i, 2, 0] * u
    dy = abc[i, 1, 1] + 2.0 * abc[i, 2, 1] * u
    return rx, ry, dx, dy, 2.0 * abc[i, 2, 0], 2.0 * abc[i, 2, 1]


@njit(cache=True)
def _wrap1(s, n):
    """planner.strata2._wrap of one parameter: s mod n, n itself mapped to 0 (via s - n)."""
    s = s % float(n)
    return s - n if s >= n else s


@njit(cache=True, error_model="numpy")
def polish_global(abc, n, sa, sb, iters):
    """``planner.strata2._polish_global`` followed by ``_residuals``: lock-step Newton on F1 = D . r'(s_a),
    F2 = D . r'(s_b) (D = r(s_a) - r(s_b), m^2 per parameter) on the curve with span coefficients abc (n, 3, 2),
    the numpy code's arithmetic element by element (its two-term einsum dot products are (x0 y0 + x1 y1) + 0.0).
    Returns (sa, sb, F1, F2, ok); ok is False if a parameter is or became non-finite (the caller keeps numpy's
    behaviour then)."""
    m = sa.shape[0]
    sa = sa.copy()
    sb = sb.copy()
    f1o = np.empty(m)
    f2o = np.empty(m)
    for t in range(m):
        if not (math.isfinite(sa[t]) and math.isfinite(sb[t])):
            return sa, sb, f1o, f2o, False
    for _ in range(iters):
        done = True
        for t in range(m):
            ax, ay, dax, day, ddax, dday = _point(abc, n, sa[t])
            bx, by, dbx, dby, ddbx, ddby = _point(abc, n, sb[t])
            Dx = ax - bx
            Dy = ay - by
            f1 = (Dx * dax + Dy * day) + 0.0
            f2 = (Dx * dbx + Dy * dby) + 0.0
            j11 = ((dax * dax + day * day) + 0.0) + ((Dx * ddax + Dy * dday) + 0.0)
            j12 = -((dax * dbx + day * dby) + 0.0)
            j21 = -j12
            j22 = -((dbx * dbx + dby * dby) + 0.0) + ((Dx * ddbx + Dy * ddby) + 0.0)
            det = j11 * j22 - j12 * j21
            if abs(det) > 1e-300:
                dsa = (j22 * f1 - j12 * f2) / det
                dsb = (-j21 * f1 + j11 * f2) / det
            else:
                dsa = 0.0
                dsb = 0.0
            if dsa < -0.05:
                dsa = -0.05
            elif dsa > 0.05:
                dsa = 0.05
            if dsb < -0.05:
                dsb = -0.05
            elif dsb > 0.05:
                dsb = 0.05
            sa[t] = _wrap1(sa[t] - dsa, n)
            sb[t] = _wrap1(sb[t] - dsb, n)
            if not (math.isfinite(sa[t]) and math.isfinite(sb[t])):
                return sa, sb, f1o, f2o, False
            step = abs(dsa) if abs(dsa) >= abs(dsb) else abs(dsb)
            if not step < 1e-15:
                done = False
        if done:
            break
    for t in range(m):
        ax, ay, dax, day, _, _ = _point(abc, n, sa[t])
        bx, by, dbx, dby, _, _ = _point(abc, n, sb[t])
        Dx = ax - bx
        Dy = ay - by
        f1o[t] = (Dx * dax + Dy * day) + 0.0
        f2o[t] = (Dx * dbx + Dy * dby) + 0.0
    return sa, sb, f1o, f2o, True
