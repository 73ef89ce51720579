"""The pipeline as one call: :class:`PickResult`, :func:`run_pipeline` (the stages in order, with the
``on_stage`` hooks).
"""
from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cell.core.config import PREDICTION_FINGER_MARGIN, SETUP_FAILURES, ConfigError, Fault, Outcome, PickConfig
from cell.core.frames import planar_apply, planar_compose, planar_inverse, planar_rot, wrap_angle
from cell.core.gripper_params import GripperParams
from cell.core.interfaces import CellHardware
from cell.core.util import report_jsonable
from cell.pipeline.contact_walls import fingers_land
from cell.pipeline.evaluate import GraspEvaluation, LiftCheck, classify, evaluate_grasp, lift_object
from cell.pipeline.execute import ClosingLog, MotionPlan, approach, close_gripper, plan_motion
from cell.pipeline.motion import IKError, TrajectoryError
from cell.pipeline.perception import PerceptionError
from cell.pipeline.plan import PerceptionState, PickPlan, PlanError, perceive_object, plan_pick
from planner.descent import report_descender

log = logging.getLogger(__name__)

__all__ = [
    "PickResult", "run_pipeline", "PipelineRun",
]

_jsonable = report_jsonable
_Fault = Fault

# 2D rigid motions (x, y, theta) of cell.core.frames, by their short names here
_rot, _apply, _inverse, _compose, _wrap = planar_rot, planar_apply, planar_inverse, planar_compose, wrap_angle

# =========================================================================================== result
@dataclass(eq=False)
class PickResult:
    """Everything a run produced. ``outcome`` (Outcome) and ``reason`` (one line) always; the rest when
    the run got that far. wall_s / sim_s: wall and simulated seconds; timings: wall seconds per phase;
    images: written files by name. motion: the MotionPlan (tcp yaw and heights used).
    predicted_outcome: planner.target's prediction for the configured
    displacement (None without planner.target). prediction: what it assumed: ``model`` 'displacement' (the
    cage slice at the target's opening for the displacement alone) or 'displacement + envelope' (the bench
    added the vibration's and pushes' displacement envelope, cell.sim.disturbance.caging_outcome, whose
    details it holds); a simulated pick adds ``uncertain``, ``uncertain_reasons`` and ``outline_error_mm``
    (cell.sim.disturbance.caging_certainty: whether the perceived outline's error bound can change it).
    object_poses: the object's true link pose (x, y, theta, z)
    at 'perception', after the 'displacement', after 'closing' and after the 'lift' (simulator truth).
    run: the PipelineRun (stage products, frames). log: the recorded run (cell.bench.recording.RunLog) when
    one was kept; checks: the commissioning checks (cell.bench.commissioning.Check) computed from it."""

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
            if pl.outline_heights:
                used = (pl.perception.outline_height if pl.perception is not None else pl.outline_heights[0]) * 1e3
                tried = ", ".join(f"{h * 1e3:.1f}" for h in pl.outline_heights)
                out.append(f"outline height {used:.1f} mm (tried {tried} mm for contacts on walls)")
            if pl.shallow:
                out.append("shallow contacts: " + "; ".join(pl.shallow))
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
            unc = (self.prediction or {}).get("uncertain_reasons") or []
            note = f" (uncertain: {'; '.join(unc)})" if unc else ""
            out.append(f"planner prediction for {what}: {self.predicted_outcome}{note}")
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


def _predict(plan: PickPlan, displacement, per, config: PickConfig) -> str | None:
    """planner.target's predicted outcome for the configured displacement (None if not applicable): the cage
    slice, with the exact finger test (PREDICTION_FINGER_MARGIN, none beside a sloped face of the perception
    ``per`` planned on: cell.pipeline.contact_walls.finger_margins) deciding a finger landing on the part."""
    if plan.external is None or not any(displacement):
        return None
    mod = importlib.import_module("planner.target")
    try:
        ext = plan.external
        code = int(mod.predict(ext, [list(displacement)])[0])
        pose = mod.displaced_gripper_poses(ext.pose, [list(displacement)], ext.centroid)[0]
        F = plan.report.gripper.fingers(pose, ext.sigma_t)
        clr = plan.report.contour.signed_distance(F)[0]
        if fingers_land(per, F, clr, PREDICTION_FINGER_MARGIN, config.min_contact_wall):
            code = 3                                            # FINGER_ON_OBJECT
        elif code == 3:     # the slice's raster cell touches the part where the exact test finds the fingers clear
            res = report_descender(plan.report).run(np.r_[pose, ext.sigma_t], {}, record=False)
            code = 0 if int(res.label) in plan.accepted else (1 if res.label >= 0 else 2)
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
        except PlanError as exc:
            raise _Fault(Outcome.PLAN_FAILURE, str(exc)) from None
        if run.plan.perception is not None:     # planned on the slab re-perceived at another outline height
            run.state = dataclasses.replace(run.state, perception=run.plan.perception)
        run.predicted = _predict(run.plan, config.displacement, run.state.perception, config)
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
