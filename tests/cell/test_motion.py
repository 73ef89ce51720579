"""Arm motion: IK accuracy (cross-checked by yourdfpy FK), unreachable poses, ruckig segment limits,
tracking in simulation, bit-identical replays."""
import math

import numpy as np
import pybullet as p
import pytest
import yourdfpy
from scipy.spatial.transform import Rotation

from cell.core.frames import pose_xyz_yaw
from cell.core.gripper_params import HOME_Q, GripperParams
from cell.pipeline.motion import (
    IKError,
    IKSolver,
    JointLimits,
    TrajectoryError,
    chain,
    execute,
    plan_path,
    plan_segment,
    plan_to_tcp_pose,
    tcp_down_quaternion,
)
from cell.sim.gripper_model import build_robot
from cell.sim.robot import Robot
from cell.sim.simulator import Simulator, SimulatorError

DT = 1.0 / 240.0
GRID = [(x, y, z, yaw) for x in (0.42, 0.55, 0.68) for y in (-0.25, 0.0, 0.25)
        for z in (0.02, 0.12, 0.25) for yaw in (-2.5, 0.0, 1.2)]


@pytest.fixture(scope="module")
def cell():
    sim = Simulator(seed=0)
    table = sim.load_table()
    mount = sim.load_camera_mount()
    robot = Robot(sim, GripperParams())
    yield sim, robot, table, mount
    robot.close()
    sim.close()


@pytest.fixture(scope="module")
def ik(cell):
    return IKSolver(cell[1].kinematics, seed=0)


@pytest.fixture(scope="module")
def limits(cell):
    return JointLimits.for_robot(cell[1], velocity=1.0, acceleration=3.0, jerk=20.0)


def test_ik_reaches_a_grid_of_tool_down_poses(cell, ik):
    sim, robot, table, mount = cell
    # an independent FK: yourdfpy on the same model (robot base at the world origin, yaw 0)
    u = yourdfpy.URDF(robot=build_robot(robot.params), load_meshes=False)
    names = [f"lbr_iiwa_joint_{i}" for i in range(1, 8)]
    for x, y, z, yaw in GRID:
        q = ik.tcp_pose_to_joints(x, y, z, yaw, q_seed=HOME_Q)
        assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
        u.update_cfg(dict(zip(names, q)))
        T = u.get_transform("tcp", "lbr_iiwa_link_0")
        assert np.linalg.norm(T[:3, 3] - [x, y, z]) < 5e-4
        R_err = Rotation.from_matrix(T[:3, :3]) * Rotation.from_quat(tcp_down_quaternion(yaw)).inv()
        assert R_err.magnitude() < math.radians(0.5)
        assert T[2, 2] > math.cos(math.radians(0.5))            # tool pointing down


def test_ik_configurations_keep_the_arm_clear_of_the_table_and_mount(cell, ik):
    """At the lowest grid poses (fingertips 2 cm above the table) only the fingers come near it."""
    sim, robot, table, mount = cell
    fingers = set(robot.gripper.finger_links)
    for x, y, z, yaw in [g for g in GRID if g[2] == 0.02]:
        robot.reset_q(ik.tcp_pose_to_joints(x, y, z, yaw, q_seed=HOME_Q))
        near = p.getClosestPoints(robot.body, table, 0.03, physicsClientId=sim.client)
        assert {pt[3] for pt in near} == fingers, (x, y, z, yaw)          # fingertips 2 cm above, nothing else
        assert min(pt[8] for pt in near) == pytest.approx(0.02, abs=1e-3)
        assert not p.getClosestPoints(robot.body, mount, 0.0, physicsClientId=sim.client)
    robot.reset_q(HOME_Q)


def test_ik_is_seeded_and_restarts(cell, ik):
    q_a = ik.tcp_pose_to_joints(0.6, 0.1, 0.1, 0.5, q_seed=HOME_Q)
    q_b = ik.tcp_pose_to_joints(0.6, 0.1, 0.1, 0.5, q_seed=HOME_Q)
    np.testing.assert_array_equal(q_a, q_b)
    # a start far from any solution within the limits still converges (restarts)
    far = np.array([2.9, -2.0, 2.9, 2.0, -2.9, -2.0, 3.0])
    q = ik.tcp_pose_to_joints(0.6, 0.1, 0.1, 0.5, q_seed=far)
    assert ik.pose_error(q, (0.6, 0.1, 0.1), tcp_down_quaternion(0.5))[0] < 5e-4


@pytest.mark.parametrize("pose", [(0.68, -0.25, 0.2, 3.1), (0.55, 0.0, 0.05, math.pi), (0.45, 0.2, 0.05, -math.pi)])
def test_ik_near_the_wrist_limit_stays_in_the_seed_posture_family(ik, pose):
    """Yaw near +-pi puts joint 7 near its limit: the answer is inside the limits and keeps the seed's
    elbow-up posture (no flipped arm from a random restart)."""
    q = ik.tcp_pose_to_joints(*pose, q_seed=HOME_Q)
    assert np.all(q >= ik.lower) and np.all(q <= ik.upper)
    assert q[1] > 0.3 and q[3] < -0.5 and abs(q[0]) < 1.0
    assert ik.pose_error(q, pose[:3], tcp_down_quaternion(pose[3]))[0] < 5e-4


@pytest.mark.parametrize("pose", [(1.5, 0.0, 0.2, 0.0), (0.3, 0.0, 0.05, 0.0)], ids=["too-far", "too-close"])
def test_unreachable_pose_raises_a_one_line_ik_error(ik, pose):
    with pytest.raises(IKError, match="no IK solution") as exc:
        ik.tcp_pose_to_joints(*pose, q_seed=HOME_Q)
    assert "\n" not in str(exc.value)
    with pytest.raises(ValueError, match="finite"):
        ik.tcp_pose_to_joints(float("nan"), 0.0, 0.1, 0.0)


def _check_limits(traj, limits):
    tol = 1e-9
    assert np.all(np.abs(traj.velocities) <= limits.velocity + tol)
    assert np.all(np.abs(traj.accelerations) <= limits.acceleration + tol)
    jerk = np.diff(traj.accelerations, axis=0) / traj.dt
    assert np.all(np.abs(jerk) <= limits.jerk * (1 + 1e-6) + tol)
    assert np.all(traj.positions >= limits.lower) and np.all(traj.positions <= limits.upper)
    # the samples are consistent: positions integrate the velocities (trapezoid, O(dt^2 jerk))
    integ = traj.positions[0] + np.concatenate([np.zeros((1, traj.positions.shape[1])), np.cumsum(
        0.5 * (traj.velocities[1:] + traj.velocities[:-1]) * traj.dt, axis=0)])
    assert np.max(np.abs(integ - traj.positions)) < 1e-4


def test_segment_respects_limits_ends_exactly_and_is_a_straight_line(limits):
    q0 = np.array(HOME_Q)
    q1 = q0 + np.array([0.8, -0.3, 0.5, 0.6, -0.4, 0.2, 1.5])
    traj = plan_segment(q0, q1, limits, DT)
    _check_limits(traj, limits)
    np.testing.assert_array_equal(traj.positions[0], q0)
    np.testing.assert_array_equal(traj.positions[-1], q1)
    np.testing.assert_array_equal(traj.velocities[-1], 0.0)
    assert traj.times[1] - traj.times[0] == pytest.approx(DT)
    assert len(traj) == round(traj.duration / DT) + 1
    # Phase synchronization: every sample on the joint-space line q0 -> q1
    d = (q1 - q0) / np.linalg.norm(q1 - q0)
    rel = traj.positions - q0
    off = rel - np.outer(rel @ d, d)
    assert np.max(np.abs(off)) < 1e-9
    # the dominant joint (7, 1.5 rad) is limit-bound: it reaches the velocity limit
    assert np.max(np.abs(traj.velocities[:, 6])) == pytest.approx(1.0, rel=1e-3)


def test_state_to_state_segments_chain_continuously(limits):
    q0 = np.array(HOME_Q)
    first = plan_segment(q0, q0 + 0.5, limits, DT)
    k = len(first) // 2                                   # re-plan from mid-motion: (q, v, a) carried over
    mid_p, mid_v, mid_a = first.positions[k], first.velocities[k], first.accelerations[k]
    second = plan_segment(mid_p, q0 - 0.2, limits, DT, v0=mid_v, a0=mid_a)
    _check_limits(second, limits)
    np.testing.assert_allclose(second.velocities[0], mid_v, atol=1e-12)
    np.testing.assert_array_equal(second.positions[-1], q0 - 0.2)
    qs = [q0, q0 + 0.3, q0 - 0.1]
    path = plan_path(qs, limits, DT)
    _check_limits(path, limits)
    a, b = (plan_segment(qs[i], qs[i + 1], limits, DT) for i in range(2))
    assert len(path) == len(a) + len(b) - 1
    np.testing.assert_array_equal(path.positions[len(a) - 1], qs[1])     # stops at the via configuration
    np.testing.assert_array_equal(path.velocities[len(a) - 1], 0.0)
    with pytest.raises(TrajectoryError, match="does not start"):
        chain(a, a)


def test_bad_segment_requests_raise(limits):
    q0 = np.array(HOME_Q)
    with pytest.raises(TrajectoryError, match="outside the position limits"):
        plan_segment(q0, q0 + np.array([0, 3.0, 0, 0, 0, 0, 0]), limits, DT)
    with pytest.raises(TrajectoryError, match="finite"):
        plan_segment(q0[:6], q0, limits, DT)
    with pytest.raises(TrajectoryError, match="dt"):
        plan_segment(q0, q0, limits, 0.0)
    with pytest.raises(TrajectoryError, match="velocity"):
        JointLimits(limits.lower, limits.upper, 0.0, 1.0, 1.0)
    assert len(plan_segment(q0, q0, limits, DT)) == 1                     # already there


def test_executing_a_segment_tracks_it_to_the_target_pose(cell, ik, limits):
    sim, robot, table, mount = cell
    robot.reset_q(HOME_Q)
    target = (0.62, -0.18, 0.06, 0.9)
    traj = plan_to_tcp_pose(robot, ik, *target, limits)
    log = execute(robot, traj, settle_steps=120)
    assert log.measured.shape == (len(traj) + 120, 7)
    np.testing.assert_array_equal(log.commanded[:len(traj)], traj.positions)
    assert np.max(np.abs(log.measured[:len(traj)] - traj.positions)) < 0.01   # rad, while moving
    pos, quat = robot.tcp_pose()
    xyzyaw = pose_xyz_yaw(pos, quat)
    assert np.linalg.norm(xyzyaw[:3] - target[:3]) < 1e-3
    assert abs(xyzyaw[3] - target[3]) < math.radians(0.5)
    # early stop from the callback
    robot.reset_q(HOME_Q)
    short = execute(robot, plan_to_tcp_pose(robot, ik, *target, limits), on_step=lambda k: k >= 10)
    assert len(short.times) == 11
    robot.reset_q(HOME_Q)


def _replay(seed):
    with Simulator(seed=seed) as sim:
        sim.load_table()
        robot = Robot(sim, GripperParams(kind="parallel-jaw", sigma_max=0.15, c=0.05))
        ik = IKSolver(robot.kinematics, seed=seed)
        lim = JointLimits.for_robot(robot)
        goal = sim.rng.uniform([0.45, -0.2, 0.05], [0.65, 0.2, 0.2])
        robot.gripper.set_sigma(0.06, speed=0.02)
        log = execute(robot, plan_to_tcp_pose(robot, ik, *goal, 0.3, lim), settle_steps=30)
        robot.close()
        return log


def test_same_seed_gives_bit_identical_joint_logs():
    a, b = _replay(3), _replay(3)
    for field in ("measured", "measured_velocity", "sigma", "commanded"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert a.sigma[-1] < a.sigma[0]                     # the gripper moved during the motion
    c = _replay(4)
    assert c.measured.shape != a.measured.shape or not np.array_equal(c.measured, a.measured)


def test_simulator_facade_settings_and_errors():
    with Simulator(time_step=0.002, seed=7) as sim:
        params = p.getPhysicsEngineParameters(physicsClientId=sim.client)
        assert params["fixedTimeStep"] == 0.002 and params["numSolverIterations"] == 50
        assert params["numSubSteps"] == 0 and params["gravityAccelerationZ"] == pytest.approx(-9.81)
        sim.step(5)
        assert sim.steps == 5 and sim.time == pytest.approx(0.01)
        assert sim.rng.integers(1 << 30) == np.random.default_rng(7).integers(1 << 30)
        with pytest.raises(SimulatorError, match="not found"):
            sim.load_urdf("/nonexistent/robot.urdf")
    with pytest.raises(SimulatorError, match="closed"):
        sim.step()
    with pytest.raises(SimulatorError, match="time_step"):
        Simulator(time_step=0.0)


def test_home_configuration_points_the_tool_down_above_the_table(cell):
    robot = cell[1]
    pos, quat = robot.fk(HOME_Q)
    np.testing.assert_allclose(pose_xyz_yaw(pos, quat), [0.55, 0.0, 0.30, 0.0], atol=1e-3)
    assert Rotation.from_quat(quat).magnitude() < math.radians(0.5)


def test_overshoot_past_a_position_limit_is_caught(limits):
    """Starting fast toward a limit, the jerk-limited profile must overshoot it: rejected even though
    both endpoints are inside (ruckig itself ignores position limits)."""
    q0 = np.array(HOME_Q)
    q1 = q0.copy()
    q1[0] = limits.upper[0] - 0.01
    q0[0] = limits.upper[0] - 0.05
    v0 = np.zeros(7)
    v0[0] = 0.9                                               # cannot stop within 4 cm at 3 rad/s^2
    with pytest.raises(TrajectoryError, match="leaves the position limits of joint"):
        plan_segment(q0, q1, limits, DT, v0=v0)
