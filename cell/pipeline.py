"""The pick pipeline: perceive -> plan -> motion -> approach -> close -> evaluate -> lift -> classify.

It drives a cell only through the hardware-shaped interfaces of :mod:`cell.interfaces` (camera, arm,
gripper, clock, phase listener, optional ground truth) and never imports PyBullet: the simulated
cell (cell.pick.run_pick) and a real or fake cell run the same code. Entry point:
``run_pipeline(hw, config) -> PickResult``; every stage is a small function with one job
(:func:`perceive_object`, :func:`plan_pick`, :func:`plan_motion`, :func:`approach`,
:func:`close_gripper`, :func:`evaluate_grasp`, :func:`lift_object`, :func:`classify`).

Frames and units: metres, radians, seconds; the table frame (z up, table top z = 0). The perceived
contour is in the table frame at perception time, so the planner's gripper poses are table-frame
gripper poses (x, y, theta), theta = the tcp yaw. After perception the object may move (displaced,
pushed, shaken); its rigid motion since perception, ``M``, comes from the cell's ObjectTruth when it
has one (else the object is assumed where it was perceived) and maps planner (perception-frame)
quantities to the current world.

Outcomes: see cell.config.Outcome (the strings are the reported values).
"""
from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from planner import analyze
from planner.contour import Contour
from planner.grippers import Gripper
from planner.types import CagingReport, Grasp

from .camera import Frame
from .config import SETUP_FAILURES, TABLE_TOP_Z, ConfigError, Fault, Outcome, PickConfig, jsonable
from .gripper_model import HOME_Q, GripperParams
from .interfaces import CellHardware
from .motion import IKError, IKSolver, JointLimits, JointTrajectory, TrajectoryError, chain, plan_segment
from .motion_math import planar_apply, planar_compose, planar_inverse, planar_rot, pose_xyz_yaw, wrap_angle
from .perception import Perception, PerceptionError, perceive

__all__ = [
    "PerceptionState", "PickPlan", "PlanError", "MotionPlan", "ClosingLog", "GraspEvaluation", "LiftCheck",
    "PickResult", "run_pipeline", "perceive_object", "plan_pick", "plan_motion", "approach", "close_gripper",
    "evaluate_grasp", "lift_object", "classify", "grasp_angle_tolerance", "STAGES",
]

log = logging.getLogger(__name__)

_jsonable = jsonable
_Fault = Fault

#: the hook points of run_pipeline's ``on_stage(name, run)`` callback, in order
STAGES = ("perceived", "planned", "motion-planned", "closed", "evaluated", "lifted")


# 2D rigid motions (x, y, theta) of cell.motion_math, by their short names here
_rot, _apply, _inverse, _compose, _wrap = planar_rot, planar_apply, planar_inverse, planar_compose, wrap_angle


@dataclass(frozen=True, eq=False)
class PerceptionState:
    """What was perceived, and the object's true pose at that moment (for the evaluation).

    perception: cell.perception.Perception (table frame). frame: the camera frame. true_pose: object
    link pose (x, y, theta) when the image was taken (simulator ground truth). wall_s: wall seconds.
    true_state: the object's base (centre of mass) then, ((x, y, z) m, quaternion (x, y, z, w)), table frame
    (None without ground truth): its resting pose, from which tilts and a 3-D part's motion are measured."""

    perception: Perception
    frame: Frame
    true_pose: tuple[float, float, float] | None
    wall_s: float
    true_state: tuple[tuple[float, float, float], tuple[float, float, float, float]] | None = None


def perceive_object(hw: CellHardware, config: PickConfig, calibration=None) -> PerceptionState:
    """Capture a camera frame and perceive the object to pick (the one nearest ``config.pick_near`` when
    given, else the only one); PerceptionError if it cannot. ``calibration``: the calibration the
    perception believes (default the camera's own). true_pose: the truth's object pose (None without)."""
    t0 = time.perf_counter()
    frame = hw.camera.capture()
    cal = hw.camera.calibration if calibration is None else calibration
    radius = hw.gripper.params.finger_radius + config.margin
    # a 3-D part is planned on the outline of its slab above the fingertips (config.outline_height_for)
    slab = config.outline_height_for if (config.outline_height is not None or config.is_mesh_part) else None
    per = perceive(frame, cal, TABLE_TOP_Z, finger_radius=radius, pick_near=config.pick_near, outline_height=slab)
    true = true_state = None
    if hw.truth is not None:
        x, y, th, _ = hw.truth.object_pose()
        true = (x, y, th)
        pos, quat = hw.truth.object_state()
        true_state = (tuple(float(v) for v in pos), tuple(float(v) for v in quat))
    return PerceptionState(per, frame, true, time.perf_counter() - t0, true_state)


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


#: how many of the most persistent grasps plan_pick tries for a target before it gives up
_MAX_TARGET_TRIES = 12


def plan_pick(state: PerceptionState, params: GripperParams, config: PickConfig) -> PickPlan:
    """Caging analysis of the perceived (finger-radius grown) contour and the target of the best grasp.

    Grasps are tried by persistence (CagingReport.ranked: certified grasps whose cage is at least
    config.min_persistence deep, default max(1 mm, 3 x the outline's fit residual), deepest first); the
    first that gives a target wins: planner.target.plan_target when available (config.target), else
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
        for k in tries:
            g = report.grasps[k]
            try:
                ext = mod.plan_target(report, k)
            except ValueError as exc:   # TargetError: try the next grasp
                reasons.append(f"grasp {k}: {exc}")
                log.info("planner.target gave no target for grasp %d: %s", k, exc)
                continue
            atol = grasp_angle_tolerance(report, g, config.sigma_tolerance)
            return PickPlan(k, g, tuple(float(v) for v in ext.pose), float(ext.sigma_t), g.sigma0, g.sigma1,
                            float(ext.clearance), float(ext.tolerance), atol, "planner.target", report, ext,
                            time.perf_counter() - t0, accept=frozenset(int(i) for i in ext.success))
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
        return PickPlan(k, g, tuple(float(v) for v in g.grasp.pose), float(sig_t), g.sigma0, g.sigma1, clr,
                        float("nan"), atol, "midpoint", report, None, time.perf_counter() - t0)
    raise _PlanError("no usable caging target: " + "; ".join(reasons))




# =========================================================================================== motion
@dataclass(frozen=True, eq=False)
class MotionPlan:
    """Arm motion of the pick: tcp (x, y) and yaw (rad; the planner's theta or a symmetric copy),
    tcp heights (m) hover / grasp / lift, their joint configurations, and the trajectories park -> hover
    (transfer), hover -> grasp (descent: vertical, split until the joint-space line stays within
    ``max_deviation`` of the vertical) and grasp -> lift."""

    x: float
    y: float
    yaw: float
    z_hover: float
    z_grasp: float
    z_lift: float
    q_hover: np.ndarray
    q_grasp: np.ndarray
    q_lift: np.ndarray
    transfer: JointTrajectory
    descent: JointTrajectory
    lift: JointTrajectory
    max_deviation: float


def _lateral_deviation(kin, traj: JointTrajectory, x: float, y: float, every: int = 6) -> float:
    qs = list(traj.positions[::every]) + [traj.positions[-1]]
    pts = np.array([kin.fk(q)[0] for q in qs])
    return float(np.max(np.hypot(pts[:, 0] - x, pts[:, 1] - y)))


def _vertical(kin, dt: float, ik: IKSolver, x, y, yaw, z0, z1, q0, limits, max_dev, depth=0):
    """Rest-to-rest joint segments moving the tcp from z0 to z1 along the vertical through (x, y)."""
    q1 = ik.tcp_pose_to_joints(x, y, z1, yaw, q_seed=q0)
    seg = plan_segment(q0, q1, limits, dt)
    if depth >= 5 or _lateral_deviation(kin, seg, x, y) <= max_dev:
        return [seg], q1
    zm = 0.5 * (z0 + z1)
    a, qm = _vertical(kin, dt, ik, x, y, yaw, z0, zm, q0, limits, max_dev, depth + 1)
    b, q1 = _vertical(kin, dt, ik, x, y, yaw, zm, z1, qm, limits, max_dev, depth + 1)
    return a + b, q1


#: joint rate limits (rad/s, rad/s^2, rad/s^3) of the transfer (fast) and of the vertical moves (slow)
FAST_RATES = (1.0, 3.0, 20.0)
SLOW_RATES = (0.3, 1.0, 8.0)


def motion_limits(arm) -> dict[str, JointLimits]:
    """The JointLimits the pipeline plans with for an Arm: 'fast' (transfer) and 'slow' (vertical moves)
    rates, each capped by the arm's own limits; positions 0.01 rad inside the arm's."""
    hw = arm.limits
    out = {}
    for name, (v, a, j) in (("fast", FAST_RATES), ("slow", SLOW_RATES)):
        out[name] = JointLimits(hw.lower + 0.01, hw.upper - 0.01, np.minimum(v, hw.velocity),
                                np.minimum(a, hw.acceleration), np.minimum(j, hw.jerk))
    return out


def plan_motion(hw: CellHardware, plan: PickPlan, config: PickConfig, height: float,
                max_deviation: float = 2e-4, grasp_height: float | None = None) -> MotionPlan:
    """IK and trajectories for the pick at the plan's target, from the arm's commanded hold position.
    height: the object's top (m above the table). grasp_height: the fingertips' height at the grasp (m;
    the perceived outline height of a 3-D part), None = config.fingertip_height.
    The tcp yaw is chosen among the target's symmetric copies (theta + k period), wrist-friendliest
    (smallest |yaw|) first. Raises IKError / TrajectoryError when no copy is reachable."""
    arm = hw.arm
    kin = arm.kinematics
    dt = hw.clock.period
    ik = IKSolver(kin, seed=config.seed)
    lim = motion_limits(arm)
    fast, slow = lim["fast"], lim["slow"]
    q_start = np.asarray(arm.joint_state().q_cmd, dtype=float)
    gripper = plan.report.gripper
    x, y, th = plan.pose
    z_g = config.fingertip_height if grasp_height is None else float(grasp_height)
    z_h = height + config.hover_height
    z_l = z_g + config.lift_height
    period = gripper.symmetry_period
    yaws = sorted((float(_wrap(th + k * period)) for k in range(gripper.copies)), key=abs)
    last = None
    # the hover pose is seeded at the iiwa's elbow-up home (wrist-friendly); another arm seeds at its hold
    seed = np.asarray(HOME_Q) if q_start.shape == (len(HOME_Q),) else q_start
    for yaw in yaws:
        try:
            q_h = ik.tcp_pose_to_joints(x, y, z_h, yaw, q_seed=seed)
            transfer = plan_segment(q_start, q_h, fast, dt)
            segs, q_g = _vertical(kin, dt, ik, x, y, yaw, z_h, z_g, q_h, slow, max_deviation)
            lift_segs, q_l = _vertical(kin, dt, ik, x, y, yaw, z_g, z_l, q_g, slow, 2e-3)
            return MotionPlan(x, y, yaw, z_h, z_g, z_l, q_h, q_g, q_l, transfer, chain(*segs), chain(*lift_segs),
                              max_deviation)
        except (IKError, TrajectoryError) as exc:
            last = exc
            log.info("target yaw %.3f rad not reachable: %s", yaw, exc)
    if len(yaws) > 1:
        raise type(last)(f"none of the {len(yaws)} equivalent tcp yaws reachable; last: {last}")
    raise last


def approach(hw: CellHardware, motion: MotionPlan, plan: PickPlan, config: PickConfig) -> None:
    """Open to sigma_t, move over the target ('transfer'), descend vertically to the grasp height
    ('descent'). The cell raises Fault('finger-on-object') if the robot touches the object."""
    g = hw.gripper
    g.move(plan.sigma_t, speed=min(0.05, g.max_speed), force=config.closing_force)
    hw.phase("transfer")
    hw.arm.execute(motion.transfer, settle_s=0.1)
    if abs(g.sigma() - plan.sigma_t) > 2e-4:   # the opening is reached long before the transfer ends
        hw.clock.wait(1.0)
    hw.phase("descent")
    hw.arm.execute(motion.descent, settle_s=0.15)


# =========================================================================================== closing
@dataclass(frozen=True)
class ClosingLog:
    """The closing: sigma at the start and end (m), simulated duration (s), steps, whether the fingers
    stalled (sigma stopped changing) or ran to the stroke limit (closed on nothing)."""

    sigma_start: float
    sigma_end: float
    duration: float
    steps: int
    stalled: bool
    closed_on_nothing: bool


def close_gripper(hw: CellHardware, config: PickConfig, window_s: float = 0.1,
                  stall_rate: float = 1e-4) -> ClosingLog:
    """('closing') Drive sigma toward the stroke's lower limit at ``closing_speed`` with the force cap
    until the fingers stall: the mean sigma over the last ``window_s`` differs from the window before by
    less than ``stall_rate * window_s`` (m). Bounded by 1.5x the time a free closing needs plus 1 s.
    Then ('grasp-settle') the grasp settles for 0.2 s (the simulated cell ramps its disturbances out)."""
    hw.phase("closing")
    g = hw.gripper
    dt = hw.clock.period
    lower = g.sigma_lower
    s_start = g.sigma()
    g.move(lower, speed=config.closing_speed, force=config.closing_force)
    W = max(2, int(round(window_s / dt)))
    max_steps = int(math.ceil(((s_start - lower) / config.closing_speed * 1.5 + 1.0) / dt))
    hist = np.empty(max_steps)
    stalled = empty = False
    k = 0
    for k in range(max_steps):
        hw.clock.tick()
        hist[k] = g.sigma()
        if hist[k] <= lower + 2e-4:
            empty = True
            break
        if k + 1 >= 2 * W and abs(hist[k - W + 1:k + 1].mean()
                                  - hist[k - 2 * W + 1:k - W + 1].mean()) < stall_rate * window_s:
            stalled = True
            break
    steps = k + 1
    hw.phase("grasp-settle")
    hw.clock.wait(0.2)
    return ClosingLog(float(s_start), float(g.sigma()), steps * dt, steps, stalled, empty)


# =========================================================================================== evaluation
@dataclass(frozen=True, eq=False)
class GraspEvaluation:
    """The closed grasp against the prediction (errors in mm / deg; fingers in the robot's order).

    sigma_final (m), sigma_error_mm = sigma_final - sigma_0. finger_errors_mm: each finger centre's distance
    to its predicted centre (planner fingers at (grasp pose, sigma_0), carried by the object's measured
    motion since perception). contact_errors_mm: distance of each finger's measured contact point on the
    object (force-weighted) to the predicted contact point (predicted centre - finger radius x normal);
    NaN if that finger touches nothing. in_contact, contact_forces (N): finger-object contacts.
    expected_contacts: fingers that touch at the predicted grasp. nearest_grasp: index of the report's grasp
    nearest to the final configuration (max finger distance over relabelled copies), nearest_distance_mm.
    position_error_mm, angle_error_deg: gripper pose relative to the object vs the planned grasp.
    reference_grasp: the accepted grasp (PickPlan.accepted) the errors are measured against: the one nearest
    to the final configuration.
    object_motion: the object's motion since perception: displacement of its perceived centroid (dx, dy)
    (m) and rotation dtheta (rad), displacement and pushing during closing included.
    drain_grasp: where the planner's frictionless closing descent from the measured final configuration (gripper
    pose relative to the object, sigma_final, opened by drain_opened_mm until every finger clears the perceived
    outline) ends: a grasp index, -1 outside, -2 unknown. A grasp held off its pose but in the valley of sigma
    that drains into the predicted grasp (friction stopped the fingers on a nearly flat slope) is that grasp.
    tilt_deg: the object's tilt out of the table plane since perception (deg; 0 without ground truth): a part
    the fingers tipped over is not held in a planar grasp."""

    sigma_final: float
    sigma_error_mm: float
    finger_errors_mm: tuple[float, ...]
    contact_errors_mm: tuple[float, ...]
    in_contact: tuple[bool, ...]
    contact_forces: tuple[float, ...]
    expected_contacts: tuple[bool, ...]
    nearest_grasp: int
    nearest_distance_mm: float
    position_error_mm: float
    angle_error_deg: float
    angle_tolerance_deg: float
    object_motion: tuple[float, float, float]
    predicted_world: np.ndarray = field(repr=False, default=None)
    fingers_world: np.ndarray = field(repr=False, default=None)
    reference_grasp: int = -1
    drain_grasp: int = -2
    drain_opened_mm: float = float("nan")
    tilt_deg: float = 0.0

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return _jsonable(d)


def _drain_of(report, pose, sigma: float) -> tuple[int, float]:
    """Where the planner's closing descent from the measured final configuration ends: the grasp index (or
    OUTSIDE -1 / UNKNOWN -2), after opening it just enough (0.25 mm steps, at most 2 mm) that every finger is
    clear of the perceived outline (measured contacts sit a hair inside it). Also the opening used (mm)."""
    from planner.descent import UNKNOWN, Descender
    desc = Descender(report.contour, report.gripper, [g.grasp for g in report.grasps])
    for k in range(9):
        q = np.array([pose[0], pose[1], pose[2], sigma + 2.5e-4 * k])
        gaps, _ = desc.signed_gaps(q)
        if np.all(gaps > 0):
            return int(desc.run(q, {}, record=False).label), 0.25 * k
    return int(UNKNOWN), float("nan")


def _back_mapping(hw: CellHardware, state: PerceptionState):
    """For a 3-D part (perception mode 'slab') with ground truth: the map of world points (n, 3) to where they
    were relative to the part at perception, as table-plane points (n, 2) in the perception frame, by the
    part's full rigid motion (a part that tilted carries the outline at the fingers' height sideways, which
    its planar pose does not show). None for a prism or without ground truth (the planar motion is used)."""
    if hw.truth is None or state.true_state is None or getattr(state.perception, "mode", None) != "slab":
        return None
    from scipy.spatial.transform import Rotation

    p0, q0 = state.true_state
    p1, q1 = hw.truth.object_state()
    R = Rotation.from_quat(q0).as_matrix() @ Rotation.from_quat(q1).as_matrix().T
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)

    def back(points):
        return ((np.asarray(points, dtype=float) - p1) @ R.T + p0)[:, :2]
    return back


def motion_since_perception(hw: CellHardware, state: PerceptionState) -> tuple[float, float, float]:
    """The object's planar rigid motion (x, y, theta) since perception, from the cell's ground truth;
    the identity when the cell has none (the object is assumed where it was perceived)."""
    if hw.truth is None or state.true_pose is None:
        return 0.0, 0.0, 0.0
    x, y, th, _ = hw.truth.object_pose()
    return _compose((x, y, th), _inverse(state.true_pose))


def _centroid_motion(M, state: PerceptionState) -> tuple[float, float, float]:
    c = np.asarray(state.perception.contour.centroid, dtype=float)
    d = _apply(M, c[None])[0] - c
    return float(d[0]), float(d[1]), float(M[2])


def _copy_fingers(gripper: Gripper, pose, sigma: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(pose copy, fingers (n, 2)) for every relabelled copy of a configuration."""
    out = []
    for k in range(gripper.copies):
        pk = np.array([pose[0], pose[1], pose[2] + k * gripper.symmetry_period])
        out.append((pk, gripper.fingers(pk, sigma)))
    return out


def evaluate_grasp(hw: CellHardware, plan: PickPlan, state: PerceptionState) -> GraspEvaluation:
    """Measure the closed grasp and compare it with the plan (see GraspEvaluation)."""
    report, gripper = plan.report, plan.report.gripper
    g = hw.gripper
    M = motion_since_perception(hw, state)
    Minv = _inverse(M)
    sigma = g.sigma()
    Fw3 = np.asarray(g.finger_positions())
    Fw = Fw3[:, :2]
    back = _back_mapping(hw, state)
    Fc = back(Fw3) if back is not None else _apply(Minv, Fw)    # actual finger centres, perception frame
    # nearest grasp over all grasps and relabelled copies (finger labels = the robot's)
    best = (math.inf, -1, None)
    planned = (math.inf, None, None)
    for i, gr in enumerate(report.grasps):
        for pk, P in _copy_fingers(gripper, gr.grasp.pose, gr.sigma0):
            D = float(np.max(np.linalg.norm(Fc - P, axis=1)))
            if D < best[0]:
                best = (D, i, pk)
            if i in plan.accepted and D < planned[0]:
                planned = (D, pk, P, i)
    _, pk, P, ref = planned
    ref_grasp = report.grasps[ref]
    finger_err = np.linalg.norm(Fc - P, axis=1)
    # which fingers touch at the prediction, and where (finger-contour parameter -> object surface point)
    _, mapping = gripper.canonical_relabel(pk)
    cdict = ref_grasp.grasp.contacts_dict()
    rho = g.params.finger_radius
    expected = np.array([mapping[k] in cdict for k in range(gripper.n_fingers)])
    pred_contact = P.copy()
    for k in range(gripper.n_fingers):
        s = cdict.get(mapping[k])
        if s is not None:
            n = report.contour.normal(np.array([s]))[0]
            pred_contact[k] = P[k] - rho * n / np.linalg.norm(n)
    contacts = list(g.contacts())
    n_f = gripper.n_fingers
    force = np.zeros(n_f)
    wsum = np.zeros((n_f, 2))
    wtot = np.zeros(n_f)
    in_contact = np.zeros(n_f, dtype=bool)
    for c in contacts:
        force[c.finger] += c.normal_force
        in_contact[c.finger] = True
        if c.position is not None:
            wgt = max(c.normal_force, 1e-9)
            wsum[c.finger] += wgt * np.asarray(c.position[:2])
            wtot[c.finger] += wgt
    contact_err = np.full(n_f, np.nan)
    for k in range(n_f):
        if wtot[k] > 0:
            cw = wsum[k] / wtot[k]
            cp = _apply(Minv, cw[None])[0] if back is None else back(np.array([[*cw, Fw3[k, 2]]]))[0]
            contact_err[k] = float(np.linalg.norm(cp - pred_contact[k]))
    # gripper pose relative to the object vs the planned grasp copy
    tx, ty, _, yaw = pose_xyz_yaw(*hw.arm.tcp_pose())
    if back is None:
        gc = _compose(Minv, (float(tx), float(ty), float(yaw)))
    else:       # the tcp axis at the fingers' height, and its x direction, carried back with the part
        z = float(Fw3[:, 2].mean())
        ends = back(np.array([[tx, ty, z], [tx + math.cos(yaw), ty + math.sin(yaw), z]]))
        gc = (float(ends[0, 0]), float(ends[0, 1]), math.atan2(ends[1, 1] - ends[0, 1], ends[1, 0] - ends[0, 0]))
    pos_err = float(np.hypot(gc[0] - pk[0], gc[1] - pk[1]))
    ang_err = float(_wrap(gc[2] - pk[2]))
    drain, opened = _drain_of(report, gc, float(sigma))
    tilt = 0.0
    if hw.truth is not None:
        tilt = tilt_since(state, hw.truth.object_state()[1])
    return GraspEvaluation(
        sigma_final=float(sigma), sigma_error_mm=(sigma - ref_grasp.sigma0) * 1e3,
        finger_errors_mm=tuple(float(v) * 1e3 for v in finger_err),
        contact_errors_mm=tuple(float(v) * 1e3 for v in contact_err),
        in_contact=tuple(bool(v) for v in in_contact), contact_forces=tuple(float(v) for v in force),
        expected_contacts=tuple(bool(v) for v in expected), nearest_grasp=int(best[1]),
        nearest_distance_mm=best[0] * 1e3, position_error_mm=pos_err * 1e3, angle_error_deg=math.degrees(ang_err),
        angle_tolerance_deg=math.degrees(plan.angle_tolerance), object_motion=_centroid_motion(M, state),
        predicted_world=_apply(M, P), fingers_world=Fw, reference_grasp=int(ref), drain_grasp=drain,
        drain_opened_mm=opened, tilt_deg=tilt)


# =========================================================================================== lift
@dataclass(frozen=True)
class LiftCheck:
    """The lift: tcp and object rise (m, the object's centre of mass), its slip relative to the tcp during the
    lift (mm, of the centre of mass), its tilt after the lift from its resting pose (deg), whether the mean of the
    finger centres lies inside the object's outline (carried by its measured motion; reported only: a grasp in
    a concavity holds the part with the mean outside it), how many fingers touch it, and ``held``: the part is
    judged from the contacts and its motion with the gripper: >= 2 fingers touch it and it rose with the
    gripper (>= 80 % of the tcp's rise)."""

    tcp_rise: float
    object_rise: float
    slip_mm: float
    tilt_deg: float
    between_fingers: bool
    fingers_in_contact: int
    held: bool


def _tilt_deg(quaternion) -> float:
    """Angle (deg) between a frame's z axis and the world z axis."""
    x, y, z, w = (float(v) for v in quaternion)
    zz = 1.0 - 2.0 * (x * x + y * y)
    return math.degrees(math.acos(float(np.clip(zz, -1.0, 1.0))))


def tilt_since(state: PerceptionState, quaternion) -> float:
    """The object's tilt (deg) out of the table plane since perception: the angle by which the rotation from
    its resting orientation (state.true_state) to ``quaternion`` (x, y, z, w) turns the table's z axis;
    from upright when the resting orientation is unknown. A yaw about z alone is no tilt."""
    if state.true_state is None:
        return _tilt_deg(quaternion)
    x0, y0, z0, w0 = (float(v) for v in state.true_state[1])
    x1, y1, z1, w1 = (float(v) for v in quaternion)
    # q = q1 * conj(q0): the rotation since perception, in the table frame
    w = w1 * w0 + x1 * x0 + y1 * y0 + z1 * z0
    x = -w1 * x0 + x1 * w0 - y1 * z0 + z1 * y0
    y = -w1 * y0 + x1 * z0 + y1 * w0 - z1 * x0
    z = -w1 * z0 - x1 * y0 + y1 * x0 + z1 * w0
    return _tilt_deg((x, y, z, w))


def lift_object(hw: CellHardware, motion: MotionPlan, state: PerceptionState, config: PickConfig) -> LiftCheck:
    """('lift') Lift by config.lift_height with the fingers still squeezing and check the object came up
    between the fingers (the simulated cell switches the finger friction to lift_friction). Without
    ground truth the object is taken to rise with the tcp while >= 2 fingers touch it."""
    g = hw.gripper
    hw.phase("lift")
    tcp0 = hw.arm.tcp_pose()[0]
    com0 = np.asarray(hw.truth.object_state()[0]) if hw.truth is not None else None
    if config.lift_grip_force != config.closing_force:
        g.move(g.sigma_lower, speed=config.closing_speed, force=config.lift_grip_force)   # grip firmly to lift
        hw.clock.wait(0.2)
    hw.arm.execute(motion.lift, settle_s=0.3)
    hw.phase("hold")
    tcp1 = hw.arm.tcp_pose()[0]
    n_touch = len({c.finger for c in g.contacts()})
    tcp_rise = float(tcp1[2] - tcp0[2])
    if com0 is not None:
        com1, q1 = hw.truth.object_state()
        com1 = np.asarray(com1)
        tilt = tilt_since(state, q1)
        obj_rise = float(com1[2] - com0[2])
        slip = float(np.linalg.norm((com1 - tcp1) - (com0 - tcp0)))
    else:
        tilt, slip = 0.0, 0.0
        obj_rise = tcp_rise if n_touch >= 2 else 0.0
    M = motion_since_perception(hw, state)
    mid = _apply(_inverse(M), np.asarray(g.finger_positions())[:, :2].mean(axis=0)[None])   # perception frame
    between = bool(state.perception.contour.contains(mid)[0])
    held = obj_rise >= 0.8 * tcp_rise and n_touch >= 2
    return LiftCheck(tcp_rise, obj_rise, slip * 1e3, tilt, bool(between), int(n_touch), bool(held))


# =========================================================================================== outcome
def classify(plan: PickPlan, ev: GraspEvaluation, lift: LiftCheck, closing: ClosingLog,
             config: PickConfig) -> tuple[Outcome, str]:
    """The outcome and a one-line reason (see the module doc)."""
    if closing.closed_on_nothing:
        return Outcome.LOST, "the fingers closed to the stroke limit on nothing"
    if not lift.held:
        why = []
        if lift.object_rise < 0.8 * lift.tcp_rise:
            why.append(f"object rose {lift.object_rise * 1e3:.1f} of {lift.tcp_rise * 1e3:.1f} mm")
        if lift.fingers_in_contact < 2:
            why.append(f"{lift.fingers_in_contact} finger(s) in contact")
        return Outcome.LOST, "lift failed: " + ", ".join(why)
    if ev.nearest_grasp not in plan.accepted:
        planned = (f"grasp {plan.grasp_index}" if len(plan.accepted) == 1
                   else f"grasps {sorted(plan.accepted)} of grasp {plan.grasp_index}'s cage")
        return Outcome.GRASPED_OTHER, (f"held in grasp {ev.nearest_grasp} (fingers {ev.nearest_distance_mm:.1f} mm "
                                       f"from it), not the planned {planned}")
    tol = config.sigma_tolerance * 1e3
    if abs(ev.sigma_error_mm) > tol:
        return Outcome.GRASPED_OTHER, (f"held near grasp {plan.grasp_index} but sigma is {ev.sigma_error_mm:+.2f} mm "
                                       f"off sigma_0 (tolerance {tol:.2f} mm)")
    # off the grasp's pose at its sigma: still the predicted grasp when frictionless closing from the measured
    # configuration ends in it (friction stopped the fingers along a nearly flat valley of sigma leading there)
    in_valley = ev.drain_grasp in plan.accepted
    valley = (f"; {ev.position_error_mm:.2f} mm / {ev.angle_error_deg:+.1f} deg off its pose, in its valley "
              f"(closing from the measured configuration ends in grasp {ev.drain_grasp})")
    off = ""
    if ev.position_error_mm > config.position_tolerance * 1e3:
        if not in_valley:
            return Outcome.GRASPED_OTHER, (f"held near grasp {plan.grasp_index} but the gripper is "
                                           f"{ev.position_error_mm:.2f} mm off its pose")
        off = valley
    if abs(ev.angle_error_deg) > ev.angle_tolerance_deg:
        if not in_valley:
            return Outcome.GRASPED_OTHER, (f"held near grasp {plan.grasp_index} but turned "
                                           f"{ev.angle_error_deg:+.1f} deg (tolerance {ev.angle_tolerance_deg:.1f} deg)")
        off = valley
    worst = max(ev.finger_errors_mm)
    return Outcome.GRASPED_PREDICTED, (f"closed into grasp {plan.grasp_index}: sigma {ev.sigma_error_mm:+.2f} mm, "
                                       f"fingers within {worst:.2f} mm of the prediction, lift held{off}")


# =========================================================================================== result
@dataclass(eq=False)
class PickResult:
    """Everything a run produced. ``outcome`` (Outcome) and ``reason`` (one line) always; the rest when
    the run got that far. wall_s / sim_s: wall and simulated seconds; timings: wall seconds per phase;
    images: written files by name. motion: the MotionPlan (tcp yaw and heights used).
    predicted_outcome: planner.target's prediction for the configured
    displacement (None without planner.target). prediction: what it assumed: ``model`` 'displacement' (the
    cage slice at the target's opening for the displacement alone) or 'displacement + envelope' (the bench
    added the vibration's and pushes' displacement envelope, cell.disturbance.caging_outcome, whose details
    it holds). object_poses: the object's true link pose (x, y, theta, z)
    at 'perception', after the 'displacement', after 'closing' and after the 'lift' (simulator truth).
    run: the PipelineRun (stage products, frames). log: the recorded run (cell.recording.RunLog) when
    one was kept; checks: the commissioning checks (cell.commissioning.Check) computed from it."""

    outcome: Outcome
    reason: str
    config: PickConfig
    perception: dict | None = None
    plan: PickPlan | None = None
    closing: ClosingLog | None = None
    evaluation: GraspEvaluation | None = None
    lift: LiftCheck | None = None
    predicted_outcome: str | None = None
    wall_s: float = 0.0
    sim_s: float = 0.0
    timings: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict)
    object_poses: dict = field(default_factory=dict)
    motion: MotionPlan | None = None
    run: Any = field(default=None, repr=False)
    log: Any = field(default=None, repr=False)
    checks: list | None = None
    prediction: dict | None = None

    @property
    def success(self) -> bool:
        return self.outcome == Outcome.GRASPED_PREDICTED

    @property
    def exit_code(self) -> int:
        """0 grasped-predicted, 2 the run could not be set up (perception / plan / ik / error), else 1."""
        if self.success:
            return 0
        return 2 if self.outcome in SETUP_FAILURES else 1

    def to_dict(self, timings: bool = True) -> dict:
        """JSON-ready dict; ``timings=False`` leaves out wall-clock numbers (for reproducibility checks)."""
        d = {"outcome": self.outcome.value, "reason": self.reason, "config": self.config.to_dict(),
             "perception": None, "plan": self.plan.to_dict() if self.plan else None,
             "closing": dataclasses.asdict(self.closing) if self.closing else None,
             "evaluation": self.evaluation.to_dict() if self.evaluation else None,
             "lift": dataclasses.asdict(self.lift) if self.lift else None,
             "predicted_outcome": self.predicted_outcome, "prediction": _jsonable(self.prediction),
             "sim_s": self.sim_s, "images": dict(self.images),
             "object_poses": dict(self.object_poses),
             "motion": None if self.motion is None else {
                 "tcp_xy": (self.motion.x, self.motion.y), "tcp_yaw": self.motion.yaw, "z_hover": self.motion.z_hover,
                 "z_grasp": self.motion.z_grasp, "z_lift": self.motion.z_lift}}
        if self.perception is not None:
            d["perception"] = {k: v for k, v in self.perception.items() if timings or k != "timings_s"}
        if self.checks is not None:
            d["checks"] = [c.to_dict() for c in self.checks]
        if timings:
            d["wall_s"] = self.wall_s
            d["timings"] = dict(self.timings)
        if d["plan"] is not None and not timings:
            d["plan"].pop("wall_s", None)
        return _jsonable(d)

    def summary(self) -> str:
        """A few human-readable lines."""
        out = [f"outcome: {self.outcome.value} ({self.reason})"]
        if self.plan is not None:
            pl = self.plan
            s1 = f"{pl.sigma1 * 1e3:.2f}" if pl.sigma1 is not None else "none"
            out.append(f"plan: grasp {pl.grasp_index} of {len(pl.report.grasps)} ({pl.source}), sigma0 "
                       f"{pl.sigma0 * 1e3:.2f} mm, sigma1 {s1} mm, sigma_t {pl.sigma_t * 1e3:.2f} mm, "
                       f"pose ({pl.pose[0]:.4f}, {pl.pose[1]:.4f}, {math.degrees(pl.pose[2]):.1f} deg)")
        ev = self.evaluation
        if ev is not None:
            fe = ", ".join(f"{v:.2f}" for v in ev.finger_errors_mm)
            ce = ", ".join("-" if not math.isfinite(v) else f"{v:.2f}" for v in ev.contact_errors_mm)
            out.append(f"fingers vs prediction (mm): centres [{fe}], contacts [{ce}]")
            out.append(f"sigma error {ev.sigma_error_mm:+.3f} mm, gripper vs grasp {ev.position_error_mm:.2f} mm / "
                       f"{ev.angle_error_deg:+.2f} deg (tol {ev.angle_tolerance_deg:.1f} deg), nearest grasp "
                       f"{ev.nearest_grasp}")
        if self.lift is not None:
            out.append(f"lift held: {self.lift.held} (object rose {self.lift.object_rise * 1e3:.1f} of "
                       f"{self.lift.tcp_rise * 1e3:.1f} mm, slip {self.lift.slip_mm:.2f} mm, tilt "
                       f"{self.lift.tilt_deg:.1f} deg)")
        if self.predicted_outcome is not None:
            env = (self.prediction or {}).get("envelope")
            if env:
                what = (f"the displacement and the disturbance's envelope (shake {env['shake_lo_mm']:+.2f} .. "
                        f"{env['shake_hi_mm']:+.2f} mm, pushes {env['push_mm']:.2f} mm)")
            else:
                what = "the displacement"
            out.append(f"planner prediction for {what}: {self.predicted_outcome}")
        rt = self.timings.get("physics_s")
        rtf = f", real-time factor {self.timings.get('physics_sim_s', 0.0) / rt:.1f}x" if rt else ""
        out.append(f"wall time {self.wall_s:.2f} s, sim time {self.sim_s:.2f} s{rtf}")
        return "\n".join(out)



# =========================================================================================== run
@dataclass(eq=False)
class PipelineRun:
    """The pipeline's state as it runs (what ``on_stage`` callbacks see): the hardware, the config, and
    each stage's product once it exists; ``poses``: the truth's object pose (x, y, theta, z) at
    'perception', 'displacement' (after the 'planned' hook), 'closing' and 'lift'."""

    hw: CellHardware
    config: PickConfig
    state: PerceptionState | None = None
    plan: PickPlan | None = None
    motion: MotionPlan | None = None
    closing: ClosingLog | None = None
    evaluation: GraspEvaluation | None = None
    lift: LiftCheck | None = None
    predicted: str | None = None
    prediction: dict | None = None
    poses: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


def _predict(plan: PickPlan, displacement) -> str | None:
    """planner.target's predicted outcome for the configured displacement (None if not applicable)."""
    if plan.external is None or not any(displacement):
        return None
    mod = importlib.import_module("planner.target")
    try:
        code = int(mod.predict(plan.external, [list(displacement)])[0])
        return getattr(mod, "OUTCOME_NAMES", {}).get(code, str(code))
    except Exception as exc:  # a prediction is informative only
        log.info("planner.target.predict failed: %s", exc)
        return None


def run_pipeline(hw: CellHardware, config: PickConfig,
                 on_stage: Callable[[str, PipelineRun], None] | None = None,
                 plan_fn: Callable[[PerceptionState, GripperParams, PickConfig], PickPlan] | None = None,
                 raise_errors: bool = False) -> PickResult:
    """Run one pick on ``hw`` (see the module doc). ``on_stage(name, run)`` is called after each stage
    of :data:`STAGES` (a bench applies its displacement after 'planned', renders images after
    'evaluated'; it may replace ``run.state``); time spent in it is not counted in the stage timings.
    ``plan_fn(state, params, config)``: the planning stage (default :func:`plan_pick`; PlanError for no
    target). Never raises for a failed run: faults become outcomes with a one-line reason; with
    ``raise_errors`` an unexpected exception (a bug, a bad configuration) propagates instead of becoming
    the 'error' outcome."""
    t_start = time.perf_counter()
    run = PipelineRun(hw, config)
    timings = run.timings
    outcome, reason = Outcome.ERROR, "run did not finish"
    hook_s = [0.0]

    def phase(name, t0):
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0

    def stage(name):
        if on_stage is not None:
            t0 = time.perf_counter()
            on_stage(name, run)
            hook_s[0] += time.perf_counter() - t0

    def pose(name):
        if hw.truth is not None:
            run.poses[name] = tuple(float(v) for v in hw.truth.object_pose())

    try:
        g = hw.gripper
        for name, f in (("force_limit", config.closing_force), ("lift_force", config.lift_grip_force)):
            if f > g.max_force:
                raise ConfigError(f"{name} {f:g} N exceeds the gripper's maximum {g.max_force:g} N")
        if config.closing_speed > g.max_speed:
            raise ConfigError(f"closing_speed {config.closing_speed:g} m/s exceeds the gripper's maximum "
                              f"{g.max_speed:g} m/s")
        t0 = time.perf_counter()
        hw.phase("perception")
        try:
            run.state = perceive_object(hw, config)
        except PerceptionError as exc:
            raise _Fault(Outcome.PERCEPTION_FAILURE, str(exc)) from None
        pose("perception")
        phase("perception_s", t0)
        stage("perceived")

        t0 = time.perf_counter()
        try:
            run.plan = (plan_fn or plan_pick)(run.state, hw.gripper.params, config)
        except _PlanError as exc:
            raise _Fault(Outcome.PLAN_FAILURE, str(exc)) from None
        run.predicted = _predict(run.plan, config.displacement)
        if run.predicted is not None:
            run.prediction = {"model": "displacement", "displacement": list(config.displacement)}
        phase("planning_s", t0)
        stage("planned")
        pose("displacement")

        t0 = time.perf_counter()
        plan = run.plan
        try:
            run.motion = plan_motion(hw, plan, config, run.state.perception.height,
                                     grasp_height=run.state.perception.outline_height)
        except (IKError, TrajectoryError) as exc:
            raise _Fault(Outcome.IK_FAILURE, f"target ({plan.pose[0]:.3f}, {plan.pose[1]:.3f}) m not reachable: "
                                             f"{exc}") from None
        phase("motion_planning_s", t0)
        stage("motion-planned")

        t0, h0 = time.perf_counter(), hook_s[0]
        sim0 = hw.clock.now()
        approach(hw, run.motion, plan, config)
        run.closing = close_gripper(hw, config)
        pose("closing")
        stage("closed")
        run.evaluation = evaluate_grasp(hw, plan, run.state)
        stage("evaluated")
        run.lift = lift_object(hw, run.motion, run.state, config)
        pose("lift")
        stage("lifted")
        timings["physics_s"] = time.perf_counter() - t0 - (hook_s[0] - h0)
        timings["physics_sim_s"] = hw.clock.now() - sim0
        outcome, reason = classify(plan, run.evaluation, run.lift, run.closing, config)
    except _Fault as f:
        outcome, reason = f.outcome, f.reason
    except ConfigError as exc:
        if raise_errors:
            raise
        outcome, reason = Outcome.ERROR, f"bad configuration: {exc}"
    except Exception as exc:  # a bug or an unforeseen device failure: report it, never raise
        if raise_errors:
            raise
        log.debug("pick run failed", exc_info=True)
        msg = str(exc).splitlines()[0] if str(exc) else ""
        outcome, reason = Outcome.ERROR, f"{type(exc).__name__}: {msg}"
    per = None
    if run.state is not None:
        pr = run.state.perception
        per = {"height": pr.height, "fit_residual": pr.fit_residual, "n_control": pr.contour.n,
               "mode": pr.mode, "noise_sigma": pr.noise_sigma, "timings_s": dict(pr.timings_s),
               # the planned outline: the slab above this height (m above the table; the fingertips' height)
               "outline_height": pr.outline_height if pr.outline_height is not None else config.fingertip_height}
    log.info("pick %s: %s", outcome.value, reason)
    return PickResult(outcome, reason, config, per, run.plan, run.closing, run.evaluation, run.lift, run.predicted,
                      time.perf_counter() - t_start, hw.clock.now(), timings, {}, dict(run.poses), run.motion, run=run,
                      prediction=run.prediction)
