"""Self-tests of the brute-force caging reference (planner.bruteforce) on cases with a known answer.

Every expected value is derived by hand below (and measured from the spline itself where the spline differs
from the ideal shape); none comes from the analytic planner.

Note on two-finger cages of convex shapes: a two-finger (squeezing) gripper cannot cage a convex object (paper,
abstract). On the ellipse the minor-axis squeeze is a saddle of sigma, not an immobilizing grasp: sliding the
fingers along the major axis at a constant opening narrows the chord between them, so the object escapes by a
translation. The sweep must therefore find NO cage for the ellipse or the (convex) spline square; the two-finger
cages are tested on a four-lobed shape with concave valleys instead.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from planner import shapes
from planner.bruteforce import BruteForceResult, CageEvent, GridSpec, brute_force_cages
from planner.contour import Contour
from planner.grippers import EquilateralGripper, ParallelJawGripper, ScaledTriangleGripper, TwoFingerGripper

OFFSET = np.array([0.0031, -0.0017])  # off-grid shift so that no grid point sits on a symmetry centre


def _shifted(contour: Contour, off=OFFSET) -> Contour:
    return Contour(np.asarray(contour.control_points) + off)


def _radii(contour: Contour, centre) -> np.ndarray:
    _, p = contour.sample(400)
    return np.linalg.norm(p - centre, axis=1)


def _lobed(n: int = 32, lobes: int = 4, eps: float = 0.3, R: float = 0.04) -> Contour:
    """r = R (1 + eps cos(lobes phi)), control points at n evenly spaced angles (n divisible by lobes, so the
    spline keeps the lobes-fold symmetry exactly); concave valleys for eps > 1/(lobes^2 + 1)."""
    phi = 2 * np.pi * np.arange(n) / n
    r = R * (1 + eps * np.cos(lobes * phi))
    return _shifted(Contour(np.c_[r * np.cos(phi), r * np.sin(phi)]))


# ----------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def circle_eq():
    """Equilateral gripper around the spline circle of radius ~0.0392 m."""
    c = _shifted(shapes.circle())
    g = EquilateralGripper(0.12)
    spec = GridSpec.auto(c, g, sigma_top=0.06)
    return c, g, spec, brute_force_cages(c, g, spec)


@pytest.fixture(scope="module")
def lobed_two():
    c = _lobed()
    g = TwoFingerGripper(0.15)
    return c, g, brute_force_cages(c, g)


# ----------------------------------------------------------------------------------------------- equilateral
def test_equilateral_circle_cage_matches_hand_derivation(circle_eq):
    """Disc of radius rho, fingers at p + sigma u_k (u_k 120 degrees apart). All fingers are outside iff
    |p - c + sigma u_k| > rho for every k. The smallest opening of a triangle around the disc is p = c,
    sigma = rho (sigma_0 = rho: all three fingers touch). The disc escapes between two fingers once their
    distance sigma sqrt(3) exceeds its diameter 2 rho, so the cage dies at sigma_1 = 2 rho / sqrt(3), merging
    with the outside. The spline's radius varies between r_min and r_max (a few micrometres)."""
    c, g, spec, res = circle_eq
    r = _radii(c, OFFSET)
    rmin, rmax = float(r.min()), float(r.max())
    assert rmax - rmin < 2e-5
    assert len(res.events) == 1, res.events
    ev = res.events[0]
    assert rmin - ev.birth_error <= ev.birth_sigma <= rmax + ev.birth_error
    s1 = 2 / math.sqrt(3) * np.array([rmin, rmax])
    assert s1[0] - ev.death_error <= ev.death_sigma <= s1[1] + ev.death_error
    assert ev.merged_with == "outside" and not ev.boundary_death
    # the grid error is sensible: about a millimetre, not a centimetre
    assert 2e-4 < ev.birth_error < 3e-3 and 2e-4 < ev.death_error < 3e-3
    # born with the palm at the disc centre (every theta is born together: a continuous family)
    assert np.hypot(*(np.asarray(ev.birth_pose[:2]) - OFFSET)) <= 2 * spec.xy_step
    assert 0 <= ev.birth_pose[2] < g.symmetry_period


def test_component_at_membership(circle_eq):
    c, g, spec, res = circle_eq
    ev = res.events[0]
    mid = 0.5 * (ev.birth_sigma + ev.death_sigma)
    centre = (OFFSET[0], OFFSET[1], 0.3)
    assert res.component_at(centre, mid) == ev.label
    assert res.in_cage(ev, centre, mid)
    # the same physical configuration relabelled (theta + period) is the same cell
    assert res.component_at((OFFSET[0], OFFSET[1], 0.3 + g.symmetry_period), mid) == ev.label
    # above the puncture the cage is gone
    assert not res.in_cage(ev, centre, ev.death_sigma + 2 * ev.death_error)
    assert res.component_at(centre, ev.death_sigma + 2 * ev.death_error) == 0
    # below sigma_0 the centred triangle has its fingers inside the disc
    assert res.component_at(centre, ev.birth_sigma - 3 * ev.birth_error) == -1
    # a gripper far from the object, or off the grid, is outside
    assert res.component_at((OFFSET[0] + 0.055, OFFSET[1], 0.3), mid) == 0
    assert res.component_at((1.0, 1.0, 0.0), mid) == 0


# ----------------------------------------------------------------------------------------------- two-finger
@pytest.mark.parametrize("make", [lambda: shapes.ellipse(a=0.05, b=0.035), lambda: shapes.regular_polygon(4)],
                         ids=["ellipse", "square"])
def test_two_finger_convex_shapes_have_no_cage(make):
    """A convex object cannot be caged by two squeezing fingers (see the module docstring)."""
    c = _shifted(make())
    g = TwoFingerGripper(0.15)
    res = brute_force_cages(c, g)
    assert res.events == []
    assert res.n_births == res.n_noise + res.n_vanished + len(res.events)


def test_two_finger_ellipse_minor_axis_squeeze_is_outside():
    """The minor-axis squeeze (fingers at (0, +-b_eff)) becomes free at sigma = 2 b_eff and is then already
    in the outside component: a saddle, not a cage. Across the major axis the same holds at 2 a_eff."""
    c = _shifted(shapes.ellipse(a=0.05, b=0.035))
    g = TwoFingerGripper(0.15)
    res = brute_force_cages(c, g)
    _, p = c.sample(400)
    a_eff = 0.5 * float(p[:, 0].max() - p[:, 0].min())
    b_eff = 0.5 * float(p[:, 1].max() - p[:, 1].min())
    assert 0.034 < b_eff < 0.0352 and 0.049 < a_eff < 0.0502
    e = res.error_at(2 * b_eff)
    across_minor = (OFFSET[0], OFFSET[1], math.pi / 2)  # fingers along y
    assert res.component_at(across_minor, 2 * b_eff - 2 * e) == -1
    assert res.component_at(across_minor, 2 * b_eff + 2 * e) == 0
    across_major = (OFFSET[0], OFFSET[1], 0.0)
    e = res.error_at(2 * a_eff)
    assert res.component_at(across_major, 2 * a_eff - 2 * e) == -1
    assert res.component_at(across_major, 2 * a_eff + 2 * e) == 0


def test_two_finger_four_lobed_shape_two_symmetric_cages(lobed_two):
    """Four lobes, concave valleys at phi = pi/4 + k pi/2. Two fingers in opposite valleys squeeze across the
    centre: moving either finger along the curve moves it away from the other (concave valley), so that pair
    is an immobilizing grasp at sigma_0 = 2 r_valley (the smallest radius of the spline, measured). The
    valley pairs at pi/4 and 3 pi/4 are images of each other under the shape's rotation by pi/2, so there are
    two cages with equal sigma_0 and sigma_1, poses rotated by pi/2 (theta mod pi for this gripper)."""
    c, g, res = lobed_two
    r = _radii(c, OFFSET)
    sigma0 = 2 * float(r.min())
    assert len(res.events) == 2, res.events
    e1, e2 = res.events
    for ev in (e1, e2):
        assert abs(ev.birth_sigma - sigma0) <= ev.birth_error
        assert np.hypot(*(np.asarray(ev.birth_pose[:2]) - OFFSET)) <= 2 * res.spec.xy_step
        assert ev.death_sigma is not None and ev.death_sigma - ev.birth_sigma > 3 * ev.death_error
        assert ev.merged_with in ("outside", "component") and not ev.boundary_death
    assert abs(e1.birth_sigma - e2.birth_sigma) <= max(e1.birth_error, e2.birth_error)
    assert abs(e1.death_sigma - e2.death_sigma) <= max(e1.death_error, e2.death_error)
    # valley directions pi/4 and 3 pi/4: the finger axis lies along a valley pair
    thetas = sorted(ev.birth_pose[2] for ev in (e1, e2))
    tol = 2 * res.spec.theta_step + 2 * e1.birth_error / 0.03
    assert abs(thetas[0] - math.pi / 4) <= tol and abs(thetas[1] - 3 * math.pi / 4) <= tol
    assert abs((thetas[1] - thetas[0]) - math.pi / 2) <= tol


# ----------------------------------------------------------------------------------------------- parallel jaw
def test_parallel_jaw_circle_cage_matches_hand_derivation():
    """Jaw fingers f1, f2 a fixed c apart, thumb on their bisector at distance sigma. Around a disc of radius
    rho (c < 2 rho, so the disc cannot pass between the jaw fingers) the tightest grasp has both jaw fingers
    and the thumb on the circle: the centre is h = sqrt(rho^2 - c^2/4) from the jaw line and sigma_0 = h + rho.
    The disc escapes between the thumb and a jaw finger once |f1 - f3| = sqrt(c^2/4 + sigma^2) reaches 2 rho:
    sigma_1 = sqrt(4 rho^2 - c^2/4). The fixed pair also tests the phantom-free handling of fingers that do
    not move with sigma (exactly one cage must come out)."""
    c = _shifted(shapes.circle())
    jaw = 0.06
    g = ParallelJawGripper(c=jaw, sigma_max=0.15)
    res = brute_force_cages(c, g, GridSpec.auto(c, g, sigma_top=0.09))
    r = _radii(c, OFFSET)
    rho = np.array([r.min(), r.max()])
    s0 = np.sqrt(rho ** 2 - jaw ** 2 / 4) + rho
    s1 = np.sqrt(4 * rho ** 2 - jaw ** 2 / 4)
    assert len(res.events) == 1, res.events
    ev = res.events[0]
    assert s0[0] - ev.birth_error <= ev.birth_sigma <= s0[1] + ev.birth_error
    assert s1[0] - ev.death_error <= ev.death_sigma <= s1[1] + ev.death_error
    assert ev.merged_with == "outside"
    # the palm centre sits on the jaw line, h from the disc centre
    h = float(np.sqrt(rho.mean() ** 2 - jaw ** 2 / 4))
    d = np.hypot(*(np.asarray(ev.birth_pose[:2]) - OFFSET))
    assert abs(d - h) <= 2 * res.spec.xy_step


# ----------------------------------------------------------------------------------------------- grid / input
def test_gridspec_auto_and_refined():
    c = shapes.pear()
    g = EquilateralGripper(0.12)
    s = GridSpec.auto(c, g)
    assert s.periodic and s.theta_period == pytest.approx(2 * math.pi / 3)
    top = GridSpec.default_sigma_top(c, g, s.xy_step, s.sigma_step)  # the caging bound + a few steps
    assert g.caging_bound(c.diameter) + s.sigma_step < top <= g.sigma_max
    assert s.sigma_top <= top + 1e-12 and s.sigma_top > top - s.sigma_step
    _, p = c.sample(64)
    assert s.xs[0] < p[:, 0].min() and s.xs[-1] > p[:, 0].max()
    assert s.ys[0] < p[:, 1].min() and s.ys[-1] > p[:, 1].max()
    r = s.refined(2)
    assert r.xy_step == pytest.approx(s.xy_step / 2) and r.theta_steps == 2 * s.theta_steps
    assert r.xs[-1] == pytest.approx(s.xs[-1]) and r.sigma_top == pytest.approx(s.sigma_top)


def test_bad_input_raises():
    c = shapes.pear()
    g = EquilateralGripper(0.12)
    with pytest.raises(ValueError, match="sigma_max"):
        GridSpec.auto(c, g, sigma_top=0.2)
    with pytest.raises(ValueError, match="xy_step"):
        GridSpec(x_min=0, y_min=0, nx=5, ny=5, xy_step=-1.0, theta_period=1.0, theta_steps=4, sigma_min=0.01,
                 sigma_step=0.001, sigma_layers=3)
    spec = GridSpec.auto(c, g)
    with pytest.raises(ValueError, match="symmetry period"):
        brute_force_cages(c, TwoFingerGripper(0.12), spec)
    with pytest.raises(ValueError, match="refine_factor"):
        brute_force_cages(c, g, spec, refine_factor=3)
    with pytest.raises(ValueError, match="death_factor"):
        brute_force_cages(c, g, spec, death_factor=0)
    with pytest.raises(ValueError, match="theta_count"):
        GridSpec(x_min=0, y_min=0, nx=5, ny=5, xy_step=0.001, theta_period=1.0, theta_steps=4, sigma_min=0.01,
                 sigma_step=0.001, sigma_layers=3, theta_count=9)

    class Lopsided(ScaledTriangleGripper):  # claims a 3-fold symmetry its triangle does not have
        symmetry_period = 2 * math.pi / 3

    lop = Lopsided(0.12, [[1.0, 0.0], [-0.5, 0.9], [-0.5, -0.8]])
    with pytest.raises(ValueError, match="not invariant"):
        brute_force_cages(c, lop, GridSpec.auto(c, lop, xy_step=0.004, sigma_step=0.004))


def test_result_types(circle_eq):
    _, _, _, res = circle_eq
    assert isinstance(res, BruteForceResult)
    assert all(isinstance(e, CageEvent) for e in res.events)
    assert set(res.timings_s) >= {"raster", "sweep", "refine", "total"}
    assert res.error >= res.error_at(res.spec.sigma_min) > 0


# ----------------------------------------------------------------------------------------------- convergence
@pytest.mark.slow
@pytest.mark.parametrize("name,gripper", [("pear", EquilateralGripper(0.12)),
                                          ("peanut", TwoFingerGripper(0.15))], ids=["pear-eq", "peanut-two"])
def test_halving_the_steps_moves_estimates_less_than_the_error(name, gripper):
    """Halving every step (x, y, theta, sigma) moves each cage's birth and death by less than the coarse
    grid's stated error, and finds the same cages."""
    c = shapes.by_name(name)
    spec = GridSpec.auto(c, gripper)
    coarse = brute_force_cages(c, gripper, spec)
    fine = brute_force_cages(c, gripper, spec.refined(2))
    assert len(coarse.events) == len(fine.events) >= 1
    for a, b in zip(coarse.events, fine.events):
        assert abs(a.birth_sigma - b.birth_sigma) <= a.birth_error
        assert (a.death_sigma is None) == (b.death_sigma is None)
        if a.death_sigma is not None:
            assert abs(a.death_sigma - b.death_sigma) <= a.death_error
        assert b.death_error < a.death_error


# ----------------------------------------------------------------------------------------------- sharp corners
def _plus(a: float = 0.045, b: float = 0.015) -> Contour:
    """A plus sign with sharp corners (every corner control point tripled: the spline passes through it with
    a kink), four concave ones among them; off-grid shift."""
    corners = [(b, -b), (a, -b), (a, b), (b, b), (b, a), (-b, a), (-b, b), (-a, b), (-a, -b), (-b, -b),
               (-b, -a), (b, -a)]
    return _shifted(Contour(np.repeat(np.array(corners, float), 3, axis=0)))


def _dense_l() -> np.ndarray:
    """An L-shaped polygon (CCW, 1 m squares) with its reflex corner at (1, 1), densely sampled."""
    from planner.bruteforce_geometry import dense_polygon  # noqa: F401  (the module under test)
    poly = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    return np.vstack([np.linspace(poly[k], poly[(k + 1) % 6], 50, endpoint=False) for k in range(6)])


def test_signed_distance_sign_at_sharp_corners():
    """Regression (defect 1): the sign came from the side of the nearest segment, wrong where the nearest
    point of the curve is a corner vertex (r300 grown by 5 mm: a finger 2.86 mm inside a concave corner got
    +2.86 mm and a false cage was born). Now from a point-in-polygon test: points nearest the reflex corner
    of an L, inside and outside, and nearest a convex corner from outside."""
    from matplotlib.path import Path

    from planner.bruteforce_geometry import Raster, polyline_signed_distance
    dense = _dense_l()
    q = np.array([[1.05, 1.02], [0.9, 0.95], [0.98, 0.999], [1.5, 1.5], [2.1, 1.05], [2.05, -0.1]])
    d, sign = polyline_signed_distance(dense, q)
    assert sign.tolist() == [1.0, -1.0, -1.0, 1.0, 1.0, 1.0]
    assert d[1] == pytest.approx(math.hypot(0.1, 0.05), rel=1e-9)
    # the whole raster: every pixel's sign agrees with an exact point-in-polygon test
    h = 0.01
    rast = Raster(dense, (0.0031, 0.0067), h, band=0.2)  # no pixel centre on the curve
    ii, jj = np.meshgrid(np.arange(rast.W), np.arange(rast.H), indexing="ij")
    pts = np.c_[rast.X0 + ii.ravel() * h, rast.Y0 + jj.ravel() * h]
    inside = Path(dense).contains_points(pts).reshape(rast.W, rast.H)
    assert np.array_equal(rast.sd <= 0, inside)


def test_error_bounded_at_sharp_corners():
    """Regression (defect 2): the sub-step term used the largest curvature of the polyline (here ~3e12 1/m
    at the tripled control points), giving errors of metres. Its bound now comes from the turning over one
    finger step (at most the step itself), so the errors stay a cell or so, and every death is refined."""
    from planner.bruteforce_geometry import Turning, dense_polygon
    c = _plus()
    poly = dense_polygon(c, spacing=1e-4)
    assert Turning(poly)(1e-3) == pytest.approx(math.pi / 2, abs=0.05)  # one corner per millimetre arc
    g = EquilateralGripper(0.12)
    res = brute_force_cages(c, g)
    s = res.spec
    # the whole error: the move term plus at most one sigma step (here at most half of it: a corner's
    # sagitta is bounded by half the finger's step)
    move = s.xy_step / math.sqrt(2) + s.sigma_top * s.theta_step / 2 + s.xy_step / s.raster_factor / math.sqrt(2)
    assert res.error <= move + 0.5 * s.sigma_step + 1e-12
    for ev in res.events:
        assert ev.refined and ev.death_refined and not ev.boundary_death
        assert ev.birth_error < 1e-3 and ev.death_error < 1.5e-3
    # the deep cages: four images of one under the plus's four-fold symmetry (shallow ones near the
    # persistence threshold may come in incomplete sets on the grid)
    deep = [ev for ev in res.events if ev.death_sigma - ev.birth_sigma > 10 * ev.death_error]
    assert len(deep) == 4
    assert max(ev.birth_sigma for ev in deep) - min(ev.birth_sigma for ev in deep) <= deep[0].birth_error


@pytest.mark.parametrize("gripper", [EquilateralGripper(0.12), TwoFingerGripper(0.15)], ids=["eq", "two"])
def test_gridspec_theta_steps_for_the_farthest_finger(gripper):
    """Regression (defect 3): theta steps were sized for fingers L/2 from the palm, so at wide openings one
    rotation step moved a finger by several xy steps and the coarse grid made cages above the physical bound.
    Now the sweep stops a few steps above ``gripper.caging_bound(D)`` (nothing is caged above it) and one
    theta step moves the farthest finger by at most one xy step wherever a cage can live, up to that bound;
    an explicit top of sigma_max sweeps higher but refines theta no further (nothing to resolve there)."""
    c = shapes.pear()
    bound = gripper.caging_bound(c.diameter)
    s = GridSpec.auto(c, gripper)
    assert bound + s.sigma_step < s.sigma_top <= min(gripper.sigma_max, bound + 12 * s.sigma_step)
    full = GridSpec.auto(c, gripper, sigma_top=gripper.sigma_max)
    assert full.theta_steps <= s.theta_steps
    for spec in (s, full):
        R = float(np.max(np.linalg.norm(gripper.fingers(np.zeros(3), bound), axis=-1)))
        assert R * spec.theta_step <= spec.xy_step * (1 + 1e-9)


def test_gridspec_theta_steps_parallel_jaw_reach():
    """The parallel jaw has no caging bound (its bar can be trapped at any opening), but above
    sqrt(D^2 - c^2/4) the thumb cannot touch the object together with a jaw finger: theta steps are sized for
    the thumb up to there (hand-derived reach), and for the bar's fingers above."""
    from planner.bruteforce_geometry import dense_polygon, diameter
    from planner.bruteforce_grid import _reach_top
    c = shapes.pear()
    g = ParallelJawGripper(c=0.03, sigma_max=0.15)
    D = diameter(dense_polygon(c))
    s = GridSpec.auto(c, g, sigma_top=g.sigma_max)
    reach = math.sqrt(D ** 2 - 0.03 ** 2 / 4)
    top = _reach_top(g, D, s.sigma_min, s.sigma_top, s.xy_step, s.sigma_step)
    assert reach <= top <= reach + 2 * s.xy_step + 4 * s.sigma_step
    R = float(np.max(np.linalg.norm(g.fingers(np.zeros(3), reach), axis=-1)))
    assert R * s.theta_step <= s.xy_step * (1 + 1e-9)


def test_no_cage_above_the_caging_bound():
    """Regression (defect 3): swept to sigma_max, the two-finger gripper finds no cage born above the
    physical bound (D: the fingers are farther apart than the object is wide)."""
    c = _lobed()
    g = TwoFingerGripper(0.15)
    bound = g.caging_bound(c.diameter)
    res = brute_force_cages(c, g, GridSpec.auto(c, g, sigma_top=g.sigma_max))
    assert len(res.events) == 2
    assert all(ev.birth_sigma <= bound and (ev.death_sigma or np.inf) <= bound + ev.death_error
               for ev in res.events)


# ----------------------------------------------------------------------------------------------- birth polish
def test_polished_birth_of_the_circle_is_exact(circle_eq):
    """The continuous polish of the birth: the triangle around the disc closes to sigma_0 = rho with the palm
    at the centre (the grid alone places it within its error, about a millimetre)."""
    c, g, spec, res = circle_eq
    ev = res.events[0]
    r = _radii(c, OFFSET)
    assert ev.polished
    assert float(r.min()) - 1e-6 <= ev.birth_sigma <= float(r.max()) + 1e-6
    assert np.hypot(*(np.asarray(ev.birth_pose[:2]) - OFFSET)) <= 1e-4


def test_polished_birth_lies_on_the_flat_valley_floor():
    """Pear, equilateral: the grasp's valley is flat along theta (rotating by 0.2 rad with x, y following
    raises sigma by about 0.1 mm), so the lowest grid cell sits anywhere along it. The polished birth is no
    higher than the grid's, within its error, free (every finger outside the curve) and tight (closing by
    0.02 mm at that pose puts a finger inside)."""
    from matplotlib.path import Path
    c = shapes.pear()
    g = EquilateralGripper(0.12)
    spec = GridSpec.auto(c, g)
    raw = brute_force_cages(c, g, spec, polish=False).events
    pol = brute_force_cages(c, g, spec).events
    assert len(raw) == len(pol) == 1
    a, b = raw[0], pol[0]
    assert b.polished and not a.polished
    assert a.birth_sigma - a.birth_error <= b.birth_sigma <= a.birth_sigma + 1e-12
    # its error: the interval between the grid's lower bound and the polished (upper) bound
    assert b.birth_error <= a.birth_error
    assert b.birth_sigma - b.birth_error == pytest.approx(a.birth_sigma - a.birth_error, abs=1e-12)
    _, p = c.sample(400)
    path = Path(p)
    pose = np.asarray(b.birth_pose)
    assert not path.contains_points(g.fingers(pose, b.birth_sigma + 1e-6)).any()
    assert path.contains_points(g.fingers(pose, b.birth_sigma - 2e-5)).any()
    assert b.death_sigma == a.death_sigma


# ----------------------------------------------------------------------------------------------- relative error
def test_relative_error_refines_each_cage_to_a_fraction_of_its_depth(lobed_two):
    """relative_error=0.2: every cage is refined on local grids (up to 16x) until its birth + death error is
    at most a fifth of its depth; the estimates stay within the coarser errors."""
    c, g, coarse = lobed_two
    res = brute_force_cages(c, g, relative_error=0.2)
    assert len(res.events) == len(coarse.events) == 2
    for a, b in zip(coarse.events, res.events):
        assert b.birth_error + b.death_error <= 0.2 * (b.death_sigma - b.birth_sigma) + 1e-12
        assert abs(a.birth_sigma - b.birth_sigma) <= a.birth_error
        assert abs(a.death_sigma - b.death_sigma) <= a.death_error + b.death_error


def test_duplicate_polished_births_are_one_cage():
    """Two grid components whose polished births are the same configuration are one true component (the grid
    split it): the one that dies first is kept; distinct births and unpolished ones are left alone."""
    from planner.bruteforce_refine import merge_duplicates
    P = 2 * math.pi / 3
    a = CageEvent(0.01826, (0.007, 0.011, 1.2), 0.02734, "outside", polished=True)
    b = CageEvent(0.01826 + 1e-8, (0.007 + 1e-6, 0.011, 1.2 + P), 0.02802, "outside", polished=True)
    c = CageEvent(0.01826, (0.030, 0.011, 1.2), 0.03, "outside", polished=True)
    d = CageEvent(0.01826, (0.007, 0.011, 1.2), 0.029, "outside", polished=False)
    out, n = merge_duplicates([b, a, c, d], P, (0.0, 1.0))
    assert n == 1 and out == [a, c, d]


def test_sweep_follows_each_component_to_the_outside(lobed_two):
    """track_escape (the death refinement's mode): the records' births and deaths are those of the plain
    sweep; each persistent record also gets the sigma at which its component, through its merges, joins the
    outside: not below its death, and equal to it (the same bisection) when it dies into the outside."""
    from planner.bruteforce_geometry import Raster, dense_polygon
    from planner.bruteforce_grid import gripper_rates
    from planner.bruteforce_sweep import sweep

    c, g, _ = lobed_two
    spec = GridSpec.auto(c, g)
    hr = spec.xy_step / spec.raster_factor
    _, _, rate_max = gripper_rates(g, spec.sigmas)
    poly = dense_polygon(c, spacing=min(4 * hr, spec.xy_step / 2))
    rast = Raster(poly, (spec.x_min, spec.y_min), hr, band=1.5 * rate_max * spec.sigma_step + 4 * hr)
    plain = sweep(spec, g, rast, 2.0, 7, keep_bounded=False)
    tracked = sweep(spec, g, rast, 2.0, 7, keep_bounded=False, track_escape=True)
    born = [r for r in tracked["records"] if not r.get("pre")]  # "pre": bounded at the lowest layer
    assert len(plain["records"]) == len(born)
    n = 0
    for a, b in zip(plain["records"], born):
        assert (a["birth_sigma"], a["death_sigma"], a["vanished"]) == (b["birth_sigma"], b["death_sigma"],
                                                                     b["vanished"])
        if b["vanished"] or b["death_sigma"] is None or b["death_sigma"] - b["birth_sigma"] < tracked["thr"]:
            continue
        n += 1
        assert b["escape_sigma"] is not None and b["escape_sigma"] >= b["death_sigma"] - 1e-12
        if b["merged_with"] == "outside":
            assert b["escape_sigma"] == pytest.approx(b["death_sigma"], abs=spec.sigma_step / 2 ** 6)
    assert n == 2


def test_fine_cells_of_coarse_cells_are_at_the_same_pose():
    """The death window sweep finds a cage by the coarse cells it holds: each maps to the fine cell at the
    same (x, y, theta); the ones outside the fine box are dropped."""
    from planner.bruteforce_refine import _death_spec, _fine_cells

    S = GridSpec(x_min=-0.05, y_min=-0.04, nx=40, ny=30, xy_step=0.0025, theta_period=2 * math.pi / 3,
                 theta_steps=24, sigma_min=0.01, sigma_step=0.001, sigma_layers=40, raster_factor=16)
    rec = dict(extent=(10, 14, 5, 9, np.array([22, 23, 0, 1])), birth_sigma=0.02, death_sigma=0.03)
    f = 4
    sub = _death_spec(S, rec, 0.001, f, 1e12, pad=2, pad_t=2, window=(0.029, 0.031))
    assert sub is not None and not sub.periodic
    i, a, b = np.array([23, 0, 1, 12, 5]), np.array([12, 9, 16, 12, 12]), np.array([7, 4, 11, 7, 20])
    fine = _fine_cells(S, sub, f, (i * S.nx + a) * S.ny + b)
    assert fine.size == 3  # the last two lie outside the theta window (step 12) and the y range (cell 20)
    it, rem = np.divmod(fine, sub.nx * sub.ny)
    fa, fb = np.divmod(rem, sub.ny)
    assert np.allclose(sub.x_min + fa * sub.xy_step, S.x_min + a[:3] * S.xy_step)
    assert np.allclose(sub.y_min + fb * sub.xy_step, S.y_min + b[:3] * S.xy_step)
    dth = (sub.theta_min + it * sub.theta_step - i[:3] * S.theta_step + S.theta_period / 2) % S.theta_period
    assert np.allclose(dth, S.theta_period / 2)
