"""The descent kernel's span grid only prunes: closest points (feet) with the grid are those of a scan of every
span, bit for bit (planner._descent_kernel, planner.descent.span_index)."""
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
