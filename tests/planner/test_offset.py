"""Tests of planner.offset: the contour grown by a finger radius (Minkowski sum with a disc), metres."""
from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from planner import shapes
from planner.contour import Contour
from planner.offset import minkowski_boundary, offset_contour

log = logging.getLogger(__name__)

TOL = 1e-4


def hausdorff(a: Contour, b: Contour, per_span: int = 64) -> float:
    _, pa = a.sample(per_span)
    _, pb = b.sample(per_span)
    return float(max(b.closest(pa)[1].max(), a.closest(pb)[1].max()))


def polyline_contour(corners, spacing: float) -> Contour:
    """Control points every ~``spacing`` m along a closed CCW polygon (the spline rounds its corners)."""
    pts = []
    for k in range(len(corners)):
        p, q = np.asarray(corners[k], float), np.asarray(corners[(k + 1) % len(corners)], float)
        m = max(1, int(round(np.linalg.norm(q - p) / spacing)))
        pts.extend(p + t * (q - p) for t in np.arange(m) / m)
    return Contour(np.array(pts))


def assert_at_distance_rho(offset: Contour, original: Contour, rho: float, tol: float = TOL) -> None:
    """Every sampled offset point is at distance rho +- tol from the original and outside it."""
    _, p = offset.sample(64)
    _, d = original.closest(p)
    assert np.abs(d - rho).max() <= tol
    assert not original.contains(p).any()


def assert_encloses(offset: Contour, original: Contour, rho: float, tol: float = TOL) -> None:
    """Every sampled original point is inside the offset and at least rho - tol away from it."""
    _, p = original.sample(64)
    assert offset.contains(p).all()
    _, d = offset.closest(p)
    assert d.min() >= rho - tol


# ------------------------------------------------------------------------------------------ trivial cases, errors
def test_rho_zero_returns_the_contour_unchanged():
    c = shapes.pear()
    assert offset_contour(c, 0.0) is c


@pytest.mark.parametrize("rho", [-1e-3, np.nan, np.inf])
def test_bad_rho_raises(rho):
    with pytest.raises(ValueError, match="finger radius rho"):
        offset_contour(shapes.pear(), rho)


def test_bad_arguments_raise():
    with pytest.raises(TypeError, match="planner.contour.Contour"):
        offset_contour(np.zeros((10, 2)), 0.01)
    with pytest.raises(ValueError, match="tol must be a positive"):
        offset_contour(shapes.pear(), 0.01, tol=0.0)


# ------------------------------------------------------------------------------------------ smooth offsets
def test_circle_grows_by_rho_everywhere():
    c = shapes.circle()  # control points on a circle: the spline is a near-circle of radius ~0.0392 m
    rho = 0.01
    o = offset_contour(c, rho)
    assert_at_distance_rho(o, c, rho)
    # radially: |offset(angle)| = |original(angle)| + rho
    _, p = o.sample(64)
    ang = np.arctan2(p[:, 1], p[:, 0])
    _, q = c.sample(256)
    r_orig = np.interp(ang, *zip(*sorted(zip(np.arctan2(q[:, 1], q[:, 0]), np.linalg.norm(q, axis=1)))),
                       period=2 * np.pi)
    assert np.abs(np.linalg.norm(p, axis=1) - (r_orig + rho)).max() <= TOL
    assert minkowski_boundary(c, rho).corner_index.size == 0


@pytest.mark.parametrize("name, rho", [("pear", 0.01), ("peanut", 0.01), ("peanut", 0.03)])
def test_offset_is_at_distance_rho_and_encloses_the_object(name, rho):
    c = shapes.by_name(name)
    o = offset_contour(c, rho)
    o.validate()
    assert o.is_ccw and o.n <= 96
    assert_at_distance_rho(o, c, rho)
    assert_encloses(o, c, rho)
    # and the raw Minkowski boundary is within tol of the fit
    mb = minkowski_boundary(c, rho)
    assert o.closest(mb.points)[1].max() <= TOL


def test_raw_boundary_points_are_exactly_at_rho():
    c = shapes.peanut()
    rho = 0.03  # the waist is concave with radius < rho: swallowtails are cut off, two corners remain
    mb = minkowski_boundary(c, rho)
    assert mb.corner_index.size == 2
    _, d = c.closest(mb.points)
    smooth = np.ones(len(mb.points), dtype=bool)
    smooth[mb.corner_index] = False
    assert np.abs(d[smooth] - rho).max() < 1e-9
    assert np.abs(d[~smooth] - rho).max() < 1e-6  # corners: crossing of two chords of the raw offset


def test_clockwise_contour_gives_the_same_offset():
    c = shapes.pear()
    a, b = offset_contour(c, 0.008), offset_contour(c.reversed(), 0.008)
    assert a.is_ccw and b.is_ccw
    assert hausdorff(a, b) < 2 * TOL


# ------------------------------------------------------------------------------------------ concave corners
def _rounded_l_inner_corner(arm: float = 0.09, width: float = 0.04) -> np.ndarray:
    """The virtual sharp concave corner of shapes.rounded_l() in its (centred) frame."""
    poly = np.array([[0, 0], [arm, 0], [arm, width], [width, width], [width, arm * 0.85], [0, arm * 0.85]])
    return np.array([width, width]) - poly.mean(axis=0)


def test_rounded_l_with_rho_beyond_the_corner_radius_fills_the_corner():
    c = shapes.rounded_l()
    rho = 0.012
    s = np.linspace(0, c.n, 200 * c.n, endpoint=False)
    assert 1 / -c.curvature(s).min() < rho  # precondition: the concave corner is tighter than the finger
    o = offset_contour(c, rho)
    o.validate()
    assert o.self_intersections() == []
    # distance rho everywhere within tol: the concave corner is pinned, so no exception is needed there
    assert_at_distance_rho(o, c, rho)
    assert_encloses(o, c, rho)

    # the Minkowski boundary has one sharp corner near (x_c + rho, y_c + rho) (the spline's corner
    # rounding reaches 12.5 mm along the horizontal arm, just past the touch point at 12 mm, which lifts
    # the corner by 6 um) and the fitted curve passes through it
    v = _rounded_l_inner_corner()
    assert np.any(np.all(np.isclose(c.control_points, v, atol=1e-12), axis=1))  # sanity of the geometry
    mb = minkowski_boundary(c, rho)
    assert mb.corner_index.size == 1
    np.testing.assert_allclose(mb.corners[0], v + rho, atol=1e-5)
    s_c, d_c = o.closest(mb.corners)
    assert d_c[0] < 1e-6
    # a finger disc centred at the offset's corner touches both arms and overlaps nothing
    centre = o.eval(s_c)[0]
    _, q = c.sample(2000)
    rel = q - v
    horizontal = q[(rel[:, 0] > rel[:, 1]) & (rel[:, 0] > 0)]  # the arm along +x from the corner
    vertical = q[(rel[:, 1] > rel[:, 0]) & (rel[:, 1] > 0)]  # the arm along +y
    for arm in (horizontal, vertical):
        assert abs(np.linalg.norm(arm - centre, axis=1).min() - rho) <= TOL
    assert c.closest(centre[None, :])[1][0] >= rho - TOL
    # the fitted curve turns right by 90 degrees through the corner (a sharp concave turn)
    t0, t1 = o.tangent(s_c - 0.05)[0], o.tangent(s_c + 0.05)[0]
    turn = np.degrees(np.arctan2(t0[0] * t1[1] - t0[1] * t1[0], t0 @ t1))
    assert turn == pytest.approx(-90.0, abs=3.0)


def test_rho_below_the_corner_radius_gives_a_smooth_offset():
    c = shapes.rounded_l()
    rho = 0.003
    assert minkowski_boundary(c, rho).corner_index.size == 0
    o = offset_contour(c, rho)
    assert_at_distance_rho(o, c, rho)
    assert_encloses(o, c, rho)


W, H, SLOT, DEPTH = 0.08, 0.06, 0.008, 0.04


def u_shape() -> Contour:
    """A U (outer 80 x 60 mm) with a slot 8 mm wide and 40 mm deep, opening upwards at x = W/2."""
    a, b = (W - SLOT) / 2, (W + SLOT) / 2
    return polyline_contour([(0, 0), (W, 0), (W, H), (b, H), (b, H - DEPTH), (a, H - DEPTH), (a, H), (0, H)],
                            spacing=0.004)


def test_narrow_slot_is_closed_by_the_offset():
    c = u_shape()
    c.validate()
    rho = 0.006  # 2 rho = 12 mm > 8 mm slot: the finger cannot enter the slot
    o = offset_contour(c, rho)
    o.validate()
    assert o.self_intersections() == []
    assert_at_distance_rho(o, c, rho)
    assert_encloses(o, c, rho)
    # the slot and its mouth are inside the grown contour; one sharp corner bridges the mouth
    assert o.contains(np.array([[W / 2, H - DEPTH / 2], [W / 2, H], [W / 2, H + 0.5 * rho]])).all()
    mb = minkowski_boundary(c, rho)
    assert mb.corner_index.size == 1
    # the bridge corner is at distance rho from both mouth edges: height sqrt(rho^2 - (SLOT/2)^2) above them
    # (the spline rounds the mouth edges, so allow a little)
    assert abs(mb.corners[0][0] - W / 2) < 1e-6
    assert mb.corners[0][1] > H


def test_wide_slot_stays_open():
    c = u_shape()
    rho = 0.003  # 2 rho = 6 mm < 8 mm: the finger fits into the slot
    o = offset_contour(c, rho)
    o.validate()
    assert_at_distance_rho(o, c, rho)
    assert not o.contains(np.array([[W / 2, H - DEPTH / 2]]))[0]


def test_enclosed_void_is_dropped(caplog):
    # a keyhole: a 12 mm mouth over a 40 x 25 mm cavity; with rho = 8 mm the mouth closes and the
    # cavity becomes a void of the Minkowski sum, unreachable from outside
    c = polyline_contour([(0, 0), (W, 0), (W, H), (0.046, H), (0.046, 0.045), (0.06, 0.045), (0.06, 0.02),
                          (0.02, 0.02), (0.02, 0.045), (0.034, 0.045), (0.034, H), (0, H)], spacing=0.004)
    c.validate()
    rho = 0.008
    with caplog.at_level(logging.INFO, logger="planner.offset"):
        o = offset_contour(c, rho)
    assert "dropped 1 enclosed void" in caplog.text
    o.validate()
    assert_at_distance_rho(o, c, rho)
    assert o.contains(np.array([[0.04, 0.0325]]))[0]  # the cavity centre is inside the outer boundary


# ------------------------------------------------------------------------------------------ measurement
def test_measure_offset_time_for_a_24_span_contour(record_property):
    c = shapes.peanut()
    assert c.n == 24
    t0 = time.perf_counter()
    o = offset_contour(c, 0.01)
    dt = time.perf_counter() - t0
    record_property("offset_24_spans_s", dt)
    log.info("offset of the 24-span peanut by 10 mm: n=%d in %.3f s", o.n, dt)
    assert_at_distance_rho(o, c, 0.01)


def test_a_pinched_grown_outline_is_fitted_within_a_looser_bound():
    """random-466 grown by 5 mm (a slot barely wider than 2 rho pinches the grown boundary): no fit is both
    simple and within 0.1 mm, so the search is repeated with a looser bound; the result is simple, holds the
    object, keeps every finger centre at least rho - tol from it, and reports the bound it met."""
    from pathlib import Path

    from planner.fit import polyline_crossings
    from planner.io import load_contour

    c = load_contour(Path(__file__).resolve().parents[2] / "data" / "corpus" / "random-466.contour.json")
    res = offset_contour(c, 0.005, full_output=True)
    o = res.contour
    assert 1e-4 < res.tol <= 3e-4 and res.met and res.max_error <= res.tol
    assert o.is_ccw and polyline_crossings(o.sample(24)[1]) == []
    _, inner = c.sample(32)
    assert o.contains(inner).all()
    assert o.closest(inner)[1].min() >= 0.005 - res.tol


def test_the_looser_attempts_reuse_the_fits_and_give_the_answers_of_a_fresh_search(monkeypatch):
    """holdout-877 grown by 5 mm needs a looser bound than 0.1 mm. The attempts share a memo: a repeated
    call with the memo refits only what depends on the bound; each attempt's answer (control points, error,
    bound, repairs) is bit for bit that of a search without the memo; without the last resort a bound that no
    near fit meets raises ContourError."""
    from pathlib import Path

    from planner import fit as fit_mod
    from planner.analysis import prepare_contour
    from planner.contour import ContourError
    from planner.io import load_contour

    c = prepare_contour(load_contour(Path(__file__).resolve().parents[2] / "data" / "holdout"
                                     / "holdout-877.contour.json"))
    res = offset_contour(c, 0.005, full_output=True)
    assert res.tol > 1e-4 and res.met
    c, _ = c.oriented()
    mb = minkowski_boundary(c, 0.005)
    kw = dict(max_control=max(96, 2 * c.n + 4 * mb.corner_index.size), corners=(mb.corner_index, mb.corner_direction),
              relax=True, start_n=c.n + 2 * mb.corner_index.size)
    _, inner = c.sample(16)

    def near(tol):      # offset_contour's check: no fit point closer than rho - tol to the object
        return lambda fit: None if c.closest(fit.sample(32)[1])[1].min() >= 0.005 - tol else "too close"

    calls = []
    real = fit_mod._fit_fixed
    monkeypatch.setattr(fit_mod, "_fit_fixed", lambda *a, **k: calls.append(a[1]) or real(*a, **k))
    memo: dict = {}
    counts = []
    for _ in range(2):
        calls.clear()
        with pytest.raises(ContourError):
            fit_mod.fit_search(mb.points, tol=1e-4, memo=memo, last_resort=False, accept=near(1e-4), **kw)
        counts.append(len(calls))
    # the repeat refits only the fold repairs of checks that reached the accept test (which depends on the bound)
    assert counts[0] > 20 and counts[1] < counts[0] / 2
    with_memo = fit_mod.fit_search(mb.points, tol=res.tol, memo=memo, accept=near(res.tol), **kw)
    fresh = fit_mod.fit_search(mb.points, tol=res.tol, accept=near(res.tol), **kw)
    assert np.array_equal(with_memo.contour.control_points, fresh.contour.control_points)
    assert (with_memo.max_error, with_memo.tol, with_memo.repairs) == (fresh.max_error, fresh.tol, fresh.repairs)
    assert np.array_equal(with_memo.contour.control_points, res.contour.control_points)
