"""planner.equilibrium.contact_multipliers_rows (stacked solve) against the single call, bit for bit."""
import numpy as np
import pytest

from planner import shapes
from planner.equilibrium import contact_multipliers, contact_multipliers_rows
from planner.grippers import EquilateralGripper, ParallelJawGripper, TwoFingerGripper


@pytest.mark.parametrize("gripper, fingers", [
    (EquilateralGripper(sigma_max=0.2), (0, 1, 2)),
    (EquilateralGripper(sigma_max=0.2), (2, 0)),
    (ParallelJawGripper(c=0.03, sigma_max=0.2), (0, 1, 2)),
    (ParallelJawGripper(c=0.03, sigma_max=0.2), (1, 2)),
    (TwoFingerGripper(sigma_max=0.2), (0, 1)),
    (TwoFingerGripper(sigma_max=0.2), (1,)),
])
def test_rows_are_the_single_calls(gripper, fingers):
    c = shapes.pear()
    rng = np.random.default_rng(11)
    m = 300
    poses = np.c_[rng.normal(scale=0.01, size=(m, 2)), rng.random(m) * 6.3]
    sig = 0.03 + 0.02 * rng.random(m)
    S = rng.random((m, len(fingers))) * c.n
    rows = contact_multipliers_rows(c, gripper, poses, sig, fingers, S)
    assert len(rows) == m
    for k, (mu, res) in enumerate(rows):
        mu1, res1 = contact_multipliers(c, gripper, poses[k], sig[k], fingers, S[k])
        assert mu.shape == mu1.shape and np.array_equal(mu, mu1) and res == res1
    assert contact_multipliers_rows(c, gripper, np.zeros((0, 3)), np.zeros(0), fingers, np.zeros((0, len(fingers)))) == []
