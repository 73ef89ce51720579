"""Recorded runs of the real (PyBullet) cell: determinism against a golden run, a departure found, and
the replay of the recorded camera frame through perception and planning."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cell.bench.comparison import compare_runs
from cell.bench.recording import RunLog
from cell.core.config import PickConfig
from cell.sim.runner import run_pick

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    path = tmp_path_factory.mktemp("runs") / "golden.npz"
    r = run_pick(PickConfig(record=str(path)))
    assert r.outcome.value == "grasped-predicted", r.reason
    return path, r


def test_the_log_holds_what_the_run_did(golden):
    path, r = golden
    log = RunLog.load(path)
    assert log.meta["outcome"] == "grasped-predicted" and log.meta["seed"] == 0
    ch = log.channels
    n = len(log)
    assert n == len(ch["t"]) and ch["q_cmd"].shape == (n, 7) and ch["finger_force"].shape == (n, 3)
    # the commanded transfer starts at the park position and the lift ends at the planned lift joints
    np.testing.assert_allclose(ch["q_cmd"][0], r.motion.transfer.positions[0], atol=1e-6)
    np.testing.assert_allclose(ch["q_cmd"][-1], r.motion.q_lift, atol=1e-6)
    # measured sigma at the end = the evaluated closing result (float32 storage)
    lift_phase = log.phase_mask("lift")
    assert abs(float(ch["sigma_meas"][lift_phase][0]) - r.evaluation.sigma_final) < 5e-4
    # the object rose with the gripper in the lift phase (ground truth channel)
    z = ch["object_pose"][:, 3]
    assert z[-1] - z[0] > 0.09
    assert set(log.frames) == {"perception", "closed"} and log.frames["perception"]["rgb"].shape == (480, 640, 3)
    # the closed frame shows the gripper over the part: it differs from the perception frame there
    assert np.abs(log.frames["closed"]["depth"] - log.frames["perception"]["depth"]).max() > 0.05
    assert {c.name for c in r.checks} >= {"joint-jerk", "no-collision", "fingers-never-landed", "lift-held"}
    assert all(c.passed is not False for c in r.checks), [c.detail for c in r.checks if c.passed is False]


def test_same_seed_reproduces_the_golden_run(golden, tmp_path):
    path, _ = golden
    again = run_pick(PickConfig(), keep_log=True)
    cmp = compare_runs(RunLog.load(path), again.log)
    assert cmp.ok, cmp.summary()


def test_a_displaced_object_departs_from_the_golden_run(golden):
    path, _ = golden
    moved = run_pick(PickConfig(displacement=(0.003, 0.0, 0.0)), keep_log=True)
    cmp = compare_runs(RunLog.load(path), moved.log)
    assert not cmp.ok
    chans = {d.channel for d in cmp.departures}
    assert "object_pose" in chans, cmp.summary()
    first = min((d for d in cmp.departures if d.channel == "object_pose"), key=lambda d: d.t_first)
    assert first.phase == "transfer" and first.index == 0      # x moved, right after planning


def test_replay_reproduces_the_plan_from_the_recorded_frame(golden):
    from cell.bench.replay import plan_departures, replan

    path, r = golden
    log = RunLog.load(path)
    _, plan = replan(log)
    assert plan_departures(log.meta["plan"], plan) == []
    assert plan.grasp_index == r.plan.grasp_index
    # a recorded plan 2 mm away is reported
    other = dict(log.meta["plan"], pose=[plan.pose[0] + 0.002, plan.pose[1], plan.pose[2]])
    lines = plan_departures(other, plan)
    assert len(lines) == 1 and "target position moved 2.000 mm" in lines[0]


def test_replay_script(golden, tmp_path):
    path, _ = golden
    script = ROOT / "scripts" / "replay_run.py"
    out = subprocess.run([sys.executable, str(script), str(path), "--timeline", str(tmp_path / "t.png"),
                          "--gif", str(tmp_path / "p.gif")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "plan reproduced within tolerance" in out.stdout
    assert (tmp_path / "t.png").stat().st_size > 20_000 and (tmp_path / "p.gif").stat().st_size > 20_000
    bad = subprocess.run([sys.executable, str(script), str(tmp_path / "nope.npz")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and bad.stderr.startswith("error:")


def test_the_arm_rate_limits_of_the_layout_bound_the_executed_motion(golden):
    """A slower arm (0.5 rad/s, 2 rad/s^2) in the cell layout: the motion is planned within it, the
    commissioning checks measure it against it, and the cycle is longer than the golden run's."""
    from cell.core.config import CellLayout

    _, gold = golden
    r = run_pick(PickConfig(layout=CellLayout(joint_velocity_limits=0.5, joint_acceleration_limits=2.0)),
                 keep_log=True)
    assert r.outcome.value == "grasped-predicted", r.reason
    dq = np.abs(r.log.channels["dq_cmd"])
    assert dq.max() <= 0.5 + 1e-6
    checks = {c.name: c for c in r.checks}
    assert checks["joint-velocity"].passed and checks["joint-velocity"].value == pytest.approx(1.0, abs=1e-3)
    assert checks["joint-acceleration"].passed and checks["joint-acceleration"].value <= 1.0 + 1e-3
    assert r.log.cycle_time > gold.log.cycle_time + 0.5
    # the same executed motion judged against a stricter arm fails the velocity check, naming the joint
    from cell.bench.commissioning import run_checks

    strict = dict(r.log.meta["limits"], velocity=[0.4] * 7)
    bad = {c.name: c for c in run_checks(r.log, strict)}
    assert bad["joint-velocity"].passed is False and "joint" in bad["joint-velocity"].detail
