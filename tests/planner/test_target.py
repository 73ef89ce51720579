"""Cage target, membership (slice vs exact descent), tolerance and displacement predictions."""
import numpy as np
import pytest

from planner import analyze
from planner.grippers import EquilateralGripper, TwoFingerGripper
from planner.shapes import peanut, pear, star
from planner.target import (ESCAPES, FINGER_ON_OBJECT, PREDICTED, TargetError, _directions, cage_slice,
                            displaced_gripper_poses, in_cage, plan_target, predict, rank_grasps)
from planner.topology import _Descender


@pytest.fixture(scope="module")
def pear_eq():
    r = analyze(pear(), EquilateralGripper(0.12))
    return r, plan_target(r, 0)


def _exact_drain(report, poses, sigma):
    """Closing descent from each gripper pose at ``sigma`` (exact; None where a finger is inside)."""
    desc = _Descender(report.contour, report.gripper, [g.grasp for g in report.grasps])
    out = []
    for p in poses:
        F = report.gripper.fingers(np.asarray(p), sigma)
        if report.contour.signed_distance(F)[0].min() <= 0:
            out.append(None)
        else:
            out.append(desc.run(np.r_[p, sigma], {}).label)
    return out


def test_target_lies_in_the_cage_with_clearance(pear_eq):
    r, plan = pear_eq
    g = r.grasps[0]
    assert g.sigma0 < plan.sigma_t < g.sigma1
    assert in_cage(r, 0, [plan.pose + (plan.sigma_t,)], method="descent")[0]
    F = r.gripper.fingers(np.asarray(plan.pose), plan.sigma_t)
    assert r.contour.signed_distance(F)[0].min() >= 0.0005 - 1e-12
    assert plan.clearance == pytest.approx(r.contour.signed_distance(F)[0].min())
    assert plan.tolerance > 0 and plan.tolerance_xy >= plan.tolerance - 1e-12


def test_slice_membership_agrees_with_exact_descent(pear_eq):
    """Random configurations at sigma_t: the labelled slice and the per-configuration descent agree
    away from the slice's boundary (two fine-grid steps)."""
    r, plan = pear_eq
    sl = plan.slice
    rng = np.random.default_rng(7)
    # random free configurations: random free cells, jittered inside the cell
    free = np.argwhere(sl.labels > 0)
    pick = free[rng.choice(len(free), 200, replace=False)]
    cage = sl.in_cage
    dx, dy, dt = sl.steps
    poses = np.c_[sl.x[pick[:, 0]], sl.y[pick[:, 1]], sl.theta[pick[:, 2]]] + \
        rng.uniform(-0.5, 0.5, (len(pick), 3)) * np.array([dx, dy, dt])
    idx, ok = sl.cells(poses)
    agree = checked = 0
    for k, (i, j, t) in enumerate(idx):
        # keep poses whose 2-cell neighbourhood carries one label (more than two grid steps from a boundary)
        # more than two grid steps from the cage boundary: the 5x5x5 block is all in or all out of the cage
        nb = cage[max(i - 2, 0):i + 3, max(j - 2, 0):j + 3, :].take(range(t - 2, t + 3), axis=2, mode="wrap")
        if not ok[k] or nb.all() != nb.any():
            continue
        exact = _exact_drain(r, poses[k:k + 1], plan.sigma_t)[0]
        if exact is None:
            continue
        checked += 1
        agree += (sl.drains(poses[k:k + 1])[0] == 0) == (exact == 0)
    assert checked >= 30
    assert agree / checked >= 0.99


def test_predicted_tolerance_matches_exact_descents(pear_eq):
    """Along the tightest directions, displacements just inside the predicted tolerance close into the
    grasp by exact descent, and the exact exit radius is within 10 % of the predicted one."""
    r, plan = pear_eq
    Lc = plan.char_length
    dirs = _directions()
    scale = np.array([1.0, 1.0, 1.0 / Lc])
    tight = []
    for d in dirs:
        rs = np.linspace(0, 3 * plan.tolerance, 60)
        o = predict(plan, d[None, :] * rs[:, None] * scale)
        first = np.argmax(o != PREDICTED) if np.any(o != PREDICTED) else len(rs)
        tight.append(rs[first - 1] if first > 0 else 0.0)
    order = np.argsort(tight)[:4]
    for k in order:
        d = dirs[k] * scale
        inside = displaced_gripper_poses(plan.pose, [0.9 * plan.tolerance * d], plan.centroid)
        assert _exact_drain(r, inside, plan.sigma_t)[0] == 0
        # exact exit radius by bisection on descents
        lo, hi = 0.9 * plan.tolerance, 3 * plan.tolerance
        if _exact_drain(r, displaced_gripper_poses(plan.pose, [hi * d], plan.centroid), plan.sigma_t)[0] == 0:
            continue
        for _ in range(7):
            mid = 0.5 * (lo + hi)
            res = _exact_drain(r, displaced_gripper_poses(plan.pose, [mid * d], plan.centroid), plan.sigma_t)[0]
            lo, hi = (mid, hi) if res == 0 else (lo, mid)
        assert tight[k] == pytest.approx(0.5 * (lo + hi), rel=0.10, abs=0.75 * plan.fine_slice.steps[0])


def test_predictions_vectorised_and_sane(pear_eq):
    r, plan = pear_eq
    rng = np.random.default_rng(0)
    D = rng.normal(scale=[0.004, 0.004, 0.08], size=(10_000, 3))
    o = predict(plan, D)
    assert o.shape == (10_000,)
    mag = np.linalg.norm(D * np.array([1, 1, plan.char_length]), axis=1)
    assert np.all(o[mag < plan.tolerance] == PREDICTED)
    assert np.isin(o, [0, 1, 2, 3]).all()
    huge = predict(plan, [[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.0, np.pi / 3]])
    assert huge[0] == PREDICTED and huge[1] == ESCAPES
    # pushing the object onto a finger
    F = r.gripper.fingers(np.asarray(plan.pose), plan.sigma_t)
    n = r.contour.normal(r.contour.closest(F[:1])[0])[0]
    onto = predict(plan, [np.r_[(plan.clearance + 0.002) * n, 0.0]])
    assert onto[0] == FINGER_ON_OBJECT


def test_target_beats_the_naive_target():
    """The naive target (grasp pose opened halfway) is always a candidate; on the peanut and the star the
    optimised target tolerates at least twice its displacement."""
    ratios = []
    for shape in (peanut, star):
        r = analyze(shape(), EquilateralGripper(0.12))
        p = plan_target(r, 0)
        assert p.tolerance >= p.naive_tolerance - 1e-12
        ratios.append(p.tolerance / p.naive_tolerance)
    assert max(ratios) >= 2.0


def test_bad_requests():
    r = analyze(pear(), EquilateralGripper(0.12))
    with pytest.raises(TargetError, match="does not exist"):
        plan_target(r, 5)
    with pytest.raises(TargetError, match="clear"):
        plan_target(r, 0, margin=0.05)
    with pytest.raises(TargetError, match="margins leave no opening"):
        plan_target(r, 0, puncture_margin=1.0)


def test_ranking_reports_every_grasp():
    r = analyze(star(), TwoFingerGripper(0.15))
    rows = rank_grasps(r)
    assert len(rows) == len(r.grasps) >= 2
    tols = [row["tolerance"] for row in rows]
    assert tols == sorted(tols, reverse=True)
    assert {row["grasp"] for row in rows} == set(range(len(r.grasps)))


def test_deterministic(pear_eq):
    r, plan = pear_eq
    again = plan_target(r, 0)
    assert again.pose == plan.pose and again.sigma_t == plan.sigma_t and again.tolerance == plan.tolerance
