"""Compiled kernel of the cage slice's free-cell test (numba, cached on disk beside this package).

The cage slice (planner.target.cage_slice) marks a grid cell (x_i, y_j, theta_t) free when no finger centre
lies inside the object's occupancy raster. The pixel indices of each finger are separable (a column per
(i, t), a row per (j, t)); numpy gathers a full (nx, ny, nt) boolean array per finger for this, which was the
largest single cost of a caging target on real outlines. This kernel walks the cells once and stops at the
first finger inside; its answer is the same boolean array, bit for bit (the indices are computed by the
caller exactly as before).
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["free_cells"]


@njit(cache=True)
def free_cells(img, col, row):
    """free[i, j, t] = no finger k has img[row[j, t, k], col[i, t, k]] set. img: (H, W) uint8 raster;
    col: (nx, nt, nf) int64 column indices; row: (ny, nt, nf) int64 row indices (both clipped onto img)."""
    nx, nt, nf = col.shape
    ny = row.shape[0]
    free = np.ones((nx, ny, nt), np.bool_)
    for i in range(nx):
        for j in range(ny):
            for t in range(nt):
                for k in range(nf):
                    if img[row[j, t, k], col[i, t, k]] > 0:
                        free[i, j, t] = False
                        break
    return free
