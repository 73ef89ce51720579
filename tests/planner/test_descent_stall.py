"""Closing descents that used to stall next to a grasp (a finger on a concave stretch at the penetration tolerance,
the other pushing opposite; planner._descent_kernel's second-order correction asked that finger to undo the whole
tolerance at once): each now reaches its minimum, and stays out of the object all the way: true gaps >= -1e-9 L at
every accepted configuration, and the straight segments between them free to the kernel's chord tolerance (gaps >=
-2e-5 L at 15 interior points of each: a finger resting in a corner while the gripper turns moves on an arc, which a
straight segment in (x, y, theta, sigma) follows to its sagitta; on teddy-slab down to -1e-6 L, as before the fix)."""
from pathlib import Path

import numpy as np
import pytest

from planner import _descent_kernel as K
from planner.analysis import prepare_contour
from planner.contour import Contour
from planner.descent import Descender
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour

ROOT = Path(__file__).resolve().parents[2]

CASES = [
    # outline, gripper, start (a side of an index-1 point), sigma of the minimum it reaches (m)
    ("data/holdout/holdout-906.contour.json", "parallel-jaw",
     [-0.035579553404745355, 0.01722134514880393, 1.406508927368562, 0.005833443828147534], 0.00512950005),
    ("data/corpus/teddy-slab.contour.json", "parallel-jaw",
     [-0.03354228373559534, -0.015062270948474524, 5.844336510900591, 0.00869292538581998], 0.00053355),
    ("data/corpus/text-glyph-0.contour.json", "two-finger",
     [0.017405883404430302, 0.005874773256503811, 2.0342703488999607, 0.030655755593718907], 0.03065405),
]


@pytest.mark.parametrize("path, gname, q0, sigma_min", CASES, ids=[Path(c[0]).name.split(".")[0] for c in CASES])
def test_descent_by_a_concave_stretch_at_the_tolerance_reaches_its_minimum(path, gname, q0, sigma_min):
    c = offset_contour(prepare_contour(load_contour(ROOT / path)), 0.005)
    D = Descender(Contour(c.control_points), load_gripper(ROOT / "data" / "grippers" / f"{gname}.gripper.json"), [])
    res = D.run(np.array(q0), record=True)
    assert res.status == "minimum", (res.status, res.sigma, res.steps)
    assert abs(res.sigma - sigma_min) < 1e-8
    P = np.asarray(res.path)
    pen_tol = 1e-9 * D.L
    worst = min(float(D.signed_gaps(p)[0].min()) for p in P)
    assert worst >= -pen_tol * (1 + 1e-6)
    assert np.all(np.diff(P[:, 3]) < 0)
    for a, b in zip(P[:-1], P[1:]):
        w = K.min_gap_along(a, b - a, 16, D._A, D._B, D._C, D._spans, D.corners, D._table, D._sig0, D._dsig, -np.inf)
        assert w >= -2e-5 * D.L
