"""Generic test and demo shapes as closed quadratic B-splines (metres, object frame, CCW).

Each shape is about 10 cm across. ``ellipse``, ``pear``, ``peanut``, ``tapered_l`` and ``star`` are
generic (isolated critical points). ``rounded_l`` has exactly parallel straight sides, so two fingers
across an arm form a continuous family of double normals; ``circle`` and ``regular_polygon`` are
symmetric. The planner reports such families as degenerate.
"""
from __future__ import annotations

import numpy as np

from .contour import Contour

__all__ = ["ellipse", "pear", "peanut", "rounded_l", "tapered_l", "star", "circle", "regular_polygon", "SHAPES", "by_name"]


def _polar(radius_fn, n: int, offset: float = 0.0) -> Contour:
    phi = 2 * np.pi * (np.arange(n) + offset) / n
    r = radius_fn(phi)
    return Contour(np.c_[r * np.cos(phi), r * np.sin(phi)])


def ellipse(n: int = 24, a: float = 0.05, b: float = 0.035) -> Contour:
    """Ellipse-like spline with control points on an ellipse of semi-axes a, b (m)."""
    phi = 2 * np.pi * np.arange(n) / n
    return Contour(np.c_[a * np.cos(phi), b * np.sin(phi)])


def pear(n: int = 24) -> Contour:
    """Asymmetric pear: a broad base and a narrower top, slightly skewed."""
    return _polar(lambda p: 0.04 * (1 + 0.22 * np.cos(p) + 0.10 * np.cos(2 * p) + 0.04 * np.sin(3 * p)), n)


def peanut(n: int = 24) -> Contour:
    """Peanut with a waist: two unequal lobes joined by a concave neck."""
    return _polar(lambda p: 0.04 * (1 + 0.42 * np.cos(2 * p) + 0.06 * np.cos(p) + 0.04 * np.sin(3 * p)), n)


def rounded_l(n_per_edge: int = 2, arm: float = 0.09, width: float = 0.04) -> Contour:
    """An L-shaped outline (arm length ``arm``, arm width ``width``) rounded by the B-spline."""
    corners = np.array([[0, 0], [arm, 0], [arm, width], [width, width], [width, arm * 0.85], [0, arm * 0.85]])
    pts = []
    for k in range(len(corners)):
        p, q = corners[k], corners[(k + 1) % len(corners)]
        m = max(1, int(round(n_per_edge * np.linalg.norm(q - p) / width)))
        for t in np.arange(m) / m:
            pts.append(p + t * (q - p))
    P = np.array(pts) - corners.mean(axis=0)
    return Contour(P)


def tapered_l(n_per_edge: int = 2, arm: float = 0.09, width: float = 0.04, taper: float = 0.12) -> Contour:
    """An L whose arms taper (no two sides parallel) and whose corners are rounded by the B-spline:
    the generic counterpart of :func:`rounded_l`."""
    w0, w1 = width * (1 + taper / 2), width * (1 - taper / 2)
    corners = np.array([[0, 0], [arm, 0], [arm, w1], [w0, w0 * 1.05], [w1 * 1.1, arm * 0.85], [0, arm * 0.85]])
    corners[5, 0] -= 0.004  # the outer left side leans
    pts = []
    for k in range(len(corners)):
        p, q = corners[k], corners[(k + 1) % len(corners)]
        m = max(1, int(round(n_per_edge * np.linalg.norm(q - p) / width)))
        normal = np.array([q[1] - p[1], p[0] - q[0]]) / np.linalg.norm(q - p)  # outward for a CCW outline
        for t in np.arange(m) / m:
            # bow every side slightly (no straight spans: straight facing sides give families)
            pts.append(p + t * (q - p) + 0.0025 * np.sin(np.pi * t) * normal * (1 + 0.3 * k % 2))
    P = np.array(pts) - corners.mean(axis=0)
    return Contour(P)


def star(n: int = 40, lobes: int = 5) -> Contour:
    """A lobed star, slightly irregular so that its critical points are isolated."""
    return _polar(lambda p: 0.042 * (1 + 0.18 * np.cos(lobes * p) + 0.04 * np.cos(2 * p) + 0.02 * np.sin(p)), n)


def circle(n: int = 16, radius: float = 0.04) -> Contour:
    """Control points on a circle: a rotationally symmetric (degenerate) shape."""
    return _polar(lambda p: np.full_like(p, radius), n)


def regular_polygon(sides: int = 4, radius: float = 0.045, per_side: int = 1) -> Contour:
    """Control points at the vertices (and ``per_side - 1`` points on each side) of a regular polygon."""
    V = np.c_[radius * np.cos(2 * np.pi * np.arange(sides) / sides), radius * np.sin(2 * np.pi * np.arange(sides) / sides)]
    pts = [V[k] + t * (V[(k + 1) % sides] - V[k]) for k in range(sides) for t in np.arange(per_side) / per_side]
    return Contour(np.array(pts))


SHAPES = {
    "ellipse": ellipse,
    "pear": pear,
    "peanut": peanut,
    "rounded-l": rounded_l,
    "tapered-l": tapered_l,
    "star": star,
    "circle": circle,
    "square": lambda: regular_polygon(4),
}


def by_name(name: str) -> Contour:
    """A shape from :data:`SHAPES` by name."""
    try:
        return SHAPES[name]()
    except KeyError:
        raise KeyError(f"unknown shape {name!r} (known: {', '.join(SHAPES)})") from None
