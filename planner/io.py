"""Reading and writing the planner's files: contours, grippers and the caging report (JSON; the formats are
described in docs/formats.md).

Beyond the format, a contour file is checked against what the planner can resolve (:data:`MAX_CONTROL_POINTS`,
:data:`MIN_SIZE`, :data:`MAX_COORDINATE`); :func:`check_scale` adds the upper size bound :data:`MAX_SIZE`, which
needs the gripper to say whether the object is simply too large for it."""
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
           "check_scale", "critical_point_to_dict", "report_to_dict", "CONTOUR_KEYS", "MAX_CONTROL_POINTS",
           "MIN_SIZE", "MAX_SIZE", "MAX_COORDINATE"]

#: the keys a contour file may have ("comment": free text, ignored)
CONTOUR_KEYS = ("kind", "degree", "control_points", "comment")
#: most control points of a contour file: the three-finger stratum's work and memory grow as (samples per span)
#: x n^3 (300 points: 0.6 GB and about 10 s at the default 8 samples per span; 2000 would need 60 GB)
MAX_CONTROL_POINTS = 300
#: smallest outline size (m, bounding-box diagonal) the planner resolves: its contact and closing tolerances
#: include absolute ones of 1e-9 m, and answers hold down to about 0.1 mm (the pear's cage is lost near 0.03
#: mm); 1 mm = 1e6 x that tolerance keeps a factor of ten in hand
MIN_SIZE = 1e-3
#: largest outline size (m) the planner resolves (answers hold up to a few hundred metres and are lost near
#: 1 km, the tolerances being absolute there too); checked by :func:`check_scale`
MAX_SIZE = 10.0
#: control points must lie within this distance (m) of the origin (unless the outline itself is that large,
#: see MAX_SIZE): the outline is expressed in the object's own frame, and the numerics lose the cage of a 10 cm
#: pear 1e5 m away from the origin and of a 10 m part 1e4 m away
MAX_COORDINATE = 100.0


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
    """A Contour from ``{"kind": "closed-bspline", "degree": 2, "control_points": [...]}`` (an optional
    ``"comment"`` string is allowed; any other key is an error). Raises ContourError naming the problem:
    format, too many control points, repeated or non-finite points, self-intersection, an outline smaller
    than :data:`MIN_SIZE` or farther than :data:`MAX_COORDINATE` from the origin."""
    if not isinstance(data, dict):
        raise ContourError(f"{where}: a contour file must hold a JSON object")
    extra = [k for k in data if k not in CONTOUR_KEYS]
    if extra:
        raise ContourError(f"{where}: unknown field(s) {', '.join(repr(k) for k in extra)} (a contour file has "
                           f"'kind', 'degree', 'control_points' and optionally 'comment'; holes and units are "
                           f"not supported: one closed outline in metres)")
    if "comment" in data and not isinstance(data["comment"], str):
        raise ContourError(f"{where}: 'comment' must be a string, got {data['comment']!r}")
    kind = data.get("kind")
    if kind != "closed-bspline":
        raise ContourError(f"{where}: 'kind' must be \"closed-bspline\" (got {kind!r}); open contours cannot be caged")
    if data.get("degree") != 2:
        raise ContourError(f"{where}: 'degree' must be 2 (quadratic B-spline), got {data.get('degree')!r}")
    pts = data.get("control_points")
    if not isinstance(pts, list):
        raise ContourError(f"{where}: 'control_points' must be a list of [x, y] pairs")
    if len(pts) > MAX_CONTROL_POINTS:
        raise ContourError(f"{where}: {len(pts)} control points, the planner takes at most {MAX_CONTROL_POINTS} "
                           f"(its work grows as the cube of the count): refit the outline with fewer")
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
    far = float(np.abs(c.control_points).max())
    size = c.size
    if far > MAX_COORDINATE and far > 2 * size:   # (an outline that is itself that large: check_scale)
        raise ContourError(f"{where}: control points lie up to {far:.6g} m from the origin, far from the outline "
                           f"(size {size:.3g} m); the planner resolves outlines within {MAX_COORDINATE:g} m of the "
                           f"origin: write the outline in the object's own frame "
                           f"(e.g. subtract its mean control point {np.round(c.control_points.mean(axis=0), 6).tolist()} m from "
                           f"every point) and add that offset back to the reported poses")
    if 0 < size < MIN_SIZE:
        raise ContourError(f"{where}: the outline is too small to be resolved: its size (bounding-box diagonal) is "
                           f"{size:.3g} m, the planner needs at least {MIN_SIZE * 1e3:g} mm (its tolerances are "
                           f"1e-9 m); lengths are metres")
    try:
        c.validate()
    except ContourError as e:
        raise ContourError(f"{where}: {e}") from None
    return c


def check_scale(contour: Contour, gripper: Gripper, samples_per_span: int = 8, where: str | None = None) -> None:
    """Raise InputError when the outline is larger than :data:`MAX_SIZE`: "object too large for the gripper"
    when its smallest immobilizing grasp (found on a copy scaled to 10 cm, the geometry being scale-free) needs
    an opening above sigma_max, else "too large to be resolved"."""
    size = contour.size
    if size <= MAX_SIZE:
        return
    from .strata2 import two_finger_critical_points
    from .stratum3 import three_finger_critical_points, three_finger_stratum

    pre = f"{where}: " if where else ""
    k = 0.1 / size
    lo, hi = contour.bbox
    scaled = Contour((contour.control_points - (lo + hi) / 2) * k)
    d = {key: (v * k if key != "type" else v) for key, v in gripper.to_dict().items()}
    d["sigma_max"] = max(4 * d["sigma_max"], 0.2)
    big = gripper_from_dict(d)
    cps = two_finger_critical_points(scaled, big)
    if big.n_fingers == 3:
        cps = cps + three_finger_critical_points(scaled, big, three_finger_stratum(scaled, big, samples_per_span))
    need = [c.sigma / k for c in cps if c.role == "grasp"]
    if need and min(need) > gripper.sigma_max:
        raise InputError(f"{pre}object too large for the gripper: its smallest immobilizing grasp needs sigma = "
                         f"{min(need):.4g} m but sigma_max = {gripper.sigma_max:.4g} m (the outline's size is "
                         f"{size:.4g} m; lengths are metres)")
    raise InputError(f"{pre}the outline is too large to be resolved: its size (bounding-box diagonal) is {size:.4g} m, "
                     f"the planner resolves outlines up to {MAX_SIZE:g} m; lengths are metres")


def load_contour(path: str | Path) -> Contour:
    """Read and validate a ``*.contour.json`` file (orientation is fixed later by the planner)."""
    return contour_from_dict(load_json(path), where=str(path))


def save_contour(contour: Contour, path: str | Path) -> None:
    Path(path).write_text(json.dumps({"kind": "closed-bspline", "degree": 2,
                                      "control_points": contour.control_points.tolist()}, indent=1) + "\n")


def load_gripper(path: str | Path) -> Gripper:
    """Read a ``*.gripper.json`` file (docs/formats.md)."""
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
    """The caging report (docs/formats.md). Each physical grasp appears ONCE with a ``"copies"`` field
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
