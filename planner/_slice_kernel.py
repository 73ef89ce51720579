"""Compiled kernels of the cage slice's labelling (numba, cached on disk beside this package).

The cage slice (planner.cage_slice.cage_slice) labels the free cells of an (x, y, theta) grid, joins the
components across the theta seam, and picks in each examined component its first deepest cell (chamfer
taxicab distance) and a few cells at seeded ranks for the check descents. With scipy this was
``ndimage.label`` + a gather + ``ndimage.distance_transform_cdt`` + ``np.unique`` + ``ndimage.value_indices``:
several full passes over the grid and a list of index arrays per component, the largest cost of the fine
local slices of a target (millions of cells). These kernels give the same arrays, bit for bit:

* :func:`label6`: ``ndimage.label`` with its default structure (6 face neighbours), the same label values
  (scipy merges union-find roots into the smaller label and numbers the roots in increasing order, so a
  component's label is the rank of its first cell in C order among the components' first cells);
* :func:`taxicab_distance`: ``ndimage.distance_transform_cdt(free, metric="taxicab")``: the L1 distance of
  each cell to the nearest non-free cell inside the array (the array's border is not background; -1
  everywhere when there is none), by separable forward/backward sweeps, exact on a box grid;
* :func:`relabel_count`: the final labels in place (scipy's numbering, then the seam's roots: one table) and the
  cell count of each label;
* :func:`component_picks`: for each examined label, the C-order flat index of its first cell of maximal
  distance (``np.argmax`` over ``value_indices``' C-ordered members) and of its members at given ranks.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["label6", "taxicab_distance", "relabel_count", "component_picks"]


@njit(cache=True)
def _find(parent, a):
    while parent[a] != a:
        a = parent[a]
    return a


@njit(cache=True)
def _union(parent, a, b):
    """Join the sets of provisional labels a and b under the smaller root; returns it."""
    ra = _find(parent, a)
    rb = _find(parent, b)
    r = ra if ra < rb else rb
    parent[ra] = r
    parent[rb] = r
    # path compression towards r
    while parent[a] != r:
        nxt = parent[a]
        parent[a] = r
        a = nxt
    while parent[b] != r:
        nxt = parent[b]
        parent[b] = r
        b = nxt
    return r


@njit(cache=True)
def label6(free):
    """Connected components of the True cells of a 3-d boolean array, 6-connected, numbered 1..n by the C
    order of their first cell (as scipy.ndimage.label). Returns (provisional labels int32, final int32, n):
    the labels are ``final[provisional]`` (0 off the True cells), left to the caller's one relabelling pass
    (:func:`relabel_count`)."""
    nx, ny, nt = free.shape
    lab = np.zeros((nx, ny, nt), np.int32)
    parent = np.zeros(16, np.int64)
    nxt = 1
    for i in range(nx):
        for j in range(ny):
            for t in range(nt):
                if not free[i, j, t]:
                    continue
                cur = 0
                if i > 0 and lab[i - 1, j, t] > 0:
                    cur = lab[i - 1, j, t]
                if j > 0 and lab[i, j - 1, t] > 0:
                    b = lab[i, j - 1, t]
                    cur = b if cur == 0 else _union(parent, cur, b)
                if t > 0 and lab[i, j, t - 1] > 0:
                    b = lab[i, j, t - 1]
                    cur = b if cur == 0 else _union(parent, cur, b)
                if cur == 0:
                    if nxt >= len(parent):
                        grown = np.zeros(2 * len(parent), np.int64)
                        grown[:len(parent)] = parent
                        parent = grown
                    parent[nxt] = nxt
                    cur = nxt
                    nxt += 1
                lab[i, j, t] = cur
    # roots in increasing order get 1, 2, ...; a root is the smallest provisional label of its set
    final = np.zeros(nxt, np.int32)
    n = 0
    for k in range(1, nxt):
        r = _find(parent, k)
        if r == k:
            n += 1
            final[k] = n
        else:
            final[k] = final[r]
    return lab, final, n


@njit(cache=True)
def taxicab_distance(free):
    """L1 distance (int32) of each cell to the nearest False cell of the array (0 on False cells), the
    array's outside not counting as False; -1 everywhere when no cell is False. Separable: the 1-d
    transform min_k f(k) + |i - k| along each axis in turn (a forward and a backward sweep of +1 steps)."""
    nx, ny, nt = free.shape
    big = np.int32(1 << 29)
    d = np.empty((nx, ny, nt), np.int32)
    m = ny * nt
    fr = free.reshape(nx, m)
    dd = d.reshape(nx, m)
    for i in range(nx):
        for q in range(m):
            dd[i, q] = big if fr[i, q] else 0
    # along x (rows of ny * nt contiguous cells)
    for i in range(1, nx):
        for q in range(m):
            dd[i, q] = min(dd[i, q], dd[i - 1, q] + 1)
    for i in range(nx - 2, -1, -1):
        for q in range(m):
            dd[i, q] = min(dd[i, q], dd[i + 1, q] + 1)
    # along y, then theta
    for i in range(nx):
        for j in range(1, ny):
            for t in range(nt):
                d[i, j, t] = min(d[i, j, t], d[i, j - 1, t] + 1)
        for j in range(ny - 2, -1, -1):
            for t in range(nt):
                d[i, j, t] = min(d[i, j, t], d[i, j + 1, t] + 1)
    for i in range(nx):
        for j in range(ny):
            for t in range(1, nt):
                d[i, j, t] = min(d[i, j, t], d[i, j, t - 1] + 1)
            for t in range(nt - 2, -1, -1):
                d[i, j, t] = min(d[i, j, t], d[i, j, t + 1] + 1)
    if d.max() >= big:      # no False cell (with one, every cell of the box is at a finite distance)
        d[:] = -1
    return d


@njit(cache=True)
def relabel_count(labels, table):
    """labels[...] = table[labels] in place (int32) and the cell count of each value 0..len(table)-1."""
    nx, ny, nt = labels.shape
    counts = np.zeros(len(table), np.int64)
    for i in range(nx):
        for j in range(ny):
            for t in range(nt):
                r = table[labels[i, j, t]]
                labels[i, j, t] = r
                counts[r] += 1
    return counts


@njit(cache=True)
def component_picks(labels, dist, slot, ranks):
    """For each label l with slot[l] = s >= 0: deepest[s] = C-order flat index of the first cell of label l
    with the largest ``dist``; picks[s, c] = flat index of its member of C-order rank ranks[s, c] (ranks -1:
    none, left -1)."""
    nx, ny, nt = labels.shape
    m, nc = ranks.shape
    deepest = np.full(m, -1, np.int64)
    best = np.full(m, -(1 << 62), np.int64)
    seen = np.zeros(m, np.int64)
    picks = np.full((m, nc), -1, np.int64)
    f = 0
    for i in range(nx):
        for j in range(ny):
            for t in range(nt):
                lab = labels[i, j, t]
                if lab > 0:
                    s = slot[lab]
                    if s >= 0:
                        v = dist[i, j, t]
                        if v > best[s]:
                            best[s] = v
                            deepest[s] = f
                        r = seen[s]
                        for c in range(nc):
                            if ranks[s, c] == r:
                                picks[s, c] = f
                        seen[s] = r + 1
                f += 1
    return deepest, picks
