"""The pick job's configuration and outcomes: pure data, no simulator (importable without PyBullet).

* :class:`Outcome`, :class:`Fault` (a run-ending event with its outcome), :class:`ConfigError`.
* :class:`PickConfig`: one pick run (the object(s), the gripper, the job's parameters, disturbances,
  the cell :class:`CellLayout`). :class:`ObjectSpec`: one more object on the table. :class:`Vibration`.

Frames and units: metres, radians, seconds; the table frame (z up, table top z = 0 = ``TABLE_TOP_Z``).
"""
from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from cell.core.camera import CameraCalibration
from cell.core.gripper_params import HOME_Q, GripperParams
from cell.core.meshes import MESHES
from cell.core.util import report_jsonable
from planner import shapes
from planner.contour import Contour
from planner.io import load_contour

__all__ = [
    "Outcome", "SETUP_FAILURES", "Fault", "ConfigError", "Vibration", "PickConfig", "ObjectSpec", "CellLayout",
    "GRIPPER_DEFAULTS", "PARK_Q", "IIWA_VELOCITY_LIMITS", "MESH_MARGIN", "LIFT_RATIO", "PART_MARGIN", "PART_OUTLINE_FRACTION",
    "FORCE_LIMIT", "PART_CLOSING_FORCE", "TABLE_TOP_Z", "TABLE_CENTRE", "ROBOT_BASE", "CAMERA_MOUNT_BASE",
    "make_gripper_params", "object_contour", "gui_available",
]

#: table top height in the table frame (m): the convention of the whole cell
TABLE_TOP_Z = 0.0
#: default table centre (x, y) (m), robot base (x, y, z) (m) and camera-mount foot (x, y, z) (m)
TABLE_CENTRE = (0.55, 0.0)
ROBOT_BASE = (0.0, 0.0, 0.0)
CAMERA_MOUNT_BASE = (0.95, 0.0, 0.0)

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

#: LBR iiwa 7 R800 maximum joint speeds (rad/s) from KUKA's data sheet (98, 98, 100, 130, 140, 180, 180 deg/s)
IIWA_VELOCITY_LIMITS = tuple(round(math.radians(v), 4) for v in (98, 98, 100, 130, 140, 180, 180))

#: default growth (m) of the duck's perceived outline: its convex (V-HACD) collision parts stand out of
#: the rendered surface the camera sees
MESH_MARGIN = 0.002

#: a lift holds when the object rose at least this fraction of the tcp's rise (pipeline and commissioning)
LIFT_RATIO = 0.8
#: default growth (m) of a mesh part's perceived outline (cell.sim.parts: the camera sees its convex pieces,
#: the collision shape itself; this covers their 0.1 mm collision margin). Measured on 19 library parts:
#: 0.5 mm left the final sigma 0.3-1.4 mm below sigma_0, 0.1 mm within +-0.45 mm.
PART_MARGIN = 0.0001
#: the fingertip height chosen for a 3-D part: this fraction of its perceived height (at least
#: PickConfig.fingertip_height); the slab above it is the outline planned on
PART_OUTLINE_FRACTION = 0.3
#: the finger drive's force cap (N) while closing on a prism, and for every lift
FORCE_LIMIT = 20.0
#: the force cap (N) while closing on a 3-D (mesh) part: close gently, then grip with FORCE_LIMIT for the lift.
#: The fingers of a firm squeeze touch a 3-D part at different heights and on sloped faces, and their
#: torque tips a light part over (measured on 17 library parts at 0.1 kg, equilateral gripper: at 20 N
#: three parts tipped 10-90 deg while closing and ended in another grasp; at 3 N none did)
PART_CLOSING_FORCE = 3.0
#: the slab planned on is at least this thick (m): the outline height stays this far below the part's top
MIN_SLAB = 0.004



class ConfigError(ValueError):
    """An invalid pick configuration (the message names the field)."""


class Fault(Exception):
    """A run-ending event with its outcome (run_pick turns it into a result; other drivers of the pick
    steps, e.g. cell.experiments, catch it by its ``outcome`` and ``reason``)."""

    def __init__(self, outcome: Outcome, reason: str):
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason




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


def _object_spec(spec) -> str:
    """A validated object spec (shape name, contour file, or a mesh part: a library name or an OBJ / STL /
    URDF file with optional ``?scale=...&density=...``, see cell.sim.parts) as a string; ConfigError now rather
    than mid-run (a mesh part's file is checked to exist here, read when the cell is built)."""
    if not isinstance(spec, (str, os.PathLike)) or not str(spec):
        raise ConfigError(f"object must be a shape name, a contour file or a mesh name, got {spec!r}")
    spec = str(spec)
    if spec in MESHES:
        from cell.core.part_specs import PartError, check_spec

        try:
            return check_spec(spec)
        except PartError as exc:
            raise ConfigError(str(exc)) from None
    object_contour(spec)
    return spec


@dataclass(frozen=True)
class CellLayout:
    """Where the cell's fixed parts stand (table frame: z up, table top at z = 0; m, rad).

    robot_base: (x, y, z, yaw) of the arm's base. table_centre (x, y), table_size (x, y), table_thickness:
    the table box, its top face at z = 0. camera_mount: (x, y, yaw) of the camera post's foot (with yaw pi
    its bar points along -x); None = no mount (a ceiling camera). camera_mount_height, camera_bar_length:
    the post's height and the bar's length (m). camera: the overhead RGB-D camera's calibration
    (cell.core.camera.CameraCalibration: intrinsics, clipping planes, pose); None = the default overhead
    camera above PickConfig.camera_center at PickConfig.camera_distance. joint_velocity_limits (rad/s),
    joint_acceleration_limits (rad/s^2), joint_jerk_limits (rad/s^3): the arm's rate limits per joint (7
    values or one for all): the motion is planned within them and the commissioning checks hold the
    executed trajectory to them. Defaults: the LBR iiwa 7 R800 data-sheet joint speeds; acceleration
    5 rad/s^2 and jerk 50 rad/s^3 are assumed (the data sheet gives none): enter your robot's values."""

    robot_base: tuple[float, float, float, float] = (*ROBOT_BASE, 0.0)
    table_centre: tuple[float, float] = TABLE_CENTRE
    table_size: tuple[float, float] = (0.6, 0.9)
    table_thickness: float = 0.05
    camera_mount: tuple[float, float, float] | None = (CAMERA_MOUNT_BASE[0], CAMERA_MOUNT_BASE[1], math.pi)
    camera_mount_height: float = 1.0
    camera_bar_length: float = 0.4
    camera: CameraCalibration | None = None
    joint_velocity_limits: tuple[float, ...] = IIWA_VELOCITY_LIMITS
    joint_acceleration_limits: tuple[float, ...] = (5.0,) * 7
    joint_jerk_limits: tuple[float, ...] = (50.0,) * 7

    def __post_init__(self):
        s = object.__setattr__
        for name, hi in (("joint_velocity_limits", 10.0), ("joint_acceleration_limits", 100.0),
                         ("joint_jerk_limits", 5000.0)):
            v = getattr(self, name)
            vals = (v,) * 7 if isinstance(v, (int, float)) and not isinstance(v, bool) else v
            vals = _vec(f"layout.{name}", vals, 7)
            for i, x in enumerate(vals):
                _finite(f"layout.{name}[{i}]", x, 0.0, hi, strict_lo=True)
            s(self, name, vals)
        rb = _vec("layout.robot_base", self.robot_base, 4)
        if abs(rb[2]) > 0.5:
            raise ConfigError(f"layout.robot_base z must be within 0.5 m of the table top, got {rb[2]:g}")
        s(self, "robot_base", rb)
        s(self, "table_centre", _vec("layout.table_centre", self.table_centre, 2))
        ts = _vec("layout.table_size", self.table_size, 2)
        for i, v in enumerate(ts):
            _finite(f"layout.table_size[{i}] (m)", v, 0.1, 3.0)
        s(self, "table_size", ts)
        _finite("layout.table_thickness (m)", self.table_thickness, 0.0, 0.5, strict_lo=True)
        if self.camera_mount is not None:
            s(self, "camera_mount", _vec("layout.camera_mount", self.camera_mount, 3))
        _finite("layout.camera_mount_height (m)", self.camera_mount_height, 0.2, 3.0)
        _finite("layout.camera_bar_length (m)", self.camera_bar_length, 0.05, 2.0)
        if isinstance(self.camera, Mapping):     # e.g. read back from a JSON run log
            cam = dict(self.camera)
            try:
                cam["position"] = tuple(float(v) for v in cam["position"])
                cam["rotation"] = tuple(tuple(float(v) for v in row) for row in cam["rotation"])
                s(self, "camera", CameraCalibration(**cam))
            except (KeyError, TypeError, ValueError) as exc:
                raise ConfigError(f"layout.camera: {exc}") from None
        if self.camera is not None and not isinstance(self.camera, CameraCalibration):
            raise ConfigError(f"layout.camera must be a CameraCalibration, got {type(self.camera).__name__}")

    def table_contains(self, xy, margin: float = 0.0) -> bool:
        """Whether the table point ``xy`` (m) lies on the table top, ``margin`` (m) inside its edges."""
        dx, dy = abs(xy[0] - self.table_centre[0]), abs(xy[1] - self.table_centre[1])
        return dx <= self.table_size[0] / 2 - margin and dy <= self.table_size[1] / 2 - margin


@dataclass(frozen=True)
class ObjectSpec:
    """One more object on the table (not the one to pick): a shape name, contour file or mesh name (as
    PickConfig.object), its pose (x, y, theta) (m, rad), prism height (m) and mass (kg), and a name for
    reports (default: the object spec)."""

    object: str
    pose: tuple[float, float, float] = (0.55, 0.0, 0.0)
    height: float = 0.03
    mass: float = 0.1
    name: str | None = None

    def __post_init__(self):
        s = object.__setattr__
        s(self, "object", _object_spec(self.object))
        s(self, "pose", _vec(f"object {self.object!r} pose", self.pose, 3))
        _finite(f"object {self.object!r} height (m)", self.height, 0.0, 0.07, strict_lo=True)
        _finite(f"object {self.object!r} mass (kg)", self.mass, 0.0, 5.0, strict_lo=True)
        if self.name is None:
            s(self, "name", Path(self.object.partition("?")[0] if self.object in MESHES else self.object).name)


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
        frame, m) or a mesh part (cell.sim.parts: ``duck``, ``teddy``, ``mug``, ``random_urdfs/NNN``, ... or an
        ``.obj`` / ``.stl`` / ``.urdf`` file; ``PATH?scale=S&density=D``: file units x S = metres, density
        in kg/m^3). object_pose: (x, y, theta) of the object frame on the table (a mesh part: its rest
        frame, origin over its centre of mass). object_height: prism height (m); object_mass (kg; a mesh
        part's density replaces it).
    gripper: a gripper kind ('equilateral', 'parallel-jaw', 'two-finger') or a GripperParams; sigma_max, c
        override the kind's defaults (GRIPPER_DEFAULTS).
    finger_friction: finger contact friction while approaching and closing (0 = frictionless, the theory's
        assumption). lift_friction: finger friction switched on for the lift (None: keep finger_friction).
    table_friction: object-table friction coefficient. seed: seeds every random draw of the run.
    displacement: (dx, dy, dtheta) applied to the object after perception: a turn by dtheta about the
        perceived centroid, then a shift by (dx, dy) (m, m, rad; planner.target's convention).
    vibration: a Vibration (table shake, random pushes) during approach and closing.
    closing_speed (m/s of sigma), force_limit (N): the finger drive's force cap while closing (None:
        FORCE_LIMIT 20 N for a prism, PART_CLOSING_FORCE 3 N for a 3-D part; :attr:`closing_force`).
        lift_force (N): its cap from the lift on (None: the closing force for a prism, at least FORCE_LIMIT
        for a 3-D part: close gently, then grip firmly; :attr:`lift_grip_force`).
    time_step (s), solver_iterations: physics settings. depth_noise: camera depth noise std (m).
    camera_center: table point (x, y) under the overhead camera (default TABLE_CENTRE), camera_distance (m).
    target: 'auto' (planner.target.plan_target when that module exists, else the midpoint rule),
        'planner' (require it) or 'midpoint' (the grasp pose opened to sigma0 + 0.5 (sigma1 - sigma0)).
    sigma_margin: the midpoint opening stays this far below sigma_max (m).
    fingertip_height: fingertip height above the table at the grasp (m; for a mesh part the lowest one,
        see outline_height). hover_height: fingertips above the object's top before the descent (m).
        lift_height (m).
    outline_height: the height above the table (m) of the fingertips at the grasp and of the bottom of the
        slab whose outline is planned on (the fingers touch the part between their tips and the palm).
        None = chosen per part: a prism (vertical walls) is planned on its top-face outline with the
        fingertips at fingertip_height; a mesh part on the slab above max(fingertip_height,
        PART_OUTLINE_FRACTION x its perceived height), at most MIN_SLAB below its top, rounded to 0.1 mm
        (:meth:`outline_height_for`). The run report states it (perception.outline_height).
    object_margin: the perceived outline is grown by finger radius + this (m) for planning; None = 0 for
        prisms, MESH_MARGIN for the duck (its convex collision parts stand out of the rendered surface)
        and PART_MARGIN for the other mesh parts (the camera sees their collision pieces).
    sigma_tolerance, position_tolerance (m): 'grasped-predicted' bounds on |sigma - sigma_0| and on the
        gripper position relative to the object.
    min_persistence: only grasps whose cage is at least this deep (m, elder-rule persistence, see
        planner.types.Grasp) are targets; None = max(1 mm, 3 x the perceived outline's fit residual), so
        micro-cages made by perception ripples are never chosen.
    layout: the cell's fixed parts (CellLayout: robot base, table, camera mount, camera calibration).
    extra_objects: more objects on the table (ObjectSpec), obstacles for the run. pick_near: table point
        (x, y) (m) naming the object to pick when the camera sees several (the nearest is taken); None =
        the camera must see exactly one. record: write the run log (cell.bench.recording.RunLog, .npz) there.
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
    force_limit: float | None = None
    lift_force: float | None = None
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
    outline_height: float | None = None
    object_margin: float | None = None
    sigma_tolerance: float = 1e-3
    position_tolerance: float = 2e-3
    min_persistence: float | None = None
    images_dir: str | None = None
    gif_fps: float = 10.0
    gui: bool = False
    layout: CellLayout = field(default_factory=CellLayout)
    extra_objects: tuple[ObjectSpec, ...] = ()
    pick_near: tuple[float, float] | None = None
    record: str | None = None

    def __post_init__(self):
        s = object.__setattr__
        s(self, "object", _object_spec(self.object))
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
        if self.force_limit is not None:
            _finite("force_limit (N)", self.force_limit, 0.0, 500.0, strict_lo=True)
        if self.lift_force is not None:
            _finite("lift_force (N)", self.lift_force, 0.0, 500.0, strict_lo=True)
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
        if self.outline_height is not None:
            _finite("outline_height (m)", self.outline_height, 0.0, 0.1, strict_lo=True)
        if self.object_margin is not None:
            _finite("object_margin (m)", self.object_margin, 0.0, 0.01)
        _finite("sigma_tolerance (m)", self.sigma_tolerance, 0.0, 0.05, strict_lo=True)
        _finite("position_tolerance (m)", self.position_tolerance, 0.0, 0.05, strict_lo=True)
        if self.min_persistence is not None:
            _finite("min_persistence (m)", self.min_persistence, 0.0, 0.05)
        _finite("gif_fps", self.gif_fps, 0.0, 60.0, strict_lo=True)
        if self.images_dir is not None:
            s(self, "images_dir", str(self.images_dir))
        if isinstance(self.layout, Mapping):
            try:
                s(self, "layout", CellLayout(**self.layout))
            except TypeError as exc:
                raise ConfigError(f"layout: {exc}") from None
        elif not isinstance(self.layout, CellLayout):
            raise ConfigError(f"layout must be a CellLayout, got {type(self.layout).__name__}")
        extra = []
        for o in self.extra_objects:
            if isinstance(o, Mapping):
                try:
                    o = ObjectSpec(**o)
                except TypeError as exc:
                    raise ConfigError(f"extra object: {exc}") from None
            elif not isinstance(o, ObjectSpec):
                raise ConfigError(f"extra_objects must hold ObjectSpec, got {type(o).__name__}")
            extra.append(o)
        s(self, "extra_objects", tuple(extra))
        if self.pick_near is not None:
            s(self, "pick_near", _vec("pick_near", self.pick_near, 2))
        if self.record is not None:
            s(self, "record", str(self.record))
        if not self.layout.table_contains(self.object_pose[:2]):
            raise ConfigError(f"object_pose ({self.object_pose[0]:g}, {self.object_pose[1]:g}) m is not on the "
                              f"table (centre {self.layout.table_centre}, size {self.layout.table_size} m)")

    @property
    def params(self) -> GripperParams:
        return self.gripper

    @classmethod
    def from_dict(cls, d: Mapping) -> PickConfig:
        """The PickConfig of a :meth:`to_dict` dict (e.g. a run log's meta["config"])."""
        d = dict(d)
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ConfigError(f"unknown PickConfig field(s) {', '.join(unknown)}")
        g = d.get("gripper")
        if isinstance(g, Mapping):
            d["gripper"] = GripperParams(**g)
        return cls(**d)

    @property
    def margin(self) -> float:
        """The object margin actually used (m)."""
        if self.object_margin is not None:
            return float(self.object_margin)
        if self.object in MESHES:
            return MESH_MARGIN if self.object.partition("?")[0] == "duck" else PART_MARGIN
        return 0.0

    @property
    def closing_force(self) -> float:
        """The finger drive's force cap while closing (N): force_limit, else the default for the object."""
        if self.force_limit is not None:
            return float(self.force_limit)
        return PART_CLOSING_FORCE if self.is_mesh_part else FORCE_LIMIT

    @property
    def lift_grip_force(self) -> float:
        """The finger drive's force cap from the lift on (N): lift_force, else the closing force (a prism)
        or at least FORCE_LIMIT (a 3-D part)."""
        if self.lift_force is not None:
            return float(self.lift_force)
        return max(self.closing_force, FORCE_LIMIT) if self.is_mesh_part else self.closing_force

    @property
    def is_mesh_part(self) -> bool:
        """Whether the object to pick is a mesh part (cell.sim.parts) rather than a prism."""
        return self.object in MESHES

    def outline_height_for(self, top_height: float) -> float | None:
        """The outline height (m above the table, see the class doc) for a part perceived ``top_height``
        (m) tall; None = a prism's top-face outline (fingertips at fingertip_height)."""
        if self.outline_height is not None:
            return float(self.outline_height)
        if not self.is_mesh_part:
            return None
        h = max(self.fingertip_height, PART_OUTLINE_FRACTION * float(top_height))
        h = max(min(h, float(top_height) - MIN_SLAB), 0.5 * self.fingertip_height)
        return round(float(h), 4)       # 0.1 mm steps: a re-perceived frame gives the same slab

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return report_jsonable(d)




def gui_available() -> bool:
    """Whether a display exists for the PyBullet GUI (X11 or Wayland)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))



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
    raise ConfigError(f"unknown object {spec!r} (a contour file, an .obj, .stl or .urdf file, or one of: {known})")

