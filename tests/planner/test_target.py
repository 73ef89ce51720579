"""Cage target, membership (slice vs exact descent), tolerance and displacement predictions."""
import numpy as np
import pytest

from planner import analyze
from planner.descent import Descender
from planner.grippers import EquilateralGripper, TwoFingerGripper
from planner.shapes import peanut, pear, star
from planner.target import (
    ESCAPES,
    FINGER_ON_OBJECT,
    PREDICTED,
    TargetError,
    _directions,
    displaced_gripper_poses,
    in_cage,
    plan_target,
    predict,
    rank_grasps,
)


@pytest.fixture(scope="module")
def pear_eq():
    r = analyze(pear(), EquilateralGripper(0.12))
    return r, plan_target(r, 0)


def _exact_drain(report, poses, sigma):
    """Closing descent from each gripper pose at ``sigma`` (exact; None where a finger is inside)."""
    desc = Descender(report.contour, report.gripper, [g.grasp for g in report.grasps])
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


def test_ranking_reports_every_persistent_grasp():
    r = analyze(star(), TwoFingerGripper(0.15))
    rows = rank_grasps(r, min_persistence=0.0)
    assert len(rows) == len(r.grasps) >= 2
    tols = [row["tolerance"] for row in rows]
    assert tols == sorted(tols, reverse=True)
    assert {row["grasp"] for row in rows} == set(range(len(r.grasps)))
    # the default threshold leaves out the cages shallower than 1 mm (they stay in the report)
    deep = rank_grasps(r)
    assert {row["grasp"] for row in deep} == {k for k, g in enumerate(r.grasps) if g.persistence >= 1e-3}
    assert len(deep) < len(rows)


def test_deterministic(pear_eq):
    r, plan = pear_eq
    again = plan_target(r, 0)
    assert again.pose == plan.pose and again.sigma_t == plan.sigma_t and again.tolerance == plan.tolerance


def test_membership_agrees_with_brute_force_labelling():
    """in_cage (slice method) against the independent 4-D grid labelling of planner.bruteforce: at least
    99 % agreement on random configurations more than two grid steps from the brute-force cage boundary.
    (Pear with the parallel jaw, c = 7 cm: a 9 mm deep cage, wide enough to have such interior points.)"""
    from planner.bruteforce import GridSpec, brute_force_cages
    from planner.grippers import ParallelJawGripper
    r = analyze(pear(), ParallelJawGripper(0.07, 0.15))
    g = r.grasps[0]
    period = r.gripper.symmetry_period
    plan = plan_target(r, 0)
    # a finer grid around the target (the cage is ~2 mm wide in places: the default 1.4 mm grid has no cells
    # two steps inside it); the box faces count as the outside, so the box is wide enough to hold the cage
    h, ds, half = 6e-4, 6e-4, 0.03
    spec = GridSpec(x_min=plan.pose[0] - half, y_min=plan.pose[1] - half, nx=int(2 * half / h) + 1,
                    ny=int(2 * half / h) + 1, xy_step=h, theta_period=period, theta_steps=240,
                    sigma_min=g.sigma0 - 0.0015, sigma_step=ds, sigma_layers=int((g.sigma1 - g.sigma0 + 0.0025) / ds) + 1)
    bf = brute_force_cages(r.contour, r.gripper, spec)
    ev = min(bf.events, key=lambda e: abs(e.birth_sigma - g.sigma0))
    assert abs(ev.birth_sigma - g.sigma0) < 5e-4
    s = bf.spec
    rng = np.random.default_rng(11)
    levels = g.sigma0 + (g.sigma1 - g.sigma0) * np.array([0.3, 0.5, 0.65, 0.8])
    n = 400
    near = np.asarray(plan.pose)[None, :] + rng.normal(scale=[0.0015, 0.0015, 0.03], size=(2 * n, 3))
    far = np.asarray(plan.pose)[None, :] + rng.uniform(-1, 1, (n, 3)) * np.array([0.008, 0.008, np.pi])
    configs = np.c_[np.vstack([near, far]), rng.choice(levels, 3 * n)]
    steps = [np.r_[d * 2 * s.xy_step, 0, 0, 0] for d in (-1, 1)] + [np.r_[0, d * 2 * s.xy_step, 0, 0] for d in (-1, 1)] \
        + [np.r_[0, 0, d * 2 * s.theta_step, 0] for d in (-1, 1)] + [np.r_[0, 0, 0, d * 2 * s.sigma_step] for d in (-1, 1)]
    ref = np.array([bf.in_cage(ev, q[:3], q[3]) for q in configs])
    interior = np.array([all(bf.in_cage(ev, (q + st)[:3], (q + st)[3]) == ref[k] for st in steps)
                         for k, q in enumerate(configs)])
    ours = in_cage(r, 0, configs[interior], method="slice")
    assert interior.sum() >= 300 and ref[interior].sum() >= 25
    assert np.mean(ours == ref[interior]) >= 0.99


def test_target_on_a_perceived_l_shape_has_a_real_tolerance():
    """A perceived (camera-fitted) tapered L with nearly straight sides: descents from some slice cells
    stall on numerically flat stretches. The slice labelling retries from other cells, so the target's
    tolerance is not zeroed by one stalled descent; displacements inside it drain to the grasp exactly."""
    from pathlib import Path

    from planner.io import load_contour
    from planner.target import displaced_gripper_poses, in_cage, plan_target

    c = load_contour(Path(__file__).parent / "data" / "perceived-tapered-l-rho8.contour.json")
    rep = analyze(c, EquilateralGripper(sigma_max=0.12))
    k = min(range(len(rep.grasps)), key=lambda i: rep.grasps[i].sigma0)
    p = plan_target(rep, k)
    assert p.tolerance > 1e-3, p.tolerance
    assert in_cage(rep, k, [list(p.pose) + [p.sigma_t]])[0]
    rng = np.random.default_rng(0)
    d = rng.normal(size=(8, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    disp = 0.5 * p.tolerance * d * np.array([1.0, 1.0, 1.0 / p.char_length])
    poses = displaced_gripper_poses(p.pose, disp, p.centroid)
    # every closing from there ends in the grasp: at it, or (nearly straight sides make a flat family of
    # minima around it) stalled within 0.05 mm of its sigma_0; never outside, never in another grasp
    desc = Descender(rep.contour, rep.gripper, [g.grasp for g in rep.grasps])
    for q in poses:
        r = desc.run(np.r_[q, p.sigma_t], {})
        assert r.label == k or (r.label == -2 and abs(r.sigma - rep.grasps[k].sigma0) < 5e-5), (r.label, r.sigma)
