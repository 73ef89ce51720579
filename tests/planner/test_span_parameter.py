"""planner.contour.Contour.span_parameter (per-span constants) against the reference formula, bit for bit."""
import numpy as np

from planner import shapes
from planner.contour import Contour


def _check(c, rng):
    m = 2000
    i = rng.integers(0, c.n, m)
    pts = rng.normal(scale=c.size, size=(m, 2))
    assert np.array_equal(c.span_parameter(i, pts), c._span_parameter_ref(i, pts), equal_nan=True)
    for k in range(c.n):        # scalar span index: the reference path
        assert np.array_equal(c.span_parameter(k, pts[:5]), c._span_parameter_ref(k, pts[:5]), equal_nan=True)
    a, b, cc = c.coefficients   # points on the spans
    u = rng.random(m)
    X = a[i] + b[i] * u[:, None] + cc[i] * (u * u)[:, None]
    got = c.span_parameter(i, X)
    assert np.array_equal(got, c._span_parameter_ref(i, X), equal_nan=True)
    assert np.allclose(got, u, atol=1e-6)


def test_span_parameter_matches_reference():
    rng = np.random.default_rng(3)
    _check(shapes.pear(), rng)


def test_span_parameter_straight_spans():
    # a square with midpoints: the spans between collinear control points are straight
    P = np.array([[0, 0], [0.5, 0], [1, 0], [1, 0.5], [1, 1], [0.5, 1], [0, 1], [0, 0.5]], float) * 0.05
    P = np.r_[P[:3], [[0.06, 0.01]], P[3:]]
    c = Contour(P)
    assert c._span_parameter_consts[3]
    _check(c, np.random.default_rng(4))
