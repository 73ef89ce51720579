"""Reading and writing the conventions' files: contours, grippers and the caging report (JSON)."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .contour import Contour, ContourError
from .grippers import Gripper, GripperError, gripper_from_dict
from .types import CagingReport, CriticalPoint

__all__ = ["InputError", "load_json", "contour_from_dict", "load_contour", "save_contour", "load_gripper",
           "critical_point_to_dict", "report_to_dict"]


class InputError(ValueError):
    """A file that cannot be read or parsed."""


def load_json(path: str | Path) -> Any:
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e.strerror})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{p}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None


def contour_from_dict(data: Any, where: str = "contour") -> Contour:
    """A Contour from the conventions' ``{"kind": "closed-bspline", "degree": 2, "control_points": [...]}``."""
    if not isinstance(data, dict):
        raise ContourError(f"{where}: a contour file must hold a JSON object")
    kind = data.get("kind")
    if kind != "closed-bspline":
        raise ContourError(f"{where}: 'kind' must be \"closed-bspline\" (got {kind!r}); open contours cannot be caged")
    if data.get("degree") != 2:
        raise ContourError(f"{where}: 'degree' must be 2 (quadratic B-spline), got {data.get('degree')!r}")
    pts = data.get("control_points")
    if not isinstance(pts, list):
        raise ContourError(f"{where}: 'control_points' must be a list of [x, y] pairs")
    rows = []
    for k, p in enumerate(pts):
        if (not isinstance(p, (list, tuple)) or len(p) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)):
            raise ContourError(f"{where}: control point {k} is not a pair of numbers: {p!r}")
        if not all(math.isfinite(v) for v in p):
            raise ContourError(f"{where}: control point {k} is not finite: {p!r}")
        rows.append([float(p[0]), float(p[1])])
    try:
        c = Contour(np.array(rows, dtype=float).reshape(-1, 2))
    except ContourError as e:
        raise ContourError(f"{where}: {e}") from None
    try:
        c.validate()
    except ContourError as e:
        raise ContourError(f"{where}: {e}") from None
    return c


def load_contour(path: str | Path) -> Contour:
    """Read and validate a ``*.contour.json`` file (orientation is fixed later by the planner)."""
    return contour_from_dict(load_json(path), where=str(path))


def save_contour(contour: Contour, path: str | Path) -> None:
    Path(path).write_text(json.dumps({"kind": "closed-bspline", "degree": 2,
                                      "control_points": contour.control_points.tolist()}, indent=1) + "\n")


def load_gripper(path: str | Path) -> Gripper:
    """Read a ``*.gripper.json`` file (conventions' gripper table)."""
    data = load_json(path)
    try:
        return gripper_from_dict(data)
    except GripperError as e:
        raise GripperError(f"{path}: {e}") from None


def critical_point_to_dict(cp: CriticalPoint) -> dict:
    """A critical point in the report's form: sigma, pose, kind and contacts keyed by 1-based finger."""
    return {"sigma": round(float(cp.sigma), 9), "pose": [round(float(v), 9) for v in cp.pose], "kind": cp.kind,
            "contacts": {str(f + 1): round(float(s), 9) for f, s in zip(cp.fingers, cp.contacts)},
            "multipliers": {str(f + 1): float(m) for f, m in zip(cp.fingers, cp.multipliers)}}


def report_to_dict(report: CagingReport, contour_path: str | None = None) -> dict:
    """The caging report of conventions.md. Each physical grasp appears ONCE with a ``"copies"`` field
    (3 for the equilateral gripper: the relabelled copies differ by 2 pi / 3 in theta). Extra fields per
    grasp: ``"degenerate"`` (the grasp belongs to a continuous family: its puncture is not certified) and
    ``"escape"`` (sigma and kind of the critical point where its component, merged with other grasps'
    cages, joins the outside: the group cage), ``"persistence"`` (m: how deep its cage is before it joins an
    older grasp's component or the outside; null when not below sigma_max), ``"certified"`` (false: the
    topological check could not certify this grasp's puncture and escape, ``"uncertified_reason"`` says why;
    such a grasp is never used for a target), ``"found_by_descent"`` (a minimum the enumeration missed).
    Top level: ``"caging_bound"`` (m), the opening above which no cage can exist (fingers farther apart than
    the outline's diameter)."""
    grasps = []
    for g in report.grasps:
        d = critical_point_to_dict(g.grasp)
        d["puncture"] = None if g.puncture is None else critical_point_to_dict(g.puncture)
        d["copies"] = g.copies
        d["degenerate"] = bool(g.grasp.degenerate)
        d["escape"] = None if g.escape is None else {"sigma": round(float(g.escape.sigma), 9), "kind": g.escape.kind}
        d["persistence"] = None if g.death_sigma is None else round(float(g.persistence), 9)
        d["certified"] = bool(g.certified)
        if not g.certified:
            d["uncertified_reason"] = g.uncertified_reason
        if g.found_by_descent:
            d["found_by_descent"] = True
        if g.family_size > 1:
            d["family_size"] = g.family_size
        grasps.append(d)
    return {"gripper": report.gripper.to_dict(), "contour": contour_path, "grasps": grasps,
            "degenerate": bool(report.degenerate),
            "caging_bound": round(float(report.caging_bound), 9) if math.isfinite(report.caging_bound) else None,
            "timings_s": {k: round(v, 6) for k, v in report.timings_s.items()}}
