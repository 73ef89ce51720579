"""The closing descent: a path of non-increasing sigma through free space (paper, Section 5, Figure 5).

From a configuration q = (x, y, theta, sigma) (object frame; m, m, rad, m) the gripper closes
quasi-statically: each step is the solution of a small convex QP,

    min_dq  dsigma + |dq|_M^2 / (2 tau)   subject to   d_r + grad d_r . dq >= 0 for every row r,

with the metric M = diag(1, 1, L^2, 1) (L the contour size) and one row per finger and *foot* (a local
closest point of the curve facing the finger, found exactly on every span: the foot parameter is a root
of a cubic). A finger in contact keeps its row active; a finger whose multiplier would be negative (a
false minimum of the stratum) leaves the curve; a free finger that approaches the curve gains a row
before it can reach it. So the path follows the strata without any bookkeeping of "the current
stratum", and it cannot leave the curve:

* every accepted step is checked with the TRUE signed distance of every finger (global closest point,
  all spans, box-pruned); a step that would put a finger inside by more than 1e-9 L is corrected by a
  second-order projection back onto the linearised free space (never above the current sigma) or
  rejected and retried at half the size;
* no finger moves more than h in one step and every surface within 2 h of a finger is a row, so a finger
  cannot tunnel through a thin part; h grows by 1.6 after an accepted step (up to 0.02 L) and halves
  after a rejected one, which also damps the zig-zag of a plain projected gradient;
* at a sharp concave spot the finger meets two feet: both are rows, so it settles in the corner instead
  of sliding across it.

The descent ends when the gripper has closed to a tiny opening (min(1e-3 L, sigma_0 / 2 of the smallest
known grasp): OUTSIDE, the component reaches the outside; it does not stop at the smallest known sigma_0,
so a minimum the enumeration missed below it is still found), when it enters the tiny sublevel neighbourhood of a
known grasp, or at a stationary point (a
local minimum of sigma in free space; if it matches no known grasp the caller learns where it is, with
its multipliers, so it can be certified and added as a grasp). The kernel is compiled with numba
(``cache=True``: compiled once per machine, kept on disk); see :func:`warm_up` for the compile time.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import _descent_kernel as K
from .contour import Contour
from .grippers import Gripper
from .types import CriticalPoint

log = logging.getLogger(__name__)

__all__ = ["Descender", "DescentResult", "OUTSIDE", "UNKNOWN", "warm_up", "descend", "report_descender", "span_index"]

OUTSIDE = -1
UNKNOWN = -2

_STATUS = {K.CODE_OUTSIDE: "outside", K.CODE_CONVERGED: "minimum", K.CODE_STALLED: "stalled",
           K.CODE_MAX_STEPS: "max-steps", K.CODE_INFEASIBLE: "infeasible-start"}


@dataclass(frozen=True)
class DescentResult:
    """End of a descent.

    label: index into the descender's grasps, OUTSIDE (-1) or UNKNOWN (-2).
    status: ``"grasp"`` (entered a known grasp's neighbourhood), ``"outside"``, ``"minimum"`` (a
        stationary point: ``label`` is the matching grasp or UNKNOWN when it matches none),
        ``"stalled"``, ``"max-steps"`` or ``"infeasible-start"`` (the start was inside the object).
    pose, sigma: end configuration (canonical pose, theta in [0, symmetry period)); for status "grasp" the
        grasp's own configuration (closing converges to it from where the descent stopped, ``q_end``).
    contacts: {finger: s} of the fingers touching at the end (canonical labels).
    multipliers: {finger: mu} at the end (grad sigma = sum mu grad d; positive: pushing).
    path: (m, 4) configurations along the descent (only the start and end unless recorded).
    """

    label: int
    pose: tuple[float, float, float]
    sigma: float
    contacts: dict
    path: np.ndarray
    steps: int
    status: str = "grasp"
    multipliers: dict = field(default_factory=dict)
    q_end: tuple = ()

    @property
    def certified(self) -> bool:
        """True when the descent ended at a known grasp or outside (an answer the check can use)."""
        return self.label != UNKNOWN


# radius of curvature (in units of the contour size L) below which a concave spot is treated as a corner
_SHARP = 3e-4


def sharp_concave_spots(contour: Contour, r_sharp: float) -> np.ndarray:
    """Sharp concave spots of the curve: maximal parameter intervals where the curve turns inwards with a
    radius of curvature below ``r_sharp`` (m), e.g. the corners a finger-radius offset makes where the
    outline's concave curvature exceeds 1 / rho, or where a fit pinned a corner. A quadratic span has
    constant cross(r', r''), so the interval of each span is the exact solution of
    |r'(u)|^3 < |cross(r', r'')| r_sharp. Returns (c, 11) rows (s_lo, s_hi, s_apex, P1, n1, P2, n2): the
    points and outward normals where the spot begins and ends (see planner._descent_kernel)."""
    a, b, c = contour.coefficients
    n = contour.n
    X = 2.0 * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])   # cross(r', r'') per span (constant)
    ivals = []
    for i in range(n):
        if X[i] >= 0:                          # convex (CCW) or straight
            continue
        T = (abs(X[i]) * r_sharp) ** (2.0 / 3.0)
        # |b + 2 c u|^2 < T:  4 |c|^2 u^2 + 4 (b.c) u + |b|^2 - T < 0
        qa, qb, qc = 4 * c[i] @ c[i], 4 * b[i] @ c[i], b[i] @ b[i] - T
        if qa <= 0:
            continue
        disc = qb * qb - 4 * qa * qc
        if disc <= 0:
            continue
        sd = np.sqrt(disc)
        lo, hi = max((-qb - sd) / (2 * qa), 0.0), min((-qb + sd) / (2 * qa), 1.0)
        if lo < hi:
            ivals.append([i + lo, i + hi])
    if not ivals:
        return np.zeros((0, 11))
    # merge intervals that touch (across knots and across s = 0)
    merged = [list(ivals[0])]
    for lo, hi in ivals[1:]:
        if lo - merged[-1][1] < 1e-9:
            merged[-1][1] = hi
        else:
            merged.append([lo, hi])
    if len(merged) > 1 and merged[0][0] < 1e-9 and n - merged[-1][1] < 1e-9:
        merged[0][0] = merged[-1][0] - n
        merged.pop()
    # every spot at once (elementwise: the floats of one spot at a time): the apex, the sharpest of 33 samples
    lohi = np.array(merged, float)
    ss = np.linspace(lohi[:, 0], lohi[:, 1], 33, axis=1) % n
    apex = ss[np.arange(len(ss)), np.argmax(np.abs(contour.curvature(ss)), axis=1)]
    ends = lohi % n
    P = contour.eval(ends)
    N = contour.normal(ends)
    rows = np.c_[ends, apex, P[:, 0], N[:, 0], P[:, 1], N[:, 1]]
    return np.ascontiguousarray(rows, float)


def _finger_table(gripper: Gripper, sigma_hi: float) -> tuple[np.ndarray, float, float]:
    """Finger positions in the gripper frame tabulated over sigma in [0, sigma_hi]: (m, k, 2), sig0,
    dsig. Linear interpolation between rows is exact for grippers affine in sigma (checked); others get
    a fine table."""
    m = 9
    sig = np.linspace(0.0, sigma_hi, m)
    tab = np.asarray(gripper.local_fingers(sig), float)
    mid = np.asarray(gripper.local_fingers(0.5 * (sig[:-1] + sig[1:])), float)
    if np.max(np.abs(0.5 * (tab[:-1] + tab[1:]) - mid)) > 1e-12 * max(sigma_hi, 1e-3):
        m = 4097
        sig = np.linspace(0.0, sigma_hi, m)
        tab = np.asarray(gripper.local_fingers(sig), float)
    return np.ascontiguousarray(tab), 0.0, float(sig[1] - sig[0])


def span_index(A: np.ndarray, boxes: np.ndarray) -> tuple:
    """The kernel's span index (see planner._descent_kernel): the span boxes (n, 4) and a uniform grid over
    them (cells of about the mean box size, at most 65 per side) listing per cell the span start points A_i (n, 2)
    in it and the spans whose box meets it (CSR, ascending), so that a closest-point query examines the
    spans near the point only. Metres, object frame."""
    n = A.shape[0]
    lo = boxes[:, :2].min(axis=0)
    hi = boxes[:, 2:].max(axis=0)
    ext = np.maximum(hi - lo, 1e-12)
    cs = max(float(np.mean(np.max(boxes[:, 2:] - boxes[:, :2], axis=1))), float(ext.max()) / 64, 1e-12)
    nx, ny = (int(v) for v in np.ceil(ext / cs) + 1)
    x0, y0 = lo - 0.5 * cs

    def cell(x, x0_, nc):
        return np.clip(np.floor((x - x0_) / cs), 0, nc - 1).astype(np.int64)

    pc = cell(A[:, 0], x0, nx) * ny + cell(A[:, 1], y0, ny)
    pidx = np.argsort(pc, kind="stable").astype(np.int64)
    pstart = np.searchsorted(pc[pidx], np.arange(nx * ny + 1)).astype(np.int64)
    ix0, ix1 = cell(boxes[:, 0], x0, nx), cell(boxes[:, 2], x0, nx)
    iy0, iy1 = cell(boxes[:, 1], y0, ny), cell(boxes[:, 3], y0, ny)
    # every (cell, span) pair of each span's cell rectangle
    wy = iy1 - iy0 + 1
    cnt = (ix1 - ix0 + 1) * wy
    bi = np.repeat(np.arange(n, dtype=np.int64), cnt)
    off = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    bc = (ix0[bi] + off // wy[bi]) * ny + iy0[bi] + off % wy[bi]
    order = np.lexsort((bi, bc))
    bidx = np.ascontiguousarray(bi[order])
    bstart = np.searchsorted(bc[order], np.arange(nx * ny + 1)).astype(np.int64)
    gm = np.array([x0, y0, cs], float)
    return (np.ascontiguousarray(boxes, float), gm, np.array([nx, ny], np.int64), pstart, pidx, bstart, bidx)


class Descender:
    """Closing descents on one contour for one gripper, ending at the given known grasps.

    ``grasps``: immobilizing grasps (CriticalPoint with pose and sigma) a descent may end at;
    ``length_scale``: L of the metric (default the contour size, m)."""

    def __init__(self, contour: Contour, gripper: Gripper, grasps: list[CriticalPoint],
                 length_scale: float | None = None, others: list[CriticalPoint] = (), reuse: bool = False,
                 aliases: Sequence[tuple[CriticalPoint, int]] = ()):
        self.c = contour
        # reuse: keep every descent's kernel output and reuse it after set_grasps when it is provably the same
        # (see _kernel); for the topological check, whose rounds rerun the same starts with more grasps
        self._runs: dict | None = {} if reuse else None
        self.g = gripper
        self.L = contour.size if length_scale is None else float(length_scale)
        a, b, c = contour.coefficients
        self._A = np.ascontiguousarray(a, float)
        self._B = np.ascontiguousarray(b, float)
        self._C = np.ascontiguousarray(c, float)
        bz = contour.bezier  # (n, 3, 2)
        self._boxes = np.ascontiguousarray(np.c_[bz.min(axis=1), bz.max(axis=1)])
        self._spans = span_index(self._A, self._boxes)
        self.corners = sharp_concave_spots(contour, _SHARP * self.L)
        self._table, self._sig0, self._dsig = _finger_table(gripper, 2.0 * max(gripper.sigma_max, contour.size))
        self._period = float(gripper.symmetry_period)
        self.set_grasps(grasps, others)
        # aliases (stationary point, grasp index): a descent that stops at the point ends in that grasp (the minima
        # a report folded into one of its grasps, Grasp.members); canonical rows as the grasps'
        self._alias_q = np.array([self._canon_row(cp) for cp, _ in aliases], float).reshape(-1, 4)
        self._alias_k = np.array([int(k) for _, k in aliases], np.int64)

    def set_grasps(self, grasps: list[CriticalPoint], others: list[CriticalPoint] = ()) -> None:
        """Replace the known grasps (e.g. after a descent found a new one). ``others``: the other critical
        points (index-1 candidates): each grasp's arrival neighbourhood stays well clear of them."""
        self.grasps = list(grasps)
        self._grasp_end: dict = {}       # per grasp index, what run reports for a descent arriving there
        rows = [self._canon_row(gp) for gp in self.grasps]
        self._gq = np.array(rows, float).reshape(-1, 4)
        every = np.array([self._canon_row(cp) for cp in [*self.grasps, *others]], float).reshape(-1, 4)
        radius = np.full(len(rows), 3e-3 * self.L)
        dsig = np.full(len(rows), 1e-5 * self.L)
        for k, row in enumerate(self._gq):
            dth = np.abs(every[:, 2] - row[2])
            dth = np.minimum(dth, self._period - dth)
            dist = np.sqrt((every[:, 0] - row[0]) ** 2 + (every[:, 1] - row[1]) ** 2 + (self.L * dth) ** 2
                           + (every[:, 3] - row[3]) ** 2)
            dist[k] = np.inf
            near = dist.min() if len(dist) else np.inf
            radius[k] = min(radius[k], 0.25 * near)
            close = dist < 4 * 3e-3 * self.L
            if np.any(close):
                gap = np.abs(every[close, 3] - row[3])
                dsig[k] = min(dsig[k], 0.25 * max(gap.min(), 1e-12 * self.L))
        self._radius = radius
        self._gq6 = np.ascontiguousarray(np.c_[self._gq, radius, dsig]) if len(rows) else np.zeros((0, 6))
        self.grasp_sigma = self._gq[:, 3].copy()
        self.sigma_floor = float(self.grasp_sigma.min()) if len(self.grasps) else np.inf
        # OUTSIDE is certified by closing all the way: below this opening no cage can exist (it is far
        # below every known grasp), so the descent has reached the outside component
        self.sigma_out = min(1e-3 * self.L, 0.5 * self.sigma_floor)

    def _canon_row(self, cp) -> list[float]:
        pose, _ = self.g.canonical_pose(cp.pose)
        return [pose[0], pose[1], pose[2] % self._period, cp.sigma]

    # ------------------------------------------------------------------ matching
    def _match(self, q, tol: float = 0.01) -> int:
        """Index of the known grasp at configuration q (canonical, within ``tol`` L in the metric
        (x, y, L theta, 4 sigma)), or UNKNOWN."""
        if not len(self.grasps):
            return UNKNOWN
        dist = np.sqrt(self._pose_distance2(q, self._gq) + (4 * (q[3] - self._gq[:, 3])) ** 2)
        k = int(np.argmin(dist))
        return k if dist[k] < min(tol * self.L, 4 * self._radius[k]) else UNKNOWN

    def _pose_distance2(self, q, rows: np.ndarray) -> np.ndarray:
        """Squared distance (m^2) in (x, y, L theta) of q's canonical pose to each canonical row (m, 4)."""
        pose, _ = self.g.canonical_pose(np.asarray(q[:3], float))
        dth = np.abs((pose[2] % self._period) - rows[:, 2])
        dth = np.minimum(dth, self._period - dth)
        return (pose[0] - rows[:, 0]) ** 2 + (pose[1] - rows[:, 1]) ** 2 + (self.L * dth) ** 2

    # ------------------------------------------------------------------ descent
    def run(self, q0, active0=None, max_steps: int = 20000, record: bool = True) -> DescentResult:
        """Descend from q0 = (x, y, theta, sigma). ``active0`` (the fingers the caller believes touch)
        is accepted for compatibility and not needed: contacts are found on the curve."""
        q0 = np.asarray(q0, float).copy()
        code, q, steps, path, npath, mu, gaps, gap_s = self._kernel(q0, int(max_steps), bool(record))
        if code >= 0:
            label, status = int(code), "grasp"
        elif code == K.CODE_OUTSIDE:
            label, status = OUTSIDE, "outside"
        else:
            status = _STATUS[int(code)]
            label = UNKNOWN
            if code == K.CODE_CONVERGED:
                label = self._match(q)
                if label == UNKNOWN:
                    label = self.family_member(q)
                if label == UNKNOWN and len(self._alias_k):
                    label = self._alias(q)
        if status == "grasp":
            # arrived in the grasp's small neighbourhood, where closing converges to it: report the grasp (canonical
            # pose and relabelling once for its contacts and multipliers: Gripper.canonical_pose's), worked out once
            # per grasp (set_grasps forgets them)
            end = self._grasp_end.get(label)
            if end is None:
                gp = self.grasps[label]
                pose, mapping = self.g.canonical_relabel(gp.pose)
                end = (tuple(float(x) for x in pose), {mapping[f]: v for f, v in zip(gp.fingers, gp.contacts)},
                       {mapping[f]: v for f, v in zip(gp.fingers, gp.multipliers)}, float(gp.sigma))
                self._grasp_end[label] = end
            pose, contacts, mults, sigma_end = end
            contacts, mults = dict(contacts), dict(mults)    # each result its own dicts, as before
        else:
            touching = {f: float(gap_s[f]) for f in range(len(gaps)) if abs(gaps[f]) < 1e-6 * self.L}
            pose, mapping = self.g.canonical_relabel(q[:3])
            contacts = {mapping[f]: v for f, v in touching.items()}
            # an infeasible start returns no multipliers (the kernel's mu is empty): none are reported
            mults = {mapping[f]: float(mu[f]) for f in touching if f < len(mu)}
            sigma_end = float(q[3])
        p = np.array(path) if record else np.array([q0, q])
        return DescentResult(label=label, pose=tuple(float(x) for x in pose), sigma=sigma_end,
                             contacts=contacts or {}, path=p, steps=int(steps), status=status,
                             multipliers=mults or {}, q_end=tuple(float(x) for x in q))

    def _kernel(self, q0: np.ndarray, max_steps: int, record: bool):
        """K.descend_kernel from q0 with the known grasps. With ``reuse``, a start already descended is answered
        from its kept output when that output cannot differ: the grasps then known are the first rows of today's
        (same neighbourhoods), the outside level is the same, and no configuration the descent visited (its
        path, the restored start first) lies in or near a grasp added since. The grasps enter the kernel only
        through those two tests, so the answer is the kernel's own, bit for bit."""
        if self._runs is None:
            return K.descend_kernel(q0, self._A, self._B, self._C, self._spans, self.corners, self._table,
                                    self._sig0, self._dsig, self.L, self._gq6, self._period, self.sigma_out,
                                    max_steps, record)
        key = (q0.tobytes(), max_steps)
        kept = self._runs.get(key)
        if kept is not None and self._still_valid(*kept[:2], kept[2][3]):
            out = kept[2]
        else:
            out = K.descend_kernel(q0, self._A, self._B, self._C, self._spans, self.corners, self._table,
                                   self._sig0, self._dsig, self.L, self._gq6, self._period, self.sigma_out,
                                   max_steps, True)
            out = (*out[:3], out[3].copy(), *out[4:])    # the path's own rows, not a view of the kernel's buffer
            self._runs[key] = (self._gq6, self.sigma_out, out)
        if record:
            return out
        code, q, steps, path, npath, mu, gaps, gap_s = out
        return code, q, steps, path[:0], 0, mu, gaps, gap_s

    def _still_valid(self, gq6: np.ndarray, sigma_out: float, path: np.ndarray) -> bool:
        if gq6 is self._gq6:
            return True
        n = len(gq6)
        if sigma_out != self.sigma_out or len(self._gq6) < n or not np.array_equal(self._gq6[:n], gq6):
            return False
        new = self._gq6[n:]
        if not len(new) or not len(path):
            return bool(len(path))
        eps = 1e-9 * self.L          # "near" a new grasp: a margin over the kernel's strict tests
        ds = path[:, None, 3] - new[None, :, 3]
        th = path[:, None, 2] % self._period
        dth = np.abs(th - new[None, :, 2])
        dth = np.minimum(dth, self._period - dth)
        dist = np.sqrt((path[:, None, 0] - new[None, :, 0]) ** 2 + (path[:, None, 1] - new[None, :, 1]) ** 2
                       + (self.L * dth) ** 2)
        near = (ds >= -1e-9 * self.L - eps) & (ds <= new[None, :, 5] + eps) & (dist < new[None, :, 4] + eps)
        return not bool(near.any())

    def free_path(self, qa, qb, step: float = 1e-3) -> bool:
        """True when the straight path between configurations qa and qb (theta difference wrapped to the
        symmetry period) keeps every finger free: the true gaps at points every ``step`` L are >= -1e-7 L."""
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)
        d = qb - qa
        d[2] = (d[2] + 0.5 * self._period) % self._period - 0.5 * self._period
        dist = np.sqrt(d[0] ** 2 + d[1] ** 2 + (self.L * d[2]) ** 2 + d[3] ** 2)
        m = max(2, int(np.ceil(dist / (step * self.L))))
        floor = -1e-7 * self.L
        worst = K.min_gap_along(qa, d, m, self._A, self._B, self._C, self._spans, self.corners, self._table,
                                self._sig0, self._dsig, floor)
        return bool(worst >= floor)

    def _alias(self, q, tol: float = 1e-7, pose_tol: float = 0.01) -> int:
        """The grasp index of the alias (folded member) at the stationary configuration q: its sigma within
        ``tol`` L and its canonical pose within ``pose_tol`` L (x, y, L theta; :meth:`_match`'s) of q's, nearest
        first; UNKNOWN else."""
        dist = np.sqrt(self._pose_distance2(q, self._alias_q))
        dist[np.abs(self._alias_q[:, 3] - q[3]) > tol * self.L] = np.inf
        a = int(np.argmin(dist))
        return int(self._alias_k[a]) if dist[a] < pose_tol * self.L else UNKNOWN

    def family_member(self, q, tol: float = 1e-7) -> int:
        """A known grasp at the same opening as the stationary configuration q (within ``tol`` L) joined to
        it by a free straight path at that opening (fingers sliding along parallel flat sides or an arc: one
        continuous family), nearest first; UNKNOWN if none."""
        if not len(self.grasps):
            return UNKNOWN
        same = np.nonzero(np.abs(self._gq[:, 3] - q[3]) < tol * self.L)[0]
        if not len(same):
            return UNKNOWN
        pose, _ = self.g.canonical_pose(np.asarray(q[:3], float))
        dist = np.hypot(self._gq[same, 0] - pose[0], self._gq[same, 1] - pose[1])
        for k in same[np.argsort(dist)]:
            if self.free_path(np.r_[pose, q[3]], self._gq[k]):
                return int(k)
        return UNKNOWN

    def point_gaps(self, points) -> np.ndarray:
        """True signed distance (m, positive outside) of each point (..., 2) to the contour, as a finger's gap
        of :meth:`signed_gaps` (compiled; about 1 us a point)."""
        P = np.ascontiguousarray(np.asarray(points, float).reshape(-1, 2))
        out = np.empty(len(P))
        K.point_gaps(P, self._A, self._B, self._C, self._spans, self.corners, out)
        return out.reshape(np.shape(points)[:-1])

    def signed_gaps(self, q) -> tuple[np.ndarray, np.ndarray]:
        """True signed distance (m, positive outside) of every finger at q and its closest parameter."""
        q = np.asarray(q, float)
        k = self._table.shape[1]
        gaps, gs = np.zeros(k), np.zeros(k)
        G = np.zeros((k * K.MAX_FEET + 1, 4))
        d, own, fs = np.zeros(len(G)), np.zeros(len(G), np.int64), np.zeros(len(G))
        K.constraints(q, self._A, self._B, self._C, self._spans, self.corners, self._table, self._sig0, self._dsig,
                       1e-9, 1e-9, G, d, own, fs, gaps, gs, np.zeros((k, 2)), np.zeros((k, 2)))
        return gaps, gs


def descend(contour: Contour, gripper: Gripper, q0, contacts: dict, grasps: list[CriticalPoint],
            max_steps: int = 20000) -> DescentResult:
    """One descent from q0 (see :class:`Descender`)."""
    return Descender(contour, gripper, grasps).run(q0, contacts, max_steps=max_steps)


def report_descender(report, contour: Contour | None = None, others: Sequence[CriticalPoint] = ()) -> Descender:
    """The Descender of a CagingReport's grasps (labels are indices into ``report.grasps``), the minima folded
    into each (Grasp.members) counting as that grasp; on ``contour`` (default the report's own). ``others``: the
    other critical points, which keep each grasp's arrival neighbourhood clear of them (as in the topological
    check, whose Descender has the index-1 candidates)."""
    aliases = [(m, k) for k, g in enumerate(report.grasps) for m in getattr(g, "members", ())]
    return Descender(report.contour if contour is None else contour, report.gripper,
                     [g.grasp for g in report.grasps], others=others, aliases=aliases)


_WARM = False


def warm_up() -> float:
    """Compile the planner's kernels (descents, cage slices, F_123, two-finger strata, contour evaluators), or
    load them from numba's on-disk cache (``__pycache__`` beside this package: seconds the first time on a
    machine, well under a second per process afterwards); returns the seconds it took, 0 once done in this
    process. :func:`planner.analyze` calls it first and reports the time as ``timings_s["kernel_load"]``, apart
    from the analysis itself."""
    global _WARM
    if _WARM:
        return 0.0
    from .grippers import EquilateralGripper
    from .shapes import ellipse
    t0 = time.perf_counter()
    d = Descender(ellipse(24, 0.05, 0.04), EquilateralGripper(0.12), [])
    d.run(np.array([0.0, 0.0, 0.1, 0.06]))
    d.free_path(np.array([0.0, 0.0, 0.1, 0.06]), np.array([0.001, 0.0, 0.1, 0.06]))
    from ._grid_kernel import free_cells  # the cage slice's free-cell test (planner.target)
    free_cells(np.zeros((2, 2), np.uint8), np.zeros((1, 1, 1), np.int64), np.zeros((1, 1, 1), np.int64))
    from ._slice_kernel import component_picks, label6, relabel_count, taxicab_distance  # its labelling
    free = np.ones((2, 2, 2), np.bool_)
    free[0, 0, 0] = False
    lab, final, _ = label6(free)
    relabel_count(lab, final)
    component_picks(lab, taxicab_distance(free), np.array([-1, 0], np.int64), np.zeros((1, 2), np.int64))
    from ._stratum3_kernel import warm_up as warm_f123  # F_123's equations, tangent and Newton solves
    warm_f123()
    from .strata2 import warm_up as warm_strata2  # the two-finger strata and the contour evaluators
    warm_strata2()
    _WARM = True
    return time.perf_counter() - t0
