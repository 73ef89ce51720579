"""The topological check (paper, Section 5 and Figure 5): which immobilizing grasp each puncture belongs to.

From each index-1 equilibrium critical point (two-finger saddle or three-finger maximum) the planner
descends on BOTH sides with a monotone-decreasing-sigma path through free space, keeping track of
which fingers touch the object:

* the path follows the projected gradient of sigma on the current stratum (the fingers in contact
  stay on the curve; C-space metric (x, y, L theta, sigma) with L the contour size);
* when a free finger touches the object (its signed distance changes sign) the path continues on
  the stratum with that contact added;
* when a contact would have to pull (negative KKT multiplier: a false minimum of the current
  stratum), that finger breaks contact and the descent goes on in the lower stratum;
* it stops at an immobilizing grasp (all multipliers positive, no descent direction left), or when
  sigma falls below every grasp's sigma_0 (escape to the outside component, where sigma closes
  freely to zero).

The two sides' end points are merged in a union-find over grasps plus the OUTSIDE component, with the
saddles processed in increasing sigma. A saddle is grasp I's puncture when exactly one of its sides
is (already) in I's component: at that sigma, I's cage joins another component of F_c. This is the
per-grasp test of Figure 5 ("one side reaches I, the other does not") made consistent for all grasps
at once. Symmetric relabelled copies of a grasp are one node (they are the same physical grasp).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .contour import Contour
from .grippers import Gripper
from .types import TWO_FINGER, CriticalPoint, ContactChain

log = logging.getLogger(__name__)

__all__ = ["DescentResult", "descend", "assign_punctures", "OUTSIDE", "side_starts"]

OUTSIDE = -1
UNKNOWN = -2


@dataclass(frozen=True)
class DescentResult:
    """End of a descent: ``label`` is a grasp index, OUTSIDE (-1) or UNKNOWN (-2, stalled at a
    minimum that matches no known grasp); ``path`` is (m, 4) of (x, y, theta, sigma)."""

    label: int
    pose: tuple[float, float, float]
    sigma: float
    contacts: dict
    path: np.ndarray
    steps: int


class _Descender:
    """Active-set projected-gradient descent of sigma in C-space over the contact strata."""

    def __init__(self, contour: Contour, gripper: Gripper, grasps: list[CriticalPoint],
                 length_scale: float | None = None):
        self.c = contour
        self.g = gripper
        self.L = contour.size if length_scale is None else float(length_scale)
        self.Minv = np.array([1.0, 1.0, 1.0 / self.L ** 2, 1.0])  # inverse metric (x, y, L theta, sigma)
        self.grasps = grasps
        self.grasp_sigma = np.array([gp.sigma for gp in grasps]) if grasps else np.zeros(0)
        self.grasp_canon = [self._canon(np.r_[gp.pose, gp.sigma]) for gp in grasps]
        self.sigma_floor = (self.grasp_sigma.min() if grasps else np.inf)
        self.tol = 1e-6 * self.L
        a, b, c = contour.coefficients
        self._abc = [(tuple(a[i]), tuple(b[i]), tuple(c[i])) for i in range(contour.n)]
        self._fj_cache = (None, None)

    # ---------------------------------------------------------------- helpers
    def _canon(self, q):
        pose, _ = self.g.canonical_pose(q[:3])
        return np.r_[pose, q[3]]

    def _fj(self, q):
        """Finger positions (n, 2) and Jacobians d f / d(x, y, theta, sigma) (n, 2, 4) at q, with one
        rotation and the last result cached (the descent asks for the same q several times)."""
        key = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
        if self._fj_cache[0] == key:
            return self._fj_cache[1]
        c, s = np.cos(key[2]), np.sin(key[2])
        R = np.array([[c, -s], [s, c]])
        sig = np.float64(key[3])
        rel = self.g.local_fingers(sig) @ R.T
        drel = self.g.local_fingers_dsigma(sig) @ R.T
        F = rel + np.array(key[:2])
        J = np.zeros((len(rel), 2, 4))
        J[:, 0, 0] = 1.0
        J[:, 1, 1] = 1.0
        J[:, 0, 2] = -rel[:, 1]
        J[:, 1, 2] = rel[:, 0]
        J[:, :, 3] = drel
        self._fj_cache = (key, (F, J))
        return F, J

    def _curve(self, s):
        """Scalar r(s), r'(s), r''(s) and the outward normal, without numpy overhead."""
        n = self.c.n
        s = s % n
        i = min(int(s), n - 1)
        u = s - i
        a, b, c = self._abc[i]
        r = (a[0] + b[0] * u + c[0] * u * u, a[1] + b[1] * u + c[1] * u * u)
        r1 = (b[0] + 2 * c[0] * u, b[1] + 2 * c[1] * u)
        r2 = (2 * c[0], 2 * c[1])
        return r, r1, r2

    def _normal(self, s):
        _, r1, _ = self._curve(s)
        m = (r1[0] ** 2 + r1[1] ** 2) ** 0.5
        return np.array([r1[1] / m, -r1[0] / m])

    def _local_contact(self, x, s):
        """Track the closest curve parameter near s for point x; return (s, signed distance)."""
        n = self.c.n
        x0, x1 = float(x[0]), float(x[1])
        for _ in range(8):
            r, r1, r2 = self._curve(s)
            d0, d1 = r[0] - x0, r[1] - x1
            gr = d0 * r1[0] + d1 * r1[1]
            H = r1[0] ** 2 + r1[1] ** 2 + d0 * r2[0] + d1 * r2[1]
            if H <= 0:
                break
            step = max(-0.25, min(0.25, -gr / H))
            s = (s + step) % n
            if abs(step) < 1e-14:
                break
        r, r1, _ = self._curve(s)
        m = (r1[0] ** 2 + r1[1] ** 2) ** 0.5
        d = ((x0 - r[0]) * r1[1] - (x1 - r[1]) * r1[0]) / m
        return float(s), float(d)

    def _grads(self, q, active):
        J = self._fj(q)[1]
        rows = []
        for f, s in active.items():
            rows.append(self._normal(s) @ J[f])
        return np.array(rows).reshape(len(active), 4)

    def _direction(self, q, active):
        """Projected steepest-descent direction of sigma with the active contacts kept, releasing
        contacts whose multiplier is negative. Returns (v, mu, active)."""
        active = dict(active)
        e = np.array([0.0, 0.0, 0.0, 1.0])
        while True:
            if not active:
                return -self.Minv * e, np.zeros(0), active
            G = self._grads(q, active)
            GM = G * self.Minv
            A = GM @ G.T
            b = GM @ e
            mu = np.linalg.lstsq(A, b, rcond=None)[0]
            keys = list(active)
            if np.any(mu < -1e-12 * max(1.0, np.abs(mu).max())):
                k = keys[int(np.argmin(mu))]
                del active[k]
                continue
            v = -self.Minv * (e - G.T @ mu)
            return v, mu, active

    def _project(self, q, active, iters=8):
        """Restore the active contacts (signed distance 0) by Gauss-Newton in the metric."""
        q = q.copy()
        active = dict(active)
        for _ in range(iters):
            F = self._fj(q)[0]
            d = np.zeros(len(active))
            for a, (f, s) in enumerate(list(active.items())):
                s2, dd = self._local_contact(F[f], s)
                active[f] = s2
                d[a] = dd
            if np.all(np.abs(d) < 1e-12 * self.L):
                break
            G = self._grads(q, active)
            GM = G * self.Minv
            dq = -GM.T @ np.linalg.lstsq(GM @ G.T, d, rcond=None)[0]
            q = q + dq
        return q, active

    def _free_distances(self, q, active):
        F = self._fj(q)[0]
        free = [k for k in range(self.g.n_fingers) if k not in active]
        if not free:
            return free, np.zeros(0), np.zeros(0)
        d, s = self.c.signed_distance(F[free])
        return free, d, s

    def _near_grasp(self, q):
        """A grasp whose small sublevel neighbourhood contains q (sigma within 1e-4 L above sigma_0 and
        within 0.01 L in the metric): the descent can only end there. None otherwise."""
        if not len(self.grasp_sigma):
            return None
        cand = np.nonzero((q[3] >= self.grasp_sigma - 1e-9 * self.L) & (q[3] < self.grasp_sigma + 1e-4 * self.L))[0]
        if not len(cand):
            return None
        cq = self._canon(q)
        for k in cand:
            gq = self.grasp_canon[k]
            dth = (cq[2] - gq[2] + np.pi) % (2 * np.pi) - np.pi
            if np.linalg.norm([cq[0] - gq[0], cq[1] - gq[1], self.L * dth]) < 0.01 * self.L:
                return int(k)
        return None

    def _match(self, q):
        """Index of the known grasp at configuration q (canonicalised), or UNKNOWN."""
        cq = self._canon(q)
        best, bd = UNKNOWN, np.inf
        for k, gq in enumerate(self.grasp_canon):
            dth = (cq[2] - gq[2] + np.pi) % (2 * np.pi) - np.pi
            dist = np.linalg.norm([cq[0] - gq[0], cq[1] - gq[1], self.L * dth, 4 * (cq[3] - gq[3])])
            if dist < bd:
                best, bd = k, dist
        if best != UNKNOWN and bd < 0.02 * self.L:
            return best
        return UNKNOWN

    # ---------------------------------------------------------------- main loop
    def run(self, q0, active0, max_steps=4000) -> DescentResult:
        q, active = self._project(np.asarray(q0, float), dict(active0))
        h = 2e-3 * self.L
        path = [q.copy()]
        steps = 0
        label = None
        while steps < max_steps:
            steps += 1
            if q[3] < self.sigma_floor - 1e-4 * self.L or q[3] <= 1e-6 * self.L:
                label = OUTSIDE
                break
            near = self._near_grasp(q)
            if near is not None:
                label = near
                break
            before = set(active)
            v, mu, active = self._direction(q, active)
            released = before - set(active)
            vn = np.sqrt(np.sum(v * v / self.Minv))  # metric norm
            if vn < 1e-9:
                label = self._match(q)
                break
            accepted = False
            while h > 1e-9 * self.L:
                qn = q + (h / vn) * v
                qn, act_n = self._project(qn, active)
                free, dfree, sfree = self._free_distances(qn, act_n)
                if len(free) and np.any(dfree < -1e-12 * self.L):
                    # a free finger entered the object: back up to first contact (secant on its distance)
                    _, d_old, _ = self._free_distances(q, active)
                    k = int(np.argmin(dfree))
                    if free[k] in released:
                        # a finger that must break contact re-enters at second order (concave surface):
                        # a shorter step lets the first-order separation win
                        h *= 0.5
                        continue
                    denom = d_old[k] - dfree[k]
                    t = float(np.clip(d_old[k] / denom, 0.0, 1.0)) if denom > 0 else 0.0
                    qc = q + (t * h / vn) * v
                    act_c = dict(active)
                    Fk = self._fj(qc)[0][free[k]]
                    sk, _ = self.c.closest(Fk[None])
                    act_c[free[k]] = float(sk[0])
                    qc, act_c = self._project(qc, act_c)
                    if qc[3] < q[3] + 1e-12 * self.L and self._all_free_ok(qc, act_c):
                        q, active = qc, act_c
                        accepted = True
                        break
                    h *= 0.5
                    continue
                if qn[3] < q[3] - 1e-15:  # (no free finger penetrates: checked above)
                    q, active = qn, act_n
                    accepted = True
                    h = min(h * 1.6, 0.05 * self.L)
                    break
                h *= 0.5
            if not accepted:
                label = self._match(q)
                break
            path.append(q.copy())
            if len(path) > 60 and path[-60][3] - q[3] < 1e-9 * self.L:
                log.debug("descent stalled at sigma %.6f (no progress in 60 steps)", q[3])
                label = self._match(q)
                break
            if len(path) > 200 and path[-200][3] - q[3] < 1e-6 * self.L:
                # crawling along a (numerically) flat valley of sigma, e.g. between nearly parallel
                # straight sides: the opening is constant to 1e-6 L; end here rather than after max_steps
                log.debug("descent crawling at sigma %.6f (less than 1e-6 L in 200 steps)", q[3])
                label = self._match(q)
                break
        if label is None:
            log.warning("descent did not converge in %d steps (sigma %.6f)", max_steps, q[3])
            label = self._match(q)
        canon_pose, canon_contacts = self.g.canonical_pose(q[:3], active)
        return DescentResult(label=label, pose=tuple(canon_pose), sigma=float(q[3]),
                             contacts=canon_contacts, path=np.array(path), steps=steps)

    def _all_free_ok(self, q, active):
        free, d, _ = self._free_distances(q, active)
        return not len(free) or np.all(d > -1e-9 * self.L)


def side_starts(contour: Contour, gripper: Gripper, cp: CriticalPoint, chains: list[ContactChain] | None,
                drop: float | None = None) -> list[tuple[np.ndarray, dict]]:
    """The two starting configurations just below an index-1 critical point (q, contacts): for a two-finger
    saddle A +- sqrt(2 eps / |lambda|) e along the negative eigenvector (paper, Figure 5); for a three-finger
    maximum the neighbouring points of its F_123 chain on either side."""
    L = contour.size
    eps = (1e-5 * L) if drop is None else drop
    starts = []
    if cp.kind == TWO_FINGER:
        i, j = cp.fingers
        lam = min(cp.hessian_eigs)
        e = np.asarray(cp.descent_directions[0], float)
        delta = np.sqrt(2 * eps / abs(lam))
        for sign in (+1, -1):
            si = (cp.contacts[0] + sign * delta * e[0]) % contour.n
            sj = (cp.contacts[1] + sign * delta * e[1]) % contour.n
            pose, sigma, valid = gripper.pose_from_pair(i, j, contour.eval(si), contour.eval(sj))
            starts.append((np.r_[pose, sigma], {i: float(si), j: float(sj)}))
        return starts
    # three-finger maximum: walk along its chain to both sides
    ch = chains[cp.chain]
    m = len(ch.sigma)
    pos = cp.chain_position
    base = int(np.floor(pos))
    for direction in (+1, -1):
        k = base + (1 if direction > 0 else 0)
        for _ in range(m):
            if not ch.closed and (k < 0 or k >= m):
                k = None
                break
            kk = k % m
            if ch.sigma[kk] < cp.sigma - 1e-9 * L:
                k = kk
                break
            k += direction
        else:
            k = None
        if k is None:
            continue
        q = np.r_[ch.poses[k], ch.sigma[k]]
        starts.append((q, {0: float(ch.s[k, 0]), 1: float(ch.s[k, 1]), 2: float(ch.s[k, 2])}))
    return starts


def descend(contour: Contour, gripper: Gripper, q0, contacts: dict, grasps: list[CriticalPoint],
            max_steps: int = 4000) -> DescentResult:
    """Descend sigma from configuration q0 = (x, y, theta, sigma) with the given touching fingers
    {finger: s} until an immobilizing grasp (returns its index into ``grasps``), escape (OUTSIDE) or a
    stall (UNKNOWN)."""
    return _Descender(contour, gripper, grasps).run(q0, contacts, max_steps=max_steps)


class _UnionFind:
    def __init__(self):
        self.parent = {}

    def find(self, a):
        self.parent.setdefault(a, a)
        while self.parent[a] != a:
            self.parent[a] = self.parent[self.parent[a]]
            a = self.parent[a]
        return a

    def union(self, a, b):
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[ra] = rb


def assign_punctures(contour: Contour, gripper: Gripper, grasps: list[CriticalPoint],
                     candidates: list[CriticalPoint], chains: list[ContactChain] | None = None,
                     ) -> tuple[list[CriticalPoint | None], list[CriticalPoint | None], list[dict]]:
    """For each grasp, its puncture among ``candidates`` (index-1 equilibria), by descent on both sides
    and a union-find merge in increasing sigma; and its ESCAPE: the critical point at which its component
    (possibly already merged with other grasps' cages) joins the outside component. Below the escape,
    closing from anywhere in that component ends in one of the grasps merged into it.
    Returns (punctures, escapes, a log of every candidate examined: sigma, kind, side labels)."""
    desc = _Descender(contour, gripper, grasps)
    uf = _UnionFind()
    punct: list[CriticalPoint | None] = [None] * len(grasps)
    escape: list[CriticalPoint | None] = [None] * len(grasps)
    records = []
    unknown_counter = 0
    floor = min((gp.sigma for gp in grasps), default=np.inf)
    for cp in sorted(candidates, key=lambda c: c.sigma):
        if cp.sigma <= floor:
            continue
        if all(p is not None for p in punct) and all(e is not None for e in escape):
            break
        labels = []
        ends = []
        for q0, act in side_starts(contour, gripper, cp, chains):
            res = desc.run(q0, act)
            lab = res.label
            if lab == UNKNOWN:
                unknown_counter += 1
                lab = ("unknown", unknown_counter)
                log.warning("descent from %s critical point at sigma %.6f stalled at sigma %.6f pose %s "
                            "(no known grasp there)", cp.kind, cp.sigma, res.sigma, np.round(res.pose, 5))
            labels.append(lab)
            ends.append(res)
        if len(labels) < 2:
            records.append({"sigma": cp.sigma, "kind": cp.kind, "sides": labels, "puncture_of": [], "ends": ends})
            continue
        ra, rb = uf.find(labels[0]), uf.find(labels[1])
        out_root = uf.find(OUTSIDE)
        of = []
        if ra != rb:
            for gi in range(len(grasps)):
                root = uf.find(gi)
                if root not in (ra, rb):
                    continue
                if punct[gi] is None:
                    punct[gi] = cp
                    of.append(gi)
                if escape[gi] is None and out_root in (ra, rb) and root != out_root:
                    escape[gi] = cp
            uf.union(labels[0], labels[1])
        records.append({"sigma": cp.sigma, "kind": cp.kind, "sides": [str(x) for x in labels], "puncture_of": of,
                        "ends": ends})
    return punct, escape, records
