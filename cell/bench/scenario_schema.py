"""Scenario files' schema: :func:`load_scenario` / :func:`parse_scenario` validate a scenario TOML file
strictly into a :class:`cell.bench.scenario_types.Scenario`; :func:`discover` lists a folder's files
(cell.bench.scenario re-exports all of them and runs scenarios).

Schema (units: metres, kilograms, seconds, newtons; ANGLES IN DEGREES in files, radians in the
PickConfig; poses in the table frame, z up, table top z = 0). Every section and key is optional unless
marked *required*; defaults are cell.core.config's. An unknown section or key, a wrong type or an
out-of-range value raises :class:`ScenarioError` with ONE line naming the file and the key
(cell.core.schema's key paths: ``[job].seed``, ``[table].size[1]``); arrays and array entries are numbered
from 1 (``[[objects]][2]`` = the second object table). The ranges are the configuration's own
(cell.core.schema rules on the PickConfig, CellLayout, Vibration and GripperParams fields).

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
from cell.bench.scenario_types import STRATEGIES, Expectation, Scenario, ScenarioError
from cell.core.camera import CameraCalibration, CameraError, look_at_rotation
from cell.core.config import (
    CAMERA_MOUNT_BASE,
    GRIPPER_DEFAULTS,
    GRIPPER_TABLE,
    CellLayout,
    ObjectSpec,
    Outcome,
    PickConfig,
    Vibration,
    make_gripper_params,
    object_contour,
)
from cell.core.file_keys import VIBRATION_KEYS, Key, build, deg, deg_last, read_keys
from cell.core.layout_checks import check_layout
from cell.core.meshes import MESHES
from cell.core.schema import (
    ConfigError,
    Table,
    choice,
    error,
    flag,
    integer,
    key_path,
    nest,
    number,
    rule_of,
    strings,
    text,
    vector,
)
from cell.core.util import first_line
from planner import shapes

__all__ = ["SECTIONS", "TABLES", "load_scenario", "parse_scenario", "discover"]

# ---------------------------------------------------------------------------------------------- the schema
_CELL = {"robot_base": Key(CellLayout, "robot_base", vector(4, "[x, y, z, yaw_deg]"), deg_last),
         **{k: Key(CellLayout, k) for k in ("joint_velocity_limits", "joint_acceleration_limits", "joint_jerk_limits")}}
_TABLE = {"centre": Key(CellLayout, "table_centre"), "size": Key(CellLayout, "table_size"),
          "thickness": Key(CellLayout, "table_thickness")}
_TABLE_PICK = {"friction": Key(PickConfig, "table_friction")}
_CAMERA_DEFAULT = {"center": Key(PickConfig, "camera_center"), "distance": Key(PickConfig, "camera_distance")}
_CAMERA_PICK = {"depth_noise": Key(PickConfig, "depth_noise")}
_CALIBRATION = {"width": integer(2), "height": integer(2), "fx": number(unit="px"), "fy": number(unit="px"),
                "cx": number(unit="px"), "cy": number(unit="px"), "near": number(unit="m"), "far": number(unit="m"),
                "position": vector(3, "[x, y, z]"), "look_at": vector(3, "[x, y, z]"), "up": vector(3, "[x, y, z]"),
                "rotation": None}
_MOUNT = {"enabled": flag(), "position": vector(2, "[x, y]"), "yaw_deg": number(unit="deg")}
_MOUNT_LAYOUT = {"height": Key(CellLayout, "camera_mount_height"), "bar_length": Key(CellLayout, "camera_bar_length")}
_OBJECT = {"shape": text(), "contour": text(), "mesh": text(), "urdf": text(), "scale": number(gt=0.0),
           "density": number(gt=0.0, unit="kg/m^3"), "pose": vector(3, "[x, y, theta_deg]"),
           "height": rule_of(ObjectSpec, "height"), "mass": rule_of(ObjectSpec, "mass"), "name": text(),
           "pick": flag()}
_DISPLACEMENT = {"displacement": Key(PickConfig, "displacement", vector(3, "[dx, dy, dtheta_deg]"), deg_last)}
_JOB_FIELDS = ("seed", "solver_iterations", "closing_speed", "force_limit", "lift_force", "finger_friction",
               "lift_friction", "lift_height", "hover_height", "fingertip_height", "sigma_tolerance",
               "position_tolerance", "object_margin", "sigma_margin", "time_step")
_JOB = {k: Key(PickConfig, k) for k in _JOB_FIELDS}
_EXPECT = {"outcome": strings(tuple(o.value for o in Outcome)), "reason": text(),
           "max_finger_error_mm": number(gt=0.0, unit="mm"), "max_sigma_error_mm": number(gt=0.0, unit="mm"),
           "max_cycle_time_s": number(gt=0.0, unit="s"), "checks": None,
           "allowed_contacts": strings(scalar=False), "min_lift_ratio": number(gt=0.0, hi=1.5), "golden": text()}

#: section -> its declared keys (``objects`` is an array of tables, ``disturbance.vibration`` a sub-table)
TABLES: dict[str, Table] = {
    "scenario": Table({"name": text(), "description": text()}),
    "cell": Table(dict.fromkeys(_CELL)),
    "table": Table(dict.fromkeys({**_TABLE, **_TABLE_PICK})),
    "camera": Table({**dict.fromkeys(_CAMERA_DEFAULT), **_CALIBRATION, **dict.fromkeys(_CAMERA_PICK)}),
    "camera_mount": Table({**_MOUNT, **dict.fromkeys(_MOUNT_LAYOUT)}),
    "gripper": Table({"kind": choice(*GRIPPER_DEFAULTS), **{k: r for k, r in GRIPPER_TABLE.keys.items()
                                                             if k != "kind"}}),
    "objects": Table(_OBJECT),
    "disturbance": Table({**dict.fromkeys(_DISPLACEMENT), "vibration": None}),
    "disturbance.vibration": Table(dict.fromkeys(VIBRATION_KEYS)),
    "job": Table({"strategy": choice(*STRATEGIES), **dict.fromkeys(_JOB)}),
    "expect": Table(_EXPECT),
}
#: section -> its known keys
SECTIONS: dict[str, tuple[str, ...]] = {k: t.known() for k, t in TABLES.items() if k != "disturbance.vibration"}


def _label(section: str) -> str:
    return "[[objects]]" if section == "objects" else f"[{section}]"


# ---------------------------------------------------------------------------------------------- reading
def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario TOML file (see the module doc). Raises ScenarioError (one line naming
    the file and the key; a TOML syntax error names the file and the line)."""
    path = Path(path)
    try:
        text_ = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or first_line(exc)})") from None
    try:
        data = tomllib.loads(text_)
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
    try:
        return _parse(data, path, where, base)
    except ConfigError as exc:
        raise ScenarioError(f"{where}{exc}") from None


def _parse(data, path: Path | None, where: str, base: Path) -> Scenario:
    if not isinstance(data, Mapping):
        raise ConfigError("a scenario must be a TOML document of tables")
    for k, v in data.items():
        if k not in SECTIONS:
            if isinstance(v, Mapping) or (isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v)):
                raise ConfigError(f"unknown section [{k}] (known: {', '.join(_label(s) for s in SECTIONS)})")
            raise ConfigError(f"unknown top-level key {k!r}: a scenario file has only sections "
                              f"({', '.join(SECTIONS)})")

    def section(name: str) -> Mapping:
        return TABLES[name].check_keys(data.get(name, {}), _label(name))

    # ---- [scenario]
    sc = TABLES["scenario"].read(section("scenario"), "[scenario]")
    name = sc.get("name", path.stem if path is not None else "scenario")
    if not name.strip():
        raise error("[scenario].name", "must not be empty")
    description = sc.get("description", "")

    # ---- layout: [cell], [table], [camera_mount], [camera]
    lay, lay_from = read_keys(section("cell"), "[cell]", _CELL)
    pick, pick_from = {}, {}
    tb = section("table")
    for keys, values, origins in ((_TABLE, lay, lay_from), (_TABLE_PICK, pick, pick_from)):
        v, o = read_keys(tb, "[table]", keys)
        values.update(v)
        origins.update(o)
    mt = section("camera_mount")
    mount = TABLES["camera_mount"].read(mt, "[camera_mount]")
    if not mount.get("enabled", True):
        extra = [k for k in mt if k != "enabled"]
        if extra:
            raise error("[camera_mount]", f"has enabled = false: leave out {', '.join(extra)}")
        lay["camera_mount"], lay_from["camera_mount"] = None, "[camera_mount].enabled"
    else:
        if "position" in mount or "yaw_deg" in mount:
            mx, my = mount.get("position", CAMERA_MOUNT_BASE[:2])
            lay["camera_mount"] = rule_of(CellLayout, "camera_mount")(
                (mx, my, deg(mount.get("yaw_deg", 180.0))), "[camera_mount].position")
            lay_from["camera_mount"] = "[camera_mount].position"
        v, o = read_keys(mt, "[camera_mount]", _MOUNT_LAYOUT)
        lay.update(v)
        lay_from.update(o)
    cam = section("camera")
    for keys in (_CAMERA_PICK, _CAMERA_DEFAULT):
        v, o = read_keys(cam, "[camera]", keys)
        pick.update(v)
        pick_from.update(o)
    default_keys = [k for k in cam if k in _CAMERA_DEFAULT]
    cal_keys = [k for k in cam if k in _CALIBRATION]
    if default_keys and cal_keys:
        raise error("[camera]", f"mixes the default overhead camera ({', '.join(default_keys)}) with a "
                                f"calibration ({', '.join(cal_keys)}): give one or the other")
    if cal_keys:
        lay["camera"], lay_from["camera"] = _calibration(cam), "[camera]"
    layout = build(CellLayout, lay, lay_from, "[cell]")

    # ---- [gripper]
    gr = section("gripper")
    g = TABLES["gripper"].read(gr, "[gripper]")
    kind = g.pop("kind", "equilateral")
    if "c" in g and kind != "parallel-jaw":
        raise error("[gripper].c", f"applies only to kind = 'parallel-jaw', not {kind!r}")
    try:
        params = make_gripper_params(kind, **g)
    except ConfigError as exc:
        raise nest(exc, "[gripper]") from None

    # ---- [[objects]]
    objs_v = data.get("objects")
    if objs_v is None or objs_v == []:
        raise ConfigError("[[objects]] is required: at least one object on the table")
    if isinstance(objs_v, Mapping):
        raise ConfigError("[objects] must be an array of tables: write [[objects]]")
    if not isinstance(objs_v, list):
        raise ConfigError(f"[[objects]] must be an array of tables, got {objs_v!r}")
    objects = [_object(i, o, base, layout) for i, o in enumerate(objs_v)]
    pick_index = _pick_index(objects)
    _check_overlaps(objects)

    # ---- [disturbance], [disturbance.vibration]
    di = section("disturbance")
    v, o = read_keys(di, "[disturbance]", _DISPLACEMENT)
    pick.update(v)
    pick_from.update(o)
    if "vibration" in di:
        vi = TABLES["disturbance.vibration"].check_keys(di["vibration"], "[disturbance.vibration]")
        vib, vib_from = read_keys(vi, "[disturbance.vibration]", VIBRATION_KEYS)
        pick["vibration"] = build(Vibration, vib, vib_from, "[disturbance.vibration]")

    # ---- [job]
    jb = section("job")
    pick["target"] = STRATEGIES[TABLES["job"].read(jb, "[job]").get("strategy", "caging")]
    v, o = read_keys(jb, "[job]", _JOB)
    pick.update(v)
    pick_from.update(o)

    # ---- [expect]
    ex = section("expect")
    expect = _expectation(TABLES["expect"].read(ex, "[expect]"), ex)
    if expect.golden is not None:
        gp = Path(expect.golden)
        gp = gp if gp.is_absolute() else base / gp
        if not gp.is_file():
            raise error("[expect].golden", f"file not found: {gp} (record one with `python scripts/run_cell.py "
                                           f"--scenario FILE --record {expect.golden}`)")
        expect = dataclasses.replace(expect, golden=str(gp))

    # ---- the PickConfig
    target = objects[pick_index]
    others = [o for i, o in enumerate(objects) if i != pick_index]
    if others:
        pick["pick_near"] = target["centroid"]
    pick_from.update(object=target["label"], object_pose=key_path(target["label"], "pose"),
                     vibration="[disturbance.vibration]", gripper="[gripper]", layout="[cell]")
    config = build(PickConfig, dict(
        object=target["spec"], object_pose=target["pose"], object_height=target["height"],
        object_mass=target["mass"], gripper=params, layout=layout,
        extra_objects=tuple(ObjectSpec(o["spec"], o["pose"], o["height"], o["mass"], o["name"]) for o in others),
        **pick), pick_from, "[job]")
    check_layout(where, data, config, objects, error=ScenarioError)   # cell geometry (cell.core.layout_checks)
    return Scenario(name=name, description=description, path=path, config=config, expect=expect,
                    object_names=tuple(o["name"] for o in objects), pick_index=pick_index)


def _calibration(cam: Mapping) -> CameraCalibration:
    """The [camera] calibration keys as a CameraCalibration (CameraError -> ConfigError naming [camera])."""
    c = TABLES["camera"].read(cam, "[camera]", only=tuple(k for k in _CALIBRATION if k != "rotation"))
    if "position" not in c:
        raise error("[camera].position", "is required for a camera calibration (with fx and look_at or rotation)")
    if "fx" not in c:
        raise error("[camera].fx", "is required for a camera calibration (focal length, pixels)")
    has_look, has_rot = "look_at" in c, "rotation" in cam
    if has_look == has_rot:
        raise error("[camera]", "needs exactly one of look_at = [x, y, z] or rotation = 3x3 (camera-to-world)")
    if "up" in c and not has_look:
        raise error("[camera].up", "applies only with look_at")
    width, height = c.get("width", 640), c.get("height", 480)
    fx = c["fx"]
    fy = c.get("fy", fx)
    cx, cy = c.get("cx", (width - 1) / 2.0), c.get("cy", (height - 1) / 2.0)
    near, far = c.get("near", 0.1), c.get("far", 2.0)
    position = c["position"]
    if has_look:
        try:
            R = look_at_rotation(position, c["look_at"], c.get("up", (0.0, 1.0, 0.0)))
        except CameraError as exc:
            raise ConfigError(f"[camera].look_at: {first_line(exc)}", "[camera].look_at") from None
    else:
        rv = cam["rotation"]
        if (not isinstance(rv, list) or len(rv) != 3 or any(not isinstance(r, list) or len(r) != 3 for r in rv)
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                       for r in rv for x in r)):
            raise error("[camera].rotation", f"must be 3 rows of 3 numbers (camera-to-world), got {rv!r}")
        R = np.array(rv, dtype=float)
    try:
        return CameraCalibration(width, height, fx, fy, cx, cy, near, far, position, R)
    except CameraError as exc:
        key = "[camera].rotation" if has_rot and "rotation" in str(exc) else "[camera]"
        raise ConfigError(f"{key}: {first_line(exc)}", key) from None


def _object(i: int, data: Any, base: Path, layout: CellLayout) -> dict:
    """One [[objects]] entry as a dict (label, spec, pose (rad), height, mass, name, pick, centroid, outline).

    Exactly one of ``shape``, ``contour``, ``mesh`` (a part library name such as ``duck``, ``teddy``,
    ``mug``, ``random_urdfs/000``, or an ``.obj`` / ``.stl`` file) or ``urdf`` (a one-link URDF file); files
    are relative to the scenario file's folder. For ``mesh`` and ``urdf``: ``scale`` (the file's units times
    scale = metres; a URDF's own mesh scale applies first) and ``density`` (kg/m^3: mass = density x
    volume, instead of ``mass``); the part is imported here (convex pieces, stable pose; cached), so a
    part that cannot be made is an error of this key."""
    from cell.sim.parts import PartError, check_spec, is_part_spec, load_part, part_spec

    label = f"[[objects]][{i + 1}]"
    ob = TABLES["objects"].read(data, label)
    kinds = [k for k in ("shape", "contour", "mesh", "urdf") if k in ob]
    if len(kinds) != 1:
        raise error(label, "needs exactly one of shape, contour or mesh (or urdf for a URDF file)"
                           + (f" (got {', '.join(kinds)})" if kinds else ""))
    kind = kinds[0]
    value = ob[kind]
    here = key_path(label, kind)
    for key in ("scale", "density"):
        if key in ob and kind not in ("mesh", "urdf"):
            raise error(key_path(label, key), f"applies only to a mesh or urdf part, not to a {kind}")
    if kind == "shape":
        if value not in shapes.SHAPES:
            raise error(here, f"unknown shape {value!r} (known: {', '.join(shapes.SHAPES)})")
        spec, default_name = value, value
    elif kind in ("mesh", "urdf"):
        src = value
        if kind == "urdf" and not value.lower().endswith(".urdf"):
            raise error(here, f"must be a .urdf file, got {value!r}")
        if kind == "mesh" and value.lower().endswith(".urdf"):
            raise error(here, f"{value!r} is a URDF: give it as urdf = \"...\"")
        if value.lower().endswith((".obj", ".stl", ".urdf")):
            pth = Path(value).expanduser()
            pth = (pth if pth.is_absolute() else base / pth).resolve()
            if not pth.is_file():
                raise error(here, f"file not found: {pth}")
            src, default_name = str(pth), pth.stem
        elif not is_part_spec(value) or "?" in value:
            raise error(here, f"unknown mesh {value!r} (known: {', '.join(MESHES)}; or an .obj or .stl file)")
        else:
            default_name = value
        try:
            spec = check_spec(part_spec(src, ob.get("scale"), ob.get("density")))
            if spec.partition("?")[0] != "duck":
                load_part(spec)
        except PartError as exc:
            raise ConfigError(f"{here}: {first_line(exc)}", here) from None
    else:
        p = Path(value).expanduser()
        p = (p if p.is_absolute() else base / p).resolve()
        if not p.is_file():
            raise error(here, f"file not found: {p}")
        spec, default_name = str(p), p.name.removesuffix(".json").removesuffix(".contour")
    outline = None
    if kind not in ("mesh", "urdf"):
        try:
            outline = object_contour(spec)
        except ConfigError as exc:
            raise ConfigError(f"{here}: {first_line(exc)}", here) from None
    if "pose" not in ob:
        raise error(key_path(label, "pose"), "is required (3 numbers [x, y, theta_deg])")
    x, y, th = ob["pose"]
    pose = (x, y, deg(th))
    if not layout.table_contains((x, y)):
        raise error(key_path(label, "pose"), f"({x:g}, {y:g}) m is not on the table (centre "
                                            f"{list(layout.table_centre)}, size {list(layout.table_size)} m)")
    centroid = (x, y)
    if outline is not None:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        cx, cy = (float(v) for v in outline.centroid)
        centroid = (x + c * cx - s * cy, y + s * cx + c * cy)
    return {"label": label, "spec": spec, "pose": pose, "height": ob.get("height", 0.03), "mass": ob.get("mass", 0.1),
            "name": ob.get("name", default_name), "pick": ob.get("pick"), "centroid": centroid, "outline": outline}


def _pick_index(objects: list[dict]) -> int:
    flagged = [i for i, o in enumerate(objects) if o["pick"] is True]
    if len(objects) == 1:
        if objects[0]["pick"] is False:
            raise error("[[objects]][1].pick", "is false but it is the only object: nothing to pick")
        return 0
    if not flagged:
        raise ConfigError(f"[[objects]]: {len(objects)} objects and none has pick = true (mark exactly one)")
    if len(flagged) > 1:
        raise ConfigError(f"[[objects]]: {' and '.join(objects[i]['label'] for i in flagged)} all have "
                          "pick = true (exactly one may)")
    return flagged[0]


def _check_overlaps(objects: list[dict], samples: int = 16) -> None:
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
                    raise ConfigError(f"{second}.pose: the object overlaps {first} on the table", f"{second}.pose")


def _expectation(ex: dict, raw: Mapping) -> Expectation:
    outcomes = ex.get("outcome", (Outcome.GRASPED_PREDICTED.value,))
    if not outcomes:
        raise error("[expect].outcome", "must name at least one outcome")
    reason = ex.get("reason")
    if reason is not None and not reason:
        raise error("[expect].reason", "must not be empty")
    cv = raw.get("checks", "all")
    if isinstance(cv, str):
        if cv != "all":
            raise error("[expect].checks", f"must be \"all\" or a list of check names ({', '.join(CHECK_NAMES)}), "
                                           f"got {cv!r}")
        checks: str | tuple[str, ...] = "all"
    else:
        checks = strings(CHECK_NAMES, scalar=False)(cv, "[expect].checks")
    return Expectation(outcomes=outcomes, reason=reason, checks=checks,
                       allowed_contacts=ex.get("allowed_contacts", ()), min_lift_ratio=ex.get("min_lift_ratio"),
                       golden=ex.get("golden"), max_finger_error_mm=ex.get("max_finger_error_mm"),
                       max_sigma_error_mm=ex.get("max_sigma_error_mm"), max_cycle_time_s=ex.get("max_cycle_time_s"))


def discover(folder: str | os.PathLike) -> list[Path]:
    """The scenario files (``*.toml``, not recursive) of ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ScenarioError(f"{folder}: not a directory of scenario files")
    return sorted(p for p in folder.glob("*.toml") if p.is_file())
