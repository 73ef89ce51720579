"""Closed uniform periodic quadratic B-spline contours (``closed-bspline`` in the contour file format).

All lengths are metres in the object frame. ``n`` control points give ``n`` spans; the curve
parameter ``s`` lies in ``[0, n)`` and is periodic. Span ``i`` with local ``u = s - i`` is::

    r_i(u) = 0.5 (1-u)^2 P_i + (0.5 + u - u^2) P_{i+1} + 0.5 u^2 P_{i+2}
           = a_i + b_i u + c_i u^2

Control points run counter-clockwise, so the outward normal is the unit tangent turned clockwise.
Every evaluator is vectorised: arrays of ``s`` (any shape) in, arrays of shape ``s.shape + (2,)`` out.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from . import _contour_kernel as _ck

__all__ = ["Contour", "ContourError"]


def _gauss8() -> tuple[np.ndarray, np.ndarray]:
    """8-point Gauss-Legendre nodes on [0, 1] and weights on [-1, 1] (computed once: leggauss costs 0.2 ms)."""
    x, w = np.polynomial.legendre.leggauss(8)
    return 0.5 * (x + 1), w


_GAUSS8 = _gauss8()


def _pow2(x: np.ndarray) -> np.ndarray:
    """x ** 2 per element by the C library's pow, as a float's ``** 2`` (numpy's array power squares, which
    can differ in the last bit): the conics keep the floats of their per-span formulas."""
    return np.array([v ** 2 for v in x.tolist()], float)


class ContourError(ValueError):
    """A contour that is not a valid closed, simple, counter-clockwise quadratic B-spline."""


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def polygon_signed_area(X: np.ndarray) -> float:
    """Signed area (m^2) of the closed polygon through the points X (k, 2), shoelace formula: positive when
    counter-clockwise. (Contour.signed_area is the area inside the spline curve, not its control polygon.)"""
    x, y = X[:, 0], X[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@dataclass(frozen=True, eq=False)
class Contour:
    """A closed quadratic B-spline ``r(s)``, ``s`` in ``[0, n)``; control points (n, 2) in metres."""

    control_points: np.ndarray
    _samples_per_span: int = field(default=48, repr=False)

    def __post_init__(self) -> None:
        P = np.array(self.control_points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 2:
            raise ContourError(f"control points must be an (n, 2) array, got shape {P.shape}")
        if P.shape[0] < 3:
            raise ContourError(f"a closed quadratic B-spline needs at least 3 control points, got {P.shape[0]}")
        if not np.all(np.isfinite(P)):
            raise ContourError("control points contain NaN or infinite values")
        P.setflags(write=False)
        object.__setattr__(self, "control_points", P)

    # ------------------------------------------------------------------ basic structure
    @property
    def n(self) -> int:
        """Number of spans (= number of control points)."""
        return int(self.control_points.shape[0])

    @cached_property
    def coefficients(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Power-basis coefficients ``(a, b, c)``, each (n, 2): ``r_i(u) = a_i + b_i u + c_i u^2``."""
        P0 = self.control_points
        P1 = np.roll(P0, -1, axis=0)
        P2 = np.roll(P0, -2, axis=0)
        a = 0.5 * (P0 + P1)
        b = P1 - P0
        c = 0.5 * P0 - P1 + 0.5 * P2
        for arr in (a, b, c):
            arr.setflags(write=False)
        return a, b, c

    @cached_property
    def bezier(self) -> np.ndarray:
        """Bezier control points of each span, (n, 3, 2): start, middle (= P_{i+1}), end."""
        P0 = self.control_points
        P1 = np.roll(P0, -1, axis=0)
        P2 = np.roll(P0, -2, axis=0)
        B = np.stack([0.5 * (P0 + P1), P1, 0.5 * (P1 + P2)], axis=1)
        B.setflags(write=False)
        return B

    @cached_property
    def span_boxes(self) -> np.ndarray:
        """Axis-aligned bounding boxes of the spans, (n, 2, 2) as ``[[xmin, ymin], [xmax, ymax]]``.

        Taken from the Bezier convex hull, so each span lies inside its box."""
        B = self.bezier
        return np.stack([B.min(axis=1), B.max(axis=1)], axis=1)

    @cached_property
    def _abc(self) -> np.ndarray:
        """The span coefficients (a, b, c) as one (n, 3, 2) array (for the compiled evaluators)."""
        return np.ascontiguousarray(np.stack(self.coefficients, axis=1))

    def split(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Span index (int array) and local parameter u in [0, 1) of curve parameters ``s``."""
        s = np.asarray(s, dtype=float)
        if s.ndim:
            i, u, ok = _ck.split(_flat(s), self.n)   # the numpy lines below, compiled (bit for bit)
            if ok:
                return i.reshape(s.shape), u.reshape(s.shape)
        s = np.mod(s, self.n)
        i = np.floor(s).astype(int)
        i = np.minimum(i, self.n - 1)
        return i, s - i

    def _curve(self, s, order: int) -> np.ndarray | None:
        """r(s), r'(s) or r''(s) (order 0, 1, 2) from the compiled evaluator (the same floats as the numpy
        formulas of eval, d1, d2), or None for non-finite parameters (numpy's behaviour is kept for them)."""
        s = np.asarray(s, dtype=float)
        out, ok = _ck.curve(self._abc, _flat(s), self.n, order)
        return out.reshape(s.shape + (2,)) if ok else None

    # ------------------------------------------------------------------ evaluation
    def eval(self, s) -> np.ndarray:
        """Points r(s), shape ``s.shape + (2,)``."""
        out = self._curve(s, 0)
        if out is not None:
            return out
        i, u = self.split(s)
        a, b, c = self.coefficients
        u = u[..., None]
        return a[i] + b[i] * u + c[i] * u * u

    __call__ = eval

    def d1(self, s) -> np.ndarray:
        """First derivative dr/ds (metres per unit parameter)."""
        out = self._curve(s, 1)
        if out is not None:
            return out
        i, u = self.split(s)
        _, b, c = self.coefficients
        return b[i] + 2.0 * c[i] * u[..., None]

    def d2(self, s) -> np.ndarray:
        """Second derivative d2r/ds2 (constant on each span)."""
        out = self._curve(s, 2)
        if out is not None:
            return out
        i, _ = self.split(s)
        _, _, c = self.coefficients
        return np.broadcast_to(2.0 * c[i], np.shape(i) + (2,)).copy()

    def tangent(self, s) -> np.ndarray:
        """Unit tangent in the direction of increasing s (counter-clockwise)."""
        t = self.d1(s)
        return t / np.linalg.norm(t, axis=-1, keepdims=True)

    def normal(self, s) -> np.ndarray:
        """Unit OUTWARD normal: the unit tangent turned clockwise, (t_y, -t_x)."""
        t = self.tangent(s)
        out = np.empty(t.shape)
        out[..., 0] = t[..., 1]
        out[..., 1] = -t[..., 0]
        return out

    def curvature(self, s) -> np.ndarray:
        """Signed curvature (1/m); positive where the contour is convex (CCW orientation)."""
        r1 = self.d1(s)
        r2 = self.d2(s)
        return _cross(r1, r2) / np.linalg.norm(r1, axis=-1) ** 3

    def sample(self, per_span: int = 16) -> tuple[np.ndarray, np.ndarray]:
        """Uniform parameter samples ``s`` (per_span per span) and the points r(s)."""
        s = np.arange(self.n * per_span) / per_span
        return s, self.eval(s)

    # ------------------------------------------------------------------ global properties
    @cached_property
    def signed_area(self) -> float:
        """Exact signed area (m^2) enclosed by the curve: positive when counter-clockwise."""
        a, b, c = self.coefficients
        # integral_0^1 x(u) y'(u) du with x = ax + bx u + cx u^2, y' = by + 2 cy u
        ax, bx, cx = a[:, 0], b[:, 0], c[:, 0]
        by, cy = b[:, 1], c[:, 1]
        xdy = ax * by + (ax * 2 * cy + bx * by) / 2 + (bx * 2 * cy + cx * by) / 3 + cx * 2 * cy / 4
        ay, bxx = a[:, 1], b[:, 0]
        ydx = ay * bxx + (ay * 2 * c[:, 0] + by * bxx) / 2 + (by * 2 * c[:, 0] + cy * bxx) / 3 + cy * 2 * c[:, 0] / 4
        return float(0.5 * np.sum(xdy - ydx))

    @property
    def area(self) -> float:
        """Enclosed area (m^2)."""
        return abs(self.signed_area)

    @property
    def is_ccw(self) -> bool:
        return self.signed_area > 0.0

    @cached_property
    def centroid(self) -> np.ndarray:
        """Area centroid (m), from a dense polygon."""
        _, pts = self.sample(64)
        x, y = pts[:, 0], pts[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cr = x * yn - xn * y
        A = cr.sum() / 2
        return np.array([((x + xn) * cr).sum() / (6 * A), ((y + yn) * cr).sum() / (6 * A)])

    @cached_property
    def bbox(self) -> np.ndarray:
        """Bounding box ``[[xmin, ymin], [xmax, ymax]]`` of the curve (m)."""
        _, pts = self.sample(64)
        x, y = pts[:, 0], pts[:, 1]       # per column: the floats of pts.min(axis=0), without its strided cost
        return np.array([[x.min(), y.min()], [x.max(), y.max()]])

    @property
    def size(self) -> float:
        """Characteristic size: the bounding-box diagonal (m)."""
        lo, hi = self.bbox
        return float(np.linalg.norm(hi - lo))

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two points of the curve (m): the farthest pair of the convex hull of a
        dense sampling (64 points per span; the curve between samples bulges by less than 1e-6 of a span), by
        rotating calipers."""
        pts = self.eval(np.linspace(0.0, self.n, 64 * self.n, endpoint=False))
        hull = _ck.convex_hull(np.ascontiguousarray(pts))   # monotone chain, counter-clockwise (scipy's qhull: 3 ms)
        return float(_ck.convex_diameter(hull))             # rotating calipers

    @cached_property
    def length(self) -> float:
        """Arc length (m), by Gauss-Legendre quadrature per span."""
        u, w = _GAUSS8
        s = (np.arange(self.n)[:, None] + u[None, :])
        return float(np.sum(np.linalg.norm(self.d1(s), axis=-1) * 0.5 * w))

    def reversed(self) -> Contour:
        """The same curve traversed the other way (control points reversed)."""
        return Contour(self.control_points[::-1].copy())

    # ------------------------------------------------------------------ implicit conics
    @cached_property
    def conics(self) -> np.ndarray:
        """Implicit equation of each span's parabola, (n, 6) coefficients (A, B, C, D, E, F) with
        ``Q(x, y) = A x^2 + B x y + C y^2 + D x + E y + F``; ``Q = 0`` on the whole parabola through
        the span. With ``w = x - a``: ``Q = (w x c)^2 + (w x b)(b x c)``, normalised by ``|b x c|^2``
        so that Q has units of (parameter)^2. Spans that are straight (b x c = 0) get the line
        equation ``(w x b) / |b|`` in D, E, F (A = B = C = 0)."""
        a, b, c = self.coefficients
        ax, ay = a[:, 0], a[:, 1]
        bx, by = b[:, 0], b[:, 1]
        cx, cy = c[:, 0], c[:, 1]
        k = _cross(b, c)
        out = np.zeros((self.n, 6))
        # (w x c) = (x-ax) cy - (y-ay) cx = cy x - cx y + (ay cx - ax cy): linear form p0 x + p1 y + p2;
        # (w x b)(b x c) = q0 x + q1 y + q2 (elementwise over the spans: the floats of the per-span formulas)
        p0, p1, p2 = cy, -cx, ay * cx - ax * cy
        q0, q1, q2 = by * k, -bx * k, (ay * bx - ax * by) * k
        kk = k * k
        with np.errstate(divide="ignore", invalid="ignore"):     # straight spans (k = 0) are replaced below
            out[:, 0] = _pow2(p0) / kk
            out[:, 1] = 2 * p0 * p1 / kk
            out[:, 2] = _pow2(p1) / kk
            out[:, 3] = (2 * p0 * p2 + q0) / kk
            out[:, 4] = (2 * p1 * p2 + q1) / kk
            out[:, 5] = (_pow2(p2) + q2) / kk
        # straight spans: the line equation (w x b)/|b| = ((x-ax) by - (y-ay) bx)/|b|
        straight = np.abs(k) <= 1e-14 * np.maximum(bx * bx + by * by, 1e-300)
        if straight.any():
            nb = np.hypot(bx[straight], by[straight])
            out[straight] = 0.0
            out[straight, 3] = by[straight] / nb
            out[straight, 4] = -bx[straight] / nb
            out[straight, 5] = (-ax[straight] * by[straight] + ay[straight] * bx[straight]) / nb
        out.setflags(write=False)
        return out

    def conic_value(self, i, pts: np.ndarray) -> np.ndarray:
        """Value of span ``i``'s implicit conic at points ``pts`` (..., 2); zero on the parabola."""
        A, B, C, D, E, F = np.moveaxis(self.conics[i], -1, 0)
        x, y = pts[..., 0], pts[..., 1]
        return A * x * x + B * x * y + C * y * y + D * x + E * y + F

    def span_parameter(self, i, pts: np.ndarray) -> np.ndarray:
        """Local parameter u of points that lie on span ``i``'s parabola: ``u = (w x c)/(b x c)``
        (straight spans: the projection onto b)."""
        a, b, c = self.coefficients
        idx = np.asarray(i)
        if idx.ndim == 0 or idx.dtype.kind not in "iu":
            return self._span_parameter_ref(i, pts)
        # the reference's floats: b x c, |b|^2 and the straight test are per span (gathered per point they are the
        # same numbers), and u_line is only needed (and computed) where the span is straight
        bc, bb, straight_span, any_straight = self._span_parameter_consts
        w = pts - a[idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = _cross(w, c[idx]) / bc[idx]
        if any_straight:
            straight = np.broadcast_to(straight_span[idx], u.shape)
            if straight.any():
                ws, bs = w[straight], b[np.broadcast_to(idx, u.shape)[straight]]
                with np.errstate(divide="ignore", invalid="ignore"):
                    u[straight] = np.einsum("...k,...k", ws, bs) / np.einsum("...k,...k", bs, bs)
        return u

    @cached_property
    def _span_parameter_consts(self):
        """Per span: b x c (1 on straight spans), |b|^2, straight (|b x c| <= 1e-14 |b|^2), any straight."""
        a, b, c = self.coefficients
        bc = _cross(b, c)
        bb = np.einsum("...k,...k", b, b)
        straight = np.abs(bc) <= 1e-14 * np.maximum(bb, 1e-300)
        return np.where(straight, 1.0, bc), bb, straight, bool(straight.any())

    def _span_parameter_ref(self, i, pts: np.ndarray) -> np.ndarray:
        a, b, c = self.coefficients
        w = pts - a[i]
        bc = _cross(b[i], c[i])
        straight = np.abs(bc) <= 1e-14 * np.maximum(np.einsum("...k,...k", b[i], b[i]), 1e-300)
        with np.errstate(divide="ignore", invalid="ignore"):
            u_curved = _cross(w, c[i]) / np.where(straight, 1.0, bc)
            u_line = np.einsum("...k,...k", w, b[i]) / np.einsum("...k,...k", b[i], b[i])
        return np.where(straight, u_line, u_curved)

    # ------------------------------------------------------------------ inside / distance
    def contains(self, pts) -> np.ndarray:
        """True for points strictly inside the curve (exact crossing count of a +x ray against
        every span's quadratic y(u) = y0). Shape ``pts.shape[:-1]``."""
        pts = np.asarray(pts, dtype=float)
        shape = pts.shape[:-1]
        q = pts.reshape(-1, 2)
        if q.shape[0] * self.n <= _PAIRWISE_LIMIT:
            return self._contains_pairwise(q).reshape(shape)
        a, b, c = self.coefficients
        inside = np.zeros(q.shape[0], dtype=bool)
        lo, hi = self.span_boxes[:, 0], self.span_boxes[:, 1]
        for i in range(self.n):
            sel = np.nonzero((q[:, 1] >= lo[i, 1]) & (q[:, 1] <= hi[i, 1]) & (q[:, 0] <= hi[i, 0]))[0]
            if sel.size == 0:
                continue
            x0, y0 = q[sel, 0], q[sel, 1]
            A, B, C = c[i, 1], b[i, 1], a[i, 1] - y0  # A u^2 + B u + C = 0
            roots = _quadratic_roots(A, B, C)  # (m, 2), NaN where absent
            for k in range(2):
                u = roots[:, k]
                ok = np.isfinite(u) & (u >= 0.0) & (u < 1.0)
                xr = a[i, 0] + b[i, 0] * u + c[i, 0] * u * u
                ok &= xr > x0
                # half-open rule on the y direction avoids double counting at span joints
                dy = b[i, 1] + 2 * c[i, 1] * u
                ok &= dy != 0
                inside[sel[ok]] ^= True
        return inside.reshape(shape)

    def _contains_pairwise(self, q: np.ndarray) -> np.ndarray:
        """:meth:`contains` for few points (m, 2): the same crossing count evaluated on all (point, span)
        pairs at once (the same arithmetic as the per-span loop, so the same answers); compiled
        (planner._contour_kernel.contains_pairwise: the numpy lines below, element by element)."""
        if np.all(np.isfinite(q)):
            a, b, c = self.coefficients
            return _ck.contains_pairwise(a, b, c, self.span_boxes, _flat(q, 2))
        return self._contains_pairwise_numpy(q)

    def _contains_pairwise_numpy(self, q: np.ndarray) -> np.ndarray:
        """The numpy broadcast of :meth:`_contains_pairwise` (kept for non-finite points, and as its reference)."""
        a, b, c = self.coefficients
        lo, hi = self.span_boxes[:, 0], self.span_boxes[:, 1]
        x0, y0 = q[:, 0:1], q[:, 1:2]                                    # (m, 1)
        sel = (y0 >= lo[None, :, 1]) & (y0 <= hi[None, :, 1]) & (x0 <= hi[None, :, 0])   # (m, n)
        A, B = c[:, 1][None, :], b[:, 1][None, :]                       # (1, n)
        C = a[:, 1][None, :] - y0                                        # (m, n)
        linear = np.abs(A) < 1e-300
        disc = B * B - 4 * A * C
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        qv = -0.5 * (B + np.copysign(sq, np.where(B != 0, B, 1.0)))
        with np.errstate(divide="ignore", invalid="ignore"):
            r1 = qv / A
            r2 = np.where(qv != 0, C / qv, -B / A - r1)
            lin = np.where(np.abs(B) > 0, -C / np.where(np.abs(B) > 0, B, 1.0), np.nan)
        u1 = np.where(linear, lin, np.where(ok, r1, np.nan))
        u2 = np.where(linear, np.nan, np.where(ok & (disc > 0), r2, np.nan))
        count = np.zeros(q.shape[0], dtype=np.int64)
        for u in (u1, u2):
            good = sel & np.isfinite(u) & (u >= 0.0) & (u < 1.0)
            with np.errstate(invalid="ignore"):
                xr = a[:, 0][None, :] + b[:, 0][None, :] * u + c[:, 0][None, :] * u * u
                dy = b[:, 1][None, :] + 2 * c[:, 1][None, :] * u
            good &= (xr > x0) & (dy != 0)
            count += good.sum(axis=1)
        return (count % 2) == 1

    @cached_property
    def _kdtree(self) -> tuple[cKDTree, np.ndarray]:
        s, pts = self.sample(self._samples_per_span)
        return cKDTree(pts), s

    def closest(self, pts) -> tuple[np.ndarray, np.ndarray]:
        """Closest curve parameter ``s`` and unsigned distance (m) for points (..., 2).

        Dense-sample nearest neighbour followed by Newton polishing of ``(r(s) - x) . r'(s) = 0``
        (converges to machine precision for points away from the medial axis)."""
        pts = np.asarray(pts, dtype=float)
        shape = pts.shape[:-1]
        q = pts.reshape(-1, 2)
        tree, ss = self._kdtree
        _, idx = tree.query(q)
        s = ss[idx].copy()
        h = 1.0 / self._samples_per_span
        ks, kd, ok = _ck.closest_newton(self._abc, self.n, _flat(q, 2), s, h)  # _closest_newton_numpy
        if ok:
            return ks.reshape(shape), kd.reshape(shape)
        s, d = self._closest_newton_numpy(q, s, h)
        return s.reshape(shape), d.reshape(shape)

    def _closest_newton_numpy(self, q: np.ndarray, s: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """The Newton polish of :meth:`closest` in numpy (kept for non-finite values, and as the reference of
        its compiled twin planner._contour_kernel.closest_newton): points q (m, 2), start parameters s (m,)."""
        a, b, c = self.coefficients
        for _ in range(8):
            # eval, d1 and d2 of the same s with one split (the same arithmetic as those methods)
            i, u = self.split(s)
            uu = u[..., None]
            ci = c[i]
            r = (a[i] + b[i] * uu + ci * uu * uu) - q
            r1 = b[i] + 2.0 * ci * uu
            r2 = 2.0 * ci
            g = np.einsum("ij,ij->i", r, r1)
            H = np.einsum("ij,ij->i", r1, r1) + np.einsum("ij,ij->i", r, r2)
            step = np.where(H > 0, -g / np.where(H > 0, H, 1.0), 0.0)
            step = np.clip(step, -h, h)
            s = np.mod(s + step, self.n)
            if np.all(np.abs(step) < 1e-13):
                break
        d = np.linalg.norm(self.eval(s) - q, axis=-1)
        return s, d

    def signed_distance(self, pts) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (m, positive OUTSIDE) and closest parameter ``s`` for points (..., 2)."""
        s, d = self.closest(pts)
        inside = self.contains(pts)
        return np.where(inside, -d, d), s

    # ------------------------------------------------------------------ validity
    def self_intersections(self, per_span: int = 24) -> list[tuple[int, int]]:
        """Pairs (i, j), i < j, of non-adjacent polyline segments (dense sampling, ``per_span`` per span) that
        cross properly (:func:`polyline_crossings`): empty for a simple curve."""
        return polyline_crossings(self.sample(per_span)[1])

    def validate(self) -> None:
        """Raise ContourError if the curve is degenerate (zero area, zero-length spans) or self-intersecting."""
        a, b, c = self.coefficients
        scale = self.size
        if not scale > 0:
            raise ContourError("contour is degenerate: all control points coincide")
        # a control point repeated next to itself stops the curve (zero velocity at the span joint): its
        # tangent and normal are undefined there and the equations become singular
        step = np.linalg.norm(np.roll(self.control_points, -1, axis=0) - self.control_points, axis=1)
        rep = np.nonzero(step <= 1e-12 * scale)[0]
        if rep.size:
            k = int(rep[0])
            raise ContourError(f"control points {k} and {(k + 1) % self.n} (counting from 0) coincide at "
                               f"{self.control_points[k].tolist()}: remove the repeated point")
        speed = np.linalg.norm(self.d1(np.arange(self.n) + 0.5), axis=-1)
        if np.any(speed < 1e-9 * scale):
            raise ContourError("contour has a degenerate span (repeated control points)")
        if self.self_intersections():
            raise ContourError("contour is self-intersecting")
        if self.area < 1e-6 * scale * scale:
            raise ContourError("contour is degenerate: it encloses no area")

    def oriented(self) -> tuple[Contour, bool]:
        """A counter-clockwise copy and whether a reversal was needed."""
        if self.is_ccw:
            return self, False
        return self.reversed(), True


def polyline_crossings(X: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, of non-adjacent segments ``X_i X_{i+1}`` of the closed polyline X that cross
    (strictly: each segment's end points on opposite sides of the other's line; touching ends do not count),
    sorted. Compiled sort-and-sweep on the segments' bounding boxes
    (:func:`planner._contour_kernel.segment_crossings`): a k-d tree of the midpoints with the longest segment as
    radius was O(k^2) as soon as one segment was long (a flat side sampled 24 times per span: 0.24 s a call on a
    4000-segment outline, 100 s of a 112 s offset)."""
    X = np.ascontiguousarray(X, dtype=float)
    if X.shape[0] < 4:
        return []
    pairs = _ck.segment_crossings(X, np.ascontiguousarray(np.roll(X, -1, axis=0)))
    return sorted((int(a), int(b)) for a, b in pairs)


def _flat(x: np.ndarray, cols: int = 0) -> np.ndarray:
    """x as a writable C-contiguous float array, flat (cols 0) or (m, cols): the one array type the compiled
    evaluators are compiled (and cached, see strata2.warm_up) for; copies only when needed."""
    x = x.reshape(-1) if cols == 0 else x.reshape(-1, cols)
    if x.dtype == np.float64 and x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(x, dtype=np.float64, order="C")


#: contains() evaluates all (point, span) pairs at once up to this many pairs, span by span beyond it
_PAIRWISE_LIMIT = 200_000


def _quadratic_roots(A, B, C) -> np.ndarray:
    """Real roots of A u^2 + B u + C = 0 (A scalar, B scalar, C array); (m, 2), NaN where none."""
    C = np.asarray(C, dtype=float)
    out = np.full(C.shape + (2,), np.nan)
    if abs(A) < 1e-300:
        if abs(B) > 0:
            out[..., 0] = -C / B
        return out
    disc = B * B - 4 * A * C
    ok = disc >= 0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    # numerically stable form
    qv = -0.5 * (B + np.copysign(sq, B if B != 0 else 1.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = qv / A
        r2 = np.where(qv != 0, C / qv, -B / A - r1)
    out[..., 0] = np.where(ok, r1, np.nan)
    out[..., 1] = np.where(ok & (disc > 0), r2, np.nan)
    return out
