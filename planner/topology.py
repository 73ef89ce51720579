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
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.cluster.hierarchy import DisjointSet

from .contour import Contour
from .descent import OUTSIDE, UNKNOWN, Descender, DescentResult, descend
from .families import is_flat, walk_family
from .grippers import Gripper
from .types import THREE_FINGER, TWO_FINGER, ContactChain, CriticalPoint

log = logging.getLogger(__name__)

__all__ = ["DescentResult", "descend", "assign_punctures", "OUTSIDE", "UNKNOWN", "side_starts", "top_starts", "is_top",
           "TopologyResult"]





# side_starts' halvings of the step along a saddle's negative eigenvector and its two sides (row 0: +e, row 1: -e)
_HALVINGS = 0.5 ** np.arange(30)
_SIDES = np.array([[1.0], [-1.0]])


def _config(pose, sigma) -> np.ndarray:
    """The configuration (x, y, theta, sigma) of a pose (3,) and an opening (the floats of np.r_[pose, sigma])."""
    q = np.empty(4)
    q[:3] = pose
    q[3] = sigma
    return q


def side_starts(contour: Contour, gripper: Gripper, cp: CriticalPoint, chains: list[ContactChain] | None,
                drop: float | None = None, L: float | None = None) -> list[tuple[np.ndarray, dict]]:
    """The two starting configurations just below an index-1 critical point (q, contacts): for a two-finger
    saddle A +- sqrt(2 eps / |lambda|) e along the negative eigenvector (paper, Figure 5); for a three-finger
    maximum the neighbouring points of its F_123 chain on either side. ``L``: the contour's size (m), if the
    caller has it."""
    L = contour.size if L is None else L
    eps = (1e-5 * L) if drop is None else drop
    starts = []
    if cp.kind == TWO_FINGER:
        i, j = cp.fingers
        lam = min(cp.hessian_eigs)
        e = np.asarray(cp.descent_directions[0], float)
        # a (near-)degenerate saddle has lam ~ 0: cap the step along the curve at 0.05 span, and halve it
        # until the start lies below the saddle (a side that cannot get below it is left out)
        delta0 = min(np.sqrt(2 * eps / max(abs(lam), 1e-300)), 0.05)
        deltas = delta0 * _HALVINGS                 # every halving at once; the first that works is used
        steps = _SIDES * deltas                     # both sides at once (row 0: +e, row 1: -e), elementwise
        si = (cp.contacts[0] + steps * e[0]) % contour.n
        sj = (cp.contacts[1] + steps * e[1]) % contour.n
        P = contour.eval(np.stack([si, sj]))        # both fingers' points at once (elementwise)
        pose, sigma, valid = gripper.pose_from_pair(i, j, P[0], P[1])
        ok = np.asarray(valid, bool) & (cp.sigma - 1e-6 * L < sigma) & (sigma < cp.sigma)
        for side in range(2):
            if ok[side].any():
                t = int(np.argmax(ok[side]))
                starts.append((_config(pose[side, t], sigma[side, t]), {i: float(si[side, t]), j: float(sj[side, t])}))
        return starts
    # three-finger maximum: walk along its chain to both sides
    ch = chains[cp.chain]
    m = len(ch.sigma)
    pos = cp.chain_position
    base = int(np.floor(pos))
    sig = np.asarray(ch.sigma, float)
    for direction in (+1, -1):
        # the chain's points from the maximum outwards (vectorised walk): the first one 1e-9 L below it; or,
        # where sigma rises again before it has dropped that much, the lowest point passed (a local minimum
        # of the chain within 1e-9 L of the maximum: a micro-cage, this side starts at it)
        idx = base + (1 if direction > 0 else 0) + direction * np.arange(m)
        if not ch.closed:
            inside = (idx >= 0) & (idx < m)
            idx = idx[: int(np.argmin(inside)) if not inside.all() else m]
        idx = idx % m
        if idx.size == 0:
            continue
        seq = sig[idx]
        below = seq < cp.sigma - 1e-9 * L
        prefix = np.minimum.accumulate(np.r_[np.inf, seq[:-1]])     # lowest sigma passed before each point
        rise = seq > prefix + 1e-12 * L
        stop = below | rise
        if not stop.any():
            continue
        t = int(np.argmax(stop))
        if below[t]:
            k = int(idx[t])
        else:
            k = int(idx[int(np.argmin(seq[:t]))])    # first point of the lowest sigma before t (t >= 1 here)
        q = _config(ch.poses[k], ch.sigma[k])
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
    deaths / death_points: per grasp, the sigma (and critical point; None for the join of a continuous
        family at constant sigma) where its component first joins a component holding an older grasp
        (smaller sigma_0) or the outside (the "elder rule" of persistence: below it the component around the
        grasp holds only it and younger grasps, e.g. ripples of a perceived outline), or None.
    merges: every union in increasing sigma, (sigma, a, b) with a, b grasp indices or OUTSIDE: replaying
        those below sigma gives the components of F_sigma (see :func:`component_at`).
    records: every candidate examined (sigma, kind, side labels, the descents' results).
    tops: per grasp without an escape, the openings (m, increasing) of the local maxima of sigma over free space
        (``tops`` of :func:`assign_punctures`) from which closing descents reach its component (empty for the
        others): a component that ends at such maxima may be bounded (the fingers interlocked with the object,
        no escape at any opening); they do not prove it.
    """

    grasps: list
    found_by_descent: list
    punctures: list
    escapes: list
    uncertain: list
    deaths: list = field(default_factory=list)
    death_points: list = field(default_factory=list)
    absorbed_by: list = field(default_factory=list)
    merges: list = field(default_factory=list)
    records: list = field(default_factory=list)
    tops: list = field(default_factory=list)


def component_at(merges, n_grasps: int, k: int, sigma: float) -> frozenset:
    """The grasps (indices) in grasp k's component of the sublevel set F_sigma, from the merge events
    (sigma_e, a, b) of :class:`TopologyResult` with sigma_e < sigma; OUTSIDE (-1) is in it when the
    component has opened to the outside."""
    uf = DisjointSet([OUTSIDE, *range(n_grasps)])
    for s, a, b in merges:
        if s >= sigma:
            break
        for x in (a, b):
            if x not in uf:
                uf.add(x)
        uf.merge(a, b)
    return frozenset(x for x in uf.subset(k) if isinstance(x, (int, np.integer)))


def _minimum_from(res: DescentResult, L: float) -> CriticalPoint | None:
    """The immobilizing grasp at the end of a descent that stopped at a stationary point matching no known
    grasp: at least two touching fingers, every multiplier positive (pushing). None otherwise."""
    if res.status != "minimum" or len(res.contacts) < 2:
        return None
    mu_all = {f: res.multipliers.get(f, 0.0) for f in res.contacts}
    scale = max(1e-12, max(abs(m) for m in mu_all.values()))
    if min(mu_all.values()) < -1e-6 * scale:
        return None          # some finger would have to pull: not an equilibrium
    # fingers that merely touch with no force (multiplier ~ 0) are not part of the grasp
    fingers = tuple(sorted(f for f, m in mu_all.items() if m > 1e-6 * scale))
    if len(fingers) < 2:
        return None
    mu = np.array([mu_all[f] for f in fingers])
    return CriticalPoint(kind=TWO_FINGER if len(fingers) == 2 else THREE_FINGER, fingers=fingers,
                         contacts=tuple(float(res.contacts[f]) for f in fingers), pose=tuple(res.pose),
                         sigma=float(res.sigma), index=0, multipliers=tuple(float(m) for m in mu),
                         is_equilibrium=True)


def family_joins(desc: Descender, grasps: list[CriticalPoint], L: float) -> list[tuple[float, int, int]]:
    """Pairs of grasps with the same sigma_0 (within 1e-7 L) joined by a free straight path at that constant
    opening (fingers sliding along parallel flat sides or an arc: one continuous family; see
    :meth:`Descender.free_path`). Returns (sigma, i, j) events."""
    out = []
    joined = DisjointSet(range(len(grasps)))
    order = sorted(range(len(grasps)), key=lambda k: grasps[k].sigma)
    for a, i in enumerate(order):
        pairs = []
        for j in order[a + 1:]:
            if grasps[j].sigma - grasps[i].sigma > 1e-7 * L:
                break
            pairs.append((float(np.linalg.norm(desc._gq[i, :2] - desc._gq[j, :2])), j))
        for _, j in sorted(pairs):          # nearest first; skip pairs a shorter path already joined
            if joined.connected(i, j):
                continue
            if desc.free_path(desc._gq[i], desc._gq[j]):
                joined.merge(i, j)
                out.append((0.5 * (grasps[i].sigma + grasps[j].sigma), i, j))
    return out


def assign_punctures(contour: Contour, gripper: Gripper, grasps: list[CriticalPoint],
                     candidates: list[CriticalPoint], chains: list[ContactChain] | None = None,
                     max_rounds: int = 6, tops: list[CriticalPoint] = ()) -> TopologyResult:
    """For each grasp, its puncture among ``candidates`` (index-1 equilibria) and its escape, by descents on
    both sides of every candidate and a union-find merge in increasing sigma (see the module docstring).

    A side whose descent stops at a minimum that no known grasp matches reveals a grasp the enumeration
    missed: it is certified (two or more contacts, positive multipliers), added, and the check is run again
    with it, until no new minimum turns up (at most ``max_rounds``). A side that ends without an answer
    (stalled) makes every grasp whose answer lies above that candidate's sigma uncertain.

    ``tops``: local maxima of sigma over free space (see :func:`is_top`); for every grasp left without an escape,
    the result's ``tops`` lists those whose closing descents reach its component."""
    L = contour.size
    known = list(grasps)
    found = [False] * len(known)
    desc = Descender(contour, gripper, known, others=candidates, reuse=True)
    probes: list = []
    memo: dict = {}           # what the rounds share: side starts, flatness and family walks (grasp independent)

    def done(result: TopologyResult) -> TopologyResult:
        result.tops = component_tops(desc, contour, gripper, result, tops, chains, L)
        return result

    for round_ in range(max_rounds):
        if round_:                # round 0: the Descender was just built with these grasps
            desc.set_grasps(known, candidates)
        result, new = _one_pass(desc, contour, gripper, known, found, candidates, chains, L, probes, memo)
        if not new:
            # a grasp the candidates left without an escape (an index-1 point the enumeration missed, e.g.
            # the micro-saddle between ripple twins): probe its neighbourhood for where it joins. Below a physical
            # bound above sigma_max an escape may lie beyond sigma_max; a gripper without a bound (a parallel jaw
            # whose fixed pair can be trapped around a neck) is always probed: "no escape" is then no proof of a cage
            bound = gripper.caging_bound(contour.diameter)
            lost = [k for k in range(len(known)) if result.escapes[k] is None
                    and (gripper.sigma_max > bound or np.isinf(bound)) and not any(p[1] == k for p in probes)]
            extra = probe_joins(desc, known, lost, L) if lost else []
            if not extra:
                return done(result)
            log.info("topological check: %d probe joins for %d grasps without an escape", len(extra), len(lost))
            probes += extra
            continue
        added = 0
        for cp in new:
            if desc._match(np.r_[cp.pose, cp.sigma], tol=1e-4) == UNKNOWN and not any(
                    _same_config(gripper, cp, o, L) for o in known[len(grasps):]):
                known.append(cp)
                found.append(True)
                added += 1
        log.info("topological check round %d: %d minima found by descent (%d new)", round_ + 1, len(new), added)
        if not added:
            return done(result)
    log.warning("topological check: new minima still turning up after %d rounds", max_rounds)
    return done(result)


def is_top(cp: CriticalPoint, rtol: float = 1e-6) -> bool:
    """A local maximum of sigma over free space: a maximum of sigma on its contact stratum where every touching
    finger pulls (all multipliers negative, the KKT condition of a maximum): the gripper cannot open further there
    while its fingers stay out of the object. Either a three-finger maximum of F_123 (index 1 on its chain), or a
    two-finger maximum of X_ij (index 2 on the two-dimensional stratum, a non-degenerate Hessian; the third finger
    is strictly free there, see :func:`planner.strata2.two_finger_critical_points`), e.g. two fingers pulling at
    the far corners of a cavity of the object, the third finger clear of it."""
    if cp.is_equilibrium or not cp.multipliers:
        return False
    if cp.kind == THREE_FINGER:
        if cp.index != 1:
            return False
    elif cp.kind == TWO_FINGER:
        if cp.index != 2 or cp.degenerate:
            return False
    else:
        return False
    mu = np.asarray(cp.multipliers, float)
    return bool(mu.max() < -rtol * np.abs(mu).max())


# a two-finger top's starts: steps along these unit directions (ds_i, ds_j) of its stratum, both signs (at a
# non-degenerate maximum of X_ij every direction descends)
_TOP_DIRECTIONS = ((1.0, 0.0), (0.0, 1.0), (0.5 ** 0.5, 0.5 ** 0.5), (0.5 ** 0.5, -(0.5 ** 0.5)))


def top_starts(contour: Contour, gripper: Gripper, cp: CriticalPoint, chains: list[ContactChain] | None,
               L: float | None = None) -> list[tuple[np.ndarray, dict]]:
    """Starting configurations (q, contacts) just below a top (:func:`is_top`): for a three-finger maximum its
    :func:`side_starts` (the neighbouring points of its chain); for a two-finger maximum of X_ij the
    :func:`side_starts` along each of ``_TOP_DIRECTIONS`` (a two-finger maximum has no descent direction of its
    own: every direction of its stratum descends)."""
    if cp.kind != TWO_FINGER:
        return side_starts(contour, gripper, cp, chains, L=L)
    starts = []
    for e in _TOP_DIRECTIONS:
        starts += side_starts(contour, gripper, replace(cp, descent_directions=(e,)), chains, L=L)
    return starts


def component_tops(desc: Descender, contour: Contour, gripper: Gripper, result: TopologyResult,
                   tops: list[CriticalPoint], chains: list[ContactChain] | None, L: float) -> list[tuple]:
    """Per grasp of ``result`` without an escape: the openings (m, increasing) of the ``tops`` (local maxima of
    sigma over free space) from which a closing descent (monotone, checked free) ends in its component of
    F_sigma at the top's sigma; () for every other grasp. Only diagnostic: a component with such maxima may
    still open elsewhere; that it is bounded is not proven."""
    n = len(result.grasps)
    out: list[tuple] = [()] * n
    lost = {k for k in range(n) if result.escapes[k] is None}
    if not lost or not tops:
        return out
    for cp in sorted(tops, key=lambda c: c.sigma):
        reached: set[int] = set()
        for q0, act in top_starts(contour, gripper, cp, chains, L=L):
            lab = desc.run(q0, act, record=False).label
            if isinstance(lab, (int, np.integer)) and 0 <= lab < n:
                reached |= {int(k) for k in component_at(result.merges, n, int(lab), cp.sigma) if k >= 0}
        for k in sorted(reached & lost):
            out[k] = out[k] + (float(cp.sigma),)
    return out


PROBE = "probe"   # kind of the pseudo critical point of a probe join (an upper bound on the join's sigma)


def probe_joins(desc: Descender, known: list[CriticalPoint], which: list[int], L: float,
                deltas=(1e-6, 1e-5, 1e-4, 1e-3), directions: int = 24) -> list[tuple]:
    """Where grasps ``which`` join another component, by probing: from grasp k's configuration q_k, straight
    free segments that rise to sigma_0 + delta (delta in ``deltas`` x L, smallest first), each checked free by
    :meth:`Descender.free_path`, then a closing descent from their end. A descent ending in another grasp j or
    outside proves that k and j share a component of F at sigma_0 + delta: an upper bound on where k's cage
    opens (exact to delta). Returns (sigma, k, j, q) events, the first found per grasp."""
    out = []
    for k in which:
        gk = known[k]
        qk = np.r_[gk.pose, gk.sigma]
        rng = np.random.default_rng(k)
        u = rng.normal(size=(directions, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        found = None
        for dl in deltas:
            # raising sigma by delta frees each finger by about delta: moves of that order stay free
            for scale in (0.5, 1.0, 2.0, 4.0):
                r = scale * dl * L
                for v in u:
                    q = qk + np.array([r * v[0], r * v[1], r * v[2] / L, dl * L])
                    if desc.signed_gaps(q)[0].min() < 0 or not desc.free_path(qk, q):
                        continue
                    res = desc.run(q, record=False)
                    if res.label not in (k, UNKNOWN):
                        found = (gk.sigma + dl * L, k, int(res.label), q)
                        break
                if found:
                    break
            if found:
                break
        if found:
            out.append(found)
    return out


def _same_config(gripper: Gripper, a: CriticalPoint, b: CriticalPoint, L: float) -> bool:
    pa = np.asarray(gripper.canonical_pose(a.pose)[0])
    pb = np.asarray(gripper.canonical_pose(b.pose)[0])
    period = gripper.symmetry_period
    dth = (pa[2] - pb[2] + 0.5 * period) % period - 0.5 * period
    return float(np.linalg.norm([pa[0] - pb[0], pa[1] - pb[1], L * dth, a.sigma - b.sigma])) < 1e-4 * L


FAMILY = "family"   # kind of the pseudo critical point where a continuous family joins another component


def _family_point(grasp: CriticalPoint, sigma: float, q=None) -> CriticalPoint:
    """The event where a continuous family of grasps joins another component, at the family's own opening:
    it has no critical point of its own, so it is reported as a point of kind "family" (index 1)."""
    pose = tuple(float(v) for v in (q[:3] if q is not None else grasp.pose))
    return CriticalPoint(kind=FAMILY, fingers=grasp.fingers, contacts=grasp.contacts, pose=pose, sigma=float(sigma),
                         index=1, multipliers=grasp.multipliers, is_equilibrium=True, degenerate=True)


def _kept(memo: dict | None, tag: str, obj, make):
    """make() for ``obj`` (a critical point), computed once per ``memo`` (kept with the object itself, so an id
    reused by a new object is not mistaken for it); without a memo, make()."""
    if memo is None:
        return make()
    key = (tag, id(obj))
    hit = memo.get(key)
    if hit is None or hit[0] is not obj:
        hit = memo[key] = (obj, make())
    return hit[1]


def _one_pass(desc, contour, gripper, known, found, candidates, chains, L, probes=(), memo=None):
    """One round of the topological check with the grasps ``known``; ``memo`` (see :func:`_kept`) carries what
    does not depend on the known grasps from round to round."""
    n = len(known)
    uf = DisjointSet([OUTSIDE, *range(n)])
    punct: list = [None] * n
    escape: list = [None] * n
    uncertain: list = [None] * n
    records: list = []
    new: list[CriticalPoint] = []
    floor = min((gp.sigma for gp in known), default=np.inf)
    death: list = [None] * n          # sigma of the elder-rule death
    death_cp: list = [None] * n       # the critical point there
    absorbed_by: list = [None] * n    # the elder it joined there (OUTSIDE, a grasp, or UNKNOWN)
    merges: list = []
    # elder rule: each root remembers its oldest member's sigma_0 (OUTSIDE and unresolved sides count as oldest)
    age = {OUTSIDE: -np.inf, **{k: known[k].sigma for k in range(n)}}
    elder = {OUTSIDE: OUTSIDE, **{k: k for k in range(n)}}

    def union(a, b, cp) -> list[int]:
        """Merge the components of labels a and b at critical point cp; returns the grasps it punctures."""
        for lab in (a, b):
            if lab not in uf:
                uf.add(lab)
                elder[lab] = lab
        ra, rb = uf[a], uf[b]
        if ra == rb:
            return []
        out_root = uf[OUTSIDE]
        of = []
        for gi in range(n):
            root = uf[gi]
            if root not in (ra, rb):
                continue
            if punct[gi] is None:
                punct[gi] = cp
                of.append(gi)
            if escape[gi] is None and out_root in (ra, rb) and root != out_root:
                escape[gi] = cp
        ea, eb = elder[ra], elder[rb]
        older, younger = (ea, eb) if age.get(ea, -np.inf) <= age.get(eb, -np.inf) else (eb, ea)
        if isinstance(younger, (int, np.integer)) and younger >= 0 and death[younger] is None:
            death[younger] = cp.sigma
            death_cp[younger] = cp
            absorbed_by[younger] = older if isinstance(older, (int, np.integer)) else UNKNOWN
        uf.merge(a, b)
        elder[uf[a]] = older
        merges.append((cp.sigma, a, b))
        return of

    # continuous families: joined members (a straight path at constant sigma) and where a family leads
    events = [(s, 0, (i, j, _family_point(known[i], s))) for s, i, j in family_joins(desc, known, L)]
    for k, gp in enumerate(known):
        if _kept(memo, "flat", gp, lambda gp=gp: is_flat(gripper, contour, gp)):
            for link in walk_family(desc, gp, memo=memo):
                if link.label != k:
                    events.append((link.sigma, 0, (k, link.label, _family_point(gp, link.sigma, link.q))))
    for sig, k, j, q in probes:
        pp = _family_point(known[k], sig, q)
        events.append((sig, 0, (k, j, CriticalPoint(kind=PROBE, fingers=pp.fingers, contacts=pp.contacts, pose=pp.pose,
                                                    sigma=pp.sigma, index=1, multipliers=pp.multipliers,
                                                    is_equilibrium=True))))
    events += [(cp.sigma, 1, cp) for cp in candidates if cp.sigma > floor]
    events.sort(key=lambda e: (e[0], e[1]))
    stalls: list[tuple[float, str]] = []
    for sigma, kind, item in events:
        if kind == 0:
            a, b, fp = item
            of = union(a, b, fp)
            records.append({"sigma": sigma, "kind": fp.kind, "sides": [str(a), str(b)], "puncture_of": of})
            continue
        cp = item
        if not stalls and all(p is not None for p in punct) and all(e is not None for e in escape) \
                and all(dd is not None for dd in death):
            break
        labels, ends = [], []
        for q0, act in _kept(memo, "sides", cp, lambda cp=cp: side_starts(contour, gripper, cp, chains, L=L)):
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
                    log.debug("%s", stalls[-1][1])   # summed up once per analysis (planner.analysis)
            labels.append(lab)
            ends.append(res)
        of = union(labels[0], labels[1], cp) if len(labels) == 2 else []
        records.append({"sigma": cp.sigma, "kind": cp.kind, "sides": [str(x) for x in labels], "puncture_of": of,
                        "ends": ends})
    for gi in range(n):
        top = escape[gi].sigma if escape[gi] is not None else np.inf
        for s_, why in stalls:
            if s_ <= top + 1e-12:
                uncertain[gi] = why
                break
    return TopologyResult(grasps=list(known), found_by_descent=list(found), punctures=punct, escapes=escape,
                          uncertain=uncertain, deaths=death, death_points=death_cp, absorbed_by=absorbed_by,
                          merges=merges, records=records), new
