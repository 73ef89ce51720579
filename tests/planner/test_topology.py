"""Topological check: descents across strata, puncture association, merge bookkeeping."""
import numpy as np
import pytest

from planner import analyze
from planner.descent import Descender
from planner.grippers import EquilateralGripper, ParallelJawGripper, TwoFingerGripper
from planner.shapes import ellipse, peanut, pear, star
from planner.topology import OUTSIDE, assign_punctures, side_starts


@pytest.fixture(scope="module")
def peanut_two():
    return analyze(peanut(), TwoFingerGripper(0.15))


def _check_path(report, res):
    """A descent path never increases sigma and never puts a finger inside the object, at its vertices
    (1e-9 L) nor at the midpoints of its straight steps (a chord along a concave stretch: 2e-5 L)."""
    P = res.path
    assert np.all(np.diff(P[:, 3]) <= 1e-12)
    L = report.contour.size
    F = report.gripper.fingers(P[:, :3], P[:, 3])
    d, _ = report.contour.signed_distance(F.reshape(-1, 2))
    assert d.min() > -1e-9 * L - 1e-12
    M = 0.5 * (P[1:] + P[:-1])
    if len(M):
        F = report.gripper.fingers(M[:, :3], M[:, 3])
        d, _ = report.contour.signed_distance(F.reshape(-1, 2))
        assert d.min() > -2e-5 * L


def test_peanut_waist_grasp_and_its_saddle_puncture(peanut_two):
    r = peanut_two
    assert len(r.grasps) == 1
    g = r.grasps[0]
    assert g.grasp.kind == "two-finger" and g.puncture is not None and g.puncture.kind == "two-finger"
    assert g.sigma1 > g.sigma0
    # the waist: both contacts on the concave neck, squeezing across it (gripper axis ~ vertical)
    assert abs(np.cos(g.grasp.pose[2])) < 0.2
    desc = Descender(r.contour, r.gripper, [g.grasp])
    labels = []
    for q0, act in side_starts(r.contour, r.gripper, g.puncture, list(r.chains)):
        assert q0[3] < g.sigma1
        res = desc.run(q0, act)
        _check_path(r, res)
        labels.append(res.label)
    assert sorted(labels) == [OUTSIDE, 0]   # one side falls into the grasp, the other escapes


def test_closing_from_inside_the_cage_ends_in_the_grasp(peanut_two):
    r = peanut_two
    g = r.grasps[0]
    desc = Descender(r.contour, r.gripper, [g.grasp])
    rng = np.random.default_rng(0)
    sig = g.sigma0 + 0.5 * (g.sigma1 - g.sigma0)
    hits = 0
    for _ in range(6):
        q0 = np.r_[np.asarray(g.grasp.pose) + rng.normal(scale=[2e-4, 2e-4, 0.01]), sig]
        F = r.gripper.fingers(q0[:3], q0[3])
        if r.contour.signed_distance(F)[0].min() <= 0:
            continue
        res = desc.run(q0, {})
        _check_path(r, res)
        assert res.label == 0
        assert res.sigma == pytest.approx(g.sigma0, abs=1e-4 * r.contour.size)
        hits += 1
    assert hits >= 3
    # well outside the object: closing escapes
    res = desc.run(np.r_[0.2, 0.0, 0.3, sig], {})
    assert res.label == OUTSIDE


@pytest.mark.parametrize("shape,gripper", [(pear, EquilateralGripper(0.12)), (peanut, EquilateralGripper(0.12)),
                                           (ellipse, ParallelJawGripper(0.03, 0.15)), (star, TwoFingerGripper(0.15))],
                         ids=["pear-eq", "peanut-eq", "ellipse-pj", "star-2f"])
def test_every_puncture_separates_its_grasp(shape, gripper):
    """Replaying the merge: at each grasp's puncture exactly one side is in the grasp's component."""
    r = analyze(shape(), gripper)
    assert r.grasps
    grasps = [g.grasp for g in r.grasps]
    cands = [c for c in r.critical_points if c.role == "puncture"]
    topo = assign_punctures(r.contour, r.gripper, grasps, cands, list(r.chains))
    punct, escapes, records = topo.punctures, topo.escapes, topo.records
    assert not any(topo.found_by_descent) and not any(topo.uncertain)
    for g, p, e in zip(r.grasps, punct, escapes):
        assert (g.puncture is None) == (p is None)
        if p is not None:
            assert p.sigma == pytest.approx(g.sigma1) and p.sigma > g.sigma0
        if e is not None:  # the group cage opens to the outside at or after the grasp's own puncture
            assert p is not None and e.sigma >= p.sigma
    for rec in records:
        if rec["puncture_of"]:
            assert len(rec["sides"]) == 2 and rec["sides"][0] != rec["sides"][1]
        for e in rec.get("ends", []):
            _check_path(r, e)


def test_relabelled_copies_are_one_grasp():
    r = analyze(pear(), EquilateralGripper(0.12))
    for g in r.grasps:
        assert g.copies == 3 and 0 <= g.grasp.pose[2] < 2 * np.pi / 3
    poses = np.array([g.grasp.pose + (g.sigma0,) for g in r.grasps])
    for a in range(len(poses)):
        for b in range(a + 1, len(poses)):
            assert np.linalg.norm(poses[a] - poses[b]) > 1e-6
    # the grasp seen under another labelling (theta + 2 pi/3) is matched to the same grasp
    g = r.grasps[0]
    desc = Descender(r.contour, r.gripper, [g.grasp])
    q = np.r_[g.grasp.pose, g.sigma0]
    q[2] += 2 * np.pi / 3
    assert desc._match(q) == 0


def test_grasps_satisfy_equilibrium_and_contacts_on_curve():
    from planner.equilibrium import contact_multipliers
    for shape, gripper in [(pear, EquilateralGripper(0.12)), (peanut, ParallelJawGripper(0.03, 0.15)),
                           (peanut, TwoFingerGripper(0.15))]:
        r = analyze(shape(), gripper)
        for g in r.grasps:
            for cp in [g.grasp] + ([g.puncture] if g.puncture else []):
                F = gripper.fingers(np.asarray(cp.pose), cp.sigma)
                for f, s in zip(cp.fingers, cp.contacts):
                    assert np.linalg.norm(F[f] - r.contour.eval(np.array(s))) < 1e-9
                mu, res = contact_multipliers(r.contour, gripper, cp.pose, cp.sigma, cp.fingers, cp.contacts)
                assert res < 1e-6 and np.all(mu > 0)
                free = [k for k in range(gripper.n_fingers) if k not in cp.fingers]
                if free:
                    assert r.contour.signed_distance(F[free])[0].min() > 0


def test_a_closing_that_stops_at_a_folded_ripple_minimum_ends_in_the_grasp_it_was_folded_into():
    # the grown slab outline random_urdfs/002 gave in a shaken pick (configs/parts.toml): a three-finger minimum
    # at 36.7545 mm whose cage joins grasp 4's (36.7297 mm, 7.4 mm away along a nearly flat valley) 74 nm above
    # it is folded into grasp 4; the evaluation's closing descent from the measured grasp stopped there
    from pathlib import Path

    import numpy as np

    from planner import analyze
    from planner.descent import UNKNOWN, Descender, report_descender
    from planner.grippers import EquilateralGripper
    from planner.io import load_contour

    c = load_contour(Path(__file__).parent / "data" / "perceived-random-002-grown.contour.json")
    r = analyze(c, EquilateralGripper(0.12))
    folded = [(k, m) for k, g in enumerate(r.grasps) for m in g.members if abs(m.sigma - 0.0367545) < 1e-6]
    assert len(folded) == 1
    k, m = folded[0]
    assert r.grasps[k].sigma0 < m.sigma and m.index == 0 and m.is_equilibrium
    q = np.array([0.5581574685470789, -0.006208512537266683, -0.8672522071974867, 0.03710627091545924])
    plain = Descender(r.contour, r.gripper, [g.grasp for g in r.grasps]).run(q, {}, record=False)
    assert plain.label == UNKNOWN and plain.status == "minimum" and abs(plain.sigma - m.sigma) < 1e-8
    res = report_descender(r).run(q, {}, record=False)
    assert res.label == k and res.status == "minimum"
