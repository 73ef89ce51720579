"""The PLIST of F_123 (paper, Figure 3; see :mod:`planner.stratum3`): every point of the three-finger stratum
on the grid planes ``s_f = i + t/N`` of each sliced finger f, found by the gripper's root-finding method
(quartics for a linear third finger, circle and bisector for a fixed pair, sampling and bracketing
otherwise), polished by Newton to all three fingers on the curve, with oriented tangents, touches dropped
and duplicates merged. Curve parameters in [0, n); states and tangents as in
:mod:`planner.stratum3_equations`.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ._plist_kernel import overlapping_triples
from ._stratum3_kernel import real_roots_unit
from .contour import Contour
from .grippers import Gripper
from .periodic_pairs import close_pairs
from .stratum3_equations import RES_TOL, Equations, check_inputs, illinois, wrap

__all__ = ["Plist", "compute_plist", "three_finger_points", "DEFAULT_SAMPLES_PER_SPAN"]

log = logging.getLogger("planner.stratum3")  # the stratum's one logger, as before the split (issue 12)

DEFAULT_SAMPLES_PER_SPAN = 8

_ROOT_WINDOW = 1e-7        # slack on local span parameters before polishing (duplicates are merged)
_IMAG_TOL = 1e-6           # |Im| of a polynomial root still taken as real (Newton decides)
_EDGE_SLACK = 1e-10        # extra slack of the root window against rounding at its edges
_DEDUP_TOL = 1e-8          # curve parameter: PLIST points closer than this are one point
_TANGENT_TOL = 1e-7        # |tangent component| across a slice plane below this: a touch, not a crossing
_GENERIC_SAMPLES = 32      # samples per span for the generic root finder


# ====================================================================== polynomial roots
def _real_roots_unit(coef: np.ndarray, window: float = _ROOT_WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """Real roots in [-window, 1 + window] (widened by _EDGE_SLACK, so that a root on the window's edge is not
    lost to rounding) of polynomials with ascending coefficients ``coef`` (m, d+1), d <= 4. Returns (row
    index, root) arrays sorted by row, then root. Rows with no sign change of the Bernstein coefficients on
    [0, 1] are skipped; the rest by :func:`planner._stratum3_kernel.real_roots_unit` (a near-double root,
    |Im| <~ _IMAG_TOL, gives candidates around it: Newton decides)."""
    coef = np.ascontiguousarray(coef, dtype=float)
    if coef.shape[0] == 0:
        return np.zeros(0, int), np.zeros(0)
    return real_roots_unit(coef, window + _EDGE_SLACK, _IMAG_TOL)


def _quadratic_roots_unit(c0, c1, c2, window: float = _ROOT_WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """Real roots in the unit window of c0 + c1 v + c2 v^2 (arrays (m,)); (row index, root)."""
    return _real_roots_unit(np.stack([c0, c1, c2], axis=1), window)


# ====================================================================== PLIST: slices
def _initial_states(eq: Equations, s: np.ndarray, pair: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """States z0 (m, 7) from contact parameters s (m, 3) using the configuration of finger pair ``pair``."""
    a, b = pair
    pose, sigma, valid = eq.gripper.pose_from_pair(a, b, eq.contour.eval(s[:, a]), eq.contour.eval(s[:, b]))
    z0 = np.concatenate([pose, np.asarray(sigma, float)[:, None], s], axis=1)
    return z0, np.asarray(valid, bool) & np.all(np.isfinite(z0), axis=1)


def _pair_for(gripper: Gripper, f: int) -> int | None:
    """A finger g such that (f, g) is a contact pair (distance monotone in sigma), or None."""
    for i, j in gripper.contact_pairs:
        if i == f:
            return j
        if j == f:
            return i
    return None


def _slice_linear(eq: Equations, f: int, g: int, AB, svals: np.ndarray):
    """Quartic path: contact parameters (m, 3) of F_123 points on the planes s_f = svals."""
    contour = eq.contour
    n = eq.n
    k = 3 - f - g
    A, B = (np.asarray(M, float) for M in AB)
    a, b, c = contour.coefficients
    P = contour.eval(svals)  # (S, 2)
    AP = P @ A.T
    # triples (slice, span j, span k): span j's hull image AP + bezier B^T on the slice overlaps span k's box
    si, jj, kk = overlapping_triples(AP, contour.bezier @ B.T, contour.span_boxes)
    al = AP[si] + a[jj] @ B.T
    be = b[jj] @ B.T
    ga = c[jj] @ B.T
    Q = contour.conics[kk]
    qA, qB, qC, qD, qE, qF = Q.T

    def quad(x, y):
        return qA * x[:, 0] * y[:, 0] + 0.5 * qB * (x[:, 0] * y[:, 1] + x[:, 1] * y[:, 0]) + qC * x[:, 1] * y[:, 1]

    def lin(x):
        return qD * x[:, 0] + qE * x[:, 1]

    coef = np.stack([
        quad(al, al) + lin(al) + qF,
        2 * quad(al, be) + lin(be),
        quad(be, be) + 2 * quad(al, ga) + lin(ga),
        2 * quad(be, ga),
        quad(ga, ga),
    ], axis=1)
    rows, u = _real_roots_unit(coef)
    si, jj, kk = si[rows], jj[rows], kk[rows]
    X = al[rows] + be[rows] * u[:, None] + ga[rows] * (u * u)[:, None]
    v = contour.span_parameter(kk, X)
    ok = (v >= -_ROOT_WINDOW) & (v <= 1 + _ROOT_WINDOW)
    s = np.zeros((int(ok.sum()), 3))
    s[:, f] = svals[si[ok]]
    s[:, g] = jj[ok] + np.clip(u[ok], 0.0, 1.0)
    s[:, k] = kk[ok] + np.clip(v[ok], 0.0, 1.0)
    log.debug("slice %d (quartic): %d span pairs, %d quartics kept, %d roots", f, svals.size * n * n, rows.size,
              s.shape[0])
    return wrap(s, n)


def _boxes_overlap(lo: np.ndarray, hi: np.ndarray, bx: np.ndarray) -> np.ndarray:
    """Overlap of boxes [lo, hi] (..., 2) with span boxes bx (n, 2, 2): (..., n)."""
    return ((lo[..., None, 0] <= bx[:, 1, 0]) & (hi[..., None, 0] >= bx[:, 0, 0])
            & (lo[..., None, 1] <= bx[:, 1, 1]) & (hi[..., None, 1] >= bx[:, 0, 1]))


def _sample_boxes(X: np.ndarray, valid: np.ndarray):
    """Boxes of sampled image curves X (R, U+1, 2), padded by the longest valid sample segment."""
    seg = np.linalg.norm(np.diff(X, axis=1), axis=-1)
    seg = np.where(valid[:, :-1] & valid[:, 1:], seg, 0.0)
    pad = seg.max(axis=1)
    lo = np.where(valid[..., None], X, np.inf).min(axis=1) - pad[:, None]
    hi = np.where(valid[..., None], X, -np.inf).max(axis=1) + pad[:, None]
    return lo, hi


def _slice_generic(eq: Equations, f: int, g: int, svals: np.ndarray, U: int = _GENERIC_SAMPLES):
    """Generic path: third finger by gripper.third_finger on U samples per span of s_g (after a coarse
    pass that keeps only the spans whose image comes near the contour), sign changes of span k's conic
    value, bracketed roots. Returns contact parameters (m, 3)."""
    contour, gripper = eq.contour, eq.gripper
    n = eq.n
    k = 3 - f - g
    a, b, c = contour.coefficients
    bx = contour.span_boxes
    P = contour.eval(svals)

    def third(x, sidx, jidx):
        Yx = a[jidx] + b[jidx] * x[..., None] + c[jidx] * (x * x)[..., None]
        X, v = gripper.third_finger(f, g, np.broadcast_to(P[sidx], Yx.shape), Yx)
        return X, np.asarray(v, bool) & np.all(np.isfinite(X), axis=-1)

    # coarse pass over every (slice, span) row
    rs, rj = np.divmod(np.arange(svals.size * n), n)
    u0 = np.linspace(0.0, 1.0, 5)
    X0, v0 = third(np.broadcast_to(u0, (rs.size, u0.size)), rs[:, None], rj[:, None])
    lo0, hi0 = _sample_boxes(X0, v0)
    keep = _boxes_overlap(lo0, hi0, bx).any(axis=1) | (v0.any(axis=1) & ~v0.all(axis=1))
    rs, rj = rs[keep], rj[keep]
    # fine pass
    u = np.linspace(0.0, 1.0, U + 1)
    X, valid = third(np.broadcast_to(u, (rs.size, u.size)), rs[:, None], rj[:, None])
    lo, hi = _sample_boxes(X, valid)
    ri, kk = np.nonzero(_boxes_overlap(lo, hi, bx))
    Gv = contour.conic_value(kk[:, None], X[ri])  # (m, U+1)
    vv = valid[ri]
    pos = Gv >= 0
    bi, bm = np.nonzero((pos[:, :-1] != pos[:, 1:]) & vv[:, :-1] & vv[:, 1:])
    bs, bj, bk = rs[ri[bi]], rj[ri[bi]], kk[bi]
    ua, ub = u[bm], u[bm + 1]
    fa, fb = Gv[bi, bm], Gv[bi, bm + 1]

    # sample intervals where the configuration ceases to exist (sigma -> 0): locate the boundary and
    # sample the valid side geometrically towards it (the third finger moves like sqrt there)
    tR, tM = np.nonzero(valid[:, :-1] != valid[:, 1:])
    if tR.size:
        tS, tJ = rs[tR], rj[tR]
        left_valid = valid[tR, tM]
        lo_u = np.where(left_valid, u[tM], u[tM + 1])  # valid end
        hi_u = np.where(left_valid, u[tM + 1], u[tM])  # invalid end
        uv = lo_u.copy()
        for _ in range(45):
            mid = 0.5 * (lo_u + hi_u)
            ok = third(mid, tS, tJ)[1]
            lo_u = np.where(ok, mid, lo_u)
            hi_u = np.where(ok, hi_u, mid)
        fr = np.array([0.0, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2, 0.05, 0.15, 0.35, 0.65, 1.0])
        us = lo_u[:, None] + fr[None, :] * (uv - lo_u)[:, None]  # from the boundary to the valid sample
        Xs_, vs_ = third(us, tS[:, None], tJ[:, None])
        lo_b, hi_b = _sample_boxes(Xs_, vs_)
        ti, tk = np.nonzero(_boxes_overlap(lo_b, hi_b, bx))
        gs = contour.conic_value(tk[:, None], Xs_[ti])  # (r, F)
        ps = gs >= 0
        usr, vsr = us[ti], vs_[ti]
        r_, q_ = np.nonzero((ps[:, :-1] != ps[:, 1:]) & vsr[:, :-1] & vsr[:, 1:])
        if r_.size:
            first = usr[r_, q_] <= usr[r_, q_ + 1]
            lo_ = np.where(first, usr[r_, q_], usr[r_, q_ + 1])
            hi_ = np.where(first, usr[r_, q_ + 1], usr[r_, q_])
            flo = np.where(first, gs[r_, q_], gs[r_, q_ + 1])
            fhi = np.where(first, gs[r_, q_ + 1], gs[r_, q_])
            row = ti[r_]
            bs, bj, bk = np.r_[bs, tS[row]], np.r_[bj, tJ[row]], np.r_[bk, tk[r_]]
            ua, ub, fa, fb = np.r_[ua, lo_], np.r_[ub, hi_], np.r_[fa, flo], np.r_[fb, fhi]
    if bs.size == 0:
        return np.zeros((0, 3))

    def fun(x, idx):
        Xx, _ = third(x, bs[idx], bj[idx])
        return contour.conic_value(bk[idx], Xx)

    ur = illinois(fun, ua, ub, fa, fb)
    Xr, vr = third(ur, bs, bj)
    v = contour.span_parameter(bk, Xr)
    ok = vr & (v >= -_ROOT_WINDOW) & (v <= 1 + _ROOT_WINDOW)
    s = np.zeros((int(ok.sum()), 3))
    s[:, f] = svals[bs[ok]]
    s[:, g] = bj[ok] + ur[ok]
    s[:, k] = bk[ok] + np.clip(v[ok], 0.0, 1.0)
    log.debug("slice %d (generic): %d rows kept of %d, %d brackets, %d roots", f, rs.size, svals.size * n,
              bs.size, s.shape[0])
    return wrap(s, n)


def _fixed_pair_layout(gripper: Gripper):
    """(i, j, k, c, side) when the gripper's fixed pair has its third finger on the perpendicular bisector
    (thumb = mid + h side perp(unit(f_j - f_i)), h > 0 increasing with sigma), else None."""
    fp = gripper.fixed_pair
    if fp is None:
        return None
    i, j, c = fp
    k = gripper.third_index(i, j)
    sig = np.array([0.25, 0.5]) * gripper.sigma_max
    L = gripper.local_fingers(sig)
    e = L[:, j] - L[:, i]
    d = np.linalg.norm(e, axis=1)
    e = e / d[:, None]
    mid = 0.5 * (L[:, i] + L[:, j])
    off = L[:, k] - mid
    along = np.einsum("ij,ij->i", off, e)
    perp = off[:, 1] * e[:, 0] - off[:, 0] * e[:, 1]  # off . perp(e), perp(e) = (-e_y, e_x)
    if (np.any(np.abs(d - c) > 1e-9 * max(c, 1e-12)) or np.any(np.abs(along) > 1e-9 * np.abs(off).max())
            or not (perp[1] * perp[0] > 0 and abs(perp[1]) > abs(perp[0]))):
        log.info("fixed pair without a bisector thumb: using the generic root finder")
        return None
    return i, j, k, float(c), float(np.sign(perp[0]))


def _slice_fixed_pair(eq: Equations, layout, f: int, svals: np.ndarray):
    """Section 6: finger f at r(s_f); the other pair finger on the circle of radius c; the thumb on the
    perpendicular bisector of the pair, on the layout's side. Returns contact parameters (m, 3)."""
    contour = eq.contour
    n = eq.n
    i, j, k, cdist, side = layout
    o = j if f == i else i
    a, b, c = contour.coefficients
    P = contour.eval(svals)  # (S, 2)
    bx = contour.span_boxes
    # circle vs span boxes: nearest and farthest box points
    near = np.clip(P[:, None, :], bx[None, :, 0], bx[None, :, 1])
    dnear = np.linalg.norm(near - P[:, None, :], axis=-1)
    far = np.maximum(np.abs(P[:, None, :] - bx[None, :, 0]), np.abs(P[:, None, :] - bx[None, :, 1]))
    dfar = np.linalg.norm(far, axis=-1)
    si, mm = np.nonzero((dnear <= cdist) & (dfar >= cdist))
    w = a[mm] - P[si]
    bb, cc = b[mm], c[mm]
    dot = lambda x, y: np.einsum("ij,ij->i", x, y)  # noqa: E731
    coef = np.stack([dot(w, w) - cdist * cdist, 2 * dot(w, bb), dot(bb, bb) + 2 * dot(w, cc),
                     2 * dot(bb, cc), dot(cc, cc)], axis=1)
    rows, u = _real_roots_unit(coef)
    si, mm = si[rows], mm[rows]
    Y = a[mm] + b[mm] * u[:, None] + c[mm] * (u * u)[:, None]
    fi = P[si] if f == i else Y
    fj = Y if f == i else P[si]
    e = fj - fi
    e = e / np.linalg.norm(e, axis=1, keepdims=True)
    mid = 0.5 * (fi + fj)
    nrm = side * np.stack([-e[:, 1], e[:, 0]], axis=1)
    # bisector line vs every span: (r_k(v) - mid) . e = 0
    R = mid.shape[0]
    ri = np.repeat(np.arange(R), n)
    kk = np.tile(np.arange(n), R)
    wk = a[kk] - mid[ri]
    ek = e[ri]
    rows2, v = _quadratic_roots_unit(dot(wk, ek), dot(b[kk], ek), dot(c[kk], ek))
    ri, kk = ri[rows2], kk[rows2]
    T = a[kk] + b[kk] * v[:, None] + c[kk] * (v * v)[:, None]
    h = dot(T - mid[ri], nrm[ri])
    ok = h > 0
    s = np.zeros((int(ok.sum()), 3))
    s[:, f] = svals[si[ri[ok]]]
    s[:, o] = mm[ri[ok]] + np.clip(u[ri[ok]], 0.0, 1.0)
    s[:, k] = kk[ok] + np.clip(v[ok], 0.0, 1.0)
    log.debug("slice %d (fixed pair): %d circle roots, %d thumb points", f, R, s.shape[0])
    return wrap(s, n)


@dataclass
class Plist:
    """Internal PLIST: states z (m, 7), oriented unit tangents (m, 7), slice axis (m,), sliced axes."""

    z: np.ndarray
    tau: np.ndarray
    axis: np.ndarray
    sliced: tuple[int, ...]
    N: int


def _symmetry_images(gripper: Gripper) -> list[tuple[int, tuple[int, ...]]]:
    """(m, p_m) for m = 1 .. copies - 1: finger k at theta + m symmetry_period is finger p_m[k] at theta
    (:meth:`Gripper.symmetry_permutation` composed m times). Empty for a gripper without a rotation symmetry."""
    copies = gripper.copies
    if copies <= 1 or gripper.n_fingers != 3:
        return []
    perm = tuple(int(v) for v in gripper.symmetry_permutation())
    if sorted(perm) != [0, 1, 2]:
        return []
    out = []
    pm = tuple(range(3))
    for m in range(1, copies):
        pm = tuple(perm[v] for v in pm)  # p_m[k] = perm[p_{m-1}[k]]
        out.append((m, pm))
    return out


def _relabel_states(z: np.ndarray, m: int, pm: tuple[int, ...], period: float) -> np.ndarray:
    """States of F_123 mapped by the gripper symmetry: with fingers(theta + m P)[k] = fingers(theta)[p_m[k]],
    the fingers of (x, y, theta - m P, sigma) are those of (x, y, theta, sigma) relabelled, finger p_m[k]
    where finger k was; so s'_{p_m[k]} = s_k (the plane s_f = const becomes s_{p_m[f]} = const)."""
    out = z.copy()
    out[:, 2] = z[:, 2] - m * period
    for k in range(3):
        out[:, 4 + pm[k]] = z[:, 4 + k]
    return out


def _derived_slice(eq: Equations, zsrc: np.ndarray, f: int, m: int, pm: tuple[int, ...]) -> np.ndarray:
    """Slice f (s_f on the grid) from the polished states zsrc of slice pm^-1[f] by the gripper symmetry: the
    relabelled states, re-polished (slice coordinate held) where the residual is not below RES_TOL, kept
    when they solve the equations and are valid, as for a solved slice."""
    z = _relabel_states(zsrc, m, pm, eq.gripper.symmetry_period)
    if z.shape[0] == 0:
        return eq.normalise(z)
    err = np.abs(eq.evaluate(z, jac=False)).max(axis=1)
    bad = ~(err < RES_TOL)
    if bad.any():
        zb, eb = eq.solve_fixed(z[bad], 4 + f)
        z[bad] = zb
        err[bad] = eb
    keep = (err < RES_TOL) & eq.valid(z)
    log.debug("slice %d: %d states by symmetry from slice %d (%d re-polished), %d kept", f, z.shape[0],
              pm.index(f), int(bad.sum()), int(keep.sum()))
    return eq.normalise(z[keep])


def compute_plist(contour: Contour, gripper: Gripper, N: int) -> tuple[Equations, Plist]:
    eq = Equations(contour, gripper)
    n = eq.n
    svals = np.arange(n * N) / N
    layout = None
    lin = {f: gripper.linear_third_finger(f, (f + 1) % 3) for f in range(3)}
    if not all(v is not None for v in lin.values()):
        layout = _fixed_pair_layout(gripper)
    parts = []  # (f, slice solver, pair)
    if layout is not None:
        i, j, k, _, _ = layout
        sliced = (i, j)
        if not gripper.contact_pairs:
            raise ValueError("a fixed-pair gripper needs a monotone contact pair to place the thumb")
        pair = tuple(gripper.contact_pairs[0])
        for f in sliced:
            parts.append((f, lambda f=f: _slice_fixed_pair(eq, layout, f, svals), pair))
    else:
        sliced_l = []
        for f in range(3):
            if lin[f] is not None:
                g = (f + 1) % 3
                parts.append((f, lambda f=f, g=g: _slice_linear(eq, f, g, lin[f], svals), (f, g)))
                sliced_l.append(f)
                continue
            g = _pair_for(gripper, f)
            if g is None:
                log.warning("finger %d is in no monotone contact pair: not sliced", f)
                continue
            parts.append((f, lambda f=f, g=g: _slice_generic(eq, f, g, svals), (f, g)))
            sliced_l.append(f)
        sliced = tuple(sliced_l)
    if len(sliced) < 2:
        raise ValueError("the gripper's contact pairs allow fewer than two sliced fingers: F_123 cannot be built")
    images = _symmetry_images(gripper)
    solved: dict[int, np.ndarray] = {}  # slice axis -> its polished, valid states
    zs, axes = [], []
    for f, solve, pair in parts:
        # the gripper symmetry maps an already solved slice f0 onto this one: relabel its states
        src = next(((m, pm) for m, pm in images for f0 in solved if pm[f0] == f), None)
        if src is not None:
            m, pm = src
            zf = _derived_slice(eq, solved[pm.index(f)], f, m, pm)
        else:
            s = solve()
            # drop the trivial solution: fingers of the pair at the same point (sigma = 0)
            a_, b_ = pair
            dpair = np.linalg.norm(contour.eval(s[:, a_]) - contour.eval(s[:, b_]), axis=1)
            s = s[dpair > 1e-9 * eq.L]
            z0, ok = _initial_states(eq, s, pair)
            z0 = z0[ok]
            z, err = eq.solve_fixed(z0, 4 + f)
            keep = (err < RES_TOL) & eq.valid(z)
            # the slice coordinate must still be the grid value (it is held fixed; guard against NaN)
            keep &= z[:, 4 + f] == z0[:, 4 + f]
            zf = eq.normalise(z[keep])
            log.debug("slice %d: %d candidates, %d polished and valid", f, z0.shape[0], int(keep.sum()))
        solved[f] = zf
        if zf.shape[0] == 0:
            continue
        zs.append(zf)
        axes.append(np.full(zf.shape[0], f))
    if not zs:
        return eq, Plist(np.zeros((0, 7)), np.zeros((0, 7)), np.zeros(0, int), sliced, N)
    z = np.concatenate(zs)
    axis = np.concatenate(axes)
    # deterministic order: slice axis, then (s0, s1, s2)
    order = np.lexsort((z[:, 6], z[:, 5], z[:, 4], axis))
    z, axis = z[order], axis[order]
    tau = eq.tangent(z)
    # touches of a slice plane (tangent within it) are not crossings
    cross = np.abs(tau[np.arange(z.shape[0]), 4 + axis]) > _TANGENT_TOL
    cross &= np.all(np.isfinite(tau), axis=1)
    z, axis, tau = z[cross], axis[cross], tau[cross]
    # merge duplicates (span-boundary roots found twice, points on cube edges found by two slices)
    if z.shape[0] > 1:
        pairs = close_pairs(z[:, 4:7], _DEDUP_TOL, n)
        if pairs.size:
            drop = np.zeros(z.shape[0], bool)
            drop[np.maximum(pairs[:, 0], pairs[:, 1])] = True
            z, axis, tau = z[~drop], axis[~drop], tau[~drop]
    return eq, Plist(z, tau, axis, sliced, N)


def three_finger_points(contour: Contour, gripper: Gripper, samples_per_span: int = DEFAULT_SAMPLES_PER_SPAN
                        ) -> np.ndarray:
    """PLIST of the paper's Figure 3: (m, 3) points (s_0, s_1, s_2) of F_123 where one finger's parameter is a
    grid value i + t/N (N = samples_per_span), each with all three fingers on the curve to 1e-9 m (in practice
    ~1e-15 m). Parameters in [0, n); sorted by sliced finger, then lexicographically. Tangential touches of a
    grid plane (no crossing) are left out."""
    check_inputs(contour, gripper, samples_per_span)
    _, pl = compute_plist(contour, gripper, int(samples_per_span))
    return pl.z[:, 4:7].copy()
