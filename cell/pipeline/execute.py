"""Pipeline stages motion and closing: :func:`plan_motion`, :func:`approach`, :func:`close_gripper`.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from cell.core.config import Fault, PickConfig
from cell.core.frames import planar_apply, planar_compose, planar_inverse, planar_rot, wrap_angle
from cell.core.gripper_params import HOME_Q
from cell.core.interfaces import CellHardware
from cell.core.util import report_jsonable
from cell.pipeline.motion import IKError, IKSolver, JointLimits, JointTrajectory, TrajectoryError, chain, plan_segment
from cell.pipeline.plan import PickPlan

log = logging.getLogger(__name__)

__all__ = [
    "MotionPlan", "ClosingLog", "plan_motion", "approach", "close_gripper", "motion_limits",
]

_jsonable = report_jsonable
_Fault = Fault

# 2D rigid motions (x, y, theta) of cell.core.frames, by their short names here
_rot, _apply, _inverse, _compose, _wrap = planar_rot, planar_apply, planar_inverse, planar_compose, wrap_angle

# =========================================================================================== motion
@dataclass(frozen=True, eq=False)
class MotionPlan:
    """Arm motion of the pick: tcp (x, y) and yaw (rad; the planner's theta or a symmetric copy),
    tcp heights (m) hover / grasp / lift, their joint configurations, and the trajectories park -> hover
    (transfer), hover -> grasp (descent: vertical, split until the joint-space line stays within
    ``max_deviation`` of the vertical) and grasp -> lift."""

    x: float
    y: float
    yaw: float
    z_hover: float
    z_grasp: float
    z_lift: float
    q_hover: np.ndarray
    q_grasp: np.ndarray
    q_lift: np.ndarray
    transfer: JointTrajectory
    descent: JointTrajectory
    lift: JointTrajectory
    max_deviation: float


def _lateral_deviation(kin, traj: JointTrajectory, x: float, y: float, every: int = 6) -> float:
    qs = list(traj.positions[::every]) + [traj.positions[-1]]
    pts = np.array([kin.fk(q)[0] for q in qs])
    return float(np.max(np.hypot(pts[:, 0] - x, pts[:, 1] - y)))


def _vertical(kin, dt: float, ik: IKSolver, x, y, yaw, z0, z1, q0, limits, max_dev, depth=0):
    """Rest-to-rest joint segments moving the tcp from z0 to z1 along the vertical through (x, y)."""
    q1 = ik.tcp_pose_to_joints(x, y, z1, yaw, q_seed=q0)
    seg = plan_segment(q0, q1, limits, dt)
    if depth >= 5 or _lateral_deviation(kin, seg, x, y) <= max_dev:
        return [seg], q1
    zm = 0.5 * (z0 + z1)
    a, qm = _vertical(kin, dt, ik, x, y, yaw, z0, zm, q0, limits, max_dev, depth + 1)
    b, q1 = _vertical(kin, dt, ik, x, y, yaw, zm, z1, qm, limits, max_dev, depth + 1)
    return a + b, q1


#: joint rate limits (rad/s, rad/s^2, rad/s^3) of the transfer (fast) and of the vertical moves (slow)
FAST_RATES = (1.0, 3.0, 20.0)
SLOW_RATES = (0.3, 1.0, 8.0)


def motion_limits(arm) -> dict[str, JointLimits]:
    """The JointLimits the pipeline plans with for an Arm: 'fast' (transfer) and 'slow' (vertical moves)
    rates, each capped by the arm's own limits; positions 0.01 rad inside the arm's."""
    hw = arm.limits
    out = {}
    for name, (v, a, j) in (("fast", FAST_RATES), ("slow", SLOW_RATES)):
        out[name] = JointLimits(hw.lower + 0.01, hw.upper - 0.01, np.minimum(v, hw.velocity),
                                np.minimum(a, hw.acceleration), np.minimum(j, hw.jerk))
    return out


def plan_motion(hw: CellHardware, plan: PickPlan, config: PickConfig, height: float,
                max_deviation: float = 2e-4, grasp_height: float | None = None) -> MotionPlan:
    """IK and trajectories for the pick at the plan's target, from the arm's commanded hold position.
    height: the object's top (m above the table). grasp_height: the fingertips' height at the grasp (m;
    the perceived outline height of a 3-D part), None = config.fingertip_height.
    The tcp yaw is chosen among the target's symmetric copies (theta + k period), wrist-friendliest
    (smallest |yaw|) first. Raises IKError / TrajectoryError when no copy is reachable."""
    arm = hw.arm
    kin = arm.kinematics
    dt = hw.clock.period
    ik = IKSolver(kin, seed=config.seed)
    lim = motion_limits(arm)
    fast, slow = lim["fast"], lim["slow"]
    q_start = np.asarray(arm.joint_state().q_cmd, dtype=float)
    gripper = plan.report.gripper
    x, y, th = plan.pose
    z_g = config.fingertip_height if grasp_height is None else float(grasp_height)
    z_h = height + config.hover_height
    z_l = z_g + config.lift_height
    period = gripper.symmetry_period
    yaws = sorted((float(_wrap(th + k * period)) for k in range(gripper.copies)), key=abs)
    last = None
    # the hover pose is seeded at the iiwa's elbow-up home (wrist-friendly); another arm seeds at its hold
    seed = np.asarray(HOME_Q) if q_start.shape == (len(HOME_Q),) else q_start
    for yaw in yaws:
        try:
            q_h = ik.tcp_pose_to_joints(x, y, z_h, yaw, q_seed=seed)
            transfer = plan_segment(q_start, q_h, fast, dt)
            segs, q_g = _vertical(kin, dt, ik, x, y, yaw, z_h, z_g, q_h, slow, max_deviation)
            lift_segs, q_l = _vertical(kin, dt, ik, x, y, yaw, z_g, z_l, q_g, slow, 2e-3)
            return MotionPlan(x, y, yaw, z_h, z_g, z_l, q_h, q_g, q_l, transfer, chain(*segs), chain(*lift_segs),
                              max_deviation)
        except (IKError, TrajectoryError) as exc:
            last = exc
            log.info("target yaw %.3f rad not reachable: %s", yaw, exc)
    if len(yaws) > 1:
        raise type(last)(f"none of the {len(yaws)} equivalent tcp yaws reachable; last: {last}")
    raise last


def approach(hw: CellHardware, motion: MotionPlan, plan: PickPlan, config: PickConfig) -> None:
    """Open to sigma_t, move over the target ('transfer'), descend vertically to the grasp height
    ('descent'). The cell raises Fault('finger-on-object') if the robot touches the object."""
    g = hw.gripper
    g.move(plan.sigma_t, speed=min(0.05, g.max_speed), force=config.closing_force)
    hw.phase("transfer")
    hw.arm.execute(motion.transfer, settle_s=0.1)
    if abs(g.sigma() - plan.sigma_t) > 2e-4:   # the opening is reached long before the transfer ends
        hw.clock.wait(1.0)
    hw.phase("descent")
    hw.arm.execute(motion.descent, settle_s=0.15)


# =========================================================================================== closing
@dataclass(frozen=True)
class ClosingLog:
    """The closing: sigma at the start and end (m), simulated duration (s), steps, whether the fingers
    stalled (sigma stopped changing) or ran to the stroke limit touching nothing (closed on nothing; fingers
    that reach the limit while they still touch the part, a pinch of a waist narrower than the stroke's end,
    hold it: the grasp is judged as any other)."""

    sigma_start: float
    sigma_end: float
    duration: float
    steps: int
    stalled: bool
    closed_on_nothing: bool


def close_gripper(hw: CellHardware, config: PickConfig, window_s: float = 0.1,
                  stall_rate: float = 1e-4) -> ClosingLog:
    """('closing') Drive sigma toward the stroke's lower limit at ``closing_speed`` with the force cap
    until the fingers stall: the mean sigma over the last ``window_s`` differs from the window before by
    less than ``stall_rate * window_s`` (m). Bounded by 1.5x the time a free closing needs plus 1 s.
    Then ('grasp-settle') the grasp settles for 0.2 s (the simulated cell ramps its disturbances out)."""
    hw.phase("closing")
    g = hw.gripper
    dt = hw.clock.period
    lower = g.sigma_lower
    s_start = g.sigma()
    g.move(lower, speed=config.closing_speed, force=config.closing_force)
    W = max(2, int(round(window_s / dt)))
    max_steps = int(math.ceil(((s_start - lower) / config.closing_speed * 1.5 + 1.0) / dt))
    hist = np.empty(max_steps)
    stalled = empty = False
    k = 0
    for k in range(max_steps):
        hw.clock.tick()
        hist[k] = g.sigma()
        if hist[k] <= lower + 2e-4:
            empty = not g.contacts()
            break
        if k + 1 >= 2 * W and abs(hist[k - W + 1:k + 1].mean()
                                  - hist[k - 2 * W + 1:k - W + 1].mean()) < stall_rate * window_s:
            stalled = True
            break
    steps = k + 1
    hw.phase("grasp-settle")
    hw.clock.wait(0.2)
    return ClosingLog(float(s_start), float(g.sigma()), steps * dt, steps, stalled, empty)


