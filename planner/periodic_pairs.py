"""Pairs of points closer than a tolerance in the max-norm on a periodic box (curve parameters wrap at n).

:func:`close_pairs` gives the pairs ``scipy.spatial.cKDTree(pts, boxsize=box).query_pairs(tol, p=np.inf)``
gives, for the tiny tolerances the planner merges duplicates with (1e-8 span), by a sort on the first
coordinate instead of a tree: building and querying a k-d tree of a few thousand PLIST points costs about
4 ms, the sort about 0.2 ms, and almost no pair is ever found.
"""
from __future__ import annotations

import numpy as np

__all__ = ["close_pairs"]


def _gap(x: np.ndarray, y: np.ndarray, box: float) -> np.ndarray:
    """Periodic |x - y| for coordinates in [0, box)."""
    d = np.abs(x - y)
    return np.minimum(d, box - d)


def close_pairs(pts: np.ndarray, tol: float, box) -> np.ndarray:
    """Index pairs (k, 2), i < j, of the points ``pts`` (m, d) with coordinates in [0, box) whose periodic
    max-norm distance is at most ``tol``; ``box``: the period (scalar, or one per coordinate). Rows in
    lexicographic order. Assumes tol < box / 2."""
    pts = np.asarray(pts, float)
    m, d = pts.shape
    boxes = np.broadcast_to(np.asarray(box, float), (d,))
    if m < 2:
        return np.zeros((0, 2), np.int64)
    x = pts[:, 0]
    order = np.argsort(x, kind="stable")
    xs = x[order]
    # the window on the first coordinate, a little wider than tol (the exact test follows); the points near
    # 0 appear again one period up, so that pairs across the wrap are found from their upper member
    w = tol * (1 + 1e-9) + 1e-300
    wrap = int(np.searchsorted(xs, w, side="right"))
    ext = np.concatenate([xs, xs[:wrap] + boxes[0]])
    hi = np.searchsorted(ext, xs + w, side="right")
    cnt = np.maximum(hi - np.arange(m) - 1, 0)
    total = int(cnt.sum())
    if total == 0:
        return np.zeros((0, 2), np.int64)
    rows = np.repeat(np.arange(m), cnt)
    cols = rows + 1 + (np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    a = order[rows]
    b = order[cols % m]
    keep = a != b
    a, b = a[keep], b[keep]
    near = np.ones(a.size, bool)
    for k in range(d):
        near &= _gap(pts[a, k], pts[b, k], float(boxes[k])) <= tol
    pairs = np.sort(np.c_[a[near], b[near]], axis=1)
    if pairs.size == 0:
        return np.zeros((0, 2), np.int64)
    return np.unique(pairs, axis=0).astype(np.int64)
