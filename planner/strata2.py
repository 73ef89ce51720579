"""Critical points of sigma on the two-finger contact strata X_ij (paper, Section 3.2).

A point of X_ij is a pair of curve parameters (s_i, s_j): finger i at r(s_i), finger j at r(s_j)
(object frame, metres). For every finger pair whose distance is strictly increasing in sigma,
sigma(s_i, s_j) = gripper.pair_sigma(i, j, |r(s_i) - r(s_j)|) is a monotone function of the
distance, so its critical points are the contour's DOUBLE NORMALS: pairs of distinct points whose
chord is normal to the curve at both ends,

    F1 = (r(s_a) - r(s_b)) . r'(s_a) = 0,     F2 = (r(s_a) - r(s_b)) . r'(s_b) = 0.

They are found exactly, span pair by span pair: on span p (local u) and span q (local v) F1 and F2
are polynomials of degree <= 3 in each variable. They are written in the tensor Bernstein basis on
[0, 1]^2 and the box is subdivided (vectorised over all live boxes of all span pairs) while both
could vanish; a box is discarded as soon as one of F1, F2 or a preconditioned combination of them
(Jacobian adjugate at the box centre) has Bernstein coefficients of one strict sign (convex-hull
property). Surviving small boxes seed Newton's method on the span polynomials, the roots are then
polished on the curve itself and deduplicated (roots on shared span boundaries appear twice).

Trivial solutions r(s_a) = r(s_b) are removed analytically: on a span paired with itself the factor
(u - v) is divided out of F1 and F2; for adjacent spans a radius around their shared end point is
proved root free (see :func:`_corner_radii`). Pairs of PARALLEL STRAIGHT spans that overlap carry a
continuous family of double normals (e.g. the two sides of a rectangle's arm); they are not
subdivided: one representative (the middle of the family) is returned; the family's end points,
where a straight span meets a curved one, are isolated roots of the neighbouring span pairs and are
found by the subdivision. :func:`two_finger_critical_points` flags all of them degenerate.

Resolution limit: boxes stop at a side of 2**-11 span, so two distinct double normals closer than
about 5e-4 span (a critical point on the verge of a fold) would be reported as one.
"""
from __future__ import annotations

import logging
import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import _strata2_kernel as _K
from .contour import Contour, ContourError
from .equilibrium import contact_multipliers_batch
from .grippers import Gripper
from .periodic_pairs import close_pairs
from .types import TWO_FINGER, CriticalPoint

log = logging.getLogger(__name__)

__all__ = ["double_normals", "two_finger_critical_points", "contact_space_grid",
           "DEGENERATE_RTOL", "FAMILY_RTOL", "FAMILY_TRAVEL", "EQUILIBRIUM_RTOL", "THREE_FINGER_TOL"]

#: A critical point is degenerate when min |eig| < DEGENERATE_RTOL * max |eig| of its Hessian ...
DEGENERATE_RTOL = 1e-3
#: ... or when sigma stays within FAMILY_RTOL * sigma while the contacts travel +-FAMILY_TRAVEL of
#: the contour length along the Hessian's soft eigen-direction (a near-continuous family, e.g. the
#: spline "circle": its 16-fold ripple leaves isolated critical points whose Hessians are regular,
#: but sigma is flat to 2e-4 around the whole ring; generic test shapes vary by > 1e-2).
FAMILY_RTOL = 1e-3
FAMILY_TRAVEL = 0.05
#: A multiplier counts as positive when it exceeds EQUILIBRIUM_RTOL * max |multiplier|.
EQUILIBRIUM_RTOL = 1e-6
#: Third finger within this distance (m) of the curve: a three-finger contact (dropped here).
THREE_FINGER_TOL = 1e-9

_MAX_DEPTH = 11            # boxes are subdivided down to a side of 2**-_MAX_DEPTH (span units)
_MAX_BOXES = 200_000       # safety cap on live boxes (near-degenerate shapes), see _isolate
_RESIDUAL_TOL = 1e-12      # |F1|, |F2| after polishing (m^2 per parameter)
_DEDUPE_TOL = 1e-7         # roots closer than this (curve parameter) are one root

# ----------------------------------------------------------------------------- Bernstein tools
# power -> Bernstein (degree 3): b_i = sum_k C(i,k)/C(3,k) a_k
_P2B = np.array([[math.comb(i, k) / math.comb(3, k) if k <= i else 0.0 for k in range(4)] for i in range(4)])
# de Casteljau halves of a cubic: left = _SL @ c, right = _SR @ c
_SL = np.array([[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0], [0.25, 0.5, 0.25, 0.0], [0.125, 0.375, 0.375, 0.125]])
_SR = _SL[::-1, ::-1].copy()
# Bernstein basis and its derivative at t = 1/2 (for the box-centre Jacobian)
_E_MID = np.array([1.0, 3.0, 3.0, 1.0]) / 8.0
_DE_MID = np.array([-3.0, -3.0, 3.0, 3.0]) / 4.0


def _check_contour(contour) -> None:
    if not isinstance(contour, Contour):
        raise TypeError(f"contour must be a planner.contour.Contour, got {type(contour).__name__}")


def _span_pairs(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unordered span pairs (p, q) and their kind: 0 = distinct non-adjacent, 1 = p == q,
    2 = adjacent with q = p + 1 (mod n), so that r_p(1) = r_q(0)."""
    P, Q = np.triu_indices(n)
    gap = Q - P
    adjacent = (gap == 1) | (gap == n - 1)
    # store every adjacent pair as (p, p + 1 mod n): the wrap pair (0, n-1) becomes (n-1, 0)
    wrap = gap == n - 1
    P, Q = P.copy(), Q.copy()
    P[wrap], Q[wrap] = Q[wrap], P[wrap]
    kind = np.where(gap == 0, 1, np.where(adjacent, 2, 0))
    return P, Q, kind


def _power_coefficients(contour: Contour, P, Q, kind) -> tuple[np.ndarray, np.ndarray]:
    """Power-basis coefficients M[k, l] (of u^k v^l), shape (m, 4, 4), of F1 and F2 per span pair
    (for p == q: of F1 / (u - v) and F2 / (u - v))."""
    a, b, c = contour.coefficients
    m = len(P)
    ap, bp, cp = a[P], b[P], c[P]
    aq, bq, cq = a[Q], b[Q], c[Q]
    # D(u, v) = a_p - a_q + b_p u + c_p u^2 - b_q v - c_q v^2 as a 3x3 tensor of vectors
    Dt = np.zeros((m, 4, 4, 2))
    Dt[:, 0, 0] = ap - aq
    Dt[:, 1, 0] = bp
    Dt[:, 2, 0] = cp
    Dt[:, 0, 1] = -bq
    Dt[:, 0, 2] = -cq
    same = kind == 1
    # p == q: D = (u - v) E with E = b + c u + c v
    Dt[same] = 0.0
    Dt[same, 0, 0] = bp[same]
    Dt[same, 1, 0] = cp[same]
    Dt[same, 0, 1] = cp[same]
    M1 = np.einsum("mklx,mx->mkl", Dt, bp)
    M1[:, 1:, :] += 2.0 * np.einsum("mklx,mx->mkl", Dt[:, :-1, :], cp)
    M2 = np.einsum("mklx,mx->mkl", Dt, bq)
    M2[:, :, 1:] += 2.0 * np.einsum("mklx,mx->mkl", Dt[:, :, :-1], cq)
    return M1, M2


def _to_bernstein(M: np.ndarray) -> np.ndarray:
    return np.einsum("ik,mkl,jl->mij", _P2B, M, _P2B)


def _corner_radii(contour: Contour, P, Q) -> np.ndarray:
    """For adjacent spans (q = p + 1) a radius w0 such that F1 < 0 wherever 0 < (1 - u) + v < w0.

    With u' = 1 - u, w = u' + v and t = r_p(1) = r_q(0)':  D = -t w + c_p u'^2 - c_q v^2 and
    F1 = -|t|^2 w + R with |R| <= B w^2 + A w^3, B = 3|c_p.t| + |c_q.t|, A = 2|c_p|(|c_p| + |c_q|),
    so F1 < 0 (no root) for w below the positive root of A w^2 + B w - |t|^2."""
    a, b, c = contour.coefficients
    t = b[Q]
    cp, cq = c[P], c[Q]
    tt = np.einsum("mx,mx->m", t, t)
    B = 3.0 * np.abs(np.einsum("mx,mx->m", cp, t)) + np.abs(np.einsum("mx,mx->m", cq, t))
    ncp, ncq = np.linalg.norm(cp, axis=1), np.linalg.norm(cq, axis=1)
    A = 2.0 * ncp * (ncp + ncq)
    with np.errstate(divide="ignore", invalid="ignore"):
        w0 = 2.0 * tt / (B + np.sqrt(B * B + 4.0 * A * tt))  # inf for two straight uniform spans
    return 0.99 * np.where(np.isnan(w0), 0.0, w0)


# ----------------------------------------------------------------------------- straight families
def _straight_spans(contour: Contour) -> np.ndarray:
    a, b, c = contour.coefficients
    cross = np.abs(b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    return cross <= 1e-9 * np.einsum("ix,ix->i", b, b)


def _span_range(a, b, c, t) -> tuple[float, float]:
    """Range of r(u) . t over u in [0, 1] for one span."""
    us = [0.0, 1.0]
    ct, bt = float(c @ t), float(b @ t)
    if ct != 0.0 and 0.0 < -bt / (2 * ct) < 1.0:
        us.append(-bt / (2 * ct))
    vals = [float(a @ t) + bt * u + ct * u * u for u in us]
    return min(vals), max(vals)


def _span_solve(a, b, c, t, x) -> float:
    """u in [0, 1] with r(u) . t = x (closest to the range middle when two exist)."""
    A, B, C = float(c @ t), float(b @ t), float(a @ t) - x
    if abs(A) <= 1e-14 * abs(B):
        return -C / B
    disc = max(B * B - 4 * A * C, 0.0)
    roots = np.array([(-B + math.sqrt(disc)) / (2 * A), (-B - math.sqrt(disc)) / (2 * A)])
    return float(roots[np.argmin(np.abs(roots - 0.5))])


def _parallel_families(contour: Contour, P, Q, kind) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """Mask of span pairs that are two parallel straight spans with overlapping projections (a
    continuous family of double normals) and one representative (s_a, s_b) per family."""
    a, b, c = contour.coefficients
    straight = _straight_spans(contour)
    fam = np.zeros(len(P), dtype=bool)
    reps: list[tuple[float, float]] = []
    cand = np.nonzero((kind != 1) & straight[P] & straight[Q])[0]
    scale = contour.size
    for k in cand:
        p, q = int(P[k]), int(Q[k])
        bp, bq = b[p], b[q]
        if abs(bp[0] * bq[1] - bp[1] * bq[0]) > 1e-9 * np.linalg.norm(bp) * np.linalg.norm(bq):
            continue
        t = bp / np.linalg.norm(bp)
        nrm = np.array([-t[1], t[0]])
        if abs(float((a[p] - a[q]) @ nrm)) <= 1e-9 * scale:
            continue  # collinear spans: D is along the line, no double normal (only D = 0)
        lo_p, hi_p = _span_range(a[p], b[p], c[p], t)
        lo_q, hi_q = _span_range(a[q], b[q], c[q], t)
        lo, hi = max(lo_p, lo_q), min(hi_p, hi_q)
        if hi - lo <= 1e-9 * scale:
            continue
        x = 0.5 * (lo + hi)
        u = _span_solve(a[p], b[p], c[p], t, x)
        v = _span_solve(a[q], b[q], c[q], t, x)
        fam[k] = True
        reps.append((p + u, q + v))
    return fam, reps


# ----------------------------------------------------------------------------- root isolation
def _excluded(B: np.ndarray) -> np.ndarray:
    """Boxes whose Bernstein coefficients (m, 4, 4) have one strict sign: no root inside."""
    flat = B.reshape(B.shape[0], -1)
    return np.all(flat > 0, axis=1) | np.all(flat < 0, axis=1)


def _isolate(B1: np.ndarray, B2: np.ndarray, corner_w0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bernstein subdivision of all span pairs at once. Returns the surviving boxes at the final
    depth: pair index (k,) and box (k, 4) = (u0, u1, v0, v1)."""
    m = B1.shape[0]
    pair = np.arange(m)
    box = np.tile(np.array([0.0, 1.0, 0.0, 1.0]), (m, 1))
    depth = 0
    counts = []
    while True:
        # preconditioning by the adjugate of the Jacobian at the box centre
        J11 = np.einsum("i,mij,j->m", _DE_MID, B1, _E_MID)
        J12 = np.einsum("i,mij,j->m", _E_MID, B1, _DE_MID)
        J21 = np.einsum("i,mij,j->m", _DE_MID, B2, _E_MID)
        J22 = np.einsum("i,mij,j->m", _E_MID, B2, _DE_MID)
        G1 = J22[:, None, None] * B1 - J12[:, None, None] * B2
        G2 = -J21[:, None, None] * B1 + J11[:, None, None] * B2
        drop = _excluded(B1) | _excluded(B2) | _excluded(G1) | _excluded(G2)
        w0 = corner_w0[pair]
        drop |= (1.0 - box[:, 0]) + box[:, 3] < w0  # root-free neighbourhood of an adjacent corner
        keep = ~drop
        B1, B2, pair, box = B1[keep], B2[keep], pair[keep], box[keep]
        counts.append(len(pair))
        if depth == _MAX_DEPTH or len(pair) == 0:
            break
        if 4 * len(pair) > _MAX_BOXES:
            log.warning("double_normals: %d live boxes at depth %d (near-degenerate shape); stopping the "
                        "subdivision early and seeding Newton from them", len(pair), depth)
            break
        # split every box into four: u halves then v halves
        L1 = np.einsum("ik,mkl->mil", _SL, B1)
        R1 = np.einsum("ik,mkl->mil", _SR, B1)
        L2 = np.einsum("ik,mkl->mil", _SL, B2)
        R2 = np.einsum("ik,mkl->mil", _SR, B2)
        U1 = np.concatenate([L1, R1])
        U2 = np.concatenate([L2, R2])
        B1 = np.concatenate([np.einsum("mkl,jl->mkj", U1, _SL), np.einsum("mkl,jl->mkj", U1, _SR)])
        B2 = np.concatenate([np.einsum("mkl,jl->mkj", U2, _SL), np.einsum("mkl,jl->mkj", U2, _SR)])
        u0, u1, v0, v1 = box.T
        um, vm = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        bu = np.concatenate([np.c_[u0, um], np.c_[um, u1]])
        bv0 = np.concatenate([v0, v0])
        bv1 = np.concatenate([v1, v1])
        bvm = np.concatenate([vm, vm])
        box = np.concatenate([np.c_[bu, bv0, bvm], np.c_[bu, bvm, bv1]])
        pair = np.tile(pair, 4)
        depth += 1
    log.debug("double_normals: live boxes per depth %s", counts)
    return pair, box


def _eval_poly(M: np.ndarray, u: np.ndarray, v: np.ndarray):
    """Value and partial derivatives of sum M[k,l] u^k v^l for per-point coefficient tensors (k, 4, 4)."""
    one, zero = np.ones_like(u), np.zeros_like(u)
    U = np.stack([one, u, u * u, u ** 3], -1)
    V = np.stack([one, v, v * v, v ** 3], -1)
    dU = np.stack([zero, one, 2 * u, 3 * u * u], -1)
    dV = np.stack([zero, one, 2 * v, 3 * v * v], -1)
    f = np.einsum("mkl,mk,ml->m", M, U, V)
    fu = np.einsum("mkl,mk,ml->m", M, dU, V)
    fv = np.einsum("mkl,mk,ml->m", M, U, dV)
    return f, fu, fv


def _newton_local(M1, M2, u, v, iters: int = 30):
    """Newton on the span-pair polynomials; returns (u, v, converged)."""
    conv = np.zeros(u.shape, dtype=bool)
    for _ in range(iters):
        f1, f1u, f1v = _eval_poly(M1, u, v)
        f2, f2u, f2v = _eval_poly(M2, u, v)
        det = f1u * f2v - f1v * f2u
        ok = np.abs(det) > 1e-300
        sdet = np.where(ok, det, 1.0)
        du = np.where(ok, (f2v * f1 - f1v * f2) / sdet, 0.0)
        dv = np.where(ok, (-f2u * f1 + f1u * f2) / sdet, 0.0)
        # keep steps bounded (a wild step leaves the box and is discarded afterwards)
        step = np.maximum(np.abs(du), np.abs(dv))
        lim = np.where(step > 0.25, 0.25 / np.where(step > 0, step, 1.0), 1.0)
        u = u - du * lim
        v = v - dv * lim
        conv = step < 1e-14
        if np.all(conv | ~np.isfinite(step)):
            break
    conv |= np.maximum(np.abs(du), np.abs(dv)) < 1e-11
    return u, v, conv & np.isfinite(u) & np.isfinite(v)


def _residuals(contour: Contour, sa, sb):
    ra, rb = contour.eval(sa), contour.eval(sb)
    da, db = contour.d1(sa), contour.d1(sb)
    D = ra - rb
    return np.einsum("mx,mx->m", D, da), np.einsum("mx,mx->m", D, db)


def _polish_global(contour: Contour, sa, sb, iters: int = 6):
    """Newton on F1 = D . r'(s_a), F2 = D . r'(s_b) on the curve itself (the right span is picked
    from s, so a root near a span boundary is polished on the correct piece)."""
    n = contour.n
    for _ in range(iters):
        ra, rb = contour.eval(sa), contour.eval(sb)
        da, db = contour.d1(sa), contour.d1(sb)
        dda, ddb = contour.d2(sa), contour.d2(sb)
        D = ra - rb
        f1 = np.einsum("mx,mx->m", D, da)
        f2 = np.einsum("mx,mx->m", D, db)
        j11 = np.einsum("mx,mx->m", da, da) + np.einsum("mx,mx->m", D, dda)
        j12 = -np.einsum("mx,mx->m", da, db)
        j21 = -j12
        j22 = -np.einsum("mx,mx->m", db, db) + np.einsum("mx,mx->m", D, ddb)
        det = j11 * j22 - j12 * j21
        ok = np.abs(det) > 1e-300
        sdet = np.where(ok, det, 1.0)
        dsa = np.where(ok, (j22 * f1 - j12 * f2) / sdet, 0.0)
        dsb = np.where(ok, (-j21 * f1 + j11 * f2) / sdet, 0.0)
        dsa = np.clip(dsa, -0.05, 0.05)
        dsb = np.clip(dsb, -0.05, 0.05)
        sa = _wrap(sa - dsa, n)
        sb = _wrap(sb - dsb, n)
        if np.all(np.maximum(np.abs(dsa), np.abs(dsb)) < 1e-15):
            break
    return sa, sb


def _wrap(s, n):
    """Curve parameters reduced to [0, n) (np.mod can return n itself for tiny negative s)."""
    s = np.mod(s, n)
    return np.where(s >= n, s - n, s)


def _periodic_gap(x, y, n):
    d = np.abs(np.mod(x - y, n))
    return np.minimum(d, n - d)


def _dedupe(sa, sb, n, tol=_DEDUPE_TOL):
    """Unordered, periodic deduplication (clusters of candidates closer than tol in both parameters,
    either order); returns (k, 2) with s_a < s_b, sorted lexicographically. O(m log m)."""
    sa, sb = np.asarray(sa, float), np.asarray(sb, float)
    m = len(sa)
    if m == 0:
        return np.zeros((0, 2))
    pts = np.concatenate([np.c_[sa, sb], np.c_[sb, sa]])  # both orders: entry k and k + m
    links = close_pairs(np.minimum(_wrap(pts, n), np.nextafter(n, 0)), tol, n)
    links = np.mod(links, m)
    graph = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(m, m))
    _, label = connected_components(graph, directed=False)
    _, first = np.unique(label, return_index=True)  # the first candidate of each cluster represents it
    arr = np.sort(np.c_[sa[first], sb[first]], axis=1)
    return arr[np.lexsort((arr[:, 1], arr[:, 0]))]


def double_normals(contour) -> np.ndarray:
    """All unordered double normals {s_a, s_b} of the contour: (m, 2) curve parameters with s_a < s_b.

    Exact per-span-pair root isolation (Bernstein subdivision, see the module docstring) followed by
    Newton polishing to max(|F1|, |F2|) < 1e-12 (m^2 per unit parameter). Coincident points (the
    trivial diagonal) are excluded. A continuous family between parallel straight spans contributes
    one representative (the middle of the family)."""
    _check_contour(contour)
    n = contour.n
    P, Q, kind = _span_pairs(n)
    fam, reps = _parallel_families(contour, P, Q, kind)
    live = ~fam
    P, Q, kind = P[live], Q[live], kind[live]
    w0 = np.full(len(P), -np.inf)
    adj = kind == 2
    w0[adj] = _corner_radii(contour, P[adj], Q[adj])    # elementwise: the same radii as on all pairs
    # _power_coefficients, _to_bernstein, _isolate and _newton_local in one compiled pass (same arithmetic,
    # same box order, bit for bit: planner._strata2_kernel)
    a, b, c = contour.coefficients
    pair, u, v, conv, counts, early = _K.isolate_and_seed(a, b, c, P, Q, kind, w0, _MAX_DEPTH, _MAX_BOXES, 30)
    if early >= 0:
        log.warning("double_normals: %d live boxes at depth %d (near-degenerate shape); stopping the "
                    "subdivision early and seeding Newton from them", int(counts[early]), int(early))
    log.debug("double_normals: live boxes per depth %s", counts.tolist())
    eps = 1e-9
    inside = conv & (u > -eps) & (u < 1 + eps) & (v > -eps) & (v < 1 + eps)
    sa = _wrap(P[pair] + u, n)[inside]
    sb = _wrap(Q[pair] + v, n)[inside]
    same = (kind[pair] == 1)[inside]
    # a same-span solution must have u != v (it was divided out, but guard against round-off)
    ok = ~same | (np.abs(u - v)[inside] > 1e-9)
    sa, sb = sa[ok], sb[ok]
    if reps:
        sa = np.concatenate([sa, _wrap(np.array([r[0] for r in reps]), n)])
        sb = np.concatenate([sb, _wrap(np.array([r[1] for r in reps]), n)])
    # _polish_global then _residuals, compiled (bit for bit; numpy kept for non-finite parameters)
    ksa, ksb, f1, f2, ok = _K.polish_global(contour._abc, n, np.ascontiguousarray(sa, dtype=float),
                                            np.ascontiguousarray(sb, dtype=float), 6)
    if ok:
        sa, sb = ksa, ksb
    else:
        if len(sa):
            sa, sb = _polish_global(contour, sa, sb)
        f1, f2 = _residuals(contour, sa, sb)
    good = (np.maximum(np.abs(f1), np.abs(f2)) < _RESIDUAL_TOL) & (_periodic_gap(sa, sb, n) > 1e-9)
    if np.any(~good):
        log.debug("double_normals: %d candidates failed the final residual test", int(np.sum(~good)))
    roots = _dedupe(sa[good], sb[good], n)
    log.debug("double_normals: %d span pairs, %d parallel straight families, %d final boxes, %d Newton "
              "roots in their span pair, %d distinct double normals", len(fam), len(reps), len(pair),
              int(inside.sum()), len(roots))
    return roots


# ----------------------------------------------------------------------------- critical points on X_ij
def _check_inputs(contour, gripper) -> None:
    _check_contour(contour)
    if not isinstance(gripper, Gripper):
        raise TypeError(f"gripper must be a planner.grippers.Gripper, got {type(gripper).__name__}")


def _d2_sides(contour: Contour, s: float) -> list[np.ndarray]:
    """r''(s); at a span joint (within 1e-9) both one-sided values (the curve is only C1 there)."""
    k = round(s)
    if abs(s - k) < 1e-9:
        return [contour.d2(k + 0.5), contour.d2(k - 0.5)]
    return [contour.d2(s)]


def _distance_hessian(ri, rj, di, dj, ddi, ddj) -> np.ndarray:
    """Hessian of d = |r(s_i) - r(s_j)| at double normals, (..., 2, 2) in m per parameter^2: H / d with
    H = [[r_i'.r_i' + D.r_i'', -r_i'.r_j'], [-r_i'.r_j', r_j'.r_j' - D.r_j'']], D = r_i - r_j.
    The Hessian of sigma is sigma'(d) times this (the sigma''(d) grad d grad d^T term vanishes
    because grad d = 0 at a double normal)."""
    D = ri - rj
    d = np.linalg.norm(D, axis=-1)
    dot = lambda x, y: np.sum(x * y, axis=-1)  # noqa: E731
    h12 = -dot(di, dj)
    H = np.stack([np.stack([dot(di, di) + dot(D, ddi), h12], -1),
                  np.stack([h12, dot(dj, dj) - dot(D, ddj)], -1)], -2)
    return H / d[..., None, None]


def _joint_hessians(contour: Contour, si: float, sj: float) -> list[np.ndarray]:
    """Every one-sided distance Hessian at a double normal with a contact on a span joint."""
    ri, rj, di, dj = contour.eval(si), contour.eval(sj), contour.d1(si), contour.d1(sj)
    return [_distance_hessian(ri, rj, di, dj, ddi, ddj)
            for ddi in _d2_sides(contour, si) for ddj in _d2_sides(contour, sj)]


def _is_singular(eigs: np.ndarray) -> bool:
    scale = float(np.max(np.abs(eigs)))
    return bool(scale == 0.0 or np.min(np.abs(eigs)) < DEGENERATE_RTOL * scale)


def _soft_profiles(contour: Contour, S: np.ndarray, vecs: np.ndarray, soft: np.ndarray,
                   samples: int = 41) -> np.ndarray:
    """Chord lengths (k, samples) along the soft eigen-direction e = (ds_i, ds_j) of each point while
    the contacts travel +-FAMILY_TRAVEL * contour length (see FAMILY_RTOL)."""
    e = vecs[np.arange(len(S)), :, soft]  # (k, 2)
    sp = np.linalg.norm(contour.d1(S), axis=-1)  # (k, 2) speeds
    speed = np.hypot(sp[:, 0] * e[:, 0], sp[:, 1] * e[:, 1])
    T = FAMILY_TRAVEL * contour.length / np.maximum(speed, 1e-300)
    t = np.linspace(-1.0, 1.0, samples)[None, :] * T[:, None]
    ri = contour.eval(S[:, :1] + t * e[:, :1])
    rj = contour.eval(S[:, 1:] + t * e[:, 1:])
    return np.linalg.norm(ri - rj, axis=-1)


def _near_span_boxes(contour, pts: np.ndarray, tol: float) -> np.ndarray:
    """Points (m, 2) within ``tol`` (m, max-norm) of some span's bounding box (m,): each span lies in its box, so
    a point farther from every box is farther than ``tol`` from the curve."""
    lo, hi = contour.span_boxes[:, 0], contour.span_boxes[:, 1]
    x, y = pts[:, 0, None], pts[:, 1, None]
    dx = np.maximum(lo[None, :, 0] - x, x - hi[None, :, 0])
    dy = np.maximum(lo[None, :, 1] - y, y - hi[None, :, 1])
    return np.any((dx <= tol) & (dy <= tol), axis=1)


def two_finger_critical_points(contour, gripper) -> list[CriticalPoint]:
    """Critical points of sigma on every two-finger stratum X_ij, (i, j) in gripper.contact_pairs.

    Each unordered double normal {s_a, s_b} gives the two points (s_i, s_j) = (s_a, s_b), (s_b, s_a)
    of X_ij. Dropped: points with no gripper configuration (pair_sigma invalid), sigma > sigma_max,
    a third finger strictly inside the object (forbidden region, ``contour.contains``) or on the
    curve (|signed distance| < THREE_FINGER_TOL m: three-finger contacts, owned by the three-finger
    stratum). For each kept point: pose and sigma from ``gripper.pose_from_pair``; the Hessian of
    sigma(s_i, s_j) (analytic, m per parameter^2), its eigenvalues and index (number of negative
    eigenvalues); for index 1 the unit eigenvector (ds_i, ds_j) of the negative eigenvalue (sign
    fixed so that its largest component is positive); KKT multipliers from
    :func:`planner.equilibrium.contact_multipliers`, ``is_equilibrium`` = every multiplier >
    EQUILIBRIUM_RTOL * max |multiplier|; ``degenerate`` = min |eig| < DEGENERATE_RTOL * max |eig|
    (exact families: parallel straight sides), or a contact on a span joint where the one-sided
    Hessians (the curve is only C1 there) disagree in index or one is singular (the end of a
    straight family), or sigma flat along the soft eigen-direction (near families: the spline
    disc), see FAMILY_RTOL; the index of a degenerate point is not meaningful.
    The contour must be counter-clockwise (outward normals, docs/formats.md): a clockwise one raises
    ContourError, because it would silently swap the signs of the multipliers. Sorted by sigma."""
    _check_inputs(contour, gripper)
    if not contour.is_ccw:
        raise ContourError("contour is clockwise: the outward-normal convention needs counter-clockwise "
                           "control points (use contour.oriented())")
    pairs = tuple(gripper.contact_pairs)
    dn = double_normals(contour)
    if len(dn) == 0 or not pairs:
        log.debug("two_finger_critical_points: %d double normals, %d contact pairs: nothing to do", len(dn), len(pairs))
        return []
    S = np.concatenate([dn, dn[:, ::-1]])  # both orientations (s_i, s_j)
    ri, rj = contour.eval(S[:, 0]), contour.eval(S[:, 1])
    dist = np.linalg.norm(ri - rj, axis=1)
    # geometry shared by every finger pair: Hessian of the distance, its eigen-decomposition, the
    # chord profile along the soft direction and the one-sided Hessians on span joints
    Hd = _distance_hessian(ri, rj, contour.d1(S[:, 0]), contour.d1(S[:, 1]), contour.d2(S[:, 0]), contour.d2(S[:, 1]))
    eig_d, vecs = np.linalg.eigh(Hd)
    soft = np.argmin(np.abs(eig_d), axis=1)
    profiles = _soft_profiles(contour, S, vecs, soft)
    on_joint = np.any(np.abs(S - np.round(S)) < 1e-9, axis=1)
    joint_eigs = {int(a): [np.linalg.eigvalsh(H) for H in _joint_hessians(contour, *S[a])]
                  for a in np.nonzero(on_joint)[0]}
    out: list[CriticalPoint] = []
    stats = {"candidates": 0, "invalid": 0, "above_sigma_max": 0, "forbidden": 0, "three_finger": 0}
    for (i, j) in pairs:
        stats["candidates"] += len(S)
        sig, dsig, _, valid = gripper.pair_sigma(i, j, dist)
        valid = np.asarray(valid, bool) & np.isfinite(sig)
        stats["invalid"] += int(np.sum(~valid))
        below = valid & (sig <= gripper.sigma_max)
        stats["above_sigma_max"] += int(np.sum(valid & ~below))
        idx = np.nonzero(below)[0]
        if len(idx) == 0:
            continue
        pose, sigma, pvalid = gripper.pose_from_pair(i, j, ri[idx], rj[idx])
        keep = np.asarray(pvalid, bool)
        k = gripper.third_index(i, j)
        if k is not None:
            fk = gripper.fingers(pose, np.where(keep, sigma, gripper.sigma_max))[:, k, :]
            inside = contour.contains(fk)
            # the distance matters only within THREE_FINGER_TOL of the curve: the closest points of the third
            # fingers near a span's box (the others are farther than that from the curve)
            near = _near_span_boxes(contour, fk, THREE_FINGER_TOL)
            dk = np.full(len(fk), np.inf)
            if near.any():
                _, dk[near] = contour.closest(fk[near])
            sd = np.where(inside, -dk, dk)      # contour.signed_distance(fk), without a second contains()
            on_curve = ~inside & (np.abs(sd) < THREE_FINGER_TOL)
            stats["forbidden"] += int(np.sum(keep & inside))
            stats["three_finger"] += int(np.sum(keep & on_curve))
            keep &= ~inside & ~on_curve
        rows = idx[keep]
        sel = np.nonzero(keep)[0]
        if len(rows) == 0:
            continue
        # sigma flat along the soft direction: a near-continuous family
        psig, _, _, pval = gripper.pair_sigma(i, j, profiles[rows])
        pval = np.asarray(pval, bool) & np.isfinite(psig)
        sig0 = sig[rows][:, None]
        flat = np.all(pval, axis=1) & (np.max(np.abs(np.where(pval, psig, np.inf) - sig0), axis=1)
                                       < FAMILY_RTOL * sig0[:, 0])
        mus, ress = contact_multipliers_batch(contour, gripper, pose[sel], sigma[sel], (i, j), S[rows])
        # per point, vectorised (the same elementwise operations as the scalar tests they replace)
        eigs_all = dsig[rows][:, None] * eig_d[rows]      # Hessian of sigma(s_i, s_j), m per parameter^2
        index_all = np.sum(eigs_all < 0, axis=1)
        abs_e = np.abs(eigs_all)
        scale = np.max(abs_e, axis=1)
        singular = (scale == 0.0) | (np.min(abs_e, axis=1) < DEGENERATE_RTOL * scale)   # _is_singular
        mu_scale = np.max(np.abs(mus), axis=1)
        is_eq_all = (mu_scale > 0) & np.all(mus > EQUILIBRIUM_RTOL * mu_scale[:, None], axis=1)
        sigma_l, mus_l, eigs_l, pose_l = sigma.tolist(), mus.tolist(), eigs_all.tolist(), pose.tolist()
        for r, (a, m, is_flat, res) in enumerate(zip(rows.tolist(), sel.tolist(), flat.tolist(), ress.tolist())):
            si, sj = float(S[a, 0]), float(S[a, 1])
            index = int(index_all[r])
            degenerate = bool(singular[r]) or bool(is_flat)
            for e2 in joint_eigs.get(a, ()):  # span joint: the one-sided Hessians must agree
                degenerate |= _is_singular(e2) or int(np.sum(e2 < 0)) != index
            descent: tuple[tuple[float, ...], ...] = ()
            if index == 1:
                e = vecs[a, :, 0] / np.linalg.norm(vecs[a, :, 0])
                if e[np.argmax(np.abs(e))] < 0:
                    e = -e
                descent = ((float(e[0]), float(e[1])),)
            if res > 1e-6:
                log.warning("two-finger critical point (s_%d, s_%d) = (%.6f, %.6f): multiplier residual %.2e",
                            i + 1, j + 1, si, sj, res)
            eigs, mu, p = eigs_l[r], mus_l[r], pose_l[m]
            out.append(CriticalPoint(
                kind=TWO_FINGER, fingers=(int(i), int(j)), contacts=(si, sj),
                pose=(p[0], p[1], p[2]), sigma=sigma_l[m], index=index,
                multipliers=(mu[0], mu[1]), is_equilibrium=bool(is_eq_all[r]),
                hessian_eigs=(eigs[0], eigs[1]), descent_directions=descent,
                degenerate=bool(degenerate)))
    out.sort(key=lambda c: c.sigma)
    log.debug("two_finger_critical_points: %d double normals, %s, %d kept", len(dn), stats, len(out))
    return out


def contact_space_grid(contour, gripper, i: int, j: int, m: int = 256) -> dict:
    """The contact C-space X_ij sampled for plotting.

    Returns a dict with ``s`` (m,) curve parameters (uniform on [0, n)), ``sigma`` (m, m) opening (m)
    with NaN where no gripper configuration exists and on the diagonal, ``third_distance`` (m, m)
    signed distance (m, positive outside, negative = forbidden) of the third finger from the
    object, NaN where sigma is NaN and everywhere for a two-finger gripper, and ``fingers`` (i, j).
    Indexing [a, b] is (s_i = s[a], s_j = s[b])."""
    _check_inputs(contour, gripper)
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 2:
        raise ValueError(f"grid size m must be an integer >= 2, got {m!r}")
    i, j = int(i), int(j)
    pairs = {frozenset(p) for p in gripper.contact_pairs}
    if frozenset((i, j)) not in pairs or i == j:
        raise ValueError(f"fingers ({i}, {j}) are not a contact pair of this gripper "
                         f"(contact pairs: {tuple(gripper.contact_pairs)})")
    m = int(m)
    s = np.arange(m) * (contour.n / m)
    r = contour.eval(s)
    fi = np.broadcast_to(r[:, None, :], (m, m, 2))
    fj = np.broadcast_to(r[None, :, :], (m, m, 2))
    d = np.linalg.norm(fi - fj, axis=-1)
    sig, _, _, valid = gripper.pair_sigma(i, j, d)
    valid = np.asarray(valid, bool) & np.isfinite(sig)
    np.fill_diagonal(valid, False)
    sigma = np.where(valid, sig, np.nan)
    third = np.full((m, m), np.nan)
    if gripper.third_index(i, j) is not None:
        fk, fvalid = gripper.third_finger(i, j, fi, fj)
        ok = valid & np.asarray(fvalid, bool)
        if np.any(ok):
            sd, _ = contour.signed_distance(fk[ok])
            third[ok] = sd
    return {"s": s, "sigma": sigma, "third_distance": third, "fingers": (i, j)}


def warm_up() -> float:
    """Load (or, the first time on a machine, compile: some 10 s) the numba kernels of this stage and of the
    contour's evaluators from numba's on-disk cache, so that no analysis pays for it; returns the seconds it
    took (well under a second per process once cached)."""
    import time

    from .shapes import ellipse
    t0 = time.perf_counter()
    c = ellipse(12, 0.05, 0.03)
    double_normals(c)
    c.split(np.array([0.5]))
    c.d2(np.array([0.5]))
    c.contains(np.zeros((1, 2)))
    c.closest(np.zeros((1, 2)))
    _ = c.diameter
    return time.perf_counter() - t0
