"""Compiled kernel of the PLIST's span-pair pruning (numba, cached on disk beside this package).

The quartic slices of F_123 (:func:`planner.stratum3_plist._slice_linear`) keep a triple (slice a, span j, span
k) when the box of span j's third-finger image on slice a (the image of its Bezier hull, ``AP[a] + bezB[j]``)
overlaps span k's box. With numpy this was the (S, n, 3, 2) hull, its min/max over the three control points
and two broadcast overlap tests (against blocks of spans, then span by span): several full passes over S n
boxes. :func:`overlapping_triples` gives the same triples, in the same (lexicographic) order, in one pass.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["overlapping_triples"]


@njit(cache=True)
def overlapping_triples(AP, bezB, bx, block):
    """Triples (a, j, k) (int64 arrays, lexicographic order) with the box of the three points ``AP[a] +
    bezB[j, p]`` (AP (S, 2), bezB (n, 3, 2); metres, object frame) overlapping span box ``bx[k]`` (n, 2, 2:
    [[xmin, ymin], [xmax, ymax]]), closed intervals: what ``np.nonzero`` of the full (S, n, n) overlap gives.
    Span boxes are first tested in unions of ``block`` consecutive spans (an exact prefilter: a span's box
    lies in its block's). The sums and the min/max are the numpy ones (the same floats)."""
    S = AP.shape[0]
    n = bezB.shape[0]
    nb = (n + block - 1) // block
    bb = np.empty((nb, 4))
    for q in range(nb):
        bb[q, 0] = np.inf
        bb[q, 1] = np.inf
        bb[q, 2] = -np.inf
        bb[q, 3] = -np.inf
        for k in range(q * block, min(n, (q + 1) * block)):
            bb[q, 0] = min(bb[q, 0], bx[k, 0, 0])
            bb[q, 1] = min(bb[q, 1], bx[k, 0, 1])
            bb[q, 2] = max(bb[q, 2], bx[k, 1, 0])
            bb[q, 3] = max(bb[q, 3], bx[k, 1, 1])
        # a short last block is padded with copies of the last span (as the numpy code): same union
    cap = 1024
    oa = np.empty(cap, np.int64)
    oj = np.empty(cap, np.int64)
    ok = np.empty(cap, np.int64)
    m = 0
    for a in range(S):
        px = AP[a, 0]
        py = AP[a, 1]
        for j in range(n):
            x0 = px + bezB[j, 0, 0]
            x1 = px + bezB[j, 1, 0]
            x2 = px + bezB[j, 2, 0]
            y0 = py + bezB[j, 0, 1]
            y1 = py + bezB[j, 1, 1]
            y2 = py + bezB[j, 2, 1]
            lx = min(x0, min(x1, x2))
            hx = max(x0, max(x1, x2))
            ly = min(y0, min(y1, y2))
            hy = max(y0, max(y1, y2))
            for q in range(nb):
                if not (lx <= bb[q, 2] and hx >= bb[q, 0] and ly <= bb[q, 3] and hy >= bb[q, 1]):
                    continue
                for k in range(q * block, min(n, (q + 1) * block)):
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
