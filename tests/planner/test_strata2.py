"""Tests of planner.strata2: double normals (exact root isolation) and the two-finger critical points."""
from __future__ import annotations

import numpy as np
import pytest

from planner import shapes
from planner.contour import Contour, ContourError
from planner.equilibrium import contact_multipliers
from planner.grippers import EquilateralGripper, ParallelJawGripper, TwoFingerGripper
from planner.strata2 import contact_space_grid, double_normals, two_finger_critical_points

GENERIC = {"pear": shapes.pear, "peanut": shapes.peanut, "star": shapes.star, "rounded_l": shapes.rounded_l}


# ----------------------------------------------------------------------------- independent helpers
def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _gap(x, y, n):
    d = np.abs(np.mod(np.asarray(x) - np.asarray(y), n))
    return np.minimum(d, n - d)


def _equations(contour, sa, sb):
    D = contour.eval(sa) - contour.eval(sb)
    return np.sum(D * contour.d1(sa), -1), np.sum(D * contour.d1(sb), -1)


def _newton(contour, sa, sb, iters=40):
    """Plain Newton on the two double-normal equations, written independently of the module."""
    for _ in range(iters):
        ra, rb, da, db = contour.eval(sa), contour.eval(sb), contour.d1(sa), contour.d1(sb)
        D = ra - rb
        f = np.stack([np.sum(D * da, -1), np.sum(D * db, -1)], -1)
        J = np.empty(sa.shape + (2, 2))
        J[..., 0, 0] = np.sum(da * da, -1) + np.sum(D * contour.d2(sa), -1)
        J[..., 0, 1] = -np.sum(da * db, -1)
        J[..., 1, 0] = np.sum(da * db, -1)
        J[..., 1, 1] = -np.sum(db * db, -1) + np.sum(D * contour.d2(sb), -1)
        step = (np.linalg.pinv(J) @ f[..., None])[..., 0]   # pinv: families make J singular
        step = np.clip(step, -0.1, 0.1)
        sa, sb = sa - step[..., 0], sb - step[..., 1]
    return np.mod(sa, contour.n), np.mod(sb, contour.n)


def brute_force_double_normals(contour, per_span=24, band=0.5):
    """Dense scan: grid cells (a < b, periodic gap > band spans) in which both equations change sign
    among the four corners, each polished by Newton from the cell centre; converged roots that stay
    within two cells of their start are deduplicated. Returns (m, 2) sorted unordered pairs."""
    n = contour.n
    N = n * per_span
    h = 1.0 / per_span
    s = (np.arange(N) + 0.37) * h  # offset: no node exactly on a symmetric root
    r, t = contour.eval(s), contour.d1(s)
    D = r[:, None, :] - r[None, :, :]
    F1 = np.einsum("abx,ax->ab", D, t)
    F2 = np.einsum("abx,bx->ab", D, t)

    def changes(F):
        c = [F, np.roll(F, -1, 0), np.roll(F, -1, 1), np.roll(np.roll(F, -1, 0), -1, 1)]
        return (np.minimum.reduce(c) <= 0) & (np.maximum.reduce(c) >= 0)

    A, B = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")
    mask = changes(F1) & changes(F2) & (A < B) & (_gap(s[A], s[B], n) > band)
    a, b = np.nonzero(mask)
    sa0, sb0 = s[a] + 0.5 * h, s[b] + 0.5 * h
    sa, sb = _newton(contour, sa0, sb0)
    f1, f2 = _equations(contour, sa, sb)
    ok = (np.maximum(np.abs(f1), np.abs(f2)) < 1e-12) & (_gap(sa, sa0, n) < 2 * h) & (_gap(sb, sb0, n) < 2 * h)
    out = []
    for x, y in zip(sa[ok], sb[ok]):
        if not any(_match((x, y), o, n, 1e-7) for o in out):
            out.append((x, y))
    return np.array([sorted(p) for p in out]).reshape(-1, 2)


def _match(p, q, n, tol):
    """Same unordered pair of curve parameters (periodic), scalar fast path."""
    def g(x, y):
        d = abs(float(x) - float(y)) % n
        return min(d, n - d)
    return (max(g(p[0], q[0]), g(p[1], q[1])) < tol
            or max(g(p[0], q[1]), g(p[1], q[0])) < tol)


def _on_straight(contour, s):
    """On a straight piece of the contour (either side of a span joint counts)."""
    k = [np.abs(contour.curvature(s + e)) for e in (-1e-9, 0.0, 1e-9)]
    return np.minimum.reduce(k) * contour.size < 1e-6


def _family_member(contour, sa, sb):
    """Both contacts on straight pieces with parallel tangents: a continuous family of double normals."""
    ta, tb = contour.tangent(sa), contour.tangent(sb)
    parallel = np.abs(ta[..., 0] * tb[..., 1] - ta[..., 1] * tb[..., 0]) < 1e-9
    return _on_straight(contour, sa) & _on_straight(contour, sb) & parallel


def c_shape() -> Contour:
    """A 'C': outer half-ellipse arc, inner arc, rounded caps; its mouth opens towards +x. CCW."""
    th0 = np.deg2rad(40)
    to = np.linspace(th0, 2 * np.pi - th0, 17)
    outer = np.c_[0.05 * np.cos(to), 0.04 * np.sin(to)]
    ti = to[::-1]
    inner = np.c_[0.03 * np.cos(ti), 0.02 * np.sin(ti)]
    cap1 = 0.5 * (outer[-1] + inner[0]) + np.array([0.004, 0.0])
    cap2 = 0.5 * (inner[-1] + outer[0]) + np.array([0.004, 0.0])
    return Contour(np.vstack([outer, cap1, inner, cap2]))


def _sigma_fn(contour, gripper, i, j):
    def f(si, sj):
        d = np.linalg.norm(contour.eval(si) - contour.eval(sj), axis=-1)
        return gripper.pair_sigma(i, j, d)[0]
    return f


# ----------------------------------------------------------------------------- ellipse
def test_ellipse_double_normals_are_the_two_axes():
    c = shapes.ellipse()
    dn = double_normals(c)
    assert dn.shape == (2, 2)
    on_y, on_x = 0, 0
    for sa, sb in dn:
        pa, pb = c.eval(sa), c.eval(sb)
        if abs(pa[0]) < 1e-9 and abs(pb[0]) < 1e-9:        # minor axis (the y axis)
            on_y += 1
            np.testing.assert_allclose(pb, [pa[0], -pa[1]], atol=1e-9)   # mirror images about the x axis
        elif abs(pa[1]) < 1e-9 and abs(pb[1]) < 1e-9:      # major axis (the x axis)
            on_x += 1
            np.testing.assert_allclose(pb, [-pa[0], pa[1]], atol=1e-9)
        else:
            pytest.fail(f"unexpected double normal {sa, sb}: points {pa}, {pb}")
    assert on_x == 1 and on_y == 1
    # parameters: control point k sits at angle 2 pi k / 24 and is the middle (u = 1/2) of span k - 1
    np.testing.assert_allclose(np.sort(dn.ravel()), [5.5, 11.5, 17.5, 23.5], atol=1e-9)


def test_ellipse_two_finger_classes():
    """Both axes are squeezing equilibria. In contact coordinates the minor axis is a SADDLE of
    sigma(s_i, s_j) (index 1: sliding both fingers sideways shortens the vertical chord, so a convex
    object is never caged by two fingers), the major axis (the diameter) a maximum (index 2)."""
    c = shapes.ellipse()
    g = TwoFingerGripper(0.2)
    cps = two_finger_critical_points(c, g)
    assert len(cps) == 4                       # 2 double normals x 2 orientations
    assert [cp.sigma for cp in cps] == sorted(cp.sigma for cp in cps)
    minor = [cp for cp in cps if abs(c.eval(cp.contacts[0])[0]) < 1e-9]
    major = [cp for cp in cps if abs(c.eval(cp.contacts[0])[1]) < 1e-9]
    assert len(minor) == 2 and len(major) == 2
    for cp in minor + major:
        assert cp.kind == "two-finger" and cp.fingers == (0, 1)
        assert cp.is_equilibrium and all(m > 0 for m in cp.multipliers)
        assert not cp.degenerate
        ri, rj = c.eval(np.array(cp.contacts))
        assert cp.sigma == pytest.approx(np.linalg.norm(ri - rj), rel=1e-12)
        F = g.fingers(np.array(cp.pose), cp.sigma)
        np.testing.assert_allclose(F, [ri, rj], atol=1e-12)
    for cp in minor:
        assert cp.index == 1 and cp.role == "puncture"
        e = np.array(cp.descent_directions[0])
        assert np.linalg.norm(e) == pytest.approx(1.0)
        # descending along e lowers sigma on both sides
        f = _sigma_fn(c, g, 0, 1)
        for sgn in (1, -1):
            si, sj = np.array(cp.contacts) + sgn * 1e-2 * e
            assert f(si, sj) < cp.sigma
    for cp in major:
        assert cp.index == 2 and cp.role == "maximum" and cp.descent_directions == ()
    assert minor[0].sigma < major[0].sigma


def test_peanut_waist_is_an_immobilizing_two_finger_grasp():
    """The peanut's concave waist: index 0 with positive multipliers, a true local minimum of sigma."""
    c = shapes.peanut()
    g = TwoFingerGripper(0.2)
    cps = two_finger_critical_points(c, g)
    grasps = [cp for cp in cps if cp.role == "grasp"]
    assert len(grasps) == 2                     # the waist, in both finger orders
    f = _sigma_fn(c, g, 0, 1)
    rng = np.random.default_rng(3)
    for cp in grasps:
        assert cp.index == 0 and all(m > 0 for m in cp.multipliers) and min(cp.hessian_eigs) > 0
        d = rng.normal(size=(200, 2))
        d = 2e-2 * d / np.linalg.norm(d, axis=1, keepdims=True)
        assert np.all(f(cp.contacts[0] + d[:, 0], cp.contacts[1] + d[:, 1]) > cp.sigma)
        # the waist is the narrowest place: both contacts near the y axis
        ri, rj = c.eval(np.array(cp.contacts))
        assert abs(ri[0]) < 0.01 and abs(rj[0]) < 0.01 and ri[1] * rj[1] < 0


# ----------------------------------------------------------------------------- exactness and completeness
@pytest.mark.parametrize("name", sorted(GENERIC))
def test_double_normals_are_exact(name):
    c = GENERIC[name]()
    dn = double_normals(c)
    assert len(dn) > 0
    f1, f2 = _equations(c, dn[:, 0], dn[:, 1])
    assert np.max(np.abs(f1)) < 1e-12 and np.max(np.abs(f2)) < 1e-12
    # scale-free version: cosine between chord and tangent
    D = c.eval(dn[:, 0]) - c.eval(dn[:, 1])
    cos = np.abs(np.r_[f1, f2]) / np.r_[np.linalg.norm(D, axis=1) * np.linalg.norm(c.d1(dn[:, 0]), axis=1),
                                          np.linalg.norm(D, axis=1) * np.linalg.norm(c.d1(dn[:, 1]), axis=1)]
    assert np.max(cos) < 1e-9
    # contact points lie on the curve (independent closest-point search), distinct, parameters in [0, n)
    _, dist = c.closest(c.eval(dn.ravel()))
    assert np.max(dist) < 1e-12
    assert np.all(np.linalg.norm(D, axis=1) > 1e-3)
    assert np.all((dn >= 0) & (dn < c.n)) and np.all(dn[:, 0] < dn[:, 1])


@pytest.mark.parametrize("name", sorted(GENERIC) + ["ellipse5", "triangle", "square"])
def test_double_normals_match_brute_force(name):
    makers = dict(GENERIC, ellipse5=lambda: shapes.ellipse(n=5), triangle=lambda: shapes.regular_polygon(3),
                  square=lambda: shapes.regular_polygon(4))
    c = makers[name]()
    n = c.n
    per_span = max(24, 480 // n)   # n = 3..5 spans: each span pair is adjacent or identical
    exact = double_normals(c)
    brute = brute_force_double_normals(c, per_span=per_span, band=0.5)
    assert len(brute) > 0
    # nothing hides in the band the scan cannot see (no double normal of nearby points)
    assert np.all(_gap(exact[:, 0], exact[:, 1], n) > 0.5)
    fam_b = _family_member(c, brute[:, 0], brute[:, 1])
    fam_e = _family_member(c, exact[:, 0], exact[:, 1])
    # every isolated double normal the scan finds is in the exact set ...
    for p in brute[~fam_b]:
        assert any(_match(p, q, n, 1e-7) for q in exact), f"exact method missed double normal {p}"
    # ... and every isolated exact one is found by the scan
    for q in exact[~fam_e]:
        assert any(_match(q, p, n, 1e-7) for p in brute), f"brute force did not confirm {q}"
    # continuous families (parallel straight sides, rounded_l): each one the scan sees has an exact
    # representative on the same pair of straight pieces
    fam_pts = brute[fam_b]
    _, first = np.unique(np.floor(fam_pts), axis=0, return_index=True)   # one per pair of spans
    for p in fam_pts[first]:
        ta = c.tangent(p[0])
        reps = [q for q in exact[fam_e]
                if abs(_cross(c.eval(q[0]) - c.eval(p[0]), ta)) < 1e-12
                and abs(_cross(c.eval(q[1]) - c.eval(p[1]), ta)) < 1e-12]
        reps += [q for q in exact[fam_e]
                 if abs(_cross(c.eval(q[1]) - c.eval(p[0]), ta)) < 1e-12
                 and abs(_cross(c.eval(q[0]) - c.eval(p[1]), ta)) < 1e-12]
        assert reps, f"family through {p} has no representative"
    if name == "rounded_l":
        assert fam_b.any() and fam_e.any()
    else:
        assert not fam_e.any()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_shapes_match_brute_force(seed):
    """Seeded random smooth star-shaped contours (5..29 spans, irregular parameter spacing)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 30))
    phi = np.sort(2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n)
    k = np.arange(1, 6)[:, None]
    a, b = rng.normal(scale=0.15 / k), rng.normal(scale=0.15 / k)
    r = 0.04 * (1 + np.sum(a * np.cos(k * phi) + b * np.sin(k * phi), axis=0))
    c = Contour(np.c_[r * np.cos(phi), r * np.sin(phi)])
    c.validate()
    exact = double_normals(c)
    brute = brute_force_double_normals(c, per_span=max(24, 480 // n), band=0.3)
    assert len(exact) == len(brute) > 0
    for p in brute:
        assert any(_match(p, q, n, 1e-7) for q in exact)
    f1, f2 = _equations(c, exact[:, 0], exact[:, 1])
    assert np.max(np.abs(np.r_[f1, f2])) < 1e-12


def test_parallel_straight_families_are_degenerate():
    c = shapes.rounded_l()
    cps = two_finger_critical_points(c, TwoFingerGripper(0.2))
    fam = [cp for cp in cps if _family_member(c, *cp.contacts)]
    assert fam
    interior = 0
    for cp in fam:
        assert cp.degenerate
        if all(abs(s - round(s)) > 1e-6 for s in cp.contacts):   # inside the straight spans
            interior += 1
            e = np.abs(cp.hessian_eigs)
            assert e.min() < 1e-9 * e.max()      # exactly singular along the family
        # (family ends on a span joint: the one-sided Hessians disagree, also flagged degenerate)
    assert interior > 0
    # isolated ones on the rounded corners are regular
    assert any(not cp.degenerate for cp in cps)


# ----------------------------------------------------------------------------- index and Hessian
@pytest.mark.parametrize("gripper", [TwoFingerGripper(0.2), EquilateralGripper(0.12), ParallelJawGripper(0.05, 0.15)],
                         ids=["two-finger", "equilateral", "parallel-jaw"])
@pytest.mark.parametrize("name", ["pear", "peanut", "star"])
def test_index_matches_finite_difference_hessian(name, gripper):
    c = GENERIC[name]()
    cps = two_finger_critical_points(c, gripper)
    assert cps
    seen = set()
    h = 1e-4
    for cp in cps:
        i, j = cp.fingers
        f = _sigma_fn(c, gripper, i, j)
        si, sj = cp.contacts
        f0 = f(si, sj)
        assert f0 == pytest.approx(cp.sigma, rel=1e-10)
        # gradient vanishes (a critical point of sigma(s_i, s_j))
        gi = (f(si + h, sj) - f(si - h, sj)) / (2 * h)
        gj = (f(si, sj + h) - f(si, sj - h)) / (2 * h)
        H = np.empty((2, 2))
        H[0, 0] = (f(si + h, sj) - 2 * f0 + f(si - h, sj)) / h ** 2
        H[1, 1] = (f(si, sj + h) - 2 * f0 + f(si, sj - h)) / h ** 2
        H[0, 1] = H[1, 0] = (f(si + h, sj + h) - f(si + h, sj - h) - f(si - h, sj + h) + f(si - h, sj - h)) / (4 * h * h)
        w = np.linalg.eigvalsh(H)
        scale = np.max(np.abs(w))
        assert max(abs(gi), abs(gj)) < 1e-6 * scale
        np.testing.assert_allclose(cp.hessian_eigs, w, atol=1e-4 * scale)
        assert cp.index == int(np.sum(w < 0))
        seen.add(cp.index)
        if cp.index == 1:
            e = np.array(cp.descent_directions[0])
            assert np.linalg.norm(e) == pytest.approx(1.0)
            np.testing.assert_allclose(H @ e, w[0] * e, atol=1e-4 * scale)   # eigenvector of the negative eigenvalue
        else:
            assert cp.descent_directions == ()
        mu, res = contact_multipliers(c, gripper, cp.pose, cp.sigma, cp.fingers, cp.contacts)
        assert res < 1e-8
        np.testing.assert_allclose(cp.multipliers, mu)
    assert {1, 2} <= seen


# ----------------------------------------------------------------------------- equilibrium test
def test_false_critical_points_on_facing_inner_walls():
    c = c_shape()
    c.validate()
    assert c.is_ccw
    cps = two_finger_critical_points(c, TwoFingerGripper(0.2))

    def find(p, q):
        hits = [cp for cp in cps if np.linalg.norm(c.eval(cp.contacts[0]) - p) < 2e-3
                and np.linalg.norm(c.eval(cp.contacts[1]) - q) < 2e-3]
        assert len(hits) == 1, (p, q, hits)
        return hits[0]

    # across the hole between the two facing inner walls (0, +-0.0198): fingers would have to pull
    hole = find(np.array([0.0, 0.0198]), np.array([0.0, -0.0198]))
    # across the mouth of the C, between the inner wall ends
    mouth = find(np.array([0.0225, 0.0141]), np.array([0.0225, -0.0141]))
    # squeezing the whole C from outside along the y axis: a genuine equilibrium
    squeeze = find(np.array([0.0, 0.0395]), np.array([0.0, -0.0395]))
    for cp in (hole, mouth):
        assert not cp.is_equilibrium and cp.role == "false"
        assert all(m < 0 for m in cp.multipliers)
    assert squeeze.is_equilibrium and all(m > 0 for m in squeeze.multipliers)
    # the Morse index is computed regardless of the equilibrium class
    assert hole.index == 1 and mouth.index == 0 and squeeze.index == 1


def test_clockwise_contour_is_refused_and_would_swap_classes():
    c = shapes.peanut()
    g = TwoFingerGripper(0.2)
    cps = two_finger_critical_points(c, g)
    assert cps and all(cp.is_equilibrium for cp in cps)          # CCW: every squeeze pushes
    assert any(cp.role == "grasp" for cp in cps)
    cw = c.reversed()
    assert not cw.is_ccw
    with pytest.raises(ContourError, match="clockwise"):
        two_finger_critical_points(cw, g)
    # why: on the reversed curve (s' = n - 2 - s traces the same points) the "outward" normal
    # points inwards and the multipliers of the same physical grasp flip sign
    for cp in cps:
        s_cw = np.mod(c.n - 2 - np.array(cp.contacts), c.n)
        np.testing.assert_allclose(cw.eval(s_cw), c.eval(np.array(cp.contacts)), atol=1e-15)
        mu, _ = contact_multipliers(cw, g, cp.pose, cp.sigma, cp.fingers, tuple(s_cw))
        np.testing.assert_allclose(mu, -np.array(cp.multipliers), rtol=1e-9)
    # the geometry itself does not depend on the orientation
    dn, dn_cw = double_normals(c), double_normals(cw)
    assert len(dn) == len(dn_cw)
    for p in np.mod(c.n - 2 - dn_cw, c.n):
        assert any(_match(p, q, c.n, 1e-9) for q in dn)


# ----------------------------------------------------------------------------- filters
def test_forbidden_and_nonexistent_points_are_dropped():
    c = shapes.peanut()
    g = EquilateralGripper(0.12)
    cps = two_finger_critical_points(c, g)
    dn = double_normals(c)
    kept = {(cp.fingers, round(cp.contacts[0], 9), round(cp.contacts[1], 9)) for cp in cps}
    assert len(kept) == len(cps)
    n_forbidden = 0
    for (i, j) in g.contact_pairs:
        for sa, sb in dn:
            for si, sj in ((sa, sb), (sb, sa)):
                fi, fj = c.eval(si), c.eval(sj)
                fk, _ = g.third_finger(i, j, fi, fj)
                sig = np.linalg.norm(fi - fj) / np.sqrt(3)
                inside = bool(c.contains(fk[None])[0])
                key = ((i, j), round(si, 9), round(sj, 9))
                if inside:
                    n_forbidden += 1
                    assert key not in kept
                elif sig <= g.sigma_max:
                    assert key in kept
    assert n_forbidden > 0 and len(cps) > 0
    for cp in cps:
        F = g.fingers(np.array(cp.pose), cp.sigma)
        k = 3 - sum(cp.fingers)
        assert not c.contains(F[k][None])[0]
        np.testing.assert_allclose(F[list(cp.fingers)], c.eval(np.array(cp.contacts)), atol=1e-12)
    # sigma_max filter
    small = EquilateralGripper(0.035)
    assert all(cp.sigma <= 0.035 for cp in two_finger_critical_points(c, small))
    assert len(two_finger_critical_points(c, small)) < len(cps)


def test_parallel_jaw_skips_the_fixed_pair_and_nonexistent_configurations():
    c = shapes.pear()
    g = ParallelJawGripper(0.05, 0.15)
    cps = two_finger_critical_points(c, g)
    assert cps and {cp.fingers for cp in cps} <= {(1, 2), (2, 0)}
    # a jaw wider than every double normal: no configuration exists (pair_sigma invalid everywhere)
    wide = ParallelJawGripper(0.25, 0.3)
    assert two_finger_critical_points(c, wide) == []


def test_two_finger_gripper_has_no_forbidden_region():
    c = shapes.peanut()
    assert len(two_finger_critical_points(c, TwoFingerGripper(0.2))) == 2 * len(double_normals(c))


# ----------------------------------------------------------------------------- degenerate shapes
def test_circle_is_flagged_degenerate_without_blowing_up():
    c = shapes.circle()
    dn = double_normals(c)
    assert len(dn) == c.n               # one diameter per symmetry axis of the 16-gon spline
    d = np.linalg.norm(c.eval(dn[:, 0]) - c.eval(dn[:, 1]), axis=1)
    assert np.ptp(d) < 1e-3 * d.mean()     # a 16-fold ripple of 2e-4 on a near-continuous family
    for g in (TwoFingerGripper(0.2), EquilateralGripper(0.12)):
        cps = two_finger_critical_points(c, g)
        assert cps and all(cp.degenerate for cp in cps)
        assert all(np.isfinite(cp.sigma) and np.all(np.isfinite(cp.hessian_eigs)) for cp in cps)
    for name in ("ellipse", "pear", "peanut", "star"):
        assert not any(cp.degenerate for cp in two_finger_critical_points(getattr(shapes, name)(), TwoFingerGripper(0.2)))


# ----------------------------------------------------------------------------- contact-space grid
def test_contact_space_grid():
    c = shapes.peanut()
    g = EquilateralGripper(0.12)
    m = 64
    grid = contact_space_grid(c, g, 0, 1, m=m)
    s, sig, third = grid["s"], grid["sigma"], grid["third_distance"]
    assert s.shape == (m,) and sig.shape == (m, m) and third.shape == (m, m)
    np.testing.assert_allclose(s, np.arange(m) * c.n / m)
    assert np.all(np.isnan(np.diag(sig)))
    a, b = 5, 40
    d = np.linalg.norm(c.eval(s[a]) - c.eval(s[b]))
    assert sig[a, b] == pytest.approx(d / np.sqrt(3), rel=1e-12)
    np.testing.assert_allclose(sig, sig.T, equal_nan=True)
    fk, _ = g.third_finger(0, 1, np.broadcast_to(c.eval(s)[:, None], (m, m, 2)),
                           np.broadcast_to(c.eval(s)[None, :], (m, m, 2)))
    ok = np.isfinite(third)
    assert ok.sum() == m * m - m
    np.testing.assert_array_equal(third[ok] < 0, c.contains(fk[ok]))
    assert (third[ok] < 0).any() and (third[ok] > 0).any()
    # two-finger gripper: no third finger
    g2 = contact_space_grid(c, TwoFingerGripper(0.2), 0, 1, m=32)
    assert np.all(np.isnan(g2["third_distance"])) and np.isfinite(g2["sigma"]).sum() == 32 * 31
    # parallel jaw: cells with |f_i - f_j| <= c/2 do not exist
    pj = ParallelJawGripper(0.05, 0.15)
    g3 = contact_space_grid(c, pj, 1, 2, m=32)
    r = c.eval(g3["s"])
    dist = np.linalg.norm(r[:, None] - r[None, :], axis=-1)
    np.testing.assert_array_equal(np.isnan(g3["sigma"]), dist <= 0.025)
    with pytest.raises(ValueError, match="not a contact pair"):
        contact_space_grid(c, pj, 0, 1)
    with pytest.raises(ValueError, match="grid size"):
        contact_space_grid(c, g, 0, 1, m=1)


def test_bad_input():
    with pytest.raises(TypeError, match="Contour"):
        double_normals(np.zeros((5, 2)))
    with pytest.raises(TypeError, match="Gripper"):
        two_finger_critical_points(shapes.pear(), {"type": "two-finger"})


def test_points_near_the_curve_are_near_a_span_box():
    """_near_span_boxes may flag far points (a box is bigger than its span) but never misses a point within the
    tolerance of the curve: the third-finger test asks the closest point only of flagged points."""
    from planner.shapes import peanut
    from planner.strata2 import _near_span_boxes
    c = peanut(24)
    rng = np.random.default_rng(3)
    s = rng.uniform(0, c.n, 400)
    on = c.eval(s)
    t = c.d1(s)
    nrm = np.c_[t[:, 1], -t[:, 0]] / np.linalg.norm(t, axis=1)[:, None]
    tol = 1e-4
    near = on + nrm * rng.uniform(-0.99 * tol, 0.99 * tol, 400)[:, None]
    assert _near_span_boxes(c, on, 1e-9).all()
    assert _near_span_boxes(c, near, tol).all()
    anywhere = rng.uniform(-0.1, 0.1, (2000, 2))
    flagged = _near_span_boxes(c, anywhere, tol)
    _, d = c.closest(anywhere)
    assert np.all(flagged[d <= tol])
    assert not flagged.all()              # and far points are skipped
