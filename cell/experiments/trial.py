"""One trial: perceive, plan with the trial's strategy, disturb, pick, and the JSON-able record
(:func:`run_trial`), error records and the worker-side entry (:func:`execute`).
"""
from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import os
import time
import traceback
from collections.abc import Callable, Mapping

import numpy as np

from cell.core.util import first_line
from cell.experiments.predict import (
    PLAN_CACHE,
    Plans,
    disturbance_envelope,
    get_plans,
    plan_failure_types,
    predict_outcome,
)
from cell.experiments.spec import (
    OBSERVED_MAP,
    ExperimentError,
    TrialSpec,
    calibration_bias,
    canonical,
    effective_displacement,
    tolerance_metric,
    trial_id,
)
from cell.pipeline.perception import outline_error_bound

log = logging.getLogger(__name__)

__all__ = [
    "run_trial", "observed_class",
]

# =========================================================================================== one trial
def observed_class(outcome: str | None) -> str:
    """An observed cell.pick outcome value mapped onto :data:`OBSERVED_CLASSES`."""
    return OBSERVED_MAP.get(outcome or "", "failure")


def _believed_calibration(cal, calibration_error):
    """The calibration the perception believes: the true one shifted by (tx, ty) (m) and turned by yaw
    (rad) about the vertical (the experiment's calibration error)."""
    tx, ty, yaw = calibration_error
    Rz = np.array([[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    return dataclasses.replace(cal, position=tuple(np.asarray(cal.position) + [tx, ty, 0.0]),
                               rotation=tuple(map(tuple, Rz @ np.asarray(cal.R))))


def _seen_pose(true_pose, calibration_error, camera_xy) -> tuple[float, float, float]:
    """The object pose as a perception with the biased calibration sees it (the true pose through the bias)."""
    x, y, th = true_pose
    seen = calibration_bias(camera_xy, calibration_error)(np.array([[x, y]]))[0]
    return float(seen[0]), float(seen[1]), float(th + calibration_error[2])


class _BelievedCamera:
    """A cell.core.interfaces.Camera: the cell's camera, perceived through the believed (biased) calibration."""

    def __init__(self, camera, calibration):
        self._camera, self._calibration = camera, calibration

    @property
    def calibration(self):
        return self._calibration

    def capture(self):
        return self._camera.capture()


def perceive_trial(cell, calibration_error, camera_xy):
    """Render the true camera, perceive with the believed (biased) calibration. Returns a
    cell.pick.PerceptionState whose ``true_pose`` is the object pose as the perception saw it (the
    true pose through the bias), so that the evaluation's 'motion since perception' includes the bias."""
    from cell.pipeline.plan import perceive_object

    if not any(calibration_error):
        return perceive_object(cell.hardware, cell.config)
    st = perceive_object(cell.hardware, cell.config, calibration=_believed_calibration(cell.calibration,
                                                                                       calibration_error))
    return dataclasses.replace(st, true_pose=_seen_pose(st.true_pose, calibration_error, camera_xy))


def _trial_body(spec: TrialSpec) -> dict:
    """Run one trial through cell.pipeline.run_pipeline on the simulated cell (raises only on a bug or a
    bad spec; cell outcomes are results). The experiment plugs in its planning (the strategy's target
    from the per-process plan cache), its perception bias (a camera seen through the believed
    calibration) and, after planning, its prediction and the displacement."""
    from cell.core.interfaces import CellHardware
    from cell.pipeline.plan import PlanError
    from cell.pipeline.run import run_pipeline
    from cell.sim.cell import apply_displacement, build_cell

    cfg = spec.pick_config()
    camera_xy = cfg.camera_center if cfg.camera_center is not None else _table_centre()
    rec: dict = {"observed": None, "reason": None, "distances": {}, "plan": None, "target": None,
                 "disturbance": {"displacement_spec": list(spec.displacement), "unit": spec.unit,
                                 "calibration_error": list(spec.calibration_error),
                                 "vibration": dict(spec.vibration), "depth_noise": spec.depth_noise},
                 "prediction": None, "plan_key": None}
    t0 = time.perf_counter()
    cell = build_cell(cfg)
    setup_s = time.perf_counter() - t0
    biased = any(spec.calibration_error)
    ctx: dict = {}

    def plan_fn(state, params, config):
        try:
            plans = get_plans(state, cfg, spec)
        except plan_failure_types() as exc:
            raise PlanError(str(exc)) from None
        rec["plan_key"] = plans.key
        rec["plan"] = _plan_summary(plans.caging)
        # the slab planned on: re-perceived at another outline height by plan_pick (every target of the scene
        # carries it), else the stage's own
        planned_on = plans.caging.perception if plans.caging.perception is not None else state.perception
        rec["plan"]["outline_height"] = getattr(planned_on, "outline_height", None)   # m; None: a prism
        target = plans.targets.get(spec.strategy)
        if target is None:
            raise PlanError(f"no {spec.strategy} target (its opening is outside the gripper's stroke)")
        rec["target"] = {"pose": list(target.pose), "sigma_t": target.sigma_t, "clearance": target.clearance,
                         "source": target.source}
        ctx["plans"] = plans
        return target

    def on_stage(name, run):
        if name == "perceived" and biased:
            run.state = dataclasses.replace(run.state, true_pose=_seen_pose(run.state.true_pose,
                                                                            spec.calibration_error, camera_xy))
        elif name == "planned":
            plans = ctx["plans"]
            caging = plans.caging
            # the disturbance: commanded displacement, and what the planner is asked about (effective)
            ext = caging.external
            Lc = ext.char_length if ext is not None else float("nan")
            if spec.unit == "tolerance":
                if ext is None:
                    raise ValueError("displacements in units of the tolerance need planner.target's plan")
                a, b, c = spec.displacement
                d_cmd = (a * ext.tolerance, b * ext.tolerance, c * ext.tolerance / Lc)
            else:
                d_cmd = spec.displacement
            dataclasses.replace(cfg, displacement=d_cmd)          # validates the bounds
            centroid = tuple(float(v) for v in caging.report.contour.centroid)
            d_eff = effective_displacement(centroid, d_cmd, spec.calibration_error, camera_xy)
            dist = rec["disturbance"]
            dist.update(displacement=list(d_cmd), effective_displacement=list(d_eff))
            if ext is not None:
                m = tolerance_metric(d_eff, Lc)
                dist.update(magnitude=m, magnitude_rel=m / ext.tolerance if ext.tolerance > 0 else None,
                            magnitude_cmd=tolerance_metric(d_cmd, Lc))
            t1 = time.perf_counter()
            eps = outline_error_bound(run.state.perception, cell.calibration)
            rec["prediction"] = predict_outcome(plans, spec.strategy, d_eff, disturbance_envelope(cfg, cell),
                                                outline_error=eps)
            run.timings["prediction_s"] = time.perf_counter() - t1
            apply_displacement(cell, centroid, d_cmd)

    try:
        hw = cell.hardware
        if biased:
            hw = CellHardware(_BelievedCamera(cell.camera, _believed_calibration(cell.calibration,
                                                                                spec.calibration_error)),
                              hw.arm, hw.gripper, hw.clock, hw.events, hw.truth)
        result = run_pipeline(hw, cfg, on_stage=on_stage, plan_fn=plan_fn, raise_errors=True)
    finally:
        cell.close()
    timings = {"setup_s": setup_s, **{k: v for k, v in result.timings.items() if k != "physics_sim_s"}}
    rec.update(observed=result.outcome.value, reason=result.reason)
    ev, closing, lift = result.evaluation, result.closing, result.lift
    if ev is not None and closing is not None and result.plan is not None:
        from cell.pipeline.evaluate import closing_outcome

        rec["closed"] = closing_outcome(result.plan, ev, closing, cfg)[0].value
    if ev is not None and closing is not None and lift is not None:
        rec["distances"] = {
            "sigma_final_mm": ev.sigma_final * 1e3, "sigma_error_mm": ev.sigma_error_mm,
            "sigma_tolerance_mm": cfg.sigma_tolerance * 1e3, "position_error_mm": ev.position_error_mm,
            "position_tolerance_mm": cfg.position_tolerance * 1e3, "angle_error_deg": ev.angle_error_deg,
            "angle_tolerance_deg": ev.angle_tolerance_deg, "nearest_grasp": ev.nearest_grasp,
            "nearest_distance_mm": ev.nearest_distance_mm, "finger_errors_mm": list(ev.finger_errors_mm),
            "in_contact": list(ev.in_contact), "object_motion": list(ev.object_motion),
            "closing_start_mm": closing.sigma_start * 1e3, "closed_on_nothing": closing.closed_on_nothing,
            "stalled": closing.stalled, "lift_held": lift.held, "object_rise_mm": lift.object_rise * 1e3,
            "tcp_rise_mm": lift.tcp_rise * 1e3, "slip_mm": lift.slip_mm,
            "fingers_in_contact": lift.fingers_in_contact, "between_fingers": lift.between_fingers,
            "tilt_closed_deg": ev.tilt_deg, "tilt_lifted_deg": lift.tilt_deg}
    return _finish(rec, timings)


def _table_centre():
    from cell.core.config import TABLE_CENTRE

    return TABLE_CENTRE


def _plan_summary(cp) -> dict:
    ext = cp.external
    d = {"grasp_index": cp.grasp_index, "n_grasps": len(cp.report.grasps), "sigma0": cp.sigma0,
         "sigma1": cp.sigma1, "sigma_t": cp.sigma_t, "pose": list(cp.pose), "grasp_pose": list(cp.grasp.grasp.pose),
         "source": cp.source, "tolerance": cp.tolerance}
    if ext is not None:
        d.update(tolerance_xy=ext.tolerance_xy, tolerance_theta=ext.tolerance_theta, char_length=ext.char_length,
                 centroid=list(ext.centroid))
    return d


def _finish(rec: dict, timings: dict) -> dict:
    obs = rec["observed"]
    rec["observed_class"] = observed_class(obs)
    # the prediction is about where the closing ends: compare it with the closing's outcome (before the lift;
    # the observed outcome when the run ended before a closing, e.g. a finger on the object on the way down)
    rec["closed_class"] = observed_class(rec.get("closed") or obs)
    pred = rec["prediction"]["predicted"] if rec.get("prediction") else None
    rec["agree"] = bool(pred is not None and pred == rec["closed_class"])
    rec["agree_final"] = bool(pred is not None and pred == rec["observed_class"])
    rec["_timings"] = timings
    return rec


def run_trial(spec: TrialSpec | Mapping, trial_fn: Callable[[TrialSpec], dict] | None = None) -> dict:
    """Run one trial and return its record (JSON-able; never raises).

    Keys: id, spec, strategy, seed, observed (a cell.pick outcome value or "error"), observed_class
    (:data:`OBSERVED_CLASSES`), reason, distances (the numbers the outcome was decided on: sigma, pose
    and angle errors with their tolerances, lift), disturbance (commanded and effective displacement,
    their magnitudes in m (metric with L_c) and in tolerances, vibration, depth noise, calibration
    error), plan (the caging plan: grasp, sigma_0, sigma_1, sigma_t, tolerances), target (the
    strategy's pose and opening), prediction (predicted, basis, predicted_descent, guaranteed,
    target_clearance_mm), closed (the outcome where the closing ended, judged before the lift:
    cell.pipeline.evaluate.closing_outcome; absent when the run ended before a closing), closed_class, agree
    (the prediction equals closed_class: the caging prediction is about the closing), agree_final (the
    prediction equals observed_class, the lift included), error (None, or "Type: message" when the trial crashed, with
    ``traceback``), timing (wall seconds, per phase, worker pid: the only non-reproducible part).
    ``trial_fn`` replaces the trial body (for tests): it gets the TrialSpec and returns record fields."""
    t0 = time.perf_counter()
    spec_obj = spec if isinstance(spec, TrialSpec) else TrialSpec.from_dict(spec)
    base = {"id": trial_id(spec_obj), "spec": spec_obj.to_dict(), "strategy": spec_obj.strategy,
            "seed": spec_obj.seed}
    try:
        body = (trial_fn or _trial_body)(spec_obj)
        timings = body.pop("_timings", {})
        rec = {**base, **canonical(body), "error": None}
    except Exception as exc:
        timings = {}
        rec = error_record(base, f"{type(exc).__name__}: {first_line(exc, empty='')}",
                            "".join(traceback.format_exception(exc)[-6:]))
    rec["timing"] = {"wall_s": time.perf_counter() - t0, "phases": canonical(timings), "worker": os.getpid()}
    return rec




def error_record(base: Mapping, error: str, tb: str | None = None) -> dict:
    rec = dict(base)
    rec.update(observed="error", observed_class="failure", closed_class="failure", reason=error, distances={},
               disturbance=None, plan=None, target=None, prediction=None, plan_key=None, agree=False,
               agree_final=False, error=error)
    if tb:
        rec["traceback"] = tb
    return rec


def execute_trial(spec_dict: dict, trial_fn_path: str | None = None, have: frozenset = frozenset()) -> tuple[dict, dict]:
    """Worker entry: (record, extras); extras carry the trial's plan's prediction maps (for the figures)
    unless the runner already ``have`` them."""
    try:
        fn = import_callable(trial_fn_path) if trial_fn_path else None
    except Exception as exc:   # an unimportable trial function fails its trials, not the worker
        return crash_record(spec_dict, f"cannot import the trial function {trial_fn_path!r}: {type(exc).__name__}: "
                                 f"{first_line(exc, empty='')}"), {}
    rec = run_trial(spec_dict, fn)
    extras = {}
    key = rec.get("plan_key")
    hit = PLAN_CACHE.get(key) if key else None
    if key not in have and isinstance(hit, Plans) and hit.maps:
        extras["maps"] = {key: hit.maps}
    return rec, extras


def crash_record(spec: Mapping, error: str) -> dict:
    spec_obj = TrialSpec.from_dict(spec)
    base = {"id": trial_id(spec_obj), "spec": spec_obj.to_dict(), "strategy": spec_obj.strategy,
            "seed": spec_obj.seed}
    rec = error_record(base, error)
    rec["timing"] = {"wall_s": None, "phases": {}, "worker": None}
    return rec


def import_callable(path: str) -> Callable:
    mod, _, name = path.partition(":")
    if not name:
        raise ExperimentError(f"trial function must be 'module:function', got {path!r}")
    return getattr(importlib.import_module(mod), name)


