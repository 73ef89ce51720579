"""Linking the PLIST into the chains of F_123 (paper, Figure 3; see :mod:`planner.stratum3`): the cube
construction (points sharing a cube of side 1/N in the periodic (s_0, s_1, s_2) space are joined), traces
through irregular cubes by continuation, arcs completed to their ends (sigma -> 0) and long fixed-pair links
subdivided. Gives :func:`three_finger_stratum`: one :class:`planner.types.ContactChain` per component.
"""
from __future__ import annotations

import logging
import math

import numpy as np
from scipy.spatial import cKDTree

from .contour import Contour
from .grippers import Gripper
from .stratum3_equations import RES_TOL, Equations, check_inputs, unwrap_diff, walk_to, wrap
from .stratum3_plist import DEFAULT_SAMPLES_PER_SPAN, Plist, compute_plist
from .types import ContactChain

__all__ = ["three_finger_stratum"]

log = logging.getLogger("planner.stratum3")  # the stratum's one logger, as before the split (issue 12)

_GRID_TOL = 1e-8           # |s N - round(s N)| below this: the parameter is on a grid plane
_ARRIVE_TOL = 1e-8        # curve parameter: a trace's corrector this close to a PLIST point has arrived there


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

    def __init__(self, eq: Equations, h: float, pl: Plist):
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
        d, q = self.tree.query(wrap(z[:, 4:7], n), k=kq, distance_upper_bound=1.3 * float(ds.max()) + 1e-12)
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
        zq[:, 4:7] = z[r, 4:7] + unwrap_diff(zq[:, 4:7] - z[r, 4:7], n)
        zq[:, 2] = z[r, 2] + unwrap_diff(zq[:, 2] - z[r, 2], 2 * np.pi)
        tq = pl.tau[qq] * direction[r, None]
        ahead = np.einsum("ij,ij->i", tq[:, 4:7], zq[:, 4:7] - z[r, 4:7])
        same = np.einsum("ij,ij->i", tq[:, 4:7], t[r, 4:7]) > 0
        keep = same & (ahead >= -1e-12)
        r, qq, zq, tq, ahead = r[keep], qq[keep], zq[keep], tq[keep], ahead[keep]
        if r.size == 0:
            return out
        zc, err = eq.correct(z[r], tq, zq)
        hit = (err < RES_TOL) & (np.abs(zc[:, 4:7] - zq[:, 4:7]).max(axis=1) < _ARRIVE_TOL)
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


def _cube_keys(pl: Plist, n: int):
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


def _decode(key: np.ndarray, pl: Plist, n: int) -> np.ndarray:
    M = n * pl.N
    out = np.zeros((key.size, len(pl.sliced)), np.int64)
    k = key.copy()
    for a in range(len(pl.sliced)):
        out[:, a] = k % M
        k //= M
    return out


def _link(eq: Equations, pl: Plist) -> tuple[np.ndarray, dict[int, list]]:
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
    rel = unwrap_diff(s0 - corner, n)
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


def _subdivide(eq: Equations, zs: list[np.ndarray], closed: list[bool], h: float) -> list[np.ndarray]:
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
        far = np.nonzero(np.abs(unwrap_diff(z[B, 4:7] - z[A, 4:7], eq.n)).max(axis=1) > h * (1 + 1e-9))[0]
        which.extend((ci, int(a)) for a in far)
        za.append(z[A[far]])
        zb.append(z[B[far]])
    if not which:
        return zs
    paths, reached = walk_to(eq, np.concatenate(za), np.concatenate(zb), np.ones(len(which)), 0.5 * h)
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
    seen = [False] * m
    nx = nxt.tolist()          # Python lists: the walk is element by element

    def walk(p):
        """Follow nxt from p until an end or an already-visited point; returns (path, last q)."""
        path, q = [], p
        while q >= 0 and not seen[q]:
            seen[q] = True
            path.append(q)
            q = nx[q]
        return np.array(path, dtype=np.int64), q

    out = []
    for p in np.nonzero(prev < 0)[0].tolist():  # arcs, from their first point
        if not seen[p]:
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
        if np.abs(unwrap_diff(z[4:7] - out[-1][4:7], n)).max() >= 0.5 * h:
            out.append(z)
    if len(path) > 1:
        out.append(path[-1])
    return out


def _extend_arcs(eq: Equations, pl: Plist, nxt: np.ndarray, ends: dict[int, list]):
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
        return s0 - unwrap_diff(s0 - corner, n)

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
    check_inputs(contour, gripper, samples_per_span)
    eq, pl = compute_plist(contour, gripper, int(samples_per_span))
    nxt, ends = _link(eq, pl)
    links, zs = _extend_arcs(eq, pl, nxt, ends)
    zs = _subdivide(eq, zs, [bool(c) for _, c in links], 1.0 / pl.N)
    chains = [ContactChain(s=z[:, 4:7].copy(), sigma=z[:, 3].copy(), poses=z[:, :3].copy(), closed=bool(closed))
              for z, (_, closed) in zip(zs, links)]
    log.info("F_123: %d PLIST points, %d chains (%d closed)", pl.z.shape[0], len(chains),
             sum(c.closed for c in chains))
    return chains
