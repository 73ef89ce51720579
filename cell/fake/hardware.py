"""A fake cell without a simulator: the caging theory's own quasi-static world (no PyBullet).

It implements every interface of :mod:`cell.core.interfaces` in plain numpy, so the pick pipeline
(cell.pipeline.run_pipeline) can be driven with no physics engine at all: a test proves the seam is
real, and a driver author has a small reference implementation of each device.

* :class:`FakeCamera`: renders an exact depth image of the prism (top face at its height, the table
  elsewhere) by ray casting the calibration's pixels; rgb is a flat shading of the same.
* :class:`FakeArm`: perfect tracking: ``execute`` jumps to each sample (the clock advances by the
  trajectory's duration), the measured state is the command; kinematics = cell.sim.kinematics.UrdfKinematics
  (pure numpy from the robot URDF). Raises Fault('finger-on-object') if a finger disc meets the object
  during a move (checked at every sample).
* :class:`FakeGripper`: sigma follows its command at the commanded speed (a function of the clock). When
  it closes on the object, the object moves as the frictionless quasi-static theory says: the closing
  is the descent of sigma in configuration space (planner.topology's active-set descent on the TRUE
  object), the fingers stop at the grasp the descent reaches, and the object is moved so that the
  gripper, which stays put, holds it in that grasp.
* :class:`FakeClock`, :class:`FakeTruth`, and :class:`FakeCell` bundling them as a CellHardware.

Frames and units: the table frame (z up, table top z = 0), m, rad, s.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from cell.core.camera import CameraCalibration, Frame, default_overhead_camera
from cell.core.config import PARK_Q, TABLE_CENTRE, TABLE_TOP_Z, Fault, Outcome
from cell.core.frames import planar_compose as _compose
from cell.core.frames import planar_inverse as _inverse
from cell.core.frames import planar_rot as _rot
from cell.core.frames import pose_xyz_yaw, yaw_quaternion
from cell.core.gripper_params import GripperParams
from cell.core.interfaces import CellHardware, FingerContact, JointState
from planner import analyze
from planner.contour import Contour
from planner.descent import report_descender
from planner.offset import offset_contour

__all__ = ["FakeCamera", "FakeArm", "FakeGripper", "FakeClock", "FakeTruth", "FakeCell"]

log = logging.getLogger(__name__)


class FakeClock:
    """Fake time: ``tick()`` advances one period; ``wait(s)`` advances s."""

    def __init__(self, period: float = 1.0 / 240.0):
        self._period = float(period)
        self.t = 0.0

    @property
    def period(self) -> float:
        return self._period

    def tick(self) -> None:
        self.t += self._period

    def wait(self, seconds: float) -> None:
        self.t += max(0.0, float(seconds))

    def now(self) -> float:
        return self.t


class FakeTruth:
    """The object's true pose: its frame (x, y, theta) on the table and a lift height z (m)."""

    def __init__(self, pose, height: float):
        self.pose = tuple(float(v) for v in pose)
        self.height = float(height)
        self.z = TABLE_TOP_Z

    def object_pose(self) -> tuple[float, float, float, float]:
        return (*self.pose, self.z)

    def object_state(self) -> tuple[np.ndarray, np.ndarray]:
        x, y, th = self.pose
        return np.array([x, y, self.z + self.height / 2]), np.array(yaw_quaternion(th))


class FakeCamera:
    """Exact ray-cast depth of a prism of ``contour`` (object frame) posed by ``truth``."""

    def __init__(self, calibration: CameraCalibration, contour: Contour, truth: FakeTruth):
        self._cal = calibration
        self._contour = contour
        self._truth = truth

    @property
    def calibration(self) -> CameraCalibration:
        return self._cal

    def capture(self) -> Frame:
        cal = self._cal
        v, u = np.mgrid[0:cal.height, 0:cal.width]
        d = cal.rays(u.astype(float), v.astype(float))           # camera-z-normalised world directions
        x, y, th = self._truth.pose
        h = TABLE_TOP_Z + self._truth.height
        Z_top = (h - cal.t[2]) / d[..., 2]
        P = cal.t[:2] + Z_top[..., None] * d[..., :2]           # hit points of the top face's plane
        local = (P - [x, y]) @ _rot(th)                          # object frame
        inside = self._contour.contains(local.reshape(-1, 2)).reshape(P.shape[:2])
        Z_table = (TABLE_TOP_Z - cal.t[2]) / d[..., 2]
        depth = np.where(inside, Z_top, Z_table)
        rgb = np.where(inside[..., None], np.array([200, 90, 50], np.uint8), np.array([180, 150, 115], np.uint8))
        return Frame(rgb.astype(np.uint8), depth.astype(float), np.where(inside, 1, 0).astype(np.int32))


class FakeGripper:
    """The one-parameter gripper of ``params``; see the module doc for the closing."""

    def __init__(self, params: GripperParams, clock: FakeClock, cell: FakeCell):
        self._params = params
        self.planner = params.planner_gripper()
        self._clock = clock
        self._cell = cell
        self._from, self._to, self._speed, self._t0 = params.sigma_max, params.sigma_max, 1.0, 0.0
        self._block = -math.inf
        self.grasp_contacts: dict = {}
        self.moves: list[tuple[float, float]] = []

    @property
    def params(self) -> GripperParams:
        return self._params

    @property
    def sigma_lower(self) -> float:
        return float(self._params.sigma_lower)

    @property
    def max_force(self) -> float:
        return float(self.params.finger_effort)

    @property
    def max_speed(self) -> float:
        return float(self.params.finger_velocity)

    def sigma(self) -> float:
        dt = self._clock.now() - self._t0
        if self._to >= self._from:
            return min(self._to, self._from + self._speed * dt)
        return max(self._to, self._block, self._from - self._speed * dt)

    def move(self, sigma: float, speed: float, force: float) -> None:
        if not (self.sigma_lower - 1e-12 <= sigma <= self._params.sigma_max + 1e-12):
            raise ValueError(f"sigma {sigma} m outside the stroke [{self.sigma_lower}, {self._params.sigma_max}]")
        if not (speed > 0 and force > 0):
            raise ValueError("gripper speed and force must be positive")
        s_now = self.sigma()
        self._from, self._to, self._speed, self._t0 = s_now, float(sigma), float(speed), self._clock.now()
        self._block = -math.inf
        self.grasp_contacts = {}
        self.moves.append((float(sigma), float(speed)))
        if sigma < s_now:
            self._block, self.grasp_contacts = self._cell.close_on_object(s_now)

    def finger_positions(self) -> np.ndarray:
        x, y, z, yaw = pose_xyz_yaw(*self._cell.arm.tcp_pose())
        F = self.planner.fingers(np.array([x, y, yaw]), self.sigma())
        return np.column_stack([F, np.full(len(F), z)])

    def contacts(self) -> list[FingerContact]:
        if not self.grasp_contacts or self.sigma() > self._block + 1e-12:
            return []
        F = self.finger_positions()
        out = []
        for k, s in self.grasp_contacts.items():
            pt = self._cell.world_point(s)
            out.append(FingerContact(int(k), 1.0, (float(pt[0]), float(pt[1]), float(F[k, 2]))))
        return out


class FakeArm:
    """Perfect-tracking arm over a numpy kinematic model (see the module doc)."""

    def __init__(self, kinematics, clock: FakeClock, cell: FakeCell, q0=PARK_Q):
        self._kin = kinematics
        self._clock = clock
        self._cell = cell
        self.q = np.array(q0, dtype=float)
        self.executed: list = []

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self._kin.joint_names)

    @property
    def lower(self) -> np.ndarray:
        return self._kin.lower

    @property
    def upper(self) -> np.ndarray:
        return self._kin.upper

    @property
    def kinematics(self):
        return self._kin

    @property
    def limits(self):
        from cell.core.config import CellLayout
        from cell.pipeline.motion import JointLimits

        lay = CellLayout()
        return JointLimits(self._kin.lower, self._kin.upper, lay.joint_velocity_limits, lay.joint_acceleration_limits,
                           lay.joint_jerk_limits)

    def joint_state(self) -> JointState:
        return JointState(self.q.copy(), np.zeros_like(self.q), self.q.copy(), self._clock.now())

    def execute(self, trajectory, settle_s: float = 0.0) -> None:
        if abs(trajectory.dt - self._clock.period) > 1e-12:
            raise ValueError(f"trajectory dt {trajectory.dt} s differs from the control period {self._clock.period} s")
        if np.max(np.abs(trajectory.positions[0] - self.q)) > 1e-9:
            raise ValueError("trajectory does not start at the commanded position")
        self.executed.append(trajectory)
        for i in range(1, len(trajectory)):
            self.q = np.array(trajectory.positions[i], dtype=float)
            self._clock.tick()
            self._cell.check_clear()
        self._clock.wait(settle_s)

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self._kin.fk(self.q)


class FakeCell:
    """A quasi-static frictionless cell holding one prism (``contour`` in its object frame, m) at
    ``pose`` (x, y, theta) with ``height`` (m), for the gripper ``params``. ``hardware`` is the
    CellHardware to hand to cell.pipeline.run_pipeline; ``phases`` lists the announced phases.
    ``displacement`` (x, y, theta) moves the object after the perception (a rigid motion applied to its
    pose, table frame) to exercise the pipeline's failure paths."""

    def __init__(self, contour: Contour, pose=(*TABLE_CENTRE, 0.0), height: float = 0.03,
                 params: GripperParams | None = None, calibration: CameraCalibration | None = None,
                 kinematics=None, period: float = 1.0 / 240.0):
        from cell.sim.kinematics import UrdfKinematics

        self.contour = contour
        self.params = params or GripperParams()
        self.clock = FakeClock(period)
        self.truth = FakeTruth(pose, height)
        cal = calibration or default_overhead_camera(TABLE_TOP_Z, pose[:2], 0.7)
        self.camera = FakeCamera(cal, contour, self.truth)
        self.arm = FakeArm(kinematics or UrdfKinematics.for_gripper(self.params), self.clock, self)
        self.gripper = FakeGripper(self.params, self.clock, self)
        self.phases: list[str] = []
        self.lifting = False
        self._grown = offset_contour(contour, self.params.finger_radius)
        self._report = None
        self.hardware = CellHardware(self.camera, self.arm, self.gripper, self.clock, self, self.truth)

    # ------------------------------------------------------------------ listener
    def phase(self, name: str) -> None:
        self.phases.append(name)
        if name == "lift":
            self.lifting = True
            self._lift_z0 = float(self.arm.tcp_pose()[0][2])

    # ------------------------------------------------------------------ world
    def world_point(self, s: float) -> np.ndarray:
        """World (x, y) of the object surface point under the finger centre at parameter s of the grown
        contour (object at its current pose)."""
        n = self._grown.normal(np.array([s]))[0]
        p = self._grown.eval(np.array([s]))[0] - self.params.finger_radius * n / np.linalg.norm(n)
        x, y, th = self.truth.pose
        return _rot(th) @ p + [x, y]

    def _relative_config(self) -> np.ndarray:
        """The gripper's (x, y, theta) in the object's frame."""
        x, y, _, yaw = pose_xyz_yaw(*self.arm.tcp_pose())
        return np.array(_compose(_inverse(self.truth.pose), (x, y, yaw)))

    def check_clear(self) -> None:
        """Fault('finger-on-object') if a finger disc meets the object (not while holding it)."""
        if self.gripper.grasp_contacts:
            if self.lifting:
                self.truth.z = TABLE_TOP_Z + float(self.arm.tcp_pose()[0][2]) - self._lift_z0
            return
        if float(self.arm.tcp_pose()[0][2]) >= self.truth.z + self.truth.height:
            return   # the fingertips (at the tcp) are above the object's top face
        g = self.gripper.planner
        F = g.fingers(self._relative_config(), self.gripper.sigma())
        d, _ = self._grown.signed_distance(F)
        if np.min(d) <= 0:
            k = int(np.argmin(d))
            raise Fault(Outcome.FINGER_ON_OBJECT, f"finger {k + 1} landed on the object "
                                                  f"({-np.min(d) * 1e3:.2f} mm deep) at t = {self.clock.now():.3f} s")

    def close_on_object(self, sigma_start: float) -> tuple[float, dict]:
        """The closing from the current configuration: descend sigma over the true object's contact
        strata; move the object so that the gripper (fixed) holds it in the reached configuration.
        Returns (blocking sigma (m), touching fingers {finger: contour parameter})."""
        if self._report is None:
            self._report = analyze(self._grown, self.gripper.planner)
        q0 = np.r_[self._relative_config(), sigma_start]
        res = report_descender(self._report, self._grown).run(q0, {})
        if res.label < 0 or not res.contacts:
            log.info("fake closing found no grasp (label %d): the fingers close on nothing", res.label)
            return -math.inf, {}
        g = self.gripper.planner
        # the descent may report a relabelled copy of the configuration: take the copy nearest the start
        # (the physical fingers keep their labels) and carry the touching fingers over to it
        period = g.symmetry_period
        th = res.pose[2] + period * round((q0[2] - res.pose[2]) / period) if g.copies > 1 else res.pose[2]
        P_f = (float(res.pose[0]), float(res.pose[1]), float(th))
        F_rep = g.fingers(np.array(res.pose), res.sigma)
        F_new = g.fingers(np.array(P_f), res.sigma)
        contacts = {}
        for j in range(len(F_new)):
            i = int(np.argmin(np.linalg.norm(F_rep - F_new[j], axis=1)))
            if i in res.contacts:
                contacts[j] = float(res.contacts[i])
        # gripper G (world) fixed; relative config P_f = O'^-1 G  =>  O' = G P_f^-1
        x, y, _, yaw = pose_xyz_yaw(*self.arm.tcp_pose())
        self.truth.pose = _compose((x, y, yaw), _inverse(P_f))
        return float(res.sigma), contacts
