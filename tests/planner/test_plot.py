"""Figures: produced, and the shaded cage in X_ij is the grasp's cage (not leaking below sigma_1)."""
import numpy as np

from planner import analyze
from planner.grippers import EquilateralGripper
from planner.plot import _pair_params, cage_mask, plot_report
from planner.shapes import pear
from planner.strata2 import contact_space_grid


def test_plot_report_writes_png(tmp_path):
    r = analyze(pear(), EquilateralGripper(0.12))
    out = plot_report(r, tmp_path / "pear.png")
    assert out.exists() and out.stat().st_size > 20_000


def test_cage_shading_stays_above_the_escape():
    """Below sigma_1 the grasp's component of X_12 does not reach the diagonal (sigma -> 0, outside);
    slightly above sigma_1 it does: the puncture is where the cage opens."""
    r = analyze(pear(), EquilateralGripper(0.12))
    g = r.grasps[0]
    grid = contact_space_grid(r.contour, r.gripper, 0, 1, m=200)
    sp = _pair_params(g.grasp, 0, 1, r.contour, r.gripper)
    below = cage_mask(grid, sp, g.sigma0 + 0.99 * (g.sigma1 - g.sigma0))
    above = cage_mask(grid, sp, g.sigma1 + 0.02 * (g.sigma1 - g.sigma0))
    assert below.any()
    assert np.nanmin(grid["sigma"][below]) >= g.sigma0 - 1e-4
    assert np.nanmin(grid["sigma"][above]) < 0.3 * g.sigma0
