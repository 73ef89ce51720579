"""The pick pipeline end to end (cell.pick, cell.sim.render, scripts/run_cell.py).

Ground-truth cross-checks: the predicted finger centres of the evaluation are compared with the TRUE
object outline (the known shape at its true pose, carried by the measured motion), not only with the
pipeline's own perceived contour. Heavier variations (other shapes, 1 ms steps, friction, the duck,
displacements chosen by planner.target's prediction) are marked slow.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cell.core.config import ConfigError, Outcome, PickConfig, Vibration
from cell.core.frames import planar_apply as _apply
from cell.core.frames import planar_compose as _compose
from cell.core.frames import planar_inverse as _inverse
from cell.pipeline.plan import grasp_angle_tolerance
from cell.sim.runner import run_pick
from planner import shapes
from planner.contour import Contour

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "run_cell.py"
RHO = 0.005


@pytest.fixture(autouse=True)
def _mesh_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path_factory.getbasetemp() / "meshes"))


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CELL_MESH_DIR", str(tmp_path_factory.getbasetemp() / "meshes"))
        return run_pick(PickConfig())


def _true_outline(config: PickConfig, ev) -> Contour:
    """The object's true outline (table frame) at evaluation time: the shape at its configured pose, moved
    by the measured motion (turn about the perceived centroid, then the centroid shift)."""
    con = shapes.by_name(config.object)
    x, y, th = config.object_pose
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    P = con.control_points @ R.T + [x, y]
    c0 = Contour(P).centroid
    dx, dy, dth = ev.object_motion
    R2 = np.array([[math.cos(dth), -math.sin(dth)], [math.sin(dth), math.cos(dth)]])
    return Contour((P - c0) @ R2.T + c0 + [dx, dy])


def _check_predicted_grasp(res, finger_tol_mm=2.0, slip_mm=2.0):
    ev = res.evaluation
    assert res.outcome == Outcome.GRASPED_PREDICTED, res.reason
    assert res.exit_code == 0 and res.success
    assert ev.nearest_grasp == res.plan.grasp_index
    assert all(ev.in_contact[k] for k in range(len(ev.in_contact)) if ev.expected_contacts[k])
    contact = [e for e, c in zip(ev.contact_errors_mm, ev.expected_contacts) if c]
    assert max(contact) < finger_tol_mm, ev.contact_errors_mm
    assert abs(ev.sigma_error_mm) < res.config.sigma_tolerance * 1e3
    assert res.lift.held and res.lift.object_rise > 0.09 and res.lift.slip_mm < slip_mm
    assert "\n" not in res.reason


# ----------------------------------------------------------------------------------------- (1) the demo
def test_default_demo_closes_into_the_predicted_grasp(demo):
    _check_predicted_grasp(demo)
    ev, plan = demo.evaluation, demo.plan
    assert demo.lift.tilt_deg < 3.0
    assert demo.config.object == "pear" and demo.config.params.kind == "equilateral"
    # the target lies inside the cage, fingers clear of the object, and the fingers stalled at sigma_0
    assert plan.sigma0 < plan.sigma_t < (plan.sigma1 if plan.sigma1 else demo.config.params.sigma_max)
    assert plan.clearance > 0
    assert demo.closing.stalled and not demo.closing.closed_on_nothing
    assert demo.closing.sigma_start == pytest.approx(plan.sigma_t, abs=3e-4)
    assert max(ev.finger_errors_mm) < 2.0
    # ground truth: the predicted finger centres sit one finger radius from the TRUE outline (perception
    # error about 0.5 mm), and so do the actual fingers (they touch it)
    truth = _true_outline(demo.config, ev)
    d_pred = truth.signed_distance(ev.predicted_world)[0]
    d_act = truth.signed_distance(ev.fingers_world)[0]
    np.testing.assert_allclose(d_pred, RHO, atol=1e-3)
    np.testing.assert_allclose(d_act, RHO, atol=3e-4)
    # all fingers were in contact with forces below the drive cap
    assert all(ev.in_contact) and max(ev.contact_forces) < 3 * demo.config.closing_force
    assert demo.sim_s > 0 and demo.wall_s > 0 and demo.timings["physics_s"] > 0


def test_result_serialises_to_json(demo):
    d = json.loads(json.dumps(demo.to_dict()))
    assert d["outcome"] == "grasped-predicted"
    assert len(d["evaluation"]["finger_errors_mm"]) == 3
    assert d["plan"]["sigma0"] == pytest.approx(demo.plan.sigma0)
    assert d["config"]["gripper"]["kind"] == "equilateral"
    text = demo.summary()
    assert "grasped-predicted" in text and "sigma error" in text


# ----------------------------------------------------------------------------------------- (2) determinism
def test_same_seed_gives_an_identical_result(demo):
    again = run_pick(PickConfig())
    assert again.to_dict(timings=False) == demo.to_dict(timings=False)


# ----------------------------------------------------------------------------------------- (3) displaced
def test_displaced_object_inside_the_cage_still_ends_in_the_predicted_grasp():
    cfg = PickConfig(displacement=(0.002, -0.001, 0.03), seed=1)
    res = run_pick(cfg)
    _check_predicted_grasp(res, finger_tol_mm=3.0)
    # the object really was moved, and closing the cage pushed it back under the (fixed) gripper
    p0, p1, p2 = (np.array(res.object_poses[k]) for k in ("perception", "displacement", "closing"))
    np.testing.assert_allclose(p1[2] - p0[2], 0.03, atol=1e-6)
    assert np.linalg.norm(p1[:2] - p0[:2]) > 1.5e-3
    assert np.linalg.norm(p2[:2] - p0[:2]) < 0.5 * np.linalg.norm(p1[:2] - p0[:2])
    if res.plan.source == "planner.target":
        assert res.predicted_outcome == "predicted-grasp"


def test_relabelled_copy_of_the_grasp_is_evaluated_with_matching_finger_labels():
    # turned so that the wrist-friendly tcp yaw is another copy (theta + k 2pi/3) of the planner's grasp
    # theta: the physical finger labels then differ from the planner's, and the evaluation must match them
    res = run_pick(PickConfig(object_pose=(0.55, 0.0, 1.9), target="midpoint"))
    d = (res.motion.yaw - res.plan.pose[2] + math.pi) % (2 * math.pi) - math.pi
    assert abs(d) > 1.0 and abs(abs(d) - 2 * math.pi / 3) < 1e-9
    _check_predicted_grasp(res)
    assert max(res.evaluation.finger_errors_mm) < 2.0


def test_vibration_during_approach_and_closing():
    res = run_pick(PickConfig(vibration=Vibration(amplitude=0.001, frequency=6.0, push_force=0.2, push_rate=2.0),
                              target="midpoint", seed=2))
    _check_predicted_grasp(res, finger_tol_mm=3.0)


def test_midpoint_target_rule():
    res = run_pick(PickConfig(target="midpoint"))
    _check_predicted_grasp(res)
    pl = res.plan
    assert pl.source == "midpoint"
    assert pl.sigma_t == pytest.approx(pl.sigma0 + 0.5 * (pl.sigma1 - pl.sigma0))
    assert pl.pose == pytest.approx(pl.grasp.grasp.pose)


# ----------------------------------------------------------------------------------------- (4) parallel jaw
def test_parallel_jaw_gripper():
    """(Needs planner.target: the jaw fingers touch the object at the grasp pose at any opening.)"""
    res = run_pick(PickConfig(gripper="parallel-jaw"))
    assert res.config.params.kind == "parallel-jaw" and res.config.params.c == pytest.approx(0.07)
    # the two fixed jaws and the thumb hold the 0.1 kg prism with some tilt (~10 deg) once it hangs
    _check_predicted_grasp(res, finger_tol_mm=3.0, slip_mm=15.0)
    assert len(res.evaluation.finger_errors_mm) == 3 and res.lift.tilt_deg < 25.0


# ----------------------------------------------------------------------------------------- (5) faults
def test_object_outside_the_camera_view_is_a_perception_failure():
    res = run_pick(PickConfig(object_pose=(0.55, 0.30, 0.0)))
    assert res.outcome == Outcome.PERCEPTION_FAILURE
    assert "no object visible" in res.reason and "\n" not in res.reason
    assert res.exit_code == 2 and res.plan is None and res.evaluation is None


def test_target_outside_the_workspace_is_an_ik_failure():
    # 0.37 m from the base: on the table and in view, but too close for the arm (x >= 0.40 in the workspace)
    res = run_pick(PickConfig(object_pose=(0.37, 0.0, 0.0), camera_center=(0.42, 0.0), target="midpoint"))
    assert res.outcome == Outcome.IK_FAILURE, res.reason
    assert "not reachable" in res.reason and "\n" not in res.reason
    assert res.exit_code == 2 and res.closing is None


def test_object_displaced_under_a_finger_is_finger_on_object():
    res = run_pick(PickConfig(displacement=(0.01, 0.0, 0.0), target="midpoint"))
    assert res.outcome == Outcome.FINGER_ON_OBJECT, res.reason
    assert "finger" in res.reason and res.exit_code == 1


def test_frictionless_lift_loses_a_vertical_walled_prism():
    # the planar cage holds, but frictionless fingers exert no vertical force on vertical walls
    res = run_pick(PickConfig(lift_friction=None, target="midpoint"))
    assert res.evaluation is not None and abs(res.evaluation.sigma_error_mm) < 1.0
    assert res.outcome == Outcome.LOST and not res.lift.held
    assert res.lift.object_rise < 0.01


def test_violent_pushes_are_a_physics_failure():
    res = run_pick(PickConfig(vibration=Vibration(push_force=30.0, push_rate=20.0), target="midpoint"))
    assert res.outcome == Outcome.PHYSICS_FAILURE, res.reason
    assert "\n" not in res.reason


def test_bad_configurations_raise_one_line_errors(tmp_path):
    bad = [dict(object="banana"), dict(gripper="tri"), dict(c=0.05), dict(seed=-1), dict(displacement=(0.5, 0, 0)),
           dict(closing_speed=0.0), dict(object_pose=(0.5, 0.0)), dict(target="best"), dict(finger_friction=-1.0),
           dict(object=str(tmp_path / "missing.contour.json")), dict(vibration={"amplitude": 0.001})]
    for kw in bad:
        with pytest.raises(ConfigError) as exc:
            PickConfig(**kw)
        assert "\n" not in str(exc.value), kw
    with pytest.raises(ConfigError, match="frequency"):
        Vibration(amplitude=0.001, frequency=0.0)


# ----------------------------------------------------------------------------------------- helpers
def test_planar_rigid_motion_helpers():
    rng = np.random.default_rng(0)
    A, B = tuple(rng.normal(size=3)), tuple(rng.normal(size=3))
    pts = rng.normal(size=(5, 2))
    np.testing.assert_allclose(_apply(_compose(A, B), pts), _apply(A, _apply(B, pts)), atol=1e-12)
    np.testing.assert_allclose(_apply(_inverse(A), _apply(A, pts)), pts, atol=1e-12)


def test_angle_tolerance_grows_with_the_sigma_tolerance():
    from cell.core.gripper_params import GripperParams
    from planner import analyze
    from planner.offset import offset_contour

    rep = analyze(offset_contour(shapes.pear(), RHO), GripperParams().planner_gripper())
    g = rep.grasps[0]
    tols = [grasp_angle_tolerance(rep, g, t) for t in (1e-4, 5e-4, 2e-3)]
    assert tols[0] < tols[1] < tols[2]
    # along the F_123 chain sigma grows about quadratically in the rotation: 4x the sigma budget -> ~2x the angle
    assert 1.4 < tols[2] / tols[1] < 2.8


# ----------------------------------------------------------------------------------------- (6) the script
def _script(*args, timeout=300):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout,
                          env=env, cwd=str(ROOT))


@pytest.mark.parametrize("args, needle", [(["--seed", "x"], "--seed"), (["--object", "banana"], "banana"),
                                          (["--displace", "0.1", "0"], "--displace"),
                                          (["--gripper", "two-finger", "--c", "0.05"], "parallel-jaw")])
def test_script_bad_argument_is_one_error_line_and_status_2(args, needle):
    r = _script(*args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], r.stderr


def test_script_unseen_object_is_status_2():
    r = _script("--pose", "0.55", "0.3", "0")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert lines == [lines[0]] and lines[0].startswith("error: perception-failure")


def test_script_default_run_succeeds_and_writes_json_and_images(tmp_path):
    out = tmp_path / "r.json"
    r = _script("--json", str(out), "--images", str(tmp_path / "img"))
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert "outcome: grasped-predicted" in r.stdout and "sigma error" in r.stdout and "wall time" in r.stdout
    d = json.loads(out.read_text())
    assert d["outcome"] == "grasped-predicted"
    for name in ("camera.png", "grasp.png", "final.png", "run.gif"):
        assert (tmp_path / "img" / name).stat().st_size > 1000
    from PIL import Image

    with Image.open(tmp_path / "img" / "run.gif") as im:
        assert im.n_frames > 10


def test_script_grasp_failure_is_status_1():
    r = _script("--displace", "0.01", "0", "0", "--target", "midpoint")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "finger-on-object" in r.stdout and r.stderr == ""


# ----------------------------------------------------------------------------------------- slow variations
@pytest.mark.slow
@pytest.mark.parametrize("name", ["peanut", "rounded-l", "star"])
def test_other_shapes_end_in_the_predicted_grasp(name):
    res = run_pick(PickConfig(object=name))
    _check_predicted_grasp(res, finger_tol_mm=3.0, slip_mm=15.0)


@pytest.mark.slow
def test_one_millisecond_steps_agree():
    res = run_pick(PickConfig(time_step=1e-3))
    _check_predicted_grasp(res)


@pytest.mark.slow
def test_finger_friction_half():
    res = run_pick(PickConfig(finger_friction=0.5))
    _check_predicted_grasp(res)


@pytest.mark.slow
def test_duck_mesh_runs_to_a_clear_outcome():
    """The duck's slab outline has no cage deeper than the persistence threshold (planner.bruteforce agrees,
    BENCHMARKS.md): a plan-failure saying so, or, should perception change, a pick that reaches the lift."""
    res = run_pick(PickConfig(object="duck"))
    assert res.outcome in (Outcome.GRASPED_PREDICTED, Outcome.GRASPED_OTHER, Outcome.LOST,
                           Outcome.PLAN_FAILURE), res.reason
    if res.outcome is Outcome.PLAN_FAILURE:
        assert "cage deeper than" in res.reason and res.plan is None
    else:
        assert res.lift is not None


@pytest.mark.slow
def test_displacements_predicted_inside_the_cage_end_in_the_grasp():
    """Seeded displacements that planner.target predicts to close into the grasp do so in simulation."""
    rng = np.random.default_rng(7)
    done = 0
    for _ in range(12):
        d = (float(rng.uniform(-3e-3, 3e-3)), float(rng.uniform(-3e-3, 3e-3)), float(rng.uniform(-0.1, 0.1)))
        res = run_pick(PickConfig(displacement=d, seed=done))
        if res.predicted_outcome != "predicted-grasp":
            continue
        _check_predicted_grasp(res, finger_tol_mm=4.0)
        done += 1
        if done == 4:
            break
    assert done >= 2
