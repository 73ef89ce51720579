"""Pipeline stages perceive and plan: :func:`perceive_object` (camera -> PerceptionState) and
:func:`plan_pick` (planner report and target -> PickPlan).
"""
from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cell.core.camera import Frame
from cell.core.config import PART_OUTLINE_RETRY_FRACTIONS, TABLE_TOP_Z, Fault, PickConfig
from cell.core.frames import planar_apply, planar_compose, planar_inverse, planar_rot, wrap_angle
from cell.core.gripper_params import GripperParams
from cell.core.interfaces import CellHardware
from cell.core.util import report_jsonable
from cell.pipeline.contact_walls import grasp_contact_walls, shallow_contact_reasons
from cell.pipeline.perception import Perception, PerceptionError, perceive
from planner import analyze
from planner.contour import Contour
from planner.grippers import Gripper
from planner.types import CagingReport, Grasp

log = logging.getLogger(__name__)

__all__ = [
    "PerceptionState", "PickPlan", "PlanError", "perceive_object", "plan_pick", "plan_on", "grasp_angle_tolerance",
    "STAGES",
]

_jsonable = report_jsonable
_Fault = Fault

# 2D rigid motions (x, y, theta) of cell.core.frames, by their short names here
_rot, _apply, _inverse, _compose, _wrap = planar_rot, planar_apply, planar_inverse, planar_compose, wrap_angle


#: the hook points of run_pipeline's ``on_stage(name, run)`` callback, in order
STAGES = ("perceived", "planned", "motion-planned", "closed", "evaluated", "lifted")



@dataclass(frozen=True, eq=False)
class PerceptionState:
    """What was perceived, and the object's true pose at that moment (for the evaluation).

    perception: cell.pipeline.perception.Perception (table frame). frame: the camera frame. true_pose: object
    link pose (x, y, theta) when the image was taken (simulator ground truth). wall_s: wall seconds.
    true_state: the object's base (centre of mass) then, ((x, y, z) m, quaternion (x, y, z, w)), table frame
    (None without ground truth): its resting pose, from which tilts and a 3-D part's motion are measured.
    calibration: the camera calibration the perception believed (None: not recorded); with ``frame`` it lets
    the planning stage re-perceive a 3-D part's slab at another outline height (:func:`plan_pick`)."""

    perception: Perception
    frame: Frame
    true_pose: tuple[float, float, float] | None
    wall_s: float
    true_state: tuple[tuple[float, float, float], tuple[float, float, float, float]] | None = None
    calibration: Any = None


def perceive_object(hw: CellHardware, config: PickConfig, calibration=None) -> PerceptionState:
    """Capture a camera frame and perceive the object to pick (the one nearest ``config.pick_near`` when
    given, else the only one); PerceptionError if it cannot. ``calibration``: the calibration the
    perception believes (default the camera's own). true_pose: the truth's object pose (None without)."""
    t0 = time.perf_counter()
    frame = hw.camera.capture()
    cal = hw.camera.calibration if calibration is None else calibration
    # a 3-D part is planned on the outline of its slab above the fingertips (config.outline_height_for)
    slab = config.outline_height_for if (config.outline_height is not None or config.is_mesh_part) else None
    per = _perceive_frame(frame, cal, hw.gripper.params, config, slab)
    true = true_state = None
    if hw.truth is not None:
        x, y, th, _ = hw.truth.object_pose()
        true = (x, y, th)
        pos, quat = hw.truth.object_state()
        true_state = (tuple(float(v) for v in pos), tuple(float(v) for v in quat))
    return PerceptionState(per, frame, true, time.perf_counter() - t0, true_state, cal)


def _perceive_frame(frame: Frame, cal, params: GripperParams, config: PickConfig, outline_height) -> Perception:
    """perceive() of one frame with the pick's finger radius (+ config.margin) and object choice."""
    radius = params.finger_radius + config.margin
    return perceive(frame, cal, TABLE_TOP_Z, finger_radius=radius, pick_near=config.pick_near,
                    outline_height=outline_height)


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
    accept: the report's grasps that count as the planned one (closing from the target may end in any of
    them: the grasp and the younger grasps its cage absorbed below sigma_t; planner.target.Plan.success).
    contact_walls: for a 3-D part, the wall (m) the part offers at each of the grasp's contacts
    (cell.pipeline.contact_walls); None for a prism. shallow: one line per contact below
    config.min_contact_wall (a prediction about this grasp is then uncertain). perception: the perception
    planned on when the planning stage re-perceived the slab at another outline height (None: the stage's
    own); outline_heights: the outline heights (m) tried, in order (empty for a prism or a given height).
    slip_contour: for a grasp with a shallow contact, the finger contour of the slab config.min_contact_wall
    higher, where a disturbed part's fingers may close instead (cell.pipeline.shallow_slip); else None.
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
    accept: frozenset | None = None
    contact_walls: tuple | None = None
    shallow: tuple = ()
    perception: Any = field(default=None, repr=False)
    outline_heights: tuple = ()
    slip_contour: Any = field(default=None, repr=False)

    @property
    def accepted(self) -> frozenset:
        """The grasp indices that count as the planned grasp (``accept``, default just ``grasp_index``)."""
        return self.accept if self.accept else frozenset({self.grasp_index})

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
            "n_grasps": len(self.report.grasps), "accepted_grasps": sorted(int(k) for k in self.accepted),
            "persistence": self.grasp.persistence if self.grasp.death_sigma is not None else None,
            "contact_walls": None if self.contact_walls is None else list(self.contact_walls),
            "shallow_contacts": list(self.shallow), "outline_heights_tried": list(self.outline_heights),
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


def _target_plan(report: CagingReport, k: int, ext, config: PickConfig, t0: float) -> PickPlan:
    """The PickPlan of planner.target's Plan ``ext`` for grasp ``k``."""
    g = report.grasps[k]
    atol = grasp_angle_tolerance(report, g, config.sigma_tolerance)
    return PickPlan(k, g, tuple(float(v) for v in ext.pose), float(ext.sigma_t), g.sigma0, g.sigma1,
                    float(ext.clearance), float(ext.tolerance), atol, "planner.target", report, ext,
                    time.perf_counter() - t0, accept=frozenset(int(i) for i in ext.success))


def _with_walls(plan: PickPlan, per: Perception, config: PickConfig) -> PickPlan:
    """``plan`` with its grasp's contact walls on the perception ``per`` and its shallow-contact lines (a prism's
    outline, or a perception without measured outline heights: ``plan`` as it is)."""
    if per.outline_height is None or getattr(per, "outline_z", None) is None:
        return plan
    w = grasp_contact_walls(per, plan.report, plan.grasp)
    return dataclasses.replace(plan, contact_walls=tuple(float(v) for v in w),
                               shallow=tuple(shallow_contact_reasons(w, config.min_contact_wall)))


#: how many of the most persistent grasps plan_pick tries for a target before it gives up
_MAX_TARGET_TRIES = 12


def plan_pick(state: PerceptionState, params: GripperParams, config: PickConfig) -> PickPlan:
    """Caging analysis of the perceived (finger-radius grown) contour and the target of the best grasp
    (:func:`plan_on`), with the outline height of a 3-D part chosen for the grasp's contacts.

    A 3-D part's plan records the wall at each contact (PickPlan.contact_walls). When the chosen grasp has a
    shallow contact (a sloped face crossing the fingertip height, cell.pipeline.contact_walls) and
    config.outline_height leaves the height open, the slab is re-perceived from the same frame at the other
    fractions of the part's height (PART_OUTLINE_RETRY_FRACTIONS, in order) and the first plan whose contacts
    all stand on walls is used (PickPlan.perception holds that perception). If none is, the default slab's plan
    is kept, its shallow contacts listed (a prediction about it is uncertain). Tried and not kept: the slab whose
    weakest contact has the most wall. Walls below the threshold differ by about the depth noise (0.5 mm), and
    it was a draw: the teddy (1.6 mm at 24.5 mm against 1.1 mm at 18.3 mm) was then held, random_urdfs/013
    (0.7 mm at 31.8 mm) slipped in the lift where its default slab's grasp was held. The grasps' ranking is not
    changed by their walls (tried: walled grasps first picked 14 of 19 library parts against 15, a walled
    grasp with a 0.3 mm tolerance displacing a shallow one that was picked), nor is a plan-failure retried
    at other heights (tried: the duck then planned on its head, 38 mm up, and a finger met it on the way down).
    """
    first = plan_on(state, params, config)
    per = state.perception
    retry = (config.outline_height is None and config.is_mesh_part and config.min_contact_wall > 0
             and per.outline_height is not None and state.frame is not None and state.calibration is not None)
    if not retry or not first.shallow:
        return _with_slip(first, state, params, config)
    tried = [per.outline_height]
    for frac in PART_OUTLINE_RETRY_FRACTIONS:
        h = config.outline_height_for(per.height, frac)
        if h is None or any(abs(h - t) < 5e-4 for t in tried):
            continue
        tried.append(h)
        try:
            alt_per = _perceive_frame(state.frame, state.calibration, params, config, h)
            alt = plan_on(dataclasses.replace(state, perception=alt_per), params, config)
        except (PerceptionError, PlanError) as exc:
            log.info("outline height %.1f mm: no plan (%s)", h * 1e3, exc)
            continue
        if not alt.shallow:
            log.info("outline height %.1f mm instead of %.1f mm: every contact of grasp %d stands on a wall",
                     h * 1e3, per.outline_height * 1e3, alt.grasp_index)
            return dataclasses.replace(alt, perception=alt_per, outline_heights=tuple(tried))   # no shallow contact
        log.info("outline height %.1f mm: grasp %d has a shallow contact too", h * 1e3, alt.grasp_index)
    log.info("no outline height leaves every contact on a wall: grasp %d on the %.1f mm slab (%s)",
             first.grasp_index, per.outline_height * 1e3, "; ".join(first.shallow))
    return _with_slip(dataclasses.replace(first, outline_heights=tuple(tried)), state, params, config)


def _with_slip(plan: PickPlan, state: PerceptionState, params: GripperParams, config: PickConfig) -> PickPlan:
    """``plan`` with its slip slab's finger contour (cell.pipeline.shallow_slip) when its grasp has a shallow
    contact and the frame is at hand; else ``plan`` as it is."""
    if not plan.shallow or state.frame is None or state.calibration is None:
        return plan
    from cell.pipeline.shallow_slip import slip_contour

    per = plan.perception if plan.perception is not None else state.perception
    contour = slip_contour(lambda h: _perceive_frame(state.frame, state.calibration, params, config, h), per, config)
    return dataclasses.replace(plan, slip_contour=contour)


def plan_on(state: PerceptionState, params: GripperParams, config: PickConfig) -> PickPlan:
    """Caging analysis of the perceived (finger-radius grown) contour and the target of the best grasp.

    Grasps are tried by persistence (CagingReport.ranked: certified grasps whose cage is at least
    config.min_persistence deep, default max(1 mm, 3 x the outline's fit residual), deepest first); the
    first that gives a target wins (a target found only on planner.target's local slices, a cage too small
    for its default grid, only when no other of the tries has one; a grasp planner.target finds uncaged at
    once, NotCagedError, is not counted as a try): planner.target.plan_target when available (config.target), else
    the grasp pose opened to sigma0 + 0.5 (top - sigma0) with top the cage's top (planner.target.cage_top),
    below sigma_max - sigma_margin, fingers clear of the object. Raises _PlanError with a one-line reason."""
    t0 = time.perf_counter()
    per = state.perception
    gripper = params.planner_gripper()
    tip = per.outline_height if per.outline_height is not None else config.fingertip_height
    height_room = params.finger_length + tip - 0.005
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
    min_pers = config.min_persistence if config.min_persistence is not None else max(1e-3, 3 * per.fit_residual)
    order = report.ranked(min_pers)
    if not order:
        n_unc = sum(not g.certified for g in report.grasps)
        raise _PlanError(f"no certified grasp of the perceived object has a cage deeper than {min_pers * 1e3:.2f} mm "
                         f"({len(report.grasps)} grasp(s), {n_unc} uncertified)")
    mod = _target_module(config.target)
    contour = report.contour
    reasons = []
    tries = order[:_MAX_TARGET_TRIES]
    if mod is not None:       # planner.target on every candidate grasp first
        # a grasp the target search finds uncaged at once (closing from just above it ends elsewhere: a spurious
        # minimum, e.g. a finger on a kink of the grown outline; the parallel jaw's most persistent grasps often
        # are) costs a descent, not a search: it does not use up one of the _MAX_TARGET_TRIES
        not_caged = getattr(mod, "NotCagedError", ())
        searched = 0
        local = None      # the first target found only on local slices (a cage the default grid does not resolve)
        for k in order:
            if searched >= _MAX_TARGET_TRIES:
                break
            try:
                ext = mod.plan_target(report, k)
            except ValueError as exc:   # TargetError: try the next grasp
                if not isinstance(exc, not_caged):
                    searched += 1
                reasons.append(f"grasp {k}: {exc}")
                log.info("planner.target gave no target for grasp %d: %s", k, exc)
                continue
            searched += 1
            if getattr(ext, "local", False):
                # a cage a few grid cells across: its target is used only when no grasp's cage is resolved
                # by the default grid (those are wider, their tolerances larger)
                if local is None:
                    local = (k, ext)
                log.info("grasp %d: target only on local slices (tolerance %.2f mm); looking further", k,
                         ext.tolerance * 1e3)
                continue
            return _with_walls(_target_plan(report, k, ext, config, t0), per, config)
        if local is not None:
            log.info("no grasp's cage is resolved by the default grid: the local target of grasp %d", local[0])
            return _with_walls(_target_plan(report, local[0], local[1], config, t0), per, config)
        if config.target == "planner":
            raise _PlanError("no usable caging target: " + "; ".join(reasons))
    # the midpoint rule (config.target 'midpoint', or 'auto' when planner.target found no target)
    for k in tries:
        g = report.grasps[k]
        atol = grasp_angle_tolerance(report, g, config.sigma_tolerance)
        s1 = g.death_sigma if g.death_sigma is not None else gripper.sigma_max
        sig_t = min(g.sigma0 + 0.5 * (s1 - g.sigma0), gripper.sigma_max - config.sigma_margin)
        if sig_t <= g.sigma0:
            reasons.append(f"grasp {k}: sigma_0 {g.sigma0 * 1e3:.1f} mm leaves no room below sigma_max")
            continue
        clr = _clearance(contour, gripper, g.grasp.pose, sig_t)
        if clr <= 2e-4:
            reasons.append(f"grasp {k}: fingers only {clr * 1e3:.2f} mm clear of the object at the target")
            continue
        return _with_walls(PickPlan(k, g, tuple(float(v) for v in g.grasp.pose), float(sig_t), g.sigma0, g.sigma1,
                                    clr, float("nan"), atol, "midpoint", report, None, time.perf_counter() - t0),
                           per, config)
    raise _PlanError("no usable caging target: " + "; ".join(reasons))




