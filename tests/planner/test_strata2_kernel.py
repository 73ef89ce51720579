"""The compiled double-normal isolation (planner._strata2_kernel) gives the numpy formulas' answers bit for bit:
coefficients, Bernstein coefficients, surviving boxes (in order) and the Newton seeds' roots."""
import numpy as np
import pytest

from planner import _strata2_kernel as K
from planner import shapes
from planner import strata2 as S2
from planner.offset import offset_contour

SHAPES = {"pear": shapes.pear, "peanut": shapes.peanut, "star": shapes.star, "rounded_l": shapes.rounded_l,
          "square": lambda: shapes.regular_polygon(4, per_side=3), "circle": shapes.circle,
          "star-offset": lambda: offset_contour(shapes.star(), 0.005)}


def _pairs(contour):
    P, Q, kind = S2._span_pairs(contour.n)
    fam, _ = S2._parallel_families(contour, P, Q, kind)
    return P[~fam], Q[~fam], kind[~fam]


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_kernel_is_the_numpy_isolation_bit_for_bit(name):
    c = SHAPES[name]()
    P, Q, kind = _pairs(c)
    a, b, cc = c.coefficients
    M1, M2 = S2._power_coefficients(c, P, Q, kind)
    K1, K2 = K.power_coefficients(a, b, cc, P, Q, kind)
    assert np.array_equal(K1, M1) and np.array_equal(K2, M2)
    B1, B2 = S2._to_bernstein(M1), S2._to_bernstein(M2)
    assert np.array_equal(K.to_bernstein(M1), B1) and np.array_equal(K.to_bernstein(M2), B2)
    w0 = np.where(kind == 2, S2._corner_radii(c, P, Q), -np.inf)
    pair, box = S2._isolate(B1.copy(), B2.copy(), w0)
    kpair, kbox, counts, early = K.isolate(B1.copy(), B2.copy(), w0, S2._MAX_DEPTH, S2._MAX_BOXES)
    assert early == -1 and counts[-1] == len(pair) > 0
    assert np.array_equal(kpair, pair) and np.array_equal(kbox, box)
    u0, v0 = 0.5 * (box[:, 0] + box[:, 1]), 0.5 * (box[:, 2] + box[:, 3])
    u, v, conv = S2._newton_local(M1[pair], M2[pair], u0, v0)
    ku, kv, kconv = K.newton_local(M1, M2, pair, u0, v0, 30)
    assert np.array_equal(ku, u, equal_nan=True) and np.array_equal(kv, v, equal_nan=True)
    assert np.array_equal(kconv, conv) and conv.any()
    # the fused entry point is the same chain
    fp, fu, fv, fc, fcounts, fearly = K.isolate_and_seed(a, b, cc, P, Q, kind, w0, S2._MAX_DEPTH, S2._MAX_BOXES, 30)
    assert np.array_equal(fp, pair) and np.array_equal(fu, u, equal_nan=True) and np.array_equal(fc, conv)
    assert np.array_equal(fcounts, counts) and fearly == -1


def test_box_cap_stops_early_like_numpy():
    c = shapes.star()
    P, Q, kind = _pairs(c)
    M1, M2 = S2._power_coefficients(c, P, Q, kind)
    B1, B2 = S2._to_bernstein(M1), S2._to_bernstein(M2)
    w0 = np.where(kind == 2, S2._corner_radii(c, P, Q), -np.inf)
    _, _, full, _ = K.isolate(B1.copy(), B2.copy(), w0, S2._MAX_DEPTH, S2._MAX_BOXES)
    cap = 4 * int(full[2]) - 1      # stops at depth 2 at the latest
    old = S2._MAX_BOXES
    try:
        S2._MAX_BOXES = cap
        pair, box = S2._isolate(B1.copy(), B2.copy(), w0)
    finally:
        S2._MAX_BOXES = old
    kpair, kbox, counts, early = K.isolate(B1.copy(), B2.copy(), w0, S2._MAX_DEPTH, cap)
    assert 0 <= early < S2._MAX_DEPTH and 4 * counts[early] > cap
    assert np.array_equal(kpair, pair) and np.array_equal(kbox, box)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_polish_is_the_numpy_polish_bit_for_bit(name):
    """planner._strata2_kernel.polish_global = strata2._polish_global followed by _residuals, on the Newton
    seeds' roots of every span pair (and on perturbed copies, which take several iterations)."""
    c = SHAPES[name]()
    P, Q, kind = _pairs(c)
    a, b, cc = c.coefficients
    w0 = np.where(kind == 2, S2._corner_radii(c, P, Q), -np.inf)
    pair, u, v, conv, _, _ = K.isolate_and_seed(a, b, cc, P, Q, kind, w0, S2._MAX_DEPTH, S2._MAX_BOXES, 30)
    ok = conv & (u > -1e-9) & (u < 1 + 1e-9) & (v > -1e-9) & (v < 1 + 1e-9)
    sa, sb = S2._wrap(P[pair] + u, c.n)[ok], S2._wrap(Q[pair] + v, c.n)[ok]
    rng = np.random.default_rng(0)
    sa = np.concatenate([sa, S2._wrap(sa + rng.normal(0, 0.01, sa.shape), c.n)])
    sb = np.concatenate([sb, S2._wrap(sb + rng.normal(0, 0.01, sb.shape), c.n)])
    ra, rb = S2._polish_global(c, sa, sb)
    r1, r2 = S2._residuals(c, ra, rb)
    ka, kb, k1, k2, good = K.polish_global(c._abc, c.n, sa, sb, 6)
    bits = lambda x: np.ascontiguousarray(x).view(np.int64)  # noqa: E731
    assert good and len(sa) > 0
    for x, y in ((ka, ra), (kb, rb), (k1, r1), (k2, r2)):
        assert np.array_equal(bits(x), bits(y))
