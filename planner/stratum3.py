"""The three-finger contact stratum F_123 and the critical points of sigma on it (paper, Sections 3.3, 4, 6).

F_123 is the set of gripper configurations with all three fingers on the contour. It is written in the
contact parameters ``(s_0, s_1, s_2)`` of fingers 0, 1, 2 (each periodic in ``[0, n)``, ``n`` = number of
spans) and is one-dimensional: closed loops, and arcs that end where the configuration ceases to exist
(sigma -> 0). Internally a point of F_123 is the state ``z = (x, y, theta, sigma, s_0, s_1, s_2)`` (m, m,
rad, m, curve parameters) solving the six equations ``fingers(x, y, theta, sigma) - r(s) = 0`` (object
frame); this works for any gripper and gives every point with its pose and opening.

Construction (Figure 3): for each sliced finger f and each grid value ``s_f = i + t/N`` (``N`` =
``samples_per_span``), all points of F_123 in the plane ``s_f = const`` are found (the PLIST), by asking
the gripper which method applies:

1. ``gripper.linear_third_finger(f, f+1) = (A, B)``: the third finger ``A r(s_f) + B r_j(u)`` is quadratic in
   u, so span k's implicit conic gives a quartic in u per span pair (j, k), pruned by bounding boxes (the
   image of span j's Bezier hull against span k's box) and by the Bernstein sign test, solved for all
   surviving pairs at once by batched companion-matrix eigenvalues.
2. ``gripper.fixed_pair = (i, j, c)`` (parallel jaw, Section 6): the circle ``|x - r(s_i)| = c`` against every
   span (a quartic per span), then the perpendicular bisector of the pair against every span (a quadratic),
   thumb on the layout's side; slices of s_i and s_j only, linked in (s_i, s_j) squares.
3. otherwise: the third finger from ``gripper.third_finger`` on dense samples of each span, sign changes of
   span k's conic value, and a vectorised bracketing root finder (Illinois regula falsi).

Every root is polished by Newton on the six equations with ``s_f`` held at its grid value, so each
PLIST point has all three fingers on the curve to ~1e-15 m. The plane ``s_f = const`` and its neighbours
cut the periodic space into cubes of side 1/N; a point lies on the face shared by two cubes and, with the
curve's orientation (the generalised cross product of the six equation gradients, a smooth tangent field),
it is the exit of one cube and the entry of the other. A cube with one entry and one exit links them; any
other cube (the curve passes twice, turns back through one face, or may end at sigma = 0 inside it) is
resolved by tracing the curve from each entry (predictor-corrector continuation, steps rejected when the
tangent turns by more than _MAX_TURN or the corrector moves far, so a trace cannot jump to a nearby
branch) until it meets a PLIST point: the next grid-plane crossing is the exit it really reaches, and
ending on a met point (not on a detected face crossing) keeps the chain whole when the curve pokes out of
the cube and back between two steps or a root was missed. Arcs are completed to their ends (sigma -> 0):
the states the last point's trace passed, and a trace backwards from the first point (parallel jaw: an
arc may move only in the thumb's unsliced parameter inside a square, where no PLIST point lies). Roots
that Newton pulls onto the trivial solution (sigma = 0, two fingers at one point, e.g. at a kink of a
perceived outline) are not configurations and are dropped (_TRIVIAL_TOL).

Choice of N = 8 (the default): a component of F_123 is missed only if it fits inside one open cube (for
the parallel jaw: square), i.e. moves less than 1/N in every sliced parameter. On the test shapes
(``planner.shapes``: pear, peanut, star, ellipse, rounded_l) every component spans at least 1.44 spans in
some parameter (equilateral gripper; 2.29 for ParallelJaw(c=0.03)), i.e. more than 11 cubes at N = 8.
N = 8 is also the smallest N at which every test shape, with both grippers, gives the same components and
critical points as N = 24 (N = 6 loses critical points of the parallel jaw on rounded_l, N = 4 on star),
and it keeps the 24-span equilateral case (stratum + critical points) near 50-70 ms of CPU.
Limitation: a minimum/maximum pair of sigma inside one cube whose sigma values differ by less than about
1e-6 m may be missed (a micro-wiggle; raise N to resolve it).

Fixed-pair chains: links longer than 1/N in the thumb's parameter (which is not sliced) are subdivided by
continuation, so consecutive points of every chain are within one cube in all three parameters.

Critical points (Section 4): extrema of sigma along each chain, bracketed by sign changes of d sigma/d l at
the chain points, refined with the curve parametrised by the parameter that is monotone over the
bracket (the other five unknowns by Newton) until d sigma / d(parameter) = 0, and classified with
:func:`planner.equilibrium.contact_multipliers`.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .contour import Contour
from .equilibrium import contact_multipliers
from .grippers import Gripper
from .types import THREE_FINGER, ContactChain, CriticalPoint

log = logging.getLogger(__name__)

__all__ = [
    "three_finger_points",
    "three_finger_stratum",
    "three_finger_critical_points",
    "DEFAULT_SAMPLES_PER_SPAN",
    "MULTIPLIER_TOL",
]

DEFAULT_SAMPLES_PER_SPAN = 8
#: a critical point is an equilibrium grasp when every multiplier exceeds this (multipliers are O(1))
MULTIPLIER_TOL = 1e-9

_ROOT_WINDOW = 1e-7        # slack on local span parameters before polishing (duplicates are merged)
_IMAG_TOL = 1e-6           # |Im| of a polynomial root still taken as real (Newton decides)
_RES_TOL = 1e-11           # m: accepted finger-to-curve residual after polishing (per coordinate)
_DEDUP_TOL = 1e-8          # curve parameter: PLIST points closer than this are one point
_GRID_TOL = 1e-8           # |s N - round(s N)| below this: the parameter is on a grid plane
_TANGENT_TOL = 1e-7        # |tangent component| across a slice plane below this: a touch, not a crossing
_GENERIC_SAMPLES = 32      # samples per span for the generic root finder
_STEP_CLIP = 0.25          # max Newton step in curve parameter
_TRIVIAL_TOL = 1e-7        # x L: contact-pair fingers closer than this are the trivial solution (sigma = 0)
_ARRIVE_TOL = 1e-8        # curve parameter: a trace's corrector this close to a PLIST point has arrived there
_MAX_TURN = 0.5            # rad: max turn of the tangent (in (s0, s1, s2)) over one continuation step


# ====================================================================== small helpers
def _wrap(s: np.ndarray, n: int) -> np.ndarray:
    """s mod n in [0, n) (np.mod can return n for tiny negative input)."""
    s = np.mod(s, n)
    return np.where(s >= n, 0.0, s)


def _unwrap_diff(d: np.ndarray, period: float) -> np.ndarray:
    """Difference d mapped to [-period/2, period/2)."""
    return np.mod(d + 0.5 * period, period) - 0.5 * period


def _check_inputs(contour, gripper, samples_per_span=None) -> None:
    if not isinstance(contour, Contour):
        raise TypeError(f"contour must be a planner.contour.Contour, got {type(contour).__name__}")
    if not isinstance(gripper, Gripper):
        raise TypeError(f"gripper must be a planner.grippers.Gripper, got {type(gripper).__name__}")
    if gripper.n_fingers != 3:
        raise ValueError(f"the three-finger stratum needs a three-finger gripper, got n_fingers={gripper.n_fingers}")
    if samples_per_span is not None:
        if isinstance(samples_per_span, bool) or not isinstance(samples_per_span, (int, np.integer)) \
                or samples_per_span < 1:
            raise ValueError(f"samples_per_span must be a positive integer, got {samples_per_span!r}")


def _real_roots_unit(coef: np.ndarray, window: float = _ROOT_WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """Real roots in [-window, 1 + window] of polynomials with ascending coefficients ``coef`` (m, d+1),
    d <= 4. Returns (row index, root) arrays. Rows with no sign change of the Bernstein coefficients on
    [0, 1] are skipped; the rest by batched companion-matrix eigenvalues of their effective degree."""
    coef = np.asarray(coef, dtype=float)
    m, d1 = coef.shape
    deg_max = d1 - 1
    if m == 0:
        return np.zeros(0, int), np.zeros(0)
    scale = np.abs(coef).max(axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    c = coef / scale[:, None]
    # Bernstein coefficients on [0, 1]: b_k = sum_{i<=k} C(k,i)/C(d,i) c_i
    T = np.zeros((d1, d1))
    for k in range(d1):
        for i in range(k + 1):
            T[k, i] = math.comb(k, i) / math.comb(deg_max, i)
    bern = c @ T.T
    tol = 1e-12
    keep = ~(np.all(bern > tol, axis=1) | np.all(bern < -tol, axis=1))
    rows_out, roots_out = [], []
    big = np.abs(c) > 1e-12
    deg = np.where(big.any(axis=1), deg_max - np.argmax(big[:, ::-1], axis=1), 0)
    for d in range(1, deg_max + 1):
        rows = np.nonzero(keep & (deg == d))[0]
        if rows.size == 0:
            continue
        lead = c[rows, d]
        monic = c[rows, :d] / lead[:, None]  # ascending a_0..a_{d-1}
        if d == 1:
            r = -monic[:, 0]
            rows_out.append(rows)
            roots_out.append(r)
            continue
        C = np.zeros((rows.size, d, d))
        C[:, np.arange(1, d), np.arange(d - 1)] = 1.0
        C[:, :, -1] = -monic
        ev = np.linalg.eigvals(C)  # (g, d)
        real = np.abs(ev.imag) <= _IMAG_TOL
        rr = ev.real
        ok = real & (rr >= -window) & (rr <= 1 + window)
        ri, ci = np.nonzero(ok)
        rows_out.append(rows[ri])
        roots_out.append(rr[ri, ci])
    if not rows_out:
        return np.zeros(0, int), np.zeros(0)
    rows = np.concatenate(rows_out)
    roots = np.concatenate(roots_out)
    sel = (roots >= -window) & (roots <= 1 + window)
    order = np.lexsort((roots[sel], rows[sel]))
    return rows[sel][order], roots[sel][order]


def _quadratic_roots_unit(c0, c1, c2, window: float = _ROOT_WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """Real roots in the unit window of c0 + c1 v + c2 v^2 (arrays (m,)); (row index, root)."""
    return _real_roots_unit(np.stack([c0, c1, c2], axis=1), window)


def _illinois(fun, a: np.ndarray, b: np.ndarray, fa: np.ndarray, fb: np.ndarray, xtol: float = 1e-14,
              maxiter: int = 60) -> np.ndarray:
    """Vectorised bracketing root finder (Illinois regula falsi, bisection where the secant leaves the
    bracket): one root of ``fun(x, idx)`` in each bracket [a, b] with fa * fb <= 0; ``idx`` are the
    indices of the brackets being evaluated. Stops when the bracket or the step is below ``xtol``.
    Deterministic; returns the roots (m,)."""
    a, b, fa, fb = (np.array(x, dtype=float) for x in (a, b, fa, fb))
    m = a.size
    x = np.where(fa == 0, a, np.where(fb == 0, b, 0.5 * (a + b)))
    active = (fa != 0) & (fb != 0)
    side = np.zeros(m, int)
    xprev = np.full(m, np.nan)
    for _ in range(maxiter):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        A, B, FA, FB = a[idx], b[idx], fa[idx], fb[idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            c = (A * FB - B * FA) / (FB - FA)
        bad = ~np.isfinite(c) | (c <= np.minimum(A, B)) | (c >= np.maximum(A, B))
        c = np.where(bad, 0.5 * (A + B), c)
        fc = fun(c, idx)
        same_a = np.sign(fc) == np.sign(FA)
        # replace the endpoint of fc's sign; Illinois: halve the value kept twice in a row
        newA = np.where(same_a, c, A)
        newFA = np.where(same_a, fc, np.where(side[idx] == -1, FA * 0.5, FA))
        newB = np.where(same_a, B, c)
        newFB = np.where(same_a, np.where(side[idx] == 1, FB * 0.5, FB), fc)
        side[idx] = np.where(bad, 0, np.where(same_a, 1, -1))
        a[idx], fa[idx], b[idx], fb[idx] = newA, newFA, newB, newFB
        tol = xtol * np.maximum(1.0, np.abs(c))
        done = (fc == 0) | (np.abs(newB - newA) <= tol) | (np.abs(c - xprev[idx]) <= tol)
        x[idx] = c
        xprev[idx] = c
        active[idx[done]] = False
    return x


# ====================================================================== the equations of F_123
class _Equations:
    """E(z) = fingers(x, y, theta, sigma) - r(s) = 0 (6 equations), z = (x, y, theta, sigma, s0, s1, s2)."""

    def __init__(self, contour: Contour, gripper: Gripper):
        self.contour = contour
        self.gripper = gripper
        self.n = contour.n
        self.L = contour.size
        self._free = np.array([[k for k in range(7) if k != c] for c in range(7)])

    def evaluate(self, z: np.ndarray, jac: bool = True):
        q = z[:, :4]
        s = z[:, 4:7]
        F = self.gripper.fingers(q[:, :3], q[:, 3])
        E = (F - self.contour.eval(s)).reshape(-1, 6)
        if not jac:
            return E
        Jf = self.gripper.finger_jacobian(q[:, :3], q[:, 3])  # (m, 3, 2, 4)
        J = np.zeros((z.shape[0], 3, 2, 7))
        J[..., :4] = Jf
        d1 = self.contour.d1(s)
        for a in range(3):
            J[:, a, :, 4 + a] = -d1[:, a]
        return E, J.reshape(-1, 6, 7)

    def tangent(self, z: np.ndarray, J: np.ndarray | None = None) -> np.ndarray:
        """Oriented tangent (m, 7): the generalised cross product of the six gradient rows (a smooth,
        globally consistent orientation of every component), scaled to unit length in (s0, s1, s2)."""
        if J is None:
            _, J = self.evaluate(z)
        t = np.empty((J.shape[0], 7))
        for c in range(7):
            t[:, c] = (-1.0) ** c * np.linalg.det(J[:, :, self._free[c]])
        nrm = np.linalg.norm(t[:, 4:], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return t / nrm[:, None]

    @staticmethod
    def _solve(M: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        try:
            return np.linalg.solve(M, rhs[..., None])[..., 0]
        except np.linalg.LinAlgError:
            out = np.zeros(rhs.shape)
            for k in range(M.shape[0]):
                out[k] = np.linalg.lstsq(M[k], rhs[k], rcond=None)[0]
            return out

    def _limit(self, step: np.ndarray) -> np.ndarray:
        big = np.abs(step[:, 4:7]).max(axis=1)
        f = np.minimum(1.0, _STEP_CLIP / np.maximum(big, 1e-300))
        return step * f[:, None]

    def solve_fixed(self, z: np.ndarray, col, iters: int = 12) -> tuple[np.ndarray, np.ndarray]:
        """Newton on E = 0 with column ``col`` of z held fixed (scalar or (m,) array of 4..6).
        Returns (z, max |E| in m)."""
        z = np.array(z, dtype=float)
        m = z.shape[0]
        col = np.broadcast_to(np.asarray(col, dtype=int), (m,))
        free = self._free[col]
        err = np.full(m, np.inf)
        active = np.ones(m, bool)
        for _ in range(iters):
            idx = np.nonzero(active)[0]
            if idx.size == 0:
                break
            E, J = self.evaluate(z[idx])
            err[idx] = np.abs(E).max(axis=1)
            conv = err[idx] < 1e-14 * self.L
            act = idx[~conv]
            active[idx[conv]] = False
            if act.size == 0:
                break
            sel = ~conv
            Jr = np.take_along_axis(J[sel], free[act][:, None, :], axis=2)
            dz = self._solve(Jr, -E[sel])
            step = np.zeros((act.size, 7))
            np.put_along_axis(step, free[act], dz, axis=1)
            z[act] += self._limit(step)
        idx = np.nonzero(active)[0]
        if idx.size:
            err[idx] = np.abs(self.evaluate(z[idx], jac=False)).max(axis=1)
        bad = ~np.all(np.isfinite(z), axis=1)
        err[bad] = np.inf
        return z, err

    def solve_fixed_slope(self, z: np.ndarray, col, iters: int = 3):
        """Newton (``iters`` steps, warm start) with column ``col`` fixed, then the slope of the curve at the
        result: returns (z, max |E| (m), d sigma / d z_col by implicit differentiation)."""
        z = np.array(z, dtype=float)
        m = z.shape[0]
        col = np.broadcast_to(np.asarray(col, dtype=int), (m,))
        free = self._free[col]
        rows = np.arange(m)
        for it in range(iters + 1):
            E, J = self.evaluate(z)
            err = np.abs(E).max(axis=1)
            Jr = np.take_along_axis(J, free[:, None, :], axis=2)
            rhs = np.stack([-E, -J[rows, :, col]], axis=-1)  # (m, 6, 2)
            try:
                sol = np.linalg.solve(Jr, rhs)
            except np.linalg.LinAlgError:
                sol = np.stack([self._solve(Jr, rhs[..., 0]), self._solve(Jr, rhs[..., 1])], axis=-1)
            slope = sol[:, 3, 1]  # sigma is free column 3 (col >= 4)
            if it == iters:
                break
            step = np.zeros((m, 7))
            np.put_along_axis(step, free, sol[..., 0], axis=1)
            z += self._limit(step)
        bad = ~(np.all(np.isfinite(z), axis=1) & np.isfinite(err))
        err = np.where(bad, np.inf, err)
        return z, err, slope

    def step(self, z: np.ndarray, ds: np.ndarray, direction=1.0, t: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One predictor-corrector continuation step of length ds (in (s0, s1, s2)) along the oriented
        tangent times ``direction`` (``t``: that oriented tangent at z when already known); corrector on the
        hyperplane through the prediction normal to the tangent. A step is accepted only when the corrector
        converged to a valid configuration near the prediction and the tangent turned by less than
        _MAX_TURN (a longer step could jump to a nearby branch of F_123 or across a fold). Returns (new
        states, ok, oriented tangents at the new states)."""
        direction = np.reshape(direction, (-1, 1))
        if t is None:
            t = self.tangent(z) * direction
        dsc = np.reshape(ds, (-1, 1))
        zp = z + dsc * t
        zn, err = self.correct(zp, t, zp)
        good = np.isfinite(err) & (err < _RES_TOL)
        good &= np.abs(zn[:, 4:7] - zp[:, 4:7]).max(axis=1) <= 0.5 * dsc[:, 0]
        good[good] = self.valid(zn[good])
        tn = np.full_like(zn, np.nan)
        if good.any():
            tn[good] = self.tangent(zn[good]) * np.broadcast_to(direction, (z.shape[0], 1))[good]
            good[good] = np.einsum("ij,ij->i", tn[good, 4:7], t[good, 4:7]) > math.cos(_MAX_TURN)
        return zn, good, tn

    def correct(self, z0: np.ndarray, t: np.ndarray, zref: np.ndarray, iters: int = 7
                ) -> tuple[np.ndarray, np.ndarray]:
        """Newton from z0 on E(z) = 0 and t . (z - zref) = 0 (the curve's point on the hyperplane through
        zref normal to t). Returns (z, max |E| in m)."""
        zn = np.array(z0, dtype=float)
        err = np.full(zn.shape[0], np.inf)
        act = np.arange(zn.shape[0])
        for _ in range(iters):
            E, J = self.evaluate(zn[act])
            err[act] = np.abs(E).max(axis=1)
            plane = np.einsum("ij,ij->i", t[act], zn[act] - zref[act])
            keep = ~((err[act] < 1e-14 * self.L) & (np.abs(plane) < 1e-14 * self.n))
            act, E, J, plane = act[keep], E[keep], J[keep], plane[keep]
            if act.size == 0:
                break
            Ma = np.concatenate([J, t[act, None, :]], axis=1)
            rhs = -np.concatenate([E, plane[:, None]], axis=1)
            zn[act] = zn[act] + self._limit(self._solve(Ma, rhs))
        if act.size:
            err[act] = np.abs(self.evaluate(zn[act], jac=False)).max(axis=1)
        err = np.where(np.all(np.isfinite(zn), axis=1), err, np.inf)
        return zn, err

    def valid(self, z: np.ndarray) -> np.ndarray:
        """Opening strictly positive, every contact pair's pair_sigma valid and its fingers apart."""
        ok = z[:, 3] > 0
        F = self.gripper.fingers(z[:, :3], np.where(ok, z[:, 3], 1.0))
        for i, j in self.gripper.contact_pairs:
            d = np.linalg.norm(F[:, i] - F[:, j], axis=1)
            _, _, _, v = self.gripper.pair_sigma(i, j, d)
            # two fingers at one point: the trivial solution (sigma = 0, fingers together), not F_123
            ok &= np.asarray(v, bool) & (d > _TRIVIAL_TOL * self.L)
        return ok

    def normalise(self, z: np.ndarray) -> np.ndarray:
        z = z.copy()
        z[:, 2] = np.mod(z[:, 2], 2 * np.pi)
        z[:, 4:7] = _wrap(z[:, 4:7], self.n)
        return z


# ====================================================================== PLIST: slices
def _initial_states(eq: _Equations, s: np.ndarray, pair: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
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


def _slice_linear(eq: _Equations, f: int, g: int, AB, svals: np.ndarray):
    """Quartic path: contact parameters (m, 3) of F_123 points on the planes s_f = svals."""
    contour = eq.contour
    n = eq.n
    k = 3 - f - g
    A, B = (np.asarray(M, float) for M in AB)
    a, b, c = contour.coefficients
    P = contour.eval(svals)  # (S, 2)
    AP = P @ A.T
    hull = AP[:, None, None, :] + (contour.bezier @ B.T)[None]  # (S, n, 3, 2)
    lo, hi = hull.min(axis=2), hull.max(axis=2)
    si, jj, kk = _overlapping_spans(lo, hi, contour.span_boxes)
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
    log.debug("slice %d (quartic): %d span pairs, %d quartics kept, %d roots", f, lo.shape[0] * n * n, rows.size,
              s.shape[0])
    return _wrap(s, n)


def _overlapping_spans(lo: np.ndarray, hi: np.ndarray, bx: np.ndarray, block: int = 8):
    """Indices (a, b, k) of every box [lo, hi][a, b] (A, B, 2) overlapping span box bx[k] (n, 2, 2), in
    lexicographic order (as ``np.nonzero`` of the full (A, B, n) overlap): first against the union boxes of
    ``block`` consecutive spans, then span by span inside the blocks that overlap."""
    n = bx.shape[0]
    nb = -(-n // block)
    pad = np.concatenate([bx, np.repeat(bx[-1:], nb * block - n, axis=0)]).reshape(nb, block, 2, 2)
    bb = np.stack([pad[:, :, 0].min(axis=1), pad[:, :, 1].max(axis=1)], axis=1)  # (nb, 2, 2)
    a, b, blk = np.nonzero(_boxes_overlap(lo, hi, bb))
    k = (blk[:, None] * block + np.arange(block)[None, :]).ravel()
    a, b = np.repeat(a, block), np.repeat(b, block)
    ok = k < n
    a, b, k = a[ok], b[ok], k[ok]
    l, h = lo[a, b], hi[a, b]
    hit = ((l[:, 0] <= bx[k, 1, 0]) & (h[:, 0] >= bx[k, 0, 0]) & (l[:, 1] <= bx[k, 1, 1]) & (h[:, 1] >= bx[k, 0, 1]))
    return a[hit], b[hit], k[hit]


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


def _slice_generic(eq: _Equations, f: int, g: int, svals: np.ndarray, U: int = _GENERIC_SAMPLES):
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

    ur = _illinois(fun, ua, ub, fa, fb)
    Xr, vr = third(ur, bs, bj)
    v = contour.span_parameter(bk, Xr)
    ok = vr & (v >= -_ROOT_WINDOW) & (v <= 1 + _ROOT_WINDOW)
    s = np.zeros((int(ok.sum()), 3))
    s[:, f] = svals[bs[ok]]
    s[:, g] = bj[ok] + ur[ok]
    s[:, k] = bk[ok] + np.clip(v[ok], 0.0, 1.0)
    log.debug("slice %d (generic): %d rows kept of %d, %d brackets, %d roots", f, rs.size, svals.size * n,
              bs.size, s.shape[0])
    return _wrap(s, n)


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


def _slice_fixed_pair(eq: _Equations, layout, f: int, svals: np.ndarray):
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
    return _wrap(s, n)


@dataclass
class _Plist:
    """Internal PLIST: states z (m, 7), oriented unit tangents (m, 7), slice axis (m,), sliced axes."""

    z: np.ndarray
    tau: np.ndarray
    axis: np.ndarray
    sliced: tuple[int, ...]
    N: int


def _compute_plist(contour: Contour, gripper: Gripper, N: int) -> tuple[_Equations, _Plist]:
    eq = _Equations(contour, gripper)
    n = eq.n
    svals = np.arange(n * N) / N
    layout = None
    lin = {f: gripper.linear_third_finger(f, (f + 1) % 3) for f in range(3)}
    if not all(v is not None for v in lin.values()):
        layout = _fixed_pair_layout(gripper)
    parts = []
    if layout is not None:
        i, j, k, _, _ = layout
        sliced = (i, j)
        if not gripper.contact_pairs:
            raise ValueError("a fixed-pair gripper needs a monotone contact pair to place the thumb")
        pair = tuple(gripper.contact_pairs[0])
        for f in sliced:
            parts.append((f, _slice_fixed_pair(eq, layout, f, svals), pair))
    else:
        sliced_l = []
        for f in range(3):
            if lin[f] is not None:
                g = (f + 1) % 3
                parts.append((f, _slice_linear(eq, f, g, lin[f], svals), (f, g)))
                sliced_l.append(f)
                continue
            g = _pair_for(gripper, f)
            if g is None:
                log.warning("finger %d is in no monotone contact pair: not sliced", f)
                continue
            parts.append((f, _slice_generic(eq, f, g, svals), (f, g)))
            sliced_l.append(f)
        sliced = tuple(sliced_l)
    if len(sliced) < 2:
        raise ValueError("the gripper's contact pairs allow fewer than two sliced fingers: F_123 cannot be built")
    zs, axes = [], []
    for f, s, pair in parts:
        if s.shape[0] == 0:
            continue
        # drop the trivial solution: fingers of the pair at the same point (sigma = 0)
        a_, b_ = pair
        dpair = np.linalg.norm(contour.eval(s[:, a_]) - contour.eval(s[:, b_]), axis=1)
        s = s[dpair > 1e-9 * eq.L]
        z0, ok = _initial_states(eq, s, pair)
        z0 = z0[ok]
        z, err = eq.solve_fixed(z0, 4 + f)
        keep = (err < _RES_TOL) & eq.valid(z)
        # the slice coordinate must still be the grid value (it is held fixed; guard against NaN)
        keep &= z[:, 4 + f] == z0[:, 4 + f]
        zs.append(eq.normalise(z[keep]))
        axes.append(np.full(int(keep.sum()), f))
        log.debug("slice %d: %d candidates, %d polished and valid", f, z0.shape[0], int(keep.sum()))
    if not zs:
        return eq, _Plist(np.zeros((0, 7)), np.zeros((0, 7)), np.zeros(0, int), sliced, N)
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
        tree = cKDTree(z[:, 4:7], boxsize=n)
        pairs = tree.query_pairs(_DEDUP_TOL, p=np.inf, output_type="ndarray")
        if pairs.size:
            drop = np.zeros(z.shape[0], bool)
            drop[np.maximum(pairs[:, 0], pairs[:, 1])] = True
            z, axis, tau = z[~drop], axis[~drop], tau[~drop]
    return eq, _Plist(z, tau, axis, sliced, N)


def three_finger_points(contour: Contour, gripper: Gripper, samples_per_span: int = DEFAULT_SAMPLES_PER_SPAN
                        ) -> np.ndarray:
    """PLIST of the paper's Figure 3: (m, 3) points (s_0, s_1, s_2) of F_123 where one finger's parameter is a
    grid value i + t/N (N = samples_per_span), each with all three fingers on the curve to 1e-9 m (in practice
    ~1e-15 m). Parameters in [0, n); sorted by sliced finger, then lexicographically. Tangential touches of a
    grid plane (no crossing) are left out."""
    _check_inputs(contour, gripper, samples_per_span)
    _, pl = _compute_plist(contour, gripper, int(samples_per_span))
    return pl.z[:, 4:7].copy()


# ====================================================================== linking (cube construction)
class _Tracer:
    """Predictor-corrector continuation along F_123 from PLIST points to the next PLIST point (vectorised).

    The next PLIST point along the oriented curve is the exit of the start's cube (every crossing of a grid
    plane is a PLIST point), so a trace ends when it arrives at a PLIST point: before each step, the PLIST
    points within reach of it (ahead, same orientation) are tried by a corrector onto their hyperplane
    (normal to their tangent); converging onto one is arriving there. This does not depend on detecting the
    cube's faces, so a curve that leaves the cube and comes back between two steps (a near-tangent excursion
    through a face) or a root the PLIST missed does not break the chain: the trace simply goes on to the
    next PLIST point it meets (at most one cube beyond its own)."""

    def __init__(self, eq: _Equations, h: float, pl: _Plist):
        self.eq = eq
        self.h = h
        self.pl = pl
        self.sliced = np.array(pl.sliced)
        self.tree = cKDTree(pl.z[:, 4:7], boxsize=eq.n) if pl.z.shape[0] else None

    def _arrivals(self, z: np.ndarray, t: np.ndarray, ds: np.ndarray, start: np.ndarray,
                  direction: np.ndarray) -> np.ndarray:
        """For traces at z (k, 7) with tangents t (oriented along each trace) and next step ds: the PLIST
        point each arrives at within that step (the nearest ahead on its curve), else -1."""
        eq, pl, n = self.eq, self.pl, self.eq.n
        k = z.shape[0]
        out = np.full(k, -1, np.int64)
        if self.tree is None or k == 0:
            return out
        kq = min(6, pl.z.shape[0])
        d, q = self.tree.query(_wrap(z[:, 4:7], n), k=kq, distance_upper_bound=1.3 * float(ds.max()) + 1e-12)
        d, q = d.reshape(k, kq), q.reshape(k, kq)
        r, c = np.nonzero(np.isfinite(d) & (d <= 1.3 * ds[:, None] + 1e-12))
        if r.size == 0:
            return out
        qq = q[r, c]
        keep = qq != start[r]
        r, qq = r[keep], qq[keep]
        if r.size == 0:
            return out
        zq = pl.z[qq].copy()
        zq[:, 4:7] = z[r, 4:7] + _unwrap_diff(zq[:, 4:7] - z[r, 4:7], n)
        zq[:, 2] = z[r, 2] + _unwrap_diff(zq[:, 2] - z[r, 2], 2 * np.pi)
        tq = pl.tau[qq] * direction[r, None]
        ahead = np.einsum("ij,ij->i", tq[:, 4:7], zq[:, 4:7] - z[r, 4:7])
        same = np.einsum("ij,ij->i", tq[:, 4:7], t[r, 4:7]) > 0
        keep = same & (ahead >= -1e-12)
        r, qq, zq, tq, ahead = r[keep], qq[keep], zq[keep], tq[keep], ahead[keep]
        if r.size == 0:
            return out
        zc, err = eq.correct(z[r], tq, zq)
        hit = (err < _RES_TOL) & (np.abs(zc[:, 4:7] - zq[:, 4:7]).max(axis=1) < _ARRIVE_TOL)
        r, qq, ahead = r[hit], qq[hit], ahead[hit]
        order = np.lexsort((ahead, r))  # per trace the nearest ahead first
        r, qq = r[order], qq[order]
        first = np.r_[True, r[1:] != r[:-1]] if r.size else np.zeros(0, bool)
        out[r[first]] = qq[first]
        return out

    def run(self, start: np.ndarray, lo: np.ndarray, max_steps: int, direction: np.ndarray | None = None,
            record: bool = False):
        """Trace from PLIST points ``start`` (m,) along the oriented tangent times ``direction`` (default
        +1) to the next PLIST point. ``lo`` (m, len(sliced)): the start cube's lower corner (unwrapped); a
        trace that leaves the cube grown by one cube on every side without meeting a PLIST point is
        abandoned. Returns (next PLIST point or -1, status (m,): 1 arrived, 0 ended (sigma -> 0, invalid)
        or lost, -1 left the region) and, with ``record``, the states passed on the way (lists of (7,))."""
        eq, h = self.eq, self.h
        m = start.size
        direction = np.ones(m) if direction is None else np.asarray(direction, float)
        z = self.pl.z[start].copy()
        t = self.pl.tau[start] * direction[:, None]
        ds = np.full(m, h / 8)
        nxt = np.full(m, -1, np.int64)
        status = np.zeros(m, int)
        active = np.ones(m, bool)
        log_i: list[np.ndarray] = []
        log_z: list[np.ndarray] = []
        sl = 4 + self.sliced
        for _ in range(max_steps):
            idx = np.nonzero(active)[0]
            if idx.size == 0:
                break
            arr = self._arrivals(z[idx], t[idx], ds[idx], start[idx], direction[idx])
            got = arr >= 0
            nxt[idx[got]] = arr[got]
            status[idx[got]] = 1
            active[idx[got]] = False
            idx = idx[~got]
            if idx.size == 0:
                break
            zn, good, tn = eq.step(z[idx], ds[idx], direction[idx], t[idx])
            # failed corrector, too sharp a turn, or no configuration there (sigma <= 0): halve the step;
            # below h/1e5 the curve ends here (an arc reaching sigma = 0) or is lost
            fail = idx[~good]
            ds[fail] *= 0.5
            active[fail[ds[fail] < h * 1e-5]] = False
            gi = idx[good]
            if gi.size == 0:
                continue
            z[gi] = zn[good]
            t[gi] = tn[good]
            if record:
                log_i.append(gi)
                log_z.append(z[gi])
            ds[gi] = np.minimum(ds[gi] * 1.5, h / 8)
            rel = z[gi][:, sl] - lo[gi]
            away = ((rel < -h) | (rel > 2 * h)).any(axis=1)
            status[gi[away]] = -1
            active[gi[away]] = False
        if not record:
            return nxt, status
        paths: list[list[np.ndarray]] = [[] for _ in range(m)]
        if log_i:
            ii = np.concatenate(log_i)
            zz = np.concatenate(log_z)
            order = np.argsort(ii, kind="stable")
            ii, zz = ii[order], zz[order]
            cuts = np.searchsorted(ii, np.arange(m + 1))
            paths = [list(zz[cuts[k]:cuts[k + 1]]) for k in range(m)]
        return nxt, status, paths


def _cube_keys(pl: _Plist, n: int):
    """Entry and exit cube keys (int64) of every PLIST point: per sliced coordinate the cube index, which for a
    coordinate on a grid plane is the cube on the side the oriented tangent points to (entry) or from (exit)."""
    N = pl.N
    M = n * N
    s = pl.z[:, 4:7]
    m = s.shape[0]
    k_in = np.zeros(m, np.int64)
    k_out = np.zeros(m, np.int64)
    base = 1
    for g in pl.sliced:
        x = s[:, g] * N
        r = np.rint(x)
        on = np.abs(x - r) < _GRID_TOL
        mi = r.astype(np.int64) % M
        fl = np.floor(x).astype(np.int64) % M
        up = pl.tau[:, 4 + g] > 0
        ein = np.where(on, np.where(up, mi, mi - 1) % M, fl)
        eout = np.where(on, np.where(up, mi - 1, mi) % M, fl)
        k_in += ein * base
        k_out += eout * base
        base *= M
    return k_in, k_out


def _decode(key: np.ndarray, pl: _Plist, n: int) -> np.ndarray:
    M = n * pl.N
    out = np.zeros((key.size, len(pl.sliced)), np.int64)
    k = key.copy()
    for a in range(len(pl.sliced)):
        out[:, a] = k % M
        k //= M
    return out


def _link(eq: _Equations, pl: _Plist) -> tuple[np.ndarray, dict[int, list]]:
    """next[p] = the PLIST point that follows p along the oriented curve, -1 where the curve ends; and for
    the points whose trace ended without meeting a PLIST point, the states it passed."""
    n = eq.n
    m = pl.z.shape[0]
    nxt = np.full(m, -1, np.int64)
    ends: dict[int, list] = {}
    if m == 0:
        return nxt, ends
    h = 1.0 / pl.N
    k_in, k_out = _cube_keys(pl, n)
    keys, inv = np.unique(np.concatenate([k_in, k_out]), return_inverse=True)
    inv_in, inv_out = inv[:m], inv[m:]
    cin = np.bincount(inv_in, minlength=keys.size)
    cout = np.bincount(inv_out, minlength=keys.size)
    entry_of = np.full(keys.size, -1, np.int64)
    exit_of = np.full(keys.size, -1, np.int64)
    entry_of[inv_in] = np.arange(m)
    exit_of[inv_out] = np.arange(m)
    # cubes where sigma may reach 0 (an arc may end and another begin inside): trace them
    diag = h * math.sqrt(len(pl.sliced)) * (1.0 if len(pl.sliced) == 3 else 4.0)
    risky_pt = pl.z[:, 3] - 2.0 * np.abs(pl.tau[:, 3]) * diag < 0
    risky = np.zeros(keys.size, bool)
    risky[inv_in[risky_pt]] = True
    risky[inv_out[risky_pt]] = True
    regular = (cin == 1) & (cout == 1) & ~risky
    nxt[entry_of[regular]] = exit_of[regular]
    irregular = ~regular & (cin > 0)
    if not np.any(irregular):
        return nxt, ends
    starts = np.nonzero(irregular[inv_in])[0]
    cube = inv_in[starts]
    log.debug("tracing %d entries through %d irregular cubes", starts.size, int(irregular.sum()))
    corner = _decode(keys[cube], pl, n) / pl.N  # (e, len(sliced)) in [0, n)
    sl = 4 + np.array(pl.sliced)
    s0 = pl.z[starts][:, sl]
    rel = _unwrap_diff(s0 - corner, n)
    lo = s0 - rel
    tracer = _Tracer(eq, h, pl)
    max_steps = 96 if len(pl.sliced) == 3 else 800
    found, status, paths = tracer.run(starts, lo, max_steps, record=True)
    taken = set(int(x) for x in nxt[nxt >= 0])
    for e, st, q, path in zip(starts, status, found, paths):
        if st == -1:
            log.warning("F_123 trace from PLIST point %d left the cubes around its own without meeting a PLIST "
                        "point", int(e))
        if st != 1:
            ends[int(e)] = path
            continue
        if int(q) in taken:
            log.warning("F_123 linking conflict at PLIST point %d: kept the first link", int(q))
            continue
        nxt[e] = q
        taken.add(int(q))
    return nxt, ends


def _subdivide(eq: _Equations, zs: list[np.ndarray], closed: list[bool], h: float) -> list[np.ndarray]:
    """Insert curve points (continuation, step h/2) into links that move more than h in some contact
    parameter (the thumb's parameter between the squares of a fixed-pair gripper), so that consecutive
    chain points are within one cube in every parameter. All chains at once."""
    which, za, zb = [], [], []
    for ci, (z, cl) in enumerate(zip(zs, closed)):
        m = z.shape[0]
        if m < 2:
            continue
        A = np.arange(m if cl else m - 1)
        B = (A + 1) % m
        far = np.nonzero(np.abs(_unwrap_diff(z[B, 4:7] - z[A, 4:7], eq.n)).max(axis=1) > h * (1 + 1e-9))[0]
        which.extend((ci, int(a)) for a in far)
        za.append(z[A[far]])
        zb.append(z[B[far]])
    if not which:
        return zs
    paths, reached = _walk(eq, np.concatenate(za), np.concatenate(zb), np.ones(len(which)), 0.5 * h)
    if not np.all(reached):
        log.debug("%d long F_123 links could not be subdivided", int((~reached).sum()))
    extra: dict[int, dict[int, list]] = {}
    for (ci, a), p, ok in zip(which, paths, reached):
        if ok and p:
            extra.setdefault(ci, {})[a] = p
    out = []
    for ci, z in enumerate(zs):
        if ci not in extra:
            out.append(z)
            continue
        parts = []
        for a in range(z.shape[0]):
            parts.append(z[a:a + 1])
            if a in extra[ci]:
                parts.append(np.stack(extra[ci][a]))
        out.append(eq.normalise(np.concatenate(parts)))
    return out


def _chains_from_links(nxt: np.ndarray) -> list[tuple[np.ndarray, bool]]:
    m = nxt.size
    prev = np.full(m, -1, np.int64)
    has = nxt >= 0
    prev[nxt[has]] = np.nonzero(has)[0]
    seen = np.zeros(m, bool)

    def walk(p):
        """Follow nxt from p until an end or an already-visited point; returns (path, last q)."""
        path, q = [], p
        while q >= 0 and not seen[q]:
            seen[q] = True
            path.append(q)
            q = nxt[q]
        return np.array(path), q

    out = []
    for p in range(m):  # arcs, from their first point
        if prev[p] < 0 and not seen[p]:
            out.append((walk(p)[0], False))
    for p in range(m):  # loops, from their lowest-index point
        if not seen[p]:
            path, q = walk(p)
            out.append((path, q == p))
    out.sort(key=lambda c: int(c[0].min()))
    return out


def _thin(path: list[np.ndarray], h: float, n: int) -> list[np.ndarray]:
    """Every state of a trace at least h/2 (in the contact parameters) after the last kept one, and the last."""
    if not path:
        return []
    out = [path[0]]
    for z in path[1:-1]:
        if np.abs(_unwrap_diff(z[4:7] - out[-1][4:7], n)).max() >= 0.5 * h:
            out.append(z)
    if len(path) > 1:
        out.append(path[-1])
    return out


def _extend_arcs(eq: _Equations, pl: _Plist, nxt: np.ndarray, ends: dict[int, list]):
    """Complete the arcs of the linked PLIST along the curve: after the last point of every open chain the
    states its trace passed in the linking (``ends``), and before the first point a trace backwards. A
    backward trace that arrives at the last point of another open chain joins them (a link the cubes
    missed); otherwise the states passed on the way to the end of the arc (sigma -> 0, where no PLIST point
    lies: e.g. a parallel-jaw arc moving only in the thumb's parameter inside one square) extend the
    chain, so that its extrema there are not lost. Returns (links as (PLIST path, closed), chain states)."""
    n = eq.n
    h = 1.0 / pl.N
    links = _chains_from_links(nxt)
    arcs = [path for path, closed in links if not closed and path.size]
    if not arcs:
        return links, [pl.z[path] for path, _ in links]
    nxt = nxt.copy()
    _, k_out = _cube_keys(pl, n)
    sl = 4 + np.array(pl.sliced)
    max_steps = 96 if len(pl.sliced) == 3 else 800
    tracer = _Tracer(eq, h, pl)

    def corner_lo(pts, keys):
        corner = _decode(keys, pl, n) / pl.N
        s0 = pl.z[pts][:, sl]
        return s0 - _unwrap_diff(s0 - corner, n)

    heads = np.array([a[0] for a in arcs])
    tails = np.array([a[-1] for a in arcs])
    is_tail = {int(p): i for i, p in enumerate(tails)}
    link_path: dict[int, list] = {}   # extra states on the link p -> nxt[p]
    tail_ext = {int(p): _thin(ends[int(p)], h, n) for p in tails if int(p) in ends}
    head_ext: dict[int, list] = {}
    joined_head: set = set()
    rest = np.array([p for p in heads if int(p) not in joined_head], dtype=np.int64)
    if rest.size:
        bq, bst, bpaths = tracer.run(rest, corner_lo(rest, k_out[rest]), max_steps, -np.ones(rest.size), record=True)
        for p, q, st, path in zip(rest, bq, bst, bpaths):
            p, q = int(p), int(q)
            if st == 1 and q in is_tail and nxt[q] < 0:
                nxt[q] = p
                link_path[q] = path[::-1]
                tail_ext.pop(q, None)
            elif st != 1:
                head_ext[p] = _thin(path, h, n)[::-1]
    if link_path:
        log.debug("%d F_123 arcs joined by tracing on from their ends", len(link_path))
        links = _chains_from_links(nxt)
    zs = []
    for path, closed in links:
        parts = []
        if not closed and int(path[0]) in head_ext and head_ext[int(path[0])]:
            parts.append(np.stack(head_ext[int(path[0])]))
        for a, p in enumerate(path):
            parts.append(pl.z[p:p + 1])
            lp = link_path.get(int(p))
            if lp and (closed or a + 1 < path.size):
                parts.append(np.stack(_thin(lp, h, n)))
        if not closed and int(path[-1]) in tail_ext and tail_ext[int(path[-1])]:
            parts.append(np.stack(tail_ext[int(path[-1])]))
        zs.append(eq.normalise(np.concatenate(parts)))
    return links, zs


def three_finger_stratum(contour: Contour, gripper: Gripper, samples_per_span: int = DEFAULT_SAMPLES_PER_SPAN
                         ) -> list[ContactChain]:
    """F_123 as chains (one per connected component: closed loops and arcs), linked by the cube construction
    of Figure 3 (each PLIST point lies on a face shared by two cubes of side 1/N in the periodic (s_0, s_1,
    s_2) space; points sharing a cube are joined; for a fixed-pair gripper squares in the pair's
    parameters, and links longer than 1/N in the thumb's parameter subdivided by continuation). Points follow
    the curve's orientation; s in [0, n), poses (x, y, theta) with theta in
    [0, 2 pi), sigma > 0 (m). Only valid configurations; sigma may exceed sigma_max (callers filter).
    Relabelled copies of one physical configuration (equilateral gripper) are all present."""
    _check_inputs(contour, gripper, samples_per_span)
    eq, pl = _compute_plist(contour, gripper, int(samples_per_span))
    nxt, ends = _link(eq, pl)
    links, zs = _extend_arcs(eq, pl, nxt, ends)
    zs = _subdivide(eq, zs, [bool(c) for _, c in links], 1.0 / pl.N)
    chains = [ContactChain(s=z[:, 4:7].copy(), sigma=z[:, 3].copy(), poses=z[:, :3].copy(), closed=bool(closed))
              for z, (_, closed) in zip(zs, links)]
    log.info("F_123: %d PLIST points, %d chains (%d closed)", pl.z.shape[0], len(chains),
             sum(c.closed for c in chains))
    return chains


# ====================================================================== critical points
def _chain_states(chain: ContactChain) -> np.ndarray:
    return np.concatenate([np.asarray(chain.poses, float), np.asarray(chain.sigma, float)[:, None],
                           np.asarray(chain.s, float)], axis=1)


def _runs(mask: np.ndarray, closed: bool) -> list[tuple[int, int]]:
    """Maximal runs of True in mask as (start, length); a run may wrap around when closed."""
    m = mask.size
    if m == 0 or not mask.any():
        return []
    if mask.all():
        return [(0, m)]
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    starts = np.nonzero(edges == 1)[0]
    ends = np.nonzero(edges == -1)[0]
    runs = [[int(a), int(b - a)] for a, b in zip(starts, ends)]
    if closed and len(runs) > 1 and runs[0][0] == 0 and runs[-1][0] + runs[-1][1] == m:
        last = runs.pop()
        runs[0] = [last[0], last[1] + runs[0][1]]
    return [tuple(r) for r in runs]


@dataclass
class _Candidates:
    """Intervals of chains to refine: start state za, increment dz to the next chain point, the monotone
    parameter column, d sigma / d lambda at both ends and the bracket kind."""

    chain: list
    pos: list
    dpos: list
    za: list
    dz: list
    col: list
    ga: list
    gb: list
    kind: list  # "single" (one sign change), "double" (two extrema inside), "point" (extremum at za)

    @classmethod
    def empty(cls):
        return cls([], [], [], [], [], [], [], [], [])

    def add(self, chain, pos, dpos, za, dz, col, ga, gb, kind):
        for lst, v in zip((self.chain, self.pos, self.dpos, self.za, self.dz, self.col, self.ga, self.gb,
                           self.kind), (chain, pos, dpos, za, dz, col, ga, gb, kind)):
            lst.append(v)


def _walk(eq: _Equations, za: np.ndarray, zb: np.ndarray, direction: np.ndarray, step: float,
          max_steps: int = 4000) -> tuple[list[list[np.ndarray]], np.ndarray]:
    """Continuation from each za along the tangent times ``direction`` until zb is reached (within 1.5
    steps in every contact parameter). Returns the intermediate states of each walk and whether it
    arrived."""
    n = eq.n
    K = za.shape[0]
    z = za.copy()
    ds = np.full(K, step)
    paths: list[list[np.ndarray]] = [[] for _ in range(K)]
    active = np.ones(K, bool)
    reached = np.zeros(K, bool)
    t = eq.tangent(z) * direction[:, None]
    for _ in range(max_steps):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        near = np.abs(_unwrap_diff(zb[idx, 4:7] - z[idx, 4:7], n)).max(axis=1) <= 1.5 * ds[idx]
        reached[idx[near]] = True
        active[idx[near]] = False
        idx = idx[~near]
        if idx.size == 0:
            break
        zn, good, tn = eq.step(z[idx], ds[idx], direction[idx], t[idx])
        fail = idx[~good]
        ds[fail] *= 0.5
        active[fail[ds[fail] < step * 1e-4]] = False
        for r, k in enumerate(idx):
            if good[r]:
                z[k] = zn[r]
                t[k] = tn[r]
                paths[k].append(zn[r].copy())
        ds[idx[good]] = np.minimum(ds[idx[good]] * 1.5, step)
    return paths, reached


def _densify(eq: _Equations, z: np.ndarray, tau: np.ndarray, o: float, closed: bool, step: float = 1 / 64):
    """Insert intermediate curve points into chain intervals along which no contact parameter is monotone
    (the curve turns back inside a cube or square, e.g. at a fold of a parallel-jaw sheet), so that every
    interval can be refined in a monotone parameter. Returns (states, oriented tangents, chain positions)."""
    n = eq.n
    m = z.shape[0]
    npairs = m if closed else m - 1
    A = np.arange(npairs)
    B = (A + 1) % m
    dS = _unwrap_diff(z[B, 4:7] - z[A, 4:7], n)
    sA, sB, sD = np.sign(tau[A, 4:7]), np.sign(tau[B, 4:7]), np.sign(dS)
    mono = ((sD != 0) & (sA == sD) & (sB == sD)).any(axis=1)
    bad = np.nonzero(~mono)[0]
    pos = np.arange(m, dtype=float)
    if bad.size == 0:
        return z, tau, pos
    paths, reached = _walk(eq, z[A[bad]], z[B[bad]], np.full(bad.size, o), step)
    if not np.all(reached):
        log.debug("%d chain intervals could not be densified", int((~reached).sum()))
    extra = {int(a): p for a, p, ok in zip(bad, paths, reached) if ok and p}
    zs, ps = [], []
    for a in range(m):
        zs.append(z[a:a + 1])
        ps.append(pos[a:a + 1])
        if a in extra:
            q = np.stack(extra[a])
            zs.append(q)
            ps.append(a + np.arange(1, q.shape[0] + 1) / (q.shape[0] + 1))
    zn = np.concatenate(zs)
    posn = np.concatenate(ps)
    new = np.ones(zn.shape[0], bool)
    new[np.searchsorted(posn, pos)] = False
    taun = np.empty_like(zn)
    taun[~new] = tau
    if new.any():
        taun[new] = eq.tangent(zn[new]) * o
    return zn, taun, posn


def _monotone_column(dz: np.ndarray, ta: np.ndarray, tb: np.ndarray) -> int:
    """The contact parameter (0..2) that changes most over an interval and moves monotonically across it
    (chain-oriented tangents ta, tb at its ends agree in sign with the change)."""
    for c in np.argsort(-np.abs(dz[4:7]), kind="stable"):
        if dz[4 + c] != 0 and np.sign(ta[4 + c]) == np.sign(dz[4 + c]) == np.sign(tb[4 + c]):
            return int(c)
    return int(np.argmax(np.abs(dz[4:7])))


def three_finger_critical_points(contour: Contour, gripper: Gripper, chains) -> list[CriticalPoint]:
    """Local minima (index 0) and maxima (index 1) of sigma along every chain of F_123, refined so that the
    three fingers are on the curve (~1e-15 m) and d sigma / d(parameter) = 0 along the stratum (to ~1e-13
    relative), with the KKT multipliers of :func:`planner.equilibrium.contact_multipliers` (equilibrium:
    all three > MULTIPLIER_TOL). ``hessian_eigs`` = (d2 sigma / d c2,) in m per parameter^2, c the contact
    parameter the extremum was refined in (monotone along the chain there); ``chain``/``chain_position`` =
    chain index and k + fraction between chain points k and k+1. A stretch of a chain where sigma is
    numerically constant (a continuous family) gives one ``degenerate`` critical point (index 0 for a
    plateau below its neighbours or a constant chain, 1 above). Only sigma <= gripper.sigma_max; sorted by
    sigma."""
    _check_inputs(contour, gripper)
    eq = _Equations(contour, gripper)
    n = eq.n
    flat_tol = 1e-9 * eq.L
    cand = _Candidates.empty()
    out: list[CriticalPoint] = []
    flat_states = []
    for ci, ch in enumerate(chains):
        z = _chain_states(ch)
        m = z.shape[0]
        if m < 2:
            continue
        closed = bool(ch.closed)
        tau = eq.tangent(z)
        fwd = np.empty((m, 3))
        fwd[:-1] = _unwrap_diff(z[1:, 4:7] - z[:-1, 4:7], n)
        fwd[-1] = _unwrap_diff(z[0, 4:7] - z[-1, 4:7], n) if closed else fwd[-2]
        # the chain's direction relative to the tangent field (chains from three_finger_stratum follow it)
        o = 1.0 if np.einsum("ij,ij->", tau[:, 4:7], fwd) >= 0 else -1.0
        tau = tau * o
        m0 = m
        z, tau, pos = _densify(eq, z, tau, o, closed)
        m = z.shape[0]
        d = tau[:, 3]  # d sigma / d l along the chain (m per unit parameter)
        sig = z[:, 3]
        sgn = np.where(np.abs(d) < flat_tol, 0, np.sign(d)).astype(int)
        pos_next = np.r_[pos[1:], pos[0] + m0]  # chain position of the following point

        def nb(k):
            return k % m if closed or 0 <= k < m else None

        # numerically flat stretches: one degenerate critical point each; isolated zeros: exact extrema
        for start, length in _runs(sgn == 0, closed):
            ids = (start + np.arange(length)) % m
            b_, a_ = nb(start - 1), nb(start + length)
            if length == 1:
                if b_ is None or a_ is None or sgn[b_] == 0 or sgn[a_] == 0 or sgn[b_] == sgn[a_]:
                    continue
                k = int(ids[0])
                nxt = a_
                dzk = z[nxt] - z[k]
                dzk[2] = _unwrap_diff(dzk[2], 2 * np.pi)
                dzk[4:7] = _unwrap_diff(dzk[4:7], n)
                col = _monotone_column(dzk, tau[k], tau[nxt])
                cand.add(ci, float(pos[k]), 0.0, z[k], dzk, col, 0.0, 0.0,
                         "point" if sgn[b_] < 0 else "point-max")
                continue
            srun = sig[ids]
            if np.ptp(srun) > flat_tol * max(1, length):
                continue
            mid = int(ids[length // 2])
            if length >= m:
                index = 0
            elif b_ is None or a_ is None:
                continue
            else:
                db, da = sig[b_] - srun.mean(), sig[a_] - srun.mean()
                if db > 0 and da > 0:
                    index = 0
                elif db < 0 and da < 0:
                    index = 1
                else:
                    continue
            flat_states.append((z[mid], index, ci, float(pos[mid])))
        npairs = m if closed else m - 1
        A = np.arange(npairs)
        B = (A + 1) % m
        ok = (sgn[A] != 0) & (sgn[B] != 0)
        single = ok & (sgn[A] != sgn[B])
        same = ok & (sgn[A] == sgn[B])
        dsig = sig[B] - sig[A]
        double = same & (dsig * sgn[A] < 0)
        # two extrema inside an interval whose end data look monotone: the cubic Hermite model of sigma
        # (end values and slopes, l = parameter distance) has two stationary points in (0, 1)
        ell = np.abs(_unwrap_diff(z[B, 4:7] - z[A, 4:7], n)).max(axis=1)
        g0, g1 = d[A] * ell, d[B] * ell
        qa, qb, qc = 3 * g0 + 3 * g1 - 6 * dsig, 6 * dsig - 4 * g0 - 2 * g1, g0
        disc = qb * qb - 4 * qa * qc
        with np.errstate(divide="ignore", invalid="ignore"):
            vtx = -qb / (2 * qa)
        hermite = same & ~double & (disc > 0) & (vtx > 0) & (vtx < 1) & (qa * qc > 0)
        for a in np.nonzero(single | double | hermite)[0]:
            b = int(B[a])
            dz = z[b] - z[a]
            dz[2] = _unwrap_diff(dz[2], 2 * np.pi)
            dz[4:7] = _unwrap_diff(dz[4:7], n)
            col = _monotone_column(dz, tau[a], tau[b])
            # d sigma / d lambda = (tau_sigma / tau_c) dz_c at both ends
            ga = tau[a, 3] / tau[a, 4 + col] * dz[4 + col]
            gb = tau[b, 3] / tau[b, 4 + col] * dz[4 + col]
            cand.add(ci, float(pos[a]), float(pos_next[a] - pos[a]), z[a], dz, col, ga, gb,
                     "single" if single[a] else "double")
    if flat_states:
        for (zz, index, ci, pos) in flat_states:
            out.append(_cp_from_state(eq, zz, index, 0.0, True, ci, pos))
    if cand.chain:
        out.extend(_refine(eq, cand))
    out = [c for c in out if c.sigma <= gripper.sigma_max]
    # sorted by sigma; relabelled copies (equal sigma to rounding) in chain order
    out.sort(key=lambda c: (round(c.sigma, 12), c.chain, c.chain_position))
    return out


def _cp_from_state(eq: _Equations, z: np.ndarray, index: int, h2: float, degenerate: bool, chain: int,
                   position: float) -> CriticalPoint:
    z = eq.normalise(z[None])[0]
    pose = z[:3]
    s = z[4:7]
    mu, _res = contact_multipliers(eq.contour, eq.gripper, pose, z[3], (0, 1, 2), s)
    return CriticalPoint(kind=THREE_FINGER, fingers=(0, 1, 2), contacts=tuple(float(x) for x in s),
                         pose=tuple(float(x) for x in pose), sigma=float(z[3]), index=int(index),
                         multipliers=tuple(float(x) for x in mu),
                         is_equilibrium=bool(np.all(mu > MULTIPLIER_TOL)),
                         hessian_eigs=(float(h2),), degenerate=bool(degenerate), chain=int(chain),
                         chain_position=float(position))


def _refine(eq: _Equations, cand: _Candidates) -> list[CriticalPoint]:
    """Root of d sigma / d lambda on each candidate interval (lambda in [0, 1] along the monotone parameter
    c = c_a + lambda dc; the other five unknowns by Newton, warm-started), vectorised over intervals."""
    chain_id = np.array(cand.chain)
    pos0 = np.array(cand.pos)
    dpos = np.array(cand.dpos)
    za = np.stack(cand.za)
    dz = np.stack(cand.dz)
    col = np.array(cand.col) + 4
    kind = np.array(cand.kind)
    K = za.shape[0]
    dc = dz[np.arange(K), col]

    def evaluate(lam, k, zwarm):
        """State on the curve at lambda (warm-started Newton; where that fails, Newton from the linear
        interpolation of the interval's ends), its residual and d sigma / d lambda."""
        rows = np.arange(k.size)
        z0 = zwarm.copy()
        z0[rows, col[k]] = za[k, col[k]] + lam * dc[k]
        z, err, slope = eq.solve_fixed_slope(z0, col[k])
        bad = ~(err < _RES_TOL)
        if np.any(bad):
            kb = k[bad]
            zi = za[kb] + lam[bad, None] * dz[kb]
            zi, _ = eq.solve_fixed(zi, col[kb])
            z[bad], err[bad], slope[bad] = eq.solve_fixed_slope(zi, col[kb], iters=1)
        return z, err, slope * dc[k]

    # brackets (interval k, lambda_lo, lambda_hi, g_lo, g_hi, warm state)
    bk, blo, bhi, glo, ghi = [], [], [], [], []
    sing = np.nonzero(kind == "single")[0]
    bk.extend(sing.tolist())
    blo.extend([0.0] * sing.size)
    bhi.extend([1.0] * sing.size)
    glo.extend(np.asarray(cand.ga)[sing].tolist())
    ghi.extend(np.asarray(cand.gb)[sing].tolist())
    dbl = np.nonzero(kind == "double")[0]
    if dbl.size:
        lam_s = np.linspace(0.0, 1.0, 17)
        kk = np.repeat(dbl, lam_s.size)
        ll = np.tile(lam_s, dbl.size)
        z0 = za[kk] + ll[:, None] * dz[kk]
        zi, erri = eq.solve_fixed(z0, col[kk])
        _, _, gs = evaluate(ll, kk, zi)
        gs = np.where(erri < _RES_TOL, gs, np.nan).reshape(dbl.size, lam_s.size)
        for r, k in enumerate(dbl):
            for q in range(lam_s.size - 1):
                if np.isfinite(gs[r, q]) and np.isfinite(gs[r, q + 1]) and gs[r, q] * gs[r, q + 1] < 0:
                    bk.append(int(k))
                    blo.append(lam_s[q])
                    bhi.append(lam_s[q + 1])
                    glo.append(gs[r, q])
                    ghi.append(gs[r, q + 1])
    out = []
    if bk:
        bk = np.array(bk)
        lo, hi = np.array(blo), np.array(bhi)
        flo, fhi = np.array(glo), np.array(ghi)
        # warm states: Newton from the interpolated state at the bracket's middle
        zwarm = za[bk] + (0.5 * (lo + hi))[:, None] * dz[bk]
        zwarm, _ = eq.solve_fixed(zwarm, col[bk])
        state = {"z": zwarm}

        def fun(x, idx):
            z, err, g = evaluate(x, bk[idx], state["z"][idx])
            state["z"][idx] = np.where((err < _RES_TOL)[:, None], z, state["z"][idx])
            return np.where(err < _RES_TOL, g, 0.0)

        lam = _illinois(fun, lo, hi, flo, fhi, xtol=1e-12)
        z, err, _ = evaluate(lam, bk, state["z"])
        # d2 sigma / d c2 by central differences (step 1e-5 in c)
        dl = 1e-5 / np.maximum(np.abs(dc[bk]), 1e-12)
        _, _, gp = evaluate(lam + dl, bk, z)
        _, _, gm = evaluate(lam - dl, bk, z)
        h2 = (gp - gm) / (2 * dl) / dc[bk] ** 2
        for r in range(bk.size):
            k = bk[r]
            if not err[r] < _RES_TOL:
                log.warning("critical point refinement failed on chain %d near point %d", chain_id[k], int(pos0[k]))
                continue
            index = 0 if (flo[r] < 0 or fhi[r] > 0) else 1  # d sigma/d lambda from - to +: minimum
            hh = float(h2[r]) if np.isfinite(h2[r]) else 0.0
            out.append(_cp_from_state(eq, z[r], index, hh, abs(hh) < 1e-9 * eq.L, int(chain_id[k]),
                                      float(pos0[k] + lam[r] * dpos[k])))
    pts = np.nonzero(np.char.startswith(kind.astype(str), "point"))[0]
    if pts.size:
        dl = 1e-5 / np.maximum(np.abs(dc[pts]), 1e-12)
        _, _, gp = evaluate(dl, pts, za[pts])
        _, _, gm = evaluate(-dl, pts, za[pts])
        h2 = (gp - gm) / (2 * dl) / dc[pts] ** 2
        for r, k in enumerate(pts):
            index = 0 if kind[k] == "point" else 1
            hh = float(h2[r]) if np.isfinite(h2[r]) else 0.0
            out.append(_cp_from_state(eq, za[k], index, hh, abs(hh) < 1e-9 * eq.L, int(chain_id[k]),
                                      float(pos0[k])))
    return out
