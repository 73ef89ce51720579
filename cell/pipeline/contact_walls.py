"""How much wall a 3-D part offers the fingers at a grasp's contacts, from the overhead depth image.

The planner's model is planar: the fingers are vertical cylinders and the part's obstacle is the projection
of its slab above the fingertips (cell.pipeline.perception, mode "slab"). That holds where the slab's
boundary is a wall: a finger pressing there meets material over a band of heights. Where a sloped face (a
rounded body, a chamfer) crosses the fingertip height instead, the slab's boundary is only the line where
the face passes through that height: the finger touches it with the edge of its tip, and a part that sinks,
tips or turns by a fraction of a degree under the squeeze moves that line by millimetres (the teddy: a
contact with 1.1 mm of material above the fingertips ended 1.8 mm from its prediction and out of contact).

The depth image measures this directly. The outline point of a boundary pixel carries that pixel's measured
height (``Perception.outline_z``): on a wall it is the wall's top, on a sloped face it is just above the
fingertip height. A contact's **wall** is the tallest outline point within ``radius`` of the contact minus
the fingertip height (m); a contact whose wall is below ``min_wall`` (PickConfig.min_contact_wall) is
*shallow*. Prisms (no slab outline) have no shallow contacts.

Frames and units: table frame, metres.
"""
from __future__ import annotations

import numpy as np

from cell.pipeline.perception import Perception
from planner.types import CagingReport, Grasp

__all__ = ["contact_points", "contact_walls", "finger_margins", "fingers_land", "grasp_contact_walls",
           "shallow_contact_reasons", "WALL_RADIUS"]

#: outline points within this distance (m) of a contact count for its wall (3 pixels at the shipped camera's
#: 0.5 mm footprint: the boundary pixels the contact's neighbourhood spans)
WALL_RADIUS = 1.5e-3


def contact_points(per: Perception, report: CagingReport, grasp: Grasp) -> np.ndarray:
    """(n, 2) the grasp's contact points on the perceived object outline (table frame, m): the outline's
    closest points to the finger centres at the grasp pose and sigma_0."""
    fingers = report.gripper.fingers(np.asarray(grasp.grasp.pose, dtype=float), grasp.sigma0)
    s, _ = per.contour.closest(fingers)
    return np.atleast_2d(per.contour.eval(s))


def contact_walls(per: Perception, points, radius: float = WALL_RADIUS) -> np.ndarray | None:
    """(n,) the wall (m) the slab outline offers at each table point of ``points`` (module doc): the tallest
    measured outline height within ``radius`` of it minus the fingertip height; NaN where no outline point is
    that close. None for an outline that is not a slab's (a prism's top face: vertical walls by assumption)."""
    if per.outline_height is None or per.outline_z is None:
        return None
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    d = np.linalg.norm(per.outline_xy[None, :, :] - pts[:, None, :], axis=2)
    near = d < radius
    z = np.where(near, per.outline_z[None, :], -np.inf).max(axis=1)
    return np.where(np.isfinite(z), z - per.outline_height, np.nan)


def grasp_contact_walls(per: Perception, report: CagingReport, grasp: Grasp) -> np.ndarray | None:
    """(n,) the wall (m) at each contact of ``grasp`` (:func:`contact_walls` at :func:`contact_points`)."""
    return contact_walls(per, contact_points(per, report, grasp))


def shallow_contact_reasons(walls: np.ndarray | None, min_wall: float) -> list[str]:
    """One line per contact (1-based finger numbers) whose wall (m) is below ``min_wall`` (m); empty for a
    prism (``walls`` None) or when every contact stands on a wall."""
    if walls is None or min_wall <= 0:
        return []
    out = []
    for k, w in enumerate(np.asarray(walls, dtype=float)):
        if np.isnan(w):
            out.append(f"finger {k + 1}: no outline point within {WALL_RADIUS * 1e3:.1f} mm of its contact")
        elif w < min_wall:
            out.append(f"finger {k + 1} touches a sloped face: {w * 1e3:.1f} mm of the part above the fingertips "
                       f"at its contact (below {min_wall * 1e3:.1f} mm; the planar model assumes a wall there)")
    return out


def finger_margins(per: Perception | None, fingers, margin: float, min_wall: float) -> np.ndarray:
    """(n,) the clearance (m) a prediction asks of each finger centre of ``fingers`` (n, 2; table frame) to the
    perceived finger contour before it counts as landing on the part: ``margin`` where the outline point
    nearest the finger stands on a wall (at least ``min_wall`` high, or no wall measured: a prism), 0 (the
    exact test) where it is a sloped face crossing the fingertip height. The margin covers the arm's path
    deviation on the way down, which a finger passing a wall meets over the wall's whole height; a sloped
    face reaches out to the outline only at the fingertip height, which the finger reaches at the end of the
    descent, settled (measured on configs/parts.toml without shake: fingers planned 0.09-0.46 mm from a
    sloped face's outline 0.75-1.05 mm high never touched it, 3 of 3; beside walls 7.7-41 mm high every finger
    planned inside the outline touched, 14 of 14)."""
    F = np.atleast_2d(np.asarray(fingers, dtype=float))
    out = np.full(len(F), float(margin))
    if per is None or min_wall <= 0:
        return out
    s, _ = per.contour.closest(F)
    w = contact_walls(per, np.atleast_2d(per.contour.eval(s)))
    if w is None:
        return out
    out[np.asarray(w < min_wall)] = 0.0           # NaN (no outline point near) compares False: the margin
    return out


def fingers_land(per: Perception | None, fingers, clearance, margin: float, min_wall: float) -> np.ndarray:
    """(...) bool: whether a finger of each configuration lands on the part as it comes down. ``fingers``
    (..., k, 2): finger centres (table frame, m); ``clearance`` (..., k): their signed distances (m) to the
    perceived finger contour. A finger lands within its :func:`finger_margins` (``margin`` beside a wall, 0
    beside a sloped face); the walls are looked up only for the fingers 0 < clearance <= margin."""
    F = np.asarray(fingers, dtype=float)
    c = np.asarray(clearance, dtype=float)
    hit = c <= 0.0
    near = (c > 0.0) & (c <= margin)
    if near.any():
        hit[near] = c[near] <= finger_margins(per, F[near], margin, min_wall)
    return hit.any(axis=-1)
