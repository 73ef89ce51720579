"""Arm motion: accurate IK, jerk-limited joint segments (ruckig) and their execution in simulation.

* :class:`IKSolver`: PyBullet IK on the robot's kinematic copy (maxNumIterations=200,
  residualThreshold=1e-6), refined from its own result, angles wrapped, checked by FK (0.5 mm,
  0.5 deg by default) and against the joint limits. An exact solution outside the limits is moved
  along the arm's self-motion (Jacobian null space) back inside them; failing that, the solver
  restarts from seeded random joint configurations and finally raises :class:`IKError`.
* :func:`plan_segment`: one rest-to-rest (or state-to-state) ruckig segment with
  ``Synchronization.Phase`` (a straight line in joint space) and a duration that is a whole number
  of physics steps, sampled at every step. No intermediate waypoints (the community ruckig build
  sends them to a cloud service); chain segments with :func:`chain` / :func:`plan_path` instead.
  ruckig ignores position limits in that build: they are checked here on the samples.
* :func:`execute`: POSITION_CONTROL along the samples, one command per physics step; returns the
  measured :class:`JointLog`.

Units: rad, rad/s, rad/s^2, rad/s^3, s; poses in the world frame (m), yaw about world z.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from ruckig import DurationDiscretization, InputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory
from scipy.spatial.transform import Rotation

from cell.core.frames import pose_xyz_yaw, yaw_quaternion

if TYPE_CHECKING:  # the PyBullet robot is only a type here: this module does not import pybullet
    from cell.sim.robot import Kinematics, Robot

__all__ = ["IKError", "TrajectoryError", "IKSolver", "JointLimits", "JointTrajectory", "JointLog",
           "plan_segment", "chain", "plan_path", "plan_to_tcp_pose", "execute", "tcp_down_quaternion", "pose_xyz_yaw"]

log = logging.getLogger(__name__)


class IKError(RuntimeError):
    """No joint configuration reaches the requested pose within tolerance and joint limits."""


class TrajectoryError(ValueError):
    """A trajectory request that cannot be met (limits, bad input, solver failure)."""


def tcp_down_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Orientation of the tcp with the tool pointing down (tcp z = world +z) and tcp x at ``yaw``."""
    return yaw_quaternion(yaw)


def _wrap(q: np.ndarray) -> np.ndarray:
    return (q + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------------------- IK
class IKSolver:
    """IK for the tcp (or the kinematics' link) with FK verification and seeded restarts.

    kinematics: a :class:`cell.sim.robot.Kinematics` (``robot.kinematics``). position_tolerance (m),
    angle_tolerance (rad): FK acceptance. restarts: random starts tried after the seed. refinements:
    PyBullet IK calls chained from each start. candidates: when the seed's own solution fails, up to
    this many restart solutions are collected and the one nearest the seed (joint space) is returned.
    seed: seeds the restart generator; each solve draws from a fresh ``default_rng(seed)``, so a result
    does not depend on earlier calls.
    """

    def __init__(self, kinematics: Kinematics, position_tolerance: float = 5e-4,
                 angle_tolerance: float = math.radians(0.5), restarts: int = 20, refinements: int = 4,
                 candidates: int = 4, seed: int = 0):
        if not (position_tolerance > 0 and angle_tolerance > 0):
            raise ValueError("IK tolerances must be positive")
        if restarts < 0 or refinements < 1 or candidates < 1:
            raise ValueError("IK needs restarts >= 0, refinements >= 1 and candidates >= 1")
        self.kin = kinematics
        self.pos_tol, self.ang_tol = float(position_tolerance), float(angle_tolerance)
        self.restarts, self.refinements, self.candidates = int(restarts), int(refinements), int(candidates)
        self.seed = seed
        self.lower, self.upper = kinematics.lower, kinematics.upper

    def pose_error(self, q, position, quaternion) -> tuple[float, float]:
        """(position error m, orientation error rad) of the FK of ``q`` against a target pose."""
        pos, quat = self.kin.fk(q)
        ang = (Rotation.from_quat(quat) * Rotation.from_quat(quaternion).inv()).magnitude()
        return float(np.linalg.norm(pos - np.asarray(position, dtype=float))), float(ang)

    def solve(self, position: Sequence[float], quaternion: Sequence[float], q_seed=None) -> np.ndarray:
        """Arm joints (7,) placing the link at ``position`` (m) with ``quaternion`` (x, y, z, w), starting
        from ``q_seed`` (default: mid-range), within tolerance and joint limits; else IKError."""
        position = np.asarray(position, dtype=float)
        quaternion = np.asarray(quaternion, dtype=float)
        if position.shape != (3,) or quaternion.shape != (4,) or not (
                np.all(np.isfinite(position)) and np.all(np.isfinite(quaternion))):
            raise ValueError("IK target needs a finite position (3,) and quaternion (4,)")
        quaternion = quaternion / np.linalg.norm(quaternion)
        rng = np.random.default_rng(self.seed)
        start = start0 = 0.5 * (self.lower + self.upper) if q_seed is None else np.asarray(q_seed, dtype=float)
        if start0.shape != self.lower.shape or not np.all(np.isfinite(start0)):
            raise ValueError(f"IK seed must be {self.lower.size} finite joint angles, got shape {start0.shape}")
        best, outside, found = (math.inf, math.inf), 0, []
        for attempt in range(self.restarts + 1):
            q, err = start, (math.inf, math.inf)
            for _ in range(self.refinements):
                q_new = _wrap(self.kin.ik_call(position, quaternion, q))
                e = self.pose_error(q_new, position, quaternion)
                stalled = e[0] > 0.5 * err[0] and e[1] > 0.5 * err[1]
                if e[0] + 0.1 * e[1] <= err[0] + 0.1 * err[1]:
                    q, err = q_new, e
                if (err[0] <= self.pos_tol and err[1] <= self.ang_tol) or stalled:
                    break
            converged = err[0] <= self.pos_tol and err[1] <= self.ang_tol
            if converged and not self._within(q):
                q, err = self._limit_repair(q, position, quaternion)
                converged = err[0] <= self.pos_tol and err[1] <= self.ang_tol
            if self._within(q):
                if converged:
                    if attempt == 0:
                        return q
                    found.append(q)
                    if len(found) >= self.candidates:
                        break
                elif err[0] + 0.1 * err[1] < best[0] + 0.1 * best[1]:
                    best = err
            elif converged:
                outside += 1
            start = rng.uniform(self.lower, self.upper)
        if found:
            # restarts land anywhere on the self-motion manifold: keep the solution nearest the seed
            return min(found, key=lambda c: float(np.linalg.norm(c - start0)))
        x, y, z = position
        closest = (f"closest within limits {best[0] * 1e3:.3g} mm, {math.degrees(best[1]):.3g} deg"
                   if math.isfinite(best[0]) else "no approximate solution within limits")
        raise IKError(f"no IK solution for position ({x:.4f}, {y:.4f}, {z:.4f}) m, quaternion "
                      f"({', '.join(f'{v:.3f}' for v in quaternion)}) within {self.pos_tol * 1e3:.2g} mm / "
                      f"{math.degrees(self.ang_tol):.2g} deg and the joint limits after {self.restarts + 1} starts "
                      f"({closest}; {outside} exact solution(s) outside the limits)")

    def _within(self, q) -> bool:
        return bool(np.all(q >= self.lower) and np.all(q <= self.upper))

    def _limit_repair(self, q, position, quaternion, margin: float = 0.05, iterations: int = 80):
        """Move an exact solution that violates joint limits along the self-motion (null space of the
        Jacobian) until every joint is ``margin`` inside its limits, keeping the pose (Newton steps).
        Returns (q, pose error); the caller checks the limits again."""
        target = Rotation.from_quat(quaternion)
        lo, hi = self.lower + margin, self.upper - margin
        history = []
        for _ in range(iterations):
            pos, quat = self.kin.fk(q)
            e = np.concatenate([position - pos, (target * Rotation.from_quat(quat).inv()).as_rotvec()])
            if np.linalg.norm(e[:3]) < 1e-7 and np.linalg.norm(e[3:]) < 1e-7 and self._within(q):
                break
            push = np.where(q < lo, lo - q, 0.0) + np.where(q > hi, hi - q, 0.0)
            history.append(float(np.abs(push).sum()))
            if len(history) > 5 and history[-1] > 0.9 * history[-6]:
                break   # the self-motion cannot relieve this limit (e.g. the elbow joint): give up
            J = self.kin.jacobian(q)
            Jp = np.linalg.pinv(J)
            q = _wrap(q + Jp @ e + (np.eye(q.size) - Jp @ J) @ push)
        return q, self.pose_error(q, position, quaternion)

    def tcp_pose_to_joints(self, x: float, y: float, z: float, yaw: float, q_seed=None) -> np.ndarray:
        """Arm joints (7,) putting the tcp at (x, y, z) (world m) with the tool pointing down and tcp x
        axis at ``yaw`` (rad, world; the planner's theta). Raises IKError when unreachable."""
        return self.solve((x, y, z), tcp_down_quaternion(yaw), q_seed)


# --------------------------------------------------------------------------------------- trajectories
def _vec(name: str, v, n: int | None = None) -> np.ndarray:
    a = np.array(v, dtype=float).reshape(-1)
    if (n is not None and a.shape != (n,)) or not np.all(np.isfinite(a)):
        raise TrajectoryError(f"{name} must be {n if n else 'a vector of'} finite number(s), got {v!r}")
    return a


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits (n,): position lower/upper (rad), velocity (rad/s), acceleration (rad/s^2),
    jerk (rad/s^3)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def __post_init__(self):
        n = np.size(self.lower)
        for f in ("lower", "upper", "velocity", "acceleration", "jerk"):
            object.__setattr__(self, f, _vec(f"limit {f!r}", np.broadcast_to(getattr(self, f), (n,)), n))
        for f in ("velocity", "acceleration", "jerk"):
            if np.any(getattr(self, f) <= 0):
                raise TrajectoryError(f"limit {f!r} must be positive for every joint")
        if np.any(self.lower >= self.upper):
            raise TrajectoryError("joint position limits need lower < upper")

    @property
    def dofs(self) -> int:
        return int(self.lower.size)

    @classmethod
    def for_robot(cls, robot, velocity=1.0, acceleration=3.0, jerk=20.0, margin: float = 0.01):
        """The position limits of ``robot`` (anything with ``lower``/``upper`` (n,) rad: a Robot, an Arm,
        a kinematic model) shrunk by ``margin`` (rad), with the given (scalar or (n,)) rates."""
        return cls(np.asarray(robot.lower) + margin, np.asarray(robot.upper) - margin, velocity, acceleration, jerk)


@dataclass(frozen=True)
class JointTrajectory:
    """Samples at every physics step: times (N,) from 0 s, positions / velocities / accelerations (N, n).
    The last sample is exactly the segment's target."""

    dt: float
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def __len__(self) -> int:
        return int(self.times.size)


def plan_segment(q0, q1, limits: JointLimits, dt: float, v0=None, a0=None) -> JointTrajectory:
    """Jerk-limited segment from joints ``q0`` (velocity ``v0``, acceleration ``a0``, default 0) to
    ``q1`` at rest, Phase-synchronized (a straight joint-space line from rest), lasting a whole number
    of steps ``dt`` (s). Raises TrajectoryError if an endpoint or a sample leaves the position limits."""
    n = limits.dofs
    q0, q1 = _vec("q0", q0, n), _vec("q1", q1, n)
    v0 = np.zeros(n) if v0 is None else _vec("v0", v0, n)
    a0 = np.zeros(n) if a0 is None else _vec("a0", a0, n)
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise TrajectoryError(f"time step dt must be a positive number of seconds, got {dt!r}")
    for name, q in (("start", q0), ("target", q1)):
        bad = np.flatnonzero((q < limits.lower) | (q > limits.upper))
        if bad.size:
            raise TrajectoryError(f"{name} joint(s) {bad.tolist()} outside the position limits")
    otg = Ruckig(n, dt)
    inp = InputParameter(n)
    inp.current_position, inp.current_velocity, inp.current_acceleration = q0.tolist(), v0.tolist(), a0.tolist()
    inp.target_position, inp.target_velocity, inp.target_acceleration = q1.tolist(), [0.0] * n, [0.0] * n
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    inp.synchronization = Synchronization.Phase
    inp.duration_discretization = DurationDiscretization.Discrete
    traj = Trajectory(n)
    try:
        result = otg.calculate(inp, traj)
    except RuckigError as exc:
        raise TrajectoryError(f"ruckig rejected the segment: {exc}") from None
    if result != Result.Working:
        raise TrajectoryError(f"ruckig could not plan the segment: {result}")
    steps = int(round(traj.duration / dt))
    times = np.arange(steps + 1) * dt
    P, V, A = np.empty((steps + 1, n)), np.empty((steps + 1, n)), np.empty((steps + 1, n))
    for k, t in enumerate(times):
        P[k], V[k], A[k] = traj.at_time(min(float(t), traj.duration))
    if steps and np.max(np.abs(P[-1] - q1)) > 1e-9:
        raise TrajectoryError("ruckig segment does not end at its target")
    P[-1], V[-1], A[-1] = q1, 0.0, 0.0
    # exact extrema of the continuous profile (ruckig ignores min/max_position in this build)
    ext = traj.position_extrema
    lo = np.array([e.min for e in ext])
    hi = np.array([e.max for e in ext])
    bad = np.flatnonzero((lo < limits.lower - 1e-12) | (hi > limits.upper + 1e-12))
    if bad.size:
        raise TrajectoryError(f"segment leaves the position limits of joint(s) {bad.tolist()}")
    return JointTrajectory(float(dt), times, P, V, A)


def chain(*segments: JointTrajectory) -> JointTrajectory:
    """Concatenate segments that start where the previous one ends (same dt); the shared sample
    appears once and times continue."""
    if not segments:
        raise TrajectoryError("chain needs at least one segment")
    dt = segments[0].dt
    parts = [segments[0]]
    for prev, seg in zip(segments, segments[1:]):
        if seg.dt != dt:
            raise TrajectoryError("chained segments must share one time step")
        if np.max(np.abs(seg.positions[0] - prev.positions[-1])) > 1e-9 or np.max(
                np.abs(seg.velocities[0] - prev.velocities[-1])) > 1e-9:
            raise TrajectoryError("a chained segment does not start at the previous segment's end state")
        parts.append(seg)
    P = np.concatenate([parts[0].positions] + [s.positions[1:] for s in parts[1:]])
    V = np.concatenate([parts[0].velocities] + [s.velocities[1:] for s in parts[1:]])
    A = np.concatenate([parts[0].accelerations] + [s.accelerations[1:] for s in parts[1:]])
    return JointTrajectory(dt, np.arange(len(P)) * dt, P, V, A)


def plan_path(configurations: Sequence, limits: JointLimits, dt: float) -> JointTrajectory:
    """Rest-to-rest segments through the joint configurations in order (stopping at each), chained."""
    qs = [np.asarray(q, dtype=float) for q in configurations]
    if len(qs) < 2:
        raise TrajectoryError("a path needs at least two configurations")
    return chain(*(plan_segment(a, b, limits, dt) for a, b in zip(qs, qs[1:])))


def plan_to_tcp_pose(robot: Robot, ik: IKSolver, x: float, y: float, z: float, yaw: float,
                     limits: JointLimits, q_start=None) -> JointTrajectory:
    """Segment from ``q_start`` (default: the robot's measured joints) to the IK solution for the tcp
    pose (x, y, z, yaw) (tool down), seeded at ``q_start``; dt = the simulator's step."""
    q0 = robot.q() if q_start is None else np.asarray(q_start, dtype=float)
    q1 = ik.tcp_pose_to_joints(x, y, z, yaw, q_seed=q0)
    return plan_segment(q0, q1, limits, robot.sim.time_step)


# --------------------------------------------------------------------------------------- execution
@dataclass(frozen=True)
class JointLog:
    """What the robot did: times (N,) (s, from the start of the execution), commanded and measured
    joints (N, 7) (rad), measured velocities (N, 7) (rad/s), gripper opening at the driver (N,) (m).
    Row 0 is the state before the first step."""

    times: np.ndarray
    commanded: np.ndarray
    measured: np.ndarray
    measured_velocity: np.ndarray
    sigma: np.ndarray


def execute(robot: Robot, trajectory: JointTrajectory, settle_steps: int = 0,
            on_step: Callable[[int], bool | None] | None = None) -> JointLog:
    """Step the simulation along ``trajectory``: before step k the arm is commanded to sample k
    (position + velocity feed-forward), then ``settle_steps`` more steps hold the last sample.
    ``on_step(k)`` is called after step k; returning True stops early. The gripper keeps whatever
    command it has."""
    sim = robot.sim
    if abs(trajectory.dt - sim.time_step) > 1e-12:
        raise TrajectoryError(f"trajectory dt {trajectory.dt} s differs from the simulator step {sim.time_step} s")
    n = len(trajectory)
    total = n - 1 + int(settle_steps)
    cmd = np.empty((total + 1, 7))
    meas = np.empty((total + 1, 7))
    vel = np.empty((total + 1, 7))
    sig = np.empty(total + 1)
    meas[0], vel[0] = robot.state()
    cmd[0], sig[0] = trajectory.positions[0], robot.gripper.sigma()
    last = total
    for k in range(1, total + 1):
        i = min(k, n - 1)
        robot.command(trajectory.positions[i], trajectory.velocities[i])
        sim.step()
        meas[k], vel[k] = robot.state()
        cmd[k], sig[k] = trajectory.positions[i], robot.gripper.sigma()
        if on_step is not None and on_step(k):
            last = k
            break
    s = slice(0, last + 1)
    return JointLog(np.arange(last + 1) * sim.time_step, cmd[s], meas[s], vel[s], sig[s])
