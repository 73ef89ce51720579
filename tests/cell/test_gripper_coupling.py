"""The one-parameter coupling of the simulated gripper: equal fingers, a blocked finger stops all,
finger positions equal the planner's layout, speed and force caps, friction settings."""
import math

import numpy as np
import pybullet as p
import pytest

from cell.core.gripper_params import HOME_Q, GripperParams
from cell.sim.robot import FINGER_CONTACT_STIFFNESS, Robot, load_gripper
from cell.sim.simulator import Simulator

EQ = GripperParams(kind="equilateral", sigma_max=0.12)
PJ = GripperParams(kind="parallel-jaw", sigma_max=0.15, c=0.05)
TF = GripperParams(kind="two-finger", sigma_max=0.12)


@pytest.fixture
def sim():
    with Simulator(seed=0) as s:
        yield s


def _place_block(sim, gripper, finger: int, sigma_block: float) -> int:
    """A fixed box on finger ``finger``'s inward path: its outer face at sigma_block - radius from the
    palm centre, so that finger stops at sigma = sigma_block. Built in the tcp frame."""
    spec = gripper.specs[finger]
    u = np.array([*spec.axis, 0.0])
    half = np.array([0.004, 0.015, 0.02])
    centre_local = u * (sigma_block - gripper.params.finger_radius - half[0]) + np.array([0, 0, 0.03])
    pos, quat = gripper.tcp_pose()
    R = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    yaw_local = math.atan2(u[1], u[0])
    box_quat = p.multiplyTransforms([0, 0, 0], quat, [0, 0, 0], p.getQuaternionFromEuler([0, 0, yaw_local]))[1]
    col = sim.collision_shape(sim.GEOM_BOX, halfExtents=half.tolist())
    return sim.multi_body(0, col, basePosition=(pos + R @ centre_local).tolist(), baseOrientation=box_quat)


def _run(sim, gripper, steps):
    """Step and record every moving finger's sigma, shape (steps, n_moving)."""
    out = np.empty((steps, len(gripper.moving)))
    for k in range(steps):
        sim.step()
        out[k] = gripper.joint_sigmas()
    return out


@pytest.mark.parametrize("params", [EQ, TF], ids=["equilateral", "two-finger"])
def test_free_closing_keeps_fingers_equal_at_the_commanded_speed(sim, params):
    g = load_gripper(sim, params)
    speed = 0.02
    g.set_sigma(0.03, speed=speed, force=20.0)
    n = int((params.sigma_max - 0.03) / speed / sim.time_step) + 120
    log = _run(sim, g, n)
    spread = log.max(axis=1) - log.min(axis=1)
    assert spread.max() < 5e-4
    assert abs(log[-1, 0] - 0.03) < 1e-4                          # reached the target
    # mid-stroke the opening shrinks at the commanded speed (maxVelocity cap)
    rate = -(log[200, 0] - log[100, 0]) / (100 * sim.time_step)
    assert rate == pytest.approx(speed, rel=0.05)
    assert g.sigma() == pytest.approx(log[-1, 0])


@pytest.mark.parametrize("finger", [0, 1, 2], ids=["driver", "follower2", "follower3"])
def test_one_blocked_finger_stops_all_fingers(sim, finger):
    g = load_gripper(sim, EQ)
    g.reset_sigma(0.09)
    block = _place_block(sim, g, finger, 0.06)
    g.set_sigma(0.02, speed=0.01, force=20.0)
    log = _run(sim, g, int(0.04 / 0.01 / sim.time_step))
    final = log[-1]
    # stopped at the obstacle, pressed into it by the finger pad's compliance (20 N / FINGER_CONTACT_STIFFNESS)
    assert final[finger] == pytest.approx(0.06 - 20.0 / FINGER_CONTACT_STIFFNESS, abs=1e-4)
    assert np.max(np.abs(final - final[finger])) < 1e-3            # ... and so did the others
    assert np.max(np.abs(log[-1] - log[-60])) < 1e-5               # at rest, not creeping
    contacts = g.contacts()
    assert {c.finger for c in contacts} == {finger}
    assert all(c.body == block for c in contacts)
    forces = g.finger_forces()
    assert forces[finger] == pytest.approx(20.0, rel=0.1)          # the drive's force cap
    assert g.in_contact().tolist() == [k == finger for k in range(3)]


def test_blocked_follower_stops_the_arm_mounted_gripper():
    with Simulator(seed=0) as sim:
        robot = Robot(sim, EQ, sigma_init=0.09)
        g = robot.gripper
        for _ in range(10):
            sim.step()
        _place_block(sim, g, 2, 0.07)
        g.set_sigma(0.03, speed=0.01, force=20.0)
        log = _run(sim, g, int(0.03 / 0.01 / sim.time_step))
        assert log[-1, 2] == pytest.approx(0.07, abs=1e-3)
        assert np.max(np.abs(log[-1] - log[-1, 2])) < 1e-3
        assert np.max(np.abs(robot.q() - np.array(HOME_Q))) < 1e-3  # the arm held still
        robot.close()


def _check_layout(sim, g, sigmas, speed=0.05):
    """Drive to each sigma; fingertip positions in the palm frame and in the world match the planner."""
    pos_errs = []
    for s in sigmas:
        travel = abs(g.sigma() - s)
        g.set_sigma(s, speed=speed, force=20.0)
        for _ in range(int(travel / speed / sim.time_step) + 120):
            sim.step()
        palm = g.finger_positions("palm")
        expect = g.planner.local_fingers(s)
        pos_errs.append(np.max(np.linalg.norm(palm[:, :2] - expect, axis=1)))
        np.testing.assert_allclose(palm[:, 2], -g.params.finger_length, atol=1e-6)
        # the same in the world: tcp (x, y, yaw) is the planner pose
        pos, quat = g.tcp_pose()
        yaw = p.getEulerFromQuaternion(quat)[2]
        world = g.finger_positions("world")
        np.testing.assert_allclose(world[:, :2], g.planner.fingers((pos[0], pos[1], yaw), s), atol=5e-4)
        np.testing.assert_allclose(world[:, 2], pos[2], atol=1e-6)
    return np.array(pos_errs)


@pytest.mark.parametrize("params", [EQ, PJ, TF], ids=["equilateral", "parallel-jaw", "two-finger"])
def test_finger_positions_match_the_planner_over_the_stroke(sim, params):
    g = load_gripper(sim, params, position=(0.1, -0.2, 0.3), yaw=0.7)
    sigmas = np.linspace(params.sigma_max, params.sigma_lower, 4)
    errs = _check_layout(sim, g, sigmas)
    assert errs.max() < 5e-4


def test_finger_positions_match_the_planner_on_the_arm():
    with Simulator(seed=0) as sim:
        robot = Robot(sim, PJ)
        errs = _check_layout(sim, robot.gripper, [0.15, 0.08, 0.03])
        assert errs.max() < 5e-4
        robot.close()


def test_kinematic_layout_is_exact(sim):
    """Teleported (no dynamics), the fingertips are exactly the planner's fingers."""
    g = load_gripper(sim, EQ, yaw=-1.1)
    for s in (0.12, 0.05, EQ.sigma_lower):
        g.reset_sigma(s)
        np.testing.assert_allclose(g.finger_positions("palm")[:, :2], g.planner.local_fingers(s), atol=1e-7)
        np.testing.assert_allclose(g.joint_sigmas(), s, atol=1e-12)


def test_friction_setting_and_bad_commands(sim):
    g = load_gripper(sim, EQ, finger_friction=0.0)
    for link in g.finger_links:
        info = sim.dynamics_info(g.body, link)
        assert info[1] == 0.0 and info[6] == 0.0 and info[7] == 0.0   # lateral, rolling, spinning
    g.set_finger_friction(0.3)
    assert sim.dynamics_info(g.body, g.finger_links[0])[1] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="outside the stroke"):
        g.set_sigma(0.2)
    with pytest.raises(ValueError, match="outside the stroke"):
        g.set_sigma(0.001)
    with pytest.raises(ValueError, match="speed"):
        g.set_sigma(0.05, speed=0.0)
    with pytest.raises(ValueError, match="force"):
        g.set_sigma(0.05, force=-1.0)
    with pytest.raises(ValueError, match="friction"):
        g.set_finger_friction(-0.1)


def test_light_fingers_log_a_solver_warning(sim, caplog):
    light = GripperParams(kind="equilateral", sigma_max=0.12, finger_mass=0.02)
    g = load_gripper(sim, light)
    caplog.clear()
    g.set_sigma(0.05, speed=0.01, force=20.0)
    assert "solver iterations" in caplog.text
