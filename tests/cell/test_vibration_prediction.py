"""Prediction under vibration and pushes: the displacement envelope (cell.sim.disturbance) and the experiment's
envelope prediction (cell.experiments.predict.predict_outcome)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from cell.core.config import Vibration
from cell.sim.disturbance import (
    ENVELOPE_CLEARANCE,
    G,
    envelope,
    poisson_quantile,
    push_excursion,
    set_offsets,
    shake_excursion,
    sim_table_gain,
)

MU, MASS = 0.4, 0.1


# ----------------------------------------------------------------------------------------------- envelope
@pytest.mark.parametrize("vib", [None, {}, Vibration(), {"amplitude": 0.0, "frequency": 5.0},
                                 {"push_force": 1.0, "push_rate": 0.0}, {"push_force": 0.0, "push_rate": 3.0}])
def test_no_disturbance_is_a_zero_envelope(vib):
    env = envelope(vib, table_friction=MU, mass=MASS)
    assert env.zero and env.radius == 0.0 and env.direction_source == "none"
    assert np.array_equal(env.offsets(1e-4), np.zeros((1, 2)))


def test_a_push_friction_holds_moves_nothing():
    # F <= mu m g: static friction holds the object
    env = envelope({"push_force": 0.99 * MU * MASS * G, "push_rate": 5.0}, table_friction=MU, mass=MASS)
    assert env.zero and env.n_pushes > 0


def test_a_sticking_shake_moves_the_object_by_the_tables_travel():
    A, f = 0.002, 5.0            # A w^2 = 0.5 mu g: the object rides the table
    lo, hi, A_q = shake_excursion(A, f, MU)
    g = sim_table_gain(f)
    assert A_q == pytest.approx(A)
    assert -lo == pytest.approx(g * A, rel=0.01) and hi == pytest.approx(g * A, rel=0.01)
    env = envelope({"amplitude": A, "frequency": f}, table_friction=MU, mass=MASS, table_gain=1.0)
    assert not env.sliding and env.radius == pytest.approx(A, rel=0.01)


def test_the_shake_axis_comes_from_the_config_else_from_the_cell():
    v = {"amplitude": 0.002, "frequency": 5.0}
    assert envelope(v, table_friction=MU, mass=MASS).direction_source == "unknown"
    e = envelope(v, table_friction=MU, mass=MASS, direction=1.0)
    assert (e.direction_source, e.direction) == ("cell", 1.0)
    e = envelope({**v, "direction": 0.5}, table_friction=MU, mass=MASS, direction=1.0)
    assert (e.direction_source, e.direction) == ("config", 0.5)


@pytest.mark.parametrize("f", [3.0, 5.0, 10.0])
def test_the_shake_envelope_is_monotone_in_the_amplitude(f):
    amps = [0.0, 2e-4, 5e-4, 0.001, 0.0015, 0.002, 0.003, 0.004, 0.005, 0.006]
    los, his = zip(*[shake_excursion(a, f, MU)[:2] for a in amps])
    assert all(b <= a + 1e-15 for a, b in zip(los, los[1:]))
    assert all(b >= a - 1e-15 for a, b in zip(his, his[1:]))
    radii = [envelope({"amplitude": a, "frequency": f}, table_friction=MU, mass=MASS).radius for a in amps]
    assert radii[0] == 0.0 and all(b >= a for a, b in zip(radii, radii[1:]))
    assert all(r >= a for r, a in zip(radii, amps))          # never less than the commanded travel


def test_the_push_bound_grows_with_force_rate_and_duration_and_shrinks_with_mass_and_friction():
    base = dict(force=0.5, rate=2.0, duration=0.05, mass=MASS, friction=MU)

    def r(**kw):
        a = {**base, **kw}
        return push_excursion(a["force"], a["rate"], a["duration"], a["mass"], a["friction"])[0]

    r0 = r()
    assert r0 > 0
    assert r(force=1.0) > r0 and r(rate=5.0) >= r0 and r(duration=0.1) > r0
    assert r(mass=0.2) < r0 and r(friction=0.6) < r0
    # per push: 1/2 a tau^2 + (a tau)^2 / (2 mu g), a = F / m - mu g (tau in whole 1/240 s steps)
    tau = round(0.05 * 240) / 240
    a = 0.5 / MASS - MU * G
    _, n, each = push_excursion(0.5, 2.0, 0.05, MASS, MU)
    assert each == pytest.approx(0.5 * a * tau ** 2 + (a * tau) ** 2 / (2 * MU * G))
    assert n == poisson_quantile(2.0 * 3.0, 0.999) and r0 == pytest.approx(n * each)


def test_a_shake_leaves_less_friction_for_the_pushes():
    v = {"push_force": 0.5, "push_rate": 2.0}
    still = envelope(v, table_friction=MU, mass=MASS)
    shaken = envelope({**v, "amplitude": 0.001, "frequency": 5.0}, table_friction=MU, mass=MASS)
    assert shaken.push > still.push


def test_poisson_quantile():
    assert poisson_quantile(0.0, 0.999) == 0
    assert poisson_quantile(1.0, 0.5) == 1
    assert poisson_quantile(6.0, 0.999) == 15


def _keys(offs, h):
    return {tuple(np.round(o / h).astype(int)) for o in offs}


def test_envelope_covers_are_nested_as_the_envelope_grows():
    h = 1e-4
    for direction in (None, 0.3):
        prev = set()
        for lo, hi, rad in [(0, 0, 0), (-5e-4, 5e-4, 0), (-5e-4, 8e-4, 0), (-1e-3, 1e-3, 0), (-1e-3, 1e-3, 3e-4),
                            (-1.5e-3, 1.2e-3, 5e-4)]:
            if direction is None:
                lo = hi = 0.0
            cur = _keys(set_offsets(direction, lo, hi, rad, h), h)
            assert prev <= cur
            prev = cur
    # every point of the set is within half a lattice diagonal of a sample
    offs = set_offsets(0.3, -1e-3, 2e-3, 4e-4, h)
    u = np.array([math.cos(0.3), math.sin(0.3)])
    rng = np.random.default_rng(0)
    for _ in range(200):
        p = rng.uniform(-1e-3, 2e-3) * u + 4e-4 * math.sqrt(rng.uniform()) * np.array(
            [math.cos(t := rng.uniform(0, 2 * math.pi)), math.sin(t)])
        assert np.min(np.linalg.norm(offs - p, axis=1)) <= h / math.sqrt(2) + 1e-12


# ----------------------------------------------------------------------------------------------- prediction
@pytest.fixture(scope="module")
def pear_plans():
    """A caging plan of the pear (planner only, no cell) in the shape cell.experiments.predict.predict_outcome reads."""
    from cell.core.resources import data_dir
    from planner import analyze, gripper_from_dict, load_contour
    from planner.target import plan_target

    report = analyze(load_contour(data_dir() / "contours" / "pear.contour.json"),
                     gripper_from_dict({"type": "equilateral", "sigma_max": 0.12}))
    k = report.ranked(1e-3)[0]
    plan = plan_target(report, k)
    g = report.grasps[k]
    target = SimpleNamespace(report=report, grasp_index=k, pose=plan.pose, sigma_t=plan.sigma_t,
                             sigma1=g.sigma1, external=plan)
    return SimpleNamespace(targets={"caging": target}, caging=target, direct_slices=None,
                           sigma_tolerance=1e-3, min_contact_wall=3e-3, perception=None), plan


def _shake(A, direction=None):
    return envelope({"amplitude": A, "frequency": 5.0}, table_friction=MU, mass=MASS, direction=direction)


def test_zero_envelope_leaves_the_old_prediction_unchanged(pear_plans):
    from cell.experiments.predict import predict_outcome
    from planner.target import OUTCOME_NAMES, predict

    plans, plan = pear_plans
    t = plan.tolerance
    for d in [(0, 0, 0), (0.5 * t, 0, 0), (0, -t, 0), (1.5 * t, 0.5 * t, 0), (0, 0, 0.3 * t / plan.char_length)]:
        old = predict_outcome(plans, "caging", d)
        for env in (None, envelope({}, table_friction=MU, mass=MASS), _shake(0.0, 1.0)):
            assert predict_outcome(plans, "caging", d, env) == old
        assert old["disturbance_model"] == "none" and old["envelope"] is None and not old["uncertain"]
        assert old["predicted"] == old["predicted_nominal"]
        # the cage slice's answer with the predictions' finger margin (a finger closer lands on the part)
        contour = plans.caging.report.contour
        assert old["predicted"] == OUTCOME_NAMES[int(predict(plan, [d], contour, ENVELOPE_CLEARANCE)[0])]
        if old["target_clearance_mm"] <= ENVELOPE_CLEARANCE * 1e3:
            assert old["predicted"] == "finger-on-object"
        elif np.linalg.norm([d[0], d[1], d[2] * plan.char_length]) < t:
            assert old["predicted"] == "predicted-grasp"      # inside the tolerance (which counts the margin)


def test_a_larger_amplitude_never_predicts_success_where_a_smaller_one_does_not(pear_plans):
    from cell.experiments.predict import predict_outcome

    plans, plan = pear_plans
    t = plan.tolerance
    amps = [0.0, 0.001, 0.002, 0.003, 0.004]
    for a_dir in np.linspace(0, 2 * math.pi, 3, endpoint=False):
        for m in (0.0, 0.7):
            d = (m * t * math.cos(a_dir), m * t * math.sin(a_dir), 0.0)
            for axis in (None, 0.7):
                preds = [predict_outcome(plans, "caging", d, _shake(A, axis)) for A in amps]
                ok = [p["predicted"] == "predicted-grasp" for p in preds]
                assert all(not (b and not a) for a, b in zip(ok, ok[1:])), (d, axis, ok)
                fr = [p["success_fraction_any_direction"] for p in preds[1:]]
                assert all(b <= a + 1e-12 for a, b in zip(fr, fr[1:])), (d, axis, fr)


def test_the_envelope_prediction_is_the_set_test_on_the_cage_slice(pear_plans):
    from cell.experiments.predict import predict_outcome
    from planner.target import predict

    plans, plan = pear_plans
    # a shake far inside the cage: success, guaranteed; a shake beyond the finger clearance along the
    # axis of a finger: a finger meets the object
    small = predict_outcome(plans, "caging", (0, 0, 0), _shake(0.2 * plan.tolerance_xy, 0.0))
    assert small["predicted"] == "predicted-grasp" and small["guaranteed"] and small["disturbance_model"] == "envelope"
    assert small["envelope"]["direction_source"] == "cell" and small["envelope"]["samples"] >= 3
    big = predict_outcome(plans, "caging", (0, 0, 0), _shake(0.03))
    assert big["predicted"] == "finger-on-object" and big["predicted_any_direction"] == "finger-on-object"
    assert big["success_fraction_any_direction"] == 0.0 and not big["guaranteed"]
    # straddling: some axes succeed, others do not -> uncertain; the any-axis prediction is not success
    env = _shake(1.1 * plan.tolerance_xy)
    p = predict_outcome(plans, "caging", (0, 0, 0), env)
    fr = p["success_fraction_any_direction"]
    if 0 < fr < 1:
        assert p["envelope"]["axes_disagree"] and p["predicted_any_direction"] != "predicted-grasp"
    # a known axis: the slice lookups along its segment, every finger the planner's margin clear
    from cell.experiments.predict import ENVELOPE_CLEARANCE, envelope_step
    from planner.target import displaced_gripper_poses

    report = plans.caging.report
    for frac in (0.3, 0.6, 0.9):
        env = _shake(frac * plan.tolerance_xy, 0.4)
        offs = env.offsets(envelope_step(plans, "caging"))
        D = np.c_[offs, np.zeros(len(offs))]
        poses = displaced_gripper_poses(plan.pose, D, tuple(report.contour.centroid))
        clr = report.contour.signed_distance(report.gripper.fingers(poses, plan.sigma_t))[0].min(axis=-1)
        ok = bool((predict(plan, D) == 0).all() and (clr > ENVELOPE_CLEARANCE).all())
        p = predict_outcome(plans, "caging", (0, 0, 0), env)
        assert (p["predicted"] == "predicted-grasp") == ok, frac
        assert p["envelope"]["min_clearance_mm"] == pytest.approx(clr.min() * 1e3)
        assert p["envelope"]["samples"] == len(offs)


def test_the_outline_error_makes_predictions_uncertain_where_it_can_change_them(pear_plans):
    """A prediction is uncertain exactly where the perceived outline's error bound e can change it: a finger
    within e of the outline, or another outcome for a displacement within e; never with e = 0; and a larger
    error never makes an uncertain prediction certain."""
    from cell.experiments.predict import _envelope_prediction, predict_outcome
    from cell.sim.disturbance import Envelope
    from planner.target import OUTCOME_NAMES

    plans, plan = pear_plans
    t = plan.tolerance
    codes = {v: k for k, v in OUTCOME_NAMES.items()}
    seen = set()
    for m in np.linspace(0.0, 3.0, 13):
        for a in (0.0, 2.0):
            d = (m * t * math.cos(a), m * t * math.sin(a), 0.0)
            base = predict_outcome(plans, "caging", d)
            assert not base["uncertain"] and base["uncertain_reasons"] == []
            prev = False
            for eps in (2e-4, 5e-4, 1e-3):
                p = predict_outcome(plans, "caging", d, outline_error=eps)
                assert p["predicted"] == base["predicted"]           # the error flags, it never changes the answer
                c = p["target_clearance_mm"] * 1e-3
                grown = _envelope_prediction(plans, "caging", d, Envelope(push=eps), "cage-slice", margin=0.0)["code"]
                expect = (-eps < c < eps) or grown != codes[p["predicted"]]
                assert p["uncertain"] == expect == bool(p["uncertain_reasons"]), (d, eps, p)
                assert p["outline_error_mm"] == pytest.approx(eps * 1e3)
                assert p["uncertain"] or not prev, (d, eps)          # monotone in the error
                prev = p["uncertain"]
                seen.add((p["predicted"], p["uncertain"]))
    # the sweep meets certain successes, uncertain ones at the cage's edge and certain finger landings
    assert ("predicted-grasp", False) in seen and ("predicted-grasp", True) in seen
    assert ("finger-on-object", False) in seen


def test_a_single_picks_envelope_prediction_is_the_experiments(pear_plans):
    """cell.sim.disturbance.caging_outcome (what run_pick reports under vibration) gives the experiment's caging
    prediction for the same displacement and envelope (a known shake axis), and the cage slice's own answer
    for a zero envelope."""
    from cell.experiments.predict import predict_outcome
    from cell.sim.disturbance import caging_outcome
    from planner.target import OUTCOME_NAMES, predict

    plans, plan = pear_plans
    report = plans.caging.report
    t = plan.tolerance
    for d in [(0, 0, 0), (0.6 * t, 0, 0), (0, -0.9 * t, 0), (1.5 * t, 0, 0)]:
        zero = caging_outcome(plan, report.contour, report.gripper, d, None)
        assert zero["outcome"] == OUTCOME_NAMES[int(predict(plan, [d])[0])] and zero["envelope"] is None
        for frac, axis in ((0.3, 0.4), (0.8, 1.9), (2.5, 0.0)):
            env = _shake(frac * plan.tolerance_xy, axis)
            one = caging_outcome(plan, report.contour, report.gripper, d, env)
            exp = predict_outcome(plans, "caging", d, env)
            assert one["outcome"] == exp["predicted"], (d, frac, axis)
            assert one["samples"] == exp["envelope"]["samples"]
            assert one["min_clearance_mm"] == pytest.approx(exp["envelope"]["min_clearance_mm"])


def test_a_single_picks_certainty_is_the_experiments(pear_plans):
    """cell.sim.disturbance.caging_certainty (what run_pick reports) flags the same predictions uncertain, for the
    same reasons, as the experiment's caging prediction with the same outline error: with and without an
    envelope, across the cage's edge."""
    from cell.experiments.predict import predict_outcome
    from cell.sim.disturbance import caging_certainty

    plans, plan = pear_plans
    report = plans.caging.report
    t = plan.tolerance
    flags = set()
    for m in (0.0, 0.6, 0.9, 1.0, 1.1, 1.5):
        d = (m * t, 0.0, 0.0)
        for env in (None, _shake(0.3 * plan.tolerance_xy, 0.4)):
            for eps in (0.0, 4e-4, 8e-4):
                one = caging_certainty(plan, report.contour, report.gripper, d, env, eps)
                exp = predict_outcome(plans, "caging", d, env, outline_error=eps)
                assert (one["uncertain"], one["uncertain_reasons"]) == (exp["uncertain"], exp["uncertain_reasons"])
                assert one["outline_error_mm"] == pytest.approx(eps * 1e3)
                flags.add(one["uncertain"])
    assert flags == {False, True}


# ----------------------------------------------------------------------------------------------- end to end
def test_trials_record_what_the_prediction_assumed():
    """Two cell trials (pear, caging, seed 0): no vibration keeps the displacement-only prediction; a 4 mm
    shake at 5 Hz is predicted from its envelope (the cell's axis) and the record says so."""
    from cell.experiments.spec import TrialSpec
    from cell.experiments.trial import run_trial

    pick = {"object_pose": [0.55, 0.0, 0.4], "table_friction": 0.4}
    still = run_trial(TrialSpec(strategy="caging", seed=0, pick=pick))
    shaken = run_trial(TrialSpec(strategy="caging", seed=0, vibration={"amplitude": 0.004, "frequency": 5.0},
                                 pick=pick))
    for r in (still, shaken):
        assert r["error"] is None, r.get("traceback")
    p0, p1 = still["prediction"], shaken["prediction"]
    assert p0["disturbance_model"] == "none" and p0["predicted"] == p0["predicted_nominal"]
    assert p1["disturbance_model"] == "envelope"
    e = p1["envelope"]
    assert e["direction_source"] == "cell" and e["radius_mm"] > 4.0 and e["table_friction"] == 0.4
    assert e["object_mass_kg"] == pytest.approx(0.1)
    assert p1["predicted_nominal"] == p0["predicted_nominal"] == "predicted-grasp"
    assert p1["predicted"] in ("predicted-grasp", "finger-on-object")
    assert isinstance(p1["uncertain"], bool) and 0.0 <= p1["success_fraction_any_direction"] <= 1.0
