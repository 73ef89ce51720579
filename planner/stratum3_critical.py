"""The critical points of sigma on F_123 (paper, Section 4; see :mod:`planner.stratum3`): extrema along every
chain, bracketed by sign changes of d sigma / d l (or a Hermite model inside an interval), refined along
the parameter that is monotone there until d sigma / d(parameter) = 0, and classified (Morse index, KKT
multipliers of :func:`planner.equilibrium.contact_multipliers`, degeneracy). Openings in m, poses in the
object frame.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .contour import Contour
from .equilibrium import contact_multipliers_rows
from .grippers import Gripper
from .stratum3_equations import RES_TOL, Equations, check_inputs, illinois, unwrap_diff, walk_to
from .types import THREE_FINGER, ContactChain, CriticalPoint

__all__ = ["three_finger_critical_points", "MULTIPLIER_TOL"]

log = logging.getLogger("planner.stratum3")  # the stratum's one logger, as before the split (issue 12)

#: a critical point is an equilibrium grasp when every multiplier exceeds this (multipliers are O(1))
MULTIPLIER_TOL = 1e-9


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


def _densify(eq: Equations, z: np.ndarray, tau: np.ndarray, o: float, closed: bool, step: float = 1 / 64):
    """Insert intermediate curve points into chain intervals along which no contact parameter is monotone
    (the curve turns back inside a cube or square, e.g. at a fold of a parallel-jaw sheet), so that every
    interval can be refined in a monotone parameter. Returns (states, oriented tangents, chain positions)."""
    n = eq.n
    m = z.shape[0]
    npairs = m if closed else m - 1
    A = np.arange(npairs)
    B = (A + 1) % m
    dS = unwrap_diff(z[B, 4:7] - z[A, 4:7], n)
    sA, sB, sD = np.sign(tau[A, 4:7]), np.sign(tau[B, 4:7]), np.sign(dS)
    mono = ((sD != 0) & (sA == sD) & (sB == sD)).any(axis=1)
    bad = np.nonzero(~mono)[0]
    pos = np.arange(m, dtype=float)
    if bad.size == 0:
        return z, tau, pos
    paths, reached = walk_to(eq, z[A[bad]], z[B[bad]], np.full(bad.size, o), step)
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
    check_inputs(contour, gripper)
    eq = Equations(contour, gripper)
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
        fwd[:-1] = unwrap_diff(z[1:, 4:7] - z[:-1, 4:7], n)
        fwd[-1] = unwrap_diff(z[0, 4:7] - z[-1, 4:7], n) if closed else fwd[-2]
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
                dzk[2] = unwrap_diff(dzk[2], 2 * np.pi)
                dzk[4:7] = unwrap_diff(dzk[4:7], n)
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
        ell = np.abs(unwrap_diff(z[B, 4:7] - z[A, 4:7], n)).max(axis=1)
        g0, g1 = d[A] * ell, d[B] * ell
        qa, qb, qc = 3 * g0 + 3 * g1 - 6 * dsig, 6 * dsig - 4 * g0 - 2 * g1, g0
        disc = qb * qb - 4 * qa * qc
        with np.errstate(divide="ignore", invalid="ignore"):
            vtx = -qb / (2 * qa)
        hermite = same & ~double & (disc > 0) & (vtx > 0) & (vtx < 1) & (qa * qc > 0)
        for a in np.nonzero(single | double | hermite)[0]:
            b = int(B[a])
            dz = z[b] - z[a]
            dz[2] = unwrap_diff(dz[2], 2 * np.pi)
            dz[4:7] = unwrap_diff(dz[4:7], n)
            col = _monotone_column(dz, tau[a], tau[b])
            # d sigma / d lambda = (tau_sigma / tau_c) dz_c at both ends
            ga = tau[a, 3] / tau[a, 4 + col] * dz[4 + col]
            gb = tau[b, 3] / tau[b, 4 + col] * dz[4 + col]
            cand.add(ci, float(pos[a]), float(pos_next[a] - pos[a]), z[a], dz, col, ga, gb,
                     "single" if single[a] else "double")
    if flat_states:
        out.extend(_cps_from_states(eq, [(zz, index, 0.0, True, ci, pos) for (zz, index, ci, pos) in flat_states]))
    if cand.chain:
        out.extend(_refine(eq, cand))
    out = [c for c in out if c.sigma <= gripper.sigma_max]
    # sorted by sigma; relabelled copies (equal sigma to rounding) in chain order
    out.sort(key=lambda c: (round(c.sigma, 12), c.chain, c.chain_position))
    return out


def _cps_from_states(eq: Equations, items: list) -> list[CriticalPoint]:
    """The critical points at states z, one per item (z (7,), index, h2, degenerate, chain, position), with
    their KKT multipliers (:func:`planner.equilibrium.contact_multipliers_rows`: each the single call's)."""
    if not items:
        return []
    Z = eq.normalise(np.stack([it[0] for it in items]))
    mus = contact_multipliers_rows(eq.contour, eq.gripper, Z[:, :3], Z[:, 3], (0, 1, 2), Z[:, 4:7])
    out = []
    for z, (mu, _res), (_, index, h2, degenerate, chain, position) in zip(Z, mus, items):
        out.append(CriticalPoint(kind=THREE_FINGER, fingers=(0, 1, 2), contacts=tuple(float(x) for x in z[4:7]),
                                 pose=tuple(float(x) for x in z[:3]), sigma=float(z[3]), index=int(index),
                                 multipliers=tuple(float(x) for x in mu),
                                 is_equilibrium=bool(np.all(mu > MULTIPLIER_TOL)),
                                 hessian_eigs=(float(h2),), degenerate=bool(degenerate), chain=int(chain),
                                 chain_position=float(position)))
    return out


def _refine(eq: Equations, cand: _Candidates) -> list[CriticalPoint]:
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
        bad = ~(err < RES_TOL)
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
        gs = np.where(erri < RES_TOL, gs, np.nan).reshape(dbl.size, lam_s.size)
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
            state["z"][idx] = np.where((err < RES_TOL)[:, None], z, state["z"][idx])
            return np.where(err < RES_TOL, g, 0.0)

        lam = illinois(fun, lo, hi, flo, fhi, xtol=1e-12)
        z, err, _ = evaluate(lam, bk, state["z"])
        # d2 sigma / d c2 by central differences (step 1e-5 in c)
        dl = 1e-5 / np.maximum(np.abs(dc[bk]), 1e-12)
        _, _, gp = evaluate(lam + dl, bk, z)
        _, _, gm = evaluate(lam - dl, bk, z)
        h2 = (gp - gm) / (2 * dl) / dc[bk] ** 2
        items = []
        for r in range(bk.size):
            k = bk[r]
            if not err[r] < RES_TOL:
                log.warning("critical point refinement failed on chain %d near point %d", chain_id[k], int(pos0[k]))
                continue
            index = 0 if (flo[r] < 0 or fhi[r] > 0) else 1  # d sigma/d lambda from - to +: minimum
            hh = float(h2[r]) if np.isfinite(h2[r]) else 0.0
            items.append((z[r], index, hh, abs(hh) < 1e-9 * eq.L, int(chain_id[k]), float(pos0[k] + lam[r] * dpos[k])))
        out.extend(_cps_from_states(eq, items))
    pts = np.nonzero(np.char.startswith(kind.astype(str), "point"))[0]
    if pts.size:
        dl = 1e-5 / np.maximum(np.abs(dc[pts]), 1e-12)
        _, _, gp = evaluate(dl, pts, za[pts])
        _, _, gm = evaluate(-dl, pts, za[pts])
        h2 = (gp - gm) / (2 * dl) / dc[pts] ** 2
        items = []
        for r, k in enumerate(pts):
            index = 0 if kind[k] == "point" else 1
            hh = float(h2[r]) if np.isfinite(h2[r]) else 0.0
            items.append((za[k], index, hh, abs(hh) < 1e-9 * eq.L, int(chain_id[k]), float(pos0[k])))
        out.extend(_cps_from_states(eq, items))
    return out
