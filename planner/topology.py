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
from dataclasses import dataclass, field

import numpy as np
from scipy.cluster.hierarchy import DisjointSet

from .contour import Contour
from .descent import OUTSIDE, UNKNOWN, Descender, DescentResult, descend
from .grippers import Gripper
from .types import TWO_FINGER, THREE_FINGER, CriticalPoint, ContactChain

log = logging.getLogger(__name__)

__all__ = ["DescentResult", "descend", "assign_punctures", "OUTSIDE", "UNKNOWN", "side_starts", "TopologyResult"]



_Descender = Descender  # the historical private name (kept for callers)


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
        low_k, low_sigma = None, np.inf
        for _ in range(m):
            if not ch.closed and (k < 0 or k >= m):
                k = None
                break
            kk = k % m
            if ch.sigma[kk] < cp.sigma - 1e-9 * L:
                k = kk
                break
            if ch.sigma[kk] > low_sigma + 1e-12 * L:
                # sigma rises again before it has dropped 1e-9 L: a local minimum of the chain lies within
                # that much of the maximum (a micro-cage); this side starts at it
                k = low_k
                break
            if ch.sigma[kk] < low_sigma:
                low_k, low_sigma = kk, ch.sigma[kk]
            k += direction
        else:
            k = None
        if k is None:
            continue
        q = np.r_[ch.poses[k], ch.sigma[k]]
        starts.append((q, {0: float(ch.s[k, 0]), 1: float(ch.s[k, 1]), 2: float(ch.s[k, 2])}))
    return starts


@dataclass
class TopologyResult:
    """Outcome of the topological check.

    grasps: the immobilizing grasps (the enumerated ones first, then any minimum a descent found that the
        enumeration had missed, each certified by its positive multipliers).
    found_by_descent: per grasp, True when it was found by a descent rather than enumerated.
    punctures / escapes: per grasp, the index-1 critical point where its cage first joins another
        component, and where its component joins the outside (None: not below sigma_max).
    uncertain: per grasp, None when every descent its answer depends on ended at a known grasp or outside,
        else the reason its answer is not certified.
    records: every candidate examined (sigma, kind, side labels, the descents' results).
    """

    grasps: list
    found_by_descent: list
    punctures: list
    escapes: list
    uncertain: list
    records: list = field(default_factory=list)


def _minimum_from(res: DescentResult, L: float) -> CriticalPoint | None:
    """The immobilizing grasp at the end of a descent that stopped at a stationary point matching no known
    grasp: at least two touching fingers, every multiplier positive (pushing). None otherwise."""
    if res.status != "minimum" or len(res.contacts) < 2:
        return None
    fingers = tuple(sorted(res.contacts))
    mu = np.array([res.multipliers.get(f, 0.0) for f in fingers])
    if not np.all(mu > 1e-9 * max(1.0, float(np.abs(mu).max()))):
        return None
    return CriticalPoint(kind=TWO_FINGER if len(fingers) == 2 else THREE_FINGER, fingers=fingers,
                         contacts=tuple(float(res.contacts[f]) for f in fingers), pose=tuple(res.pose),
                         sigma=float(res.sigma), index=0, multipliers=tuple(float(m) for m in mu),
                         is_equilibrium=True)


def family_joins(desc: Descender, grasps: list[CriticalPoint], L: float) -> list[tuple[float, int, int]]:
    """Pairs of grasps with the same sigma_0 (within 1e-7 L) joined by a path at that constant opening
    through free space (fingers sliding along parallel flat sides or an arc: a continuous family): the
    straight path between their canonical configurations, checked every 1e-3 L with the true finger gaps
    (>= -1e-7 L). Returns (sigma, i, j) events."""
    out = []
    period = desc.g.symmetry_period
    order = sorted(range(len(grasps)), key=lambda k: grasps[k].sigma)
    for a, i in enumerate(order):
        for j in order[a + 1:]:
            si, sj = grasps[i].sigma, grasps[j].sigma
            if sj - si > 1e-7 * L:
                break
            pi = np.asarray(desc.g.canonical_pose(grasps[i].pose)[0])
            pj = np.asarray(desc.g.canonical_pose(grasps[j].pose)[0])
            d = pj - pi
            d[2] = (d[2] + 0.5 * period) % period - 0.5 * period
            dist = np.sqrt(d[0] ** 2 + d[1] ** 2 + (L * d[2]) ** 2)
            m = max(2, int(np.ceil(dist / (1e-3 * L))))
            ok = True
            for t in np.linspace(0.0, 1.0, m + 1)[1:-1]:
                gaps, _ = desc.signed_gaps(np.r_[pi + t * d, 0.5 * (si + sj)])
                if np.min(gaps) < -1e-7 * L:
                    ok = False
                    break
            if ok:
                out.append((0.5 * (si + sj), i, j))
    return out


def assign_punctures(contour: Contour, gripper: Gripper, grasps: list[CriticalPoint],
                     candidates: list[CriticalPoint], chains: list[ContactChain] | None = None,
                     max_rounds: int = 6) -> TopologyResult:
    """For each grasp, its puncture among ``candidates`` (index-1 equilibria) and its escape, by descents on
    both sides of every candidate and a union-find merge in increasing sigma (see the module docstring).

    A side whose descent stops at a minimum that no known grasp matches reveals a grasp the enumeration
    missed: it is certified (two or more contacts, positive multipliers), added, and the check is run again
    with it, until no new minimum turns up (at most ``max_rounds``). A side that ends without an answer
    (stalled) makes every grasp whose answer lies above that candidate's sigma uncertain."""
    L = contour.size
    known = list(grasps)
    found = [False] * len(known)
    desc = Descender(contour, gripper, known, others=candidates)
    for round_ in range(max_rounds):
        desc.set_grasps(known, candidates)
        result, new = _one_pass(desc, contour, gripper, known, found, candidates, chains, L)
        if not new:
            return result
        added = 0
        for cp in new:
            if desc._match(np.r_[cp.pose, cp.sigma], tol=1e-4) == UNKNOWN and not any(
                    _same_config(gripper, cp, o, L) for o in known[len(grasps):]):
                known.append(cp)
                found.append(True)
                added += 1
        log.info("topological check round %d: %d minima found by descent (%d new)", round_ + 1, len(new), added)
        if not added:
            return result
    log.warning("topological check: new minima still turning up after %d rounds", max_rounds)
    return result


def _same_config(gripper: Gripper, a: CriticalPoint, b: CriticalPoint, L: float) -> bool:
    pa = np.asarray(gripper.canonical_pose(a.pose)[0])
    pb = np.asarray(gripper.canonical_pose(b.pose)[0])
    period = gripper.symmetry_period
    dth = (pa[2] - pb[2] + 0.5 * period) % period - 0.5 * period
    return float(np.linalg.norm([pa[0] - pb[0], pa[1] - pb[1], L * dth, a.sigma - b.sigma])) < 1e-4 * L


def _one_pass(desc, contour, gripper, known, found, candidates, chains, L):
    n = len(known)
    uf = DisjointSet([OUTSIDE, *range(n)])
    punct: list = [None] * n
    escape: list = [None] * n
    uncertain: list = [None] * n
    records: list = []
    new: list[CriticalPoint] = []
    floor = min((gp.sigma for gp in known), default=np.inf)
    events = [(s, 0, (i, j)) for s, i, j in family_joins(desc, known, L)]
    events += [(cp.sigma, 1, cp) for cp in candidates if cp.sigma > floor]
    events.sort(key=lambda e: (e[0], e[1]))
    stalls: list[tuple[float, str]] = []
    for sigma, kind, item in events:
        if kind == 0:
            uf.merge(*item)
            records.append({"sigma": sigma, "kind": "family", "sides": list(item), "puncture_of": []})
            continue
        cp = item
        if not stalls and all(p is not None for p in punct) and all(e is not None for e in escape):
            break
        labels, ends = [], []
        for q0, act in side_starts(contour, gripper, cp, chains):
            res = desc.run(q0, act)
            lab = res.label
            if lab == UNKNOWN:
                mini = _minimum_from(res, L)
                if mini is not None:
                    new.append(mini)
                    lab = ("new", len(new))
                else:
                    lab = ("unknown", len(stalls))
                    stalls.append((cp.sigma, f"a descent from the {cp.kind} critical point at sigma "
                                             f"{cp.sigma:.6f} m ended without an answer ({res.status} at sigma "
                                             f"{res.sigma:.6f} m)"))
                    log.warning("%s", stalls[-1][1])
            labels.append(lab)
            ends.append(res)
        if len(labels) < 2:
            records.append({"sigma": cp.sigma, "kind": cp.kind, "sides": labels, "puncture_of": [], "ends": ends})
            continue
        for lab in labels:
            if lab not in uf:
                uf.add(lab)
        ra, rb = uf[labels[0]], uf[labels[1]]
        out_root = uf[OUTSIDE]
        of = []
        if ra != rb:
            for gi in range(n):
                root = uf[gi]
                if root not in (ra, rb):
                    continue
                if punct[gi] is None:
                    punct[gi] = cp
                    of.append(gi)
                if escape[gi] is None and out_root in (ra, rb) and root != out_root:
                    escape[gi] = cp
            uf.merge(labels[0], labels[1])
        records.append({"sigma": cp.sigma, "kind": cp.kind, "sides": [str(x) for x in labels], "puncture_of": of,
                        "ends": ends})
    for gi in range(n):
        top = escape[gi].sigma if escape[gi] is not None else np.inf
        for s, why in stalls:
            if s <= top + 1e-12:
                uncertain[gi] = why
                break
    return TopologyResult(grasps=list(known), found_by_descent=list(found), punctures=punct, escapes=escape,
                          uncertain=uncertain, records=records), new
