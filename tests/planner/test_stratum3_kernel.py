"""The compiled kernels of F_123 (planner._stratum3_kernel) against their numpy definitions."""
import numpy as np
import pytest

from planner import _stratum3_kernel as K
from planner.grippers import EquilateralGripper, ParallelJawGripper
from planner.shapes import ellipse
from planner.stratum3_equations import Equations

WIN = 1e-7


def _true_roots(c, window=WIN, imag=0.0):
    """Real roots (|Im| <= imag) in the window by numpy.roots (descending coefficients)."""
    nz = np.nonzero(np.abs(c) > 0)[0]
    r = np.roots(c[: nz[-1] + 1][::-1]) if nz.size and nz[-1] > 0 else np.zeros(0)
    r = r[np.abs(r.imag) <= imag].real
    return np.sort(r[(r >= -window) & (r <= 1 + window)])


def _check(coef, window=WIN):
    """Every real root (numpy.roots) has a kernel root within 1e-9, or 1e-5 in a cluster (roots within 1e-2,
    complex ones included, where numpy.roots is itself inaccurate); no kernel root far from a real root or a
    near-real pair."""
    rows, x = K.real_roots_unit(coef, window, 1e-6)
    assert np.all(np.diff(rows) >= 0)
    for r in range(coef.shape[0]):
        got = x[rows == r]
        assert np.all(np.diff(got) >= 0)
        want = _true_roots(coef[r], window)
        for w in want:
            d = np.abs(got - w).min() if got.size else np.inf
            nz = np.nonzero(np.abs(coef[r]) > 0)[0]
            allr = np.roots(coef[r][: nz[-1] + 1][::-1])
            sep = np.sort(np.abs(allr - w))[1] if allr.size > 1 else np.inf
            assert d <= (1e-9 if sep > 1e-2 else 1e-5), (coef[r], want, got)
        near = _true_roots(coef[r], window + 1e-4, imag=1e-4)
        for v in got:
            assert near.size and np.abs(near - v).min() <= 1e-4, (coef[r], near, got)


def test_roots_random_quartics_and_lower_degrees():
    rng = np.random.default_rng(3)
    for deg in (1, 2, 3, 4):
        coef = np.zeros((3000, 5))
        coef[:, : deg + 1] = rng.normal(size=(3000, deg + 1))
        _check(coef)


def test_roots_near_double_and_window_edges():
    rng = np.random.default_rng(4)
    rows = []
    for _ in range(3000):
        rr = list(rng.uniform(-0.3, 1.3, size=4))
        kind = rng.integers(0, 3)
        if kind == 0:                                    # two close real roots
            x, e = rng.uniform(0.05, 0.95), 10 ** rng.uniform(-9, -3)
            rr[0], rr[1] = x - e, x + e
        elif kind == 1:                                  # roots on the window's edges
            rr[0] = rng.choice([0.0, 1.0, -0.5 * WIN, 1 + 0.5 * WIN, 1e-12])
            rr[1] = rng.choice([0.0, 1.0, 0.5])
        rows.append(np.polynomial.polynomial.polyfromroots(rr) * rng.uniform(0.01, 100))
    _check(np.array(rows), window=WIN + 1e-10)


def test_roots_tangential_pair_gives_a_candidate():
    # (x - 0.4)^2 + b^2 with b below the imaginary tolerance: a candidate at 0.4; b = 1e-3: none
    for b, expect in ((1e-8, True), (5e-7, True), (1e-3, False)):
        c = np.polynomial.polynomial.polymul([0.16 + b * b, -0.8, 1.0], [2.0, -1.0])
        rows, x = K.real_roots_unit(c[None, :], WIN, 1e-6)
        assert (np.abs(x - 0.4).min() < 1e-5 if x.size else False) == expect


def test_tangents_match_the_cross_product():
    rng = np.random.default_rng(5)
    J = rng.normal(size=(500, 6, 7))
    free = np.array([[k for k in range(7) if k != c] for c in range(7)])
    t = np.stack([(-1.0) ** c * np.linalg.det(J[:, :, free[c]]) for c in range(7)], axis=1)
    t /= np.linalg.norm(t[:, 4:], axis=1, keepdims=True)
    u = K.tangents(J)
    assert np.all(np.abs(u - t) <= 1e-9 * np.abs(t).max(axis=1, keepdims=True))
    Js = J.copy()
    Js[:, 5] = Js[:, 4]                                  # rank deficient: NaN, as 0 / 0
    assert np.all(np.isnan(K.tangents(Js[:3])))


@pytest.mark.parametrize("gripper", [EquilateralGripper(0.2), ParallelJawGripper(0.03, 0.2)])
def test_equations_and_solve_match_numpy(gripper):
    contour = ellipse(24, 0.05, 0.04)
    eq = Equations(contour, gripper)
    assert eq._compiled
    rng = np.random.default_rng(6)
    z = np.c_[rng.normal(size=(200, 2)) * 0.01, rng.uniform(0, 7, 200), rng.uniform(0.01, 0.1, 200),
              rng.uniform(-1, 25, (200, 3))]
    E, J = eq.evaluate(z)
    eq._compiled = False
    E0, J0 = eq.evaluate(z)
    np.testing.assert_allclose(E, E0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(J, J0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(eq.evaluate(z, jac=False), E0, rtol=0, atol=1e-15)
    M = J[:, :, 1:]
    x, sing = K.solve_rows(M, E)
    assert not sing.any()
    np.testing.assert_allclose(x, np.linalg.solve(M, E[..., None])[..., 0], rtol=1e-10, atol=1e-12)
    M[0] = 0.0
    assert K.solve_rows(M, E)[1][0]
