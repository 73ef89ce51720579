"""Scenario files (cell.bench.scenario): loading, the mapping onto PickConfig, strict one-line validation errors,
the expectation logic on constructed results, and run_cell.py --scenario (bad file, excluded options, a
quick real run with a recorded log). The shipped suite itself runs in test_scenario_suite.py."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cell.bench.commissioning import CHECK_NAMES, Check
from cell.bench.scenario import (
    SECTIONS,
    Expectation,
    Scenario,
    ScenarioError,
    check_expectation,
    discover,
    load_scenario,
    parse_scenario,
    run_scenario,
)
from cell.core.camera import CameraCalibration
from cell.core.config import CAMERA_MOUNT_BASE, CellLayout, Outcome, PickConfig
from planner import shapes
from planner.io import save_contour
from tests.cell.scenario_files import PEAR
from tests.cell.scenario_files import write_scenario as _write

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
SCRIPT = ROOT / "scripts" / "run_cell.py"



@pytest.fixture(autouse=True)
def _mesh_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path_factory.getbasetemp() / "meshes"))


# ----------------------------------------------------------------------------------------- shipped files
SHIPPED = discover(SCENARIOS)


def test_the_suite_is_shipped():
    names = [p.stem for p in SHIPPED]
    assert len(SHIPPED) >= 7 and names == sorted(names)
    assert all(p.suffix == ".toml" for p in SHIPPED)


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_file_loads(path):
    s = load_scenario(path)
    assert isinstance(s, Scenario) and isinstance(s.config, PickConfig) and s.path == path
    assert s.name and s.description
    assert set(s.expect.outcomes) <= {o.value for o in Outcome}
    assert s.config.layout.table_contains(s.config.object_pose[:2])
    assert len(s.object_names) == 1 + len(s.config.extra_objects)


def test_shipped_names_are_unique():
    names = [load_scenario(p).name for p in SHIPPED]
    assert len(set(names)) == len(names)


def test_shipped_must_fail_scenario_expects_the_cause():
    s = load_scenario(SCENARIOS / "too_large.toml")
    assert s.expect.outcomes == ("plan-failure",) and "too large" in s.expect.reason
    assert Path(s.config.object).is_file() and Path(s.config.object).parent == SCENARIOS / "parts"
    assert not s.expect.expects_grasp


# ----------------------------------------------------------------------------------------- mapping
def test_full_mapping_and_degrees_to_radians(tmp_path):
    s = load_scenario(_write(tmp_path, """
        [scenario]
        name = "full"
        description = "every section"
        [cell]
        robot_base = [0.05, -0.1, 0.01, 30.0]
        [table]
        centre = [0.6, -0.05]
        size = [0.7, 1.0]
        thickness = 0.04
        friction = 0.55
        [camera]
        center = [0.58, -0.02]
        distance = 0.8
        depth_noise = 0.001
        [camera_mount]
        position = [1.0, -0.05]
        yaw_deg = 90.0
        height = 0.9
        bar_length = 0.35
        [gripper]
        kind = "parallel-jaw"
        c = 0.06
        sigma_max = 0.14
        finger_radius = 0.006
        finger_length = 0.07
        [[objects]]
        shape = "pear"
        pose = [0.55, 0.0, 90.0]
        height = 0.025
        mass = 0.12
        [disturbance]
        displacement = [0.001, -0.002, -45.0]
        [disturbance.vibration]
        amplitude = 0.001
        frequency = 8.0
        direction_deg = 180.0
        push_force = 0.5
        push_rate = 1.0
        [job]
        strategy = "midpoint"
        seed = 7
        closing_speed = 0.02
        force_limit = 15.0
        finger_friction = 0.1
        lift_friction = 0.9
        lift_height = 0.08
        hover_height = 0.04
        fingertip_height = 0.006
        sigma_tolerance = 0.0015
        position_tolerance = 0.003
        object_margin = 0.001
        time_step = 0.002
        solver_iterations = 60
        [expect]
        outcome = ["grasped-predicted", "grasped-other"]
        reason = "closed"
        max_finger_error_mm = 2.0
        max_sigma_error_mm = 0.5
        max_cycle_time_s = 9.0
        checks = ["no-collision", "lift-held"]
        allowed_contacts = ["gripper-table"]
        min_lift_ratio = 0.7
        """))
    c = s.config
    assert s.name == "full" and s.description == "every section"
    lay = c.layout
    assert lay.robot_base == pytest.approx((0.05, -0.1, 0.01, math.pi / 6))
    assert lay.table_centre == (0.6, -0.05) and lay.table_size == (0.7, 1.0) and lay.table_thickness == 0.04
    assert lay.camera_mount == pytest.approx((1.0, -0.05, math.pi / 2))
    assert lay.camera_mount_height == 0.9 and lay.camera_bar_length == 0.35 and lay.camera is None
    assert c.table_friction == 0.55 and c.camera_center == (0.58, -0.02) and c.camera_distance == 0.8
    assert c.depth_noise == 0.001
    g = c.params
    assert (g.kind, g.c, g.sigma_max, g.finger_radius, g.finger_length) == ("parallel-jaw", 0.06, 0.14, 0.006, 0.07)
    assert c.object == "pear" and c.object_pose == pytest.approx((0.55, 0.0, math.pi / 2))
    assert c.object_height == 0.025 and c.object_mass == 0.12
    assert c.displacement == pytest.approx((0.001, -0.002, -math.pi / 4))
    v = c.vibration
    assert (v.amplitude, v.frequency, v.push_force, v.push_rate) == (0.001, 8.0, 0.5, 1.0)
    assert v.direction == pytest.approx(math.pi)
    assert c.target == "midpoint" and c.seed == 7 and c.solver_iterations == 60 and c.time_step == 0.002
    assert (c.closing_speed, c.force_limit, c.finger_friction, c.lift_friction) == (0.02, 15.0, 0.1, 0.9)
    assert (c.lift_height, c.hover_height, c.fingertip_height) == (0.08, 0.04, 0.006)
    assert (c.sigma_tolerance, c.position_tolerance, c.object_margin) == (0.0015, 0.003, 0.001)
    assert c.extra_objects == () and c.pick_near is None
    e = s.expect
    assert e.outcomes == ("grasped-predicted", "grasped-other") and e.reason == "closed"
    assert (e.max_finger_error_mm, e.max_sigma_error_mm, e.max_cycle_time_s) == (2.0, 0.5, 9.0)
    assert e.checks == ("no-collision", "lift-held") and e.allowed_contacts == ("gripper-table",)
    assert e.commissioning_expect() == {"max_finger_error_mm": 2.0, "max_cycle_time_s": 9.0,
                                        "allowed_contacts": ["gripper-table"], "min_lift_ratio": 0.7}


def test_defaults(tmp_path):
    s = load_scenario(_write(tmp_path, PEAR, "plain_name.toml"))
    d = PickConfig(object_pose=(0.55, 0.0, 0.0))
    assert s.name == "plain_name" and s.description == ""
    assert s.config.target == "planner"                           # strategy "caging" by default
    assert s.config.layout == CellLayout() and s.config.vibration == d.vibration
    assert s.config.params == d.params and s.config.seed == 0
    assert s.expect == Expectation() and s.expect.checks == "all" and s.expect.commissioning_expect() == {}
    assert s.object_names == ("pear",) and s.pick_index == 0


def test_camera_calibration_by_look_at_matches_the_library(tmp_path):
    s = load_scenario(_write(tmp_path, """
        [camera]
        width = 320
        height = 240
        fx = 500.0
        position = [0.6, -0.05, 0.8]
        look_at = [0.55, 0.0, 0.0]
        up = [0.0, 1.0, 0.0]
        """ + PEAR))
    ref = CameraCalibration.look_at((0.6, -0.05, 0.8), (0.55, 0.0, 0.0), (0.0, 1.0, 0.0), width=320, height=240,
                                    fx=500.0, near=0.1, far=2.0)
    cal = s.config.layout.camera
    assert cal == ref
    # the principal point defaults to the image centre, fy to fx; the camera looks at the target
    assert (cal.cx, cal.cy, cal.fy) == (159.5, 119.5, 500.0)
    uv, Z = cal.project(np.array([0.55, 0.0, 0.0]))
    assert uv == pytest.approx([159.5, 119.5], abs=1e-9) and Z > 0


def test_camera_calibration_by_rotation(tmp_path):
    s = load_scenario(_write(tmp_path, """
        [camera]
        fx = 1000.0
        cx = 300.0
        cy = 250.0
        near = 0.2
        far = 1.5
        position = [0.55, 0.0, 0.7]
        rotation = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
        """ + PEAR))
    cal = s.config.layout.camera
    assert cal.R == pytest.approx(np.diag([1.0, -1.0, -1.0]))
    assert (cal.width, cal.height, cal.cx, cal.cy, cal.near, cal.far) == (640, 480, 300.0, 250.0, 0.2, 1.5)


def test_camera_mount_disabled_and_default_yaw(tmp_path):
    off = load_scenario(_write(tmp_path, "[camera_mount]\nenabled = false\n" + PEAR, "a.toml"))
    assert off.config.layout.camera_mount is None
    moved = load_scenario(_write(tmp_path, "[camera_mount]\nposition = [1.0, 0.1]\n" + PEAR, "b.toml"))
    assert moved.config.layout.camera_mount == pytest.approx((1.0, 0.1, math.pi))     # yaw_deg 180 by default
    tall = load_scenario(_write(tmp_path, "[camera_mount]\nheight = 1.2\n" + PEAR, "c.toml"))
    assert tall.config.layout.camera_mount == pytest.approx((*CAMERA_MOUNT_BASE[:2], math.pi))


def test_several_objects_pick_one_and_pick_near_is_its_centroid(tmp_path):
    s = load_scenario(_write(tmp_path, """
        [[objects]]
        name = "block"
        shape = "square"
        pose = [0.65, 0.08, 10.0]
        height = 0.04
        mass = 0.3
        [[objects]]
        shape = "pear"
        pose = [0.5, -0.05, 90.0]
        pick = true
        [[objects]]
        mesh = "duck"
        pose = [0.45, 0.12, 0.0]
        """))
    c = s.config
    assert c.object == "pear" and s.pick_index == 1 and s.object_names == ("block", "pear", "duck")
    assert [(o.object, o.name) for o in c.extra_objects] == [("square", "block"), ("duck", "duck")]
    assert c.extra_objects[0].pose == pytest.approx((0.65, 0.08, math.radians(10.0)))
    assert (c.extra_objects[0].height, c.extra_objects[0].mass) == (0.04, 0.3)
    # pick_near: the pear's centroid on the table (object frame centroid turned by 90 deg, shifted)
    cx, cy = shapes.pear().centroid
    assert c.pick_near == pytest.approx((0.5 - cy, -0.05 + cx), abs=1e-12)


def test_relative_contour_path_resolves_against_the_scenario_folder(tmp_path, monkeypatch):
    folder = tmp_path / "cell_a"
    (folder / "parts").mkdir(parents=True)
    save_contour(shapes.peanut(), folder / "parts" / "widget.contour.json")
    path = _write(folder, '[[objects]]\ncontour = "parts/widget.contour.json"\npose = [0.55, 0.0, 0.0]\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)                       # not the scenario's folder
    s = load_scenario(Path("..") / "cell_a" / "s.toml")
    assert Path(s.config.object) == (folder / "parts" / "widget.contour.json").resolve()
    assert s.object_names == ("widget",)
    assert s.config.object_pose == (0.55, 0.0, 0.0)
    assert path.exists()


def test_discover_sorts_toml_files_only(tmp_path):
    for n in ("b.toml", "a.toml", "notes.txt"):
        (tmp_path / n).write_text("")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "c.toml").write_text("")
    assert [p.name for p in discover(tmp_path)] == ["a.toml", "b.toml"]
    with pytest.raises(ScenarioError, match="not a directory"):
        discover(tmp_path / "missing")


# ----------------------------------------------------------------------------------------- validation
def test_parse_scenario_from_a_dict():
    s = parse_scenario({"objects": [{"shape": "star", "pose": [0.55, 0.0, 180.0]}]})
    assert s.name == "scenario" and s.path is None and s.config.object == "star"
    assert s.config.object_pose[2] == pytest.approx(math.pi)
    with pytest.raises(ScenarioError, match=r"^\[job\] unknown key 'speed'"):
        parse_scenario({"objects": [{"shape": "star", "pose": [0.55, 0.0, 0.0]}], "job": {"speed": 1}})


# ----------------------------------------------------------------------------------------- expectations
def _scenario(**expect) -> Scenario:
    return Scenario("t", "", None, PickConfig(), Expectation(**expect))


def _check(name, passed, value=1.0, limit=2.0, unit="mm", detail="d"):
    return Check(name, passed, value, limit, unit, detail)


def _all_pass():
    return [_check(n, True) for n in CHECK_NAMES]


def _result(outcome="grasped-predicted", reason="closed into grasp 0: fine", fingers=(0.3, 0.5, 0.4),
            sigma=0.02, checks=None, cycle=7.3):
    ev = None if fingers is None else SimpleNamespace(finger_errors_mm=tuple(fingers), sigma_error_mm=sigma)
    return SimpleNamespace(outcome=Outcome(outcome), reason=reason, evaluation=ev,
                           checks=_all_pass() if checks is None else checks,
                           log=None if cycle is None else SimpleNamespace(cycle_time=cycle))


def test_expectation_met():
    s = _scenario(max_finger_error_mm=0.5, max_sigma_error_mm=0.02, max_cycle_time_s=7.3, reason="grasp 0")
    assert check_expectation(s, _result()) == []            # bounds are inclusive


def test_each_unmet_expectation_is_one_line():
    s = _scenario(reason="grasp 1", max_finger_error_mm=0.45, max_sigma_error_mm=0.01, max_cycle_time_s=7.0)
    out = check_expectation(s, _result(outcome="grasped-other", sigma=-0.03))
    assert len(out) == 5 and all("\n" not in line for line in out)
    assert out[0].startswith("outcome: expected grasped-predicted, got grasped-other")
    assert out[1].startswith("reason: expected it to contain 'grasp 1'")
    assert "finger error 0.500 mm > 0.45 mm" in out[2]
    assert "sigma error -0.030 mm" in out[3]
    assert "cycle time 7.300 s > 7 s" in out[4]


def test_accepted_outcome_list():
    s = _scenario(outcomes=("grasped-predicted", "grasped-other"))
    assert check_expectation(s, _result(outcome="grasped-other")) == []
    out = check_expectation(s, _result(outcome="lost"))
    assert out and "one of grasped-predicted, grasped-other, got lost" in out[0]


def test_checks_all_requires_every_evaluated_check():
    checks = _all_pass()
    checks[3] = _check("joint-jerk", False, 1.3, 1.0, "ratio", "worst joint 2")
    checks[7] = _check("lift-held", None, None, 0.8, "ratio", "no lift data")      # not evaluated: ignored
    out = check_expectation(_scenario(), _result(checks=checks))
    assert out == ["check joint-jerk failed: 1.3 ratio (limit 1 ratio): worst joint 2"]


def test_checks_not_required_for_an_expected_failure():
    checks = [_check(n, False) for n in CHECK_NAMES]
    s = _scenario(outcomes=("plan-failure",), reason="too large")
    r = _result(outcome="plan-failure", reason="planner: object too large for the gripper", fingers=None,
                checks=checks)
    assert check_expectation(s, r) == []
    # ... but the same failing checks matter when a grasp is expected
    assert len(check_expectation(_scenario(outcomes=("grasped-predicted", "lost")), r)) == 1 + len(CHECK_NAMES)


def test_listed_checks_must_be_evaluated_and_pass():
    checks = _all_pass()
    checks[5] = _check("no-collision", False, 12, 0, "ticks", "arm-table at t=3 s")
    checks[7] = _check("lift-held", None, None, 0.8, "ratio", "no lift data")
    s = _scenario(checks=("no-collision", "lift-held", "joint-jerk"))
    out = check_expectation(s, _result(checks=checks))
    assert out == ["check no-collision failed: 12 ticks (limit 0 ticks): arm-table at t=3 s",
                   "check lift-held: not evaluated (no lift data)"]
    out = check_expectation(_scenario(checks=("no-collision",)), _result(checks=[]))
    assert out == ["check no-collision: not evaluated (the run has no such check)"]
    # "all" with no checks at all (no log kept) is not a silent pass when a grasp is expected
    assert check_expectation(_scenario(), _result(checks=[])) == [
        "checks: the run has no commissioning checks (it kept no log)"]
    assert check_expectation(_scenario(outcomes=("lost",)), _result(outcome="lost", checks=[])) == []


def test_a_bound_and_its_check_are_reported_once():
    checks = _all_pass()
    checks[8] = _check("reached-grasp", False, 2.6, 2.0, "mm", "max finger error 2.6 mm")
    out = check_expectation(_scenario(max_finger_error_mm=2.0), _result(fingers=(2.6, 0.1, 0.1), checks=checks))
    assert out == ["max_finger_error_mm: finger error 2.600 mm > 2 mm"]


def test_bounds_without_a_grasp_evaluation_or_log_are_unmet():
    s = _scenario(outcomes=("plan-failure",), max_finger_error_mm=1.0, max_sigma_error_mm=1.0, max_cycle_time_s=5.0)
    out = check_expectation(s, _result(outcome="plan-failure", fingers=None, checks=[], cycle=None))
    assert [line.split(":")[0] for line in out] == ["max_finger_error_mm", "max_sigma_error_mm", "max_cycle_time_s"]


# ----------------------------------------------------------------------------------------- running (quick real runs)
def test_run_scenario_records_a_log_with_the_verdict(tmp_path):
    from cell.bench.recording import RunLog

    s = load_scenario(SCENARIOS / "too_large.toml")
    rec = tmp_path / "logs" / "run.npz"
    sr = run_scenario(s, record=rec)
    assert sr.passed, sr.verdict()
    assert sr.result.outcome == Outcome.PLAN_FAILURE and "object too large for the gripper" in sr.result.reason
    assert [c.name for c in sr.checks] == list(CHECK_NAMES)
    log = RunLog.load(rec)
    assert log.meta["scenario"] == "too-large" and log.meta["expectation"] == {"passed": True, "failures": []}
    assert log.meta["expect"]["outcomes"] == ["plan-failure"] and log.meta["config"]["record"] == str(rec)
    # the same run with a wrong expectation fails with the outcome line
    wrong = Scenario(s.name, s.description, s.path, s.config, Expectation())
    sr2 = run_scenario(wrong)
    assert not sr2.passed and sr2.failures[0].startswith("outcome: expected grasped-predicted, got plan-failure")
    assert sr2.verdict().splitlines()[0] == "scenario too-large: FAILED (1 expectation not met)"


def _run_cell(*args, cwd=ROOT):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_run_cell_broken_scenario_is_one_stderr_line_and_exit_2(tmp_path):
    bad = _write(tmp_path, "[camera]\nfovv = 60\n" + PEAR, "broken.toml")
    r = _run_cell("--scenario", str(bad))
    assert r.returncode == 2
    assert r.stderr.splitlines() == [f"error: {bad}: [camera] unknown key 'fovv' (known: "
                                     + ", ".join(SECTIONS["camera"]) + ")"]
    assert r.stdout == ""


def test_run_cell_scenario_excludes_field_options_and_runs_one(tmp_path):
    r = _run_cell("--scenario", str(SCENARIOS / "too_large.toml"), "--seed", "3", "--gripper", "equilateral")
    assert r.returncode == 2 and r.stderr.splitlines() == [
        "error: --scenario excludes --gripper, --seed (set them in the scenario file)"]
    out = tmp_path / "r.json"
    r = _run_cell("--scenario", str(SCENARIOS / "too_large.toml"), "--json", str(out), "--record",
                  str(tmp_path / "run.npz"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stderr == ""
    lines = r.stdout.splitlines()
    assert lines[-1] == "scenario too-large: PASSED (expectations met)"
    assert any(line.startswith("outcome: plan-failure (planner: object too large") for line in lines)
    assert any(line.startswith("no-collision") and "PASS" in line for line in lines)     # the checks table
    d = json.loads(out.read_text())
    assert d["passed"] is True and d["failures"] == [] and d["scenario"]["name"] == "too-large"
    assert d["result"]["outcome"] == "plan-failure" and len(d["checks"]) == len(CHECK_NAMES)
    assert (tmp_path / "run.npz").is_file()
    # an unmet expectation: exit 1, the failure on stdout, nothing on stderr
    wrong = tmp_path / "wrong.toml"
    wrong.write_text((SCENARIOS / "too_large.toml").read_text().replace('outcome = "plan-failure"',
                                                                       'outcome = "grasped-predicted"')
                     .replace('"parts/pear_x2.contour.json"', f'"{SCENARIOS / "parts" / "pear_x2.contour.json"}"'))
    r = _run_cell("--scenario", str(wrong))
    assert r.returncode == 1 and r.stderr == ""
    assert "  - outcome: expected grasped-predicted, got plan-failure" in r.stdout


def test_run_cell_record_without_a_scenario(tmp_path):
    from cell.bench.recording import RunLog

    rec = tmp_path / "pf.npz"
    r = _run_cell("--pose", "0.55", "0.30", "0.0", "--record", str(rec))    # out of view: a quick perception failure
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and "perception-failure" in r.stderr
    log = RunLog.load(rec)
    assert log.meta["outcome"] == "perception-failure" and log.meta["config"]["record"] == str(rec)
    assert "no-collision" in r.stdout                                         # the checks table is printed


def test_arm_rate_limits_reach_the_layout(tmp_path):
    from cell.bench.scenario import load_scenario

    f = tmp_path / "limits.toml"
    f.write_text("[cell]\njoint_velocity_limits = [1.0, 1.0, 1.2, 1.5, 2.0, 2.5, 2.5]\n"
                 "joint_acceleration_limits = 4.0\n" + PEAR)
    lay = load_scenario(f).config.layout
    assert lay.joint_velocity_limits == (1.0, 1.0, 1.2, 1.5, 2.0, 2.5, 2.5)
    assert lay.joint_acceleration_limits == (4.0,) * 7


def test_a_golden_run_in_the_expectations(tmp_path):
    """Record a golden run of a scenario, then run the scenario against it: no departure; the same scenario
    with the part displaced departs from it (each departure one failure line); a missing golden file is a
    load error naming [expect].golden."""
    from cell.bench.scenario import load_scenario, run_scenario

    base = "[[objects]]\nshape = \"pear\"\npose = [0.55, 0.0, 20.0]\n"
    rec = tmp_path / "golden.npz"
    first = run_scenario(load_scenario(_write(tmp_path, base, "a.toml")), record=rec)
    assert first.passed, first.failures
    same = run_scenario(load_scenario(_write(tmp_path, base + '[expect]\ngolden = "golden.npz"\n', "b.toml")))
    assert same.passed, same.failures
    moved = run_scenario(load_scenario(_write(
        tmp_path, base + '[disturbance]\ndisplacement = [0.003, 0.0, 0.0]\n[expect]\ngolden = "golden.npz"\n', "c.toml")))
    gold = [f for f in moved.failures if f.startswith("golden: ")]
    assert gold and any("object_pose" in f and "transfer" in f for f in gold), moved.failures
    with pytest.raises(ScenarioError, match=r"\[expect\]\.golden file not found"):
        load_scenario(_write(tmp_path, base + '[expect]\ngolden = "nope.npz"\n', "d.toml"))
