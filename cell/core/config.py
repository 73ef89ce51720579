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
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from cell.core.camera import CameraCalibration
from cell.core.gripper_params import HOME_Q, GripperParams
from cell.core.meshes import MESHES
from cell.core.schema import (
    ConfigError,
    Rule,
    Table,
    any_value,
    apply_rules,
    choice,
    error,
    flag,
    integer,
    item_path,
    nest,
    number,
    rules_of,
    setting,
    text,
    vector,
)
from cell.core.util import report_jsonable
from planner import shapes
from planner.contour import Contour
from planner.io import load_contour

__all__ = [
    "Outcome", "SETUP_FAILURES", "Fault", "ConfigError", "Vibration", "PickConfig", "ObjectSpec", "CellLayout",
    "GRIPPER_DEFAULTS", "PARK_Q", "IIWA_VELOCITY_LIMITS", "MESH_MARGIN", "LIFT_RATIO", "PART_MARGIN", "PART_OUTLINE_FRACTION",
    "PART_OUTLINE_RETRY_FRACTIONS", "FORCE_LIMIT", "PART_CLOSING_FORCE", "TABLE_TOP_Z", "TABLE_CENTRE", "ROBOT_BASE",
    "CAMERA_MOUNT_BASE",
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
#: m: the finger clearance every prediction asks for: a finger passing closer to the perceived outline on the
#: way down (beside a wall; cell.pipeline.contact_walls.finger_margins) is predicted to land on the part. The
#: measured landing threshold of the cell's descent (path deviation up to 0.2 mm, opening within 0.2 mm): on the
#: prism experiments every finger planned within 0.3 mm of the perceived pear touched it (14 of 14), none planned
#: 0.3-0.5 mm away (0 of 2); on the library parts, without shake, every finger planned inside a wall's outline
#: touched (14 of 14), none of those planned 0.27-0.54 mm beside one did (0 of 5); shaken, fingers planned 0.02,
#: 0.23 and 0.25 mm from a wall's outline at the envelope's worst point touched, 0.39 and 0.50 mm did not (and 0.14,
#: 0.18 mm did not either). planner.target's own target margin (0.5 mm, which its tolerance counts) is a
#: safety margin above it: a displacement inside the tolerance is predicted clear with 0.2 mm to spare.
PREDICTION_FINGER_MARGIN = 3e-4
#: the other fractions of a 3-D part's height tried, in this order, when the grasp chosen on the default slab
#: has a shallow contact (PickConfig.min_contact_wall). Only higher slabs: fingertips at 12 % or 20 % of the
#: height picked 9-11 of 19 library parts against 13 at 30 %, and the teddy's slab at 20 % (every contact on a
#: wall) closed 2.6 mm below its sigma_0 (the rounded body's low slab is wider than what the fingers meet);
#: random_urdfs/004's grasp stands on walls at 50 % and is picked there
PART_OUTLINE_RETRY_FRACTIONS = (0.4, 0.5)
#: the finger drive's force cap (N) while closing on a prism, and for every lift
FORCE_LIMIT = 20.0
#: the force cap (N) while closing on a 3-D (mesh) part: close gently, then grip with FORCE_LIMIT for the lift.
#: The fingers of a firm squeeze touch a 3-D part at different heights and on sloped faces, and their
#: torque tips a light part over (measured on 17 library parts at 0.1 kg, equilateral gripper: at 20 N
#: three parts tipped 10-90 deg while closing and ended in another grasp; at 3 N none did)
PART_CLOSING_FORCE = 3.0
#: the slab planned on is at least this thick (m): the outline height stays this far below the part's top
MIN_SLAB = 0.004



class Fault(Exception):
    """A run-ending event with its outcome (run_pick turns it into a result; other drivers of the pick
    steps, e.g. cell.experiments, catch it by its ``outcome`` and ``reason``)."""

    def __init__(self, outcome: Outcome, reason: str):
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason




# =========================================================================================== config
def _implausible_displacement(d) -> str | None:
    if math.hypot(d[0], d[1]) > 0.05 or abs(d[2]) > math.pi:
        return f"{list(d)} is implausibly large (|dx, dy| <= 0.05 m, |dtheta| <= pi)"
    return None


def _robot_base_height(b) -> str | None:
    return f"z must be within 0.5 m of the table top, got {b[2]:g}" if abs(b[2]) > 0.5 else None


def _path_text(v):
    """A path given as str or os.PathLike, as str (anything else is left for the rule to refuse)."""
    return os.fspath(v) if isinstance(v, os.PathLike) else v


def _per_joint(v):
    """One number for all 7 joints, or 7 numbers."""
    return (v,) * 7 if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) else v


def _nested(cls, value, path: str):
    """``value`` as a ``cls`` (a dataclass of this module): an instance as is, a table (e.g. read back from a
    JSON run log) constructed with its errors under ``path`` (``vibration.amplitude``)."""
    if isinstance(value, cls):
        return value
    if not isinstance(value, Mapping):
        raise ConfigError(f"{path} must be a {cls.__name__} or a table of its fields, got {type(value).__name__}",
                          path)
    Table({f.name: None for f in dataclasses.fields(cls)}).check_keys(value, path)
    try:
        return cls(**value)
    except ConfigError as exc:
        raise nest(exc, path) from None


@dataclass(frozen=True)
class Vibration:
    """Disturbances during the approach and the closing, drawn from the run's seeded generator.

    amplitude (m), frequency (Hz): the table is shaken sinusoidally along a horizontal ``direction``
    (rad from world x; None = drawn at random), ramped in and out over ``ramp`` s; the object rides on
    it by friction. push_force (N), push_rate (mean pushes per simulated second), push_duration (s):
    random horizontal force pulses on the object's centre of mass, random directions."""

    amplitude: float = setting(0.0, number(0.0, 0.05, unit="m"))
    frequency: float = setting(0.0, number(0.0, 100.0, unit="Hz"))
    direction: float | None = setting(None, number(unit="rad", optional=True))
    push_force: float = setting(0.0, number(0.0, 100.0, unit="N"))
    push_rate: float = setting(0.0, number(0.0, 100.0, unit="1/s"))
    push_duration: float = setting(0.05, number(gt=0.0, hi=1.0, unit="s"))
    ramp: float = setting(0.25, number(0.0, 5.0, unit="s"))

    def __post_init__(self):
        apply_rules(self)
        if self.amplitude > 0 and self.frequency <= 0:
            raise ConfigError("frequency (Hz) must be > 0: a vibration with an amplitude needs a frequency",
                              "frequency")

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

    robot_base: tuple[float, float, float, float] = setting(
        (*ROBOT_BASE, 0.0), vector(4, "[x, y, z, yaw]", check=_robot_base_height))
    table_centre: tuple[float, float] = setting(TABLE_CENTRE, vector(2, "[x, y]"))
    table_size: tuple[float, float] = setting((0.6, 0.9), vector(2, "[sx, sy]", item=number(0.1, 3.0, unit="m")))
    table_thickness: float = setting(0.05, number(gt=0.0, hi=0.5, unit="m"))
    camera_mount: tuple[float, float, float] | None = setting(
        (CAMERA_MOUNT_BASE[0], CAMERA_MOUNT_BASE[1], math.pi), vector(3, "[x, y, yaw]", optional=True))
    camera_mount_height: float = setting(1.0, number(0.2, 3.0, unit="m"))
    camera_bar_length: float = setting(0.4, number(0.05, 2.0, unit="m"))
    camera: CameraCalibration | None = setting(None, any_value())
    joint_velocity_limits: tuple[float, ...] = setting(
        IIWA_VELOCITY_LIMITS, vector(7, "(one per joint)", item=number(gt=0.0, hi=10.0, unit="rad/s"),
                                     convert=_per_joint))
    joint_acceleration_limits: tuple[float, ...] = setting(
        (5.0,) * 7, vector(7, "(one per joint)", item=number(gt=0.0, hi=100.0, unit="rad/s^2"), convert=_per_joint))
    joint_jerk_limits: tuple[float, ...] = setting(
        (50.0,) * 7, vector(7, "(one per joint)", item=number(gt=0.0, hi=5000.0, unit="rad/s^3"), convert=_per_joint))

    def __post_init__(self):
        apply_rules(self)
        if isinstance(self.camera, Mapping):     # e.g. read back from a JSON run log
            cam = dict(self.camera)
            try:
                cam["position"] = tuple(float(v) for v in cam["position"])
                cam["rotation"] = tuple(tuple(float(v) for v in row) for row in cam["rotation"])
                object.__setattr__(self, "camera", CameraCalibration(**cam))
            except (KeyError, TypeError, ValueError) as exc:
                raise ConfigError(f"camera: {exc}", "camera") from None
        if self.camera is not None and not isinstance(self.camera, CameraCalibration):
            raise ConfigError(f"camera must be a CameraCalibration, got {type(self.camera).__name__}", "camera")

    def table_contains(self, xy, margin: float = 0.0) -> bool:
        """Whether the table point ``xy`` (m) lies on the table top, ``margin`` (m) inside its edges."""
        dx, dy = abs(xy[0] - self.table_centre[0]), abs(xy[1] - self.table_centre[1])
        return dx <= self.table_size[0] / 2 - margin and dy <= self.table_size[1] / 2 - margin


@dataclass(frozen=True)
class ObjectSpec:
    """One more object on the table (not the one to pick): a shape name, contour file or mesh name (as
    PickConfig.object), its pose (x, y, theta) (m, rad), prism height (m) and mass (kg), and a name for
    reports (default: the object spec)."""

    object: str = setting(rule=Rule("any", convert=_object_spec))
    pose: tuple[float, float, float] = setting((0.55, 0.0, 0.0), vector(3, "[x, y, theta]"))
    height: float = setting(0.03, number(gt=0.0, hi=0.07, unit="m"))
    mass: float = setting(0.1, number(gt=0.0, hi=5.0, unit="kg"))
    name: str | None = setting(None, text(optional=True))

    def __post_init__(self):
        apply_rules(self)
        if self.name is None:
            object.__setattr__(self, "name", Path(self.object.partition("?")[0] if self.object in MESHES
                                                  else self.object).name)


def make_gripper_params(kind: str, sigma_max: float | None = None, c: float | None = None,
                        **physical) -> GripperParams:
    """GripperParams of ``kind`` with the planner fields from :data:`GRIPPER_DEFAULTS` unless given
    (ConfigError with the field's path: ``kind``, ``c``, ``finger_radius``, ...)."""
    choice(*GRIPPER_DEFAULTS)(kind, "kind")
    d = dict(GRIPPER_DEFAULTS[kind])
    if sigma_max is not None:
        d["sigma_max"] = sigma_max
    if c is not None:
        if kind != "parallel-jaw":
            raise ConfigError(f"c applies only to kind = 'parallel-jaw' (the finger spacing), not {kind!r}", "c")
        d["c"] = c
    GRIPPER_TABLE.check_keys(physical, "")
    return GripperParams(kind=kind, **d, **physical)


#: a gripper given as a table (scenario [gripper], experiment [grid].grippers entries, a run log):
#: ``kind`` (or ``type``), ``sigma_max``, ``c`` and the physical fields of GripperParams, with their rules
GRIPPER_TABLE = Table({"kind": None, **rules_of(GripperParams)})


def _gripper(value, sigma_max, c) -> GripperParams:
    """PickConfig.gripper from a kind name, a table (``kind`` or ``type`` + fields) or a GripperParams."""
    if isinstance(value, GripperParams):
        return value
    try:
        if isinstance(value, str):
            return make_gripper_params(value, sigma_max, c)
        if not isinstance(value, Mapping):
            raise ConfigError(f"must be a kind name, a table or a GripperParams, got {type(value).__name__}")
        g = dict(value)
        kind = g.pop("kind", g.pop("type", None))
        if kind is None:
            raise ConfigError("kind is required (a gripper table needs a 'kind')", "kind")
        return make_gripper_params(kind, g.pop("sigma_max", sigma_max), g.pop("c", c), **g)
    except ConfigError as exc:
        raise nest(exc, "gripper") from None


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
    min_contact_wall: a 3-D part's grasp contact is *shallow* when the part rises less than this (m) above
        the fingertips there (a sloped face crossing the fingertip height, measured in the depth image:
        cell.pipeline.contact_walls). Grasps without shallow contacts are tried first; when the chosen one
        still has one and outline_height is not set, the slab is re-perceived from the same frame at the
        heights of PART_OUTLINE_RETRY_FRACTIONS; a prediction about a grasp with a shallow contact is
        reported uncertain. 0 = off.
    layout: the cell's fixed parts (CellLayout: robot base, table, camera mount, camera calibration).
    extra_objects: more objects on the table (ObjectSpec), obstacles for the run. pick_near: table point
        (x, y) (m) naming the object to pick when the camera sees several (the nearest is taken); None =
        the camera must see exactly one. record: write the run log (cell.bench.recording.RunLog, .npz) there.
    images_dir: write camera.png (contour and planned fingers on the camera image), grasp.png, final.png and
        run.gif there (None: render nothing). gif_fps: frames per simulated second. gui: PyBullet GUI.
    """

    object: str = setting("pear", Rule("any", convert=_object_spec))
    object_pose: tuple[float, float, float] = setting((0.55, 0.0, 0.4), vector(3, "[x, y, theta]"))
    object_height: float = setting(0.03, number(gt=0.0, hi=0.07, unit="m"))
    object_mass: float = setting(0.1, number(gt=0.0, hi=5.0, unit="kg"))
    gripper: Any = setting("equilateral", any_value(optional=False))
    sigma_max: float | None = setting(None, number(gt=0.0, unit="m", optional=True))
    c: float | None = setting(None, number(gt=0.0, unit="m", optional=True))
    finger_friction: float = setting(0.0, number(0.0, 5.0))
    lift_friction: float | None = setting(1.0, number(0.0, 5.0, optional=True))
    table_friction: float = setting(0.4, number(0.0, 5.0))
    seed: int = setting(0, integer(0))
    displacement: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), vector(3, "[dx, dy, dtheta]", check=_implausible_displacement))
    vibration: Vibration = setting(rule=any_value(optional=False), factory=Vibration)
    closing_speed: float = setting(0.01, number(gt=0.0, hi=0.2, unit="m/s"))
    force_limit: float | None = setting(None, number(gt=0.0, hi=500.0, unit="N", optional=True))
    lift_force: float | None = setting(None, number(gt=0.0, hi=500.0, unit="N", optional=True))
    time_step: float = setting(1.0 / 240.0, number(gt=0.0, hi=0.01, unit="s"))
    solver_iterations: int = setting(50, integer(1, 1000))
    depth_noise: float = setting(5e-4, number(0.0, 0.01, unit="m"))
    camera_center: tuple[float, float] | None = setting(None, vector(2, "[x, y]", optional=True))
    camera_distance: float = setting(0.7, number(0.2, 2.0, unit="m"))
    target: str = setting("auto", choice("auto", "planner", "midpoint"))
    sigma_margin: float = setting(0.002, number(0.0, 0.05, unit="m"))
    fingertip_height: float = setting(0.005, number(gt=0.0, hi=0.05, unit="m"))
    hover_height: float = setting(0.05, number(0.005, 0.2, unit="m"))
    lift_height: float = setting(0.10, number(gt=0.0, hi=0.3, unit="m"))
    outline_height: float | None = setting(None, number(gt=0.0, hi=0.1, unit="m", optional=True))
    object_margin: float | None = setting(None, number(0.0, 0.01, unit="m", optional=True))
    sigma_tolerance: float = setting(1e-3, number(gt=0.0, hi=0.05, unit="m"))
    position_tolerance: float = setting(2e-3, number(gt=0.0, hi=0.05, unit="m"))
    min_persistence: float | None = setting(None, number(0.0, 0.05, unit="m", optional=True))
    min_contact_wall: float = setting(0.003, number(0.0, 0.05, unit="m"))
    images_dir: str | None = setting(None, Rule("text", optional=True, convert=_path_text))
    gif_fps: float = setting(10.0, number(gt=0.0, hi=60.0))
    gui: bool = setting(False, flag())
    layout: CellLayout = setting(rule=any_value(optional=False), factory=CellLayout)
    extra_objects: tuple[ObjectSpec, ...] = setting((), any_value(optional=False))
    pick_near: tuple[float, float] | None = setting(None, vector(2, "[x, y]", optional=True))
    record: str | None = setting(None, Rule("text", optional=True, convert=_path_text))

    def __post_init__(self):
        s = object.__setattr__
        apply_rules(self)
        s(self, "gripper", _gripper(self.gripper, self.sigma_max, self.c))
        s(self, "vibration", _nested(Vibration, self.vibration, "vibration"))
        s(self, "layout", _nested(CellLayout, self.layout, "layout"))
        if isinstance(self.extra_objects, (str, Mapping)) or not isinstance(self.extra_objects, (list, tuple)):
            raise ConfigError(f"extra_objects must be a list of ObjectSpec, got {self.extra_objects!r}",
                              "extra_objects")
        s(self, "extra_objects", tuple(_nested(ObjectSpec, o, item_path("extra_objects", i))
                                       for i, o in enumerate(self.extra_objects)))
        if not self.layout.table_contains(self.object_pose[:2]):
            raise error("object_pose", f"({self.object_pose[0]:g}, {self.object_pose[1]:g}) m is not on the table "
                                       f"(centre {list(self.layout.table_centre)}, size {list(self.layout.table_size)} m)")

    @property
    def params(self) -> GripperParams:
        return self.gripper

    @classmethod
    def from_dict(cls, d: Mapping) -> PickConfig:
        """The PickConfig of a :meth:`to_dict` dict (e.g. a run log's meta["config"])."""
        Table({f.name: None for f in dataclasses.fields(cls)}).check_keys(d, "")
        d = dict(d)
        g = d.get("gripper")
        if isinstance(g, Mapping):
            try:
                d["gripper"] = GripperParams(**g)
            except ConfigError as exc:
                raise nest(exc, "gripper") from None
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

    def outline_height_for(self, top_height: float, fraction: float | None = None) -> float | None:
        """The outline height (m above the table, see the class doc) for a part perceived ``top_height``
        (m) tall, ``fraction`` of it for a mesh part (default PART_OUTLINE_FRACTION); None = a prism's
        top-face outline (fingertips at fingertip_height)."""
        if fraction is None:
            fraction = PART_OUTLINE_FRACTION
        if self.outline_height is not None:
            return float(self.outline_height)
        if not self.is_mesh_part:
            return None
        h = max(self.fingertip_height, float(fraction) * float(top_height))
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

