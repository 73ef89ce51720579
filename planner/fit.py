"""Least-squares fitting of closed uniform periodic quadratic B-splines to ordered closed point lists.

Points and tolerances are metres in the object frame. The fitted curve follows the conventions'
``closed-bspline`` basis (see :mod:`planner.contour`): span ``i`` with local ``u`` uses control points
``P_i, P_{i+1}, P_{i+2}`` (indices mod n) with weights ``0.5 (1-u)^2, 0.5 + u - u^2, 0.5 u^2``. Taking the
indices mod n is the "fold the last two columns of the open design matrix onto the first two" step, so
the curve closes exactly.

Method: a linear least-squares solve at chord-length parameters scaled to ``[0, n)``; then rounds of
projecting every point onto the current curve (foot points) and a Gauss-Newton step on the orthogonal
distances (the squared-distance objective with the foot-point parameters eliminated), halved until the
objective falls. A small tangential fairness term keeps the control points from sliding along the curve
(see ``_FAIRNESS``); a fit that still folds back on itself is rejected.

Sharp corners (used by :mod:`planner.offset`): a quadratic B-spline can turn sharply only at a joint
whose two control points nearly coincide; inside a span a sharp turn is always a near-cusp. Known
corners are therefore put on knots and pinned: the two control points of that joint are fixed at the
corner, ``_CORNER_LEG`` of a span apart along the corner's bisecting direction of travel.

Known limitation: the objective is very flat along re-distributions of the knots over the curve. A
refit, with the same n, of points sampled from a spline whose parameter speed is far from uniform
(e.g. ``shapes.pear()``, whose control points are evenly spaced in polar angle, not arc length) stops
in a nearby local minimum about 2e-5 m from the original instead of recovering it exactly; when the
original's control points are evenly spaced along the curve the refit recovers it to better than 1e-6 m.
"""
# One module over 600 lines on purpose (issue 12): the search over n (fit_search: fold repair, validity)
# drives the fixed-n solver (_Setup, _fit_fixed) through its internals: it builds a _Setup for the
# re-spacing repair and reads the pinned corners of the last solve from _LAST_PINNED. Split at that seam,
# those would become a cross-module interface to shared mutable state.
from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as splinalg

from .contour import Contour, ContourError, polygon_signed_area, polyline_crossings

__all__ = ["fit_closed_bspline", "fit_outline", "FitResult", "clean_points", "max_point_distance",
           "estimate_noise", "polyline_crossings"]

log = logging.getLogger(__name__)

# Tangential fairness: the objective is  sum_j dist(X_j, curve)^2 + mu^2 sum_i (T_i . D2P_i)^2  where D2P_i is
# the second difference of the control points at i, T_i the unit direction of P_{i+1} - P_{i-1}, and
# mu = _FAIRNESS * sqrt(k / n) (k points, n control points) so the term keeps its relative weight at any
# sampling density. Sliding control points along the curve leaves the distances unchanged to first order
# (exactly so on straight runs); without the term they bunch up and fold the curve back on itself. It
# penalises uneven spacing only, not bending, so it barely moves the curve: exact-data refits of
# evenly spaced test shapes land 2e-8 .. 4e-7 m from the original (2e-6 m for rounded_l's straight runs).
_FAIRNESS = 2e-3
# Tiny isotropic smoothness ridge of the initial linear solve (only matters for spans without data).
_RIDGE = 1e-7
# Damping of tangential foot-point motion in the Gauss-Newton step (relative to the normal rows).
_TANGENT_WEIGHT = 1e-4
# A span whose tangent turns by more than this (degrees) between its ends is a fold (or a cusp).
_FOLD_DEG = 150.0
# Share of the spans spread by turning rather than arc length in the second start parameterisation.
_GAMMA = 0.5
# Distance between the two pinned control points of a corner, as a fraction of the mean span chord: the
# corner is rounded off within about this length.
_CORNER_LEG = 1e-3


def clean_points(points) -> np.ndarray:
    """Validate an ordered closed point list (k, 2) in metres and drop consecutive duplicates (also a
    repeated closing point). Returns a float (m, 2) array, m >= 3; raises ValueError on bad input."""
    X, _ = _clean(points)
    return X


def _clean(points) -> tuple[np.ndarray, np.ndarray]:
    """clean_points plus the indices of the kept input points."""
    X = np.asarray(points, dtype=float)
    if X.ndim != 2 or X.shape[1] != 2:
        raise ContourError(f"points must be a (k, 2) array, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ContourError("points contain NaN or infinite values")
    if X.shape[0] == 0:
        raise ContourError("points are empty: need at least 3 distinct points")
    scale = float(np.ptp(X, axis=0).max())
    step = np.linalg.norm(np.roll(X, -1, axis=0) - X, axis=1)  # step[j] = |X[j+1] - X[j]|, cyclic
    idx = np.nonzero(step > 1e-12 * scale)[0] if scale > 0 else np.zeros(0, dtype=int)
    if idx.size < 3:
        raise ContourError(f"need at least 3 distinct points for a closed curve, got {max(idx.size, 1)}")
    return X[idx].copy(), idx


def max_point_distance(c: Contour, X: np.ndarray) -> float:
    """Largest distance (m) from the points X (k, 2) to the curve c (global closest point)."""
    _, d = c.closest(X)
    return float(d.max()) if d.size else 0.0


def _basis(t: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Columns (k, 3) and weights (k, 3) of the periodic quadratic B-spline basis at parameters t (any real,
    taken mod n): r(t_j) = sum_m w[j, m] P[cols[j, m]]."""
    t = np.mod(t, n)
    i = np.minimum(np.floor(t).astype(int), n - 1)
    u = t - i
    cols = np.stack([i, i + 1, i + 2], axis=1) % n
    w = np.stack([0.5 * (1 - u) ** 2, 0.5 + u - u * u, 0.5 * u * u], axis=1)
    return cols, w


def _sparse_rows(cols: np.ndarray, w: np.ndarray, shape: tuple[int, int]) -> sparse.csr_matrix:
    rows = np.repeat(np.arange(cols.shape[0]), cols.shape[1])
    return sparse.csr_matrix((w.ravel(), (rows, cols.ravel())), shape=shape)


def _second_difference(n: int) -> sparse.csr_matrix:
    """Cyclic second-difference operator (n, n) on control points."""
    idx = np.arange(n)
    cols = np.stack([(idx - 1) % n, idx, (idx + 1) % n], axis=1)
    return _sparse_rows(cols, np.tile([1.0, -2.0, 1.0], (n, 1)), (n, n))


def _normal_solve(M: sparse.spmatrix, rhs: np.ndarray) -> np.ndarray:
    """Least-squares solution of the sparse tall system M x = rhs by the normal equations (sparse,
    single-threaded: dense BLAS slowed down 100x on a loaded 2-core machine)."""
    G = (M.T @ M).tocsc()
    G = G + sparse.identity(G.shape[0], format="csc") * (1e-13 * G.diagonal().mean())
    b = M.T @ rhs
    return np.asarray(splinalg.spsolve(G, b)).reshape(b.shape)


def _project(c: Contour, X: np.ndarray, s: np.ndarray, steps: int = 6) -> np.ndarray:
    """Local Newton foot-point projection of X onto c starting from parameters s (unwrapped, same order)."""
    s = s.copy()
    for _ in range(steps):
        r = c.eval(s) - X
        r1 = c.d1(s)
        g = np.einsum("ij,ij->i", r, r1)
        gg = np.einsum("ij,ij->i", r1, r1)
        H = gg + np.einsum("ij,ij->i", r, c.d2(s))
        H = np.where(H > 0.1 * gg, H, gg)  # Gauss-Newton where the Hessian is not safely positive
        step = np.clip(-g / H, -0.5, 0.5)
        s += step
        if np.all(np.abs(step) < 1e-12):
            break
    return s


def _spacing_residual(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangential second differences T_i . (P_{i-1} - 2 P_i + P_{i+1}) (n,) of the control polygon, with T_i
    (n, 2) the unit direction of P_{i+1} - P_{i-1}. Zero for evenly spaced control points."""
    prev, nxt = np.roll(P, 1, axis=0), np.roll(P, -1, axis=0)
    T = nxt - prev
    T = T / np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-300)
    return np.einsum("ij,ij->i", T, prev - 2 * P + nxt), T


class _Setup:
    """Fixed data of one fit with n control points: weights, pinned control points, fairness rows."""

    def __init__(self, X: np.ndarray, n: int, corners: tuple[np.ndarray, np.ndarray] | None,
                 gamma: float = 0.0, boost: np.ndarray | None = None):
        self.X, self.n = X, n
        k = X.shape[0]
        self.mu = _FAIRNESS * np.sqrt(k / n)
        chord = np.linalg.norm(np.roll(X, -1, axis=0) - X, axis=1)
        total = chord.sum()
        if gamma > 0:  # spans spread by a blend of arc length and (smoothed) turning
            chord = (1 - gamma) * chord / total + gamma * _turning(X, n)
            total = chord.sum()
        cum = np.concatenate([[0.0], np.cumsum(chord)[:-1]])
        self.fixed = np.zeros(n, dtype=bool)
        self.P_fixed = np.zeros((n, 2))
        if corners is None or len(corners[0]) == 0 or n < 2 * len(corners[0]):
            self.t0 = n * cum / total
        else:
            idx, g = corners
            order = np.argsort(idx)
            idx, g = np.asarray(idx)[order], np.asarray(g, dtype=float)[order]
            # corners closer than a span to the next one are not pinned (merged into the next): a piece
            # shorter than a span would get spans without data, which fold
            while idx.size > 1:
                gaps = np.diff(np.append(cum[idx], cum[idx[0]] + total))
                p = int(np.argmin(gaps))
                if gaps[p] >= total / n:
                    break
                idx, g = np.delete(idx, p), np.delete(g, p, axis=0)
            arc = np.mod(cum - cum[idx[0]], total)  # arc length from the first corner
            bounds = np.append(arc[idx], total)  # piece p: [bounds[p], bounds[p + 1])
            length = np.diff(bounds)
            share = n * length / total
            spans = np.maximum(2, np.floor(share).astype(int))  # >= 2 so pinned pairs never overlap
            while spans.sum() > n:
                spans[np.argmax(np.where(spans > 2, spans - share, -np.inf))] -= 1
            while spans.sum() < n:
                spans[np.argmax(share - spans)] += 1
            knot = np.concatenate([[0], np.cumsum(spans)])
            piece = np.clip(np.searchsorted(bounds, arc, side="right") - 1, 0, len(length) - 1)
            self.t0 = knot[piece] + spans[piece] * (arc - bounds[piece]) / np.maximum(length[piece], 1e-300)
            # r(K) = (P_K + P_{K+1}) / 2: pin that pair at the corner, a tiny leg along the travel direction
            half = 0.5 * _CORNER_LEG * total / n
            for K, j, gj in zip(knot[:-1], idx, g):
                gj = gj / np.linalg.norm(gj)
                self.P_fixed[K], self.P_fixed[(K + 1) % n] = X[j] - half * gj, X[j] + half * gj
                self.fixed[[K, (K + 1) % n]] = True
        # fairness rows that touch a pinned control point are dropped (the pinned leg is short on purpose)
        self.fair_rows = ~(self.fixed | np.roll(self.fixed, 1) | np.roll(self.fixed, -1))
        # per-row fairness weight (a fold repair raises it around the fold)
        self.fair_w = np.ones(n) if boost is None else np.asarray(boost, dtype=float)
        self.free_cols = np.concatenate([~self.fixed, ~self.fixed])  # unknowns (x_0..x_{n-1}, y_0..y_{n-1})

    def solve_linear(self, t: np.ndarray) -> np.ndarray:
        """Control points (n, 2) minimising sum_j |r(t_j) - X_j|^2 (+ a negligible ridge) at fixed t."""
        n = self.n
        cols, w = _basis(t, n)
        M = sparse.vstack([_sparse_rows(cols, w, (t.shape[0], n)), _RIDGE * _second_difference(n)]).tocsr()
        rhs = np.vstack([self.X, np.zeros((n, 2))]) - M @ self.P_fixed
        P = self.P_fixed.copy()
        P[~self.fixed] = _normal_solve(M[:, np.nonzero(~self.fixed)[0]], rhs)
        return P

    def objective(self, c: Contour, t: np.ndarray) -> float:
        e, _ = _spacing_residual(c.control_points)
        e = (e * self.fair_w)[self.fair_rows]
        return float(np.sum((c.eval(t) - self.X) ** 2) + self.mu ** 2 * np.sum(e * e))

    def gauss_newton_step(self, c: Contour, t: np.ndarray) -> np.ndarray:
        """Gauss-Newton step (n, 2) on the free control points for the objective, linearised at the foot
        points t with the foot-point parameters eliminated (only the normal residuals count); tangential
        foot-point motion is damped by _TANGENT_WEIGHT."""
        n, X, mu = self.n, self.X, self.mu
        k = X.shape[0]
        cols, w = _basis(t, n)
        T = c.tangent(t)
        N = np.stack([T[:, 1], -T[:, 0]], axis=-1)
        d = np.einsum("ij,ij->i", N, c.eval(t) - X)
        e, Tc = _spacing_residual(c.control_points)
        i = np.nonzero(self.fair_rows)[0]
        dcols = np.stack([(i - 1) % n, i, (i + 1) % n], axis=1)
        dw = np.tile([1.0, -2.0, 1.0], (i.size, 1)) * self.fair_w[i][:, None]

        def xy(cl, wt, vec):  # rows  sum_m wt_m (vec_x x_{cl_m} + vec_y y_{cl_m})
            return _sparse_rows(np.hstack([cl, cl + n]), np.hstack([wt * vec[:, :1], wt * vec[:, 1:]]),
                                (cl.shape[0], 2 * n))

        J = sparse.vstack([xy(cols, w, N), xy(cols, _TANGENT_WEIGHT * w, T), xy(dcols, mu * dw, Tc[i])]).tocsr()
        rhs = np.concatenate([-d, np.zeros(k), -mu * e[i] * self.fair_w[i]])
        step = np.zeros(2 * n)
        step[self.free_cols] = _normal_solve(J[:, np.nonzero(self.free_cols)[0]], rhs)
        return step.reshape(2, n).T


def _turning(X: np.ndarray, n: int) -> np.ndarray:
    """Share (k,) of the absolute turning of the closed point list X at each point (sums to 1), from
    tangents smoothed over about a quarter span (n spans) so that pixel noise does not count."""
    k = X.shape[0]
    w = max(1, int(k / n / 4))
    T = np.roll(X, -w, axis=0) - np.roll(X, w, axis=0)
    ang = np.arctan2(T[:, 1], T[:, 0])
    d = np.abs(np.angle(np.exp(1j * (np.roll(ang, -1) - ang))))
    tot = d.sum()
    return d / tot if tot > 0 else np.full(k, 1.0 / k)


_LAST_PINNED: list = [None]  # pinned control points of the last _fit_fixed call (its fold check skips them)


def _fit_fixed(X: np.ndarray, n: int, iterations: int,
               corners: tuple[np.ndarray, np.ndarray] | None = None, gamma: float = 0.0,
               boost: np.ndarray | None = None, start: tuple[Contour, np.ndarray] | None = None,
               ) -> tuple[Contour, np.ndarray]:
    """Fit n control points to the CCW point list X: least squares at chord-length parameters (blended
    with turning by ``gamma``), then ``iterations`` rounds of foot-point projection + Gauss-Newton step (a
    round that cannot improve ends the loop). ``corners``: (indices into X, travel directions (c, 2)) of
    sharp corners to pin. ``boost`` (n,): fairness weight per control point; ``start``: (contour, foot
    parameters) to continue from instead of the linear start. Returns the contour and the foot
    parameters of X."""
    setup = _Setup(X, n, corners, gamma, boost)
    if start is None:
        t = setup.t0
        c = Contour(setup.solve_linear(t))
    else:
        c, t = start
    t = _project(c, X, t)
    cost = setup.objective(c, t)
    for _ in range(iterations):
        step = setup.gauss_newton_step(c, t)
        for alpha in 0.5 ** np.arange(7):
            trial = Contour(c.control_points + alpha * step)
            tt = _project(trial, X, t)
            tc = setup.objective(trial, tt)
            if tc < cost:
                c, t, cost = trial, tt, tc
                break
        else:
            break
    _LAST_PINNED[0] = setup.fixed
    return c, t


def _folded_spans(c: Contour, pinned: np.ndarray | None = None) -> np.ndarray:
    """Indices of spans whose tangent turns by more than _FOLD_DEG between their ends; the two spans
    meeting at a pinned corner (``pinned`` (n,) bool: pinned control points) turn sharply on purpose and
    are not counted."""
    _, b, cc = c.coefficients
    r0, r1 = b, b + 2 * cc
    cos = np.einsum("ij,ij->i", r0, r1) / np.maximum(
        np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1), 1e-300)
    folded = cos < np.cos(np.radians(_FOLD_DEG))
    if pinned is not None and pinned.any():
        # span i uses P_i, P_{i+1}, P_{i+2}: the corner pair (K, K+1) sits in spans K-1 and K
        pair = pinned & np.roll(pinned, -1)
        folded &= ~(pair | np.roll(pair, -1))
    return np.nonzero(folded)[0]


def _problem(c: Contour, pinned: np.ndarray | None = None) -> str | None:
    """Why a fitted contour is unusable (folded, not CCW, degenerate, self-intersecting), or None."""
    folds = _folded_spans(c, pinned)
    if folds.size:
        return f"the curve folds back on itself in span(s) {folds.tolist()}"
    if not c.is_ccw:
        return "it is not counter-clockwise"
    return _invalid(c)


@dataclass(frozen=True, eq=False)
class FitResult:
    """A fit and what it achieved. ``contour``: the CCW, validated fit; ``max_error`` / ``rms_error``: max
    and RMS distance (m) of the cleaned input points to it; ``tol``: the tolerance aimed at (m);
    ``noise``: the noise level (m) of the points (given, or estimated by :func:`estimate_noise`);
    ``met``: ``max_error <= tol``; ``repairs``: what was done to get a simple curve (fold-back repairs,
    hairpins accepted because the data turn there too, a relaxed tolerance)."""

    contour: Contour
    max_error: float
    rms_error: float
    tol: float
    noise: float
    met: bool
    repairs: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        return self.contour.n


def estimate_noise(points) -> float:
    """Robust noise level (m) of an ordered closed point list: MAD of the normal components of the
    second differences ``X_j - (X_{j-1} + X_{j+1}) / 2`` (their spread is sqrt(1.5) sigma for isotropic
    noise; the curvature term is nearly constant over a few points and drops out with the median)."""
    X, _ = _clean(points)
    prev, nxt = np.roll(X, 1, axis=0), np.roll(X, -1, axis=0)
    T = nxt - prev
    T = T / np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-300)
    dn = np.einsum("ij,ij->i", X - 0.5 * (prev + nxt), np.stack([T[:, 1], -T[:, 0]], axis=1))
    mad = np.median(np.abs(dn - np.median(dn)))
    return float(1.4826 * mad / np.sqrt(1.5))


def _check_simple_input(X: np.ndarray) -> None:
    """ContourError if the closed polyline X crosses itself other than in tiny noise loops (a loop of at
    most max(8, 1 % of the points) points)."""
    k = X.shape[0]
    small = max(8, k // 100)
    for i, j in polyline_crossings(X):
        loop = min(j - i, k - (j - i))
        if loop > small:
            raise ContourError(f"the points cross themselves (segments {i} and {j}): not a simple closed curve")


_UNKNOWN = "?"


class _Candidate:
    """One fit with m control points: contour, foot parameters, max error, problem (None = usable,
    _UNKNOWN = not checked yet) and notes on repairs."""

    def __init__(self, m, c, t, err, gamma):
        self.m, self.c, self.t, self.err, self.gamma = m, c, t, err, gamma
        self.problem: str | None = _UNKNOWN
        self.pinned = None
        self.notes: list[str] = []


def _problem_spans(c: Contour, pinned=None) -> np.ndarray:
    """Spans of c that fold back or take part in a self-intersection."""
    spans = set(_folded_spans(c, pinned).tolist())
    for a, b in polyline_crossings(c.sample(24)[1]):
        spans.update((a // 24, b // 24))
    return np.array(sorted(spans), dtype=int)


def _respace(X: np.ndarray, t: np.ndarray, spans: np.ndarray, n: int, half: float = 2.5) -> np.ndarray:
    """Foot parameters t with those of the data around each problem span (within ``half`` spans of its
    middle) replaced by chord-length parameters between the window's first and last point: removes the
    bunching of parameters (and so of control points) that makes a span fold back."""
    t = t.copy()
    k = X.shape[0]
    for sp in spans:
        rel = np.mod(t - (sp + 0.5) + half, n)
        inside = rel < 2 * half
        if inside.sum() < 4 or inside.all():
            continue
        start = int(np.nonzero(inside & ~np.roll(inside, 1))[0][0])  # first point of the (first) run
        run = [start]
        while inside[(run[-1] + 1) % k] and len(run) < k:
            run.append((run[-1] + 1) % k)
        run = np.array(run)
        ta, tb = t[run[0]], t[run[-1]]
        tb = ta + np.mod(tb - ta, n)
        seg = np.linalg.norm(np.diff(X[run], axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        if cum[-1] <= 0:
            continue
        t[run] = ta + (tb - ta) * cum / cum[-1]
    return t


def _fold_justified(c: Contour, X: np.ndarray, t: np.ndarray, span: int) -> bool:
    """Whether the data turn back where span ``span`` of the fit does (a real hairpin, e.g. the tip of a
    thin leg): the data tangents at the first and last point projecting into the span (extended by a
    quarter span each way) differ by more than 110 degrees."""
    n, k = c.n, X.shape[0]
    rel = np.mod(t - span + 0.25, n)
    sel = np.nonzero(rel <= 1.5)[0]
    if sel.size < 3:
        return False
    order = sel[np.argsort(rel[sel])]
    w = 2
    def tangent(j):
        v = X[(j + w) % k] - X[(j - w) % k]
        return v / max(np.linalg.norm(v), 1e-300)
    return float(tangent(order[0]) @ tangent(order[-1])) < np.cos(np.radians(110.0))


def fit_closed_bspline(points, n_control: int | None = None, tol: float = 2e-4, min_control: int = 8,
                       max_control: int = 96, iterations: int = 4, *, noise: float | None = None,
                       relax: bool = False, full_output: bool = False) -> Contour | FitResult:
    """Least-squares closed uniform periodic quadratic B-spline through an ordered closed point list.

    ``points`` (k, 2) in metres, in order along the curve (either direction; no repeated closing point
    needed; consecutive duplicates are removed). The initial parameterisation is chord length scaled to
    ``[0, n)`` (and, when that misses ``tol`` or is not simple, a blend of chord length and turning that
    puts more spans where the outline turns), refined by ``iterations`` rounds of projecting the points
    onto the current curve and re-solving (Gauss-Newton on the orthogonal distances). With ``n_control``
    given, that many control points are used (at most the number of distinct points). With ``n_control``
    None, the smallest n in ``[min_control, max_control]`` (capped at the number of distinct points)
    whose max point-to-curve distance is <= ``tol`` (m) is chosen by a doubling search followed by
    bisection ("smallest" assumes the error falls with n, which holds up to small wiggles).

    Fold-backs are repaired: a candidate that folds back on itself or crosses itself is refit with a
    stronger spacing term around the fold; a hairpin the data make too (the tip of a thin feature) is
    kept. ``noise``: the points' noise level (m); the tolerance used is
    ``max(tol, 3 noise)`` (None: ``tol``). ``relax``: when ``max_control`` cannot meet the tolerance, return the best
    simple fit found (logged, ``met`` False in the result) instead of raising.

    Raises :class:`ContourError` (a ValueError) for points that cannot be a simple closed curve (NaN,
    fewer than 3 distinct points, no area, a self-crossing beyond noise loops) and ValueError for bad
    parameters or, unless ``relax``, when ``max_control`` cannot meet the tolerance. The result (a
    Contour, or a :class:`FitResult` with ``full_output``) is counter-clockwise (the input order is
    reversed if it ran clockwise) and has passed :meth:`Contour.validate`; the achieved max error is
    logged at INFO."""
    res = fit_search(points, n_control, tol, min_control, max_control, iterations, noise=noise,
                      relax=relax)
    return res if full_output else res.contour


def fit_outline(points, tol: float | None = None, noise: float | None = None, n_control: int | None = None,
                min_control: int = 8, max_control: int = 96, iterations: int = 4) -> FitResult:
    """The robust fit of a measured outline: :func:`fit_closed_bspline` with ``relax=True`` and
    ``full_output=True``, ``noise`` given or estimated (:func:`estimate_noise`), the tolerance
    ``max(tol, 3 noise)`` (``tol`` None: ``max(1e-4, 3 noise)``). Never
    fails on points that form a simple closed curve; raises ContourError for those that cannot."""
    nz = estimate_noise(points) if noise is None else float(noise)
    if tol is None:
        tol = max(1e-4, 3.0 * nz)
    return fit_search(points, n_control, tol, min_control, max_control, iterations, noise=nz, relax=True)


def fit_search(points, n_control: int | None = None, tol: float = 2e-4, min_control: int = 8,
                max_control: int = 96, iterations: int = 4, corners=None,
                accept: Callable[[Contour], str | None] | None = None, *, noise: float | None = None,
                relax: bool = False, start_n: int | None = None, memo: dict | None = None,
                last_resort: bool = True) -> FitResult:
    """fit_closed_bspline, plus: ``corners``, a pair (indices (c,) into ``points``, unit travel directions
    (c, 2) along the input order) of sharp corners the curve must turn exactly (pinned at knots; ignored
    for n < 2c); ``accept``, an extra check returning why a candidate fit is unusable, or None;
    ``start_n``: search upward from this n (x1.3 steps) instead of the smallest-n bisection; ``memo``: a dict
    shared by calls that differ only in ``tol`` (and in an ``accept`` that depends on it): the fits, which do not
    depend on the tolerance, and the checks that never reached ``accept`` are computed once (the same answers;
    a memo filled for other points, corners or iterations is cleared first); ``last_resort`` False: with
    ``relax``, no fit within the tolerance and none of the six closest fits usable, raise ContourError at once
    instead of trying smaller fits far outside the tolerance (for a caller that retries with a looser one)."""
    try:
        X, idx = _clean(points)
    except ContourError:
        raise
    except ValueError as exc:
        raise ContourError(str(exc)) from None
    k = X.shape[0]
    cor = None
    if corners is not None and len(corners[0]):
        ci = np.asarray(corners[0], dtype=int)
        cg = np.asarray(corners[1], dtype=float).reshape(-1, 2)
        if ci.shape[0] != cg.shape[0] or ci.min() < 0 or ci.max() >= np.shape(points)[0]:
            raise ValueError("corners must be (indices into points, one direction per index)")
        # a corner dropped as a duplicate coincides with the next kept point
        cor = [np.searchsorted(idx, ci) % k, cg]
    area = polygon_signed_area(X)
    scale = float(np.ptp(X, axis=0).max())
    if abs(area) <= 1e-9 * scale * scale:
        raise ContourError("points enclose no area (collinear or degenerate): cannot fit a closed contour")
    if area < 0:
        X = X[::-1].copy()
        if cor is not None:
            cor = [k - 1 - cor[0], -cor[1]]
    if int(iterations) != iterations or iterations < 0:
        raise ValueError(f"iterations must be an integer >= 0, got {iterations!r}")
    if n_control is None and not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive finite length (m), got {tol!r}")
    _check_simple_input(X)
    nz = float(noise) if noise is not None else 0.0
    tol_eff = max(float(tol), 3.0 * nz) if n_control is None else float(tol)
    if tol_eff > tol:
        log.debug("fit: noise %.3g m raises the tolerance from %.3g to %.3g m", nz, tol, tol_eff)
    iterations = int(iterations)
    if memo is None:
        memo = {}
    key = (X.tobytes(), iterations, None if cor is None else (cor[0].tobytes(), cor[1].tobytes()))
    if memo.get("key") != key:
        memo.clear()
        memo["key"] = key
    fits_memo: dict = memo.setdefault("fits", {})
    checks_memo: dict = memo.setdefault("checks", {})
    accept_calls = [0]

    def attempt(m: int, gamma: float) -> _Candidate:
        if (m, gamma) not in fits_memo:
            c, t = _fit_fixed(X, m, iterations, cor, gamma)
            _, d = c.closest(X)
            fits_memo[m, gamma] = (c, t, float(d.max()), _LAST_PINNED[0])
            log.debug("fit n=%d gamma=%.1f: max point distance %.3g m", m, gamma, fits_memo[m, gamma][2])
        c, t, err, pinned = fits_memo[m, gamma]
        cand = _Candidate(m, c, t, err, gamma)
        cand.pinned = pinned
        return cand

    def usable(c: Contour, t: np.ndarray, pinned) -> tuple[str | None, str | None]:
        """(why c is unusable or None, a note when a hairpin the data make too is kept)."""
        prob = _problem(c, pinned)
        note = None
        if prob is not None and "folds back" in prob and _problem_without_folds(c) is None:
            folds = _folded_spans(c, pinned)
            if all(_fold_justified(c, X, t, f) for f in folds):
                prob, note = None, f"hairpin at span(s) {folds.tolist()} kept: the data turn back there too"
        if prob is None and accept is not None:
            accept_calls[0] += 1
            prob = accept(c)
        return prob, note

    def check(cand: _Candidate) -> _Candidate:
        """Set cand.problem, repairing a fold-back or self-crossing first (may replace cand.c)."""
        if cand.problem is not _UNKNOWN:
            return cand
        known = checks_memo.get((cand.m, cand.gamma))
        if known is not None:       # an earlier call's check that never reached accept: the same answer
            cand.c, cand.t, cand.err, notes, cand.problem = known
            cand.notes = list(notes)
            return cand
        calls_before = accept_calls[0]
        prob, note = usable(cand.c, cand.t, cand.pinned)
        if prob is not None and ("folds back" in prob or "self-intersecting" in prob):
            spans = _problem_spans(cand.c, cand.pinned)
            _cur_c, cur_t, all_spans = cand.c, cand.t, set(spans.tolist())
            for w in (None, None, None, 1e2, 1e3):
                if w is None:  # re-space: even foot parameters over the data around each fold, re-solve
                    t_new = _respace(X, cur_t, np.array(sorted(all_spans)), cand.m)
                    setup = _Setup(X, cand.m, cor, cand.gamma)
                    start = (Contour(setup.solve_linear(t_new)), t_new)
                    c2, t2 = _fit_fixed(X, cand.m, max(iterations, 4), cor, cand.gamma, None, start)
                    _cur_c, cur_t = c2, t2
                else:
                    boost = np.ones(cand.m)
                    for sp in spans:
                        boost[np.arange(sp - 2, sp + 5) % cand.m] = w
                    c2, t2 = _fit_fixed(X, cand.m, max(iterations, 4), cor, cand.gamma, boost, (cand.c, cand.t))
                p2, note = usable(c2, t2, cand.pinned)
                e2 = float(c2.closest(X)[1].max())
                log.debug("fit n=%d: fold repair (%s on spans %s): %.3g m, %s", cand.m,
                          "re-spaced" if w is None else f"spacing weight {w:.0e}", spans.tolist(), e2, p2 or "simple")
                if p2 is not None and w is None:
                    all_spans |= set(_problem_spans(c2, cand.pinned).tolist())
                if p2 is None:
                    cand.c, cand.t, cand.err = c2, t2, e2
                    cand.notes.append(f"{prob} at n={cand.m}: repaired ("
                                      f"{'control points re-spaced' if w is None else 'stronger spacing term'} there)")
                    prob = None
                    break
        if note:
            cand.notes.append(note)
        cand.problem = prob
        if prob:
            log.debug("fit n=%d: unusable (%s)", cand.m, prob)
        if accept_calls[0] == calls_before:
            checks_memo[cand.m, cand.gamma] = (cand.c, cand.t, cand.err, tuple(cand.notes), prob)
        return cand

    def evaluate(m: int, need_tol: bool, gamma: float = 0.0) -> _Candidate:
        """An attempt at m (checked and repaired when it is within tol or need_tol is False); with
        gamma 0 and no usable result, also the turning-blended start, keeping the better."""
        cand = attempt(m, gamma)
        if not need_tol or cand.err <= tol_eff:
            check(cand)
        return cand

    def result(cand: _Candidate, notes=()) -> FitResult:
        c = cand.c
        c.validate()
        _, d = c.closest(X)
        err = float(d.max())
        met = err <= tol_eff
        notes = () if met else tuple(notes)
        res = FitResult(c, err, float(np.sqrt(np.mean(d * d))), tol_eff, nz, met, tuple(cand.notes) + notes)
        log.info("fit: n=%d control points, max error %.3g m (tol %.3g m%s)%s", c.n, err, tol_eff,
                 "" if met else ", NOT met", "".join(f"; {s}" for s in res.repairs))
        return res

    if n_control is not None:
        n = int(n_control)
        if n != n_control or n < 3:
            raise ValueError(f"n_control must be an integer >= 3, got {n_control!r}")
        if n > k:
            raise ValueError(f"n_control={n} exceeds the number of distinct points ({k})")
        cand = evaluate(n, need_tol=False)
        if cand.problem:
            alt = evaluate(n, need_tol=False, gamma=_GAMMA)
            if alt.problem is None:
                cand = alt
        if cand.problem:
            raise ValueError(f"fitted contour with n={n} control points is unusable: {cand.problem}")
        return result(cand)

    if min_control < 3 or max_control < min_control:
        raise ValueError(f"need 3 <= min_control <= max_control, got {min_control}, {max_control}")
    hi_n = min(max_control, k)
    lo_n = min(min_control, hi_n)
    every: list[_Candidate] = []

    def search(gamma: float) -> _Candidate | None:
        """Smallest usable n within tol by doubling + bisection, for one start parameterisation."""
        fits: dict[int, _Candidate] = {}

        def ok(m: int) -> bool:
            if m not in fits:
                fits[m] = evaluate(m, need_tol=True, gamma=gamma)
                every.append(fits[m])
            f = fits[m]
            return f.err <= tol_eff and f.problem is None

        if start_n is not None:  # grow from a good guess, no bisection (the offset: speed over the smallest n)
            m = int(min(max(start_n, lo_n), hi_n))
            while not ok(m):
                if m >= hi_n:
                    return None
                m = min(hi_n, int(np.ceil(1.3 * m)))
            return fits[m]
        bad, m = lo_n - 1, lo_n
        while not ok(m):
            if m >= hi_n:
                return None
            bad, m = m, min(2 * m, hi_n)
        good = m
        while good - bad > 1:
            mid = (good + bad) // 2
            if ok(mid):
                good = mid
            else:
                bad = mid
        return fits[good]

    # chord-length start first (exact on evenly spaced splines); the turning blend where that cannot
    # meet the tolerance (sharp corners, thin features: more spans where the outline turns)
    for gamma in (0.0, _GAMMA):
        found = search(gamma)
        if found is not None:
            if gamma:
                found.notes.append("spans spread by turning")
            return result(found)

    best = min(every, key=lambda q: q.err)
    if not relax:
        why = f"; at n={best.m}: {best.problem}" if best.problem not in (None, _UNKNOWN) else ""
        raise ValueError(
            f"cannot fit within tol={tol_eff:.3g} m with at most {hi_n} control points (best max distance "
            f"{best.err:.3g} m at n={best.m}{why}); raise max_control or tol")
    seen = {(q.m, q.gamma) for q in every}
    for extra in (hi_n - 1, hi_n - 2):
        if lo_n <= extra < hi_n and (extra, _GAMMA) not in seen:
            every.append(evaluate(extra, need_tol=False, gamma=_GAMMA))
    note = f"tolerance {tol_eff:.3g} m not met with at most {hi_n} control points"
    good = [q for q in sorted(every, key=lambda q: q.err)[:6] if check(q).problem is None]
    if good:
        return result(min(good, key=lambda q: q.err), (note,))
    if not last_resort:
        raise ContourError(f"no simple closed B-spline within {tol_eff:.3g} m of these {k} points with {lo_n}..{hi_n} "
                           "control points")
    seen = {(q.m, q.gamma) for q in every}
    for extra in sorted({max(lo_n, int(round(hi_n * f))) for f in (0.9, 0.8, 0.7, 0.6, 0.5)}, reverse=True):  # last resort
        for gamma in (_GAMMA, 0.0):
            if (extra, gamma) not in seen:
                cand = evaluate(extra, need_tol=False, gamma=gamma)
                if cand.problem is None:
                    return result(cand, (note,))
    raise ContourError(f"no simple closed B-spline fits these {k} points with {lo_n}..{hi_n} control points")


def _invalid(c: Contour) -> str | None:
    """The checks of :meth:`Contour.validate` (same criteria, same messages), with the crossing test
    vectorised (:func:`polyline_crossings` on the same 24-per-span sampling)."""
    scale = c.size
    if not scale > 0:
        return "contour is degenerate: all control points coincide"
    speed = np.linalg.norm(c.d1(np.arange(c.n) + 0.5), axis=-1)
    if np.any(speed < 1e-9 * scale):
        return "contour has a degenerate span (repeated control points)"
    if polyline_crossings(c.sample(24)[1]):
        return "contour is self-intersecting"
    if c.area < 1e-6 * scale * scale:
        return "contour is degenerate: it encloses no area"
    return None


def _problem_without_folds(c: Contour) -> str | None:
    """_problem minus the fold check (orientation, degeneracy, self-intersection)."""
    if not c.is_ccw:
        return "it is not counter-clockwise"
    return _invalid(c)
