"""Geometry checks of a cell layout at load: the things that let a scenario load and then fail later or never
end. Pure functions on numbers (numpy only, no simulator): each finds the problems of one part of the cell and
returns them as ``(key, message)`` pairs, the key as a scenario file spells it (``[camera].position``,
``[[objects]][2].pose``); :func:`check_layout` raises the first one as one line naming the file and the key.

Checked (units: m, rad, s; table frame, table top at z = 0):

* the arm's rate limits: every joint must be able to cross its full range (the LBR iiwa's, :data:`JOINT_RANGES`)
  in at most :data:`MAX_FULL_RANGE_MOVE_S` seconds; the time-optimal rest-to-rest move over a distance D takes
  at least max(D / v, 2 sqrt(D / a), (32 D / j)^(1/3)) under velocity, acceleration and jerk limits v, a, j,
  so a limit below D / T, 4 D / T^2 or 32 D / T^3 (T = that bound) is refused (a jerk limit of 1e-9 rad/s^3
  would take 1.6 hours of simulated time per move);
* the camera: above the table and the parts' tops, its optical axis pointing down (a part outside its image
  is the perception's refusal, an outcome of the run);
* the camera mount's post: its footprint (a square of :data:`MOUNT_POST_SECTION`) must not stand on a part;
* the parts: a prism's outline must lie on the table top (no overhang beyond the edge).
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["JOINT_RANGES", "MAX_FULL_RANGE_MOVE_S", "MOUNT_POST_SECTION", "MESH_FOOTPRINT_RADIUS",
           "min_move_time", "joint_limit_problems", "camera_problems", "mount_problems", "overhang_problems",
           "layout_problems", "check_layout"]

#: the LBR iiwa 7 R800's joint ranges (rad): +-170, +-120, +-170, +-120, +-170, +-120, +-175 degrees
JOINT_RANGES = tuple(2 * math.radians(d) for d in (170, 120, 170, 120, 170, 120, 175))
#: longest allowed time (s) for a rest-to-rest move of one joint across its whole range
MAX_FULL_RANGE_MOVE_S = 30.0
#: side (m) of the camera mount post's square section (cell.core.gripper_params.CameraMountParams.post_section)
MOUNT_POST_SECTION = 0.04
#: footprint radius (m) assumed around a mesh part's pose (meshes carry no outline here)
MESH_FOOTPRINT_RADIUS = 0.04

_LIMIT_KEYS = {"velocity": "joint_velocity_limits", "acceleration": "joint_acceleration_limits",
               "jerk": "joint_jerk_limits"}


def min_move_time(distance: float, velocity: float, acceleration: float, jerk: float) -> float:
    """A lower bound (s) on the time-optimal rest-to-rest move over ``distance`` (rad) within the limits."""
    d = abs(float(distance))
    return max(d / velocity, 2.0 * math.sqrt(d / acceleration), (32.0 * d / jerk) ** (1.0 / 3.0))


def joint_limit_problems(velocity: Sequence[float], acceleration: Sequence[float], jerk: Sequence[float],
                         ranges: Sequence[float] = JOINT_RANGES, max_time: float = MAX_FULL_RANGE_MOVE_S
                         ) -> list[tuple[str, str]]:
    """Joints whose rate limits (rad/s, rad/s^2, rad/s^3; one value per joint) cannot move them across their
    range within ``max_time`` s: one problem per offending limit kind, naming the joint(s)."""
    out = []
    need = {"velocity": lambda D: D / max_time, "acceleration": lambda D: 4.0 * D / max_time ** 2,
            "jerk": lambda D: 32.0 * D / max_time ** 3}
    units = {"velocity": "rad/s", "acceleration": "rad/s^2", "jerk": "rad/s^3"}
    for kind, vals in (("velocity", velocity), ("acceleration", acceleration), ("jerk", jerk)):
        bad = [(j, float(v), need[kind](D)) for j, (v, D) in enumerate(zip(vals, ranges)) if not v >= need[kind](D)]
        if bad:
            j, v, lo = bad[0]
            t = min_move_time(ranges[j], *(float(x[j]) for x in (velocity, acceleration, jerk)))
            joints = ", ".join(str(b[0] + 1) for b in bad)
            out.append((f"[cell].{_LIMIT_KEYS[kind]}",
                        f"= {v:g} {units[kind]} (joint {joints}) is not a physical limit: crossing joint {j + 1}'s "
                        f"range would take {_duration(t)} (at most {max_time:g} s allowed), so the run would never "
                        f"end; use at least {lo:.3g} {units[kind]}"))
    return out


def _duration(t: float) -> str:
    if t < 120:
        return f"{t:.3g} s"
    if t < 7200:
        return f"{t / 60:.3g} min"
    if t < 2 * 86400:
        return f"{t / 3600:.3g} h"
    return f"{t / 86400:.3g} days"


def camera_problems(cal, max_height: float, keys: Mapping[str, str]) -> list[tuple[str, str]]:
    """Problems of a camera calibration (cell.core.camera.CameraCalibration or anything with ``position`` and
    ``rotation``, camera-to-world): below the parts' tops (``max_height``, m above the table) or not looking
    down. ``keys``: the scenario keys for "position" and "direction". (A part outside the image is left to the
    perception, whose refusal is an outcome of its own.)"""
    out = []
    pos = np.asarray(cal.position, dtype=float)
    axis = np.asarray(cal.rotation, dtype=float)[:, 2]
    if not pos[2] > max_height:
        where = "below the table top (z = 0)" if pos[2] <= 0 else f"below the parts' tops (z = {max_height:g} m)"
        out.append((keys["position"], f"puts the camera at z = {pos[2]:g} m, {where}: it must look down at the "
                                      "table from above"))
        return out
    if not axis[2] < 0:
        out.append((keys["direction"], f"makes the camera look {'up' if axis[2] > 1e-9 else 'sideways'} (optical "
                                       f"axis ({axis[0]:.3g}, {axis[1]:.3g}, {axis[2]:.3g}) in the table frame): "
                                       "it must look down at the table"))
        return out
    return out


def _footprint(obj: Mapping, samples: int = 16) -> np.ndarray | None:
    """Table-frame points (k, 2) of a part's outline (None for a part without one)."""
    outline = obj.get("outline")
    if outline is None:
        return None
    _, pts = outline.sample(samples)
    x, y, th = obj["pose"][:3]
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    return np.asarray(pts) @ R.T + np.array([x, y])


def mount_problems(mount: Sequence[float] | None, objects: Sequence[Mapping], key: str,
                   section: float = MOUNT_POST_SECTION) -> list[tuple[str, str]]:
    """The camera mount's post foot ``mount`` = (x, y, yaw) standing on a part (its square section overlapping
    the part's outline, or within MESH_FOOTPRINT_RADIUS of a mesh part's pose)."""
    if mount is None:
        return []
    mx, my, yaw = (float(v) for v in mount)
    c, s, h = math.cos(yaw), math.sin(yaw), section / 2
    corners = np.array([[mx + c * a - s * b, my + s * a + c * b] for a, b in ((-h, -h), (h, -h), (h, h), (-h, h),
                                                                              (0.0, 0.0))])
    for o in objects:
        label = o.get("label", "a part") + (f" ({o['name']})" if o.get("name") else "")
        pts = _footprint(o, 32)
        if pts is None:
            hit = math.hypot(o["pose"][0] - mx, o["pose"][1] - my) < MESH_FOOTPRINT_RADIUS + h * math.sqrt(2)
        else:
            local = (pts - [mx, my]) @ np.array([[c, -s], [s, c]])       # the outline in the post's frame
            hit = bool(np.any(np.all(np.abs(local) <= h, axis=1)))
            if not hit:
                x, y, th = o["pose"][:3]
                ct, st = math.cos(th), math.sin(th)
                obj_frame = (corners - [x, y]) @ np.array([[ct, -st], [st, ct]])
                hit = bool(np.any(o["outline"].contains(obj_frame)))
        if hit:
            return [(key, f"= ({mx:g}, {my:g}) m puts the camera mount's post ({section * 100:g} cm square) where "
                          f"{label} stands: move the mount or the part")]
    return []


def overhang_problems(objects: Sequence[Mapping], table_centre: Sequence[float], table_size: Sequence[float]
                      ) -> list[tuple[str, str]]:
    """Parts whose outline reaches beyond the table top's edge."""
    out = []
    cx, cy = (float(v) for v in table_centre)
    hx, hy = (float(v) / 2 for v in table_size)
    for o in objects:
        pts = _footprint(o, 32)
        if pts is None:
            continue
        over = max(float(np.max(np.abs(pts[:, 0] - cx))) - hx, float(np.max(np.abs(pts[:, 1] - cy))) - hy)
        if over > 0:
            out.append((f"{o.get('label', '[[objects]]')}.pose",
                        f"= ({o['pose'][0]:g}, {o['pose'][1]:g}) m makes the part overhang the table edge by "
                        f"{over * 1e3:.1f} mm (table centre ({cx:g}, {cy:g}) m, size ({2 * hx:g}, {2 * hy:g}) m)"))
    return out


def layout_problems(data: Mapping[str, Any], config, objects: Sequence[Mapping]) -> list[tuple[str, str]]:
    """Every problem of a scenario's cell geometry: ``data`` the scenario file's tables (to name the keys),
    ``config`` its cell.core.config.PickConfig, ``objects`` the parsed [[objects]] entries (label, pose (rad),
    height, outline: None for a mesh)."""
    from cell.core.camera import default_overhead_camera

    lay = config.layout
    out = joint_limit_problems(lay.joint_velocity_limits, lay.joint_acceleration_limits, lay.joint_jerk_limits)
    cam_data = data.get("camera", {}) if isinstance(data.get("camera", {}), Mapping) else {}
    if lay.camera is not None:
        cal = lay.camera
        keys = {"position": "[camera].position",
                "direction": "[camera].look_at" if "look_at" in cam_data else "[camera].rotation"}
    else:
        centre = config.camera_center if config.camera_center is not None else lay.table_centre
        cal = default_overhead_camera(0.0, centre, config.camera_distance)
        keys = {"position": "[camera].distance", "direction": "[camera]"}
    heights = [float(o.get("height") or 0.0) for o in objects]
    out += camera_problems(cal, max(heights + [0.0]), keys)
    mount_key = "[camera_mount].position" + ("" if "position" in data.get("camera_mount", {}) else " (default)")
    out += mount_problems(lay.camera_mount, objects, mount_key)
    out += overhang_problems(objects, lay.table_centre, lay.table_size)
    return out


def check_layout(where: str, data: Mapping[str, Any], config, objects: Sequence[Mapping],
                 error: type[Exception] = ValueError) -> None:
    """Raise ``error`` with the first problem of :func:`layout_problems`, one line: ``<where><key> <message>``
    (``where`` is the file prefix, e.g. ``"cell.toml: "``)."""
    problems = layout_problems(data, config, objects)
    if problems:
        key, msg = problems[0]
        raise error(f"{where}{key} {msg}")
