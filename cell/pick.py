"""The simulated pick cell (PyBullet) and ``run_pick``: one pick, end to end.

The pick pipeline itself (perceive -> plan -> motion -> approach -> close -> evaluate -> lift ->
classify) lives in :mod:`cell.pipeline` and drives the cell only through the hardware-shaped
interfaces of :mod:`cell.interfaces`. This module is the PyBullet side: :class:`Cell` builds the cell
from a PickConfig (its CellLayout: robot base, table, camera mount, camera calibration; the object to
pick and further objects), implements the interfaces (:class:`SimCamera`, :class:`SimArm`,
:class:`SimGripperDevice`, :class:`SimClock`, :class:`SimTruth`), runs the disturbances (displacement
after planning, table shake and pushes during descent and closing), watches physics sanity and
robot-object contact, records the run's telemetry (cell.recording) and writes the report images.

Entry point: ``run_pick(PickConfig(...), keep_log=False) -> PickResult`` (never raises for a failed run).
With ``keep_log`` (or ``config.record``) the result carries the recorded run (``result.log``, a
cell.recording.RunLog) and the commissioning checks computed from it (``result.checks``).

Frames and units: metres, radians, seconds; the world is the table frame (z up, table top z = 0).

Physics set-up (measured on this stack): collision margin 1e-4 m on the object, fingers
and table; finger contacts frictionless by default (lateral, spinning and rolling friction 0). PyBullet
multiplies the two bodies' friction coefficients, so the object's own coefficient is 1 and
``finger_friction`` / ``table_friction`` are the contact coefficients. The caging theory is planar:
a frictionless finger cannot lift a vertical-walled prism, so for the lift the finger pads get
``lift_friction`` (default 1.0; None keeps the closing friction, and then the lift fails).

Outcomes (:class:`Outcome`):

* ``grasped-predicted``: after closing, the configuration belongs to the planned immobilizing grasp
  (nearest grasp of the report, relabelled copies included), sigma within ``sigma_tolerance`` of its
  sigma_0, the gripper pose relative to the object within ``position_tolerance`` and the grasp's angle
  tolerance (scaled to how steeply sigma rises with rotation there), and the lift held.
* ``grasped-other``: the lift held but the configuration is another grasp or off the prediction.
* ``lost``: the lift did not hold (or the fingers closed on nothing).
* ``finger-on-object``: the robot touched the object before closing (a finger landed on it).
* ``ik-failure``: a target pose cannot be reached (IK or trajectory limits).
* ``physics-failure``: the object was launched (speed, spin or height beyond sane bounds) or fell through.
* ``perception-failure``: the camera does not show the object fully in view (or several objects and no
  ``pick_near``), or the fit failed.
* ``plan-failure``: the planner found no usable grasp / target (object too large, no grasp, too tall).
* ``error``: an unexpected exception (a bug): its type and message.
"""
from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np

from . import config as _config
from .camera import CameraCalibration, CameraNoise, Frame, default_overhead_camera, render
from .config import (GRIPPER_DEFAULTS, MESH_MARGIN, PARK_Q, SETUP_FAILURES, TABLE_CENTRE, TABLE_TOP_Z,  # noqa: F401
                     CellLayout, ConfigError, Fault, ObjectSpec, Outcome, PickConfig, Vibration, gui_available,
                     make_gripper_params, object_contour)
from .gripper_model import GripperParams, TableParams, CameraMountParams
from .interfaces import PHASES, CellHardware, FingerContact, JointState
from .motion import JointLimits, JointTrajectory, TrajectoryError
from .objects import MESHES, object_pose, spawn_mesh, spawn_prism
from .pipeline import (ClosingLog, GraspEvaluation, LiftCheck, MotionPlan, PerceptionState,  # noqa: F401
                       PickPlan, PickResult, PipelineRun, PlanError, approach, classify, close_gripper,
                       evaluate_grasp, grasp_angle_tolerance, lift_object, motion_since_perception,
                       perceive_object, plan_motion, plan_pick, run_pipeline, _apply, _compose, _inverse, _rot)
from .robot import Robot, joint_maps
from .sim import Simulator
from ._bullet import import_pybullet

p = import_pybullet()   # the build banner silenced (cell._bullet)

__all__ = [
    "Outcome", "Vibration", "PickConfig", "CellLayout", "ObjectSpec", "ConfigError", "PlanError", "Fault",
    "PickPlan", "MotionPlan", "ClosingLog", "GraspEvaluation", "LiftCheck", "PickResult", "Cell",
    "GRIPPER_DEFAULTS", "PARK_Q", "run_pick", "build_cell", "perceive_object", "plan_pick",
    "apply_displacement", "plan_motion", "approach", "close_gripper", "evaluate_grasp", "lift_object",
    "classify", "grasp_angle_tolerance", "gui_available", "make_gripper_params", "object_contour",
    "MESH_MARGIN", "SETUP_FAILURES", "PerceptionState", "SimCamera", "SimArm", "SimGripperDevice", "SimClock",
    "SimTruth", "CONTACT_CHANNELS",
]

log = logging.getLogger(__name__)

_Fault = Fault

#: PyBullet's contact manifolds also hold points that are still apart (up to the contact processing
#: threshold): a point counts as touching when its separation is at most this (m) or it carries force
_TOUCH_DISTANCE = 5e-5

# physics sanity bounds for the object (else: physics-failure)
_MAX_SPEED = 2.0          # m/s
_MAX_SPIN = 60.0          # rad/s
_MAX_HEIGHT = 0.6         # m above the table
_MIN_HEIGHT = -0.05       # m (fell through the table)

#: the robot contact channels of the recorded telemetry (cell.recording.RunLog ``contacts``)
CONTACT_CHANNELS = ("arm-table", "gripper-table", "arm-mount", "gripper-mount", "robot-other-objects",
                    "arm-workpiece", "fingers-workpiece")


def _touching_point(cp) -> bool:
    return cp[8] <= _TOUCH_DISTANCE or cp[9] > 0.0


# =========================================================================================== the devices
class SimCamera:
    """The overhead RGB-D camera (cell.interfaces.Camera): renders the cell with seeded depth noise."""

    def __init__(self, cell: "Cell", calibration: CameraCalibration, depth_noise: float):
        self._cell = cell
        self._calibration = calibration
        self._noise = CameraNoise(depth_sigma=depth_noise) if depth_noise > 0 else None
        self.last_frame: Frame | None = None

    @property
    def calibration(self) -> CameraCalibration:
        return self._calibration

    def capture(self) -> Frame:
        c = self._cell
        frame = render(c.sim.client, self._calibration, noise=self._noise, rng=c.rng if self._noise else None)
        self.last_frame = frame
        return frame


class SimArm:
    """The iiwa (cell.interfaces.Arm): position control along a trajectory, one sample per physics step."""

    def __init__(self, cell: "Cell", robot: Robot):
        self._cell = cell
        self.robot = robot
        self.q_cmd = np.asarray(robot.q(), dtype=float)
        self.dq_cmd = np.zeros(7)

    @property
    def joint_names(self) -> tuple[str, ...]:
        from .gripper_model import ARM_JOINTS

        return tuple(ARM_JOINTS)

    @property
    def lower(self) -> np.ndarray:
        return self.robot.lower

    @property
    def upper(self) -> np.ndarray:
        return self.robot.upper

    @property
    def kinematics(self):
        return self.robot.kinematics

    @property
    def limits(self) -> JointLimits:
        lay = self._cell.config.layout
        return JointLimits(self.robot.lower, self.robot.upper, lay.joint_velocity_limits,
                           lay.joint_acceleration_limits, lay.joint_jerk_limits)

    def hold(self, q) -> None:
        """Command the arm to hold joints ``q`` (7,)."""
        self.command(q, None)

    def command(self, q, dq=None) -> None:
        self.q_cmd = np.array(q, dtype=float)
        self.dq_cmd = np.zeros(7) if dq is None else np.array(dq, dtype=float)
        self.robot.command(self.q_cmd, self.dq_cmd)

    def joint_state(self) -> JointState:
        q, dq = self.robot.state()
        return JointState(q, dq, self.q_cmd.copy(), self._cell.sim.time)

    def execute(self, trajectory: JointTrajectory, settle_s: float = 0.0) -> None:
        cell = self._cell
        if abs(trajectory.dt - cell.sim.time_step) > 1e-12:
            raise TrajectoryError(f"trajectory dt {trajectory.dt} s differs from the control period "
                                  f"{cell.sim.time_step} s")
        for i in range(1, len(trajectory)):
            self.command(trajectory.positions[i], trajectory.velocities[i])
            cell.step()
        self.command(trajectory.positions[-1])
        cell.step(int(round(settle_s / cell.sim.time_step)))

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.tcp_pose()


class SimGripperDevice:
    """The coupled one-parameter gripper (cell.interfaces.Gripper) on the simulated arm; ``contacts()``
    reports touching finger contacts with the workpiece only."""

    def __init__(self, cell: "Cell", robot: Robot):
        self._cell = cell
        self.sim_gripper = robot.gripper
        self.sigma_cmd = float(self.sim_gripper.sigma())

    @property
    def params(self) -> GripperParams:
        return self.sim_gripper.params

    @property
    def sigma_lower(self) -> float:
        return float(self.sim_gripper.params.sigma_lower)

    @property
    def max_force(self) -> float:
        return float(self.params.finger_effort)

    @property
    def max_speed(self) -> float:
        return float(self.params.finger_velocity)

    def sigma(self) -> float:
        return float(self.sim_gripper.sigma())

    def move(self, sigma: float, speed: float, force: float) -> None:
        self.sim_gripper.set_sigma(sigma, speed=speed, force=force)
        self.sigma_cmd = float(sigma)

    def finger_positions(self) -> np.ndarray:
        return self.sim_gripper.finger_positions("world")

    def contacts(self) -> list[FingerContact]:
        body = self._cell.object
        return [FingerContact(c.finger, c.normal_force, tuple(c.position)) for c in self.sim_gripper.contacts()
                if c.body == body and (c.distance <= _TOUCH_DISTANCE or c.normal_force > 0.0)]


class SimClock:
    """Simulated time (cell.interfaces.Clock): one tick = one physics step of the cell."""

    def __init__(self, cell: "Cell"):
        self._cell = cell

    @property
    def period(self) -> float:
        return self._cell.sim.time_step

    def tick(self) -> None:
        self._cell.step()

    def wait(self, seconds: float) -> None:
        self._cell.step(int(round(seconds / self._cell.sim.time_step)))

    def now(self) -> float:
        return self._cell.sim.time


class SimTruth:
    """The simulator's ground truth of the workpiece (cell.interfaces.ObjectTruth)."""

    def __init__(self, cell: "Cell"):
        self._cell = cell

    def object_pose(self) -> tuple[float, float, float, float]:
        return self._cell.object_pose()

    def object_state(self) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = p.getBasePositionAndOrientation(self._cell.object, physicsClientId=self._cell.sim.client)
        return np.array(pos), np.array(orn)


# =========================================================================================== the cell
class _ShakeTable:
    """A table on a two-axis prismatic stage (x then y) driven by position control: shaking it moves the
    object by real contact friction. Same box and top height as Simulator.load_table."""

    def __init__(self, sim: Simulator, friction: float, params: TableParams = TableParams(),
                 centre=(*TABLE_CENTRE, TABLE_TOP_Z), mass: float = 30.0):
        c = sim.client
        he = [params.size_x / 2, params.size_y / 2, params.thickness / 2]
        off = [0.0, 0.0, -params.thickness / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=he, collisionFramePosition=off, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=he, visualFramePosition=off,
                                  rgbaColor=[0.72, 0.6, 0.45, 1.0], physicsClientId=c)
        self.body = p.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1, basePosition=list(centre),
            linkMasses=[1.0, mass], linkCollisionShapeIndices=[-1, col], linkVisualShapeIndices=[-1, vis],
            linkPositions=[[0, 0, 0], [0, 0, 0]], linkOrientations=[[0, 0, 0, 1]] * 2,
            linkInertialFramePositions=[[0, 0, 0], off], linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
            linkParentIndices=[0, 1], linkJointTypes=[p.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[1, 0, 0], [0, 1, 0]], useMaximalCoordinates=False, physicsClientId=c)
        self.sim = sim
        # two calls: with collisionMargin in the same call PyBullet 3.2.7 applies a LINK's friction to the base
        p.changeDynamics(self.body, 1, collisionMargin=1e-4, physicsClientId=c)
        p.changeDynamics(self.body, 1, lateralFriction=float(friction), physicsClientId=c)
        self.command((0.0, 0.0), (0.0, 0.0))

    def command(self, xy, vxy) -> None:
        for j in (0, 1):
            p.setJointMotorControl2(self.body, j, p.POSITION_CONTROL, targetPosition=float(xy[j]),
                                    targetVelocity=float(vxy[j]), force=5000.0, positionGain=0.5,
                                    velocityGain=1.0, physicsClientId=self.sim.client)

    def offset(self) -> np.ndarray:
        st = p.getJointStates(self.body, [0, 1], physicsClientId=self.sim.client)
        return np.array([st[0][0], st[1][0]])


class Cell:
    """The simulated cell of one run, laid out by ``config.layout``: simulator, table, camera mount, robot
    (parked), the object to pick (``object``), further objects (``others``), the camera.

    ``hardware`` is the CellHardware the pipeline drives (camera, arm, gripper, clock; the cell is the
    phase listener; ground truth). :meth:`step` is the only way physics advances: before each step it
    applies the disturbances (table shake, pushes) when ``disturb`` is set; after it, it checks the
    object's physics bounds, watches for robot-object contact when ``watch_contacts`` is set, samples
    the telemetry when ``telemetry`` is attached and records a GIF frame when a recorder is attached."""

    def __init__(self, config: PickConfig):
        self.config = config
        self.params: GripperParams = config.params
        self.sim = Simulator(gui=config.gui, time_step=config.time_step, seed=config.seed,
                             solver_iterations=config.solver_iterations)
        self.robot = None
        try:
            self._build(config)
        except BaseException:
            self.close()
            raise

    def _build(self, config: PickConfig) -> None:
        c = self.sim.client
        self.rng = self.sim.rng
        vib = config.vibration
        lay: CellLayout = config.layout
        table = TableParams(size_x=lay.table_size[0], size_y=lay.table_size[1], thickness=lay.table_thickness)
        top = (*lay.table_centre, TABLE_TOP_Z)
        if vib.shaking:
            self.shaker = _ShakeTable(self.sim, config.table_friction, table, top)
            self.table = self.shaker.body
        else:
            self.shaker = None
            self.table = self.sim.load_table(table, top, lateral_friction=config.table_friction)
            p.changeDynamics(self.table, -1, collisionMargin=1e-4, physicsClientId=c)
        self.mount = None
        if lay.camera_mount is not None:
            mx, my, myaw = lay.camera_mount
            self.mount = self.sim.load_camera_mount(
                CameraMountParams(height=lay.camera_mount_height, bar_length=lay.camera_bar_length),
                (mx, my, TABLE_TOP_Z), myaw)
        bx, by, bz, byaw = lay.robot_base
        self.robot = Robot(self.sim, self.params, base_position=(bx, by, bz), base_yaw=byaw, q_init=PARK_Q,
                           collision_margin=1e-4, finger_friction=config.finger_friction)
        self.object = _spawn_object(self.sim, config)
        self.others = [_spawn_object(self.sim, config, spec) for spec in config.extra_objects]
        centre = config.camera_center if config.camera_center is not None else lay.table_centre
        cal = lay.camera if lay.camera is not None else default_overhead_camera(TABLE_TOP_Z, centre,
                                                                                 config.camera_distance)
        self.camera = SimCamera(self, cal, config.depth_noise)
        self.arm = SimArm(self, self.robot)
        self.gripper = SimGripperDevice(self, self.robot)
        self.clock = SimClock(self)
        self.truth = SimTruth(self)
        self.hardware = CellHardware(self.camera, self.arm, self.gripper, self.clock, self, self.truth)
        self.current_phase = "settle"
        self.telemetry = None         # cell.recording.TelemetryBuffer when the run is recorded
        _, links = joint_maps(c, self.robot.body)
        self._gripper_links = frozenset(j for name, j in links.items() if not name.startswith("lbr_iiwa_link"))
        # disturbances: the shake direction and every push are drawn from the run's generator, in step order
        self.shake_dir = float(vib.direction) if vib.direction is not None else float(self.rng.uniform(0, 2 * np.pi))
        self.disturb = False
        self._disturb_t = 0.0
        self._envelope = 0.0
        self._push_left = 0
        self._push_vec = np.zeros(3)
        self.watch_contacts = False
        self.recorder = None          # cell.render.FrameRecorder (GIF frames) when images are asked for
        self.recorder_hi = None       # a viewing camera at 640x480 on the fingers (grasp.png)
        self.max_speed_seen = 0.0

    @property
    def calibration(self) -> CameraCalibration:
        """The overhead camera's (true) calibration."""
        return self.camera.calibration

    @property
    def last_frame(self) -> Frame | None:
        """The last overhead camera frame (for the report images)."""
        return self.camera.last_frame

    # ------------------------------------------------------------------ phases (cell.interfaces.PhaseListener)
    def phase(self, name: str) -> None:
        """The pipeline enters a phase: switch the contact watch, the disturbances and the lift friction."""
        self.current_phase = name
        if name == "transfer":
            self.watch_contacts = True
        elif name == "descent":
            self.set_disturbances(True)
        elif name == "closing":
            self.watch_contacts = False
        elif name == "grasp-settle":
            self.set_disturbances(False)
            self.settle_disturbances()
        elif name == "lift" and self.config.lift_friction is not None:
            self.robot.gripper.set_finger_friction(self.config.lift_friction)

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            if self.disturb or self._envelope > 0:
                self._apply_disturbances()
            self.sim.step()
            if self.telemetry is not None:
                self._sample()
            self._check_physics()
            if self.watch_contacts:
                self._check_contacts()
            if self.recorder is not None:
                self.recorder.maybe_capture(self.sim.time)

    def _apply_disturbances(self) -> None:
        vib, dt = self.config.vibration, self.sim.time_step
        ramp = max(vib.ramp, dt)
        self._envelope = min(1.0, self._envelope + dt / ramp) if self.disturb else max(0.0, self._envelope - dt / ramp)
        self._disturb_t += dt
        if self.shaker is not None:
            w = 2 * np.pi * vib.frequency
            t = self._disturb_t
            a = vib.amplitude * self._envelope
            u = np.array([math.cos(self.shake_dir), math.sin(self.shake_dir)])
            self.shaker.command(a * math.sin(w * t) * u, a * w * math.cos(w * t) * u)
        if vib.pushing and self.disturb:
            if self._push_left <= 0:
                if self.rng.uniform() < vib.push_rate * dt:
                    ang = self.rng.uniform(0, 2 * np.pi)
                    self._push_vec = vib.push_force * np.array([math.cos(ang), math.sin(ang), 0.0])
                    self._push_left = max(1, int(round(vib.push_duration / dt)))
            if self._push_left > 0:
                pos, _ = p.getBasePositionAndOrientation(self.object, physicsClientId=self.sim.client)
                p.applyExternalForce(self.object, -1, self._push_vec.tolist(), list(pos), p.WORLD_FRAME,
                                     physicsClientId=self.sim.client)
                self._push_left -= 1

    def _check_physics(self) -> None:
        c = self.sim.client
        pos, _ = p.getBasePositionAndOrientation(self.object, physicsClientId=c)
        v, w = p.getBaseVelocity(self.object, physicsClientId=c)
        speed, spin = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2), math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
        self.max_speed_seen = max(self.max_speed_seen, speed) if math.isfinite(speed) else math.inf
        z = pos[2] - TABLE_TOP_Z
        bad = None
        if not all(math.isfinite(a) for a in (*pos, speed, spin)):
            bad = "object state is not finite"
        elif speed > _MAX_SPEED:
            bad = f"object launched at {speed:.2f} m/s (bound {_MAX_SPEED} m/s)"
        elif spin > _MAX_SPIN:
            bad = f"object spinning at {spin:.1f} rad/s (bound {_MAX_SPIN} rad/s)"
        elif z > _MAX_HEIGHT:
            bad = f"object {z:.2f} m above the table (bound {_MAX_HEIGHT} m)"
        elif z < _MIN_HEIGHT:
            bad = f"object below the table top (fell off or through it, z = {z:.3f} m)"
        if bad:
            raise _Fault(Outcome.PHYSICS_FAILURE, f"{bad} at t = {self.sim.time:.3f} s")

    def _sample(self) -> None:
        """Append one telemetry sample (after a physics step)."""
        c = self.sim.client
        robot = self.robot
        q, dq = robot.state()
        ch = dict.fromkeys(CONTACT_CHANNELS, False)
        n_f = len(robot.gripper.finger_links)
        force = np.zeros(n_f)
        fingers = robot.gripper.finger_links
        others = set(self.others)
        for cp in p.getContactPoints(bodyA=robot.body, physicsClientId=c):
            b, link = cp[2], cp[3]
            if b == robot.body or not _touching_point(cp):
                continue
            grip = link in self._gripper_links
            if b == self.table:
                ch["gripper-table" if grip else "arm-table"] = True
            elif self.mount is not None and b == self.mount:
                ch["gripper-mount" if grip else "arm-mount"] = True
            elif b in others:
                ch["robot-other-objects"] = True
            elif b == self.object:
                if link in fingers:
                    ch["fingers-workpiece"] = True
                    force[fingers.index(link)] += cp[9]
                else:
                    ch["arm-workpiece"] = True
        tcp = robot.tcp_pose()[0]
        self.telemetry.append(self.sim.time, self.current_phase, self.arm.q_cmd, self.arm.dq_cmd, q, dq,
                              self.gripper.sigma_cmd, robot.gripper.sigma(), force, tcp, self.object_pose(), ch)

    def _check_contacts(self) -> None:
        pts = p.getContactPoints(bodyA=self.robot.body, bodyB=self.object, physicsClientId=self.sim.client)
        cps = [cp for cp in pts if cp[8] <= _TOUCH_DISTANCE or cp[9] > 0.0]
        if cps:
            link = cps[0][3]
            fingers = self.robot.gripper.finger_links
            if link in fingers:
                who = f"finger {fingers.index(link) + 1}"
            elif link >= 0:
                who = p.getJointInfo(self.robot.body, link, physicsClientId=self.sim.client)[12].decode()
            else:
                who = "the arm's base"
            raise _Fault(Outcome.FINGER_ON_OBJECT,
                         f"{who} touched the object during the approach at t = {self.sim.time:.3f} s "
                         f"(tcp z = {self.robot.tcp_pose()[0][2] * 1e3:.1f} mm)")

    def set_disturbances(self, on: bool) -> None:
        """Start (ramp in) or stop (ramp out) the configured vibration and pushes."""
        if not self.config.vibration.active:
            return
        if on and not self.disturb and self._envelope == 0.0:
            self._disturb_t = 0.0
        self.disturb = bool(on)

    def settle_disturbances(self, max_s: float = 1.0) -> None:
        """Step until the disturbance envelope has ramped out (bounded)."""
        n = int(math.ceil(max_s / self.sim.time_step))
        for _ in range(n):
            if self._envelope <= 0.0:
                break
            self.step()

    # ------------------------------------------------------------------ queries
    def object_pose(self) -> tuple[float, float, float, float]:
        """(x, y, theta, z) of the object's link frame (table frame)."""
        return object_pose(self.sim.client, self.object)

    def close(self) -> None:
        try:
            if getattr(self, "robot", None) is not None:
                self.robot.close()
        finally:
            self.sim.close()


def _spawn_object(sim: Simulator, config: PickConfig, other: ObjectSpec | None = None) -> int:
    """Spawn the object to pick (or the further object ``other``) at its pose (object friction 1, so
    contact friction = the other body's)."""
    if other is None:
        spec, pose, height, mass, rgba = (config.object, config.object_pose, config.object_height,
                                          config.object_mass, (0.85, 0.35, 0.2, 1.0))
    else:
        spec, pose, height, mass, rgba = other.object, other.pose, other.height, other.mass, (0.3, 0.5, 0.8, 1.0)
    if spec in MESHES:
        body = spawn_mesh(sim.client, spec, pose, TABLE_TOP_Z, mass=mass, friction=1.0)
    else:
        body = spawn_prism(sim.client, object_contour(spec), height, pose, mass=mass, friction=1.0,
                           table_z=TABLE_TOP_Z, rgba=rgba)
    p.changeDynamics(body, -1, spinningFriction=0.0, rollingFriction=0.0, physicsClientId=sim.client)
    return body


def _predict_with_disturbance(cell: Cell, config: PickConfig, run: PipelineRun) -> None:
    """The planner's prediction for the displacement plus the vibration's and pushes' displacement envelope
    (cell.disturbance: the part's true mass, the config's table friction, the shake axis the cell drew when
    the config leaves it open), replacing the displacement-only one on ``run``."""
    from .disturbance import caging_outcome, envelope

    vib = config.vibration
    mass = float(p.getDynamicsInfo(cell.object, -1, physicsClientId=cell.sim.client)[0])
    drawn = float(cell.shake_dir) if vib.shaking and vib.direction is None else None
    env = envelope(vib, table_friction=config.table_friction, mass=mass, direction=drawn,
                   time_step=config.time_step)
    report = run.plan.report
    res = caging_outcome(run.plan.external, report.contour, report.gripper, config.displacement, env)
    run.predicted = res["outcome"]
    run.prediction = {"model": "displacement + envelope", "displacement": list(config.displacement), **res}


def build_cell(config: PickConfig, record: bool = False) -> Cell:
    """Create the cell and let the object settle on the table (0.25 s); ``record``: sample the telemetry
    (cell.recording.TelemetryBuffer) from the first step."""
    cell = Cell(config)
    if record:
        _start_recording(cell)
    cell.step(int(round(0.25 / config.time_step)))
    return cell


def apply_displacement(cell: Cell, centre_xy, displacement) -> None:
    """Turn the object by dtheta about the table point ``centre_xy`` and shift it by (dx, dy) (teleport, at rest)."""
    dx, dy, dth = displacement
    if dx == 0 and dy == 0 and dth == 0:
        return
    c = cell.sim.client
    pos, orn = p.getBasePositionAndOrientation(cell.object, physicsClientId=c)
    ctr = np.asarray(centre_xy, dtype=float)
    xy = ctr + _rot(dth) @ (np.asarray(pos[:2]) - ctr) + [dx, dy]
    q = p.multiplyTransforms([0, 0, 0], [0, 0, math.sin(dth / 2), math.cos(dth / 2)], [0, 0, 0], orn)[1]
    p.resetBasePositionAndOrientation(cell.object, [xy[0], xy[1], pos[2]], q, physicsClientId=c)
    p.resetBaseVelocity(cell.object, [0, 0, 0], [0, 0, 0], physicsClientId=c)


# =========================================================================================== images
# =========================================================================================== images
def _write_images(cfg: PickConfig, cell: Cell | None, state: PerceptionState | None, plan: PickPlan | None,
                  grasp_rgb, images: dict, outcome_text: str) -> None:
    """camera.png, grasp.png, final.png and run.gif (whatever the run got far enough to produce)."""
    from . import render as rd

    out = Path(cfg.images_dir)
    out.mkdir(parents=True, exist_ok=True)
    if state is not None:
        cal, per = cell.calibration, state.perception
        z = rd.overlay_height(per, TABLE_TOP_Z)     # the outline's own height (a 3-D part's slab: the fingertips)
        _, pts = per.contour.sample(24)
        img, zc = rd.zoom(state.frame.rgb, cal, pts, z)
        rd.draw_outline(img, zc, pts, z, rd.GREEN, 2)
        legend = [("camera image, fitted contour", rd.GREEN)]
        if plan is not None:
            rho = cell.params.finger_radius
            rd.draw_discs(img, zc, plan.target_fingers(), z, rho, rd.BLUE, 2,
                          labels=[str(k + 1) for k in range(plan.report.gripper.n_fingers)])
            rd.draw_discs(img, zc, plan.predicted_fingers(), z, rho, rd.RED, 1)
            legend += [(f"target fingers, sigma_t {plan.sigma_t * 1e3:.1f} mm", rd.BLUE),
                       (f"predicted grasp, sigma_0 {plan.sigma0 * 1e3:.1f} mm", rd.RED)]
        rd.draw_legend(img, legend)
        images["camera"] = str(rd.save_png(out / "camera.png", img))
    elif cell is not None and cell.last_frame is not None:   # perception failed: the raw image shows why
        img = cell.last_frame.rgb.copy()
        rd.draw_legend(img, [("camera image (perception failed)", rd.WHITE)])
        images["camera"] = str(rd.save_png(out / "camera.png", img))
    if grasp_rgb is not None:
        images["grasp"] = str(rd.save_png(out / "grasp.png", grasp_rgb))
    if cell is not None and cell.recorder is not None:
        final = rd.render(cell.sim.client, cell.recorder.calib).rgb.copy()    # the run's framing: the lifted part
        rd.draw_legend(final, [(f"final state: {outcome_text}", rd.WHITE)])
        images["final"] = str(rd.save_png(out / "final.png", final))
        if cell.recorder.frames:
            images["gif"] = str(rd.save_gif(out / "run.gif", cell.recorder.frames, cfg.gif_fps))


def _grasp_image(cell: Cell, state: PerceptionState, plan: PickPlan, ev: GraspEvaluation) -> np.ndarray:
    from . import render as rd

    img = render(cell.sim.client, cell.recorder_hi).rgb.copy()
    z = rd.overlay_height(state.perception, TABLE_TOP_Z)
    rho = cell.params.finger_radius
    rd.draw_discs(img, cell.recorder_hi, ev.predicted_world, z, rho, rd.RED, 2)
    M = motion_since_perception(cell.hardware, state)
    _, pts = state.perception.contour.sample(24)
    rd.draw_outline(img, cell.recorder_hi, _apply(M, pts), z, rd.GREEN, 1)
    worst = max(ev.finger_errors_mm)
    rd.draw_legend(img, [(f"after closing: sigma {ev.sigma_error_mm:+.2f} mm vs sigma_0", rd.WHITE),
                         (f"predicted fingers (at the outline height), max error {worst:.2f} mm", rd.RED),
                         ("perceived contour carried with the object", rd.GREEN)])
    return img


# =========================================================================================== recording
def _start_recording(cell: Cell):
    from .recording import TelemetryBuffer

    cell.telemetry = TelemetryBuffer(7, len(cell.robot.gripper.finger_links), CONTACT_CHANNELS)


def _run_log(cell: Cell, result: PickResult):
    """The recorded run (cell.recording.RunLog) of a finished pick."""
    from .recording import RunLog

    from .gripper_model import ARM_JOINTS

    lim = cell.arm.limits
    meta = {
        "config": result.config.to_dict(), "seed": result.config.seed, "outcome": result.outcome.value,
        "reason": result.reason, "plan": result.plan.to_dict() if result.plan is not None else None,
        "evaluation": result.evaluation.to_dict() if result.evaluation is not None else None,
        "lift": _config.jsonable(vars(result.lift)) if result.lift is not None else None,
        "closing": _config.jsonable(vars(result.closing)) if result.closing is not None else None,
        "motion": result.to_dict(timings=False)["motion"], "predicted_outcome": result.predicted_outcome,
        "dt": cell.sim.time_step, "phases": list(PHASES), "contact_names": list(CONTACT_CHANNELS),
        "joint_names": list(ARM_JOINTS), "object_poses": _config.jsonable(result.object_poses),
        "limits": {"lower": cell.robot.lower.tolist(), "upper": cell.robot.upper.tolist(),
                   "velocity": lim.velocity.tolist(), "acceleration": lim.acceleration.tolist(),
                   "jerk": lim.jerk.tolist()},
    }
    frames = {}
    st = result.run.state if result.run is not None else None
    cal = _config.jsonable(_calibration_dict(cell.calibration))
    for name, frame in (("perception", st.frame if st is not None else cell.last_frame),
                        ("closed", getattr(cell, "closed_frame", None))):
        if frame is not None:
            frames[name] = {"rgb": np.asarray(frame.rgb, dtype=np.uint8),
                            "depth": np.asarray(frame.depth_m, dtype=np.float32), "calibration": cal}
    return RunLog(meta, cell.telemetry.arrays(), frames)


def _calibration_dict(cal: CameraCalibration) -> dict:
    import dataclasses

    return dataclasses.asdict(cal)


# =========================================================================================== run
def run_pick(config: PickConfig, keep_log: bool = False) -> PickResult:
    """Run one pick in the simulated cell (see the module doc). Never raises for a failed run: faults
    become outcomes. ``keep_log`` (or ``config.record``, a path the log is written to) records the run's
    telemetry: ``result.log`` (cell.recording.RunLog) and ``result.checks`` (cell.commissioning)."""
    t_start = time.perf_counter()
    timings: dict = {}
    cell = None
    images: dict = {}
    grasp_rgb = [None]
    record = keep_log or config.record is not None
    result = None
    try:
        t0 = time.perf_counter()
        cell = build_cell(config, record=record)
        if config.images_dir is not None:
            from .render import FrameRecorder, run_camera, viewing_camera

            ctr = config.object_pose[:2]
            # the GIF (and the final state) keep the part in view through the lift; grasp.png looks at the fingers
            cell.recorder = FrameRecorder(cell.sim.client, run_camera(ctr, lift=config.lift_height), config.gif_fps)
            cell.recorder_hi = viewing_camera(ctr, 640, 480)
        timings["setup_s"] = time.perf_counter() - t0

        def on_stage(name: str, run: PipelineRun) -> None:
            if name == "planned":
                if config.vibration.active and run.plan.external is not None:
                    _predict_with_disturbance(cell, config, run)
                apply_displacement(cell, run.plan.report.contour.centroid, config.displacement)
            elif name == "closed" and record:      # the second decision point: the grasp is judged here
                cell.closed_frame = render(cell.sim.client, cell.calibration)
            elif name == "evaluated" and config.images_dir is not None:
                grasp_rgb[0] = _grasp_image(cell, run.state, run.plan, run.evaluation)

        result = run_pipeline(cell.hardware, config, on_stage)
    except Exception as exc:  # the cell could not be built: report it, never raise
        log.debug("cell set-up failed", exc_info=True)
        msg = str(exc).splitlines()[0] if str(exc) else ""
        oc = exc.outcome if isinstance(exc, Fault) else Outcome.ERROR
        why = exc.reason if isinstance(exc, Fault) else f"{type(exc).__name__}: {msg}"
        result = PickResult(oc, why, config)
    try:
        result.timings = {**timings, **result.timings}
        if cell is not None and cell.recorder is not None and "physics_s" in result.timings:
            result.timings["physics_s"] -= cell.recorder.render_s
        if cell is not None and record and cell.telemetry is not None:
            try:
                result.log = _run_log(cell, result)
                from .commissioning import run_checks

                result.checks = run_checks(result.log, result.log.meta["limits"])
                result.log.meta["checks"] = [c.to_dict() for c in result.checks]
                if config.record is not None:
                    result.log.save(config.record)
            except Exception as exc:
                log.warning("could not record the run: %s", exc)
        if config.images_dir is not None:
            t0 = time.perf_counter()
            try:
                st = result.run.state if result.run is not None else None
                _write_images(config, cell, st, result.plan, grasp_rgb[0], images, result.outcome.value)
            except Exception as exc:
                log.warning("could not write the report images: %s", exc)
            result.timings["images_s"] = time.perf_counter() - t0
    finally:
        if cell is not None:
            result.sim_s = cell.sim.time
            cell.close()
    result.images = images
    result.wall_s = time.perf_counter() - t_start
    return result
