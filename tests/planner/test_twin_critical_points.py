"""A grasp and the saddle that punctures it can lie within 1e-7 L of each other in configuration space: a finger
at a corner the outline fit pins (two control points 1.9 um apart) where the fitted curve turns about 1 degree
concave and then 3 degrees convex within 2e-3 of a span. The double normals there are a minimum (the finger in
the concave micro-turn) and a saddle (on the convex one) at the same opening to 1e-11 m. Deduplicating the
critical points as "relabelled copies of one configuration" used to drop the saddle: the grasp lost its puncture
and was reported as a cage 42.8 mm deep, ranked first, although the gripper opened by 65 um slides off
(`data/holdout2/holdout2-368.contour.json`: the slab silhouette of pybullet_data `random_urdfs/368`, a part of the
second hold-out set, which the planner had not been developed on; found by the cross-check against the brute
force)."""
from pathlib import Path

import numpy as np
import pytest

from planner import analyze
from planner.analysis import _dedupe, prepare_contour
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour
from planner.types import TWO_FINGER, CriticalPoint

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def report368():
    c = offset_contour(prepare_contour(load_contour(ROOT / "data" / "holdout2" / "holdout2-368.contour.json")),
                       0.005)
    return analyze(c, load_gripper(ROOT / "data" / "grippers" / "two-finger.gripper.json"))


def test_the_micro_grasp_at_a_pinned_corner_is_punctured_by_its_twin_saddle(report368):
    rep = report368
    k = min(range(len(rep.grasps)), key=lambda i: rep.grasps[i].sigma0)
    g = rep.grasps[k]
    assert g.sigma0 == pytest.approx(0.0167446, abs=1e-7)
    assert g.certified and g.puncture is not None and g.escape is not None
    # its puncture is the twin saddle at (almost) its own opening, and the escape lies below the 16.81 mm of an
    # exactly checked escape path (open to 16.81 mm at the grasp pose, slide 7 mm in -y, close)
    assert g.puncture.index == 1 and g.puncture.kind == TWO_FINGER
    assert 0.0 <= g.puncture.sigma - g.sigma0 < 1e-9
    assert g.escape.sigma <= 0.01681
    assert g.persistence < 1e-6
    # so it is not a cage worth a target: the deepest grasps are others
    assert k not in rep.ranked(min_persistence=1e-4)
    twins = [cp for cp in rep.critical_points if cp.index == 1 and abs(cp.sigma - g.sigma0) < 1e-9]
    assert twins, "the twin saddle is kept among the critical points"


def _cp(index: int, pose, sigma: float, contacts=(0.2, 3.4)) -> CriticalPoint:
    return CriticalPoint(kind=TWO_FINGER, fingers=(0, 1), contacts=contacts, pose=tuple(pose), sigma=sigma,
                         index=index, multipliers=(1.0, 1.0), is_equilibrium=True)


def test_dedupe_merges_relabelled_copies_but_never_a_minimum_with_a_saddle():
    """Two copies of one configuration (same index) are one critical point; a minimum and a saddle at the same
    configuration to 1e-9 L are two."""
    gripper = load_gripper(ROOT / "data" / "grippers" / "two-finger.gripper.json")
    L = 0.1
    pose = np.array([0.01, -0.02, 0.3])
    same = [_cp(0, pose, 0.05), _cp(0, pose + 1e-11, 0.05 + 1e-12)]
    assert len(_dedupe(gripper, same, L)) == 1
    twins = [_cp(0, pose, 0.05), _cp(1, pose + 1e-11, 0.05 + 1e-12, contacts=(0.2001, 3.4))]
    out = _dedupe(gripper, twins, L)
    assert sorted(cp.index for cp in out) == [0, 1]
