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
from __future__ import annotations

import logging
from typing import Callable

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as splinalg

from .contour import Contour, ContourError

__all__ = ["fit_closed_bspline", "clean_points", "max_point_distance"]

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
        raise ValueError(f"points must be a (k, 2) array, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("points contain NaN or infinite values")
    if X.shape[0] == 0:
        raise ValueError("points are empty: need at least 3 distinct points")
    scale = float(np.ptp(X, axis=0).max())
    step = np.linalg.norm(np.roll(X, -1, axis=0) - X, axis=1)  # step[j] = |X[j+1] - X[j]|, cyclic
    idx = np.nonzero(step > 1e-12 * scale)[0] if scale > 0 else np.zeros(0, dtype=int)
    if idx.size < 3:
        raise ValueError(f"need at least 3 distinct points for a closed curve, got {max(idx.size, 1)}")
    return X[idx].copy(), idx


def max_point_distance(c: Contour, X: np.ndarray) -> float:
    """Largest distance (m) from the points X (k, 2) to the curve c (global closest point)."""
    _, d = c.closest(X)
    return float(d.max()) if d.size else 0.0


def _polygon_signed_area(X: np.ndarray) -> float:
    x, y = X[:, 0], X[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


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

    def __init__(self, X: np.ndarray, n: int, corners: tuple[np.ndarray, np.ndarray] | None):
        self.X, self.n = X, n
        k = X.shape[0]
        self.mu = _FAIRNESS * np.sqrt(k / n)
        chord = np.linalg.norm(np.roll(X, -1, axis=0) - X, axis=1)
        cum = np.concatenate([[0.0], np.cumsum(chord)[:-1]])
        total = chord.sum()
        self.fixed = np.zeros(n, dtype=bool)
        self.P_fixed = np.zeros((n, 2))
        if corners is None or len(corners[0]) == 0 or n < 2 * len(corners[0]):
            self.t0 = n * cum / total
        else:
            idx, g = corners
            order = np.argsort(idx)
            idx, g = np.asarray(idx)[order], np.asarray(g, dtype=float)[order]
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
        e = e[self.fair_rows]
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
        dw = np.tile([1.0, -2.0, 1.0], (i.size, 1))

        def xy(cl, wt, vec):  # rows  sum_m wt_m (vec_x x_{cl_m} + vec_y y_{cl_m})
            return _sparse_rows(np.hstack([cl, cl + n]), np.hstack([wt * vec[:, :1], wt * vec[:, 1:]]),
                                (cl.shape[0], 2 * n))

        J = sparse.vstack([xy(cols, w, N), xy(cols, _TANGENT_WEIGHT * w, T), xy(dcols, mu * dw, Tc[i])]).tocsr()
        rhs = np.concatenate([-d, np.zeros(k), -mu * e[i]])
        step = np.zeros(2 * n)
        step[self.free_cols] = _normal_solve(J[:, np.nonzero(self.free_cols)[0]], rhs)
        return step.reshape(2, n).T


def _fit_fixed(X: np.ndarray, n: int, iterations: int,
               corners: tuple[np.ndarray, np.ndarray] | None = None) -> Contour:
    """Fit n control points to the CCW point list X: least squares at chord-length parameters, then
    ``iterations`` rounds of foot-point projection + Gauss-Newton step (a round that cannot improve ends
    the loop). ``corners``: (indices into X, travel directions (c, 2)) of sharp corners to pin."""
    setup = _Setup(X, n, corners)
    t = setup.t0
    c = Contour(setup.solve_linear(t))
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
    return c


def _folded_spans(c: Contour) -> np.ndarray:
    """Indices of spans whose tangent turns by more than _FOLD_DEG between their ends."""
    _, b, cc = c.coefficients
    r0, r1 = b, b + 2 * cc
    cos = np.einsum("ij,ij->i", r0, r1) / np.maximum(
        np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1), 1e-300)
    return np.nonzero(cos < np.cos(np.radians(_FOLD_DEG)))[0]


def _problem(c: Contour) -> str | None:
    """Why a fitted contour is unusable (folded, not CCW, degenerate, self-intersecting), or None."""
    folds = _folded_spans(c)
    if folds.size:
        return f"the curve folds back on itself in span(s) {folds.tolist()}"
    if not c.is_ccw:
        return "it is not counter-clockwise"
    try:
        c.validate()
    except ContourError as exc:
        return str(exc)
    return None


def fit_closed_bspline(points, n_control: int | None = None, tol: float = 2e-4, min_control: int = 8,
                       max_control: int = 96, iterations: int = 4) -> Contour:
    """Least-squares closed uniform periodic quadratic B-spline through an ordered closed point list.

    ``points`` (k, 2) in metres, in order along the curve (either direction; no repeated closing point
    needed; consecutive duplicates are removed). The initial parameterisation is chord length scaled to
    ``[0, n)``, refined by ``iterations`` rounds of projecting the points onto the current curve and
    re-solving (Gauss-Newton on the orthogonal distances). With ``n_control`` given, that many control
    points are used (at most the number of distinct points). With ``n_control`` None, the smallest n in
    ``[min_control, max_control]`` (capped at the number of distinct points) whose max point-to-curve
    distance is <= ``tol`` (m) is chosen by a doubling search followed by bisection ("smallest" assumes
    the error falls with n, which holds up to small wiggles). Raises ValueError on bad input, when
    ``max_control`` cannot meet ``tol``, or when the fit is not a simple curve. The result is
    counter-clockwise (the input order is reversed if it ran clockwise) and has passed
    :meth:`Contour.validate`."""
    return _fit_search(points, n_control, tol, min_control, max_control, iterations)


def _fit_search(points, n_control: int | None = None, tol: float = 2e-4, min_control: int = 8,
                max_control: int = 96, iterations: int = 4, corners=None,
                accept: Callable[[Contour], str | None] | None = None) -> Contour:
    """fit_closed_bspline, plus: ``corners``, a pair (indices (c,) into ``points``, unit travel directions
    (c, 2) along the input order) of sharp corners the curve must turn exactly (pinned at knots; ignored
    for n < 2c); ``accept``, an extra check returning why a candidate fit is unusable, or None."""
    X, idx = _clean(points)
    k = X.shape[0]
    cor = None
    if corners is not None and len(corners[0]):
        ci = np.asarray(corners[0], dtype=int)
        cg = np.asarray(corners[1], dtype=float).reshape(-1, 2)
        if ci.shape[0] != cg.shape[0] or ci.min() < 0 or ci.max() >= np.shape(points)[0]:
            raise ValueError("corners must be (indices into points, one direction per index)")
        # a corner dropped as a duplicate coincides with the next kept point
        cor = [np.searchsorted(idx, ci) % k, cg]
    area = _polygon_signed_area(X)
    scale = float(np.ptp(X, axis=0).max())
    if abs(area) <= 1e-9 * scale * scale:
        raise ValueError("points enclose no area (collinear or degenerate): cannot fit a closed contour")
    if area < 0:
        X = X[::-1].copy()
        if cor is not None:
            cor = [k - 1 - cor[0], -cor[1]]
    if int(iterations) != iterations or iterations < 0:
        raise ValueError(f"iterations must be an integer >= 0, got {iterations!r}")

    def evaluate(m: int) -> tuple[Contour, float, str | None]:
        c = _fit_fixed(X, m, int(iterations), cor)
        err = max_point_distance(c, X)
        problem = _problem(c) if (n_control is not None or err <= tol) else None
        if problem is None and accept is not None and (n_control is not None or err <= tol):
            problem = accept(c)
        log.debug("fit n=%d: max point distance %.3g m%s", m, err, f" ({problem})" if problem else "")
        return c, err, problem

    if n_control is not None:
        n = int(n_control)
        if n != n_control or n < 3:
            raise ValueError(f"n_control must be an integer >= 3, got {n_control!r}")
        if n > k:
            raise ValueError(f"n_control={n} exceeds the number of distinct points ({k})")
        c, _, problem = evaluate(n)
        if problem:
            raise ValueError(f"fitted contour with n={n} control points is unusable: {problem}")
        return c

    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive finite length (m), got {tol!r}")
    if min_control < 3 or max_control < min_control:
        raise ValueError(f"need 3 <= min_control <= max_control, got {min_control}, {max_control}")
    hi_n = min(max_control, k)
    lo_n = min(min_control, hi_n)
    fits: dict[int, tuple[Contour, float, str | None]] = {}

    def ok(m: int) -> bool:
        if m not in fits:
            fits[m] = evaluate(m)
        return fits[m][1] <= tol and fits[m][2] is None

    bad, m = lo_n - 1, lo_n
    while not ok(m):
        if m >= hi_n:
            best = min(fits, key=lambda q: fits[q][1])
            why = f"; at n={best}: {fits[best][2]}" if fits[best][2] else ""
            raise ValueError(
                f"cannot fit within tol={tol:.3g} m with at most {hi_n} control points (best max distance "
                f"{fits[best][1]:.3g} m at n={best}{why}); raise max_control or tol")
        bad, m = m, min(2 * m, hi_n)
    good = m
    while good - bad > 1:
        mid = (good + bad) // 2
        if ok(mid):
            good = mid
        else:
            bad = mid
    c, err, _ = fits[good]
    log.debug("fit chose n=%d (max point distance %.3g m <= tol %.3g m)", good, err, tol)
    return c
