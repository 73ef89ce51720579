"""The planner's predictions for a trial: cached plans per perception, cage-slice and descent
predictions, and the disturbance envelope (cell.sim.disturbance) of vibration and pushes.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from cell.experiments.spec import TrialSpec
from cell.pipeline.contact_walls import fingers_land
from cell.pipeline.shallow_slip import slip_descender, slip_prediction, slip_reason
from cell.sim.disturbance import (
    ENVELOPE_CLEARANCE,
    cell_envelope,
    envelope_outcome_code,
    fit_offsets,
    outline_error_reasons,
    plan_envelope_step,
    shallow_contact_uncertainty,
)

log = logging.getLogger(__name__)

# =========================================================================================== plans (cached)
@dataclass(eq=False)
class Plans:
    """The plans of one perceived scene: the caging PickPlan, each strategy's PickPlan, the direct
    strategy's cage slices, and the prediction maps for the figures."""

    key: str
    caging: Any
    targets: dict
    direct_slices: tuple | None
    maps: dict
    sigma_tolerance: float = 1e-3       # m: the evaluation's |sigma - sigma_0| bound (PickConfig.sigma_tolerance)
    min_contact_wall: float = 3e-3      # m: PickConfig.min_contact_wall (the slip slab's height above the tips)
    perception: Any = None              # the perception planned on (its walls set the fingers' margins)


PLAN_CACHE: OrderedDict[str, Plans | Exception] = OrderedDict()
_PLAN_CACHE_SIZE = 8


def _plan_key(state, cfg, spec: TrialSpec) -> str:
    per = state.perception
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(per.finger_contour.control_points, dtype=float).tobytes())
    h.update(np.float64(per.height).tobytes())
    h.update(repr(getattr(per, "outline_height", None)).encode())   # a mesh part's slab height (None: a prism)
    h.update(repr(cfg.params).encode())
    h.update(json.dumps([cfg.target, cfg.sigma_margin, cfg.sigma_tolerance, cfg.fingertip_height,
                         cfg.outline_height, spec.direct_opening, spec.naive_margin, cfg.min_contact_wall]).encode())
    return h.hexdigest()[:16]


def plan_failure_types():
    from cell.pipeline.plan import PlanError

    return (PlanError,)


def get_plans(state, cfg, spec: TrialSpec) -> Plans:
    """The scene's plans from the per-process cache, computed on a miss (plan_pick is a pure function of
    the perceived contour and these settings, so the cache does not change any result)."""
    key = _plan_key(state, cfg, spec)
    hit = PLAN_CACHE.get(key)
    if hit is not None:
        PLAN_CACHE.move_to_end(key)
        if isinstance(hit, Exception):
            raise hit
        return hit
    try:
        plans = _compute_plans(key, state, cfg, spec)
    except plan_failure_types() as exc:
        _remember(key, exc)
        raise
    _remember(key, plans)
    return plans


def _remember(key, value) -> None:
    PLAN_CACHE[key] = value
    while len(PLAN_CACHE) > _PLAN_CACHE_SIZE:
        PLAN_CACHE.popitem(last=False)


def _compute_plans(key: str, state, cfg, spec: TrialSpec) -> Plans:
    from cell.pipeline.plan import PickPlan, plan_pick
    from planner.target import cage_slice

    caging = plan_pick(state, cfg.params, cfg)
    report, k, g = caging.report, caging.grasp_index, caging.grasp
    contour, gripper = report.contour, report.gripper
    targets = {"caging": caging}
    direct_slices = None

    def clearance(pose, sigma):
        F = gripper.fingers(np.asarray(pose, float), sigma)
        return float(contour.signed_distance(F)[0].min())

    s_dir = g.sigma0 + spec.direct_opening
    if s_dir < gripper.sigma_max:
        pose = tuple(float(v) for v in g.grasp.pose)
        targets["direct"] = PickPlan(k, g, pose, float(s_dir), g.sigma0, g.sigma1, clearance(pose, s_dir),
                                     float("nan"), caging.angle_tolerance, "direct", report, None,
                                     perception=caging.perception)
        s1 = g.sigma1 if g.sigma1 is not None else gripper.sigma_max
        if s_dir < s1:
            coarse = cage_slice(report, k, float(s_dir))
            tol = caging.tolerance if math.isfinite(caging.tolerance) else 0.005
            reach = min(2.5 * tol + 0.002, 0.02)
            h = coarse.steps[0] / 4
            box = ((pose[0] - reach, pose[0] + reach), (pose[1] - reach, pose[1] + reach))
            fine = cage_slice(report, k, float(s_dir), xy_step=h, theta_steps=2 * len(coarse.theta), box=box)
            direct_slices = (coarse, fine)
    s_nv = gripper.sigma_max - spec.naive_margin
    if s_nv > g.sigma0:
        c = tuple(float(v) for v in contour.centroid)
        pose = (c[0], c[1], 0.0)
        targets["naive"] = PickPlan(k, g, pose, float(s_nv), g.sigma0, g.sigma1, clearance(pose, s_nv),
                                    float("nan"), caging.angle_tolerance, "naive", report, None,
                                    perception=caging.perception)
    planned_on = caging.perception if caging.perception is not None else state.perception
    plans = Plans(key, caging, targets, direct_slices, {}, cfg.sigma_tolerance, cfg.min_contact_wall, planned_on)
    plans.maps = _prediction_maps(plans)
    return plans


def _slice_outcomes(drain: np.ndarray, grasp_index: int) -> np.ndarray:
    """CageSlice.drains values -> planner.target outcome codes (same rule as planner.target.predict)."""
    out = np.full(drain.shape, 2, dtype=np.int64)             # ESCAPES (also UNKNOWN)
    out[drain == grasp_index] = 0                             # PREDICTED
    out[(drain >= 0) & (drain != grasp_index)] = 1            # OTHER_GRASP
    out[drain == -3] = 3                                      # a finger inside the object
    return out


def _slices_predict(slices, grasp_index: int, poses) -> np.ndarray:
    coarse, fine = slices
    poses = np.asarray(poses, float).reshape(-1, 3)
    drain = coarse.drains(poses)
    _, ok = fine.cells(poses)
    if ok.any():
        drain[ok] = fine.drains(poses[ok])
    return _slice_outcomes(drain, grasp_index)


def predict_outcome(plans: Plans, strategy: str, d_eff, env=None, outline_error: float = 0.0) -> dict:
    """The planner's predicted outcome for a strategy's target and the effective displacement (module doc);
    ``env``: the disturbance's cell.sim.disturbance.Envelope (None or zero: the displacement alone).

    ``outline_error`` (m): the perceived outline's error bound (:func:`outline_error`). The prediction is
    ``uncertain`` (with ``uncertain_reasons``) when that error can change it: a finger passes within it of
    the perceived outline (``-e < clearance < max(e, the envelope's finger margin)``), or the outcome of the
    displacement (and envelope) grown by a disc of radius e, with the raw finger test, differs."""
    from planner.descent import report_descender
    from planner.target import OUTCOME_NAMES, displaced_gripper_poses, predict

    target = plans.targets[strategy]
    report, k = target.report, target.grasp_index
    contour, gripper = report.contour, report.gripper
    centroid = tuple(float(v) for v in contour.centroid)
    pose = displaced_gripper_poses(target.pose, [d_eff], centroid)[0]
    F = gripper.fingers(pose, target.sigma_t)
    clr_f = contour.signed_distance(F)[0]
    clr = float(clr_f.min())
    # a finger within the prediction's finger margin lands on the part (no margin beside a sloped face:
    # cell.pipeline.contact_walls.finger_margins)
    lands = bool(fingers_land(plans.perception, F, clr_f, ENVELOPE_CLEARANCE, plans.min_contact_wall))
    if lands:
        code_d, label = 3, None
    else:
        res = report_descender(report).run(np.r_[pose, target.sigma_t], {})
        label = int(res.label)
        code_d = 0 if label == k else (1 if label >= 0 else 2)
    s1 = target.sigma1 if target.sigma1 is not None else gripper.sigma_max
    in_cage_level = target.sigma_t < s1
    slice_code = None
    if strategy == "caging" and target.external is not None:
        slice_code = int(predict(target.external, [list(d_eff)])[0])
    elif strategy == "direct" and plans.direct_slices is not None:
        slice_code = int(_slices_predict(plans.direct_slices, k, [pose])[0])
    if slice_code is None:
        code, basis = code_d, "descent"
    elif lands:
        # the slice is a raster (cells of ~0.3 mm): the exact finger-object test, with the prediction's finger
        # margin, decides a finger landing
        code, basis = 3, "cage-slice"
    elif slice_code == 3:
        # the raster's cell touches the part where the exact test finds every finger clear: the descent decides
        code, basis = code_d, "descent"
    else:
        code, basis = slice_code, "cage-slice"
    out = {"predicted": OUTCOME_NAMES[code], "predicted_basis": basis,
           "predicted_slice": None if slice_code is None else OUTCOME_NAMES[slice_code],
           "predicted_descent": OUTCOME_NAMES[code_d], "descent_label": label,
           "guaranteed": bool(basis == "cage-slice" and code == 0 and in_cage_level),
           "target_clearance_mm": clr * 1e3,
           "predicted_nominal": OUTCOME_NAMES[code], "disturbance_model": "none", "envelope": None,
           "predicted_any_direction": None, "success_fraction_any_direction": None}
    c_raw, margin = clr, ENVELOPE_CLEARANCE
    if env is not None and not env.zero:
        ev = _envelope_prediction(plans, strategy, d_eff, env, basis)
        code = ev["code"]
        out.update(predicted=OUTCOME_NAMES[code], disturbance_model="envelope", envelope=ev["envelope"],
                   predicted_any_direction=OUTCOME_NAMES[ev["code_any"]],
                   success_fraction_any_direction=ev["success_fraction"],
                   guaranteed=bool(basis == "cage-slice" and code == 0 and in_cage_level))
        c_raw, margin = ev["envelope"]["min_clearance_mm"] * 1e-3, ENVELOPE_CLEARANCE
    slip = None
    if env is not None and not env.zero and code == 0:
        # a disturbed part may slip past a shallow contact (cell.pipeline.shallow_slip)
        slip = slip_prediction(getattr(plans.caging, "slip_contour", None), target, d_eff, centroid,
                               plans.sigma_tolerance)
        if slip is not None and slip.off:
            code = 1
            out.update(predicted=OUTCOME_NAMES[code], guaranteed=False,
                       disturbance_model=out["disturbance_model"] + " + shallow slip")
    out["shallow_slip"] = None if slip is None else slip.to_dict()
    out.update(_perception_check(plans, strategy, d_eff, env, basis, code, c_raw, margin, outline_error))
    if slip is not None and slip.off:
        out["uncertain"] = True
        out["uncertain_reasons"] = [*out["uncertain_reasons"], slip_reason(slip, plans.min_contact_wall)]
    return out


def _perception_check(plans, strategy, d_eff, env, basis, code, c_raw, margin, eps) -> dict:
    """Whether the perceived outline's error ``eps`` (m) can change the prediction (see predict_outcome; the rule
    is cell.sim.disturbance.outline_error_reasons, a single pick's too), or a shallow contact of the planned
    grasp (PickPlan.shallow) makes a prediction that the closing ends in it uncertain
    (cell.sim.disturbance.shallow_contact_uncertainty)."""
    from cell.sim.disturbance import Envelope

    reasons = []
    if eps > 0:
        grown = Envelope(push=eps) if env is None or env.zero else dataclasses.replace(env, push=env.push + eps)
        code_grown = _envelope_prediction(plans, strategy, d_eff, grown, basis, margin=0.0)["code"]
        reasons = outline_error_reasons(code, c_raw, margin, eps, code_grown)
    reasons += shallow_contact_uncertainty(code, getattr(plans.caging, "shallow", ()))
    return {"uncertain": bool(reasons), "uncertain_reasons": reasons, "outline_error_mm": eps * 1e3}


#: shake axes tried when the axis is unknown (evenly spaced in [0, pi))
_ENVELOPE_DIRECTIONS = 36
# the set test's finger clearance, point budget, lattice step and outcome rule are cell.sim.disturbance's (one
# definition for the experiment and a single pick)


def envelope_step(plans: Plans, strategy: str) -> float:
    """Lattice step (m) of the envelope's set test: half the finest slice cell the strategy's lookups use
    (the caging plan's slices for the descent-based naive strategy)."""
    steps = []
    if strategy == "direct" and plans.direct_slices is not None:
        steps += [s for sl in plans.direct_slices for s in sl.steps[:2]]
    if steps:
        return 0.5 * min(steps)
    ext = plans.caging.external
    return plan_envelope_step(ext) if ext is not None else 1.5e-4


def _envelope_prediction(plans: Plans, strategy: str, d_eff, env, basis: str,
                         margin: float = ENVELOPE_CLEARANCE) -> dict:
    """The outcome for the effective displacement plus the disturbance's envelope (cell.sim.disturbance):
    a set test of the envelope's translations on the strategy's cage slice with the exact finger test (every
    finger ENVELOPE_CLEARANCE clear; ``cage-slice``), or closing descents from the envelope's extreme points
    (``descent``: no cage).

    code: the outcome with the envelope as the disturbance gives it (the shake along its known axis);
    code_any: the outcome when the shake axis is unknown (a disc of the shake's radius plus the pushes:
    PREDICTED only if every axis gives it); success_fraction: the fraction of axes that give PREDICTED;
    axes_disagree: the axes (or, for descents, the extreme points) disagree. ``margin`` (m): the finger
    clearance a point needs to count as clear (ENVELOPE_CLEARANCE; 0: the raw test)."""
    from planner.descent import report_descender
    from planner.target import displaced_gripper_poses, predict

    target = plans.targets[strategy]
    report, k = target.report, target.grasp_index
    contour, gripper = report.contour, report.gripper
    centroid = tuple(float(v) for v in contour.centroid)
    d0 = np.asarray(d_eff, float)
    desc = report_descender(report)

    def displaced(offs):
        D = np.repeat(d0[None, :], len(offs), 0)
        D[:, :2] += offs
        return D

    min_clr = [math.inf]

    def sample_codes(offs, descents=False, record=False):
        """Outcome codes of the displacements d_eff + offs: 3 where a finger comes within
        ENVELOPE_CLEARANCE of the displaced contour (exact signed distance), else the slice lookup, the
        closing descent (``descents``) or, without a slice, 0 (the finger test only)."""
        D = displaced(offs)
        poses = displaced_gripper_poses(target.pose, D, centroid)
        clr = contour.signed_distance(gripper.fingers(poses, target.sigma_t))[0].min(axis=-1)
        if record and len(clr):
            min_clr[0] = min(min_clr[0], float(clr.min()))
        clr = clr - margin
        if basis != "cage-slice" and not descents:
            return np.where(clr <= 0, 3, 0).astype(np.int64)
        if descents:
            codes = np.full(len(D), 3, dtype=np.int64)
            for i in np.flatnonzero(clr > 0):
                lab = int(desc.run(np.r_[poses[i], target.sigma_t], {}, record=False).label)
                codes[i] = 0 if lab == k else (1 if lab >= 0 else 2)
            return codes
        if strategy == "caging":
            sl = predict(target.external, D)
        else:
            sl = _slices_predict(plans.direct_slices, k, poses)
        return np.where(clr <= 0, 3, sl).astype(np.int64)

    h0 = envelope_step(plans, strategy)
    info = env.to_dict()
    if basis == "cage-slice":
        offs, h = fit_offsets(env.offsets, h0)
        code = envelope_outcome_code(sample_codes(offs, record=True))
        n_samples = len(offs)
        if env.shake > 0:
            per_dir = []
            for kd in range(_ENVELOPE_DIRECTIONS):
                a = math.pi * kd / _ENVELOPE_DIRECTIONS
                o, _ = fit_offsets(lambda s, a=a: _set_offsets(a, -env.shake, env.shake, env.push, s), h0)
                per_dir.append(envelope_outcome_code(sample_codes(o)))
            per_dir = np.asarray(per_dir)
        else:                      # pushes only: the envelope is a disc whatever the axis
            per_dir = np.asarray([code])
        frac = float((per_dir == 0).mean())
        code_any = envelope_outcome_code(per_dir)
        axes_disagree = bool(0.0 < frac < 1.0)
    else:
        # no cage: closing descents from the envelope's extreme points (the segment's ends, a ring of 8 on a
        # disc) and the displacement itself; a finger test on the whole envelope's cover
        offs, h = fit_offsets(env.offsets, h0)
        touch = bool((sample_codes(offs, record=True) == 3).any()) if len(offs) else False
        ext_pts = [np.zeros(2)]
        if env.known_direction:
            u = np.array([math.cos(env.direction), math.sin(env.direction)])
            ext_pts += [env.shake_lo * u, env.shake_hi * u]
            if env.push > 0:
                ext_pts += [s * u + env.push * np.array([math.cos(b), math.sin(b)])
                            for s in (env.shake_lo, env.shake_hi) for b in np.linspace(0, 2 * math.pi, 4, endpoint=False)]
        ring = [env.radius * np.array([math.cos(b), math.sin(b)]) for b in np.linspace(0, 2 * math.pi, 8, endpoint=False)]
        if not env.known_direction:
            ext_pts += ring
        codes = sample_codes(np.asarray(ext_pts), descents=True)
        code = 3 if touch else envelope_outcome_code(codes)
        codes_any = np.r_[codes, sample_codes(np.asarray(ring), descents=True)] if env.known_direction else codes
        touch_any = bool((sample_codes(fit_offsets(lambda s: _set_offsets(None, 0.0, 0.0, env.radius, s), h0)[0])
                          == 3).any())
        code_any = 3 if touch_any else envelope_outcome_code(codes_any)
        frac = 0.0 if touch_any else float((codes_any == 0).mean())
        axes_disagree = bool(len(set(codes_any.tolist())) > 1)
        n_samples = len(offs)
    info.update(samples=int(n_samples), step_mm=h * 1e3, min_clearance_mm=min_clr[0] * 1e3,
                clearance_margin_mm=margin * 1e3, axes_disagree=axes_disagree)
    return {"code": int(code), "code_any": int(code_any), "success_fraction": frac, "envelope": info}


def _set_offsets(direction, lo, hi, radius, step):
    from cell.sim.disturbance import set_offsets

    return set_offsets(direction, lo, hi, radius, step)


def disturbance_envelope(cfg, cell):
    """The cell.sim.disturbance.Envelope of the trial's vibration and pushes (None when there are none):
    :func:`cell.sim.disturbance.cell_envelope` (part of the disturbance the experiment applies, like the
    displacement)."""
    return cell_envelope(cfg, cell)


#: the shallow-slip map is evaluated on every _SLIP_STRIDE-th grid cell (each is a closing descent) and filled in
_SLIP_STRIDE = 3


def _slip_map(plans: Plans, disp: np.ndarray, shape, where: np.ndarray) -> np.ndarray | None:
    """(shape) int8: 1 where the caging target, displaced by ``disp`` (rows of the map grid), closes more than the
    sigma tolerance off its grasp on the slip slab (cell.pipeline.shallow_slip): there a disturbed trial is
    predicted ``other-grasp``. Evaluated on a grid _SLIP_STRIDE times coarser, only at cells of ``where`` (bool,
    ``shape``: the predicted region), and repeated; None without a slip slab."""
    cp = plans.caging
    contour = getattr(cp, "slip_contour", None)
    if contour is None:
        return None
    centroid = tuple(float(v) for v in cp.report.contour.centroid)
    n0, n1 = shape
    idx = np.arange(n0 * n1).reshape(shape)[::_SLIP_STRIDE, ::_SLIP_STRIDE]
    coarse = np.zeros(idx.shape, np.int8)
    inside = where[::_SLIP_STRIDE, ::_SLIP_STRIDE]
    desc = slip_descender(contour, cp.report.gripper)
    for (a, b), i in np.ndenumerate(idx):
        if not inside[a, b]:
            continue
        res = slip_prediction(contour, cp, disp[i], centroid, plans.sigma_tolerance, desc)
        coarse[a, b] = 1 if res is not None and res.off else 0
    full = np.repeat(np.repeat(coarse, _SLIP_STRIDE, axis=0), _SLIP_STRIDE, axis=1)
    return full[:n0, :n1].copy()


def _prediction_maps(plans: Plans) -> dict:
    """Predicted outcome codes on a (dx, dy) grid at dtheta = 0 for the caging and direct targets (figures)."""
    from planner.target import displaced_gripper_poses, predict

    cp = plans.caging
    ext = cp.external
    if ext is None:
        return {}
    R = 3.0 * max(ext.tolerance_xy, ext.tolerance, 1e-4)
    g = np.linspace(-R, R, 121)
    DX, DY = np.meshgrid(g, g, indexing="xy")
    disp = np.c_[DX.ravel(), DY.ravel(), np.zeros(DX.size)]
    caging = predict(ext, disp)
    # a finger landing on the part by the predictions' own test (predict_outcome's: the finger margin, none beside
    # a sloped face); elsewhere the slice decides (a raster cell touching the part stays a landing)
    poses = displaced_gripper_poses(ext.pose, disp, ext.centroid)
    F = cp.report.gripper.fingers(poses, np.full(len(poses), ext.sigma_t))              # (N, k, 2)
    clr = cp.report.contour.signed_distance(F.reshape(-1, 2))[0].reshape(F.shape[:2])
    caging[fingers_land(plans.perception, F, clr, ENVELOPE_CLEARANCE, plans.min_contact_wall)] = 3
    maps = {"grid": g, "caging": caging.reshape(DX.shape).astype(np.int8),
            "tolerance": ext.tolerance, "tolerance_xy": ext.tolerance_xy, "tolerance_theta": ext.tolerance_theta,
            "char_length": ext.char_length, "sigma0": cp.sigma0,
            "sigma1": cp.sigma1 if cp.sigma1 is not None else float("nan"), "sigma_t": cp.sigma_t}
    slip = _slip_map(plans, disp, DX.shape, maps["caging"] == 0)
    if slip is not None:
        maps["caging_slip"] = slip
    if plans.direct_slices is not None:
        t = plans.targets["direct"]
        poses = displaced_gripper_poses(t.pose, disp, tuple(t.report.contour.centroid))
        maps["direct"] = _slices_predict(plans.direct_slices, t.grasp_index, poses).reshape(DX.shape).astype(np.int8)
        maps["sigma_direct"] = t.sigma_t
    return maps


