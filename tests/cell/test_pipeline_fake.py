"""The pick pipeline driven through cell.core.interfaces by a fake cell (cell.fake) that never imports PyBullet."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from planner import shapes
from planner.contour import Contour

ROOT = Path(__file__).resolve().parents[2]
POSE = (0.55, 0.0, 0.4)


def _fake_run(contour: Contour, pose=POSE, on_stage=None, **cfg):
    from cell.core.config import PickConfig
    from cell.fake import FakeCell
    from cell.pipeline.run import run_pipeline

    fc = FakeCell(contour, pose=pose)
    config = PickConfig(object=cfg.pop("object", "pear"), object_pose=pose, depth_noise=0.0, **cfg)
    return fc, run_pipeline(fc.hardware, config, on_stage=on_stage)


def test_pipeline_runs_on_fake_hardware_without_pybullet():
    """A fresh interpreter: the whole pick on the fake cell ends grasped-predicted and pybullet was never
    imported (the pipeline, its interfaces, the planner and the numpy kinematics are PyBullet-free)."""
    code = textwrap.dedent("""
        import json, sys
        from planner import shapes
        from cell.core.config import PickConfig
        from cell.fake import FakeCell
        from cell.pipeline import run_pipeline
        fc = FakeCell(shapes.pear(), pose=(0.55, 0.0, 0.4))
        r = run_pipeline(fc.hardware, PickConfig(object="pear", object_pose=(0.55, 0.0, 0.4), depth_noise=0.0))
        print(json.dumps({"outcome": r.outcome.value, "reason": r.reason, "phases": fc.phases,
                          "pybullet": "pybullet" in sys.modules, "pybullet_data": "pybullet_data" in sys.modules,
                          "executed": len(fc.arm.executed)}))
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    # (pybullet_data, the wheel's model files, holds the arm's URDF: a data path, not the engine)
    assert res["pybullet"] is False
    assert res["outcome"] == "grasped-predicted", res["reason"]
    assert res["phases"] == ["perception", "transfer", "descent", "closing", "grasp-settle", "lift", "hold"]
    assert res["executed"] == 3          # transfer, descent, lift


@pytest.fixture(scope="module")
def pear_run():
    return _fake_run(shapes.pear())


def test_fake_run_measures_the_grasp_the_theory_predicts(pear_run):
    fc, r = pear_run
    assert r.outcome.value == "grasped-predicted", r.reason
    ev = r.evaluation
    # the fake closes exactly as the frictionless theory says: the only errors are the perception's. The pear's
    # grasp lies in a valley of sigma so flat that outline fits of equal quality (0.02-0.1 mm from the camera's
    # outline, which is itself 0.3 mm off the true one) put its minimum 0.6-1.7 mm apart along it, at the same
    # sigma to 0.1 mm: the fingers are held to the cell's 2 mm pose tolerance, sigma to 0.3 mm, and the measured
    # configuration must drain into the planned grasp
    assert max(ev.finger_errors_mm) < 2.0
    assert abs(ev.sigma_error_mm) < 0.3
    assert all(ev.in_contact) and all(np.isfinite(ev.contact_errors_mm)) and max(ev.contact_errors_mm) < 2.0
    # closing from the measured final configuration (gripper pose relative to the object) drains into the grasp
    assert ev.drain_grasp == ev.reference_grasp and ev.drain_opened_mm <= 1.0
    # the trajectories were executed back to back: each starts at the previous one's end (FakeArm checks it)
    tr = fc.arm.executed
    for a, b in zip(tr, tr[1:]):
        np.testing.assert_allclose(a.positions[-1], b.positions[0], atol=1e-12)
    # the tcp ended at the target (x, y) at fingertip height before closing, and the lift raised the object
    assert r.lift.held and abs(r.lift.object_rise - r.config.lift_height) < 1e-6
    assert fc.gripper.moves[0][0] == pytest.approx(r.plan.sigma_t)
    assert fc.gripper.moves[1][0] == pytest.approx(fc.params.sigma_lower)


def test_fake_and_pybullet_perception_give_the_same_plan(pear_run):
    """Same object, same camera: the plan from the fake's ray-cast image and from PyBullet's rendering
    agree (target within 1 mm / 1 deg, same grasp)."""
    from cell.core.config import PickConfig
    from cell.pipeline.plan import perceive_object, plan_pick
    from cell.sim.cell import build_cell

    _, r = pear_run
    cfg = PickConfig(object="pear", object_pose=POSE, depth_noise=0.0)
    cell = build_cell(cfg)
    try:
        st = perceive_object(cell.hardware, cfg)
        plan = plan_pick(st, cell.params, cfg)
    finally:
        cell.close()
    assert plan.grasp_index == r.plan.grasp_index
    assert np.hypot(plan.pose[0] - r.plan.pose[0], plan.pose[1] - r.plan.pose[1]) < 1e-3
    assert abs(plan.pose[2] - r.plan.pose[2]) < np.radians(1.0)
    assert abs(plan.sigma_t - r.plan.sigma_t) < 1e-3


def test_a_device_fault_becomes_the_outcome():
    """The object moved 3 cm after planning: the fake's finger lands on it during the descent."""
    def shove(name, run):
        if name == "planned":
            x, y, th = run.hw.truth.pose
            run.hw.truth.pose = (x + 0.03, y, th)

    fc, r = _fake_run(shapes.pear(), on_stage=shove)
    assert r.outcome.value == "finger-on-object"
    assert "landed on the object" in r.reason
    assert fc.phases[-1] == "descent"


def test_an_object_too_large_is_a_plan_failure():
    # grown by the 5 mm fingers: sigma_0 = 4 a b^2 / (3 b^2 + a^2) = 137 mm > sigma_max = 120 mm
    big = shapes.ellipse(24, 0.15, 0.12)
    _, r = _fake_run(big, object="ellipse")
    assert r.outcome.value == "plan-failure"
    assert r.plan is None and "too large" in r.reason


def test_cell_hardware_rejects_an_incomplete_device():
    from cell.core.interfaces import CellHardware
    from cell.fake import FakeCell

    fc = FakeCell(shapes.pear())

    class NoCapture:
        calibration = fc.camera.calibration

    with pytest.raises(TypeError, match="camera does not implement cell.core.interfaces.Camera"):
        CellHardware(NoCapture(), fc.arm, fc.gripper, fc.clock)
    hw = CellHardware(fc.camera, fc.arm, fc.gripper, fc.clock)
    with pytest.raises(ValueError, match="unknown phase"):
        hw.phase("dance")


def test_a_force_limit_beyond_the_gripper_is_refused_before_anything_moves():
    from cell.core.config import PickConfig
    from cell.fake import FakeCell
    from cell.pipeline.run import run_pipeline

    fc = FakeCell(shapes.pear())
    r = run_pipeline(fc.hardware, PickConfig(force_limit=150.0, depth_noise=0.0))
    assert r.outcome.value == "error"
    assert r.reason == "bad configuration: force_limit 150 N exceeds the gripper's maximum 100 N"
    assert fc.phases == [] and fc.arm.executed == []


def test_the_valley_rule_follows_the_planner_descent(pear_run):
    """The measured configuration is judged by where frictionless closing from it ends (cell.pipeline._drain_of):
    the planned grasp's own pose drains into it, a pose shifted 2 mm along x (inside its cage: pear tolerance is
    larger) too, and a gripper far away from the object closes to the outside."""
    from cell.pipeline.evaluate import _drain_of
    _, r = pear_run
    rep, k = r.plan.report, r.plan.grasp_index
    g = rep.grasps[k]
    x, y, th = g.grasp.pose
    assert _drain_of(rep, (x, y, th), g.sigma0)[0] == k
    assert _drain_of(rep, (x + 0.5 * r.plan.tolerance, y, th), g.sigma0 + 1e-3)[0] in r.plan.accepted
    assert _drain_of(rep, (x + 0.5, y, th), g.sigma0)[0] == -1


def test_the_closing_is_judged_before_the_lift():
    """classify fails a pick whose lift slipped; closing_outcome judges where the closing ended (what a caging
    prediction is about): the predicted grasp, unless the fingers closed on nothing or ended off it."""
    from types import SimpleNamespace

    from cell.core.config import Outcome, PickConfig
    from cell.pipeline.evaluate import classify, closing_outcome

    plan = SimpleNamespace(grasp_index=2, accepted={2})
    ev = SimpleNamespace(tilt_deg=0.0, nearest_grasp=2, nearest_distance_mm=0.3, sigma_error_mm=0.2, position_error_mm=0.5,
                         angle_error_deg=0.4, angle_tolerance_deg=2.0, drain_grasp=2, finger_errors_mm=(0.3, 0.2, 0.1),
                         expected_contacts=(True, True, True), in_contact=(True, True, True),
                         contact_errors_mm=(0.3, 0.2, 0.1))
    closing = SimpleNamespace(closed_on_nothing=False)
    slipped = SimpleNamespace(held=False, object_rise=0.0, tcp_rise=0.1, fingers_in_contact=0)
    held = SimpleNamespace(held=True, object_rise=0.1, tcp_rise=0.1, fingers_in_contact=3)
    cfg = PickConfig()
    assert classify(plan, ev, slipped, closing, cfg)[0] is Outcome.LOST
    out, reason = closing_outcome(plan, ev, closing, cfg)
    assert out is Outcome.GRASPED_PREDICTED and "lift" not in reason
    out, reason = classify(plan, ev, held, closing, cfg)
    assert out is Outcome.GRASPED_PREDICTED and reason.endswith("lift held")
    assert closing_outcome(plan, ev, SimpleNamespace(closed_on_nothing=True), cfg)[0] is Outcome.LOST
    other = SimpleNamespace(**{**vars(ev), "sigma_error_mm": 2.5, "contact_errors_mm": (2.4, 0.2, 1.3),
                               "drain_grasp": 5})
    assert closing_outcome(plan, other, closing, cfg)[0] is Outcome.GRASPED_OTHER
    assert classify(plan, other, slipped, closing, cfg)[0] is Outcome.LOST


def test_fingers_stopped_above_sigma_0_in_the_grasps_valley_hold_the_predicted_grasp():
    """closing_outcome: a sigma more than its tolerance above sigma_0 is the predicted grasp when frictionless
    closing from the measured configuration ends in it (friction stopped the fingers on the valley's slope);
    not when it drains elsewhere or nowhere, and never below sigma_0 (a descent cannot end above its start).
    Measured case: random-455 in the parallel jaw, stopped 1.39 mm above sigma_0, drains into the planned grasp."""
    from types import SimpleNamespace

    from cell.core.config import Outcome, PickConfig
    from cell.pipeline.evaluate import closing_outcome

    plan = SimpleNamespace(grasp_index=1, accepted={1, 4})
    ev = SimpleNamespace(tilt_deg=0.0, nearest_grasp=1, nearest_distance_mm=1.6, sigma_error_mm=1.39, position_error_mm=1.30,
                         angle_error_deg=0.54, angle_tolerance_deg=1.0, drain_grasp=1, finger_errors_mm=(1.6, 0.9, 0.4),
                         expected_contacts=(True, True, True), in_contact=(True, True, True),
                         contact_errors_mm=(1.5, 0.8, 1.2))
    closing, cfg = SimpleNamespace(closed_on_nothing=False), PickConfig()
    out, reason = closing_outcome(plan, ev, closing, cfg)
    assert out is Outcome.GRASPED_PREDICTED and "in its valley (closing from the measured configuration ends in " \
        "grasp 1)" in reason and "sigma +1.39 mm" in reason
    assert closing_outcome(plan, SimpleNamespace(**{**vars(ev), "drain_grasp": 4}), closing, cfg)[0] \
        is Outcome.GRASPED_PREDICTED                       # an accepted grasp of the same cage
    for change in ({"drain_grasp": 0}, {"drain_grasp": -1}, {"drain_grasp": -2}, {"sigma_error_mm": -1.39}):
        out, reason = closing_outcome(plan, SimpleNamespace(**{**vars(ev), **change}), closing, cfg)
        assert out is Outcome.GRASPED_OTHER and "off sigma_0" in reason, change
    # a part the closing tipped over (random_urdfs/065: 54 deg, sigma 9.23 mm below sigma_0) says so
    out, reason = closing_outcome(plan, SimpleNamespace(**{**vars(ev), "sigma_error_mm": -9.23, "tilt_deg": 54.3}),
                                  closing, cfg)
    assert out is Outcome.GRASPED_OTHER and reason.endswith("; the closing tipped the part 54 deg out of its resting pose")
    assert "tipped" not in closing_outcome(plan, SimpleNamespace(**{**vars(ev), "tilt_deg": 54.3}), closing, cfg)[1]


def test_the_drain_moves_a_parallel_jaw_off_the_outline_when_opening_cannot():
    """_drain_of: the parallel jaw's finger pair does not move with sigma, so when perception error leaves it a
    fraction of a millimetre inside the perceived outline, opening clears nothing (random-762: finger 0 0.16 mm
    inside at every opening, drain unknown). The drain then starts from the nearest free configuration: a
    grasp's pose pushed 0.3 mm into the part drains into that grasp, moved about 0.3 mm; pushed 5 mm in, it
    is not judged (unknown)."""
    from cell.pipeline.evaluate import _drain_of
    from planner import analyze
    from planner.grippers import ParallelJawGripper

    rep = analyze(shapes.pear(), ParallelJawGripper(0.04, 0.15))
    k = next(i for i, g in enumerate(rep.grasps) if g.certified and 0 in g.grasp.contacts_dict())
    g = rep.grasps[k]
    pose = np.asarray(g.grasp.pose, float)
    n = rep.contour.normal(np.array([g.grasp.contacts_dict()[0]]))[0]
    for push, label in ((3e-4, k), (5e-3, -2)):
        shifted = (pose[0] - push * n[0], pose[1] - push * n[1], pose[2])
        gaps = rep.contour.signed_distance(rep.gripper.fingers(np.asarray(shifted), g.sigma0 + 2e-3))[0]
        assert gaps[0] < 0                                    # opening the thumb does not clear finger 0
        got, moved = _drain_of(rep, shifted, g.sigma0)
        assert got == label
        if label == k:
            assert 0.25 < moved < 0.35


def test_a_pinch_on_its_own_contacts_is_the_predicted_grasp_whatever_its_sigma():
    """closing_outcome: sigma beyond its tolerance is another grasp unless the part sits on the predicted grasp's
    own contacts (every predicted contact touching within the tolerance, no other finger touching). Measured case:
    blob-1 in the parallel jaw, a pinch between finger 2 and the thumb, closed 2.72 mm below sigma_0 with its
    contacts 0.27 and 0.33 mm from the prediction (the thumb lies nearly on the fingers' line there)."""
    from types import SimpleNamespace

    from cell.core.config import Outcome, PickConfig
    from cell.pipeline.evaluate import closing_outcome, same_contacts

    plan = SimpleNamespace(grasp_index=0, accepted={0})
    pinch = SimpleNamespace(tilt_deg=0.0, nearest_grasp=0, nearest_distance_mm=4.2, sigma_error_mm=-2.72, position_error_mm=1.96,
                            angle_error_deg=-3.7, angle_tolerance_deg=4.4, drain_grasp=0,
                            finger_errors_mm=(4.22, 0.32, 0.76), expected_contacts=(False, True, True),
                            in_contact=(False, True, True), contact_errors_mm=(float("nan"), 0.27, 0.33))
    closing, cfg = SimpleNamespace(closed_on_nothing=False), PickConfig()
    out, reason = closing_outcome(plan, pinch, closing, cfg)
    assert out is Outcome.GRASPED_PREDICTED and "every predicted contact holds within 0.33 mm" in reason
    assert same_contacts(pinch, 1.0) == 0.33
    for change in ({"in_contact": (True, True, True)},                         # a third finger touches
                   {"in_contact": (False, True, False)},                       # a predicted contact is lost
                   {"contact_errors_mm": (float("nan"), 0.27, 1.2)},           # one beyond the tolerance
                   {"expected_contacts": (False, False, True), "in_contact": (False, False, True)}):   # one contact
        moved = SimpleNamespace(**{**vars(pinch), **change})
        assert same_contacts(moved, 1.0) is None
        assert closing_outcome(plan, moved, closing, cfg)[0] is Outcome.GRASPED_OTHER


def test_fingers_at_the_stroke_limit_closed_on_nothing_only_when_they_touch_nothing():
    """close_gripper: reaching the stroke's lower limit is 'closed on nothing' (the part escaped) only when no
    finger touches the part there; a pinch of a waist that ends at the limit holds the part (blob-1, parallel
    jaw: sigma_0 2.7 mm above the limit, lifted 100 mm) and is judged as a grasp."""
    from types import SimpleNamespace

    from cell.core.config import PickConfig
    from cell.pipeline.execute import close_gripper

    class Gripper:
        sigma_lower = 0.0001

        def __init__(self, touching):
            self.s, self.touching = 0.02, touching

        def move(self, sigma, speed, force):
            self.target, self.speed = sigma, speed

        def sigma(self):
            return self.s

        def contacts(self):
            return [object()] if self.touching else []

    for touching in (False, True):
        g = Gripper(touching)
        clock = SimpleNamespace(period=0.01, wait=lambda s: None)

        def tick(g=g):
            g.s = max(g.target, g.s - g.speed * 0.01)

        clock.tick = tick
        hw = SimpleNamespace(phase=lambda name: None, gripper=g, clock=clock)
        log = close_gripper(hw, PickConfig())
        assert log.sigma_end <= g.sigma_lower + 2e-4
        assert log.closed_on_nothing is (not touching)
