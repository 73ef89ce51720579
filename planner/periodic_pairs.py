"""Pairs of points closer than a tolerance in the max-norm on a periodic box (curve parameters wrap at n).

:func:`close_pairs` gives the pairs ``scipy.spatial.cKDTree(pts, boxsize=box).query_pairs(tol, p=np.inf)``
gives, for the tiny tolerances the planner merges duplicates with (1e-8 span), by a sort instead of a tree:
building and querying a k-d tree of a few thousand PLIST points costs about 4 ms, the sort well under 1 ms, and
almost no pair is ever found.
"""
from __future__ import annotations

import itertools

import numpy as np

__all__ = ["close_pairs"]


def _gap(x: np.ndarray, y: np.ndarray, box: float) -> np.ndarray:
    """Periodic |x - y| for coordinates in [0, box) (the tree's wrapped difference)."""
    d = np.abs(x - y)
    return np.minimum(d, box - d)


def close_pairs(pts: np.ndarray, tol: float, box) -> np.ndarray:
    """Index pairs (k, 2), i < j, of the points ``pts`` (m, d) with coordinates in [0, box) whose periodic
    max-norm distance is at most ``tol``; ``box``: the period (scalar, or one per coordinate). Rows in
    lexicographic order. Assumes tol < box / 4.

    Candidates are the pairs whose coordinate sums differ by at most d tol (a superset of the close pairs that do
    not wrap; the sum, unlike one coordinate, is not shared by the many PLIST points on one slice plane); a point
    within tol of 0 in some coordinates also enters shifted up by one period in each combination of them, which
    finds the pairs across the wrap. Every candidate is then tested exactly."""
    pts = np.asarray(pts, float)
    m, d = pts.shape
    boxes = np.broadcast_to(np.asarray(box, float), (d,)).copy()
    if m < 2:
        return np.zeros((0, 2), np.int64)
    w = tol * (1 + 1e-6) + 1e-12 * float(boxes.max())
    low = pts < w
    src = [np.arange(m)]
    shifted = [pts]
    rows = np.nonzero(low.any(axis=1))[0]
    for r in rows:
        dims = np.nonzero(low[r])[0]
        for k in range(1, len(dims) + 1):
            for combo in itertools.combinations(dims, k):
                p = pts[r].copy()
                p[list(combo)] += boxes[list(combo)]
                src.append(np.array([r]))
                shifted.append(p[None, :])
    idx = np.concatenate(src)
    allp = np.concatenate(shifted)
    key = allp.sum(axis=1)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    M = len(ks)
    hi = np.searchsorted(ks, ks + d * w, side="right")
    cnt = np.maximum(hi - np.arange(M) - 1, 0)
    total = int(cnt.sum())
    if total == 0:
        return np.zeros((0, 2), np.int64)
    first = np.repeat(np.arange(M), cnt)
    second = first + 1 + (np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    a = idx[order[first]]
    b = idx[order[second]]
    keep = a != b
    a, b = a[keep], b[keep]
    near = np.ones(a.size, bool)
    for k in range(d):
        near &= _gap(pts[a, k], pts[b, k], float(boxes[k])) <= tol
    pairs = np.sort(np.c_[a[near], b[near]], axis=1)
    if pairs.size == 0:
        return np.zeros((0, 2), np.int64)
    return np.unique(pairs, axis=0).astype(np.int64)
