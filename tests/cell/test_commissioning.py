"""Commissioning checks on synthetic runs built from real ruckig segments (see tests/cell/test_recording.py):
a run within limits passes (also after the float32 round trip) with limit ratios close to 1, and each
injected fault (velocity step, acceleration step at a phase boundary, q_cmd step, limit violation, table
contact, early finger contact, failed lift, finger error) fails the right check at the right joint/time."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cell.bench.commissioning import CHECK_NAMES, ArmLimits, Check, checks_ok, format_checks, run_checks
from cell.bench.recording import RunLog
from cell.pipeline.motion import chain, plan_segment
from tests.cell.test_recording import DT, LIMITS, N_J, Q_HOVER, Q_PARK, copy_run, make_run


@pytest.fixture(scope="module")
def golden() -> RunLog:
    return make_run()


def by_name(checks) -> dict[str, Check]:
    assert [c.name for c in checks] == list(CHECK_NAMES)
    return {c.name: c for c in checks}


def test_a_run_within_limits_passes_every_check(golden, tmp_path):
    for run in (golden, RunLog.load(golden.save(tmp_path / "g.npz"))):
        checks = run_checks(run, LIMITS, {"max_cycle_time_s": 6.0})
        c = by_name(checks)
        assert all(x.passed is True for x in checks), format_checks(checks)
        assert checks_ok(checks)
        # the time-optimal transfer rides its velocity, acceleration and jerk limits: the checks are not vacuous
        for name in ("joint-velocity", "joint-acceleration", "joint-jerk"):
            assert 0.97 < c[name].value <= 1.0 + 1e-3, (name, c[name])
            assert c[name].limit == 1.0
        assert "joint 1" in c["joint-velocity"].detail and "transfer" in c["joint-velocity"].detail
        assert 0.9 < c["joint-velocity-measured"].value < 1.1
        assert c["joint-position"].value == pytest.approx(2.9 - abs(Q_PARK[0]), abs=1e-3)
        assert c["reached-grasp"].value == pytest.approx(0.52)
        assert c["lift-held"].value == pytest.approx(0.98, abs=0.01)
        assert c["cycle-time"].value == pytest.approx(len(golden) * DT)


def test_limits_from_meta_and_from_joint_limits_agree(golden):
    a = run_checks(golden)                                   # meta["limits"]
    b = run_checks(golden, ArmLimits.coerce(LIMITS))
    assert [x.to_dict() for x in a] == [x.to_dict() for x in b]
    assert ArmLimits.from_mapping(golden.meta["limits"]).to_dict() == golden.meta["limits"]
    with pytest.raises(ValueError, match="arm limits are for 6 joints, the log has 7"):
        run_checks(golden, ArmLimits(-np.ones(6), np.ones(6), 1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="unknown expect key"):
        run_checks(golden, LIMITS, {"max_cycle_s": 3})
    with pytest.raises(ValueError, match="lower < upper"):
        ArmLimits(np.ones(2), np.zeros(2), 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="lack jerk"):
        ArmLimits.from_mapping({k: [1.0] for k in ("lower", "upper", "velocity", "acceleration")})


def test_a_velocity_step_fails_acceleration_at_the_right_joint_and_time(golden):
    run = copy_run(golden)
    s = run.phase_slice("hold")
    k0, j, v = s.start + 30, 4, 0.1
    dt_k = run.t[k0:s.stop] - run.t[k0]
    run.channels["dq_cmd"][k0:s.stop, j] = v                      # starts moving at 0.1 rad/s without ramp
    run.channels["q_cmd"][k0:s.stop, j] += v * dt_k
    c = by_name(run_checks(run, LIMITS))
    acc = c["joint-acceleration"]
    assert acc.passed is False
    assert acc.value == pytest.approx(v / DT / LIMITS.acceleration[j], rel=1e-6)
    assert f"first violation joint {j + 1} at t={run.t[k0]:.4f} s (hold)" in acc.detail
    assert "velocity step of 0.1 rad/s" in acc.detail
    assert c["joint-jerk"].passed is False and f"joint {j + 1}" in c["joint-jerk"].detail
    assert c["joint-velocity"].passed is True and c["joint-position"].passed is True
    assert not checks_ok(run_checks(run, LIMITS))


def test_phase_boundaries_neither_invent_nor_hide_spikes():
    """A rest-to-rest segment followed by a hold is continuous (passes); a segment interrupted in motion and
    continued with its acceleration dropped (the same velocity, a0 = 0) at the transfer/descent boundary is
    an infinite-jerk command at exactly that tick."""
    seg = plan_segment(Q_PARK, Q_HOVER, LIMITS, DT)
    k = len(seg) // 5                                              # still accelerating
    first = type(seg)(DT, seg.times[:k + 1], seg.positions[:k + 1], seg.velocities[:k + 1], seg.accelerations[:k + 1])
    rest = plan_segment(seg.positions[k], Q_HOVER, LIMITS, DT, v0=seg.velocities[k])   # a0 = 0: a jump
    assert np.max(np.abs(seg.accelerations[k])) > 1.0
    traj = chain(first, rest)
    run = copy_run(make_run())
    t0 = run.phase_slice("transfer").start
    # splice: transfer = `first` + hold-free switch to `rest` (labelled descent), then hold at Q_HOVER
    n = len(traj) - 1
    q, dq = run.channels["q_cmd"], run.channels["dq_cmd"]
    q[t0:t0 + n], dq[t0:t0 + n] = traj.positions[1:], traj.velocities[1:]
    q[t0 + n:], dq[t0 + n:] = Q_HOVER, 0.0
    run.channels["q_meas"][:] = q
    run.channels["dq_meas"][:] = dq
    ph = run.channels["phase"]
    ph[t0:t0 + k], ph[t0 + k:t0 + n] = 2, 3                        # boundary between tick t0+k-1 and t0+k
    ph[t0 + n:] = np.maximum(ph[t0 + n:], 3)
    c = by_name(run_checks(run, LIMITS))
    assert c["joint-velocity"].passed and c["joint-acceleration"].passed
    jerk = c["joint-jerk"]
    assert jerk.passed is False and jerk.value > 5
    jump = int(np.abs(seg.accelerations[k]).argmax())
    assert jerk.value == pytest.approx(np.abs(seg.accelerations[k][jump]) / DT / LIMITS.jerk[jump], rel=1e-6)
    t_jump = run.t[t0 + k - 1]            # log tick t0 + i holds sample i + 1: sample k, the last transfer tick
    assert f"first violation joint {jump + 1} at t={t_jump:.4f} s (transfer)" in jerk.detail
    # the unbroken segment spliced the same way passes: no spike invented at the phase boundaries
    ok = copy_run(make_run())
    m = len(seg) - 1
    ok.channels["q_cmd"][t0:t0 + m], ok.channels["dq_cmd"][t0:t0 + m] = seg.positions[1:], seg.velocities[1:]
    ok.channels["phase"][t0:t0 + k], ok.channels["phase"][t0 + k:t0 + m] = 2, 3
    c = by_name(run_checks(ok, LIMITS))
    assert c["joint-jerk"].passed and c["joint-acceleration"].passed and c["joint-jerk"].value > 0.97


def test_a_q_cmd_step_fails_joint_velocity(golden):
    run = copy_run(golden)
    s = run.phase_slice("closing")
    run.channels["q_cmd"][s.start + 10:, 2] += 0.01                # a 1 cm-rad teleport between two ticks
    c = by_name(run_checks(run, LIMITS))
    v = c["joint-velocity"]
    assert v.passed is False and v.value == pytest.approx(0.01 / DT / LIMITS.velocity[2], rel=1e-3)
    assert f"joint 3 at t={run.t[s.start + 10]:.4f} s (closing) (q_cmd step between ticks)" in v.detail


def test_a_limit_violation_fails_joint_position(golden):
    run = copy_run(golden)
    s = run.phase_slice("lift")
    k = s.start + 40
    run.channels["q_meas"][k, 5] = LIMITS.upper[5] + 0.02
    c = by_name(run_checks(run, LIMITS))["joint-position"]
    assert c.passed is False and c.value == pytest.approx(-0.02, abs=1e-6)
    assert f"measured joint 6 at t={run.t[k]:.4f} s (lift)" in c.detail and "upper limit" in c.detail
    run = copy_run(golden)
    run.channels["q_cmd"][5, 0] = LIMITS.lower[0] - 1e-3
    c = by_name(run_checks(run, LIMITS))["joint-position"]
    assert c.passed is False and "commanded joint 1" in c.detail and "lower limit" in c.detail


def test_a_table_contact_fails_no_collision(golden):
    run = copy_run(golden)
    s = run.phase_slice("descent")
    k = s.start + 12
    run.channels["contacts"][k, run.contact_names.index("gripper-table")] = True
    checks = run_checks(run, LIMITS)
    c = by_name(checks)["no-collision"]
    assert c.passed is False and c.value == 1.0
    assert f"first gripper-table at t={run.t[k]:.4f} s (descent)" in c.detail
    assert by_name(checks)["fingers-never-landed"].passed is True
    # an explicitly allowed channel passes; arm-workpiece can never be allowed
    assert by_name(run_checks(run, LIMITS, {"allowed_contacts": ["gripper-table"]}))["no-collision"].passed
    run.channels["contacts"][k + 1, run.contact_names.index("arm-workpiece")] = True
    c = by_name(run_checks(run, LIMITS, {"allowed_contacts": ["gripper-table", "arm-workpiece"]}))["no-collision"]
    assert c.passed is False and "arm-workpiece" in c.detail


def test_fingers_landing_in_descent_fails_fingers_never_landed(golden):
    run = copy_run(golden)
    s = run.phase_slice("descent")
    run.channels["contacts"][s.stop - 15:s.stop, run.contact_names.index("fingers-workpiece")] = True
    c = by_name(run_checks(run, LIMITS))
    assert c["fingers-never-landed"].passed is False and c["fingers-never-landed"].value == 15
    assert f"t={run.t[s.stop - 15]:.4f} s (descent)" in c["fingers-never-landed"].detail
    assert c["no-collision"].passed is True                         # the wanted contact is no collision


def test_a_run_that_ended_at_perception_is_not_evaluated_where_data_is_missing(golden):
    keep = golden.t < golden.phase_start("transfer")
    meta = {k: v for k, v in golden.meta.items() if k not in ("evaluation", "lift", "plan")}
    meta["outcome"] = "perception-failure"
    run = RunLog(meta, {k: v[keep] for k, v in golden.channels.items()})
    checks = run_checks(run, LIMITS)
    c = by_name(checks)
    assert c["reached-grasp"].passed is None and "no grasp evaluation" in c["reached-grasp"].detail
    assert c["lift-held"].passed is None and "no lift data" in c["lift-held"].detail
    assert c["fingers-never-landed"].passed is True and "closing not reached" in c["fingers-never-landed"].detail
    assert c["joint-velocity"].passed is True and c["joint-velocity"].value == 0.0
    assert checks_ok(checks)
    table = format_checks(checks)
    assert "N/A" in table and "not evaluated" in table.splitlines()[-1]
    empty = RunLog(meta, {k: v[:0] for k, v in golden.channels.items()})
    assert all(x.passed is None for x in run_checks(empty, LIMITS) if x.name != "fingers-never-landed")


def test_lift_check_cross_checks_meta_with_the_object_pose(golden):
    run = copy_run(golden)
    s = run.phase_slice("lift")
    run.channels["object_pose"][s.start + 1:, 3] = run.channels["object_pose"][s.start, 3] + 0.01   # slipped
    c = by_name(run_checks(run, LIMITS))["lift-held"]
    assert c.passed is False and c.value == pytest.approx(0.1, abs=0.01) and "held=True" in c.detail
    run = copy_run(golden)
    run.meta["lift"] = dict(run.meta["lift"], held=False)
    assert by_name(run_checks(run, LIMITS))["lift-held"].passed is False
    run = copy_run(golden)
    run.channels["object_pose"][:] = np.nan                          # pose unknown: meta only
    c = by_name(run_checks(run, LIMITS))["lift-held"]
    assert c.passed is True and c.value == pytest.approx(0.98)


def test_finger_error_and_cycle_time_limits(golden):
    run = copy_run(golden)
    run.meta["evaluation"] = {"finger_errors_mm": [0.4, 2.5, 1.0]}
    c = by_name(run_checks(run, LIMITS, {"max_cycle_time_s": 5.0}))
    assert c["reached-grasp"].passed is False and c["reached-grasp"].value == 2.5
    assert "finger 2" in c["reached-grasp"].detail
    assert c["cycle-time"].passed is False and c["cycle-time"].value == pytest.approx(run.cycle_time)
    c = by_name(run_checks(run, LIMITS, {"max_finger_error_mm": 3.0}))
    assert c["reached-grasp"].passed is True and c["cycle-time"].passed is True
    assert c["cycle-time"].limit is None and c["cycle-time"].detail == "no limit set"


def test_checks_serialise_and_format(golden):
    checks = run_checks(golden, LIMITS)
    d = json.loads(json.dumps([c.to_dict() for c in checks]))
    assert [x["name"] for x in d] == list(CHECK_NAMES) and all(x["passed"] is True for x in d)
    table = format_checks(checks)
    lines = table.splitlines()
    assert lines[0].split()[:6] == ["check", "status", "value", "limit", "unit", "detail"]
    assert len(lines) == len(checks) + 3 and all(name in table for name in CHECK_NAMES)
    assert lines[-1] == f"{len(checks)} checks: {len(checks)} passed, 0 failed, 0 not evaluated"
    assert N_J == golden.n_joints
