"""The equations of the three-finger stratum F_123 and continuation along it (see :mod:`planner.stratum3`).

A point of F_123 is the state ``z = (x, y, theta, sigma, s_0, s_1, s_2)`` (m, m, rad, m, curve parameters;
object frame) solving the six equations ``fingers(x, y, theta, sigma) - r(s) = 0``. :class:`Equations`
evaluates them with their Jacobian, the oriented tangent, Newton with one parameter held, and one
predictor-corrector step; :func:`walk_to` continues along the curve between two states. Also the small
helpers the stratum's modules share (periodic wrapping, input checks, a vectorised bracketing root finder).
"""
from __future__ import annotations

import math

import numpy as np

from . import _stratum3_kernel as _k
from .contour import Contour
from .grippers import Gripper

__all__ = ["Equations", "walk_to", "illinois", "wrap", "unwrap_diff", "check_inputs", "RES_TOL"]

RES_TOL = 1e-11            # m: accepted finger-to-curve residual after polishing (per coordinate)
_STEP_CLIP = 0.25          # max Newton step in curve parameter
_TRIVIAL_TOL = 1e-7        # x L: contact-pair fingers closer than this are the trivial solution (sigma = 0)
_MAX_TURN = 0.5            # rad: max turn of the tangent (in (s0, s1, s2)) over one continuation step


# ====================================================================== small helpers
def wrap(s: np.ndarray, n: int) -> np.ndarray:
    """s mod n in [0, n) (np.mod can return n for tiny negative input)."""
    s = np.mod(s, n)
    return np.where(s >= n, 0.0, s)


def unwrap_diff(d: np.ndarray, period: float) -> np.ndarray:
    """Difference d mapped to [-period/2, period/2)."""
    return np.mod(d + 0.5 * period, period) - 0.5 * period


def check_inputs(contour, gripper, samples_per_span=None) -> None:
    """Raise TypeError / ValueError unless the stratum can be built: a Contour, a three-finger Gripper and
    (when given) a positive integer ``samples_per_span``."""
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


def illinois(fun, a: np.ndarray, b: np.ndarray, fa: np.ndarray, fb: np.ndarray, xtol: float = 1e-14,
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
class Equations:
    """E(z) = fingers(x, y, theta, sigma) - r(s) = 0 (6 equations), z = (x, y, theta, sigma, s0, s1, s2)."""

    def __init__(self, contour: Contour, gripper: Gripper):
        self.contour = contour
        self.gripper = gripper
        self.n = contour.n
        self.L = contour.size
        self._free = np.array([[k for k in range(7) if k != c] for c in range(7)])
        # compiled equations when the gripper places its fingers the generic way (pose + R(theta) local)
        cls = type(gripper)
        self._compiled = cls.fingers is Gripper.fingers and cls.finger_jacobian is Gripper.finger_jacobian
        self._abc = tuple(np.array(x, dtype=float) for x in contour.coefficients)  # writable: one kernel type

    def evaluate(self, z: np.ndarray, jac: bool = True):
        """E(z) (m, 6; m) and, with ``jac``, dE / dz (m, 6, 7) at states z (m, 7)."""
        if self._compiled:
            z = np.ascontiguousarray(z, dtype=float)
            sig = z[:, 3]
            L = np.ascontiguousarray(self.gripper.local_fingers(sig), dtype=float)
            Ls = np.ascontiguousarray(self.gripper.local_fingers_dsigma(sig), dtype=float) if jac else L
            E, J = _k.equations(z, L, Ls, *self._abc, self.n, jac)
            return (E, J) if jac else E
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
        globally consistent orientation of every component), scaled to unit length in (s0, s1, s2)
        (:func:`planner._stratum3_kernel.tangents`)."""
        if J is None:
            _, J = self.evaluate(z)
        return _k.tangents(np.ascontiguousarray(J, dtype=float))

    @staticmethod
    def _solve(M: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """M x = rhs row by row (compiled LU); exactly singular rows by least squares."""
        x, sing = _k.solve_rows(np.ascontiguousarray(M, dtype=float), np.ascontiguousarray(rhs, dtype=float))
        for k in np.nonzero(sing)[0]:
            x[k] = np.linalg.lstsq(M[k], rhs[k], rcond=None)[0]
        return x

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
        colc = np.ascontiguousarray(col, dtype=np.int64)
        err = np.full(m, np.inf)
        active = np.ones(m, bool)
        for _ in range(iters):
            idx = np.nonzero(active)[0]
            if idx.size == 0:
                break
            if self._compiled:
                # one compiled iteration (the same floats); the numpy path below where a row is singular
                zi = np.ascontiguousarray(z[idx])
                L = np.ascontiguousarray(self.gripper.local_fingers(zi[:, 3]), dtype=float)
                Ls = np.ascontiguousarray(self.gripper.local_fingers_dsigma(zi[:, 3]), dtype=float)
                e, conv, stepped = _k.fixed_iteration(zi, colc[idx], L, Ls, *self._abc, self.n, 1e-14 * self.L,
                                                      _STEP_CLIP)
                if stepped:
                    err[idx] = e
                    active[idx[conv]] = False
                    if conv.all():
                        break
                    z[idx] = zi
                    continue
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
        z = np.array(z, dtype=float, order="C")
        m = z.shape[0]
        col = np.broadcast_to(np.asarray(col, dtype=int), (m,))
        free = self._free[col]
        rows = np.arange(m)
        colc = np.ascontiguousarray(col, dtype=np.int64)
        for it in range(iters + 1):
            if self._compiled:
                # one compiled iteration (the same floats); the numpy path below where a row is singular
                sig = z[:, 3]
                L = np.ascontiguousarray(self.gripper.local_fingers(sig), dtype=float)
                Ls = np.ascontiguousarray(self.gripper.local_fingers_dsigma(sig), dtype=float)
                err, slope, _, sing, stepped = _k.fixed_slope_iteration(z, colc, L, Ls, *self._abc, self.n,
                                                                        it < iters, _STEP_CLIP)
                if stepped or (it == iters and not sing.any()):
                    continue
            E, J = self.evaluate(z)
            err = np.abs(E).max(axis=1)
            Jr = np.take_along_axis(J, free[:, None, :], axis=2)
            rhs = np.stack([-E, -J[rows, :, col]], axis=-1)  # (m, 6, 2)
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
        good = np.isfinite(err) & (err < RES_TOL)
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
        z[:, 4:7] = wrap(z[:, 4:7], self.n)
        return z


# ====================================================================== continuation between two states
def walk_to(eq: Equations, za: np.ndarray, zb: np.ndarray, direction: np.ndarray, step: float,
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
        near = np.abs(unwrap_diff(zb[idx, 4:7] - z[idx, 4:7], n)).max(axis=1) <= 1.5 * ds[idx]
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
