"""Compiled kernel of the closing descent (numba, cached on disk): exact closest points on a quadratic
B-spline and a sequential-QP descent of sigma through free space.

Everything here works on plain arrays (metres, radians, object frame):

* ``A, B, C``: (n, 2) power coefficients of the spans, r_i(u) = A_i + B_i u + C_i u^2, u in [0, 1).
* ``spans``: the span index, a tuple (boxes, gm, gi, pstart, pidx, bstart, bidx) made by
  :func:`planner.descent.span_index`: ``boxes`` (n, 4) bounding boxes (xmin, ymin, xmax, ymax) of each
  span's Bezier control polygon (the span lies inside it: convex-hull property), and a uniform grid over
  them (origin gm[:2], cell side gm[2], m; gi = (nx, ny) cells, cell c = ix ny + iy) listing per cell, in CSR
  form, the span start points A_i in it (pstart, pidx) and the spans whose box meets it (bstart, bidx,
  ascending). The grid only prunes: the closest points found are those of a scan of every span.
* ``table``: (m, k, 2) finger positions in the gripper frame at the openings ``sig0 + j * dsig``; the
  gripper's fingers are interpolated linearly between rows (exact for the shipped grippers, whose
  fingers are affine in sigma).
* a configuration ``q = (x, y, theta, sigma)``.

The descent is documented in :mod:`planner.descent`; this module only holds the number crunching.
"""
# One module over 600 lines on purpose (issue 12): a single numba compilation unit. The jitted functions
# call each other (descend_kernel -> constraints -> feet -> _cubic_roots01 ...), and numba's on-disk cache
# (cache=True) checks only the source file of the function it compiled, so a callee moved to another file
# could change without invalidating its callers' cached machine code.
# error_model="numpy" on every kernel: numba's default ("python") tests every float division for a zero divisor to
# raise ZeroDivisionError, which costs about 4 % of a descent; no division of the corpus' descents has a zero divisor
# (the corpus' 6057 equilateral descents give the same outputs, bit for bit); the one divisor that could be zero on
# a degenerate curve, a foot's tangent length in _feet_into, raises ZeroDivisionError explicitly, as before.
from __future__ import annotations

import math

import numpy as np
from numba import njit

# result codes of descend_kernel
CODE_OUTSIDE = -1      # sigma fell to sigma_out: the gripper closed freely (the outside component)
CODE_CONVERGED = -3    # reached a stationary point (a local minimum of sigma in free space)
CODE_STALLED = -4      # no acceptable step even at the smallest trust radius (should not happen)
CODE_MAX_STEPS = -5    # ran out of steps
CODE_INFEASIBLE = -6   # the start configuration is not in free space

MAX_FEET = 3           # constraint rows kept per finger


@njit(cache=True, error_model="numpy")
def _cubic_roots01(a3, a2, a1, a0):
    """Real roots of a3 u^3 + a2 u^2 + a1 u + a0 in [0, 1] (monotone pieces + safeguarded Newton).
    Returns (how many, the roots in increasing order; unused ones -1). Scalars only: no array to count
    references of in the closest-point loops."""
    # split [0, 1] at the roots of the derivative 3 a3 u^2 + 2 a2 u + a1: the pieces' ends are 0, c1, c2, 1
    # (nc of them; scalars, no scratch array)
    nc = 1
    c1 = 1.0
    c2 = 1.0
    qa, qb, qc = 3.0 * a3, 2.0 * a2, a1
    scale = abs(qa) + abs(qb) + abs(qc)
    if abs(qa) > 1e-14 * scale:
        disc = qb * qb - 4.0 * qa * qc
        if disc > 0.0:
            sd = math.sqrt(disc)
            if qb >= 0:
                t = -0.5 * (qb + sd)
            else:
                t = -0.5 * (qb - sd)
            r1 = t / qa
            r2 = qc / t if t != 0.0 else r1
            if r1 > r2:
                r1, r2 = r2, r1
            if 0.0 < r1 < 1.0:
                c1 = r1
                nc += 1
            if 0.0 < r2 < 1.0 and r2 != r1:
                if nc == 1:
                    c1 = r2
                else:
                    c2 = r2
                nc += 1
    elif abs(qb) > 1e-14 * scale:
        r = -qc / qb
        if 0.0 < r < 1.0:
            c1 = r
            nc += 1
    nc += 1
    nr = 0
    r0 = -1.0
    r1 = -1.0
    r2 = -1.0
    for k in range(nc - 1):
        lo = 0.0 if k == 0 else (c1 if k == 1 else c2)
        hi = c1 if k == 0 else (c2 if k == 1 else 1.0)
        if k == nc - 2:
            hi = 1.0
        u = _root_on(a3, a2, a1, a0, lo, hi, k == nc - 2)
        if u >= 0.0:
            if nr == 0:
                r0 = u
            elif nr == 1:
                r1 = u
            else:
                r2 = u
            nr += 1
    return nr, r0, r1, r2


@njit(cache=True, error_model="numpy")
def _root_on(a3, a2, a1, a0, lo, hi, last):
    """The root of the cubic on the monotone piece [lo, hi] of [0, 1] (a root at hi only on the last piece, the
    next piece's lo else), or -1 when it has none."""
    flo = ((a3 * lo + a2) * lo + a1) * lo + a0
    fhi = ((a3 * hi + a2) * hi + a1) * hi + a0
    if flo == 0.0:
        return lo
    if flo * fhi > 0.0:
        return -1.0
    if fhi == 0.0:
        if last:
            return hi
        return -1.0
    # safeguarded Newton on the bracket [lo, hi]
    u = 0.5 * (lo + hi)
    for _ in range(60):
        f = ((a3 * u + a2) * u + a1) * u + a0
        if (f < 0.0) == (flo < 0.0):
            lo = u
        else:
            hi = u
        df = (3.0 * a3 * u + 2.0 * a2) * u + a1
        un = u - f / df if df != 0.0 else 0.5 * (lo + hi)
        if not (lo < un < hi):
            un = 0.5 * (lo + hi)
        if abs(un - u) < 1e-16:
            u = un
            break
        u = un
    return u


@njit(cache=True, error_model="numpy")
def _box_dist2(px, py, x0, y0, x1, y1):
    """Squared distance (m^2) of p to the box [x0, x1] x [y0, y1]."""
    dx = 0.0
    if px < x0:
        dx = x0 - px
    elif px > x1:
        dx = px - x1
    dy = 0.0
    if py < y0:
        dy = y0 - py
    elif py > y1:
        dy = py - y1
    return dx * dx + dy * dy


@njit(cache=True, error_model="numpy")
def _cell(x, x0, cs, nc):
    """Grid cell of coordinate x (cells of side cs from x0), clamped to [0, nc - 1]."""
    c = math.floor((x - x0) / cs)
    if c < 0:
        return 0
    if c > nc - 1:
        return nc - 1
    return int(c)


@njit(cache=True, inline='always', error_model="numpy")
def _nearest_start(px, py, A, spans):
    """min_i |A_i - p|^2 (m^2) over the span start points, the same float as a scan of all of them (the min
    of the same squared distances): rings of grid cells around p's cell until every point not yet seen lies
    farther than the best so far; a scan of all when p lies off the grid. Returns (that min, the index i of a
    start point at it)."""
    gm, gi, pstart, pidx = spans[1], spans[2], spans[3], spans[4]
    n = A.shape[0]
    x0, y0, cs = gm[0], gm[1], gm[2]
    nx, ny = gi[0], gi[1]
    best = np.inf
    ib = 0
    fx = (px - x0) / cs
    fy = (py - y0) / cs
    if not (fx >= 0.0 and fy >= 0.0 and fx < nx and fy < ny):
        for i in range(n):
            dx = A[i, 0] - px
            dy = A[i, 1] - py
            d2 = dx * dx + dy * dy
            if d2 < best:
                best = d2
                ib = i
        return best, ib
    cx = int(math.floor(fx))
    cy = int(math.floor(fy))
    r = 0
    while True:
        for ix in range(max(cx - r, 0), min(cx + r, nx - 1) + 1):
            edge_x = ix == cx - r or ix == cx + r
            for iy in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
                if not edge_x and iy != cy - r and iy != cy + r:
                    continue            # inside the ring: seen at a smaller r
                c = ix * ny + iy
                for t in range(pstart[c], pstart[c + 1]):
                    i = pidx[t]
                    dx = A[i, 0] - px
                    dy = A[i, 1] - py
                    d2 = dx * dx + dy * dy
                    if d2 < best:
                        best = d2
                        ib = i
        if cx - r <= 0 and cy - r <= 0 and cx + r >= nx - 1 and cy + r >= ny - 1:
            return best, ib                # every cell seen
        # every point not yet seen lies outside the (2 r + 1)^2 cells around p's cell
        dmin = min(px - (x0 + (cx - r) * cs), x0 + (cx + r + 1) * cs - px,
                   py - (y0 + (cy - r) * cs), y0 + (cy + r + 1) * cs - py) - 1e-9 * cs
        if dmin > 0.0 and dmin * dmin > best * (1.0 + 1e-9):
            return best, ib
        r += 1


@njit(cache=True, inline='always', error_model="numpy")
def _spans_near(px, py, lim, spans, ids):
    """Writes into ``ids`` (ascending, each once) a superset of the spans whose box lies within ``lim`` (m)
    of p in each coordinate: the spans listed in the grid cells that the square of half-side lim around p
    meets (every span when that square meets many cells). Returns the count."""
    gm, gi, bstart, bidx = spans[1], spans[2], spans[5], spans[6]
    n = ids.shape[0]
    x0, y0, cs = gm[0], gm[1], gm[2]
    nx, ny = gi[0], gi[1]
    hs = lim * (1.0 + 1e-9) + 1e-9 * cs
    if not (abs(px - x0) < 1e6 * cs and abs(py - y0) < 1e6 * cs and hs < 1e6 * cs):
        for i in range(n):
            ids[i] = i
        return n
    ix0, ix1 = _cell(px - hs, x0, cs, nx), _cell(px + hs, x0, cs, nx)
    iy0, iy1 = _cell(py - hs, y0, cs, ny), _cell(py + hs, y0, cs, ny)
    if (ix1 - ix0 + 1) * (iy1 - iy0 + 1) > 36:
        for i in range(n):
            ids[i] = i
        return n
    m = 0
    for ix in range(ix0, ix1 + 1):
        for iy in range(iy0, iy1 + 1):
            c = ix * ny + iy
            for t in range(bstart[c], bstart[c + 1]):
                j = bidx[t]
                # insertion into the sorted ids, skipping a span already there
                k = m
                while k > 0 and ids[k - 1] > j:
                    k -= 1
                if k > 0 and ids[k - 1] == j:
                    continue
                for u in range(m, k, -1):
                    ids[u] = ids[u - 1]
                ids[k] = j
                m += 1
    return m


@njit(cache=True, error_model="numpy")
def feet(px, py, A, B, C, spans, window, feet_s, feet_d, feet_n, feet_r):
    """Local closest points ("feet") of point p on the curve: every local minimum of |p - r(s)| whose
    distance is within ``window`` (m) of the global minimum. Fills ``feet_s`` (parameters), ``feet_d``
    (signed distances (p - r) . n_out, positive outside), ``feet_n`` (outward unit normals) and ``feet_r``
    (foot points), sorted by distance; the global closest point is entry 0. Returns the count (<= the
    arrays' length). ``spans``: the span index (module docstring)."""
    n = A.shape[0]
    return _feet_into(px, py, A, B, C, spans, window, feet_s, feet_d, feet_n, feet_r, np.empty(3 * n), np.empty(3 * n),
                      np.empty(n, np.int64), np.empty((2, 7)))


@njit(cache=True, error_model="numpy")
def _span_minima(px, py, i, ax0, ay0, bx, by, cx, cy):
    """The local minima of |p - r_i(u)|^2 on span i, r_i(u) = a + b u + c u^2 (roots of the cubic (r - p) . r'):
    (count, then (s = i + u, squared distance m^2) of each of up to 3; unused ones 0). Scalars only."""
    ax = ax0 - px
    ay = ay0 - py
    # d/du |r - p|^2 / 2 = (r - p) . r'  (cubic)
    a3 = 2.0 * (cx * cx + cy * cy)
    a2 = 3.0 * (bx * cx + by * cy)
    a1 = bx * bx + by * by + 2.0 * (ax * cx + ay * cy)
    a0 = ax * bx + ay * by
    nr, u0, u1, u2 = _cubic_roots01(a3, a2, a1, a0)
    cnt = 0
    s0 = d0 = s1 = d1 = s2 = d2 = 0.0
    for k in range(nr):
        u = u0 if k == 0 else (u1 if k == 1 else u2)
        # second derivative of the squared distance / 2: |r'|^2 + (r - p) . r''  (> 0: a minimum)
        rx = ax + bx * u + cx * u * u
        ry = ay + by * u + cy * u * u
        dx1 = bx + 2 * cx * u
        dy1 = by + 2 * cy * u
        h2 = dx1 * dx1 + dy1 * dy1 + 2.0 * (rx * cx + ry * cy)
        if h2 < 0.0:
            continue
        sv = i + min(u, 1.0 - 1e-16)
        dv = rx * rx + ry * ry
        if cnt == 0:
            s0, d0 = sv, dv
        elif cnt == 1:
            s1, d1 = sv, dv
        else:
            s2, d2 = sv, dv
        cnt += 1
    return cnt, s0, d0, s1, d1, s2, d2


@njit(cache=True, error_model="numpy")
def _feet_into(px, py, A, B, C, spans, window, feet_s, feet_d, feet_n, feet_r, cand_s, cand_d2, ids, pre):
    """:func:`feet` with its scratch arrays given (cand_s and cand_d2 (3 n,), ids (n,) int64, pre (2, 7)), so
    that a caller querying several points allocates them once."""
    n = A.shape[0]
    boxes = spans[0]
    cap = feet_s.shape[0]
    best2 = np.inf
    # spans pruned by their boxes: a span whose box is farther than an upper bound of the distance (a point of the
    # curve) plus the window cannot hold a foot that matters (the grid gives, in increasing order, the same spans
    # as a scan of all). The bound: the nearest span start point A_j (grid) and the minima of the two spans
    # meeting there (usually the closest point itself), kept in ``pre`` (row: count, then s and d2 of <= 3
    # minima) so that the loop below takes them instead of solving those spans again. The candidates a tighter
    # bound leaves out lie farther than it plus the window: they are never feet.
    ub2, j = _nearest_start(px, py, A, spans)
    start2 = ub2
    j0 = j - 1 if j > 0 else n - 1
    for w in range(2):
        i = j0 if w == 0 else j
        cnt, s0, d0, s1, d1, s2, d2 = _span_minima(px, py, i, A[i, 0], A[i, 1], B[i, 0], B[i, 1], C[i, 0], C[i, 1])
        pre[w, 0] = cnt
        pre[w, 1] = s0
        pre[w, 2] = s1
        pre[w, 3] = s2
        pre[w, 4] = d0
        pre[w, 5] = d1
        pre[w, 6] = d2
        for t in range(cnt):
            if pre[w, 4 + t] < ub2:
                ub2 = pre[w, 4 + t]
    lim = math.sqrt(ub2) + window
    lim2 = lim * lim
    nc = 0
    nid = _spans_near(px, py, lim, spans, ids)
    for t_ in range(nid):
        i = ids[t_]
        if _box_dist2(px, py, boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3]) > lim2:
            continue
        w = 0 if i == j0 else (1 if i == j else -1)
        if w >= 0:
            cnt = int(pre[w, 0])
            s0, s1, s2, d0, d1, d2 = pre[w, 1], pre[w, 2], pre[w, 3], pre[w, 4], pre[w, 5], pre[w, 6]
        else:
            cnt, s0, d0, s1, d1, s2, d2 = _span_minima(px, py, i, A[i, 0], A[i, 1], B[i, 0], B[i, 1], C[i, 0], C[i, 1])
        for t in range(cnt):
            sv = s0 if t == 0 else (s1 if t == 1 else s2)
            dv = d0 if t == 0 else (d1 if t == 1 else d2)
            cand_s[nc] = sv
            cand_d2[nc] = dv
            nc += 1
            if dv < best2:
                best2 = dv
    if start2 < best2:
        # the nearest span start is closer than every stationary point found: the closest point is that knot (a
        # point exactly on it, whose roots at u = 0 of span j and u = 1 of span j - 1 the cubic solver can miss)
        cand_s[nc] = float(j)
        cand_d2[nc] = start2
        nc += 1
        best2 = start2
    if nc == 0:
        return 0
    best = math.sqrt(best2)
    if nc <= min(15, ids.shape[0]):
        # the candidates within the window, in the order of np.argsort: for at most 15 keys numba's argsort is an
        # insertion sort (stable, NaN last), so that the ones kept come first in that same order
        nk = 0
        for t in range(nc):
            if math.sqrt(cand_d2[t]) > best + window:
                continue
            v = cand_d2[t]
            j = nk
            while j > 0 and (math.isnan(cand_d2[ids[j - 1]]) or v < cand_d2[ids[j - 1]]):
                ids[j] = ids[j - 1]
                j -= 1
            ids[j] = t
            nk += 1
        idx = ids[:nk]
    else:
        idx = np.argsort(cand_d2[:nc])
    m = 0
    for t in range(idx.shape[0]):
        k = idx[t]
        d = math.sqrt(cand_d2[k])
        if d > best + window:
            break
        s = cand_s[k] % n
        # a root at a span's end shows up in both spans: skip duplicates
        dup = False
        for j in range(m):
            ds = abs(feet_s[j] - s)
            if ds > 0.5 * n:
                ds = n - ds
            if ds < 1e-9:
                dup = True
                break
        if dup:
            continue
        i = int(s)
        if i >= n:
            i = n - 1
        u = s - i
        rx = A[i, 0] + B[i, 0] * u + C[i, 0] * u * u
        ry = A[i, 1] + B[i, 1] * u + C[i, 1] * u * u
        tx = B[i, 0] + 2 * C[i, 0] * u
        ty = B[i, 1] + 2 * C[i, 1] * u
        tn = math.sqrt(tx * tx + ty * ty)
        if tn == 0.0:
            # a foot where the curve has no tangent: the error numba's default error model raised here
            raise ZeroDivisionError("division by zero")
        nx, ny = ty / tn, -tx / tn
        feet_s[m] = s
        feet_d[m] = (px - rx) * nx + (py - ry) * ny
        feet_n[m, 0] = nx
        feet_n[m, 1] = ny
        feet_r[m, 0] = rx
        feet_r[m, 1] = ry
        m += 1
        if m >= cap:
            break
    return m


@njit(cache=True, inline='always', error_model="numpy")
def fingers_at(q, table, sig0, dsig, F, Fs):
    """Object-frame finger positions F (k, 2) at q and their derivative by sigma Fs (k, 2)."""
    m = table.shape[0]
    k = table.shape[1]
    t = (q[3] - sig0) / dsig
    j = int(math.floor(t))
    if j < 0:
        j = 0
    if j > m - 2:
        j = m - 2
    w = t - j
    c = math.cos(q[2])
    s = math.sin(q[2])
    for f in range(k):
        lx = (1 - w) * table[j, f, 0] + w * table[j + 1, f, 0]
        ly = (1 - w) * table[j, f, 1] + w * table[j + 1, f, 1]
        sx = (table[j + 1, f, 0] - table[j, f, 0]) / dsig
        sy = (table[j + 1, f, 1] - table[j, f, 1]) / dsig
        F[f, 0] = q[0] + c * lx - s * ly
        F[f, 1] = q[1] + s * lx + c * ly
        Fs[f, 0] = c * sx - s * sy
        Fs[f, 1] = s * sx + c * sy


@njit(cache=True, error_model="numpy")
def _solve_small(Mt, rhs, k, out, a, b):
    """Solve the k x k system Mt x = rhs (Gaussian elimination with partial pivoting); False if singular.
    ``a`` (>= k x k) and ``b`` (>= k) are scratch: the copies of Mt and rhs eliminated in place."""
    for i in range(k):
        for j in range(k):
            a[i, j] = Mt[i, j]
        b[i] = rhs[i]
    scale = 0.0
    for i in range(k):
        for j in range(k):
            scale = max(scale, abs(a[i, j]))
    if scale == 0.0:
        return False
    for col in range(k):
        piv = col
        for r in range(col + 1, k):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if abs(a[piv, col]) < 1e-13 * scale:
            return False
        if piv != col:
            for j in range(k):
                a[col, j], a[piv, j] = a[piv, j], a[col, j]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, k):
            f = a[r, col] / a[col, col]
            for j in range(col, k):
                a[r, j] -= f * a[col, j]
            b[r] -= f * b[col]
    for i in range(k - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, k):
            acc -= a[i, j] * out[j]
        out[i] = acc / a[i, i]
    return True


@njit(cache=True, error_model="numpy")
def qp_step(G, d, m, lin, Minv, tau, dq, mu):
    """min_dq  lin . dq + (1 / 2 tau) dq^T M dq  subject to  G[r] . dq >= -d[r] (r < m), by enumerating
    active sets of at most 4 rows (exact for this small convex QP). Writes dq and the multipliers mu
    (mu[r] = 0 off the active set); returns False when no active set satisfies the KKT conditions."""
    return _qp(G, d, m, lin, Minv, tau, dq, mu, _qp_scratch())


@njit(cache=True, error_model="numpy")
def _qp_scratch():
    """Scratch arrays of :func:`_qp`: (sel (4,) int64, Mt (4, 4), rhs (4,), x (4,), wa (4, 4), wb (4,))."""
    return np.empty(4, np.int64), np.empty((4, 4)), np.empty(4), np.empty(4), np.empty((4, 4)), np.empty(4)


@njit(cache=True, error_model="numpy")
def _qp(G, d, m, lin, Minv, tau, dq, mu, scratch):
    """:func:`qp_step` with its scratch arrays given (:func:`_qp_scratch`), allocated once by a caller that
    solves many."""
    best_found = False
    sel, Mt, rhs, x, wa, wb = scratch
    full = 1 << m
    for size in range(0, min(4, m) + 1):
        # the masks of this many rows in increasing order (Gosper's hack: the next larger integer with the same
        # popcount), as a scan of every mask filtered by its popcount would visit them
        mask = (1 << size) - 1
        while mask < full:
            cur = mask
            if mask == 0:
                mask = full
            else:
                low = mask & -mask
                ripple = mask + low
                mask = (((ripple ^ mask) >> 2) // low) | ripple
            ns = 0
            for r in range(m):
                if (cur >> r) & 1:
                    sel[ns] = r
                    ns += 1
            # (G_S M^-1 G_S^T) mu_S = G_S M^-1 lin - d_S / tau
            for a in range(ns):
                ra = sel[a]
                acc = 0.0
                for v in range(4):
                    acc += G[ra, v] * Minv[v] * lin[v]
                rhs[a] = acc - d[ra] / tau
                for b in range(ns):
                    rb = sel[b]
                    acc = 0.0
                    for v in range(4):
                        acc += G[ra, v] * Minv[v] * G[rb, v]
                    Mt[a, b] = acc
            if ns > 0:
                if not _solve_small(Mt, rhs, ns, x, wa, wb):
                    continue
                ok = True
                for a in range(ns):
                    if x[a] < -1e-14:
                        ok = False
                        break
                if not ok:
                    continue
            for v in range(4):
                acc = -lin[v]
                for a in range(ns):
                    acc += G[sel[a], v] * x[a]
                dq[v] = tau * Minv[v] * acc
            ok = True
            for r in range(m):
                if (cur >> r) & 1:
                    continue
                acc = d[r]
                for v in range(4):
                    acc += G[r, v] * dq[v]
                if acc < -1e-13 * (1.0 + abs(d[r])):
                    ok = False
                    break
            if not ok:
                continue
            for r in range(m):
                mu[r] = 0.0
            for a in range(ns):
                mu[sel[a]] = max(x[a], 0.0)
            best_found = True
            return best_found
    return best_found


@njit(cache=True, error_model="numpy")
def constraints(q, A, B, C, spans, corners, table, sig0, dsig, window, active_tol, G, d, owner, foot_s,
                 gaps, gap_s, F, Fs):
    """Linearised non-penetration rows at q (see :func:`_constraints`); returns the number of rows."""
    k = table.shape[1]
    return _constraints(q, A, B, C, spans, corners, table, sig0, dsig, window, active_tol, G, d, owner, foot_s,
                        gaps, gap_s, F, Fs, _feet_scratch(A.shape[0]), np.empty(G.shape[0]), np.empty((k, 3)), -1.0)


@njit(cache=True, error_model="numpy")
def _constraints(q, A, B, C, spans, corners, table, sig0, dsig, window, active_tol, G, d, owner, foot_s,
                 gaps, gap_s, F, Fs, scratch, trig, ref, far):
    """Linearised non-penetration rows at q: for each finger, its local feet facing it within
    ``window`` of its distance; row G . dq >= -d with d the distance to the foot's tangent line.
    Also fills gaps (true signed distance of each finger) and gap_s (its closest parameter).

    ``corners`` (c, 11): sharp concave spots of the curve (radius of curvature below a few 1e-4 L, e.g. where
    a finger-radius offset meets itself), rows (s_lo, s_hi, s_apex, P1x, P1y, n1x, n1y, P2x, P2y, n2x, n2y)
    with P1, n1 / P2, n2 the point and outward normal where the spot begins / ends. A foot inside a spot is
    replaced by the wedge of the two tangent lines there (the spot's own nanometre-scale rounding is an
    artefact of the spline), and the finger's gap is the smaller of its distances to the two lines.
    ``scratch``: :func:`_feet_scratch` of the curve, allocated once by a caller that queries many q. ``trig``
    (rows): per row the distance (m) that decides whether its foot is within a window (the foot's distance, or
    the nearer wedge line), so that the rows of a smaller window at the same q are found without a new query
    (:func:`_shrink_rows`).

    ``ref`` (k, 3) and ``far`` (m): with far >= 0, a finger whose true distance is known to exceed window + far
    is not queried: ref[f] = (distance (m), x, y) of finger f at a point where its closest foot was a plain foot
    (not a sharp spot's wedge); the signed distance is 1-Lipschitz in the finger's position, so at F[f] it is at
    least ref[f, 0] - |F[f] - ref[f, 1:]|. Such a finger has no row (its nearest foot is beyond the window, and
    no finger farther than a sharp spot's radius of curvature has its closest foot in the spot); its gap is then
    that lower bound (positive) and gap_s is not updated. Every finger queried with a plain nearest foot updates
    ref[f] (a wedge sets ref[f, 0] = -inf). far < 0: every finger is queried. Returns the number of rows."""
    k = table.shape[1]
    fingers_at(q, table, sig0, dsig, F, Fs)
    fs, fd, fn, fr, cand_s, cand_d2, ids, pre = scratch
    m = 0
    _c = math.cos(q[2])
    _s = math.sin(q[2])
    for f in range(k):
        if far >= 0.0:
            ex = F[f, 0] - ref[f, 1]
            ey = F[f, 1] - ref[f, 2]
            lb = ref[f, 0] - math.sqrt(ex * ex + ey * ey)
            if lb > window + far:
                gaps[f] = lb
                continue
        nf = _feet_into(F[f, 0], F[f, 1], A, B, C, spans, window, fs, fd, fn, fr, cand_s, cand_d2, ids, pre)
        gaps[f] = fd[0]
        gap_s[f] = fs[0]
        if far >= 0.0:
            ref[f, 0] = fd[0] if nf > 0 and _corner_of(fs[0], corners, A.shape[0]) < 0 else -np.inf
            ref[f, 1] = F[f, 0]
            ref[f, 2] = F[f, 1]
        relx = F[f, 0] - q[0]
        rely = F[f, 1] - q[1]
        kept = 0
        for t in range(nf):
            ci = _corner_of(fs[t], corners, A.shape[0])
            if ci >= 0:
                # the wedge of a sharp concave spot: two rows, the gap is the nearer line
                d1, d2 = _wedge_distances(F[f, 0], F[f, 1], corners, ci)
                if t == 0:
                    gaps[f] = min(d1, d2)
                    gap_s[f] = corners[ci, 2]
                if min(d1, d2) > window:
                    break
                if t > 0 and min(d1, d2) < -active_tol:
                    # a further foot in a spot the finger is behind one of whose lines: the finger is not in
                    # that wedge (it is on the curve beside it) and the lines are not the local boundary
                    continue
                for w in range(2):
                    if kept >= MAX_FEET + 1:
                        break
                    nx = corners[ci, 5 + 4 * w]
                    ny = corners[ci, 6 + 4 * w]
                    _row(G, m, nx, ny, relx, rely, Fs[f, 0], Fs[f, 1])
                    d[m] = d1 if w == 0 else d2
                    trig[m] = min(d1, d2)
                    owner[m] = f
                    foot_s[m] = corners[ci, 2]
                    m += 1
                    kept += 1
                continue
            if fd[t] > window:        # too far to be reached by a step of the current size
                break
            if fd[t] < -active_tol and t > 0:
                # a foot on the far side of a thin part: its tangent line is not the local boundary
                # (the closest foot is kept even when the finger is inside, so the QP pushes it out)
                continue
            if kept >= MAX_FEET:
                break
            _row(G, m, fn[t, 0], fn[t, 1], relx, rely, Fs[f, 0], Fs[f, 1])
            d[m] = fd[t]
            trig[m] = fd[t]
            owner[m] = f
            foot_s[m] = fs[t]
            m += 1
            kept += 1
    return m


@njit(cache=True, error_model="numpy")
def _shrink_rows(G, d, owner, foot_s, trig, m, window):
    """The rows (first m, in place) that :func:`_constraints` gives at the same q for a smaller ``window`` (m):
    per finger (its rows are contiguous, in its feet's order) those before the first whose ``trig`` exceeds the
    window, where that smaller window's scan of the same feet stops. Returns their count."""
    mm = 0
    cur = -1
    stop = False
    for r in range(m):
        if owner[r] != cur:
            cur = owner[r]
            stop = False
        if stop:
            continue
        if trig[r] > window:
            stop = True
            continue
        for v in range(4):
            G[mm, v] = G[r, v]
        d[mm] = d[r]
        owner[mm] = owner[r]
        foot_s[mm] = foot_s[r]
        trig[mm] = trig[r]
        mm += 1
    return mm


@njit(cache=True, inline='always', error_model="numpy")
def _concave_curvature(s, A, B, C):
    """-curvature at s where the curve is concave (turns inwards, CCW), else 0 (1/m)."""
    n = A.shape[0]
    i = int(s)
    if i >= n:
        i = n - 1
    u = s - i
    tx = B[i, 0] + 2 * C[i, 0] * u
    ty = B[i, 1] + 2 * C[i, 1] * u
    cr = 2.0 * (tx * C[i, 1] - ty * C[i, 0])
    if cr >= 0.0:
        return 0.0
    tn = math.sqrt(tx * tx + ty * ty)
    return -cr / (tn * tn * tn)


@njit(cache=True, inline='always', error_model="numpy")
def _row(G, m, nx, ny, relx, rely, fsx, fsy):
    """Gradient of n . f(q) by q = (x, y, theta, sigma): d f / dq = [I | perp(rel) | d f / d sigma]."""
    G[m, 0] = nx
    G[m, 1] = ny
    G[m, 2] = -nx * rely + ny * relx
    G[m, 3] = nx * fsx + ny * fsy


@njit(cache=True, error_model="numpy")
def _feet_scratch(n):
    """Scratch arrays of :func:`_feet_into` for a curve of n spans: (feet_s, feet_d, feet_n, feet_r, cand_s,
    cand_d2, ids, pre), allocated once per kernel call."""
    return (np.empty(MAX_FEET + 2), np.empty(MAX_FEET + 2), np.empty((MAX_FEET + 2, 2)), np.empty((MAX_FEET + 2, 2)),
            np.empty(3 * n), np.empty(3 * n), np.empty(n, np.int64), np.empty((2, 7)))


@njit(cache=True, inline='always', error_model="numpy")
def _wedge_distances(px, py, corners, ci):
    """Signed distances (m) of point p to the two tangent lines of sharp concave spot ``ci`` (rows of
    ``corners``: see :func:`constraints`), positive on the free side."""
    d1 = (px - corners[ci, 3]) * corners[ci, 5] + (py - corners[ci, 4]) * corners[ci, 6]
    d2 = (px - corners[ci, 7]) * corners[ci, 9] + (py - corners[ci, 8]) * corners[ci, 10]
    return d1, d2


@njit(cache=True, inline='always', error_model="numpy")
def _corner_of(s, corners, n):
    """Index of the sharp concave spot whose parameter interval holds s (periodic in [0, n)), or -1."""
    for ci in range(corners.shape[0]):
        lo = corners[ci, 0]
        hi = corners[ci, 1]
        if lo <= hi:
            if lo <= s <= hi:
                return ci
        elif s >= lo or s <= hi:
            return ci
    return -1


@njit(cache=True, inline='always', error_model="numpy")
def _finger_move(F, Fs, q, dq, f):
    """Length (m) of finger f's first-order displacement for the configuration step dq at q (F, Fs: finger
    positions and their sigma derivatives at q)."""
    relx = F[f, 0] - q[0]
    rely = F[f, 1] - q[1]
    vx = dq[0] - rely * dq[2] + Fs[f, 0] * dq[3]
    vy = dq[1] + relx * dq[2] + Fs[f, 1] * dq[3]
    return math.sqrt(vx * vx + vy * vy)


@njit(cache=True, error_model="numpy")
def _workspace(k):
    """Arrays constraints fills for k fingers: rows G, d, owner, foot_s; per finger gaps, gap_s, F, Fs."""
    nrow = k * (MAX_FEET + 1) + 1
    return (np.zeros((nrow, 4)), np.zeros(nrow), np.zeros(nrow, np.int64), np.zeros(nrow), np.zeros(k), np.zeros(k),
            np.zeros((k, 2)), np.zeros((k, 2)))


@njit(cache=True, error_model="numpy")
def descend_kernel(q0, A, B, C, spans, corners, table, sig0, dsig, L, grasps, period, sigma_out,
                   max_steps, record):
    """Monotone closing descent of sigma in free space from q0 (see planner.descent).

    grasps: (g, 6) canonical (x, y, theta mod period, sigma) of the known immobilizing grasps, then the radius
        (metric (x, y, L theta), m) and the sigma above sigma_0 (m) of the neighbourhood in which a descent
        counts as arrived (small against the distance to any other critical point).
    Returns (code, q, steps, path, n_path, mu_last, gaps_last, gap_s_last): code >= 0 is the index of
    the grasp reached; negative codes are the CODE_* constants above."""
    k = table.shape[1]
    Minv = np.array([1.0, 1.0, 1.0 / (L * L), 1.0])
    lin = np.array([0.0, 0.0, 0.0, 1.0])
    nrow = k * (MAX_FEET + 1) + 1
    G, d, owner, foot_s, gaps, gap_s, F, Fs = _workspace(k)
    G2, d2, owner2, foot2, gaps2, gap_s2, _, _ = _workspace(k)
    Gm, dm, ownm, footm, gapsm, gap_sm, Fm, Fsm = _workspace(k)
    mu = np.zeros(nrow)
    mu2 = np.zeros(nrow)
    dq = np.zeros(4)
    dq2 = np.zeros(4)
    zero = np.zeros(4)
    pen_tol = 1e-9 * L          # a finger this far inside counts as touching (m)
    seg_tol = 1e-5 * L          # largest sagitta of a finger's chord along a concave stretch (m)
    qm = np.zeros(4)
    qt = np.empty(4)
    fsc = _feet_scratch(A.shape[0])
    qsc = _qp_scratch()
    trig = np.zeros(nrow)
    trig2 = np.zeros(nrow)
    trigm = np.zeros(nrow)
    # per finger (distance, x, y) where its distance was last found (a plain foot): a finger farther than the window
    # plus `far` by the Lipschitz bound is not queried in the loop (see _constraints); the start, the stall test
    # and the final state query every finger
    ref = np.full((k, 3), -np.inf)
    far = 1e-3 * L
    nofar = -1.0
    active_tol = 1e-7 * L
    active_window = 1e-4 * L    # rows this close count as touching for the step limit
    hmax = 0.02 * L             # largest finger displacement in one step (m)
    hmin = 1e-12 * L
    h = 2e-3 * L
    tau = 2e-3 * L
    npath = 1 if record else 0
    path = np.zeros((min(max_steps + 1, 256) if record else 1, 4))      # grown by doubling as needed
    q = q0.copy()
    path[0] = q
    # start: restore contacts the caller placed on the curve (tiny violations)
    m = _constraints(q, A, B, C, spans, corners, table, sig0, dsig, hmax, active_tol, G, d, owner, foot_s,
                     gaps, gap_s, F, Fs, fsc, trig, ref, nofar)
    for _it in range(6):
        worst = 0.0
        for f in range(k):
            worst = min(worst, gaps[f])
        if worst >= -pen_tol:
            break
        if not _qp(G, d, m, zero, Minv, 1.0, dq, mu, qsc):
            break
        for v in range(4):
            q[v] += dq[v]
        m = _constraints(q, A, B, C, spans, corners, table, sig0, dsig, hmax, active_tol, G, d, owner, foot_s,
                         gaps, gap_s, F, Fs, fsc, trig, ref, nofar)
    worst = 0.0
    for f in range(k):
        worst = min(worst, gaps[f])
    for v in range(4):          # the path starts where the descent does: at the restored start
        path[0, v] = q[v]
    if worst < -1e-6 * L:
        return CODE_INFEASIBLE, q, 0, path[:npath], npath, mu[:0], gaps, gap_s
    slow_ref = q[3]
    slow_count = 0
    steps = 0
    code = CODE_MAX_STEPS
    # the rows at q are those the last accepted step's check left in G2.. (same q, same window): no recompute
    reuse = False
    # after a rejected step the rows at q (unchanged) for the halved window are those of the last window whose
    # foot lies within the new one (_shrink_rows): no new query
    shrink = False
    m2 = 0
    while steps < max_steps:
        steps += 1
        if q[3] <= sigma_out:
            code = CODE_OUTSIDE
            break
        # near a known grasp: inside its tiny sublevel neighbourhood
        hit = -1
        for g in range(grasps.shape[0]):
            ds = q[3] - grasps[g, 3]
            if ds < -1e-9 * L or ds > grasps[g, 5]:
                continue
            th = q[2] % period
            dth = abs(th - grasps[g, 2])
            dth = min(dth, period - dth)
            dist = math.sqrt((q[0] - grasps[g, 0]) ** 2 + (q[1] - grasps[g, 1]) ** 2 + (L * dth) ** 2)
            if dist < grasps[g, 4]:
                hit = g
                break
        if hit >= 0:
            code = hit
            break
        if reuse:
            m = m2
            for r in range(m):
                for v in range(4):
                    G[r, v] = G2[r, v]
                d[r] = d2[r]
                owner[r] = owner2[r]
                foot_s[r] = foot2[r]
                trig[r] = trig2[r]
            for f in range(k):
                gaps[f] = gaps2[f]
                gap_s[f] = gap_s2[f]
        elif shrink:
            fingers_at(q, table, sig0, dsig, F, Fs)      # F, Fs hold the last trial point's
            m = _shrink_rows(G, d, owner, foot_s, trig, m, 2.0 * h + active_tol)
        else:
            m = _constraints(q, A, B, C, spans, corners, table, sig0, dsig, 2.0 * h + active_tol, active_tol, G, d,
                             owner, foot_s, gaps, gap_s, F, Fs, fsc, trig, ref, far)
        reuse = False
        shrink = False
        # the current configuration is accepted (every finger within pen_tol of free): a contact a hair inside
        # counts as touching, or the QP would spend the step pushing it out, raising sigma at small steps
        for r in range(m):
            if d[r] < 0.0:
                d[r] = 0.0
        if not _qp(G, d, m, lin, Minv, tau, dq, mu, qsc):
            code = CODE_STALLED
            break
        # stationary: the best step within the trust radius barely lowers sigma (slope below 1e-10; at a
        # small trust radius too: a minimum in a wedge is reached after rejected steps have shrunk tau)
        if -dq[3] < 1e-10 * min(tau, 1e-3 * L):
            code = CODE_CONVERGED
            break
        # cap the largest finger displacement at h (scaling keeps the linearised rows feasible)
        fmax = 0.0
        for f in range(k):
            fmax = max(fmax, _finger_move(F, Fs, q, dq, f))
        # a finger touching a concave stretch moves on a chord of it: keep the chord's sagitta
        # (kappa c^2 / 8) below seg_tol, so the straight step between accepted configurations stays free
        # (per finger: a finger resting in a tight notch while the others slide barely moves and does not
        # limit the step)
        hstep = h
        scale = 1.0
        if fmax > h:
            scale = h / fmax
        for r in range(m):
            if d[r] < active_window and _corner_of(foot_s[r], corners, A.shape[0]) < 0:
                kap = _concave_curvature(foot_s[r], A, B, C)
                if kap > 0.0:
                    lim = math.sqrt(8.0 * seg_tol / kap)
                    hstep = min(hstep, lim)
                    vf = _finger_move(F, Fs, q, dq, owner[r])
                    if vf * scale > lim:
                        scale = lim / vf
        accepted = False
        for v in range(4):
            qt[v] = q[v] + scale * dq[v]
        # second-order correction: project back onto the linearised free space at the trial point,
        # never above the current sigma
        for soc in range(4):
            m2 = _constraints(qt, A, B, C, spans, corners, table, sig0, dsig, 2.0 * h + active_tol, active_tol,
                              G2, d2, owner2, foot2, gaps2, gap_s2, F, Fs, fsc, trig2, ref, far)
            worst = 0.0
            for f in range(k):
                worst = min(worst, gaps2[f])
            if worst >= -pen_tol and qt[3] < q[3]:
                # and the straight segment between q and qt: its midpoint must be free too
                for v in range(4):
                    qm[v] = 0.5 * (q[v] + qt[v])
                _constraints(qm, A, B, C, spans, corners, table, sig0, dsig, active_tol, active_tol,
                             Gm, dm, ownm, footm, gapsm, gap_sm, Fm, Fsm, fsc, trigm, ref, far)
                mid_ok = True
                for f in range(k):
                    if gapsm[f] < -2.0 * seg_tol:
                        mid_ok = False
                if mid_ok:
                    accepted = True
                break
            if soc == 3:
                break
            # the correction's target: a finger that is free at q is brought back to the curve (gap 0); one that
            # already sits inside within the tolerance at q (the step's rows keep its gap there: d < 0 counts as
            # touching) only back to that gap, plus a hair (1e-3 pen_tol; about _qp's 1e-13 m feasibility slack at
            # L ~ 0.1 m, so in effect "no deeper than at q": such a finger then rides just above -pen_tol, which the
            # acceptance test below still enforces). Asking it to undo the whole tolerance at once needs a sigma rise
            # that a small step's half decrease (the sigma row) cannot pay where opposite fingers push (an equilibrium
            # valley along a concave stretch): the correction then slides sideways, further than the step, and every
            # step is rejected.
            for r in range(m2):
                gq = gaps[owner2[r]]
                if gq < 0.0:
                    d2[r] -= min(0.0, max(gq, -pen_tol) + 1e-3 * pen_tol)
            # sigma row: -dsigma >= -(q_sigma - qt_sigma) * 0.5 keeps sigma strictly below q's
            G2[m2, 0] = 0.0
            G2[m2, 1] = 0.0
            G2[m2, 2] = 0.0
            G2[m2, 3] = -1.0
            d2[m2] = 0.5 * (q[3] - qt[3])
            if d2[m2] <= 0.0:
                break
            if not _qp(G2, d2, m2 + 1, zero, Minv, 1.0, dq2, mu2, qsc):
                break
            # a correction is a small repair of the step: one that moves a finger further than the step itself
            # (nearly parallel rows, e.g. at a wedge) is no repair: reject the step instead
            cmax = 0.0
            for f in range(k):
                cmax = max(cmax, _finger_move(F, Fs, qt, dq2, f))
            if cmax > max(hstep, scale * fmax):
                break
            for v in range(4):
                qt[v] += dq2[v]
        if accepted:
            for v in range(4):
                q[v] = qt[v]
            if record:
                if npath >= path.shape[0]:
                    grown = np.zeros((2 * path.shape[0], 4))
                    grown[:npath] = path[:npath]
                    path = grown
                path[npath] = q
                npath += 1
            h_next = min(1.6 * h, hmax)
            # F, Fs and G2.. hold the rows at the accepted q for the window 2 h + active_tol: reused when the
            # next window is the same (h at hmax)
            reuse = h_next == h
            h = h_next
            tau = min(1.6 * tau, 10.0 * L)
            if slow_ref - q[3] > 1e-9 * L:
                slow_ref = q[3]
                slow_count = 0
            else:
                slow_count += 1
                if slow_count > 200:
                    code = CODE_CONVERGED
                    break
        else:
            h *= 0.5
            tau *= 0.5
            shrink = True
            if h < hmin:
                code = CODE_STALLED
                # no step is accepted: a point where the best step within 1e-3 L would lower sigma by less than
                # 1e-11 L (slope 1e-8, e.g. a finger in a wedge while another sits on the penetration
                # tolerance, so that every step, however small, is rejected) is a minimum, not a stall
                m = _constraints(q, A, B, C, spans, corners, table, sig0, dsig, 2e-3 * L, active_tol, G, d, owner,
                                 foot_s, gaps, gap_s, F, Fs, fsc, trig, ref, nofar)
                for r in range(m):
                    if d[r] < 0.0:
                        d[r] = 0.0
                if _qp(G, d, m, lin, Minv, 1e-3 * L, dq, mu, qsc) and -dq[3] < 1e-11 * L:
                    code = CODE_CONVERGED
                break
    # final state
    m = _constraints(q, A, B, C, spans, corners, table, sig0, dsig, active_tol, active_tol, G, d, owner, foot_s,
                     gaps, gap_s, F, Fs, fsc, trig, ref, nofar)
    _qp(G, d, m, lin, Minv, 1e-6 * L, dq, mu, qsc)
    mu_f = np.zeros(k)
    for r in range(m):
        mu_f[owner[r]] += mu[r]
    return code, q, steps, path[:npath], npath, mu_f, gaps, gap_s


@njit(cache=True, error_model="numpy")
def min_gap_along(qa, dq, m, A, B, C, spans, corners, table, sig0, dsig, floor):
    """Smallest true finger gap (m) at the m - 1 interior points qa + t dq, t = 1/m .. (m-1)/m, of a straight
    path in configuration space (the endpoints are not checked); as soon as a gap below ``floor`` (m) is
    found, that gap (the path is blocked: which blocking point is reported does not matter). The points are
    visited coarse to fine (strides of halving powers of two: each once), so a blocked path is found after
    a few points. Each point's gaps are the ones the full scan computes."""
    k = table.shape[1]
    G, d, owner, foot_s, gaps, gap_s, F, Fs = _workspace(k)
    fsc = _feet_scratch(A.shape[0])
    trig = np.zeros(G.shape[0])
    ref = np.zeros((k, 3))
    q = np.zeros(4)
    worst = np.inf
    stride = 1
    while 2 * stride < m:
        stride *= 2
    first = True
    while stride >= 1:
        i = stride
        step = stride if first else 2 * stride
        while i < m:
            t = i / m
            for v in range(4):
                q[v] = qa[v] + t * dq[v]
            _constraints(q, A, B, C, spans, corners, table, sig0, dsig, 0.0, 0.0, G, d, owner, foot_s,
                         gaps, gap_s, F, Fs, fsc, trig, ref, -1.0)
            for f in range(k):
                if gaps[f] < worst:
                    worst = gaps[f]
            if worst < floor:
                return worst
            i += step
        first = False
        stride //= 2
    return worst


@njit(cache=True, error_model="numpy")
def point_gaps(P, A, B, C, spans, corners, out):
    """True signed distance (m, positive outside) of each point P[i] (m, 2) to the curve, as
    :func:`constraints` computes a finger's gap (a sharp concave spot's wedge included); -inf where no
    closest point was found (so that a clearance test fails). ``spans``: the span index (module docstring)."""
    n = A.shape[0]
    fs, fd, fn, fr, cand_s, cand_d2, ids, pre = _feet_scratch(n)
    for i in range(P.shape[0]):
        nf = _feet_into(P[i, 0], P[i, 1], A, B, C, spans, 0.0, fs, fd, fn, fr, cand_s, cand_d2, ids, pre)
        if nf == 0:
            out[i] = -np.inf
            continue
        g = fd[0]
        ci = _corner_of(fs[0], corners, n)
        if ci >= 0:
            d1, d2 = _wedge_distances(P[i, 0], P[i, 1], corners, ci)
            g = min(d1, d2)
        out[i] = g
