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

__all__ = ["split", "curve", "contains_pairwise", "closest_newton", "convex_diameter", "convex_hull", "segment_crossings"]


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


@njit(cache=True, error_model="numpy")
def contains_pairwise(a, b, c, box, q):
    """``Contour._contains_pairwise``: crossing parity of a +x ray from each point q (m, 2) against every span
    (a, b, c (n, 2) coefficients, box (n, 2, 2) span boxes), the numpy broadcast's arithmetic element by
    element (stable quadratic roots, half-open rule at span joints). Returns (m,) bool: strictly inside."""
    m = q.shape[0]
    n = a.shape[0]
    out = np.zeros(m, np.bool_)
    for t in range(m):
        x0 = q[t, 0]
        y0 = q[t, 1]
        count = 0
        for k in range(n):
            if not (y0 >= box[k, 0, 1] and y0 <= box[k, 1, 1] and x0 <= box[k, 1, 0]):
                continue
            A = c[k, 1]
            B = b[k, 1]
            C = a[k, 1] - y0
            linear = abs(A) < 1e-300
            disc = B * B - 4 * A * C
            ok = disc >= 0
            sq = math.sqrt(disc if ok else 0.0)
            qv = -0.5 * (B + math.copysign(sq, B if B != 0 else 1.0))
            r1 = qv / A
            r2 = C / qv if qv != 0 else -B / A - r1
            lin = -C / B if abs(B) > 0 else math.nan
            if linear:
                u1 = lin
                u2 = math.nan
            else:
                u1 = r1 if ok else math.nan
                u2 = r2 if (ok and disc > 0) else math.nan
            for h in range(2):
                u = u1 if h == 0 else u2
                if not (math.isfinite(u) and u >= 0.0 and u < 1.0):
                    continue
                xr = a[k, 0] + b[k, 0] * u + c[k, 0] * u * u
                dy = b[k, 1] + 2 * c[k, 1] * u
                if xr > x0 and dy != 0:
                    count += 1
        out[t] = count % 2 == 1
    return out


@njit(cache=True, error_model="numpy")
def closest_newton(abc, n, q, s, h):
    """The Newton polish of ``Contour.closest``: minimise |r(s) - q|^2 from the samples' parameters s (m,)
    for points q (m, 2), steps clipped to +-h, in lock step (all points iterate until every step is below
    1e-13, at most 8 times), the numpy loop's arithmetic element by element (its two-term einsum dot products
    are (x0 y0 + x1 y1) + 0.0). Returns (s, distance (m,) m, ok); ok is False if some s became non-finite
    (the caller keeps numpy's behaviour then)."""
    m = s.shape[0]
    s = s.copy()
    nf = float(n)
    d = np.empty(m)
    for t in range(m):
        if not math.isfinite(s[t]):
            return s, d, False
    for _ in range(8):
        done = True
        for t in range(m):
            x = s[t] % nf
            i = int(math.floor(x))
            if i > n - 1:
                i = n - 1
            u = x - i
            rx = (abc[i, 0, 0] + abc[i, 1, 0] * u + abc[i, 2, 0] * u * u) - q[t, 0]
            ry = (abc[i, 0, 1] + abc[i, 1, 1] * u + abc[i, 2, 1] * u * u) - q[t, 1]
            r1x = abc[i, 1, 0] + 2.0 * abc[i, 2, 0] * u
            r1y = abc[i, 1, 1] + 2.0 * abc[i, 2, 1] * u
            r2x = 2.0 * abc[i, 2, 0]
            r2y = 2.0 * abc[i, 2, 1]
            g = (rx * r1x + ry * r1y) + 0.0
            H = ((r1x * r1x + r1y * r1y) + 0.0) + ((rx * r2x + ry * r2y) + 0.0)
            step = -g / H if H > 0 else 0.0
            if step < -h:
                step = -h
            elif step > h:
                step = h
            s[t] = (s[t] + step) % nf
            if not math.isfinite(s[t]):
                return s, d, False
            if not abs(step) < 1e-13:
                done = False
        if done:
            break
    for t in range(m):
        x = s[t] % nf
        i = int(math.floor(x)) if math.isfinite(x) else 0
        if i > n - 1:
            i = n - 1
        u = x - i
        dx = (abc[i, 0, 0] + abc[i, 1, 0] * u + abc[i, 2, 0] * u * u) - q[t, 0]
        dy = (abc[i, 0, 1] + abc[i, 1, 1] * u + abc[i, 2, 1] * u * u) - q[t, 1]
        d[t] = math.sqrt(dx * dx + dy * dy)
    return s, d, True


@njit(cache=True)
def convex_hull(P):
    """Vertices of the convex hull of the points P (m, 2), counter-clockwise from the lowest-leftmost, points on
    an edge left out: Andrew's monotone chain (O(m log m); exact orientation signs, so the extreme points are
    scipy's qhull's, without its 3 ms of set-up on the 6000 samples of a 90-span contour)."""
    m = P.shape[0]
    # sort by x, then y (a stable sort by y, then by x)
    o1 = np.argsort(P[:, 1], kind="mergesort")
    o2 = np.argsort(P[o1, 0], kind="mergesort")
    order = o1[o2]
    H = np.empty((2 * m + 1, 2))
    h = 0
    for t in range(m):                      # lower hull
        i = order[t]
        while h >= 2 and ((H[h - 1, 0] - H[h - 2, 0]) * (P[i, 1] - H[h - 2, 1])
                          - (H[h - 1, 1] - H[h - 2, 1]) * (P[i, 0] - H[h - 2, 0])) <= 0.0:
            h -= 1
        H[h, 0] = P[i, 0]
        H[h, 1] = P[i, 1]
        h += 1
    low = h + 1
    for t in range(m - 2, -1, -1):          # upper hull
        i = order[t]
        while h >= low and ((H[h - 1, 0] - H[h - 2, 0]) * (P[i, 1] - H[h - 2, 1])
                            - (H[h - 1, 1] - H[h - 2, 1]) * (P[i, 0] - H[h - 2, 0])) <= 0.0:
            h -= 1
        H[h, 0] = P[i, 0]
        H[h, 1] = P[i, 1]
        h += 1
    return H[: max(h - 1, 1)].copy()


@njit(cache=True)
def convex_diameter(P):
    """Largest distance (m) between two vertices of the convex polygon P (h, 2), vertices in counter-clockwise
    order (as ``scipy.spatial.ConvexHull(...).vertices`` gives them in 2-D): rotating calipers, O(h), instead of
    all h (h - 1) / 2 pairs (``pdist``: 30 ms for the 1500 hull vertices of a 90-span contour)."""
    h = P.shape[0]
    if h < 2:
        return 0.0
    best = 0.0
    j = 1
    for i in range(h):
        i2 = (i + 1) % h
        ex = P[i2, 0] - P[i, 0]
        ey = P[i2, 1] - P[i, 1]
        for _ in range(h):   # advance j while it gets farther from the edge (i, i2)
            j2 = (j + 1) % h
            a_next = ex * (P[j2, 1] - P[i, 1]) - ey * (P[j2, 0] - P[i, 0])
            a_cur = ex * (P[j, 1] - P[i, 1]) - ey * (P[j, 0] - P[i, 0])
            if a_next > a_cur:
                j = j2
            else:
                break
        for k in (i, i2):
            dx = P[k, 0] - P[j, 0]
            dy = P[k, 1] - P[j, 1]
            d2 = dx * dx + dy * dy
            if d2 > best:
                best = d2
    return math.sqrt(best)


@njit(cache=True)
def segment_crossings(A, B):
    """Pairs (i, j), i < j, of non-adjacent segments A_i B_i, A_j B_j of a closed polyline (k segments, B_i =
    A_{i+1}) that cross strictly (each segment's end points on opposite sides of the other's line), as an
    (m, 2) int64 array in no particular order. Sort-and-sweep on the bounding boxes along the polyline's longer
    extent (segments whose boxes are disjoint cannot cross), then the exact test, with the same arithmetic as
    :func:`planner.fit.polyline_crossings`' vectorised form. Typically O(k log k + overlaps) instead of the
    O(k^2) of a fixed search radius when one segment is long."""
    k = A.shape[0]
    lo = np.empty((k, 2))
    hi = np.empty((k, 2))
    for i in range(k):
        for v in range(2):
            lo[i, v] = min(A[i, v], B[i, v])
            hi[i, v] = max(A[i, v], B[i, v])
    ax = 0
    if k and hi[:, 1].max() - lo[:, 1].min() > hi[:, 0].max() - lo[:, 0].min():
        ax = 1
    ot = 1 - ax
    order = np.argsort(lo[:, ax], kind="mergesort")
    cap = 16
    out = np.empty((cap, 2), np.int64)
    m = 0
    for a in range(k):
        ia = order[a]
        for b in range(a + 1, k):
            ib = order[b]
            if lo[ib, ax] > hi[ia, ax]:
                break
            if lo[ib, ot] > hi[ia, ot] or hi[ib, ot] < lo[ia, ot]:
                continue
            i = min(ia, ib)
            j = max(ia, ib)
            if j - i <= 1 or j - i == k - 1:
                continue
            p1x, p1y, p2x, p2y = A[i, 0], A[i, 1], B[i, 0], B[i, 1]
            q1x, q1y, q2x, q2y = A[j, 0], A[j, 1], B[j, 0], B[j, 1]
            ux, uy = p2x - p1x, p2y - p1y
            d1 = ux * (q1y - p1y) - uy * (q1x - p1x)
            d2 = ux * (q2y - p1y) - uy * (q2x - p1x)
            wx, wy = q2x - q1x, q2y - q1y
            d3 = wx * (p1y - q1y) - wy * (p1x - q1x)
            d4 = wx * (p2y - q1y) - wy * (p2x - q1x)
            if d1 * d2 < 0.0 and d3 * d4 < 0.0:
                if m == cap:
                    grown = np.empty((2 * cap, 2), np.int64)
                    grown[:m] = out[:m]
                    out = grown
                    cap *= 2
                out[m, 0] = i
                out[m, 1] = j
                m += 1
    return out[:m]
