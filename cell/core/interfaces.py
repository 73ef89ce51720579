"""The hardware-shaped interfaces between the pick pipeline and a cell (simulated or real).

The pipeline (:mod:`cell.pipeline`) talks to a cell only through these small protocols; the PyBullet
cell (:mod:`cell.pick`) implements them, a real cell's drivers would too, and the tests drive the
pipeline with a fake cell that never imports PyBullet (tests/cell/test_pipeline_fake.py).

* :class:`Camera`: an RGB-D camera: ``calibration`` (intrinsics + pose, cell.core.camera.CameraCalibration)
  and ``capture() -> Frame`` (rgb (H, W, 3) uint8, depth (H, W) metres along the optical axis).
* :class:`Arm`: the arm: joint state, limits (position, velocity, acceleration, jerk), a kinematic model,
  ``execute(trajectory)`` of a timed joint trajectory (one sample per control period) and the measured tcp pose.
* :class:`Gripper`: the one-parameter gripper: read / command the opening sigma at a speed with a
  force limit, the finger state (positions, contacts with the workpiece).
* :class:`Clock`: the cell's control period and ``tick()`` / ``wait(s)`` (a simulator steps, hardware
  sleeps).
* :class:`PhaseListener`: told when the pick enters a phase (``transfer``, ``descent``, ``closing``,
  ``grasp-settle``, ``lift``, ``hold``); the simulated cell switches its disturbances and contact
  watch there, a real cell may log or arm its safety monitors.
* :class:`ObjectTruth`: ground truth of the workpiece's pose (the simulator knows it; a real cell may
  have an external tracker or nothing: then the evaluation trusts the perception).

A device signals a run-ending event (a protective stop on contact, a physics blow-up) by raising
cell.core.config.Fault with the matching Outcome.

Frames and units: the table frame (z up, table top z = 0), metres, radians, seconds, newtons.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from cell.core.camera import CameraCalibration, Frame
from cell.core.gripper_params import GripperParams

__all__ = ["Camera", "Arm", "Gripper", "Clock", "PhaseListener", "ObjectTruth", "KinematicModel",
           "JointState", "FingerContact", "CellHardware", "PHASES"]

#: the phases of a pick, in order (PhaseListener.phase names; cell.bench.recording.PHASES)
PHASES = ("settle", "perception", "transfer", "descent", "closing", "grasp-settle", "lift", "hold")


@dataclass(frozen=True)
class JointState:
    """Arm joint state: measured positions q (n,) rad, velocities dq (n,) rad/s, and the position the
    controller is commanded to hold (q_cmd (n,) rad: where a new trajectory must start), at time t (s)."""

    q: np.ndarray
    dq: np.ndarray
    q_cmd: np.ndarray
    t: float


@dataclass(frozen=True)
class FingerContact:
    """One touching contact of a finger (0-based, the gripper's order) with the workpiece: normal force
    (N) and contact point (world, m; None if the gripper cannot tell where)."""

    finger: int
    normal_force: float
    position: tuple[float, float, float] | None = None


@runtime_checkable
class KinematicModel(Protocol):
    """The arm's kinematic model: joint limits ``lower``/``upper`` (n,) rad, ``fk(q) -> (position (3,),
    quaternion (x, y, z, w))`` of the tcp in the table frame, ``jacobian(q) -> (6, n)`` (linear rows
    first), ``ik_call(position, quaternion, q_start) -> q`` (one local IK solve; cell.pipeline.motion.IKSolver
    checks and retries)."""

    lower: np.ndarray
    upper: np.ndarray

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]: ...

    def jacobian(self, q) -> np.ndarray: ...

    def ik_call(self, position, quaternion, q_start) -> np.ndarray: ...


@runtime_checkable
class Camera(Protocol):
    """An RGB-D camera with a known calibration."""

    @property
    def calibration(self) -> CameraCalibration: ...

    def capture(self) -> Frame: ...


@runtime_checkable
class Arm(Protocol):
    """A position-controlled arm. ``execute`` follows the samples of a cell.pipeline.motion.JointTrajectory (one
    per control period, starting at the commanded hold position), then holds the last sample for
    ``settle_s``; it returns when done (or raises cell.core.config.Fault on a protective stop)."""

    @property
    def joint_names(self) -> tuple[str, ...]: ...

    @property
    def lower(self) -> np.ndarray: ...

    @property
    def upper(self) -> np.ndarray: ...

    @property
    def kinematics(self) -> KinematicModel: ...

    @property
    def limits(self):
        """The arm's joint limits (cell.pipeline.motion.JointLimits: position, velocity, acceleration, jerk)."""
        ...

    def joint_state(self) -> JointState: ...

    def execute(self, trajectory, settle_s: float = 0.0) -> None: ...

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]: ...


@runtime_checkable
class Gripper(Protocol):
    """The one-parameter gripper (sigma = the opening, docs/formats.md). ``move(sigma, speed, force)``
    starts a move (returns at once); the drive stops where the fingers are blocked at ``force`` (N, at
    most ``max_force``; speed at most ``max_speed`` m/s). Stroke: [sigma_lower, params.sigma_max].
    ``finger_positions()``: finger centres (n, 3), table frame, from the gripper's state estimate.
    ``contacts()``: touching contacts with the workpiece."""

    @property
    def params(self) -> GripperParams: ...

    @property
    def sigma_lower(self) -> float: ...

    @property
    def max_force(self) -> float:
        """The drive's largest force limit (N)."""
        ...

    @property
    def max_speed(self) -> float:
        """The drive's largest speed (m/s of sigma)."""
        ...

    def sigma(self) -> float: ...

    def move(self, sigma: float, speed: float, force: float) -> None: ...

    def finger_positions(self) -> np.ndarray: ...

    def contacts(self) -> Sequence[FingerContact]: ...


@runtime_checkable
class Clock(Protocol):
    """The cell's control clock: ``period`` (s); ``tick()`` waits one period; ``wait(s)``; ``now()`` (s)."""

    @property
    def period(self) -> float: ...

    def tick(self) -> None: ...

    def wait(self, seconds: float) -> None: ...

    def now(self) -> float: ...


@runtime_checkable
class PhaseListener(Protocol):
    """Told when the pick enters a phase (one of PHASES)."""

    def phase(self, name: str) -> None: ...


@runtime_checkable
class ObjectTruth(Protocol):
    """Ground truth of the workpiece: ``object_pose() -> (x, y, theta, z)`` of its frame, and
    ``object_state() -> (centre of mass (3,), quaternion (4,))``, table frame."""

    def object_pose(self) -> tuple[float, float, float, float]: ...

    def object_state(self) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class CellHardware:
    """What the pipeline drives: camera, arm, gripper and clock; optionally a phase listener and the
    workpiece's ground truth (None on a cell without it)."""

    camera: Camera
    arm: Arm
    gripper: Gripper
    clock: Clock
    events: PhaseListener | None = None
    truth: ObjectTruth | None = None

    def __post_init__(self):
        for name, proto in (("camera", Camera), ("arm", Arm), ("gripper", Gripper), ("clock", Clock)):
            if not isinstance(getattr(self, name), proto):
                raise TypeError(f"{name} does not implement cell.core.interfaces.{proto.__name__}")
        if self.events is not None and not isinstance(self.events, PhaseListener):
            raise TypeError("events does not implement cell.core.interfaces.PhaseListener")
        if self.truth is not None and not isinstance(self.truth, ObjectTruth):
            raise TypeError("truth does not implement cell.core.interfaces.ObjectTruth")

    def phase(self, name: str) -> None:
        """Announce a phase to the listener (if any)."""
        if name not in PHASES:
            raise ValueError(f"unknown phase {name!r} (known: {', '.join(PHASES)})")
        if self.events is not None:
            self.events.phase(name)
