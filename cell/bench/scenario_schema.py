"""Scenario files' schema: :func:`load_scenario` / :func:`parse_scenario` validate a scenario TOML file
strictly into a :class:`cell.bench.scenario_types.Scenario`; :func:`discover` lists a folder's files
(cell.bench.scenario re-exports all of them and runs scenarios).

Schema (units: metres, kilograms, seconds, newtons; ANGLES IN DEGREES in files, radians in the
PickConfig; poses in the table frame, z up, table top z = 0). Every section and key is optional unless
marked *required*; defaults are cell.config's. An unknown section or key, a wrong type or an
out-of-range value raises :class:`ScenarioError` with ONE line naming the file and the key; array
entries are numbered from 1 (``[[objects]][2]`` = the second object table).

``[scenario]``
    ``name`` (default: the file stem; the pytest id), ``description``.
``[cell]``
    ``robot_base = [x, y, z, yaw_deg]`` (CellLayout.robot_base); the arm's rate limits
    ``joint_velocity_limits`` (rad/s), ``joint_acceleration_limits`` (rad/s^2), ``joint_jerk_limits``
    (rad/s^3): one number for all joints or 7 numbers (CellLayout.joint_*_limits: planned within,
    checked against).
``[table]``
    ``centre = [x, y]``, ``size = [sx, sy]``, ``thickness`` (table top stays at z = 0),
    ``friction`` (object-table contact friction, PickConfig.table_friction).
``[camera]``
    EITHER the default overhead camera looking straight down: ``center = [x, y]`` (default: the table
    centre), ``distance`` (m above the table) -- OR a full calibration (cell.core.camera.CameraCalibration):
    ``position = [x, y, z]`` and ``fx`` *required*, ``fy`` (default fx), ``width``, ``height`` (pixels,
    default 640 x 480), ``cx``, ``cy`` (default the image centre), ``near``, ``far`` (default 0.1, 2.0 m),
    and exactly one of ``look_at = [x, y, z]`` (+ optional ``up = [x, y, z]``, the world direction shown
    up in the image, default +y) or ``rotation`` = 3 rows of 3 numbers (camera-to-world, OpenCV axes).
    ``depth_noise``: depth noise std (m) in both cases.
``[camera_mount]``
    ``position = [x, y]`` of the post's foot, ``yaw_deg`` (default 180: the bar points along -x),
    ``height``, ``bar_length``; or ``enabled = false`` (no mount, nothing else in the section).
``[gripper]``
    ``kind`` = "equilateral" (default) | "parallel-jaw" | "two-finger", ``sigma_max``, ``c``
    (parallel-jaw finger spacing), and the physical fields of cell.core.gripper_params.GripperParams
    (``finger_radius``, ``finger_length``, ``finger_mass``, ``finger_gap``, ``sigma_min``, ``palm_thickness``,
    ``palm_mass``, ``palm_margin``, ``finger_effort``, ``finger_velocity``, ``finger_damping``).
``[[objects]]`` *required, at least one*
    exactly one of ``shape`` (a planner.shapes name), ``contour`` (a ``*.contour.json`` file, relative to
    the scenario file's folder), ``mesh`` (a part library name such as ``teddy`` or ``random_urdfs/001``, or
    an OBJ/STL file relative to the scenario file's folder) or ``urdf`` (a URDF file); for a mesh or URDF
    part ``scale`` (file units x scale = metres) and ``density`` (kg/m^3); ``pose = [x, y, theta_deg]``
    *required*; ``height`` (prism height, default 0.03), ``mass`` (default 0.1), ``name`` (for reports),
    ``pick`` (boolean). Exactly one object has ``pick = true``, unless there is only one object (then
    it is the one to pick). The others become PickConfig.extra_objects (obstacles); with several
    objects, PickConfig.pick_near is the pick object's centroid (x, y) on the table. Objects must lie on
    the table and must not overlap.
``[disturbance]``
    ``displacement = [dx, dy, dtheta_deg]``: the object is moved after perception (turned about its
    perceived centroid, then shifted; PickConfig.displacement).
``[disturbance.vibration]``
    ``amplitude`` (m), ``frequency`` (Hz), ``direction_deg`` (from world x; default drawn from the seed),
    ``push_force`` (N), ``push_rate`` (1/s), ``push_duration`` (s), ``ramp`` (s) (cell.core.config.Vibration).
``[job]``
    ``strategy`` = "caging" (default: planner.target required, PickConfig.target = 'planner') |
    "midpoint" | "auto"; ``seed`` (default 0); and ``closing_speed``, ``force_limit``, ``lift_force``, ``finger_friction``,
    ``lift_friction``, ``lift_height``, ``hover_height``, ``fingertip_height``, ``sigma_tolerance``,
    ``position_tolerance``, ``object_margin``, ``sigma_margin``, ``time_step``, ``solver_iterations``
    (the PickConfig fields of the same names).
``[expect]``
    ``outcome`` = an Outcome value or a list of accepted ones (default "grasped-predicted");
    ``reason`` = a substring the run's reason must contain (case-sensitive); ``max_finger_error_mm``,
    ``max_sigma_error_mm`` (|sigma - sigma_0|), ``max_cycle_time_s`` (recorded run duration,
    RunLog.cycle_time); ``checks`` = "all" (default) or a list of cell.bench.commissioning.CHECK_NAMES that
    must pass; ``allowed_contacts`` (more contact channels the no-collision check tolerates) and
    ``min_lift_ratio`` (lift-held check), passed to cell.bench.commissioning.run_checks together with the two
    bounds above; ``golden`` = a recorded run (``.npz``, relative to the scenario file) the run must not
    depart from beyond cell.bench.comparison.Tolerances (golden-run regression; record it with
    ``run_cell.py --scenario FILE --record PATH`` on the reference machine).
"""
from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cell.bench.commissioning import CHECK_NAMES
from cell.bench.scenario_table import MISSING, ScenarioTable
from cell.bench.scenario_types import STRATEGIES, Expectation, Scenario, ScenarioError
from cell.core.camera import CameraCalibration, CameraError, look_at_rotation
from cell.core.config import (
    CAMERA_MOUNT_BASE,
    GRIPPER_DEFAULTS,
    CellLayout,
    ConfigError,
    ObjectSpec,
    Outcome,
    PickConfig,
    Vibration,
    make_gripper_params,
    object_contour,
)
from cell.core.gripper_params import GripperParams
from cell.core.layout_checks import check_layout
from cell.core.meshes import MESHES
from cell.core.util import first_line
from planner import shapes

__all__ = ["SECTIONS", "load_scenario", "parse_scenario", "discover"]

_PHYSICAL = tuple(f.name for f in dataclasses.fields(GripperParams) if f.name not in ("kind", "sigma_max", "c"))
_DEFAULT_CAMERA_KEYS = ("center", "distance")
_CALIBRATION_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "near", "far", "position", "look_at", "up",
                     "rotation")
_JOB_FLOATS = ("closing_speed", "force_limit", "lift_force", "finger_friction", "lift_friction", "lift_height", "hover_height",
               "fingertip_height", "sigma_tolerance", "position_tolerance", "object_margin", "sigma_margin",
               "time_step")
_VIBRATION_KEYS = ("amplitude", "frequency", "direction_deg", "push_force", "push_rate", "push_duration", "ramp")

#: section -> its known keys (``objects`` is an array of tables, ``disturbance.vibration`` a sub-table)
SECTIONS: dict[str, tuple[str, ...]] = {
    "scenario": ("name", "description"),
    "cell": ("robot_base", "joint_velocity_limits", "joint_acceleration_limits", "joint_jerk_limits"),
    "table": ("centre", "size", "thickness", "friction"),
    "camera": _DEFAULT_CAMERA_KEYS + _CALIBRATION_KEYS + ("depth_noise",),
    "camera_mount": ("enabled", "position", "yaw_deg", "height", "bar_length"),
    "gripper": ("kind", "sigma_max", "c") + _PHYSICAL,
    "objects": ("shape", "contour", "mesh", "urdf", "scale", "density", "pose", "height", "mass", "name", "pick"),
    "disturbance": ("displacement", "vibration"),
    "job": ("strategy", "seed", "solver_iterations") + _JOB_FLOATS,
    "expect": ("outcome", "reason", "max_finger_error_mm", "max_sigma_error_mm", "max_cycle_time_s", "checks", "golden",
               "allowed_contacts", "min_lift_ratio"),
}

def _deg(v: float) -> float:
    return math.radians(v)


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario TOML file (see the module doc). Raises ScenarioError (one line naming
    the file and the key; a TOML syntax error names the file and the line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or first_line(exc)})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:   # its message ends with "(at line L, column C)"
        raise ScenarioError(f"{path}: not valid TOML: {first_line(exc)}") from None
    return parse_scenario(data, path)


def parse_scenario(data: Mapping, path: str | os.PathLike | None = None, *,
                   base_dir: str | os.PathLike | None = None) -> Scenario:
    """Validate a scenario given as the TOML's dict. ``path`` names the file in messages and gives the
    default name; contour files are resolved against ``base_dir`` (default: the file's folder, else the
    working directory)."""
    path = Path(path) if path is not None else None
    where = f"{path}: " if path is not None else ""
    base = Path(base_dir) if base_dir is not None else (path.parent if path is not None else Path.cwd())
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{where}a scenario must be a TOML document of tables")
    for k, v in data.items():
        if k not in SECTIONS:
            if isinstance(v, Mapping) or (isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v)):
                raise ScenarioError(f"{where}unknown section [{k}] (known: "
                                    f"{', '.join(('[[objects]]' if s == 'objects' else f'[{s}]') for s in SECTIONS)})")
            raise ScenarioError(f"{where}unknown top-level key {k!r}: a scenario file has only sections "
                                f"({', '.join(SECTIONS)})")

    def table(name: str) -> ScenarioTable:
        return ScenarioTable(where, f"[{name}]", data.get(name, {}), SECTIONS[name])

    # ---- [scenario]
    sc = table("scenario")
    default_name = path.stem if path is not None else "scenario"
    name = sc.string("name", default_name)
    if not name.strip():
        raise sc.error("name", "must not be empty")
    description = sc.string("description", "")

    # ---- layout: [cell], [table], [camera_mount], [camera]
    lay: dict[str, Any] = {}
    pick: dict[str, Any] = {}
    ce = table("cell")
    if "robot_base" in ce:
        x, y, z, yaw = ce.vec("robot_base", 4, "[x, y, z, yaw_deg]")
        lay["robot_base"] = (x, y, z, _deg(yaw))
        ce.probe("robot_base", CellLayout, robot_base=lay["robot_base"])
    for key in ("joint_velocity_limits", "joint_acceleration_limits", "joint_jerk_limits"):
        if key in ce:
            v = ce.data[key]
            lay[key] = ce.number(key) if not isinstance(v, (list, tuple)) else ce.vec(key, 7, "7 numbers (one per joint)")
            ce.probe(key, CellLayout, **{key: lay[key]})
    tb = table("table")
    for key, fld, n, what in (("centre", "table_centre", 2, "[x, y]"), ("size", "table_size", 2, "[sx, sy]")):
        if key in tb:
            lay[fld] = tb.vec(key, n, what)
            tb.probe(key, CellLayout, **{fld: lay[fld]})
    if "thickness" in tb:
        lay["table_thickness"] = tb.number("thickness")
        tb.probe("thickness", CellLayout, table_thickness=lay["table_thickness"])
    if "friction" in tb:
        pick["table_friction"] = tb.number("friction")
        tb.probe("friction", PickConfig, table_friction=pick["table_friction"])
    mt = table("camera_mount")
    if not mt.boolean("enabled", True):
        extra = mt.given(k for k in SECTIONS["camera_mount"] if k != "enabled")
        if extra:
            raise mt.error(None, f"has enabled = false: leave out {', '.join(extra)}")
        lay["camera_mount"] = None
    else:
        if "position" in mt or "yaw_deg" in mt:
            mx, my = mt.vec("position", 2, "[x, y]", CAMERA_MOUNT_BASE[:2])
            myaw = mt.number("yaw_deg", 180.0)
            lay["camera_mount"] = (mx, my, _deg(myaw))
            mt.probe("position", CellLayout, camera_mount=lay["camera_mount"])
        for key, fld in (("height", "camera_mount_height"), ("bar_length", "camera_bar_length")):
            if key in mt:
                lay[fld] = mt.number(key)
                mt.probe(key, CellLayout, **{fld: lay[fld]})
    cam = table("camera")
    if "depth_noise" in cam:
        pick["depth_noise"] = cam.number("depth_noise")
        cam.probe("depth_noise", PickConfig, depth_noise=pick["depth_noise"])
    default_keys, cal_keys = cam.given(_DEFAULT_CAMERA_KEYS), cam.given(_CALIBRATION_KEYS)
    if default_keys and cal_keys:
        raise cam.error(None, f"mixes the default overhead camera ({', '.join(default_keys)}) with a calibration "
                              f"({', '.join(cal_keys)}): give one or the other")
    if "center" in cam:
        pick["camera_center"] = cam.vec("center", 2, "[x, y]")
        cam.probe("center", PickConfig, camera_center=pick["camera_center"])
    if "distance" in cam:
        pick["camera_distance"] = cam.number("distance")
        cam.probe("distance", PickConfig, camera_distance=pick["camera_distance"])
    if cal_keys:
        lay["camera"] = _calibration(cam)
    try:
        layout = CellLayout(**lay)
    except ConfigError as exc:
        raise ScenarioError(f"{where}[cell]/[table]/[camera_mount]: {first_line(exc)}") from None

    # ---- [gripper]
    gr = table("gripper")
    kind = gr.string("kind", "equilateral", choices=tuple(GRIPPER_DEFAULTS))
    gfields: dict[str, Any] = {}
    for key in ("sigma_max", "c") + _PHYSICAL:
        if key in gr:
            gfields[key] = gr.number(key)
    if "c" in gfields and kind != "parallel-jaw":
        raise gr.error("c", f"applies only to kind = 'parallel-jaw', not {kind!r}")
    for key, v in gfields.items():                  # each field alone, against the kind's defaults
        gr.probe(key, make_gripper_params, kind=kind, **{key: v})
    try:
        params = make_gripper_params(kind, **gfields)
    except ConfigError as exc:
        raise gr.cause(None, exc) from None

    # ---- [[objects]]
    objs_v = data.get("objects", MISSING)
    if objs_v is MISSING or objs_v == []:
        raise ScenarioError(f"{where}[[objects]] is required: at least one object on the table")
    if isinstance(objs_v, Mapping):
        raise ScenarioError(f"{where}[objects] must be an array of tables: write [[objects]]")
    if not isinstance(objs_v, list):
        raise ScenarioError(f"{where}[[objects]] must be an array of tables, got {objs_v!r}")
    objects = [_object(where, i, o, base, layout) for i, o in enumerate(objs_v)]
    pick_index = _pick_index(where, objects)
    _check_overlaps(where, objects)

    # ---- [disturbance], [disturbance.vibration]
    di = table("disturbance")
    if "displacement" in di:
        dx, dy, dth = di.vec("displacement", 3, "[dx, dy, dtheta_deg]")
        pick["displacement"] = (dx, dy, _deg(dth))
        di.probe("displacement", PickConfig, displacement=pick["displacement"])
    if "vibration" in di:
        vi = ScenarioTable(where, "[disturbance.vibration]", di.data["vibration"], _VIBRATION_KEYS)
        vib: dict[str, Any] = {}
        for key in _VIBRATION_KEYS:
            if key in vi:
                vib["direction" if key == "direction_deg" else key] = vi.number(key)
        if "direction" in vib:
            vib["direction"] = _deg(vib["direction"])
        for key, v in vib.items():                  # each alone (an amplitude needs some frequency)
            partner = {"frequency": 1.0} if key == "amplitude" else {}
            vi.probe(key + ("_deg" if key == "direction" else ""), Vibration, **{key: v, **partner})
        try:
            pick["vibration"] = Vibration(**vib)
        except ConfigError as exc:
            raise vi.cause(None, exc) from None

    # ---- [job]
    jb = table("job")
    pick["target"] = STRATEGIES[jb.string("strategy", "caging", choices=tuple(STRATEGIES))]
    if "seed" in jb:
        pick["seed"] = jb.integer("seed", lo=0)
    if "solver_iterations" in jb:
        pick["solver_iterations"] = jb.integer("solver_iterations")
    for key in _JOB_FLOATS:
        if key in jb:
            pick[key] = jb.number(key)
    for key in ("seed", "solver_iterations") + _JOB_FLOATS:
        if key in pick:
            jb.probe(key, PickConfig, **{key: pick[key]})

    # ---- [expect]
    ext = table("expect")
    expect = _expectation(ext)
    if expect.golden is not None:
        gp = Path(expect.golden)
        gp = gp if gp.is_absolute() else base / gp
        if not gp.is_file():
            raise ext.error("golden", f"file not found: {gp} (record one with `python scripts/run_cell.py "
                                      f"--scenario FILE --record {expect.golden}`)")
        expect = dataclasses.replace(expect, golden=str(gp))

    # ---- the PickConfig
    target = objects[pick_index]
    others = [o for i, o in enumerate(objects) if i != pick_index]
    if others:
        pick["pick_near"] = target["centroid"]
    try:
        config = PickConfig(object=target["spec"], object_pose=target["pose"], object_height=target["height"],
                            object_mass=target["mass"], gripper=params, layout=layout,
                            extra_objects=tuple(ObjectSpec(o["spec"], o["pose"], o["height"], o["mass"], o["name"])
                                                for o in others), **pick)
    except ConfigError as exc:
        raise ScenarioError(f"{where}{first_line(exc)}") from None
    check_layout(where, data, config, objects, error=ScenarioError)   # cell geometry (cell.core.layout_checks)
    return Scenario(name=name, description=description, path=path, config=config, expect=expect,
                    object_names=tuple(o["name"] for o in objects), pick_index=pick_index)


def _calibration(cam: ScenarioTable) -> CameraCalibration:
    """The [camera] calibration keys as a CameraCalibration (CameraError -> ScenarioError naming [camera])."""
    if "position" not in cam:
        raise cam.error("position", "is required for a camera calibration (with fx and look_at or rotation)")
    if "fx" not in cam:
        raise cam.error("fx", "is required for a camera calibration (focal length, pixels)")
    has_look, has_rot = "look_at" in cam, "rotation" in cam
    if has_look == has_rot:
        raise cam.error(None, "needs exactly one of look_at = [x, y, z] or rotation = 3x3 (camera-to-world)")
    if "up" in cam and not has_look:
        raise cam.error("up", "applies only with look_at")
    width, height = cam.integer("width", 640, lo=2), cam.integer("height", 480, lo=2)
    fx = cam.number("fx")
    fy = cam.number("fy", fx)
    cx, cy = cam.number("cx", (width - 1) / 2.0), cam.number("cy", (height - 1) / 2.0)
    near, far = cam.number("near", 0.1), cam.number("far", 2.0)
    position = cam.vec("position", 3, "[x, y, z]")
    if has_look:
        target = cam.vec("look_at", 3, "[x, y, z]")
        up = cam.vec("up", 3, "[x, y, z]", (0.0, 1.0, 0.0))
        try:
            R = look_at_rotation(position, target, up)
        except CameraError as exc:
            raise cam.cause("look_at", exc) from None
    else:
        rv = cam.data["rotation"]
        if (not isinstance(rv, list) or len(rv) != 3 or any(not isinstance(r, list) or len(r) != 3 for r in rv)
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                       for r in rv for x in r)):
            raise cam.error("rotation", f"must be 3 rows of 3 numbers (camera-to-world), got {rv!r}")
        R = np.array(rv, dtype=float)
    try:
        return CameraCalibration(width, height, fx, fy, cx, cy, near, far, position, R)
    except CameraError as exc:
        raise cam.cause("rotation" if has_rot and "rotation" in str(exc) else None, exc) from None


def _object(where: str, i: int, data: Any, base: Path, layout: CellLayout) -> dict:
    """One [[objects]] entry as a dict (spec, pose (rad), height, mass, name, pick, centroid, outline).

    Exactly one of ``shape``, ``contour``, ``mesh`` (a part library name such as ``duck``, ``teddy``,
    ``mug``, ``random_urdfs/000``, or an ``.obj`` / ``.stl`` file) or ``urdf`` (a one-link URDF file); files
    are relative to the scenario file's folder. For ``mesh`` and ``urdf``: ``scale`` (the file's units times
    scale = metres; a URDF's own mesh scale applies first) and ``density`` (kg/m^3: mass = density x
    volume, instead of ``mass``); the part is imported here (convex pieces, stable pose; cached), so a
    part that cannot be made is an error of this key."""
    from cell.sim.parts import PartError, check_spec, is_part_spec, load_part, part_spec

    ob = ScenarioTable(where, f"[[objects]][{i + 1}]", data, SECTIONS["objects"])
    kinds = ob.given(("shape", "contour", "mesh", "urdf"))
    if len(kinds) != 1:
        raise ob.error(None, "needs exactly one of shape, contour or mesh (or urdf for a URDF file)"
                             + (f" (got {', '.join(kinds)})" if kinds else ""))
    kind = kinds[0]
    value = ob.string(kind)
    for key in ("scale", "density"):
        if key in ob and kind not in ("mesh", "urdf"):
            raise ob.error(key, f"applies only to a mesh or urdf part, not to a {kind}")
    if kind == "shape":
        if value not in shapes.SHAPES:
            raise ob.error("shape", f"unknown shape {value!r} (known: {', '.join(shapes.SHAPES)})")
        spec, default_name = value, value
    elif kind in ("mesh", "urdf"):
        scale, density = ob.number("scale", None), ob.number("density", None)
        for key, v in (("scale", scale), ("density", density)):
            if v is not None and not v > 0:
                raise ob.error(key, f"must be > 0, got {v:g}")
        src = value
        if kind == "urdf" and not value.lower().endswith(".urdf"):
            raise ob.error("urdf", f"must be a .urdf file, got {value!r}")
        if kind == "mesh" and value.lower().endswith(".urdf"):
            raise ob.error("mesh", f"{value!r} is a URDF: give it as urdf = \"...\"")
        if value.lower().endswith((".obj", ".stl", ".urdf")):
            pth = Path(value).expanduser()
            pth = (pth if pth.is_absolute() else base / pth).resolve()
            if not pth.is_file():
                raise ob.error(kind, f"file not found: {pth}")
            src, default_name = str(pth), pth.stem
        elif not is_part_spec(value) or "?" in value:
            raise ob.error("mesh", f"unknown mesh {value!r} (known: {', '.join(MESHES)}; or an .obj or .stl file)")
        else:
            default_name = value
        try:
            spec = check_spec(part_spec(src, scale, density))
            if spec.partition("?")[0] != "duck":
                load_part(spec)
        except PartError as exc:
            raise ob.cause(kind, exc) from None
    else:
        p = Path(value).expanduser()
        p = (p if p.is_absolute() else base / p).resolve()
        if not p.is_file():
            raise ob.error("contour", f"file not found: {p}")
        spec, default_name = str(p), p.name.removesuffix(".json").removesuffix(".contour")
    outline = None
    if kind not in ("mesh", "urdf"):
        try:
            outline = object_contour(spec)
        except ConfigError as exc:
            raise ob.cause(kind, exc) from None
    x, y, th = ob.vec("pose", 3, "[x, y, theta_deg]")
    pose = (x, y, _deg(th))
    height = ob.number("height", 0.03)
    mass = ob.number("mass", 0.1)
    ob.probe("height", ObjectSpec, object=spec, height=height)
    ob.probe("mass", ObjectSpec, object=spec, mass=mass)
    if not layout.table_contains((x, y)):
        raise ob.error("pose", f"({x:g}, {y:g}) m is not on the table (centre {list(layout.table_centre)}, "
                               f"size {list(layout.table_size)} m)")
    name = ob.string("name", default_name)
    pick = ob.boolean("pick", None)
    centroid = (x, y)
    if outline is not None:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        cx, cy = (float(v) for v in outline.centroid)
        centroid = (x + c * cx - s * cy, y + s * cx + c * cy)
    return {"label": ob.label, "spec": spec, "pose": pose, "height": height, "mass": mass, "name": name,
            "pick": pick, "centroid": centroid, "outline": outline}


def _pick_index(where: str, objects: list[dict]) -> int:
    flagged = [i for i, o in enumerate(objects) if o["pick"] is True]
    if len(objects) == 1:
        if objects[0]["pick"] is False:
            raise ScenarioError(f"{where}[[objects]][1].pick is false but it is the only object: nothing to pick")
        return 0
    if not flagged:
        raise ScenarioError(f"{where}[[objects]]: {len(objects)} objects and none has pick = true "
                            "(mark exactly one)")
    if len(flagged) > 1:
        raise ScenarioError(f"{where}[[objects]]: {' and '.join(objects[i]['label'] for i in flagged)} all have "
                            "pick = true (exactly one may)")
    return flagged[0]


def _check_overlaps(where: str, objects: list[dict], samples: int = 16) -> None:
    """Objects (prisms: their outlines) must not overlap on the table (a start in collision explodes)."""
    placed = []
    for o in objects:
        if o["outline"] is None:
            continue
        _, pts = o["outline"].sample(samples)
        th = o["pose"][2]
        R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        placed.append((o, R, np.asarray(pts) @ R.T + o["pose"][:2]))
    for a in range(len(placed)):
        for b in range(a + 1, len(placed)):
            for (oi, Ri, _), (oj, _, Pj) in (((placed[a]), placed[b]), (placed[b], placed[a])):
                local = (Pj - oi["pose"][:2]) @ Ri               # oj's boundary in oi's object frame
                if np.any(oi["outline"].contains(local)):
                    first, second = sorted((oi["label"], oj["label"]))
                    raise ScenarioError(f"{where}{second}.pose: the object overlaps {first} on the table")


def _expectation(ex: ScenarioTable) -> Expectation:
    valid = tuple(o.value for o in Outcome)
    outcomes = ex.strings("outcome", (Outcome.GRASPED_PREDICTED.value,), choices=valid)
    if not outcomes:
        raise ex.error("outcome", "must name at least one outcome")
    reason = ex.string("reason", None)
    if reason is not None and not reason:
        raise ex.error("reason", "must not be empty")
    bounds = {}
    for key in ("max_finger_error_mm", "max_sigma_error_mm", "max_cycle_time_s"):
        v = ex.number(key, None)
        if v is not None and not v > 0:
            raise ex.error(key, f"must be > 0, got {v:g}")
        bounds[key] = v
    cv = ex.data.get("checks", "all")
    if isinstance(cv, str):
        if cv != "all":
            raise ex.error("checks", f"must be \"all\" or a list of check names ({', '.join(CHECK_NAMES)}), got {cv!r}")
        checks: str | tuple[str, ...] = "all"
    else:
        checks = ex.strings("checks", choices=CHECK_NAMES, scalar=False)
    allowed = ex.strings("allowed_contacts", (), scalar=False)
    ratio = ex.number("min_lift_ratio", None)
    if ratio is not None and not 0 < ratio <= 1.5:
        raise ex.error("min_lift_ratio", f"must be in (0, 1.5], got {ratio:g}")
    golden = ex.string("golden", None)
    return Expectation(outcomes=outcomes, reason=reason, checks=checks, allowed_contacts=allowed,
                       min_lift_ratio=ratio, golden=golden, **bounds)


def discover(folder: str | os.PathLike) -> list[Path]:
    """The scenario files (``*.toml``, not recursive) of ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ScenarioError(f"{folder}: not a directory of scenario files")
    return sorted(p for p in folder.glob("*.toml") if p.is_file())
