"""Compiled kernel of the PLIST's span-pair pruning (numba, cached on disk beside this package).

The quartic slices of F_123 (:func:`planner.stratum3_plist._slice_linear`) keep a triple (slice a, span j, span
k) when the box of span j's third-finger image on slice a (the image of its Bezier hull, ``AP[a] + bezB[j]``)
overlaps span k's box. With numpy this was the (S, n, 3, 2) hull, its min/max over the three control points
and two broadcast overlap tests (against blocks of spans, then span by span): several full passes over S n
boxes. :func:`overlapping_triples` gives the same triples, in the same (lexicographic) order, in one pass,
taking the candidate spans of each hull box from a grid over the span boxes.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import trailing_zeros

__all__ = ["overlapping_triples"]

_GRID = 32
_MAX_CELLS = 48     # a hull box meeting more cells than this is tested against every span


@njit(cache=True)
def _cell(x, x0, inv, nc):
    """Grid cell of coordinate x (origin x0, 1 / cell side inv), clamped to [0, nc - 1] (monotone in x)."""
    c = math.floor((x - x0) * inv)
    if c < 0.0:
        return 0
    if c > nc - 1:
        return nc - 1
    return int(c)


@njit(cache=True)
def overlapping_triples(AP, bezB, bx):
    """Triples (a, j, k) (int64 arrays, lexicographic order) with the box of the three points ``AP[a] +
    bezB[j, p]`` (AP (S, 2), bezB (n, 3, 2); metres, object frame) overlapping span box ``bx[k]`` (n, 2, 2:
    [[xmin, ymin], [xmax, ymax]]), closed intervals: what ``np.nonzero`` of the full (S, n, n) overlap gives.

    The hull box is AP[a] + the min / max of bezB[j] (the same floats as the min / max of the three sums:
    rounding is monotone). Candidate spans k come from a 32 x 32 grid over the span boxes (per cell a bitset of
    the spans whose box meets it; a box meeting a cell range the hull box also meets is a candidate, so no
    overlapping span is missed), in increasing k, each then tested exactly."""
    S = AP.shape[0]
    n = bezB.shape[0]
    nw = (n + 63) // 64
    gx0 = np.inf
    gy0 = np.inf
    gx1 = -np.inf
    gy1 = -np.inf
    for k in range(n):
        gx0 = min(gx0, bx[k, 0, 0])
        gy0 = min(gy0, bx[k, 0, 1])
        gx1 = max(gx1, bx[k, 1, 0])
        gy1 = max(gy1, bx[k, 1, 1])
    G = _GRID
    invx = G / max(gx1 - gx0, 1e-300)
    invy = G / max(gy1 - gy0, 1e-300)
    bits = np.zeros((G, G, nw), np.uint64)
    one = np.uint64(1)
    for k in range(n):
        for ix in range(_cell(bx[k, 0, 0], gx0, invx, G), _cell(bx[k, 1, 0], gx0, invx, G) + 1):
            for iy in range(_cell(bx[k, 0, 1], gy0, invy, G), _cell(bx[k, 1, 1], gy0, invy, G) + 1):
                bits[ix, iy, k // 64] |= one << np.uint64(k % 64)
    # per span j: min / max of its hull image's control points
    rel = np.empty((n, 4))
    for j in range(n):
        rel[j, 0] = min(bezB[j, 0, 0], min(bezB[j, 1, 0], bezB[j, 2, 0]))
        rel[j, 1] = max(bezB[j, 0, 0], max(bezB[j, 1, 0], bezB[j, 2, 0]))
        rel[j, 2] = min(bezB[j, 0, 1], min(bezB[j, 1, 1], bezB[j, 2, 1]))
        rel[j, 3] = max(bezB[j, 0, 1], max(bezB[j, 1, 1], bezB[j, 2, 1]))
    acc = np.empty(nw, np.uint64)
    cap = 1024
    oa = np.empty(cap, np.int64)
    oj = np.empty(cap, np.int64)
    ok = np.empty(cap, np.int64)
    m = 0
    for a in range(S):
        px = AP[a, 0]
        py = AP[a, 1]
        for j in range(n):
            lx = px + rel[j, 0]
            hx = px + rel[j, 1]
            ly = py + rel[j, 2]
            hy = py + rel[j, 3]
            if lx > gx1 or hx < gx0 or ly > gy1 or hy < gy0:
                continue                   # meets no span box
            ix0, ix1 = _cell(lx, gx0, invx, G), _cell(hx, gx0, invx, G)
            iy0, iy1 = _cell(ly, gy0, invy, G), _cell(hy, gy0, invy, G)
            if (ix1 - ix0 + 1) * (iy1 - iy0 + 1) > _MAX_CELLS:
                for w in range(nw):
                    acc[w] = ~np.uint64(0)
            else:
                for w in range(nw):
                    acc[w] = np.uint64(0)
                for ix in range(ix0, ix1 + 1):
                    for iy in range(iy0, iy1 + 1):
                        for w in range(nw):
                            acc[w] |= bits[ix, iy, w]
            for w in range(nw):
                word = acc[w]
                while word != np.uint64(0):
                    k = w * 64 + int(trailing_zeros(word))
                    word &= word - one              # clear the lowest set bit
                    if k >= n:
                        break
                    if lx <= bx[k, 1, 0] and hx >= bx[k, 0, 0] and ly <= bx[k, 1, 1] and hy >= bx[k, 0, 1]:
                        if m == cap:
                            cap *= 2
                            na = np.empty(cap, np.int64)
                            nj = np.empty(cap, np.int64)
                            nk = np.empty(cap, np.int64)
                            na[:m] = oa[:m]
                            nj[:m] = oj[:m]
                            nk[:m] = ok[:m]
                            oa, oj, ok = na, nj, nk
                        oa[m] = a
                        oj[m] = j
                        ok[m] = k
                        m += 1
    return oa[:m], oj[:m], ok[:m]
