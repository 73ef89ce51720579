"""planner.periodic_pairs.close_pairs against scipy's periodic k-d tree (the pairs it replaced)."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from planner.periodic_pairs import close_pairs


def _tree_pairs(pts, tol, box):
    pairs = cKDTree(pts, boxsize=box).query_pairs(tol, p=np.inf, output_type="ndarray")
    pairs = np.sort(pairs, axis=1)
    return np.unique(pairs, axis=0) if pairs.size else np.zeros((0, 2), np.int64)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("d", [2, 3])
def test_the_pairs_of_the_periodic_tree(seed, d):
    rng = np.random.default_rng(seed)
    n = 37.0
    tol = 1e-8
    base = rng.uniform(0, n, (400, d))
    # near duplicates: jitter below and above tol, some across the wrap at 0 / n in any coordinate
    picks = rng.integers(0, 400, 300)
    jit = rng.uniform(-2 * tol, 2 * tol, (300, d))
    dup = base[picks] + jit
    edge = rng.uniform(0, 3 * tol, (40, d))
    edge[:, rng.integers(0, d)] = rng.choice([0.0, n - 1e-9, 5e-9], 40)
    pts = np.mod(np.concatenate([base, dup, edge, base[:20]]), n)
    pts = np.minimum(pts, np.nextafter(n, 0))
    got = close_pairs(pts, tol, n)
    want = _tree_pairs(pts, tol, n)
    assert len(want) > 50          # the test data does hold close pairs
    np.testing.assert_array_equal(got, want)


def test_pairs_across_the_wrap_and_per_coordinate_periods():
    pts = np.array([[0.0, 1.0], [9.999999999, 1.0], [5.0, 0.0], [5.0, 2.999999999], [5.0, 1.5]])
    got = close_pairs(pts, 1e-8, [10.0, 3.0])
    np.testing.assert_array_equal(got, [[0, 1], [2, 3]])
    np.testing.assert_array_equal(got, _tree_pairs(pts, 1e-8, [10.0, 3.0]))


def test_no_pairs():
    assert close_pairs(np.zeros((1, 3)), 1e-8, 5.0).shape == (0, 2)
    assert close_pairs(np.array([[0.0, 0.0], [1.0, 1.0]]), 1e-8, 5.0).shape == (0, 2)


def test_a_pair_that_wraps_both_ways():
    n = 12.0
    pts = np.array([[1e-9, 5.0, n - 1e-9], [n - 2e-9, 5.0 + 1e-9, 2e-9], [0.0, 0.0, 0.0], [n - 5e-9, n - 5e-9, 3e-9],
                    [6.0, 6.0, 6.0], [6.0, 6.0, 6.0 + 2e-8]])
    got = close_pairs(pts, 1e-8, n)
    np.testing.assert_array_equal(got, [[0, 1], [2, 3]])
    np.testing.assert_array_equal(got, _tree_pairs(pts, 1e-8, n))
