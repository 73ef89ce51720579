"""Where the closing ends when a disturbance lets a shallow contact slip (the prediction under shake or pushes).

A grasp contact is *shallow* (cell.pipeline.contact_walls) when the part rises less than
``PickConfig.min_contact_wall`` above the fingertips there: the finger meets a sloped face, or a thin rim, at the
edge of its tip. Held still, the planar model holds there (the library's shallow grasps closed into their grasp
without a disturbance). A shaken or pushed part rocks under the fingers, and the line where the sloped face
crosses the fingertip height moves with it: the finger can pass over that sliver of material and close on what
stands behind it. The model: the finger then meets the part where it offers a wall, the slab ``min_contact_wall``
above the planned outline height, re-perceived from the same camera frame (:func:`slip_contour`). The closing
descent from the (displaced) target on that slab's finger contour ends at an opening ``sigma_end``
(:func:`slip_closing`); when that is farther than the sigma tolerance from the grasp's sigma_0 the closing is
predicted to end off the planned grasp (``other-grasp``), as the cell's evaluation would judge it.

Measured on the library parts with shallow grasps (``configs/parts.toml``'s teddy and random_urdfs/008, 2 mm
shake): the teddy's slab 3 mm up ends 1.6 mm below its sigma_0 (the shaken teddy closed 1.9-2.0 mm below it,
9 of 9 trials, judged other-grasp); random_urdfs/008's ends 0.1 mm below (the shaken part closed into its grasp,
7 of 7). Without a disturbance both closed into their grasps (23 of 23), and the model is not applied.

Frames and units: table frame, metres.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["SlipClosing", "slip_closing", "slip_contour", "slip_descender", "slip_prediction", "slip_reason"]


def slip_contour(perceive_at, perception, config):
    """The finger contour (planner.contour.Contour, table frame) of the slab ``config.min_contact_wall`` above
    ``perception``'s outline height, from ``perceive_at(height)`` (the planning stage's re-perception of the
    same camera frame at that outline height, m); None for a prism's outline, a zero min_contact_wall, or when
    that slab cannot be perceived (logged)."""
    from cell.pipeline.perception import PerceptionError

    h = getattr(perception, "outline_height", None)
    if h is None or config.min_contact_wall <= 0:
        return None
    try:
        return perceive_at(h + config.min_contact_wall).finger_contour
    except (PerceptionError, ValueError) as exc:
        log.info("no slab %.1f mm above the fingertips for the shallow-slip model: %s",
                 config.min_contact_wall * 1e3, exc)
        return None


@dataclass(frozen=True)
class SlipClosing:
    """The closing on the slip slab (module doc): ``sigma_end`` (m) where the descent from the target ends,
    ``sigma0`` (m) the planned grasp's, ``off`` whether |sigma_end - sigma0| exceeds the sigma tolerance."""

    sigma_end: float
    sigma0: float
    off: bool

    def to_dict(self) -> dict:
        return {"sigma_end_mm": self.sigma_end * 1e3, "sigma0_mm": self.sigma0 * 1e3, "off_grasp": self.off}


def slip_descender(contour, gripper):
    """The Descender of the slip slab's finger ``contour`` without known grasps (its own stationary points: the
    slab's minimum is not snapped to the planned slab's grasp); one serves every :func:`slip_closing` on it."""
    from planner.descent import Descender

    return Descender(contour, gripper, [])


def slip_closing(contour, gripper, pose, sigma_t: float, sigma0: float, sigma_tolerance: float,
                 descender=None) -> SlipClosing | None:
    """The closing descent from gripper ``pose`` (x, y, theta) at ``sigma_t`` on the slip slab's finger
    ``contour`` (``descender``: its :func:`slip_descender`, made here when not given), to its own stationary
    point; None when it cannot start (a finger already inside that slab) or ends outside the part."""
    pose = np.asarray(pose, float)
    if float(contour.signed_distance(gripper.fingers(pose, float(sigma_t)))[0].min()) < 0.0:
        return None
    desc = descender if descender is not None else slip_descender(contour, gripper)
    res = desc.run(np.r_[pose, float(sigma_t)], {}, record=False)
    if res.status in ("infeasible-start", "outside"):
        return None
    s = float(res.sigma)
    return SlipClosing(s, float(sigma0), bool(abs(s - sigma0) > sigma_tolerance))


def slip_prediction(contour, target, displacement, centroid, sigma_tolerance: float,
                    descender=None) -> SlipClosing | None:
    """:func:`slip_closing` from a PickPlan ``target``'s pose (opened to its sigma_t) displaced by ``displacement``
    (dx, dy, dtheta; m, m, rad, the object turned about ``centroid`` then shifted, planner.target's convention)
    on the slip slab's finger ``contour``; None without a slip contour."""
    if contour is None:
        return None
    from planner.target import displaced_gripper_poses

    pose = displaced_gripper_poses(target.pose, [list(displacement)], tuple(float(v) for v in centroid))[0]
    return slip_closing(contour, target.report.gripper, pose, target.sigma_t, target.sigma0, sigma_tolerance,
                        descender)


def slip_reason(slip: SlipClosing, wall: float) -> str:
    """The uncertainty line of a prediction the slip model changed (``wall``: min_contact_wall, m)."""
    return (f"a disturbed part may slip past its shallow contact: closing on the slab {wall * 1e3:.1f} mm higher "
            f"ends at sigma {slip.sigma_end * 1e3:.2f} mm, {(slip.sigma_end - slip.sigma0) * 1e3:+.2f} mm off "
            f"sigma_0 (cell.pipeline.shallow_slip)")
