"""The object side of the brute-force reference (see :mod:`planner.bruteforce`): the dense polygon of the
point-finger contour, its exact signed distance (distance to the nearest segments, sign from a
point-in-polygon test), the signed-distance raster the sweep's free test looks fingers up in, and the
outline's turning over an arc (the error model's curvature). Lengths in m, object frame; distances are
positive outside the object.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["dense_polygon", "diameter", "polyline_signed_distance", "ExactSD", "Raster", "Turning"]


# ---------------------------------------------------------------------------------------------- geometry
def dense_polygon(contour, spacing: float | None = None) -> np.ndarray:
    """Dense counter-clockwise polygon of the contour (m), vertices about ``spacing`` apart."""
    _, p = contour.sample(16)
    if spacing is not None:
        seg = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
        per = int(math.ceil(16 * seg.max() / spacing))
        _, p = contour.sample(max(16, per))
    p = np.asarray(p, dtype=float)
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    if not abs(area) > 0:
        raise ValueError("contour encloses no area")
    return p[::-1].copy() if area < 0 else p


def diameter(pts: np.ndarray) -> float:
    """Largest distance between two points of ``pts`` (m): the farthest pair of their convex hull."""
    from scipy.spatial import ConvexHull
    from scipy.spatial.distance import pdist
    return float(pdist(pts[ConvexHull(pts).vertices]).max())


def _polyline_distance(poly: np.ndarray, q: np.ndarray, k: int = 3, tree=None) -> np.ndarray:
    """Distance (m) from points q (m, 2) to the closed polyline ``poly`` (the segments at its ``k`` vertices
    nearest to each point; the vertices are much closer together than the distances asked for)."""
    n = poly.shape[0]
    _, near = (cKDTree(poly) if tree is None else tree).query(q, k=k)
    near = near.reshape(q.shape[0], k)
    best = np.full(q.shape[0], np.inf)
    for c in range(k):
        for off in (-1, 0):
            s0 = (near[:, c] + off) % n
            a = poly[s0]
            ab = poly[(s0 + 1) % n] - a
            t = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300),
                        0.0, 1.0)
            np.minimum(best, np.linalg.norm(q - a - t[:, None] * ab, axis=1), out=best)
    return best


def _inside_polygon(poly: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Point-in-polygon test (bool per point of q) for the closed polygon ``poly``. The sign of a distance
    must come from a test like this, not from the side of the nearest segment: when the nearest point of the
    curve is a vertex at a sharp corner, the two segments that meet there are equally near and the side of
    (at least) one of them is wrong (r300 grown by 5 mm: a point 2.86 mm inside a concave corner got +2.86)."""
    from matplotlib.path import Path
    return Path(poly).contains_points(q)


def polyline_signed_distance(poly: np.ndarray, q: np.ndarray, k: int = 3):
    """Distance (m) from points q (m, 2) to the closed CCW polyline ``poly`` and its sign (+1 outside, from
    a point-in-polygon test)."""
    return _polyline_distance(poly, q, k), np.where(_inside_polygon(poly, q), -1.0, 1.0)


class ExactSD:
    """Signed distance (m, positive outside) of the dense polygon at arbitrary points and its gradient:
    exact distance to the segments at the ``k`` nearest vertices, sign from a point-in-polygon test (used by
    the birth polish, a few points at a time)."""

    def __init__(self, poly: np.ndarray, k: int = 8):
        from matplotlib.path import Path
        self.poly, self.k = poly, k
        self.tree = cKDTree(poly)
        self.path = Path(poly)
        self.ab = np.roll(poly, -1, axis=0) - poly
        self.len2 = np.maximum(np.einsum("ij,ij->i", self.ab, self.ab), 1e-300)

    def grad(self, q: np.ndarray):
        """(signed distance (n,), unit gradient (n, 2)) at the points q (n, 2)."""
        q = np.asarray(q, float).reshape(-1, 2)
        n = self.poly.shape[0]
        _, near = self.tree.query(q, k=self.k)
        near = np.asarray(near).reshape(q.shape[0], self.k)
        s0 = ((near[:, :, None] + np.array([-1, 0])) % n).reshape(q.shape[0], -1)  # (m, 2k) segments
        a = self.poly[s0]
        ab = self.ab[s0]
        t = np.clip(np.einsum("mjk,mjk->mj", q[:, None, :] - a, ab) / self.len2[s0], 0.0, 1.0)
        foot = a + t[..., None] * ab
        dv = q[:, None, :] - foot
        dist = np.linalg.norm(dv, axis=-1)
        j = np.argmin(dist, axis=1)
        r = np.arange(q.shape[0])
        d = dist[r, j]
        g = dv[r, j] / np.maximum(d, 1e-300)[:, None]
        sign = np.where(self.path.contains_points(q), -1.0, 1.0)
        return sign * d, sign[:, None] * g

    def __call__(self, q: np.ndarray) -> np.ndarray:
        return self.grad(q)[0]


class Raster:
    """Signed distance (m, positive outside) of the dense polygon on pixel centres ``(X0 + i h, Y0 + j h)``.

    Exact point-to-polyline distance within ``band`` of the curve and +-band beyond (only the sign matters
    there). Sign from ``cv2.fillPoly``, except within two pixels of the curve, where the fill's boundary
    pixels are ambiguous: there it comes from a point-in-polygon test (:func:`_inside_polygon`). The fill
    rounds vertices to 1/256 pixel, so farther than two pixels from the curve its sign is exact. Outside the
    raster everything is outside the object."""

    def __init__(self, poly: np.ndarray, origin, h: float, band: float):
        lo = poly.min(axis=0) - band - 3 * h
        hi = poly.max(axis=0) + band + 3 * h
        # pixel grid aligned with `origin`
        i0 = int(math.floor((lo[0] - origin[0]) / h))
        j0 = int(math.floor((lo[1] - origin[1]) / h))
        self.W = int(math.ceil((hi[0] - origin[0]) / h)) - i0 + 1
        self.H = int(math.ceil((hi[1] - origin[1]) / h)) - j0 + 1
        self.X0, self.Y0, self.h = origin[0] + i0 * h, origin[1] + j0 * h, h
        img = np.zeros((self.W, self.H), np.uint8)  # rows = x index, cols = y index
        shift = 8
        pix = np.round(np.c_[(poly[:, 1] - self.Y0) / h, (poly[:, 0] - self.X0) / h] * (1 << shift))
        pix = pix.astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(img, [pix], 1, lineType=cv2.LINE_8, shift=shift)
        sd = np.where(img.astype(bool), -band, band).astype(np.float32)
        bandmask = np.zeros((self.W, self.H), np.uint8)
        cv2.polylines(bandmask, [pix], True, 1, thickness=max(3, int(math.ceil(2 * band / h)) + 3),
                      lineType=cv2.LINE_8, shift=shift)
        bi, bj = np.nonzero(bandmask)
        q = np.c_[self.X0 + bi * h, self.Y0 + bj * h]
        d = _polyline_distance(poly, q)
        sgn = np.where(img[bi, bj].astype(bool), -1.0, 1.0)
        near = d <= 2 * h
        sgn[near] = np.where(_inside_polygon(poly, q[near]), -1.0, 1.0)
        keep = d < band
        sd[bi[keep], bj[keep]] = (sgn * d)[keep].astype(np.float32)
        self.sd = sd

    def index_of(self, x: float, y: float) -> tuple[int, int]:
        """Integer pixel index of a point that lies on the pixel lattice."""
        return int(round((x - self.X0) / self.h)), int(round((y - self.Y0) / self.h))


class Turning:
    """Largest total turning (rad) of the closed polyline over any arc of a given length: the curvature of
    the outline at a scale, robust to tiny sharp spots (a corner of turning alpha counts as alpha, not as
    alpha / (its tiny spacing), the way the largest curvature of a polyline would)."""

    def __init__(self, poly: np.ndarray):
        seg = np.diff(np.vstack([poly, poly[:1]]), axis=0)
        lens = np.linalg.norm(seg, axis=1)
        keep = lens > 1e-12 * max(float(lens.max()), 1e-300)  # repeated vertices have no direction
        seg, lens = seg[keep], lens[keep]
        ang = np.arctan2(seg[:, 1], seg[:, 0])
        turn = np.abs(np.angle(np.exp(1j * (np.roll(ang, -1) - ang))))  # at the vertex after segment k
        self.s = np.concatenate([[0.0], np.cumsum(np.r_[lens, lens])])  # arc length at vertex k (twice round)
        self.T = np.concatenate([[0.0], np.cumsum(np.r_[turn, turn])])  # turning before vertex k
        self.n = lens.size
        self.total = float(self.s[self.n])

    def __call__(self, ell: float) -> float:
        ell = min(float(ell), self.total)
        k = np.arange(self.n)
        end = np.searchsorted(self.s, self.s[k] + ell, side="right")  # vertices within [s_k, s_k + ell]
        return float(np.max(self.T[end] - self.T[k]))
