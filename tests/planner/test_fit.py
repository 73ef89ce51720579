"""Tests of planner.fit: least-squares closed quadratic B-spline fitting (metres, object frame)."""
from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from planner import shapes
from planner.contour import Contour
from planner.fit import _basis, clean_points, fit_closed_bspline, max_point_distance

log = logging.getLogger(__name__)


def hausdorff(a: Contour, b: Contour, per_span: int = 64) -> float:
    """Symmetric curve-to-curve distance (m) by dense sampling of each curve + exact closest point."""
    _, pa = a.sample(per_span)
    _, pb = b.sample(per_span)
    return float(max(b.closest(pa)[1].max(), a.closest(pb)[1].max()))


def evenly_spaced(c: Contour, n: int) -> Contour:
    """A contour of the same shape as c whose n control points sit at equal arc length along c, so its
    parameter speed is nearly uniform (a known spline that chord-length parameterisation can recover)."""
    s = np.linspace(0, c.n, 20001)
    p = c.eval(s)
    L = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return Contour(c.eval(np.interp(np.arange(n) / n * L[-1], L, s)))


def random_samples(c: Contour, k: int, seed: int) -> np.ndarray:
    """k points of c at sorted random (non-uniformly spaced) parameters, first at a random offset."""
    rng = np.random.default_rng(seed)
    return c.eval(np.sort(rng.uniform(0, c.n, k)))


# ------------------------------------------------------------------------------------------ basis
def test_basis_matches_contour_convention():
    c = shapes.star()
    t = np.random.default_rng(0).uniform(-3 * c.n, 3 * c.n, 200)  # any real, taken mod n
    cols, w = _basis(t, c.n)
    np.testing.assert_allclose(np.einsum("km,kmd->kd", w, c.control_points[cols]), c.eval(t), atol=1e-15)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-15)


# ------------------------------------------------------------------------------------------ exact refits
@pytest.mark.parametrize("name", ["pear", "peanut", "star", "ellipse"])
@pytest.mark.parametrize("sampling", ["uniform", "random"])
def test_refit_with_same_n_recovers_known_contour(name, sampling):
    known = evenly_spaced(shapes.by_name(name), shapes.by_name(name).n)
    if sampling == "uniform":
        X = known.eval((np.arange(600) + 0.3) * known.n / 600)
    else:
        X = random_samples(known, 600, seed=1)
    fit = fit_closed_bspline(X, n_control=known.n)
    assert fit.n == known.n
    assert hausdorff(fit, known) < 1e-6


def test_refit_of_nonuniform_speed_spline_is_close_but_not_exact():
    """Documented limitation: pear's control points are evenly spaced in angle, not arc length; the
    chord-length start lands in a nearby local minimum (measured 2e-5 m), not on the original."""
    pear = shapes.pear()
    fit = fit_closed_bspline(random_samples(pear, 600, seed=2), n_control=pear.n)
    assert hausdorff(fit, pear) < 5e-5


# ------------------------------------------------------------------------------------------ automatic n
@pytest.mark.parametrize("name", ["star", "peanut", "rounded-l"])
def test_auto_n_meets_tol_and_is_smallest(name):
    truth = shapes.by_name(name)
    X = random_samples(truth, 500, seed=3)
    tol = 2e-4
    fit = fit_closed_bspline(X, tol=tol)
    assert 8 <= fit.n <= 96
    assert max_point_distance(fit, X) <= tol  # the points are within tol of the curve ...
    assert hausdorff(fit, truth) <= 1.5 * tol  # ... and the curve has no excursions between them
    fit.validate()
    assert fit.is_ccw
    if fit.n > 8:  # the bisection's invariant: one control point fewer does not meet tol
        try:
            worse = fit_closed_bspline(X, n_control=fit.n - 1)
        except ValueError:
            pass
        else:
            assert max_point_distance(worse, X) > tol


def test_tighter_tol_needs_more_control_points():
    X = random_samples(shapes.peanut(), 500, seed=4)
    loose, tight = fit_closed_bspline(X, tol=5e-4), fit_closed_bspline(X, tol=5e-5)
    assert loose.n < tight.n
    assert max_point_distance(tight, X) <= 5e-5


@pytest.mark.parametrize("name", ["star", "peanut", "rounded-l"])
def test_noise_of_a_tenth_of_a_millimetre_stays_at_noise_level(name):
    truth = shapes.by_name(name)
    X = random_samples(truth, 500, seed=5)
    sigma = 1e-4
    noisy = X + np.random.default_rng(6).normal(0, sigma, X.shape)
    clean = fit_closed_bspline(X)
    fit = fit_closed_bspline(noisy, n_control=clean.n)
    assert hausdorff(fit, truth) < hausdorff(clean, truth) + 2 * sigma
    # and with a tolerance above the noise the automatic choice succeeds and stays close to the truth
    auto = fit_closed_bspline(noisy, tol=6 * sigma)
    assert hausdorff(auto, truth) < 6 * sigma


# ------------------------------------------------------------------------------------------ orientation, closure
def test_clockwise_input_gives_the_same_ccw_curve():
    X = random_samples(shapes.peanut(), 400, seed=7)
    ccw = fit_closed_bspline(X, n_control=20)
    cw = fit_closed_bspline(X[::-1], n_control=20)
    assert cw.is_ccw and ccw.is_ccw
    assert hausdorff(cw, ccw) < 1e-5


def test_closure_is_exact():
    fit = fit_closed_bspline(random_samples(shapes.star(), 500, seed=8))
    a, b, c = fit.coefficients
    n = fit.n
    # end of the last span == start of the first, in position and in first derivative
    np.testing.assert_allclose(a[n - 1] + b[n - 1] + c[n - 1], a[0], rtol=0, atol=1e-16)
    np.testing.assert_allclose(b[n - 1] + 2 * c[n - 1], b[0], rtol=0, atol=1e-16)
    np.testing.assert_allclose(fit.eval(np.array([n - 1e-12])), fit.eval(np.array([0.0])), atol=1e-13)


def test_duplicates_and_closing_point_are_removed():
    X = random_samples(shapes.pear(), 300, seed=9)
    messy = np.concatenate([X[:50], X[49:50], X[49:50], X[50:], X[:1]])  # duplicates + closing point
    np.testing.assert_array_equal(clean_points(messy), X)
    np.testing.assert_allclose(fit_closed_bspline(messy, n_control=12).control_points,
                               fit_closed_bspline(X, n_control=12).control_points, atol=1e-15)


def test_input_array_is_not_modified():
    X = random_samples(shapes.pear(), 200, seed=10)
    before = X.copy()
    fit_closed_bspline(X)
    np.testing.assert_array_equal(X, before)


# ------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("points, message", [
    ([[0.0, 0.0], [0.01, 0.0]], "at least 3 distinct points"),
    ([[0.01, 0.02]] * 10, "at least 3 distinct points for a closed curve, got 1"),
    ([[0.0, 0.0], [0.01, np.nan], [0.0, 0.01], [0.01, 0.01]], "NaN or infinite"),
    ([[0.0, 0.0], [np.inf, 0.0], [0.0, 0.01]], "NaN or infinite"),
    ([[0.0, 0.0], [0.01, 0.01], [0.02, 0.02], [0.03, 0.03]], "enclose no area"),
    (np.zeros((5, 3)), r"\(k, 2\) array"),
    (np.zeros((0, 2)), "empty"),
])
def test_bad_points_raise_clear_value_error(points, message):
    with pytest.raises(ValueError, match=message):
        fit_closed_bspline(points)


def test_bad_parameters_raise_clear_value_error():
    X = random_samples(shapes.pear(), 100, seed=11)
    with pytest.raises(ValueError, match="exceeds the number of distinct points"):
        fit_closed_bspline(X[:10], n_control=12)
    with pytest.raises(ValueError, match="n_control must be an integer >= 3"):
        fit_closed_bspline(X, n_control=2)
    with pytest.raises(ValueError, match="tol must be a positive"):
        fit_closed_bspline(X, tol=0.0)
    with pytest.raises(ValueError, match="iterations must be"):
        fit_closed_bspline(X, iterations=-1)
    with pytest.raises(ValueError, match="cannot fit within tol"):
        fit_closed_bspline(random_samples(shapes.star(), 500, seed=12), tol=1e-6, max_control=16)


# ------------------------------------------------------------------------------------------ measurement
def test_measure_fit_time_for_500_points(record_property):
    X = random_samples(shapes.star(), 500, seed=13)
    t0 = time.perf_counter()
    fit = fit_closed_bspline(X)
    dt = time.perf_counter() - t0
    record_property("fit_500_points_s", dt)
    log.info("fit of 500 star points: n=%d in %.3f s", fit.n, dt)
    assert max_point_distance(fit, X) <= 2e-4


def _all_pairs_crossings(X):
    """Reference: every pair of non-adjacent segments of the closed polyline X, tested by the same strict rule."""
    k = len(X)
    A, B = X, np.roll(X, -1, axis=0)
    out = []
    for i in range(k):
        for j in range(i + 2, k):
            if j - i == k - 1:
                continue
            p1, p2, q1, q2 = A[i], B[i], A[j], B[j]

            def cr(u, v):
                return u[0] * v[1] - u[1] * v[0]
            d1, d2 = cr(p2 - p1, q1 - p1), cr(p2 - p1, q2 - p1)
            d3, d4 = cr(q2 - q1, p1 - q1), cr(q2 - q1, p2 - q1)
            if d1 * d2 < 0 and d3 * d4 < 0:
                out.append((i, j))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_polyline_crossings_equal_the_all_pairs_test(seed):
    """The sweep finds exactly the crossings of the all-pairs test: random walks (many crossings, tall and wide
    ones), a star whose long spikes make the old fixed search radius cover everything, and a simple curve."""
    from planner.fit import polyline_crossings

    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(size=(120, 2)) * (1.0, 0.2 + seed), axis=0)
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    star = np.c_[np.cos(t), np.sin(t)] * (1 + 3 * (np.arange(200) % 17 == 0))[:, None]
    star = star + rng.normal(scale=0.02, size=star.shape)
    circle = np.c_[np.cos(t), 0.3 * np.sin(t)]
    for X in (walk, star, circle):
        assert polyline_crossings(X) == _all_pairs_crossings(X)
    assert polyline_crossings(circle) == []
    assert len(polyline_crossings(walk)) > 10
