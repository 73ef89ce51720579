"""Compiled kernel of the cage slice's free-cell test (numba, cached on disk beside this package).

The cage slice (planner.target.cage_slice) marks a grid cell (x_i, y_j, theta_t) free when no finger centre
lies inside the object's occupancy raster. The pixel indices of each finger are separable (a column per
(i, t), a row per (j, t)); numpy gathers a full (nx, ny, nt) boolean array per finger for this, which was the
largest single cost of a caging target on real outlines. This kernel sweeps each finger's raster column along
the cells of one (x, theta) line; its answer is the same boolean array, bit for bit (the indices are computed by the
caller exactly as before).
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["free_cells"]


@njit(cache=True)
def free_cells(img_t, col, row):
    """free[i, j, t] = no finger k has img[row[j, t, k], col[i, t, k]] set. img_t: (W, H) uint8, the raster
    transposed (C-contiguous, so a raster column is a contiguous line); col: (nx, nt, nf) int64 column indices;
    row: (ny, nt, nf) int64 row indices (both clipped onto the raster).

    For each (i, t, k) the cells j = 0..ny-1 read one raster column at rows that grow with j: a sweep along a
    contiguous line instead of a jump of a raster row per cell (the raster of a fine slice is megabytes)."""
    nx, nt, nf = col.shape
    ny = row.shape[0]
    free = np.ones((nx, ny, nt), np.bool_)
    row_t = np.empty((nt, nf, ny), np.int64)
    for j in range(ny):
        for t in range(nt):
            for k in range(nf):
                row_t[t, k, j] = row[j, t, k]
    for i in range(nx):
        for t in range(nt):
            for k in range(nf):
                line = img_t[col[i, t, k]]
                r = row_t[t, k]
                for j in range(ny):
                    if line[r[j]] > 0:
                        free[i, j, t] = False
    return free
