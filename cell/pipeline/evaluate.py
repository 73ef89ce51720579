"""Pipeline stages evaluate, lift and classify: :func:`evaluate_grasp`, :func:`lift_object`, :func:`classify`.
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from cell.core.config import LIFT_RATIO, Fault, Outcome, PickConfig
from cell.core.frames import planar_apply, planar_compose, planar_inverse, planar_rot, pose_xyz_yaw, wrap_angle
from cell.core.interfaces import CellHardware
from cell.core.util import report_jsonable
from cell.pipeline.execute import ClosingLog, MotionPlan
from cell.pipeline.plan import PerceptionState, PickPlan
from planner.grippers import Gripper

log = logging.getLogger(__name__)

__all__ = [
    "GraspEvaluation", "LiftCheck", "evaluate_grasp", "lift_object", "classify", "closing_outcome", "tilt_since",
    "back_mapping",
]

_jsonable = report_jsonable
_Fault = Fault

# 2D rigid motions (x, y, theta) of cell.core.frames, by their short names here
_rot, _apply, _inverse, _compose, _wrap = planar_rot, planar_apply, planar_inverse, planar_compose, wrap_angle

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
    pose relative to the object, sigma_final, moved by drain_opened_mm until every finger clears the perceived
    outline) ends: a grasp index, -1 outside, -2 unknown. A grasp held off its pose or its sigma_0 but in the
    valley of sigma that drains into the predicted grasp (friction stopped the fingers on a nearly flat slope)
    is that grasp.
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


#: how far (m, configuration metric (x, y, L_c theta, sigma)) the measured configuration may be moved to clear
#: the perceived outline before the drain's descent: the perception's error, not a different grasp
DRAIN_MAX_MOVE = 2e-3
#: the clearance (m) every finger keeps at the configuration the drain's descent starts from
DRAIN_MARGIN = 2e-5


def _drain_of(report, pose, sigma: float) -> tuple[int, float]:
    """Where the planner's closing descent from the measured final configuration ends: the grasp index (or
    OUTSIDE -1 / UNKNOWN -2), and how far (mm) the configuration was moved first so that every finger is clear
    of the perceived outline (measured contacts sit a hair inside it: the perception's error). The move: the
    opening raised in 0.25 mm steps (at most 2 mm); when that clears nothing (a parallel jaw's finger pair does
    not move with sigma), the nearest free configuration (:func:`_nearest_free`), at most DRAIN_MAX_MOVE away."""
    from planner.cage_slice import characteristic_length
    from planner.descent import UNKNOWN, report_descender
    desc = report_descender(report)
    for k in range(9):
        q = np.array([pose[0], pose[1], pose[2], sigma + 2.5e-4 * k])
        gaps, _ = desc.signed_gaps(q)
        if np.all(gaps > 0):
            return int(desc.run(q, {}, record=False).label), 0.25 * k
    q, moved = _nearest_free(lambda q: desc.signed_gaps(q)[0], np.array([pose[0], pose[1], pose[2], sigma]),
                             characteristic_length(report.contour))
    if q is None:
        return int(UNKNOWN), float("nan")
    return int(desc.run(q, {}, record=False).label), moved * 1e3


def _nearest_free(gaps, q0: np.ndarray, char_length: float) -> tuple[np.ndarray | None, float]:
    """The configuration nearest to ``q0`` (x, y, theta, sigma; metric (x, y, L_c theta, sigma), m, L_c =
    ``char_length``) at which every finger's gap (``gaps(q)``: the descent's exact signed distances, m) is
    positive, DRAIN_MARGIN sought (SLSQP), and its distance (m); (None, nan) when the answer leaves a finger
    inside or lies farther than DRAIN_MAX_MOVE."""
    from scipy.optimize import minimize
    w = np.array([1.0, 1.0, char_length, 1.0])
    res = minimize(lambda dq: float(dq @ dq), np.zeros(4), jac=lambda dq: 2 * dq, method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda dq: gaps(q0 + dq / w) - DRAIN_MARGIN}],
                   options={"ftol": 1e-16, "maxiter": 60})
    q, moved = q0 + res.x / w, float(np.linalg.norm(res.x))
    if not np.all(gaps(q) > 0) or moved > DRAIN_MAX_MOVE:
        return None, float("nan")
    return q, moved


def back_mapping(hw: CellHardware, state: PerceptionState):
    """For a 3-D part (perception mode 'slab') with ground truth: the map of world points (n, 3) to where they
    were relative to the part at perception, as table-plane points (n, 2) in the perception frame, by the
    part's full rigid motion (a part that tilted carries the outline at the fingers' height sideways, which
    its planar pose does not show). None for a prism or without ground truth (the planar motion is used)."""
    if hw.truth is None or state.true_state is None or getattr(state.perception, "mode", None) != "slab":
        return None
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
    back = back_mapping(hw, state)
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
    since = Rotation.from_quat(quaternion) * Rotation.from_quat(state.true_state[1]).inv()   # table frame
    return _tilt_deg(since.as_quat())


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
    held = obj_rise >= LIFT_RATIO * tcp_rise and n_touch >= 2
    return LiftCheck(tcp_rise, obj_rise, slip * 1e3, tilt, bool(between), int(n_touch), bool(held))


# =========================================================================================== outcome
def classify(plan: PickPlan, ev: GraspEvaluation, lift: LiftCheck, closing: ClosingLog,
             config: PickConfig) -> tuple[Outcome, str]:
    """The outcome and a one-line reason (see the module doc): the lift first, then where the closing ended
    (:func:`closing_outcome`)."""
    if closing.closed_on_nothing:
        return Outcome.LOST, "the fingers closed to the stroke limit on nothing"
    if not lift.held:
        why = []
        if lift.object_rise < LIFT_RATIO * lift.tcp_rise:
            why.append(f"object rose {lift.object_rise * 1e3:.1f} of {lift.tcp_rise * 1e3:.1f} mm")
        if lift.fingers_in_contact < 2:
            why.append(f"{lift.fingers_in_contact} finger(s) in contact")
        return Outcome.LOST, "lift failed: " + ", ".join(why)
    return closing_outcome(plan, ev, closing, config, lift_held=True)


#: a tilt (deg) out of the resting pose beyond which a reason for another grasp says the closing tipped the part
TIPPED_DEG = 15.0


def closing_outcome(plan: PickPlan, ev: GraspEvaluation, closing: ClosingLog, config: PickConfig,
                    lift_held: bool = False) -> tuple[Outcome, str]:
    """:func:`_closing_outcome`, and for another grasp, whether the closing tipped the part (beyond TIPPED_DEG out
    of its resting pose: a 3-D part the fingers tipped over is held, if at all, in no planar grasp)."""
    out, reason = _closing_outcome(plan, ev, closing, config, lift_held)
    if out is Outcome.GRASPED_OTHER and ev.tilt_deg > TIPPED_DEG:
        reason += f"; the closing tipped the part {ev.tilt_deg:.0f} deg out of its resting pose"
    return out, reason


def _closing_outcome(plan: PickPlan, ev: GraspEvaluation, closing: ClosingLog, config: PickConfig,
                     lift_held: bool) -> tuple[Outcome, str]:
    """Where the closing ended, judged before the lift (what a caging prediction is about): LOST when the
    fingers closed on nothing (the part escaped), GRASPED_OTHER off the planned grasp (another grasp, sigma
    beyond its tolerance unless the part sits on the grasp's own contacts (:func:`same_contacts`) or the
    fingers stopped above sigma_0 in the grasp's valley, or pose beyond the tolerances outside its valley),
    else GRASPED_PREDICTED. The valley: frictionless closing from the measured configuration
    (:attr:`GraspEvaluation.drain_grasp`) ends in an accepted grasp. ``lift_held``: the reason
    adds that the lift held (:func:`classify`)."""
    if closing.closed_on_nothing:
        return Outcome.LOST, "the fingers closed to the stroke limit on nothing"
    if ev.nearest_grasp not in plan.accepted:
        planned = (f"grasp {plan.grasp_index}" if len(plan.accepted) == 1
                   else f"grasps {sorted(plan.accepted)} of grasp {plan.grasp_index}'s cage")
        return Outcome.GRASPED_OTHER, (f"held in grasp {ev.nearest_grasp} (fingers {ev.nearest_distance_mm:.1f} mm "
                                       f"from it), not the planned {planned}")
    # off the grasp's sigma_0 or pose: still the predicted grasp when frictionless closing from the measured
    # configuration ends in it (friction stopped the fingers along a nearly flat valley of sigma leading there)
    in_valley = ev.drain_grasp in plan.accepted
    valley = (f"; {ev.position_error_mm:.2f} mm / {ev.angle_error_deg:+.1f} deg / sigma {ev.sigma_error_mm:+.2f} mm "
              f"off its pose, in its valley (closing from the measured configuration ends in grasp {ev.drain_grasp})")
    tol = config.sigma_tolerance * 1e3
    same = ""
    off = ""
    if abs(ev.sigma_error_mm) > tol:
        worst_contact = same_contacts(ev, tol)
        if worst_contact is not None:
            same = (f"; sigma {ev.sigma_error_mm:+.2f} mm off, but every predicted contact holds within "
                    f"{worst_contact:.2f} mm (sigma is ill-conditioned at this grasp)")
        elif in_valley and ev.sigma_error_mm > 0:    # friction stopped it above sigma_0 on the grasp's valley
            off = valley
        else:
            return Outcome.GRASPED_OTHER, (f"held near grasp {plan.grasp_index} but sigma is "
                                           f"{ev.sigma_error_mm:+.2f} mm off sigma_0 (tolerance {tol:.2f} mm)")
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
    held = ", lift held" if lift_held else ""
    return Outcome.GRASPED_PREDICTED, (f"closed into grasp {plan.grasp_index}: sigma {ev.sigma_error_mm:+.2f} mm, "
                                       f"fingers within {worst:.2f} mm of the prediction{held}{off}{same}")


def same_contacts(ev: GraspEvaluation, tol_mm: float) -> float | None:
    """The largest contact error (mm) when the closing holds the part on the predicted grasp's own contacts:
    every finger that touches at the prediction touches, within ``tol_mm`` of its predicted contact point on
    the part, and no other finger touches; else None. A grasp is its contacts on the part: where sigma is
    ill-conditioned (the parallel jaw's pinch between a finger and the thumb nearly on the fingers' line, whose
    sigma moves several mm for a fraction of a mm along the part), sigma misses its tolerance while the part
    sits in the same grasp; where it is well-conditioned a sigma error beyond the tolerance moves a contact by
    about as much, and this does not hold."""
    exp, touch, err = ev.expected_contacts, ev.in_contact, ev.contact_errors_mm
    if sum(exp) < 2 or any(t and not e for t, e in zip(touch, exp)):
        return None
    errs = [float(c) for c, e in zip(err, exp) if e]
    if not all(t for t, e in zip(touch, exp) if e) or not all(math.isfinite(c) and c <= tol_mm for c in errs):
        return None
    return max(errs)


