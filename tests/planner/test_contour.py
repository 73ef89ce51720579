"""Contour model: evaluation, derivatives, implicit conics, inside test, distances, validation."""
import pathlib

import numpy as np
import pytest
from matplotlib.path import Path
from scipy.spatial import cKDTree

from planner.contour import Contour, ContourError
from planner.shapes import SHAPES, ellipse, peanut, pear, star

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_closed_and_c1_at_span_joints(name):
    c = SHAPES[name]()
    k = np.arange(c.n)
    left = c.eval(k - 1e-12)
    right = c.eval(k.astype(float))
    assert np.abs(left - right).max() < 1e-12
    assert np.abs(c.d1(k - 1e-12) - c.d1(k.astype(float))).max() < 1e-9
    assert np.allclose(c.eval(np.array([c.n])), c.eval(np.array([0.0])))


def test_span_formula_matches_conventions():
    c = pear()
    P = c.control_points
    n = c.n
    for i in (0, 5, n - 1):
        for u in (0.0, 0.3, 0.9):
            expect = 0.5 * (1 - u) ** 2 * P[i] + (0.5 + u - u * u) * P[(i + 1) % n] + 0.5 * u * u * P[(i + 2) % n]
            assert np.allclose(c.eval(np.array(i + u)), expect, atol=1e-15)


def test_derivatives_match_finite_differences():
    c = star()
    s = np.linspace(0.1, c.n - 0.1, 37) + 0.013
    h = 1e-6
    assert np.allclose(c.d1(s), (c.eval(s + h) - c.eval(s - h)) / (2 * h), atol=1e-8)
    assert np.allclose(c.d2(s), (c.d1(s + h) - c.d1(s - h)) / (2 * h), atol=1e-6)


def test_area_orientation_length():
    c = pear()
    _, p = c.sample(400)
    x, y = p[:, 0], p[:, 1]
    poly_area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert c.signed_area == pytest.approx(poly_area, rel=1e-6)
    assert c.is_ccw and not c.reversed().is_ccw
    assert c.reversed().signed_area == pytest.approx(-c.signed_area)
    assert c.length == pytest.approx(np.sum(np.linalg.norm(np.roll(p, -1, 0) - p, axis=1)), rel=1e-6)


@pytest.mark.parametrize("name", ["pear", "peanut", "rounded-l"])
def test_implicit_conic_vanishes_on_span_and_recovers_parameter(name):
    c = SHAPES[name]()
    u = np.linspace(0, 0.999, 11)
    for i in range(c.n):
        pts = c.eval(i + u)
        assert np.abs(c.conic_value(i, pts)).max() < 1e-9
        assert np.abs(c.span_parameter(i, pts) - u).max() < 1e-9
    # off the curve the conic is not zero
    off = c.eval(np.array([0.5])) + 0.01 * c.normal(np.array([0.5]))
    assert abs(c.conic_value(0, off)[0]) > 1e-6


def test_bezier_boxes_contain_spans():
    c = peanut()
    u = np.linspace(0, 1, 50)
    for i in range(c.n):
        pts = c.eval(i + np.minimum(u, 1 - 1e-12))
        lo, hi = c.span_boxes[i]
        assert np.all(pts >= lo - 1e-15) and np.all(pts <= hi + 1e-15)


@pytest.mark.parametrize("name", ["pear", "peanut", "star", "rounded-l"])
def test_contains_matches_dense_polygon(name):
    c = SHAPES[name]()
    rng = np.random.default_rng(3)
    lo, hi = c.bbox
    q = rng.uniform(lo - 0.01, hi + 0.01, size=(20000, 2))
    _, poly = c.sample(200)
    ref = Path(poly).contains_points(q)
    _, d = c.closest(q)
    far = d > 1e-5  # the polygon and the curve differ by < 1e-6 m
    assert np.array_equal(c.contains(q)[far], ref[far])


def test_closest_and_signed_distance():
    c = pear()
    rng = np.random.default_rng(5)
    q = rng.uniform(-0.08, 0.08, size=(3000, 2))
    sd, s = c.signed_distance(q)
    _, dense = c.sample(2000)
    brute, _ = cKDTree(dense).query(q)  # nearest of 48,000 samples: independent of the Newton polish
    assert np.all(np.abs(sd) <= brute + 1e-12)
    assert np.abs(np.abs(sd) - brute).max() < 2e-7
    # the closest point is a foot of the normal: (x - r(s)) parallel to the normal
    r = c.eval(s)
    t = c.tangent(s)
    assert np.abs(np.einsum("ij,ij->i", q - r, t)).max() < 1e-10
    assert np.array_equal(sd < 0, c.contains(q))


def test_normal_points_outward():
    for c in (pear(), peanut(), star()):
        s = np.linspace(0, c.n, 200, endpoint=False)
        eps = 1e-4
        assert not c.contains(c.eval(s) + eps * c.normal(s)).any()
        assert c.contains(c.eval(s) - eps * c.normal(s)).all()


def test_curvature():
    r = 0.04
    c = SHAPES["circle"]()
    s = np.linspace(0, c.n, 100, endpoint=False)
    k = c.curvature(s)
    assert np.all(k > 0)
    assert np.median(1 / k) == pytest.approx(r, rel=0.05)
    assert (peanut().curvature(np.linspace(0, 24, 500)) < 0).any()  # the waist is concave


def test_validation_errors():
    with pytest.raises(ContourError, match="at least 3"):
        Contour(np.zeros((2, 2)))
    with pytest.raises(ContourError, match="NaN"):
        Contour(np.array([[0, 0], [1, 0], [np.nan, 1]]))
    with pytest.raises(ContourError, match="self-intersecting"):
        # figure-eight control polygon
        t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        Contour(np.c_[0.05 * np.sin(t), 0.03 * np.sin(2 * t)]).validate()
    with pytest.raises(ContourError, match="no area|degenerate"):
        Contour(np.array([[0, 0], [1, 0], [2, 0], [3, 0.0]])).validate()
    with pytest.raises(ContourError, match="repeated|degenerate"):
        P = ellipse().control_points.copy()
        P = np.vstack([P[:3], P[2:3], P[2:3], P[3:]])
        Contour(P).validate()
    ellipse().validate()


def test_contains_pairwise_matches_the_per_span_count():
    """contains() takes the all-pairs path for few points and the per-span loop for many: same answers,
    also for points at span-joint heights and on the curve."""
    import planner.contour as pc
    from planner import shapes

    rng = np.random.default_rng(3)
    for name in ("pear", "star", "peanut", "tapered-l", "circle"):
        c = shapes.by_name(name)
        lo, hi = c.bbox
        J = c.eval(np.arange(c.n, dtype=float))
        P = np.vstack([rng.uniform(lo - 0.01, hi + 0.01, size=(800, 2)), J + [1e-3, 0.0], J - [1e-3, 0.0],
                       c.eval(rng.uniform(0, c.n, 200))])
        fast = c._contains_pairwise(P)
        saved = pc._PAIRWISE_LIMIT
        try:
            pc._PAIRWISE_LIMIT = -1
            slow = c.contains(P)
        finally:
            pc._PAIRWISE_LIMIT = saved
        np.testing.assert_array_equal(fast, slow)


# ----------------------------------------------------------------------------- compiled evaluators = numpy formulas
@pytest.mark.parametrize("shape", [(), (1,), (301,), (7, 13)])
def test_compiled_evaluators_are_the_numpy_formulas_bit_for_bit(shape):
    """Contour.eval / d1 / d2 / split (planner._contour_kernel) give the numpy formulas' floats exactly, also
    at the period's edges (tiny negative s wraps to n - 1 + 1.0) and for parameters far outside [0, n)."""
    c = star()
    n = c.n
    rng = np.random.default_rng(len(shape))
    s = rng.uniform(-2 * n, 3 * n, shape)
    s.flat[:6] = [-1e-18, float(n), 0.0, -0.0, n - 1e-15, 2.5][:s.size]
    a, b, cc = c.coefficients
    sm = np.mod(s, n)
    i = np.minimum(np.floor(sm).astype(int), n - 1)
    u = sm - i
    bits = lambda x: np.ascontiguousarray(x, dtype=float).view(np.int64)  # noqa: E731
    gi, gu = c.split(s)
    assert np.array_equal(gi, i) and np.array_equal(bits(gu), bits(u))
    uu = u[..., None]
    assert np.array_equal(bits(c.eval(s)), bits(a[i] + b[i] * uu + cc[i] * uu * uu))
    assert np.array_equal(bits(c.d1(s)), bits(b[i] + 2.0 * cc[i] * uu))
    assert np.array_equal(bits(c.d2(s)), bits(np.broadcast_to(2.0 * cc[i], np.shape(i) + (2,))))
    assert c.eval(s).shape == np.shape(s) + (2,) and c.eval(list(np.ravel(s))).shape == (np.size(s), 2)


def test_nonfinite_parameters_keep_numpy_behaviour():
    c = star()
    with np.errstate(invalid="ignore"), pytest.raises(IndexError):
        c.eval(np.array([0.5, np.nan]))


@pytest.mark.parametrize("name", ["star", "pear", "peanut", "square"])
def test_compiled_contains_and_closest_are_the_numpy_loops(name):
    """Contour._contains_pairwise and closest's Newton polish (planner._contour_kernel) give the numpy code's
    answers: the same booleans and the same floats bit for bit, also for points on the curve and at joints."""
    from planner.shapes import regular_polygon
    c = regular_polygon(4, per_side=3) if name == "square" else {"star": star, "pear": pear, "peanut": peanut}[name]()
    rng = np.random.default_rng(7)
    lo, hi = c.bbox
    pts = np.concatenate([rng.uniform(lo - 0.01, hi + 0.01, (400, 2)), c.eval(np.arange(c.n) * 1.0),
                          c.eval(rng.uniform(0, c.n, 50)), c.control_points])
    assert np.array_equal(c._contains_pairwise(pts), c._contains_pairwise_numpy(pts))
    s, d = c.closest(pts)
    tree, ss = c._kdtree
    s0 = ss[tree.query(pts)[1]].copy()
    rs, rd = c._closest_newton_numpy(pts, s0, 1.0 / c._samples_per_span)
    assert np.array_equal(s.view(np.int64), rs.view(np.int64)) and np.array_equal(d.view(np.int64), rd.view(np.int64))


def test_convex_diameter_is_the_farthest_pair():
    """The rotating calipers of Contour.diameter give pdist's farthest pair of the hull, on random point sets
    (with duplicates and collinear points) and on a corpus outline."""
    from scipy.spatial import ConvexHull
    from scipy.spatial.distance import pdist

    from planner import _contour_kernel as ck
    rng = np.random.default_rng(0)
    for t in range(300):
        P = rng.normal(size=(int(rng.integers(3, 60)), 2)) * rng.uniform(0.01, 10, size=2)
        if t % 3 == 0:
            P = np.round(P, 1)
        try:
            hull = np.ascontiguousarray(P[ConvexHull(P).vertices])
        except Exception:   # noqa: BLE001 - degenerate (all collinear) sets have no 2-D hull
            continue
        assert ck.convex_diameter(hull) == pytest.approx(float(pdist(hull).max()), rel=1e-15)
    c = ellipse(24, 0.05, 0.03)
    pts = c.eval(np.linspace(0.0, c.n, 64 * c.n, endpoint=False))   # the old definition: all pairs of the samples
    assert c.diameter == pytest.approx(float(pdist(pts).max()), rel=1e-15)


def test_convex_hull_is_qhulls():
    """The monotone chain of Contour.diameter gives scipy's qhull's extreme points, counter-clockwise, on random
    point sets (with duplicates and collinear points: rounded coordinates) and on the dense sampling of corpus
    outlines, and the same diameter to the bit."""
    from scipy.spatial import ConvexHull

    from planner import _contour_kernel as ck
    from planner.io import load_contour
    rng = np.random.default_rng(1)
    sets = []
    for t in range(300):
        P = rng.normal(size=(int(rng.integers(3, 80)), 2)) * rng.uniform(0.01, 10, size=2)
        sets.append(np.round(P, 1) if t % 3 == 0 else P)
    import pathlib
    root = pathlib.Path(__file__).resolve().parents[2] / "data" / "corpus"
    for name in ("teddy", "jenga", "hex-nut-flat", "coin-0"):
        c = load_contour(root / f"{name}.contour.json")
        sets.append(c.eval(np.linspace(0.0, c.n, 64 * c.n, endpoint=False)))
    for P in sets:
        P = np.ascontiguousarray(P)
        try:
            ref = P[ConvexHull(P).vertices]
        except Exception:   # noqa: BLE001 - degenerate (all collinear) sets have no 2-D hull
            continue
        H = ck.convex_hull(P)
        assert sorted(map(tuple, H)) == sorted(map(tuple, ref))
        assert np.sum(H[:, 0] * np.roll(H[:, 1], -1) - np.roll(H[:, 0], -1) * H[:, 1]) > 0      # counter-clockwise
        assert ck.convex_diameter(H) == ck.convex_diameter(np.ascontiguousarray(ref))


def _conics_per_span(contour):
    """The per-span formulas of Contour.conics (the loop it replaced), as the reference."""
    from planner.contour import _cross
    a, b, c = contour.coefficients
    out = np.zeros((contour.n, 6))
    bc = _cross(b, c)
    for i in range(contour.n):
        ax, ay = a[i]
        bx, by = b[i]
        cx, cy = c[i]
        k = bc[i]
        if abs(k) <= 1e-14 * max(np.dot(b[i], b[i]), 1e-300):
            nb = np.hypot(bx, by)
            out[i] = [0, 0, 0, by / nb, -bx / nb, (-ax * by + ay * bx) / nb]
            continue
        p = np.array([cy, -cx, ay * cx - ax * cy])
        q = np.array([by, -bx, ay * bx - ax * by]) * k
        out[i] = np.array([p[0] ** 2, 2 * p[0] * p[1], p[1] ** 2, 2 * p[0] * p[2] + q[0], 2 * p[1] * p[2] + q[1],
                           p[2] ** 2 + q[2]]) / (k * k)
    return out


@pytest.mark.parametrize("name", ["corpus/rect-rounded", "corpus/hex-nut-flat", "corpus/random-985", "corpus/teddy",
                                  "corpus/l-bracket", "contours/square", "contours/rounded-l"])
def test_conics_are_the_per_span_formulas_and_vanish_on_the_curve(name):
    import warnings

    from planner.io import load_contour
    c = load_contour(ROOT / "data" / f"{name}.contour.json")
    with warnings.catch_warnings():
        warnings.simplefilter("error")        # no division warnings from the straight spans
        Q = c.conics
    np.testing.assert_array_equal(Q, _conics_per_span(c))
    s = np.linspace(0, c.n, 7 * c.n, endpoint=False)
    i, _ = c.split(s)
    pts = c.eval(s)
    # Q vanishes on the curve, to rounding of its terms (A x^2 ... F are large and cancel)
    x, y = pts[..., 0], pts[..., 1]
    A, B, C, D, E, F = np.moveaxis(Q[i], -1, 0)
    scale = np.abs(A * x * x) + np.abs(B * x * y) + np.abs(C * y * y) + np.abs(D * x) + np.abs(E * y) + np.abs(F)
    assert np.all(np.abs(c.conic_value(i, pts)) <= 1e-12 * scale)
