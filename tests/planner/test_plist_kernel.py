"""The PLIST's compiled span-pair pruning gives the numpy broadcast's triples, in order (planner._plist_kernel); the
batched multipliers of F_123's critical points are the single calls'."""
import numpy as np
import pytest

from planner import shapes
from planner._plist_kernel import overlapping_triples
from planner.grippers import EquilateralGripper


def _reference(AP, bezB, bx):
    """The full (S, n, n) overlap of the hull boxes with the span boxes (the numpy code the kernel replaced)."""
    hull = AP[:, None, None, :] + bezB[None]
    lo, hi = hull.min(axis=2), hull.max(axis=2)
    ov = ((lo[..., None, 0] <= bx[:, 1, 0]) & (hi[..., None, 0] >= bx[:, 0, 0])
          & (lo[..., None, 1] <= bx[:, 1, 1]) & (hi[..., None, 1] >= bx[:, 0, 1]))
    return np.nonzero(ov)


@pytest.mark.parametrize("name", ["pear", "star", "rounded_l", "star-150"])
def test_triples_match_numpy(name):
    c = shapes.star(n=150) if name == "star-150" else getattr(shapes, name)()   # 150 spans: 3 bitset words
    g = EquilateralGripper(sigma_max=0.2)
    svals = np.arange(c.n * 8) / 8
    for f in range(3):
        A, B = (np.asarray(M, float) for M in g.linear_third_finger(f, (f + 1) % 3))
        AP = c.eval(svals) @ A.T
        bezB = c.bezier @ B.T
        got = overlapping_triples(AP, bezB, c.span_boxes)
        ref = _reference(AP, bezB, c.span_boxes)
        assert got[0].size > 0
        for x, y in zip(got, ref):
            assert np.array_equal(x, y)


def test_multiplier_rows_are_the_single_calls():
    """planner.equilibrium.contact_multipliers_rows: each row's multipliers are contact_multipliers', bit for bit."""
    from planner.equilibrium import contact_multipliers, contact_multipliers_rows
    c = shapes.pear()
    g = EquilateralGripper(sigma_max=0.2)
    rng = np.random.default_rng(5)
    poses = np.c_[rng.normal(scale=0.01, size=(9, 2)), rng.random(9) * 6.3]
    sig = 0.03 + 0.02 * rng.random(9)
    S = rng.random((9, 3)) * c.n
    rows = contact_multipliers_rows(c, g, poses, sig, (0, 1, 2), S)
    for k, (mu, res) in enumerate(rows):
        mu1, res1 = contact_multipliers(c, g, poses[k], sig[k], (0, 1, 2), S[k])
        assert np.array_equal(mu, mu1) and res == res1
