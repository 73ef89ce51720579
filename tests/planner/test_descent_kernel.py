"""The descent kernel's shortcuts only prune: closest points (feet) with the span grid are those of a scan of every
span, and the rows of a halved window filtered from the last ones or with far fingers skipped are those of the full
query, bit for bit (planner._descent_kernel, planner.descent.span_index)."""
import numpy as np
import pytest

from planner import _descent_kernel as K
from planner import shapes
from planner.descent import span_index


def _scan_all(A, boxes):
    """An index with one cell holding every span: the kernel then scans all spans, as before the grid."""
    n = A.shape[0]
    lo = boxes[:, :2].min(axis=0) - 1.0
    cs = float(np.max(boxes[:, 2:].max(axis=0) - lo)) + 2.0
    one = np.array([0, n], np.int64)
    return (boxes, np.array([lo[0], lo[1], cs]), np.array([1, 1], np.int64), one, np.arange(n, dtype=np.int64),
            one, np.arange(n, dtype=np.int64))


def _feet(px, py, A, B, C, spans, window):
    fs, fd, fn, fr = np.zeros(5), np.zeros(5), np.zeros((5, 2)), np.zeros((5, 2))
    m = K.feet(px, py, A, B, C, spans, window, fs, fd, fn, fr)
    return m, fs[:m], fd[:m], fn[:m], fr[:m]


@pytest.mark.parametrize("name", ["pear", "star", "rounded_l", "tapered_l"])
def test_feet_with_the_grid_are_those_of_a_full_scan(name):
    c = getattr(shapes, name)()
    a, b, cc = (np.ascontiguousarray(x, float) for x in c.coefficients)
    bz = c.bezier
    boxes = np.ascontiguousarray(np.c_[bz.min(axis=1), bz.max(axis=1)])
    grid, full = span_index(a, boxes), _scan_all(a, boxes)
    assert grid[2].prod() > 1
    rng = np.random.default_rng(7)
    s = rng.random(400) * c.n
    off = c.size * np.r_[rng.normal(scale=0.01, size=200), rng.normal(scale=0.3, size=150), 3 * rng.random(50)]
    P = c.eval(s) + off[:, None] * c.normal(s)
    P[:10] = c.eval(np.arange(10) * c.n / 10)             # on the curve, at span ends
    for (px, py), w in zip(P, np.tile([0.0, 1e-9, 1e-4 * c.size, 4e-3 * c.size, 0.05 * c.size], 80)):
        got, ref = _feet(px, py, a, b, cc, grid, w), _feet(px, py, a, b, cc, full, w)
        assert got[0] == ref[0]
        for x, y in zip(got[1:], ref[1:]):
            assert np.array_equal(x, y)


def test_a_point_on_a_knot_has_its_foot_there():
    """The closest point of p = r(j) + delta n(j) (j a span start, n the outward normal, delta 0 or 1 nm) is the knot
    itself at distance delta: the stationary roots at u = 0 and u = 1 of the two spans there may be missed by the cubic
    solver, and the knot must then still be found (a finger sitting exactly on a fitted outline's knot had no
    foot, its distance bound was taken from a foot 0.9 mm away and a descent stepped 0.22 mm into the object)."""
    from pathlib import Path

    from planner.io import load_contour
    data = Path(__file__).parent / "data"
    contours = [shapes.pear(), shapes.star(), shapes.rounded_l(), load_contour(data / "text_glyph_perceived.contour.json")]
    for c in contours:
        a, b, cc = (np.ascontiguousarray(x, float) for x in c.coefficients)
        bz = c.bezier
        spans = span_index(a, np.ascontiguousarray(np.c_[bz.min(axis=1), bz.max(axis=1)]))
        knots = np.arange(c.n, dtype=float)
        P0, N = c.eval(knots), c.normal(knots)
        for delta in (0.0, 1e-9):
            for j, p in enumerate(P0 + delta * N):
                m, fs, fd, _, _ = _feet(p[0], p[1], a, b, cc, spans, 0.0)
                assert m >= 1, (j, delta)
                assert abs(fd[0] - delta) < 1e-9 * c.size, (j, delta, fs[0], fd[0])


def _rows_at(q, args, window, far=-1.0, ref=None):
    """The kernel's rows at q (G, d, owner, foot_s, trig, gaps) with the window (m), ``far`` and ``ref`` as given."""
    A, B, C, spans, corners, table = args
    k = table.shape[1]
    G, d, owner, foot_s, gaps, gap_s, F, Fs = K._workspace(k)
    trig = np.zeros(len(d))
    ref = np.full((k, 3), -np.inf) if ref is None else ref
    m = K._constraints(q, A, B, C, spans, corners, table, 0.0, table_dsig(table), window, 1e-7, G, d, owner, foot_s,
                       gaps, gap_s, F, Fs, K._feet_scratch(A.shape[0]), trig, ref, far)
    return m, G[:m].copy(), d[:m].copy(), owner[:m].copy(), foot_s[:m].copy(), trig[:m].copy(), gaps.copy()


def table_dsig(table):
    return 0.5 / (table.shape[0] - 1)


def _setup(name):
    from planner.descent import _SHARP, _finger_table, sharp_concave_spots
    from planner.grippers import EquilateralGripper
    c = getattr(shapes, name)()
    a, b, cc = (np.ascontiguousarray(x, float) for x in c.coefficients)
    bz = c.bezier
    boxes = np.ascontiguousarray(np.c_[bz.min(axis=1), bz.max(axis=1)])
    table, _, dsig = _finger_table(EquilateralGripper(3 * c.size), 0.5)
    assert dsig == table_dsig(table)
    return c, (a, b, cc, span_index(a, boxes), sharp_concave_spots(c, _SHARP * c.size), table)


@pytest.mark.parametrize("name", ["pear", "star", "rounded_l"])
def test_rows_of_a_smaller_window_and_of_far_fingers_are_the_full_query_s(name):
    """_shrink_rows gives the rows of the smaller window at the same q, and a finger skipped by the Lipschitz bound
    (far >= 0) has no row and a positive gap below its true one, the other rows bit for bit the full query's."""
    c, args = _setup(name)
    L = c.size
    rng = np.random.default_rng(3)
    k = args[-1].shape[1]
    for _ in range(150):
        # a configuration with a finger near the curve: the pose puts finger 0 at a point just outside
        q = np.r_[rng.normal(scale=0.3 * L, size=2), rng.random() * 2 * np.pi, (0.2 + rng.random()) * L]
        for w_big, w_small in ((0.04 * L, 0.02 * L), (0.01 * L, 0.005 * L), (2e-3 * L, 1e-3 * L)):
            full = _rows_at(q, args, w_big)
            small = _rows_at(q, args, w_small)
            G, d, owner, foot_s, trig = (x.copy() for x in full[1:6])
            m = K._shrink_rows(G, d, owner, foot_s, trig, full[0], w_small)
            assert m == small[0]
            for x, y in zip((G, d, owner, foot_s, trig), small[1:6]):
                assert np.array_equal(x[:m], y)
        # far fingers: a reference taken at q itself, then at a nearby q
        ref = np.full((k, 3), -np.inf)
        _rows_at(q, args, 0.01 * L, far=1e-3 * L, ref=ref)
        q2 = q + np.r_[rng.normal(scale=0.01 * L, size=2), rng.normal(scale=0.01), -0.005 * L]
        got = _rows_at(q2, args, 0.01 * L, far=1e-3 * L, ref=ref.copy())
        want = _rows_at(q2, args, 0.01 * L)
        assert got[0] == want[0]
        for x, y in zip(got[1:6], want[1:6]):
            assert np.array_equal(x, y)
        skipped = got[6] != want[6]
        assert np.all(got[6][skipped] > 0.01 * L) and np.all(got[6][skipped] <= want[6][skipped])
