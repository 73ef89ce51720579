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
    # sampled around the target of a zero finger margin in the tolerance: the pose deepest in the free cage,
    # where the default slice's cells (about 0.8 mm) resolve the cage around the samples (this tests membership)
    plan = plan_target(r, 0, tolerance_margin=0.0)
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


# ----------------------------------------------------------------------------- cages too small for the grid
def _exact_clearance(report, pose, sigma) -> float:
    return float(report.contour.signed_distance(report.gripper.fingers(np.asarray(pose), sigma))[0].min())


def test_tolerance_keeps_the_fingers_as_clear_as_the_target(pear_eq):
    """The tolerance counts a displacement as survived only with every finger at least the target's margin
    (0.5 mm) clear of the contour: displaced by 0.95 x the tolerance in any of 226 directions, every finger is
    that clear (exact distances) and the closing ends in the grasp; with a zero margin the ball is larger, and a
    displacement just beyond it brings some finger within the margin or out of the cage."""
    r, p = pear_eq
    d = _directions()
    disp = 0.95 * p.tolerance * d * np.array([1.0, 1.0, 1.0 / p.char_length])
    poses = displaced_gripper_poses(p.pose, disp, p.centroid)
    clr = r.contour.signed_distance(r.gripper.fingers(poses, p.sigma_t))[0].min(axis=1)
    assert clr.min() >= 0.0005 - 1e-9
    assert all(lab in p.success for lab in _exact_drain(r, poses[::8], p.sigma_t))
    p0 = plan_target(r, 0, tolerance_margin=0.0)
    assert p0.tolerance > p.tolerance
    out = displaced_gripper_poses(p.pose, 1.2 * p.tolerance * d * np.array([1.0, 1.0, 1.0 / p.char_length]),
                                  p.centroid)
    clr_out = r.contour.signed_distance(r.gripper.fingers(out, p.sigma_t))[0].min(axis=1)
    assert clr_out.min() < 0.0005 or not all(lab in p.success for lab in _exact_drain(r, out, p.sigma_t))


def test_a_cage_the_grid_cannot_resolve_gets_a_target_on_local_slices():
    """The peanut with the parallel jaw on a grid of L/15 (8.4 mm): no cage cell of any coarse slice clears the
    0.5 mm margin (the old answer was "no target keeps every finger clear"), but the cage is wide: the local
    slices around the grasp, 4 times finer, hold a target inside the cage (exact descent) with the fingers clear
    and a tolerance that exact descents confirm."""
    from planner.grippers import ParallelJawGripper
    from planner.target import cage_slice, cage_top

    r = analyze(peanut(), ParallelJawGripper(0.07, 0.15))
    k = r.ranked(1e-3)[0]
    g = r.grasps[k]
    h = r.contour.size / 15
    # the precondition: the coarse top slice (the largest) has no cage cell clearing the margin
    s1 = cage_top(r, k)
    top = min(s1 - 0.15 * (s1 - g.sigma0), r.gripper.sigma_max - 0.002)
    sl = cage_slice(r, k, top, xy_step=h)
    ii, jj, tt = np.nonzero(sl.in_cage)
    coarse = [_exact_clearance(r, (sl.x[a], sl.y[b], sl.theta[c]), top) for a, b, c in zip(ii, jj, tt)]
    assert max(coarse, default=-1.0) < 0.0005
    p = plan_target(r, k, xy_step=h)
    assert p.local and p.slice.steps[0] == pytest.approx(h / 4)
    assert not plan_target(r, k).local       # the default grid resolves this cage
    assert g.sigma0 < p.sigma_t < s1
    assert in_cage(r, k, [p.pose + (p.sigma_t,)], method="descent")[0]
    assert p.clearance >= 0.0005 and p.clearance == pytest.approx(_exact_clearance(r, p.pose, p.sigma_t))
    assert p.tolerance > 0.5e-3
    # displacements at 0.9 of the tolerance close into the grasp (exact descents)
    d = _directions(20, seed=3)[26:]
    disp = 0.9 * p.tolerance * d * np.array([1.0, 1.0, 1.0 / p.char_length])
    poses = displaced_gripper_poses(p.pose, disp, p.centroid)
    assert all(lab in p.success for lab in _exact_drain(r, poses, p.sigma_t))


def test_the_error_says_whether_the_cage_was_unresolved_or_too_tight():
    from planner.grippers import ParallelJawGripper

    r = analyze(peanut(), ParallelJawGripper(0.07, 0.15))
    k = r.ranked(1e-3)[0]
    # fingers 5 mm clear: the cage is seen, and the best clearance found is said (below the margin)
    with pytest.raises(TargetError, match=r"keeps every finger 5\.0 mm clear") as e:
        plan_target(r, k, margin=0.005)
    best = float(str(e.value).split("deepest cage cells: ")[1].split(" mm")[0])
    assert 0.0 < best < 5.0


def test_a_grasp_that_closing_leaves_is_not_caged():
    """A made-up 'grasp' at grasp 0's pose 2 mm above its sigma_0 (free, inside grasp 0's cage, not a minimum):
    closing from just above it ends in grasp 0, so it has no cage of its own: NotCagedError at once, no
    slices. Grasp 0 itself still gets its target."""
    import dataclasses

    from planner.target import NotCagedError

    r = analyze(pear(), EquilateralGripper(0.12))
    g0 = r.grasps[0]
    fake_cp = dataclasses.replace(g0.grasp, sigma=g0.sigma0 + 0.002)
    assert _exact_clearance(r, fake_cp.pose, fake_cp.sigma) > 0
    fake = dataclasses.replace(g0, grasp=fake_cp, puncture=None, escape=None)
    r2 = dataclasses.replace(r, grasps=tuple(r.grasps) + (fake,))
    k = len(r2.grasps) - 1
    with pytest.raises(NotCagedError, match="ends in grasp 0"):
        plan_target(r2, k)
    assert plan_target(r2, 0).pose == plan_target(r, 0).pose


@pytest.fixture(scope="module")
def perceived_191_pj():
    """The cell's perceived outline of corpus part random-191 (grown by the 5 mm finger radius) with the parallel
    jaw: its deepest cage (three-finger grasp 0, 3.2 mm) is 3.6 x 3.0 mm and 11 degrees across at the top slice,
    a handful of 1 mm / 2 degree cells. Its four two-finger grasps at 33.519 mm (relabelled copies) each have a twin
    saddle within 1e-7 L (a pinned corner of the fit): they are punctured there at once (they were reported without a
    puncture, infinitely persistent, when the deduplication merged the twins)."""
    from pathlib import Path

    from planner.grippers import ParallelJawGripper
    from planner.io import load_contour

    c = load_contour(Path(__file__).parent / "data" / "perceived-random-191-pj.contour.json")
    return analyze(c, ParallelJawGripper(0.07, 0.15))


def test_perceived_parallel_jaw_part_gets_its_target(perceived_191_pj):
    from planner.target import NotCagedError, cage_slice, cage_top

    r = perceived_191_pj
    order = r.ranked(1.15e-3)      # the cell's threshold for this outline: 3 x its 0.38 mm fit residual
    assert order[:5] == [0, 1, 2, 3, 4]
    for k in (9, 10, 11, 12):       # the twin-saddle micro-grasps: no depth, and no cage for the target either
        assert r.grasps[k].persistence < 1e-9 and r.grasps[k].puncture.index == 1
    for k in (10, 11, 12):          # a cage 2.4e-10 m deep: no target, and the error says why
        with pytest.raises(TargetError, match="too thin to place a target"):
            plan_target(r, k)
    # grasp 1, a finger-thumb pinch at sigma_0 = 8.2 mm: its 2.1 mm of sigma are 0.44 mm of finger distance
    # (d = sqrt(c^2 / 4 + sigma^2)); the cage is below the local slices' 0.26 mm too, and the error says so
    with pytest.raises(TargetError, match="the cage of grasp 1 has no cell on the cage slices") as e:
        plan_target(r, 1)
    assert not isinstance(e.value, NotCagedError)
    g = r.grasps[0]
    s1 = cage_top(r, 0)
    top = g.sigma0 + 0.85 * (s1 - g.sigma0)
    assert not cage_slice(r, 0, top).in_cage.any()     # the default grid does not see the cage at all
    p = plan_target(r, 0)
    assert p.local
    assert in_cage(r, 0, [p.pose + (p.sigma_t,)], method="descent")[0]
    assert p.clearance >= 0.0005 and p.clearance == pytest.approx(_exact_clearance(r, p.pose, p.sigma_t))
    # the cage is a few tenths of a mm wide around the target: its 0.71 mm finger clearance leaves about 0.2 mm of
    # displacement before a finger comes within the 0.5 mm margin (0.5 mm of displacement at a zero margin)
    assert p.tolerance > 0.15e-3
    d = _directions(16, seed=5)[26:]
    disp = 0.9 * p.tolerance * d * np.array([1.0, 1.0, 1.0 / p.char_length])
    poses = displaced_gripper_poses(p.pose, disp, p.centroid)
    assert all(lab in p.success for lab in _exact_drain(r, poses, p.sigma_t))


def test_descent_from_an_infeasible_start_with_a_touching_finger(perceived_191_pj):
    """Grasp 1 raised 0.3 mm at its pose puts the thumb 0.2 mm inside the part while finger 1 still touches:
    the descent reports an infeasible start (it raised IndexError on the empty multipliers)."""
    r = perceived_191_pj
    g = r.grasps[1]
    q = np.r_[g.grasp.pose, g.sigma0 + 3e-4]
    d = r.contour.signed_distance(r.gripper.fingers(q[:3], q[3]))[0]
    assert d.min() < -1e-4 and np.min(np.abs(d)) < 1e-9
    res = Descender(r.contour, r.gripper, [x.grasp for x in r.grasps]).run(q, {}, record=False)
    assert res.status == "infeasible-start" and res.label == -2 and res.multipliers == {}


def test_a_deferred_slice_answers_as_the_eager_one(pear_eq):
    """cage_slice(..., defer=True) examines a component when a lookup meets it (membership lookups only as far
    as they need): its answers, and once completed its drains, are the eager slice's."""
    from planner.cage_slice import cage_slice

    r, plan = pear_eq
    h = plan.slice.steps[0]
    rng = np.random.default_rng(2)
    for box, step, nt in [(((plan.pose[0] - 8 * h, plan.pose[0] + 8 * h), (plan.pose[1] - 8 * h, plan.pose[1] + 8 * h)),
                           h / 2, 2 * len(plan.slice.theta)), (None, None, None)]:
        kw = dict(xy_step=step, theta_steps=nt, box=box)
        eager = cage_slice(r, 0, plan.sigma_t, **kw)
        assert eager.pending is None
        poses = np.asarray(plan.pose) + rng.normal(scale=[3 * h, 3 * h, 0.2], size=(300, 3))
        for first in ("drains", "closes_into", "in_cage"):
            lazy = cage_slice(r, 0, plan.sigma_t, defer=True, **kw)
            if first == "drains":
                assert np.array_equal(lazy.drains(poses), eager.drains(poses))
            elif first == "closes_into":
                assert np.array_equal(lazy.closes_into(poses, lazy.success),
                                      np.isin(eager.drains(poses), list(eager.success)))
            assert np.array_equal(lazy.in_cage, eager.in_cage)
            assert np.array_equal(lazy.closes_into(poses, lazy.success),
                                  np.isin(eager.drains(poses), list(eager.success)))
            assert lazy.complete() is lazy and lazy.pending is None
            assert list(lazy.drain.items()) == list(eager.drain.items())
            assert np.array_equal(lazy.drains(poses), eager.drains(poses))
