"""The pick pipeline of the cell: perceive -> plan -> approach -> close -> evaluate -> lift.

Entry point: ``run_pick(PickConfig(...)) -> PickResult``. Every stage is a small function with one
job (:func:`build_cell`, :func:`perceive_object`, :func:`plan_pick`, :func:`apply_displacement`,
:func:`plan_motion`, :func:`approach`, :func:`close_gripper`, :func:`evaluate_grasp`,
:func:`lift_object`, :func:`classify`); ``run_pick`` chains them and turns every fault into an
outcome with a one-line reason (it never raises for a failed run, and every loop is bounded).

Frames and units: metres, radians, seconds; the world is the table frame (z up, table top z = 0).
The perceived contour is in the table frame at perception time, so the planner's gripper poses are
table-frame gripper poses (x, y, theta), theta = the tcp yaw. After perception the object may be
displaced and pushed; its rigid motion since perception, ``M`` (measured from the simulator's
ground-truth body pose), maps planner (perception-frame) quantities to the current world.

Physics set-up (see ../shared/notes/field-notes.md): collision margin 1e-4 m on the object, fingers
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
* ``perception-failure``: the camera does not show exactly one object fully in view, or the fit failed.
* ``plan-failure``: the planner found no usable grasp / target (object too large, no grasp, too tall).
* ``error``: an unexpected exception (a bug): its type and message.
"""
from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import os
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pybullet as p

from planner import analyze, shapes
from planner.contour import Contour
from planner.grippers import Gripper
from planner.io import load_contour
from planner.types import CagingReport, Grasp

from .camera import CameraCalibration, CameraNoise, Frame, default_overhead_camera, render
from .gripper_model import GripperParams, TableParams
from .motion import IKError, IKSolver, JointLimits, JointTrajectory, TrajectoryError, chain, plan_segment
from .objects import MESHES, object_pose, spawn_mesh, spawn_prism
from .perception import Perception, PerceptionError, perceive
from .robot import HOME_Q, Robot, pose_xyz_yaw
from .sim import TABLE_CENTRE, TABLE_TOP_Z, Simulator

__all__ = [
    "Outcome", "Vibration", "PickConfig", "ConfigError", "PlanError", "Fault", "PickPlan", "MotionPlan", "ClosingLog",
    "GraspEvaluation", "LiftCheck", "PickResult", "Cell", "GRIPPER_DEFAULTS", "PARK_Q",
    "run_pick", "build_cell", "perceive_object", "plan_pick", "apply_displacement", "plan_motion",
    "approach", "close_gripper", "evaluate_grasp", "lift_object", "classify", "grasp_angle_tolerance",
    "gui_available", "make_gripper_params", "object_contour", "MESH_MARGIN", "SETUP_FAILURES", "PerceptionState",
]

log = logging.getLogger(__name__)


class Outcome(str, Enum):
    """How a pick ended (the string values are the ones reported)."""

    GRASPED_PREDICTED = "grasped-predicted"
    GRASPED_OTHER = "grasped-other"
    LOST = "lost"
    FINGER_ON_OBJECT = "finger-on-object"
    IK_FAILURE = "ik-failure"
    PHYSICS_FAILURE = "physics-failure"
    PERCEPTION_FAILURE = "perception-failure"
    PLAN_FAILURE = "plan-failure"
    ERROR = "error"

    def __str__(self) -> str:
        return self.value


#: outcomes that mean the run could not be set up (bad scene / target / planner input), not a grasp failure
SETUP_FAILURES = frozenset({Outcome.IK_FAILURE, Outcome.PERCEPTION_FAILURE, Outcome.PLAN_FAILURE, Outcome.ERROR})

#: planner gripper fields of each gripper kind when the config gives none (m). The parallel-jaw spacing
#: c = 0.07 m gives the ~10 cm test shapes cages several mm deep (c = 0.03 m of data/grippers: ~1 mm).
GRIPPER_DEFAULTS = {
    "equilateral": {"sigma_max": 0.12},
    "parallel-jaw": {"c": 0.07, "sigma_max": 0.15},
    "two-finger": {"sigma_max": 0.15},
}

#: arm parked out of the overhead camera's view (HOME_Q turned by -90 degrees about the base axis)
PARK_Q = (-math.pi / 2,) + tuple(HOME_Q[1:])

#: default growth (m) of a mesh object's perceived outline: its convex (V-HACD) collision parts stand
#: out of the rendered surface the camera sees, and mesh bodies behave ~1 mm larger (field notes)
MESH_MARGIN = 0.002

#: PyBullet's contact manifolds also hold points that are still apart (up to the contact processing
#: threshold): a point counts as touching when its separation is at most this (m) or it carries force
_TOUCH_DISTANCE = 5e-5

# physics sanity bounds for the object (else: physics-failure)
_MAX_SPEED = 2.0          # m/s
_MAX_SPIN = 60.0          # rad/s
_MAX_HEIGHT = 0.6         # m above the table
_MIN_HEIGHT = -0.05       # m (fell through the table)


class ConfigError(ValueError):
    """An invalid pick configuration (the message names the field)."""


class Fault(Exception):
    """A run-ending event with its outcome (run_pick turns it into a result; other drivers of the pick
    steps, e.g. cell.experiment, catch it by its ``outcome`` and ``reason``)."""

    def __init__(self, outcome: Outcome, reason: str):
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason


_Fault = Fault


# =========================================================================================== config
def _finite(name: str, v, lo: float | None = None, hi: float | None = None, strict_lo: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
        raise ConfigError(f"{name} must be a finite number, got {v!r}")
    v = float(v)
    if lo is not None and (v < lo or (strict_lo and v == lo)):
        raise ConfigError(f"{name} must be {'>' if strict_lo else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ConfigError(f"{name} must be <= {hi:g}, got {v:g}")
    return v


def _vec(name: str, v, n: int) -> tuple[float, ...]:
    try:
        vals = tuple(v)
    except TypeError:
        raise ConfigError(f"{name} must be {n} numbers, got {v!r}") from None
    if len(vals) != n:
        raise ConfigError(f"{name} must be {n} numbers, got {len(vals)}")
    return tuple(_finite(f"{name}[{i}]", x) for i, x in enumerate(vals))


@dataclass(frozen=True)
class Vibration:
    """Disturbances during the approach and the closing, drawn from the run's seeded generator.

    amplitude (m), frequency (Hz): the table is shaken sinusoidally along a horizontal ``direction``
    (rad from world x; None = drawn at random), ramped in and out over ``ramp`` s; the object rides on
    it by friction. push_force (N), push_rate (mean pushes per simulated second), push_duration (s):
    random horizontal force pulses on the object's centre of mass, random directions."""

    amplitude: float = 0.0
    frequency: float = 0.0
    direction: float | None = None
    push_force: float = 0.0
    push_rate: float = 0.0
    push_duration: float = 0.05
    ramp: float = 0.25

    def __post_init__(self):
        _finite("vibration amplitude (m)", self.amplitude, 0.0, 0.05)
        _finite("vibration frequency (Hz)", self.frequency, 0.0, 100.0)
        if self.amplitude > 0 and self.frequency <= 0:
            raise ConfigError("vibration with an amplitude needs a frequency > 0 Hz")
        if self.direction is not None:
            _finite("vibration direction (rad)", self.direction)
        _finite("push force (N)", self.push_force, 0.0, 100.0)
        _finite("push rate (1/s)", self.push_rate, 0.0, 100.0)
        _finite("push duration (s)", self.push_duration, 0.0, 1.0, strict_lo=True)
        _finite("vibration ramp (s)", self.ramp, 0.0, 5.0)

    @property
    def shaking(self) -> bool:
        return self.amplitude > 0 and self.frequency > 0

    @property
    def pushing(self) -> bool:
        return self.push_force > 0 and self.push_rate > 0

    @property
    def active(self) -> bool:
        return self.shaking or self.pushing


def make_gripper_params(kind: str, sigma_max: float | None = None, c: float | None = None,
                        **physical) -> GripperParams:
    """GripperParams of ``kind`` with the planner fields from :data:`GRIPPER_DEFAULTS` unless given."""
    if kind not in GRIPPER_DEFAULTS:
        raise ConfigError(f"unknown gripper {kind!r} (known: {', '.join(GRIPPER_DEFAULTS)})")
    d = dict(GRIPPER_DEFAULTS[kind])
    if sigma_max is not None:
        d["sigma_max"] = sigma_max
    if c is not None:
        if kind != "parallel-jaw":
            raise ConfigError(f"c (finger spacing) applies only to the parallel-jaw gripper, not {kind!r}")
        d["c"] = c
    try:
        return GripperParams(kind=kind, **d, **physical)
    except ValueError as exc:
        raise ConfigError(f"gripper: {exc}") from None


@dataclass(frozen=True)
class PickConfig:
    """One pick run (SI units; poses in the table frame).

    object: a shape name of planner.shapes (``pear``, ``peanut``, ...), a ``*.contour.json`` file (object
        frame, m) or a mesh of cell.objects.MESHES (``duck``). object_pose: (x, y, theta) of the object
        frame on the table. object_height, object_mass: prism height (m) and mass (kg).
    gripper: a gripper kind ('equilateral', 'parallel-jaw', 'two-finger') or a GripperParams; sigma_max, c
        override the kind's defaults (GRIPPER_DEFAULTS).
    finger_friction: finger contact friction while approaching and closing (0 = frictionless, the theory's
        assumption). lift_friction: finger friction switched on for the lift (None: keep finger_friction).
    table_friction: object-table friction coefficient. seed: seeds every random draw of the run.
    displacement: (dx, dy, dtheta) applied to the object after perception: a turn by dtheta about the
        perceived centroid, then a shift by (dx, dy) (m, m, rad; planner.target's convention).
    vibration: a Vibration (table shake, random pushes) during approach and closing.
    closing_speed (m/s of sigma), force_limit (N): the finger drive while closing.
    time_step (s), solver_iterations: physics settings. depth_noise: camera depth noise std (m).
    camera_center: table point (x, y) under the overhead camera (default TABLE_CENTRE), camera_distance (m).
    target: 'auto' (planner.target.plan_target when that module exists, else the midpoint rule),
        'planner' (require it) or 'midpoint' (the grasp pose opened to sigma0 + 0.5 (sigma1 - sigma0)).
    sigma_margin: the midpoint opening stays this far below sigma_max (m).
    fingertip_height: fingertip height above the table at the grasp (m). hover_height: fingertips above the
        object's top before the descent (m). lift_height (m).
    object_margin: the perceived outline is grown by finger radius + this (m) for planning; None = 0 for
        prisms and MESH_MARGIN for meshes (their convex collision parts stand out of the rendered surface).
    sigma_tolerance, position_tolerance (m): 'grasped-predicted' bounds on |sigma - sigma_0| and on the
        gripper position relative to the object.
    images_dir: write camera.png (contour and planned fingers on the camera image), grasp.png, final.png and
        run.gif there (None: render nothing). gif_fps: frames per simulated second. gui: PyBullet GUI.
    """

    object: str = "pear"
    object_pose: tuple[float, float, float] = (0.55, 0.0, 0.4)
    object_height: float = 0.03
    object_mass: float = 0.1
    gripper: Any = "equilateral"
    sigma_max: float | None = None
    c: float | None = None
    finger_friction: float = 0.0
    lift_friction: float | None = 1.0
    table_friction: float = 0.4
    seed: int = 0
    displacement: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vibration: Vibration = field(default_factory=Vibration)
    closing_speed: float = 0.01
    force_limit: float = 20.0
    time_step: float = 1.0 / 240.0
    solver_iterations: int = 50
    depth_noise: float = 5e-4
    camera_center: tuple[float, float] | None = None
    camera_distance: float = 0.7
    target: str = "auto"
    sigma_margin: float = 0.002
    fingertip_height: float = 0.005
    hover_height: float = 0.05
    lift_height: float = 0.10
    object_margin: float | None = None
    sigma_tolerance: float = 1e-3
    position_tolerance: float = 2e-3
    images_dir: str | None = None
    gif_fps: float = 10.0
    gui: bool = False

    def __post_init__(self):
        s = object.__setattr__
        if not isinstance(self.object, (str, os.PathLike)) or not str(self.object):
            raise ConfigError(f"object must be a shape name, a contour file or a mesh name, got {self.object!r}")
        s(self, "object", str(self.object))
        if self.object not in MESHES:
            object_contour(self.object)   # ConfigError now rather than mid-run
        s(self, "object_pose", _vec("object_pose", self.object_pose, 3))
        _finite("object_height (m)", self.object_height, 0.0, 0.07, strict_lo=True)
        _finite("object_mass (kg)", self.object_mass, 0.0, 5.0, strict_lo=True)
        if isinstance(self.gripper, str):
            s(self, "gripper", make_gripper_params(self.gripper, self.sigma_max, self.c))
        elif isinstance(self.gripper, Mapping):
            g = dict(self.gripper)
            kind = g.pop("kind", g.pop("type", None))
            if kind is None:
                raise ConfigError("gripper dict needs a 'kind' (or 'type') field")
            sm, c = g.pop("sigma_max", self.sigma_max), g.pop("c", self.c)
            try:
                s(self, "gripper", make_gripper_params(kind, sm, c, **g))
            except TypeError as exc:
                raise ConfigError(f"gripper: {exc}") from None
        elif not isinstance(self.gripper, GripperParams):
            raise ConfigError(f"gripper must be a kind name or GripperParams, got {type(self.gripper).__name__}")
        _finite("finger_friction", self.finger_friction, 0.0, 5.0)
        if self.lift_friction is not None:
            _finite("lift_friction", self.lift_friction, 0.0, 5.0)
        _finite("table_friction", self.table_friction, 0.0, 5.0)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed!r}")
        s(self, "seed", int(self.seed))
        d = _vec("displacement", self.displacement, 3)
        if math.hypot(d[0], d[1]) > 0.05 or abs(d[2]) > math.pi:
            raise ConfigError(f"displacement {d} is implausibly large (|dx, dy| <= 0.05 m, |dtheta| <= pi)")
        s(self, "displacement", d)
        if isinstance(self.vibration, Mapping):
            try:
                s(self, "vibration", Vibration(**self.vibration))
            except TypeError as exc:
                raise ConfigError(f"vibration: {exc}") from None
        elif not isinstance(self.vibration, Vibration):
            raise ConfigError(f"vibration must be a Vibration, got {type(self.vibration).__name__}")
        _finite("closing_speed (m/s)", self.closing_speed, 0.0, 0.2, strict_lo=True)
        _finite("force_limit (N)", self.force_limit, 0.0, 500.0, strict_lo=True)
        _finite("time_step (s)", self.time_step, 0.0, 0.01, strict_lo=True)
        if isinstance(self.solver_iterations, bool) or not isinstance(self.solver_iterations, (int, np.integer)) \
                or not 1 <= self.solver_iterations <= 1000:
            raise ConfigError(f"solver_iterations must be an integer in [1, 1000], got {self.solver_iterations!r}")
        _finite("depth_noise (m)", self.depth_noise, 0.0, 0.01)
        if self.camera_center is not None:
            s(self, "camera_center", _vec("camera_center", self.camera_center, 2))
        _finite("camera_distance (m)", self.camera_distance, 0.2, 2.0)
        if self.target not in ("auto", "planner", "midpoint"):
            raise ConfigError(f"target must be 'auto', 'planner' or 'midpoint', got {self.target!r}")
        _finite("sigma_margin (m)", self.sigma_margin, 0.0, 0.05)
        _finite("fingertip_height (m)", self.fingertip_height, 0.0, 0.05, strict_lo=True)
        _finite("hover_height (m)", self.hover_height, 0.005, 0.2)
        _finite("lift_height (m)", self.lift_height, 0.0, 0.3, strict_lo=True)
        if self.object_margin is not None:
            _finite("object_margin (m)", self.object_margin, 0.0, 0.01)
        _finite("sigma_tolerance (m)", self.sigma_tolerance, 0.0, 0.05, strict_lo=True)
        _finite("position_tolerance (m)", self.position_tolerance, 0.0, 0.05, strict_lo=True)
        _finite("gif_fps", self.gif_fps, 0.0, 60.0, strict_lo=True)
        if self.images_dir is not None:
            s(self, "images_dir", str(self.images_dir))

    @property
    def params(self) -> GripperParams:
        return self.gripper

    @property
    def margin(self) -> float:
        """The object margin actually used (m)."""
        if self.object_margin is not None:
            return float(self.object_margin)
        return MESH_MARGIN if self.object in MESHES else 0.0

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return _jsonable(d)


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if isinstance(v, Enum):
        return v.value
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def gui_available() -> bool:
    """Whether a display exists for the PyBullet GUI (X11 or Wayland)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


# =========================================================================================== 2D rigid motions
def _rot(th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def _wrap(a):
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def _apply(T, pts) -> np.ndarray:
    """Points (k, 2) through the planar rigid motion T = (x, y, theta)."""
    return np.asarray(pts, dtype=float) @ _rot(T[2]).T + np.asarray(T[:2])


def _inverse(T) -> tuple[float, float, float]:
    t = -_rot(-T[2]) @ np.asarray(T[:2])
    return float(t[0]), float(t[1]), -float(T[2])


def _compose(A, B) -> tuple[float, float, float]:
    """A after B."""
    t = _rot(A[2]) @ np.asarray(B[:2]) + np.asarray(A[:2])
    return float(t[0]), float(t[1]), float(A[2] + B[2])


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
    """The simulated cell of one run: simulator, table, camera mount, robot (parked), object, camera.

    :meth:`step` is the only way the pipeline advances physics: before each step it applies the
    disturbances (table shake, pushes) when ``disturb`` is set; after it, it checks the object's
    physics bounds, watches for robot-object contact when ``watch_contacts`` is set, and records a GIF
    frame when a recorder is attached."""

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
        if vib.shaking:
            self.shaker = _ShakeTable(self.sim, config.table_friction)
            self.table = self.shaker.body
        else:
            self.shaker = None
            self.table = self.sim.load_table(lateral_friction=config.table_friction)
            p.changeDynamics(self.table, -1, collisionMargin=1e-4, physicsClientId=c)
        self.mount = self.sim.load_camera_mount()
        self.robot = Robot(self.sim, self.params, q_init=PARK_Q, collision_margin=1e-4,
                           finger_friction=config.finger_friction)
        self.object = _spawn_object(self.sim, config)
        centre = config.camera_center if config.camera_center is not None else TABLE_CENTRE
        self.camera: CameraCalibration = default_overhead_camera(TABLE_TOP_Z, centre, config.camera_distance)
        # disturbances: the shake direction and every push are drawn from the run's generator, in step order
        self.shake_dir = float(vib.direction) if vib.direction is not None else float(self.rng.uniform(0, 2 * np.pi))
        self.disturb = False
        self._disturb_t = 0.0
        self._envelope = 0.0
        self._push_left = 0
        self._push_vec = np.zeros(3)
        self.watch_contacts = False
        self.recorder = None          # cell.render.FrameRecorder (GIF frames) when images are asked for
        self.recorder_hi = None       # the same viewing camera at 640x480 for the still images
        self.last_frame = None        # the last overhead camera frame (for the report images)
        self.max_speed_seen = 0.0

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            if self.disturb or self._envelope > 0:
                self._apply_disturbances()
            self.sim.step()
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
            if self.robot is not None:
                self.robot.close()
        finally:
            self.sim.close()


def _spawn_object(sim: Simulator, config: PickConfig) -> int:
    """Spawn the configured object at its pose (object friction 1, so contact friction = the other body's)."""
    spec = config.object
    if spec in MESHES:
        body = spawn_mesh(sim.client, spec, config.object_pose, TABLE_TOP_Z, mass=config.object_mass, friction=1.0)
    else:
        body = spawn_prism(sim.client, object_contour(spec), config.object_height, config.object_pose,
                           mass=config.object_mass, friction=1.0, table_z=TABLE_TOP_Z)
    p.changeDynamics(body, -1, spinningFriction=0.0, rollingFriction=0.0, physicsClientId=sim.client)
    return body


def object_contour(spec: str) -> Contour:
    """The object-frame contour of a shape name or a contour file (ConfigError if neither)."""
    if spec in shapes.SHAPES:
        return shapes.by_name(spec)
    path = Path(spec)
    if path.suffix == ".json" or path.exists():
        if not path.exists():
            raise ConfigError(f"contour file not found: {spec}")
        try:
            return load_contour(path)
        except Exception as exc:  # planner.io raises one-line InputError/ContourError
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ConfigError(f"bad contour file {spec}: {msg}") from None
    known = ", ".join(list(shapes.SHAPES) + list(MESHES))
    raise ConfigError(f"unknown object {spec!r} (a contour file or one of: {known})")


def build_cell(config: PickConfig) -> Cell:
    """Create the cell and let the object settle on the table (0.25 s)."""
    cell = Cell(config)
    cell.step(int(round(0.25 / config.time_step)))
    return cell


# =========================================================================================== perception
@dataclass(frozen=True, eq=False)
class PerceptionState:
    """What was perceived, and the object's true pose at that moment (for the evaluation).

    perception: cell.perception.Perception (table frame). frame: the camera frame. true_pose: object
    link pose (x, y, theta) when the image was taken (simulator ground truth). wall_s: wall seconds."""

    perception: Perception
    frame: Frame
    true_pose: tuple[float, float, float]
    wall_s: float


def perceive_object(cell: Cell) -> PerceptionState:
    """Render the overhead camera (seeded depth noise) and perceive the object; PerceptionError if it cannot."""
    t0 = time.perf_counter()
    cfg = cell.config
    noise = CameraNoise(depth_sigma=cfg.depth_noise) if cfg.depth_noise > 0 else None
    frame = render(cell.sim.client, cell.camera, noise=noise, rng=cell.rng if noise else None)
    cell.last_frame = frame
    radius = cell.params.finger_radius + cfg.margin
    per = perceive(frame, cell.camera, TABLE_TOP_Z, finger_radius=radius)
    x, y, th, _ = cell.object_pose()
    return PerceptionState(per, frame, (x, y, th), time.perf_counter() - t0)


# =========================================================================================== planning
@dataclass(frozen=True, eq=False)
class PickPlan:
    """The caging target (table frame, m / rad).

    grasp_index, grasp: the chosen immobilizing grasp of ``report``. pose: target gripper pose (x, y, theta)
    (theta in [0, symmetry period) as the planner gives it; the motion picks the equivalent tcp yaw).
    sigma_t: target opening (m). sigma0, sigma1: the grasp's opening and its puncture's (None: no puncture
    below sigma_max). clearance: smallest finger-to-object distance at the target (m). tolerance: the
    planner's displacement tolerance (m, NaN for the midpoint rule). angle_tolerance: rotation (rad) about
    the grasp over which sigma stays within the sigma tolerance (used to judge the final grasp).
    source: 'planner.target' or 'midpoint'. external: planner.target.Plan when used.
    """

    grasp_index: int
    grasp: Grasp
    pose: tuple[float, float, float]
    sigma_t: float
    sigma0: float
    sigma1: float | None
    clearance: float
    tolerance: float
    angle_tolerance: float
    source: str
    report: CagingReport = field(repr=False)
    external: Any = field(default=None, repr=False)
    wall_s: float = 0.0

    def predicted_fingers(self) -> np.ndarray:
        """Planner finger centres (n, 2) at (grasp pose, sigma0), perception table frame."""
        return self.report.gripper.fingers(np.asarray(self.grasp.grasp.pose), self.sigma0)

    def target_fingers(self) -> np.ndarray:
        """Finger centres (n, 2) at the target (pose, sigma_t)."""
        return self.report.gripper.fingers(np.asarray(self.pose), self.sigma_t)

    def to_dict(self) -> dict:
        return _jsonable({
            "grasp_index": self.grasp_index, "pose": self.pose, "sigma_t": self.sigma_t, "sigma0": self.sigma0,
            "sigma1": self.sigma1, "grasp_pose": self.grasp.grasp.pose, "grasp_kind": self.grasp.grasp.kind,
            "clearance": self.clearance, "tolerance": self.tolerance,
            "angle_tolerance_deg": math.degrees(self.angle_tolerance), "source": self.source,
            "n_grasps": len(self.report.grasps),
            "grasps": [{"sigma0": g.sigma0, "sigma1": g.sigma1, "pose": g.grasp.pose} for g in self.report.grasps]})


class PlanError(Exception):
    """The planner gave no usable grasp or target (becomes the ``plan-failure`` outcome)."""


_PlanError = PlanError  # the name used inside this module


def _target_module(mode: str):
    """planner.target when it should be used (module exists and provides plan_target), else None."""
    if mode == "midpoint":
        return None
    try:
        mod = importlib.import_module("planner.target")
    except ImportError:
        mod = None
    if mod is None or not hasattr(mod, "plan_target"):
        if mode == "planner":
            raise _PlanError("target 'planner' requested but planner.target.plan_target is not available")
        return None
    return mod


def _effective_sigma1(g: Grasp, gripper: Gripper) -> float:
    return g.sigma1 if g.sigma1 is not None else gripper.sigma_max


def _clearance(contour: Contour, gripper: Gripper, pose, sigma: float) -> float:
    F = gripper.fingers(np.asarray(pose, dtype=float), sigma)
    return float(contour.signed_distance(F)[0].min())


def grasp_angle_tolerance(report: CagingReport, grasp: Grasp, sigma_tol: float,
                          lo: float = math.radians(1.0), hi: float = math.radians(45.0)) -> float:
    """How far (rad) the gripper may turn relative to the object about the grasp while sigma stays within
    ``sigma_tol`` of sigma_0 on the grasp's contact stratum: a three-finger grasp walks its F_123 chain, a
    two-finger one samples the contact pair's neighbourhood. Clamped to [lo, hi]; ``hi`` if undetermined."""
    cp = grasp.grasp
    contour, gripper = report.contour, report.gripper
    s0 = cp.sigma
    try:
        if cp.kind == "three-finger" and cp.chain is not None and cp.chain_position is not None:
            ch = report.chains[cp.chain]
            th = np.unwrap(np.asarray(ch.poses)[:, 2])
            sig = np.asarray(ch.sigma)
            m = len(sig)
            i0 = int(round(cp.chain_position)) % m
            best = 0.0
            for step in (1, -1):
                i, travelled = i0, 0
                while travelled < m:
                    j = i + step
                    if not ch.closed and not 0 <= j < m:
                        break
                    j %= m
                    if sig[j] > s0 + sigma_tol:
                        break
                    d = th[j] - th[i0]
                    if ch.closed and abs(j - i0) > m // 2:     # crossed the seam of a closed loop
                        d = _wrap(d)
                    best = max(best, abs(float(d)))
                    i, travelled = j, travelled + 1
            return float(np.clip(best, lo, hi))
        if cp.kind == "two-finger" and len(cp.fingers) == 2:
            (i, j), (si, sj) = cp.fingers, cp.contacts
            ds = np.linspace(-0.8, 0.8, 65)
            A, B = np.meshgrid(si + ds, sj + ds, indexing="ij")
            fi, fj = contour.eval(A.ravel() % contour.n), contour.eval(B.ravel() % contour.n)
            pose, sigma, valid = gripper.pose_from_pair(i, j, fi, fj)
            ok = valid & (sigma <= s0 + sigma_tol)
            if not ok.any():
                return hi
            period = gripper.symmetry_period
            d = (pose[ok, 2] - cp.pose[2] + period / 2) % period - period / 2
            return float(np.clip(np.max(np.abs(d)), lo, hi))
    except Exception as exc:  # an estimate only: never let it break a run
        log.debug("angle tolerance estimate failed: %s", exc)
    return hi


def plan_pick(state: PerceptionState, params: GripperParams, config: PickConfig) -> PickPlan:
    """Caging analysis of the perceived (finger-radius grown) contour and the target of the best grasp.

    Grasps are tried by cage depth (sigma_1 - sigma_0, sigma_max standing in for a missing puncture);
    the first that gives a target wins: planner.target.plan_target when available (config.target), else
    the grasp pose opened to sigma0 + 0.5 (sigma1 - sigma0), below sigma_max - sigma_margin, fingers
    clear of the object. Raises _PlanError with a one-line reason."""
    t0 = time.perf_counter()
    per = state.perception
    gripper = params.planner_gripper()
    height_room = params.finger_length + config.fingertip_height - 0.005
    if per.height > height_room:
        raise _PlanError(f"object {per.height * 1e3:.1f} mm tall: the palm would hit it (fingers reach "
                         f"{height_room * 1e3:.1f} mm above the fingertips' grasp height)")
    try:
        report = analyze(per.finger_contour, gripper)
    except ValueError as exc:           # PlannerError, ContourError
        raise _PlanError(f"planner: {exc}") from None
    if not report.grasps:
        raise _PlanError(f"the planner found no immobilizing grasp of the perceived object for the {params.kind} "
                         f"gripper (sigma_max {params.sigma_max * 1e3:.0f} mm)")
    order = sorted(range(len(report.grasps)), key=lambda k: (
        -(_effective_sigma1(report.grasps[k], gripper) - report.grasps[k].sigma0), report.grasps[k].sigma0))
    mod = _target_module(config.target)
    contour = report.contour
    reasons = []
    for k in order[:3]:
        g = report.grasps[k]
        atol = grasp_angle_tolerance(report, g, config.sigma_tolerance)
        if mod is not None:
            try:
                ext = mod.plan_target(report, k)
                return PickPlan(k, g, tuple(float(v) for v in ext.pose), float(ext.sigma_t), g.sigma0, g.sigma1,
                                float(ext.clearance), float(ext.tolerance), atol, "planner.target", report, ext,
                                time.perf_counter() - t0)
            except ValueError as exc:   # TargetError: try the next grasp
                reasons.append(f"grasp {k}: {exc}")
                log.info("planner.target gave no target for grasp %d: %s", k, exc)
                if config.target == "planner":
                    continue
        s1 = _effective_sigma1(g, gripper)
        sig_t = min(g.sigma0 + 0.5 * (s1 - g.sigma0), gripper.sigma_max - config.sigma_margin)
        if sig_t <= g.sigma0:
            reasons.append(f"grasp {k}: sigma_0 {g.sigma0 * 1e3:.1f} mm leaves no room below sigma_max")
            continue
        clr = _clearance(contour, gripper, g.grasp.pose, sig_t)
        if clr <= 2e-4:
            reasons.append(f"grasp {k}: fingers only {clr * 1e3:.2f} mm clear of the object at the target")
            continue
        return PickPlan(k, g, tuple(float(v) for v in g.grasp.pose), float(sig_t), g.sigma0, g.sigma1, clr,
                        float("nan"), atol, "midpoint", report, None, time.perf_counter() - t0)
    raise _PlanError("no usable caging target: " + "; ".join(reasons))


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


def _lateral_deviation(robot: Robot, traj: JointTrajectory, x: float, y: float, every: int = 6) -> float:
    qs = list(traj.positions[::every]) + [traj.positions[-1]]
    pts = np.array([robot.kinematics.fk(q)[0] for q in qs])
    return float(np.max(np.hypot(pts[:, 0] - x, pts[:, 1] - y)))


def _vertical(robot: Robot, ik: IKSolver, x, y, yaw, z0, z1, q0, limits, max_dev, depth=0):
    """Rest-to-rest joint segments moving the tcp from z0 to z1 along the vertical through (x, y)."""
    q1 = ik.tcp_pose_to_joints(x, y, z1, yaw, q_seed=q0)
    seg = plan_segment(q0, q1, limits, robot.sim.time_step)
    if depth >= 5 or _lateral_deviation(robot, seg, x, y) <= max_dev:
        return [seg], q1
    zm = 0.5 * (z0 + z1)
    a, qm = _vertical(robot, ik, x, y, yaw, z0, zm, q0, limits, max_dev, depth + 1)
    b, q1 = _vertical(robot, ik, x, y, yaw, zm, z1, qm, limits, max_dev, depth + 1)
    return a + b, q1


def plan_motion(cell: Cell, plan: PickPlan, config: PickConfig, height: float,
                max_deviation: float = 2e-4) -> MotionPlan:
    """IK and trajectories for the pick at the plan's target. The tcp yaw is chosen among the target's
    symmetric copies (theta + k period), wrist-friendliest (smallest |yaw|) first. Raises IKError /
    TrajectoryError when no copy is reachable."""
    robot = cell.robot
    ik = IKSolver(robot.kinematics, seed=config.seed)
    fast = JointLimits.for_robot(robot, velocity=1.0, acceleration=3.0, jerk=20.0)
    slow = JointLimits.for_robot(robot, velocity=0.3, acceleration=1.0, jerk=8.0)
    gripper = plan.report.gripper
    x, y, th = plan.pose
    z_g = config.fingertip_height
    z_h = height + config.hover_height
    z_l = z_g + config.lift_height
    period = gripper.symmetry_period
    yaws = sorted((float(_wrap(th + k * period)) for k in range(gripper.copies)), key=abs)
    last = None
    for yaw in yaws:
        try:
            q_h = ik.tcp_pose_to_joints(x, y, z_h, yaw, q_seed=HOME_Q)
            transfer = plan_segment(np.array(PARK_Q), q_h, fast, cell.sim.time_step)
            segs, q_g = _vertical(robot, ik, x, y, yaw, z_h, z_g, q_h, slow, max_deviation)
            lift_segs, q_l = _vertical(robot, ik, x, y, yaw, z_g, z_l, q_g, slow, 2e-3)
            return MotionPlan(x, y, yaw, z_h, z_g, z_l, q_h, q_g, q_l, transfer, chain(*segs), chain(*lift_segs),
                              max_deviation)
        except (IKError, TrajectoryError) as exc:
            last = exc
            log.info("target yaw %.3f rad not reachable: %s", yaw, exc)
    if len(yaws) > 1:
        raise type(last)(f"none of the {len(yaws)} equivalent tcp yaws reachable; last: {last}")
    raise last


def _follow(cell: Cell, traj: JointTrajectory, settle_s: float = 0.0) -> None:
    """Command the arm along the samples (one per physics step), then hold the last one for settle_s."""
    robot = cell.robot
    for i in range(1, len(traj)):
        robot.command(traj.positions[i], traj.velocities[i])
        cell.step()
    robot.command(traj.positions[-1])
    cell.step(int(round(settle_s / cell.sim.time_step)))


def approach(cell: Cell, motion: MotionPlan, plan: PickPlan) -> None:
    """Open to sigma_t, move over the target, descend vertically to the grasp height with the disturbances
    on, watching for any robot-object contact (a _Fault 'finger-on-object')."""
    g = cell.robot.gripper
    g.set_sigma(plan.sigma_t, speed=0.05, force=cell.config.force_limit)
    cell.watch_contacts = True
    _follow(cell, motion.transfer, settle_s=0.1)
    if abs(g.sigma() - plan.sigma_t) > 2e-4:   # the opening is reached long before the transfer ends
        cell.step(int(round(1.0 / cell.sim.time_step)))
    cell.set_disturbances(True)
    _follow(cell, motion.descent, settle_s=0.15)
    cell.watch_contacts = False


# =========================================================================================== closing
@dataclass(frozen=True)
class ClosingLog:
    """The closing: sigma at the start and end (m), simulated duration (s), steps, whether the fingers
    stalled (sigma stopped changing) or ran to the stroke limit (closed on nothing)."""

    sigma_start: float
    sigma_end: float
    duration: float
    steps: int
    stalled: bool
    closed_on_nothing: bool


def close_gripper(cell: Cell, config: PickConfig, window_s: float = 0.1, stall_rate: float = 1e-4) -> ClosingLog:
    """Drive sigma toward the stroke's lower limit at ``closing_speed`` with the force cap until the fingers
    stall: the mean sigma over the last ``window_s`` differs from the window before by less than
    ``stall_rate * window_s`` (m). Bounded by 1.5x the time a free closing needs plus 1 s. The
    disturbances are then ramped out and the grasp settles for 0.2 s."""
    g = cell.robot.gripper
    dt = cell.sim.time_step
    lower = g.params.sigma_lower
    s_start = g.sigma()
    g.set_sigma(lower, speed=config.closing_speed, force=config.force_limit)
    W = max(2, int(round(window_s / dt)))
    max_steps = int(math.ceil(((s_start - lower) / config.closing_speed * 1.5 + 1.0) / dt))
    hist = np.empty(max_steps)
    stalled = empty = False
    k = 0
    for k in range(max_steps):
        cell.step()
        hist[k] = g.sigma()
        if hist[k] <= lower + 2e-4:
            empty = True
            break
        if k + 1 >= 2 * W and abs(hist[k - W + 1:k + 1].mean()
                                  - hist[k - 2 * W + 1:k - W + 1].mean()) < stall_rate * window_s:
            stalled = True
            break
    steps = k + 1
    cell.set_disturbances(False)
    cell.settle_disturbances()
    cell.step(int(round(0.2 / dt)))
    return ClosingLog(float(s_start), float(g.sigma()), steps * dt, steps, stalled, empty)


# =========================================================================================== evaluation
@dataclass(frozen=True, eq=False)
class GraspEvaluation:
    """The closed grasp against the prediction (errors in mm / deg; fingers in the robot's order).

    sigma_final (m), sigma_error_mm = sigma_final - sigma_0. finger_errors_mm: each finger centre's distance
    to its predicted centre (planner fingers at (grasp pose, sigma_0), carried by the object's measured
    motion since perception). contact_errors_mm: distance of each finger's measured contact point on the
    object (force-weighted) to the predicted contact point (predicted centre - finger radius x normal);
    NaN if that finger touches nothing. in_contact, contact_forces (N): finger-object contacts.
    expected_contacts: fingers that touch at the predicted grasp. nearest_grasp: index of the report's grasp
    nearest to the final configuration (max finger distance over relabelled copies), nearest_distance_mm.
    position_error_mm, angle_error_deg: gripper pose relative to the object vs the planned grasp.
    object_motion: the object's motion since perception: displacement of its perceived centroid (dx, dy)
    (m) and rotation dtheta (rad), displacement and pushing during closing included."""

    sigma_final: float
    sigma_error_mm: float
    finger_errors_mm: tuple[float, ...]
    contact_errors_mm: tuple[float, ...]
    in_contact: tuple[bool, ...]
    contact_forces: tuple[float, ...]
    expected_contacts: tuple[bool, ...]
    nearest_grasp: int
    nearest_distance_mm: float
    position_error_mm: float
    angle_error_deg: float
    angle_tolerance_deg: float
    object_motion: tuple[float, float, float]
    predicted_world: np.ndarray = field(repr=False, default=None)
    fingers_world: np.ndarray = field(repr=False, default=None)

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return _jsonable(d)


def _motion_since_perception(cell: Cell, state: PerceptionState) -> tuple[float, float, float]:
    x, y, th, _ = cell.object_pose()
    return _compose((x, y, th), _inverse(state.true_pose))


def _touching(c) -> bool:
    return c.distance <= _TOUCH_DISTANCE or c.normal_force > 0.0


def _centroid_motion(M, state: PerceptionState) -> tuple[float, float, float]:
    c = np.asarray(state.perception.contour.centroid, dtype=float)
    d = _apply(M, c[None])[0] - c
    return float(d[0]), float(d[1]), float(M[2])


def _copy_fingers(gripper: Gripper, pose, sigma: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(pose copy, fingers (n, 2)) for every relabelled copy of a configuration."""
    out = []
    for k in range(gripper.copies):
        pk = np.array([pose[0], pose[1], pose[2] + k * gripper.symmetry_period])
        out.append((pk, gripper.fingers(pk, sigma)))
    return out


def evaluate_grasp(cell: Cell, plan: PickPlan, state: PerceptionState) -> GraspEvaluation:
    """Measure the closed grasp and compare it with the plan (see GraspEvaluation)."""
    report, gripper = plan.report, plan.report.gripper
    g = cell.robot.gripper
    M = _motion_since_perception(cell, state)
    Minv = _inverse(M)
    sigma = g.sigma()
    Fw = g.finger_positions("world")[:, :2]
    Fc = _apply(Minv, Fw)                                   # actual finger centres, perception frame
    # nearest grasp over all grasps and relabelled copies (finger labels = the robot's)
    best = (math.inf, -1, None)
    planned = (math.inf, None, None)
    for i, gr in enumerate(report.grasps):
        for pk, P in _copy_fingers(gripper, gr.grasp.pose, gr.sigma0):
            D = float(np.max(np.linalg.norm(Fc - P, axis=1)))
            if D < best[0]:
                best = (D, i, pk)
            if i == plan.grasp_index and D < planned[0]:
                planned = (D, pk, P)
    _, pk, P = planned
    finger_err = np.linalg.norm(Fc - P, axis=1)
    # which fingers touch at the prediction, and where (finger-contour parameter -> object surface point)
    _, mapping = gripper.canonical_relabel(pk)
    cdict = plan.grasp.grasp.contacts_dict()
    rho = cell.params.finger_radius
    expected = np.array([mapping[k] in cdict for k in range(gripper.n_fingers)])
    pred_contact = P.copy()
    for k in range(gripper.n_fingers):
        s = cdict.get(mapping[k])
        if s is not None:
            n = report.contour.normal(np.array([s]))[0]
            pred_contact[k] = P[k] - rho * n / np.linalg.norm(n)
    contacts = [c for c in g.contacts() if c.body == cell.object and _touching(c)]
    n_f = gripper.n_fingers
    force = np.zeros(n_f)
    wsum = np.zeros((n_f, 2))
    for c in contacts:
        wgt = max(c.normal_force, 1e-9)
        force[c.finger] += c.normal_force
        wsum[c.finger] += wgt * np.asarray(c.position[:2])
    counts = np.array([sum(1 for c in contacts if c.finger == k) for k in range(n_f)])
    wtot = np.array([sum(max(c.normal_force, 1e-9) for c in contacts if c.finger == k) for k in range(n_f)])
    in_contact = counts > 0
    contact_err = np.full(n_f, np.nan)
    for k in range(n_f):
        if in_contact[k]:
            cw = wsum[k] / wtot[k]
            contact_err[k] = float(np.linalg.norm(_apply(Minv, cw[None])[0] - pred_contact[k]))
    # gripper pose relative to the object vs the planned grasp copy
    tx, ty, _, yaw = pose_xyz_yaw(*g.tcp_pose())
    gc = _compose(Minv, (float(tx), float(ty), float(yaw)))
    pos_err = float(np.hypot(gc[0] - pk[0], gc[1] - pk[1]))
    ang_err = float(_wrap(gc[2] - pk[2]))
    return GraspEvaluation(
        sigma_final=float(sigma), sigma_error_mm=(sigma - plan.sigma0) * 1e3,
        finger_errors_mm=tuple(float(v) * 1e3 for v in finger_err),
        contact_errors_mm=tuple(float(v) * 1e3 for v in contact_err),
        in_contact=tuple(bool(v) for v in in_contact), contact_forces=tuple(float(v) for v in force),
        expected_contacts=tuple(bool(v) for v in expected), nearest_grasp=int(best[1]),
        nearest_distance_mm=best[0] * 1e3, position_error_mm=pos_err * 1e3, angle_error_deg=math.degrees(ang_err),
        angle_tolerance_deg=math.degrees(plan.angle_tolerance), object_motion=_centroid_motion(M, state),
        predicted_world=_apply(M, P), fingers_world=Fw)


# =========================================================================================== lift
@dataclass(frozen=True)
class LiftCheck:
    """The lift: tcp and object rise (m, the object's centre of mass), its slip relative to the tcp during the
    lift (mm, of the centre of mass), its tilt from upright after the lift (deg), whether the object is
    still between the fingers (the mean of the finger centres lies inside
    the object's outline, carried by its measured motion), how many fingers touch it, and ``held``
    (rose with the gripper (>= 80 % of the tcp's rise), between the fingers, >= 2 fingers in contact)."""

    tcp_rise: float
    object_rise: float
    slip_mm: float
    tilt_deg: float
    between_fingers: bool
    fingers_in_contact: int
    held: bool


def lift_object(cell: Cell, motion: MotionPlan, state: PerceptionState, config: PickConfig) -> LiftCheck:
    """Lift by config.lift_height with the fingers still squeezing (finger friction -> lift_friction) and
    check the object came up between the fingers."""
    g = cell.robot.gripper
    if config.lift_friction is not None:
        g.set_finger_friction(config.lift_friction)
    c = cell.sim.client
    tcp0 = g.tcp_pose()[0]
    com0 = np.array(p.getBasePositionAndOrientation(cell.object, physicsClientId=c)[0])
    _follow(cell, motion.lift, settle_s=0.3)
    tcp1 = g.tcp_pose()[0]
    com1, q1 = p.getBasePositionAndOrientation(cell.object, physicsClientId=c)
    com1 = np.array(com1)
    tilt = math.degrees(math.acos(float(np.clip(np.array(p.getMatrixFromQuaternion(q1))[8], -1.0, 1.0))))
    tcp_rise, obj_rise = float(tcp1[2] - tcp0[2]), float(com1[2] - com0[2])
    slip = float(np.linalg.norm((com1 - tcp1) - (com0 - tcp0)))
    M = _motion_since_perception(cell, state)
    mid = _apply(_inverse(M), g.finger_positions("world")[:, :2].mean(axis=0)[None])   # perception frame
    between = bool(state.perception.contour.contains(mid)[0])
    n_touch = len({c.finger for c in g.contacts() if c.body == cell.object and _touching(c)})
    held = obj_rise >= 0.8 * tcp_rise and between and n_touch >= 2
    return LiftCheck(tcp_rise, obj_rise, slip * 1e3, tilt, bool(between), int(n_touch), bool(held))


# =========================================================================================== outcome
def classify(plan: PickPlan, ev: GraspEvaluation, lift: LiftCheck, closing: ClosingLog,
             config: PickConfig) -> tuple[Outcome, str]:
    """The outcome and a one-line reason (see the module doc)."""
    if closing.closed_on_nothing:
        return Outcome.LOST, "the fingers closed to the stroke limit on nothing"
    if not lift.held:
        why = []
        if lift.object_rise < 0.8 * lift.tcp_rise:
            why.append(f"object rose {lift.object_rise * 1e3:.1f} of {lift.tcp_rise * 1e3:.1f} mm")
        if not lift.between_fingers:
            why.append("object no longer between the fingers")
        if lift.fingers_in_contact < 2:
            why.append(f"{lift.fingers_in_contact} finger(s) in contact")
        return Outcome.LOST, "lift failed: " + ", ".join(why)
    if ev.nearest_grasp != plan.grasp_index:
        return Outcome.GRASPED_OTHER, (f"held in grasp {ev.nearest_grasp} (fingers {ev.nearest_distance_mm:.1f} mm "
                                       f"from it), not the planned grasp {plan.grasp_index}")
    tol = config.sigma_tolerance * 1e3
    if abs(ev.sigma_error_mm) > tol:
        return Outcome.GRASPED_OTHER, (f"held near grasp {plan.grasp_index} but sigma is {ev.sigma_error_mm:+.2f} mm "
                                       f"off sigma_0 (tolerance {tol:.2f} mm)")
    if ev.position_error_mm > config.position_tolerance * 1e3:
        return Outcome.GRASPED_OTHER, (f"held near grasp {plan.grasp_index} but the gripper is "
                                       f"{ev.position_error_mm:.2f} mm off its pose")
    if abs(ev.angle_error_deg) > ev.angle_tolerance_deg:
        return Outcome.GRASPED_OTHER, (f"held near grasp {plan.grasp_index} but turned {ev.angle_error_deg:+.1f} deg "
                                       f"(tolerance {ev.angle_tolerance_deg:.1f} deg)")
    worst = max(ev.finger_errors_mm)
    return Outcome.GRASPED_PREDICTED, (f"closed into grasp {plan.grasp_index}: sigma {ev.sigma_error_mm:+.2f} mm, "
                                       f"fingers within {worst:.2f} mm of the prediction, lift held")


# =========================================================================================== result
@dataclass(eq=False)
class PickResult:
    """Everything a run produced. ``outcome`` (Outcome) and ``reason`` (one line) always; the rest when
    the run got that far. wall_s / sim_s: wall and simulated seconds; timings: wall seconds per phase;
    images: written files by name. motion: the MotionPlan (tcp yaw and heights used).
    predicted_outcome: planner.target's prediction for the configured
    displacement (None without planner.target). object_poses: the object's true link pose (x, y, theta, z)
    at 'perception', after the 'displacement', after 'closing' and after the 'lift' (simulator truth)."""

    outcome: Outcome
    reason: str
    config: PickConfig
    perception: dict | None = None
    plan: PickPlan | None = None
    closing: ClosingLog | None = None
    evaluation: GraspEvaluation | None = None
    lift: LiftCheck | None = None
    predicted_outcome: str | None = None
    wall_s: float = 0.0
    sim_s: float = 0.0
    timings: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict)
    object_poses: dict = field(default_factory=dict)
    motion: MotionPlan | None = None

    @property
    def success(self) -> bool:
        return self.outcome == Outcome.GRASPED_PREDICTED

    @property
    def exit_code(self) -> int:
        """0 grasped-predicted, 2 the run could not be set up (perception / plan / ik / error), else 1."""
        if self.success:
            return 0
        return 2 if self.outcome in SETUP_FAILURES else 1

    def to_dict(self, timings: bool = True) -> dict:
        """JSON-ready dict; ``timings=False`` leaves out wall-clock numbers (for reproducibility checks)."""
        d = {"outcome": self.outcome.value, "reason": self.reason, "config": self.config.to_dict(),
             "perception": None, "plan": self.plan.to_dict() if self.plan else None,
             "closing": dataclasses.asdict(self.closing) if self.closing else None,
             "evaluation": self.evaluation.to_dict() if self.evaluation else None,
             "lift": dataclasses.asdict(self.lift) if self.lift else None,
             "predicted_outcome": self.predicted_outcome, "sim_s": self.sim_s, "images": dict(self.images),
             "object_poses": dict(self.object_poses),
             "motion": None if self.motion is None else {
                 "tcp_xy": (self.motion.x, self.motion.y), "tcp_yaw": self.motion.yaw, "z_hover": self.motion.z_hover,
                 "z_grasp": self.motion.z_grasp, "z_lift": self.motion.z_lift}}
        if self.perception is not None:
            d["perception"] = {k: v for k, v in self.perception.items() if timings or k != "timings_s"}
        if timings:
            d["wall_s"] = self.wall_s
            d["timings"] = dict(self.timings)
        if d["plan"] is not None and not timings:
            d["plan"].pop("wall_s", None)
        return _jsonable(d)

    def summary(self) -> str:
        """A few human-readable lines."""
        out = [f"outcome: {self.outcome.value} ({self.reason})"]
        if self.plan is not None:
            pl = self.plan
            s1 = f"{pl.sigma1 * 1e3:.2f}" if pl.sigma1 is not None else "none"
            out.append(f"plan: grasp {pl.grasp_index} of {len(pl.report.grasps)} ({pl.source}), sigma0 "
                       f"{pl.sigma0 * 1e3:.2f} mm, sigma1 {s1} mm, sigma_t {pl.sigma_t * 1e3:.2f} mm, "
                       f"pose ({pl.pose[0]:.4f}, {pl.pose[1]:.4f}, {math.degrees(pl.pose[2]):.1f} deg)")
        ev = self.evaluation
        if ev is not None:
            fe = ", ".join(f"{v:.2f}" for v in ev.finger_errors_mm)
            ce = ", ".join("-" if not math.isfinite(v) else f"{v:.2f}" for v in ev.contact_errors_mm)
            out.append(f"fingers vs prediction (mm): centres [{fe}], contacts [{ce}]")
            out.append(f"sigma error {ev.sigma_error_mm:+.3f} mm, gripper vs grasp {ev.position_error_mm:.2f} mm / "
                       f"{ev.angle_error_deg:+.2f} deg (tol {ev.angle_tolerance_deg:.1f} deg), nearest grasp "
                       f"{ev.nearest_grasp}")
        if self.lift is not None:
            out.append(f"lift held: {self.lift.held} (object rose {self.lift.object_rise * 1e3:.1f} of "
                       f"{self.lift.tcp_rise * 1e3:.1f} mm, slip {self.lift.slip_mm:.2f} mm, tilt "
                       f"{self.lift.tilt_deg:.1f} deg)")
        if self.predicted_outcome is not None:
            out.append(f"planner prediction for the displacement: {self.predicted_outcome}")
        rt = self.timings.get("physics_s")
        rtf = f", real-time factor {self.timings.get('physics_sim_s', 0.0) / rt:.1f}x" if rt else ""
        out.append(f"wall time {self.wall_s:.2f} s, sim time {self.sim_s:.2f} s{rtf}")
        return "\n".join(out)


# =========================================================================================== images
def _write_images(cfg: PickConfig, cell: Cell | None, state: PerceptionState | None, plan: PickPlan | None,
                  grasp_rgb, images: dict, outcome_text: str) -> None:
    """camera.png, grasp.png, final.png and run.gif (whatever the run got far enough to produce)."""
    from . import render as rd

    out = Path(cfg.images_dir)
    out.mkdir(parents=True, exist_ok=True)
    if state is not None:
        cal, per = cell.camera, state.perception
        z = TABLE_TOP_Z + per.height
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
        final = rd.render(cell.sim.client, cell.recorder_hi).rgb.copy()
        rd.draw_legend(final, [(f"final state: {outcome_text}", rd.WHITE)])
        images["final"] = str(rd.save_png(out / "final.png", final))
        if cell.recorder.frames:
            images["gif"] = str(rd.save_gif(out / "run.gif", cell.recorder.frames, cfg.gif_fps))


def _grasp_image(cell: Cell, state: PerceptionState, plan: PickPlan, ev: GraspEvaluation) -> np.ndarray:
    from . import render as rd

    img = render(cell.sim.client, cell.recorder_hi).rgb.copy()
    z = TABLE_TOP_Z + state.perception.height
    rho = cell.params.finger_radius
    rd.draw_discs(img, cell.recorder_hi, ev.predicted_world, z, rho, rd.RED, 2)
    M = _motion_since_perception(cell, state)
    _, pts = state.perception.contour.sample(24)
    rd.draw_outline(img, cell.recorder_hi, _apply(M, pts), z, rd.GREEN, 1)
    worst = max(ev.finger_errors_mm)
    rd.draw_legend(img, [(f"after closing: sigma {ev.sigma_error_mm:+.2f} mm vs sigma_0", rd.WHITE),
                         (f"predicted fingers (at the top face), max error {worst:.2f} mm", rd.RED),
                         ("perceived contour carried with the object", rd.GREEN)])
    return img


# =========================================================================================== run
def run_pick(config: PickConfig) -> PickResult:
    """Run one pick (see the module doc). Never raises for a failed run: faults become outcomes."""
    t_start = time.perf_counter()
    timings: dict = {}
    cell = state = plan = closing = ev = lift = motion = None
    predicted = None
    grasp_rgb = None
    images: dict = {}
    poses: dict = {}
    outcome, reason = Outcome.ERROR, "run did not finish"

    def phase(name, t0):
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0

    try:
        t0 = time.perf_counter()
        cell = build_cell(config)
        if config.images_dir is not None:
            from .render import FrameRecorder, viewing_camera

            ctr = config.object_pose[:2]
            cell.recorder = FrameRecorder(cell.sim.client, viewing_camera(ctr, 320, 240), config.gif_fps)
            cell.recorder_hi = viewing_camera(ctr, 640, 480)
        phase("setup_s", t0)

        t0 = time.perf_counter()
        try:
            state = perceive_object(cell)
        except PerceptionError as exc:
            raise _Fault(Outcome.PERCEPTION_FAILURE, str(exc)) from None
        poses["perception"] = cell.object_pose()
        phase("perception_s", t0)

        t0 = time.perf_counter()
        try:
            plan = plan_pick(state, cell.params, config)
        except _PlanError as exc:
            raise _Fault(Outcome.PLAN_FAILURE, str(exc)) from None
        if plan.external is not None and any(config.displacement):
            mod = importlib.import_module("planner.target")
            try:
                code = int(mod.predict(plan.external, [list(config.displacement)])[0])
                predicted = getattr(mod, "OUTCOME_NAMES", {}).get(code, str(code))
            except Exception as exc:  # a prediction is informative only
                log.info("planner.target.predict failed: %s", exc)
        phase("planning_s", t0)

        t0 = time.perf_counter()
        apply_displacement(cell, plan.report.contour.centroid, config.displacement)
        poses["displacement"] = cell.object_pose()
        try:
            motion = plan_motion(cell, plan, config, state.perception.height)
        except (IKError, TrajectoryError) as exc:
            raise _Fault(Outcome.IK_FAILURE, f"target ({plan.pose[0]:.3f}, {plan.pose[1]:.3f}) m not reachable: "
                                             f"{exc}") from None
        phase("motion_planning_s", t0)

        t0 = time.perf_counter()
        sim0 = cell.sim.time
        approach(cell, motion, plan)
        closing = close_gripper(cell, config)
        ev = evaluate_grasp(cell, plan, state)
        poses["closing"] = cell.object_pose()
        t_phys = time.perf_counter() - t0
        if config.images_dir is not None:
            t1 = time.perf_counter()
            grasp_rgb = _grasp_image(cell, state, plan, ev)
            t_phys -= time.perf_counter() - t1
        t0 = time.perf_counter()
        lift = lift_object(cell, motion, state, config)
        poses["lift"] = cell.object_pose()
        t_phys += time.perf_counter() - t0
        timings["physics_s"] = t_phys - (cell.recorder.render_s if cell.recorder is not None else 0.0)
        timings["physics_sim_s"] = cell.sim.time - sim0
        outcome, reason = classify(plan, ev, lift, closing, config)
    except _Fault as f:
        outcome, reason = f.outcome, f.reason
    except ConfigError as exc:
        outcome, reason = Outcome.ERROR, f"bad configuration: {exc}"
    except Exception as exc:  # a bug or an unforeseen simulator failure: report it, never raise
        log.debug("pick run failed", exc_info=True)
        msg = str(exc).splitlines()[0] if str(exc) else ""
        outcome, reason = Outcome.ERROR, f"{type(exc).__name__}: {msg}"
    finally:
        try:
            if config.images_dir is not None:
                t0 = time.perf_counter()
                try:
                    _write_images(config, cell, state, plan, grasp_rgb, images, outcome.value)
                except Exception as exc:
                    log.warning("could not write the report images: %s", exc)
                phase("images_s", t0)
        finally:
            sim_s = cell.sim.time if cell is not None else 0.0
            if cell is not None:
                cell.close()
    per = None
    if state is not None:
        pr = state.perception
        per = {"height": pr.height, "fit_residual": pr.fit_residual, "n_control": pr.contour.n,
               "mode": pr.mode, "noise_sigma": pr.noise_sigma, "timings_s": dict(pr.timings_s)}
    result = PickResult(outcome, reason, config, per, plan, closing, ev, lift, predicted,
                        time.perf_counter() - t_start, sim_s, timings, images, poses, motion)
    log.info("pick %s: %s", outcome.value, reason)
    return result
