"""Tests of planner.stratum3: the three-finger contact stratum F_123 and its critical points."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from scipy.optimize import brentq, fsolve
from scipy.spatial import cKDTree

from planner import shapes
from planner.contour import Contour
from planner.equilibrium import contact_multipliers
from planner.grippers import EquilateralGripper, Gripper, ParallelJawGripper, ScaledTriangleGripper, TwoFingerGripper
from planner.io import load_contour
from planner.stratum3 import MULTIPLIER_TOL, three_finger_critical_points, three_finger_points, three_finger_stratum

TEST_SHAPES = ["pear", "peanut", "star", "ellipse", "rounded-l"]
EQ = EquilateralGripper(sigma_max=0.12)
PJ = ParallelJawGripper(c=0.03, sigma_max=0.15)
ISO_VERTICES = np.array([[-0.5, 0.0], [0.5, 0.0], [0.0, 1.3]])


class GenericEquilateral(EquilateralGripper):
    """The equilateral gripper without its linear third-finger map: forces the generic root finder."""

    def linear_third_finger(self, i, j):
        return None


class GenericParallelJaw(ParallelJawGripper):
    """The parallel-jaw gripper without its fixed pair: forces the generic root finder (all three slices)."""

    @property
    def fixed_pair(self):
        return None


class IsoscelesGripper(Gripper):
    """A new gripper written as one class: fingers at sigma * (isosceles triangle vertices)."""

    def __init__(self, sigma_max: float):
        super().__init__(sigma_max)

    def local_fingers(self, sigma):
        sigma = np.asarray(sigma, dtype=float)
        return sigma[..., None, None] * ISO_VERTICES

    @property
    def contact_pairs(self):
        return ((0, 1), (1, 2), (2, 0))


_CACHE: dict = {}


def analysed(name: str, gripper, N: int = 8):
    """(contour, chains, critical points), cached per (shape, gripper class/params, N)."""
    key = (name, type(gripper).__name__, repr(sorted(vars(gripper).items(), key=str)), N)
    if key not in _CACHE:
        c = shapes.by_name(name) if isinstance(name, str) else name
        chains = three_finger_stratum(c, gripper, samples_per_span=N)
        _CACHE[key] = (c, chains, three_finger_critical_points(c, gripper, chains))
    return _CACHE[key]


def periodic_maxdist(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    d = np.abs(np.mod(a - b + n / 2, n) - n / 2)
    return d.max(axis=-1)


def assert_on_curve(contour: Contour, gripper, poses, sigma, s, tol=1e-9):
    """All three fingers of (pose, sigma) on the curve (closest distance) and at the stated parameters."""
    F = gripper.fingers(np.asarray(poses), np.asarray(sigma))
    _, dist = contour.closest(F)
    assert dist.max() < tol
    assert np.linalg.norm(F - contour.eval(s), axis=-1).max() < tol
    assert np.all(np.asarray(sigma) > 0)


# ----------------------------------------------------------------------------- PLIST and chains
@pytest.mark.parametrize("name", TEST_SHAPES)
@pytest.mark.parametrize("gripper", [EQ, PJ], ids=["equilateral", "parallel-jaw"])
def test_plist_points_are_on_the_curve_and_on_grid_planes(name, gripper):
    c = shapes.by_name(name)
    N = 8
    P = three_finger_points(c, gripper, samples_per_span=N)
    assert P.shape[1] == 3 and P.shape[0] > 100
    assert np.all((P >= 0) & (P < c.n))
    a, b = gripper.contact_pairs[0]
    pose, sigma, valid = gripper.pose_from_pair(a, b, c.eval(P[:, a]), c.eval(P[:, b]))
    assert np.all(valid)
    assert_on_curve(c, gripper, pose, sigma, P)
    # one parameter of each point is exactly a grid value i + t/N (for the parallel jaw: s_0 or s_1)
    on_grid = np.abs(P * N - np.rint(P * N)) < 1e-9
    axes = [0, 1] if gripper.fixed_pair is not None else [0, 1, 2]
    assert np.all(on_grid[:, axes].any(axis=1))


@pytest.mark.parametrize("name", TEST_SHAPES)
@pytest.mark.parametrize("gripper", [EQ, PJ], ids=["equilateral", "parallel-jaw"])
def test_chain_points_are_configurations_on_the_curve(name, gripper):
    c, chains, _ = analysed(name, gripper)
    assert chains
    for ch in chains:
        m = ch.s.shape[0]
        assert ch.sigma.shape == (m,) and ch.poses.shape == (m, 3)
        assert_on_curve(c, gripper, ch.poses, ch.sigma, ch.s)
        s_closest, _ = c.closest(gripper.fingers(ch.poses, ch.sigma))
        assert periodic_maxdist(s_closest, ch.s, c.n).max() < 1e-6
        # consecutive points are within one cube (side 1/8) in every parameter
        if m > 1:
            step = periodic_maxdist(ch.s[1:], ch.s[:-1], c.n)
            assert step.max() <= 1 / 8 + 1e-9


def test_equilateral_loops_and_relabelled_copies():
    """On a convex shape F_123 is one loop on which each physical triangle appears three times (cyclic
    relabelling): the chain is invariant under (s0, s1, s2) -> (s1, s2, s0)."""
    c, chains, _ = analysed("pear", EQ)
    assert len(chains) == 1 and chains[0].closed
    S = chains[0].s
    tree = cKDTree(S, boxsize=c.n)
    # a relabelled point lies on the same curve: close to the chain's polyline (within a cube)
    d, _ = tree.query(np.roll(S, 1, axis=1), p=np.inf)
    assert d.max() < 1 / 8


# ----------------------------------------------------------------------------- completeness
def zero_level_components(c: Contour, gripper, G: int):
    """Independent dense check in X_01: cells of a (s0, s1) grid (G per span) where the signed distance of
    the third finger changes sign, away from the trivial diagonal (all fingers together); their
    8-connected components on the torus."""
    n = c.n
    M = n * G
    s = np.arange(M) / G
    S0, S1 = np.meshgrid(s, s, indexing="ij")
    R0, R1 = c.eval(S0), c.eval(S1)
    f2, _ = gripper.third_finger(0, 1, R0, R1)
    D, _ = c.signed_distance(f2)
    pos = D > 0
    chord = np.linalg.norm(R1 - R0, axis=-1)
    corners = [(0, 0), (1, 0), (0, 1), (1, 1)]
    P = np.stack([np.roll(pos, (-a, -b), axis=(0, 1)) for a, b in corners])
    C = np.stack([np.roll(chord, (-a, -b), axis=(0, 1)) for a, b in corners])
    mixed = P.any(axis=0) & ~P.all(axis=0)
    mixed &= C.min(axis=0) > 4 * c.length / M  # drop the sigma = 0 diagonal s0 = s1
    lab, k = ndimage.label(mixed, structure=np.ones((3, 3)))
    parent = list(range(k + 1))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for i in range(M):  # merge across the periodic seams
        for d in (-1, 0, 1):
            for a, b in ((lab[M - 1, i], lab[0, (i + d) % M]), (lab[i, M - 1], lab[(i + d) % M, 0])):
                if a and b:
                    parent[find(a)] = find(b)
    roots = np.array([find(x) for x in range(k + 1)])
    comp = np.where(lab > 0, roots[lab], 0)
    return mixed, comp, len(set(roots[1:]))


@pytest.mark.parametrize("name", TEST_SHAPES)
def test_every_component_is_found_equilateral(name):
    c, chains, _ = analysed(name, EQ)
    N, G = 8, 16
    mixed, comp, ncomp = zero_level_components(c, EQ, G)
    assert mixed.sum() > 100
    assert len(chains) == ncomp
    # every zero-level cell is near a chain point (within a cube plus a cell, in (s0, s1))
    pts = np.concatenate([ch.s[:, :2] for ch in chains])
    tree = cKDTree(pts, boxsize=c.n)
    ci, cj = np.nonzero(mixed)
    centres = np.c_[(ci + 0.5) / G, (cj + 0.5) / G]
    d, _ = tree.query(centres, p=np.inf)
    assert d.max() <= 1 / N + 1 / G
    # each chain lies on exactly one component, and different chains on different components
    M = c.n * G
    labels = []
    for ch in chains:
        i0 = np.floor(ch.s[:, 0] * G).astype(int)
        j0 = np.floor(ch.s[:, 1] * G).astype(int)
        found = set()
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                lab = comp[(i0 + di) % M, (j0 + dj) % M]
                found |= set(lab[lab > 0].tolist())
        assert len(found) == 1
        labels.append(found.pop())
    assert len(set(labels)) == len(chains)


def unmatched_critical_points(a, b, tol=1e-9):
    """Critical points of list a with no counterpart (same index, sigma within tol) in list b."""
    free = list(b)
    left = []
    for p in a:
        k = next((k for k, q in enumerate(free) if q.index == p.index and abs(q.sigma - p.sigma) < tol), None)
        if k is None:
            left.append(p)
        else:
            free.pop(k)
    return left


def assert_only_micro_wiggles(left, depth=1e-6):
    """Unmatched critical points may only be minimum/maximum pairs less than ``depth`` (m) apart in sigma:
    wiggles of sigma inside one cube, below the construction's resolution."""
    mins = sorted(p.sigma for p in left if p.index == 0)
    maxs = sorted(p.sigma for p in left if p.index == 1)
    assert len(mins) == len(maxs)
    for lo, hi in zip(mins, maxs):
        assert abs(hi - lo) < depth


@pytest.mark.parametrize("name", ["peanut", "rounded-l"])
@pytest.mark.parametrize("gripper", [EQ, PJ], ids=["equilateral", "parallel-jaw"])
def test_finer_grid_finds_nothing_new(name, gripper):
    """N = 8 (the default) and N = 24 give the same components and the same critical points (up to
    micro-wiggles of sigma, < 1 um deep, inside one cube)."""
    _, ch8, cp8 = analysed(name, gripper, 8)
    _, ch24, cp24 = analysed(name, gripper, 24)
    assert len(ch8) == len(ch24)
    assert sorted(ch.closed for ch in ch8) == sorted(ch.closed for ch in ch24)
    assert_only_micro_wiggles(unmatched_critical_points(cp8, cp24))
    assert_only_micro_wiggles(unmatched_critical_points(cp24, cp8))
    if gripper is EQ:  # no wiggles at all for the equilateral gripper on these shapes
        np.testing.assert_allclose([p.sigma for p in cp8], [p.sigma for p in cp24], rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- cross-method agreement
def _match_sets(A: np.ndarray, B: np.ndarray, n: int) -> float:
    tree = cKDTree(B, boxsize=n)
    d, _ = tree.query(np.mod(A, n), p=np.inf)
    return float(d.max()) if len(A) else 0.0


@pytest.mark.parametrize("name", ["pear", "peanut"])
def test_generic_root_finder_matches_quartic_path(name):
    c, chq, cpq = analysed(name, EQ)
    _, chg, cpg = analysed(name, GenericEquilateral(0.12))
    Pq = three_finger_points(c, EQ)
    Pg = three_finger_points(c, GenericEquilateral(0.12))
    assert Pq.shape == Pg.shape
    assert _match_sets(Pq, Pg, c.n) < 1e-9 and _match_sets(Pg, Pq, c.n) < 1e-9
    assert len(chq) == len(chg)
    for a, b in zip(chq, chg):
        assert a.closed == b.closed and a.s.shape == b.s.shape
        np.testing.assert_allclose(a.s, b.s, atol=1e-9, rtol=0)
        np.testing.assert_allclose(a.sigma, b.sigma, atol=1e-9, rtol=0)
    assert len(cpq) == len(cpg) > 0
    for p in cpq:  # same critical point (matched by its contacts: copies share sigma)
        q = min(cpg, key=lambda q: periodic_maxdist(np.array(p.contacts), np.array(q.contacts), c.n))
        assert periodic_maxdist(np.array(p.contacts), np.array(q.contacts), c.n) < 1e-6
        assert abs(p.sigma - q.sigma) < 1e-9
        assert p.index == q.index and p.is_equilibrium == q.is_equilibrium


@pytest.mark.parametrize("name", ["pear", "peanut"])
def test_section6_parallel_jaw_matches_generic_path(name):
    c, chs, cps = analysed(name, PJ)
    _, chg, cpg = analysed(name, GenericParallelJaw(0.03, 0.15))
    assert len(chs) == len(chg)
    assert sorted(ch.closed for ch in chs) == sorted(ch.closed for ch in chg)
    Ps = three_finger_points(c, PJ)
    Pg = three_finger_points(c, GenericParallelJaw(0.03, 0.15))
    # Section 6 slices s_0 and s_1; the generic path slices all three: same points on those planes
    assert _match_sets(Ps, Pg, c.n) < 1e-9
    on01 = (np.abs(Pg[:, :2] * 8 - np.rint(Pg[:, :2] * 8)) < 1e-12).any(axis=1)
    assert _match_sets(Pg[on01], Ps, c.n) < 1e-9
    assert len(cps) == len(cpg) > 0
    assert not unmatched_critical_points(cps, cpg) and not unmatched_critical_points(cpg, cps)
    assert sorted(p.is_equilibrium for p in cps) == sorted(p.is_equilibrium for p in cpg)
    # the thumb is on the layout's side: sigma > 0 at every point (checked) and f_3 - p = R(theta)(0, sigma)
    for ch in chs:
        F = PJ.fingers(ch.poses, ch.sigma)
        mid = 0.5 * (F[:, 0] + F[:, 1])
        e = (F[:, 1] - F[:, 0]) / PJ.c
        up = np.stack([-e[:, 1], e[:, 0]], axis=1)
        np.testing.assert_allclose(np.einsum("ij,ij->i", F[:, 2] - mid, up), ch.sigma, atol=1e-12)


def test_new_gripper_is_one_class():
    """An isosceles gripper written as a bare Gripper subclass (generic path) gives the same stratum and
    critical points as the library's ScaledTriangleGripper with the same triangle (quartic path)."""
    iso = IsoscelesGripper(0.12)
    ref = ScaledTriangleGripper(0.12, ISO_VERTICES)
    c, chi, cpi = analysed("pear", iso)
    _, chr_, cpr = analysed("pear", ref)
    assert len(chi) == len(chr_) >= 1
    for ch in chi:
        assert_on_curve(c, iso, ch.poses, ch.sigma, ch.s)
    assert len(cpi) == len(cpr) > 0
    np.testing.assert_allclose([p.sigma for p in cpi], [p.sigma for p in cpr], rtol=0, atol=1e-9)
    for p in cpi:
        assert_on_curve(c, iso, [p.pose], [p.sigma], [p.contacts])
        mu, res = contact_multipliers(c, iso, p.pose, p.sigma, p.fingers, p.contacts)
        assert res < 1e-6
        np.testing.assert_allclose(mu, p.multipliers, atol=1e-9)


# ----------------------------------------------------------------------------- critical points
@pytest.mark.parametrize("name", TEST_SHAPES)
@pytest.mark.parametrize("gripper", [EQ, PJ], ids=["equilateral", "parallel-jaw"])
def test_critical_points_are_refined_extrema(name, gripper):
    c, chains, cps = analysed(name, gripper)
    assert cps
    assert np.all(np.diff([p.sigma for p in cps]) >= -1e-12)  # sorted (copies tie-broken by chain order)
    for p in cps:
        assert p.kind == "three-finger" and p.fingers == (0, 1, 2) and p.index in (0, 1)
        assert p.sigma <= gripper.sigma_max
        assert_on_curve(c, gripper, [p.pose], [p.sigma], [p.contacts])
        mu, res = contact_multipliers(c, gripper, p.pose, p.sigma, p.fingers, p.contacts)
        assert res < 1e-6  # grad sigma lies in the span of the contact normals: d sigma/d tau = 0
        np.testing.assert_allclose(mu, p.multipliers, atol=1e-12)
        assert p.is_equilibrium == bool(np.all(mu > MULTIPLIER_TOL))
        if p.role == "grasp":
            assert np.all(np.array(p.multipliers) > 0)
        ch = chains[p.chain]
        m = len(ch.sigma)
        k = int(np.floor(p.chain_position))
        nb = ch.sigma[[k % m, (k + 1) % m]]
        if p.degenerate:
            continue
        assert (p.hessian_eigs[0] > 0) == (p.index == 0)
        if p.index == 0:
            assert p.sigma <= nb.min() + 1e-12
        else:
            assert p.sigma >= nb.max() - 1e-12


def test_extremum_independently_along_the_stratum():
    """Move along F_123 from each refined extremum with an independent solver (fsolve on the contact
    equations with s_0 fixed): sigma has zero slope there and the right curvature sign."""
    c, _, cps = analysed("pear", EQ)
    assert len(cps) >= 2 and {p.index for p in cps} == {0, 1}

    def sigma_at(s0, guess):
        def eqs(x):
            f2, _ = EQ.third_finger(0, 1, c.eval(s0), c.eval(x[0]))
            return f2 - c.eval(x[1])
        x = fsolve(eqs, guess, xtol=1e-12)
        assert np.abs(eqs(x)).max() < 1e-12
        return np.linalg.norm(c.eval(x[0]) - c.eval(s0)) / np.sqrt(3)

    for p in cps:
        s0, s1, s2 = p.contacts
        h = 1e-3
        sp, sm = sigma_at(s0 + h, [s1, s2]), sigma_at(s0 - h, [s1, s2])
        assert abs(sp - sm) / (2 * h) < 1e-6   # slope ~0 (non-critical slopes here are ~1e-3 m)
        if p.index == 0:
            assert min(sp, sm) >= p.sigma - 1e-12
        else:
            assert max(sp, sm) <= p.sigma + 1e-12


def test_grasps_and_false_critical_points():
    # the pear has immobilizing grasps (index 0, all multipliers positive)
    _, _, cps = analysed("pear", EQ)
    grasps = [p for p in cps if p.role == "grasp"]
    assert grasps
    for p in grasps:
        assert min(p.multipliers) > 0
    # the rounded L has false critical points: a finger would have to pull (negative multiplier)
    c, _, cps = analysed("rounded-l", EQ)
    false = [p for p in cps if min(p.multipliers) < -1e-3]
    assert false
    for p in false:
        assert not p.is_equilibrium and p.role == "false"
    assert any(p.is_equilibrium for p in cps)


def test_three_fold_symmetric_shape_analytic_sigmas():
    """A 3-fold symmetric shape: the triangles through the three lobes and through the three valleys are
    critical by symmetry, with sigma = the contour's radius on those rays (circumcentre at the origin)."""
    phi = 2 * np.pi * np.arange(24) / 24
    rad = 0.04 * (1 + 0.15 * np.cos(3 * phi))
    c = Contour(np.c_[rad * np.cos(phi), rad * np.sin(phi)])
    chains = three_finger_stratum(c, EQ)
    cps = three_finger_critical_points(c, EQ, chains)

    def angle_err(s, target):
        r = c.eval(s)
        return np.mod(np.arctan2(r[1], r[0]) - target + np.pi, 2 * np.pi) - np.pi

    expected = []
    for target in (0.0, np.pi / 3):
        ss = np.arange(c.n * 8) / 8
        k = int(np.argmin(np.abs([angle_err(x, target) for x in ss])))
        s = brentq(angle_err, ss[k] - 0.2, ss[k] + 0.2, args=(target,), xtol=1e-15)
        expected.append(float(np.linalg.norm(c.eval(s))))
    sig = np.array([p.sigma for p in cps])
    for e in expected:
        assert np.sum(np.abs(sig - e) < 1e-9) == 3  # three relabelled copies
    lobe, valley = expected
    assert {p.index for p in cps if abs(p.sigma - lobe) < 1e-9} == {1}
    assert {p.index for p in cps if abs(p.sigma - valley) < 1e-9} == {0}


def test_flat_family_is_degenerate():
    """A long rectangle: an equilateral triangle with an edge on the bottom side and its apex on the top
    slides along, sigma = 2 H / 3 constant: reported once per family as degenerate."""
    W, H = 0.14, 0.04
    corners = np.array([[-W / 2, -H / 2], [W / 2, -H / 2], [W / 2, H / 2], [-W / 2, H / 2]])
    pts = []
    for k in range(4):
        p, q = corners[k], corners[(k + 1) % 4]
        m = int(round(np.linalg.norm(q - p) / 0.01))
        pts.extend(p + t * (q - p) for t in np.arange(m) / m)
    c = Contour(np.array(pts))
    chains = three_finger_stratum(c, EQ)
    cps = three_finger_critical_points(c, EQ, chains)
    deg = [p for p in cps if p.degenerate]
    assert deg
    for p in deg:
        assert abs(p.sigma - 2 * H / 3) < 1e-9
        assert_on_curve(c, EQ, [p.pose], [p.sigma], [p.contacts])
    # one per family: the families are relabelled copies (3) on the two long sides (2)
    assert len(deg) == 6
    assert len({round(p.pose[2] % (2 * np.pi), 6) for p in deg}) == 6


# ----------------------------------------------------------------------------- determinism and input
def test_deterministic():
    c = shapes.by_name("peanut")
    a = three_finger_stratum(c, EQ)
    b = three_finger_stratum(c, EQ)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert np.array_equal(x.s, y.s) and np.array_equal(x.sigma, y.sigma)
        assert np.array_equal(x.poses, y.poses) and x.closed == y.closed
    assert three_finger_critical_points(c, EQ, a) == three_finger_critical_points(c, EQ, b)
    assert np.array_equal(three_finger_points(c, PJ), three_finger_points(c, PJ))


def test_bad_input():
    c = shapes.by_name("pear")
    with pytest.raises(ValueError, match="three-finger gripper"):
        three_finger_stratum(c, TwoFingerGripper(0.1))
    with pytest.raises(ValueError, match="samples_per_span"):
        three_finger_stratum(c, EQ, samples_per_span=0)
    with pytest.raises(ValueError, match="samples_per_span"):
        three_finger_points(c, EQ, samples_per_span=2.5)
    with pytest.raises(TypeError, match="Contour"):
        three_finger_stratum(np.zeros((5, 2)), EQ)
    with pytest.raises(TypeError, match="Gripper"):
        three_finger_critical_points(c, "equilateral", [])


# ----------------------------------------------------------------------------- real (perceived) outlines
DATA = Path(__file__).resolve().parent / "data"
PJ7 = ParallelJawGripper(c=0.07, sigma_max=0.15)   # data/grippers/parallel-jaw.gripper.json
EQ12 = EquilateralGripper(sigma_max=0.12)          # data/grippers/equilateral.gripper.json


def real(name: str):
    c = load_contour(DATA / name)
    oriented, _ = c.oriented()
    return oriented


def dense_f123(c: Contour, gripper, pair, per_span: int = 2, K: int = 48, offset: float = 0.3719):
    """Independent sampling of F_123: s_i fixed on an offset grid (not the construction's planes), s_j scanned
    at K samples per span, sign changes of the signed distance of the third finger, bisection; returns the
    contact parameters (m, 3) of the points found with all three fingers apart (sigma not ~0)."""
    i, j = pair
    k = gripper.third_index(i, j)
    n = c.n
    tree = cKDTree(c.sample(48)[1])
    ts = (np.arange(n * per_span) + offset) / per_span
    u = np.arange(n * K) / K
    T, U = np.meshgrid(ts, u, indexing="ij")
    X, v = gripper.third_finger(i, j, c.eval(T), c.eval(U))
    d0, _ = tree.query(X, distance_upper_bound=0.05 * c.size)
    D = np.ones(X.shape[:-1])
    near = np.isfinite(d0)
    _, dd = c.closest(X[near])
    D[near] = np.where(c.contains(X[near]), -dd, dd)
    nb = np.roll(np.arange(u.size), -1)
    r, q = np.nonzero(((D > 0) != (D[:, nb] > 0)) & v & v[:, nb])
    t = ts[r]
    lo, hi, flo = u[q].copy(), u[q] + 1.0 / K, D[r, q]
    for _ in range(45):
        mid = 0.5 * (lo + hi)
        Xm, _ = gripper.third_finger(i, j, c.eval(t), c.eval(np.mod(mid, n)))
        Dm, _ = c.signed_distance(Xm)
        same = np.sign(Dm) == np.sign(flo)
        lo, flo, hi = np.where(same, mid, lo), np.where(same, Dm, flo), np.where(same, hi, mid)
    sj = np.mod(0.5 * (lo + hi), n)
    Xr, vr = gripper.third_finger(i, j, c.eval(t), c.eval(sj))
    sk, dist = c.closest(Xr)
    apart = np.linalg.norm(c.eval(t) - c.eval(sj), axis=-1) > 1e-3 * c.size
    ok = vr & (dist < 1e-8) & apart
    S = np.zeros((int(ok.sum()), 3))
    S[:, i], S[:, j], S[:, k] = t[ok], sj[ok], sk[ok]
    return S


def chain_distance(chains, P: np.ndarray, n: int, sub: int = 16) -> np.ndarray:
    """Distance (max norm, curve parameters) of points P to the polylines of the chains."""
    cloud = []
    for ch in chains:
        s, m = ch.s, len(ch.s)
        A = np.arange(m if ch.closed else m - 1)
        B = (A + 1) % m
        d = np.mod(s[B] - s[A] + n / 2, n) - n / 2
        f = np.arange(sub) / sub
        cloud.append((s[A][:, None, :] + f[None, :, None] * d[:, None, :]).reshape(-1, 3))
        cloud.append(s[-1:])
    cloud = np.mod(np.concatenate(cloud), n)
    tree = cKDTree(np.where(cloud >= n, 0.0, cloud), boxsize=n)
    d, _ = tree.query(np.mod(P, n) % n, p=np.inf)
    return d


def extrema_per_chain(chains, cps):
    return [(sum(p.chain == ci and p.index == 0 for p in cps), sum(p.chain == ci and p.index == 1 for p in cps))
            for ci in range(len(chains))]


def test_perceived_mug_no_trivial_points_and_complete_chains(caplog):
    """A camera-perceived mug (60 spans, a near-circular body, a kink where its first two control points
    nearly coincide): Newton polishing must not put sigma = 0 solutions (all three fingers at one point)
    into the PLIST (they made one-point 'chains' and traces along the diagonal s0 = s1 = s2); every component
    is a closed loop with as many maxima as minima, and dense independent sampling lies on the chains."""
    c = real("perceived-mug.contour.json")
    with caplog.at_level(logging.WARNING, logger="planner.stratum3"):
        P = three_finger_points(c, EQ12)
        chains = three_finger_stratum(c, EQ12)
        cps = three_finger_critical_points(c, EQ12, chains)
    assert not [r for r in caplog.records if r.name == "planner.stratum3"]
    a, b = EQ12.contact_pairs[0]
    pose, sigma, _ = EQ12.pose_from_pair(a, b, c.eval(P[:, a]), c.eval(P[:, b]))
    assert sigma.min() > 1e-3
    assert len(chains) == 4 and all(ch.closed for ch in chains)
    assert min(len(ch.s) for ch in chains) > 100
    assert min(ch.sigma.min() for ch in chains) > 1e-3
    for ch in chains:  # consecutive points within one cube
        assert periodic_maxdist(ch.s, np.roll(ch.s, 1, axis=0), c.n).max() <= 1 / 8 + 1e-9
    for mins, maxs in extrema_per_chain(chains, cps):
        assert mins == maxs >= 1
    # the near-circular body: the tiny three-finger maximum between the grasps at 38.561 and 38.545 mm
    sig = sorted(round(p.sigma * 1e3, 4) for p in cps if p.index == 1)
    assert sig.count(38.5623) == 3  # three relabelled copies
    D = dense_f123(c, EQ12, (0, 1))
    assert len(D) > 200
    assert chain_distance(chains, D, c.n).max() < 0.02


def test_parallel_jaw_arcs_end_at_sigma_zero_and_are_complete(caplog):
    """The parallel jaw on a grown c-clamp: arcs of F_123 end where the thumb reaches the line of the pair
    (sigma -> 0), often moving only in the thumb's (unsliced) parameter inside one square, where no PLIST
    point lies; the chains were cut at their last PLIST point (up to 3.4 mm above sigma = 0) and dense
    sampling found F_123 points 0.26 away from every chain. Every arc is now traced to its end."""
    c = real("c-clamp-r5.contour.json")
    with caplog.at_level(logging.WARNING, logger="planner.stratum3"):
        chains = three_finger_stratum(c, PJ7)
        cps = three_finger_critical_points(c, PJ7, chains)
    assert not [r for r in caplog.records if r.name == "planner.stratum3"]
    arcs = [ch for ch in chains if not ch.closed]
    assert arcs
    for ch in arcs:
        assert max(ch.sigma[0], ch.sigma[-1]) < 1e-6
    for ch in chains:
        F = PJ7.fingers(ch.poses, ch.sigma)
        assert np.linalg.norm(F - c.eval(ch.s), axis=-1).max() < 1e-9
        # (Contour.closest is only ~1e-7 m accurate at the outline's near-zero-speed point s ~ 0)
        assert c.closest(F)[1].max() < 1e-6
        step = periodic_maxdist(ch.s, np.roll(ch.s, 1, axis=0), c.n)
        assert step[0 if ch.closed else 1:].max() <= 1 / 8 + 1e-9
    for ch, (mins, maxs) in zip(chains, extrema_per_chain(chains, cps)):
        # along a loop extrema alternate; an arc rises from sigma = 0 and falls back to it
        assert maxs == mins + (0 if ch.closed else 1)
    D = np.concatenate([dense_f123(c, PJ7, p) for p in PJ7.contact_pairs])
    assert len(D) > 500
    assert chain_distance(chains, D, c.n).max() < 0.02


def test_near_tangent_excursion_through_a_face_is_linked(caplog):
    """An outline where F_123 (parallel jaw) pokes out of a square through its face and back between two
    continuation steps: the trace stepped over the excursion and two entries claimed the same exit
    ('linking conflict'), breaking an arc. Traces now end where they meet a PLIST point."""
    c = real("dev-r17.contour.json")
    with caplog.at_level(logging.WARNING, logger="planner.stratum3"):
        chains = three_finger_stratum(c, PJ7)
        cps = three_finger_critical_points(c, PJ7, chains)
    assert not [r for r in caplog.records if r.name == "planner.stratum3"]
    for ch in chains:
        if not ch.closed:
            assert max(ch.sigma[0], ch.sigma[-1]) < 1e-6
    for ch, (mins, maxs) in zip(chains, extrema_per_chain(chains, cps)):
        assert maxs == mins + (0 if ch.closed else 1)
