"""The simulated pick cell (PyBullet) and ``run_pick``: one pick, end to end.

The pick pipeline itself (perceive -> plan -> motion -> approach -> close -> evaluate -> lift ->
classify) lives in :mod:`cell.pipeline` and drives the cell only through the hardware-shaped
interfaces of :mod:`cell.core.interfaces`. This module is the PyBullet side: :class:`Cell` builds the cell
from a PickConfig (its CellLayout: robot base, table, camera mount, camera calibration; the object to
pick and further objects), implements the interfaces (:class:`SimCamera`, :class:`SimArm`,
:class:`SimGripperDevice`, :class:`SimClock`, :class:`SimTruth`), runs the disturbances (displacement
after planning, table shake and pushes during descent and closing), watches physics sanity and
robot-object contact, records the run's telemetry (cell.bench.recording) and writes the report images.

Entry point: ``run_pick(PickConfig(...), keep_log=False) -> PickResult`` (never raises for a failed run).
With ``keep_log`` (or ``config.record``) the result carries the recorded run (``result.log``, a
cell.bench.recording.RunLog) and the commissioning checks computed from it (``result.checks``).

Frames and units: metres, radians, seconds; the world is the table frame (z up, table top z = 0).

Physics set-up (measured on this stack): collision margin 1e-4 m on the object, fingers
and table; finger contacts frictionless by default (lateral, spinning and rolling friction 0). PyBullet
multiplies the two bodies' friction coefficients, so the object's own coefficient is 1 and
``finger_friction`` / ``table_friction`` are the contact coefficients. The caging theory is planar:
a frictionless finger cannot lift a vertical-walled prism, so for the lift the finger pads get
``lift_friction`` (default 1.0; None keeps the closing friction, and then the lift fails).

Outcomes (:class:`Outcome`):

* ``grasped-predicted``: after closing, the configuration belongs to the planned immobilizing grasp
  (nearest grasp of the report, relabelled copies included), sigma within ``sigma_tolerance`` of its
  sigma_0, the gripper pose relative to the object within ``position_tolerance`` and the grasp's angle
  tolerance (scaled to how steeply sigma rises with rotation there), and the lift held.
* ``grasped-other``: the lift held but the configuration is another grasp or off the prediction.
* ``lost``: the lift did not hold (or the fingers closed on nothing).
* ``finger-on-object``: the robot touched the object before closing (a finger landed on it).
* ``ik-failure``: a target pose cannot be reached (IK or trajectory limits).
* ``physics-failure``: the object was launched (speed, spin or height beyond sane bounds) or fell through.
* ``perception-failure``: the camera does not show the object fully in view (or several objects and no
  ``pick_near``), or the fit failed.
* ``plan-failure``: the planner found no usable grasp / target (object too large, no grasp, too tall).
* ``error``: an unexpected exception (a bug): its type and message.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from cell.core.camera import CameraCalibration
from cell.core.config import TABLE_TOP_Z, Fault, Outcome, PickConfig
from cell.core.frames import planar_apply as _apply
from cell.core.interfaces import PHASES
from cell.core.util import report_jsonable
from cell.pipeline.evaluate import GraspEvaluation, motion_since_perception
from cell.pipeline.perception import outline_error_bound
from cell.pipeline.plan import PerceptionState, PickPlan
from cell.pipeline.run import PickResult, PipelineRun, run_pipeline
from cell.pipeline.shallow_slip import slip_prediction, slip_reason
from cell.sim.cell import Cell, apply_displacement, build_cell
from cell.sim.devices import CONTACT_CHANNELS
from cell.sim.disturbance import caging_certainty, caging_outcome, cell_envelope
from cell.sim.render import render
from planner.target import OUTCOME_NAMES

log = logging.getLogger(__name__)

__all__ = [
    "run_pick",
]

_Fault = Fault

# =========================================================================================== images
def _write_images(cfg: PickConfig, cell: Cell | None, state: PerceptionState | None, plan: PickPlan | None,
                  grasp_rgb, images: dict, outcome_text: str) -> None:
    """camera.png, grasp.png, final.png and run.gif (whatever the run got far enough to produce)."""
    from cell.sim import render as rd

    out = Path(cfg.images_dir)
    out.mkdir(parents=True, exist_ok=True)
    if state is not None:
        cal, per = cell.calibration, state.perception
        z = rd.overlay_height(per, TABLE_TOP_Z)     # the outline's own height (a 3-D part's slab: the fingertips)
        _, pts = per.contour.sample(24)
        img, zc = rd.zoom(state.frame.rgb, cal, pts, z)
        rd.draw_outline(img, zc, pts, z, rd.GREEN, 2)
        legend = [("camera image, fitted contour", rd.GREEN)]
        if plan is not None:
            rho = cell.params.finger_radius
            rd.draw_discs(img, zc, plan.target_fingers(), z, rho, rd.BLUE, 2,
                          labels=[str(k + 1) for k in range(plan.report.gripper.n_fingers)])
            rd.draw_discs(img, zc, plan.predicted_fingers(), z, rho, rd.RED, 1)
            legend += [(f"target fingers, sigma_t {plan.sigma_t * 1e3:.1f} mm", rd.BLUE),
                       (f"predicted grasp, sigma_0 {plan.sigma0 * 1e3:.1f} mm", rd.RED)]
        rd.draw_legend(img, legend)
        images["camera"] = str(rd.save_png(out / "camera.png", img))
    elif cell is not None and cell.last_frame is not None:   # perception failed: the raw image shows why
        img = cell.last_frame.rgb.copy()
        rd.draw_legend(img, [("camera image (perception failed)", rd.WHITE)])
        images["camera"] = str(rd.save_png(out / "camera.png", img))
    if grasp_rgb is not None:
        images["grasp"] = str(rd.save_png(out / "grasp.png", grasp_rgb))
    if cell is not None and cell.recorder is not None:
        final = rd.render(cell.sim, cell.recorder.calib).rgb.copy()    # the run's framing: the lifted part
        rd.draw_legend(final, [(f"final state: {outcome_text}", rd.WHITE)])
        images["final"] = str(rd.save_png(out / "final.png", final))
        if cell.recorder.frames:
            images["gif"] = str(rd.save_gif(out / "run.gif", cell.recorder.frames, cfg.gif_fps))


def _grasp_image(cell: Cell, state: PerceptionState, plan: PickPlan, ev: GraspEvaluation) -> np.ndarray:
    from cell.sim import render as rd

    img = render(cell.sim, cell.recorder_hi).rgb.copy()
    z = rd.overlay_height(state.perception, TABLE_TOP_Z)
    rho = cell.params.finger_radius
    rd.draw_discs(img, cell.recorder_hi, ev.predicted_world, z, rho, rd.RED, 2)
    M = motion_since_perception(cell.hardware, state)
    _, pts = state.perception.contour.sample(24)
    rd.draw_outline(img, cell.recorder_hi, _apply(M, pts), z, rd.GREEN, 1)
    worst = max(ev.finger_errors_mm)
    rd.draw_legend(img, [(f"after closing: sigma {ev.sigma_error_mm:+.2f} mm vs sigma_0", rd.WHITE),
                         (f"predicted fingers (at the outline height), max error {worst:.2f} mm", rd.RED),
                         ("perceived contour carried with the object", rd.GREEN)])
    return img


# =========================================================================================== recording
def _run_log(cell: Cell, result: PickResult):
    """The recorded run (cell.bench.recording.RunLog) of a finished pick."""
    from cell.bench.recording import RunLog
    from cell.core.gripper_params import ARM_JOINTS

    lim = cell.arm.limits
    meta = {
        "config": result.config.to_dict(), "seed": result.config.seed, "outcome": result.outcome.value,
        "reason": result.reason, "plan": result.plan.to_dict() if result.plan is not None else None,
        "evaluation": result.evaluation.to_dict() if result.evaluation is not None else None,
        "lift": report_jsonable(vars(result.lift)) if result.lift is not None else None,
        "closing": report_jsonable(vars(result.closing)) if result.closing is not None else None,
        "motion": result.to_dict(timings=False)["motion"], "predicted_outcome": result.predicted_outcome,
        "dt": cell.sim.time_step, "phases": list(PHASES), "contact_names": list(CONTACT_CHANNELS),
        "joint_names": list(ARM_JOINTS), "object_poses": report_jsonable(result.object_poses),
        "limits": {"lower": cell.robot.lower.tolist(), "upper": cell.robot.upper.tolist(),
                   "velocity": lim.velocity.tolist(), "acceleration": lim.acceleration.tolist(),
                   "jerk": lim.jerk.tolist()},
    }
    frames = {}
    st = result.run.state if result.run is not None else None
    cal = report_jsonable(_calibration_dict(cell.calibration))
    for name, frame in (("perception", st.frame if st is not None else cell.last_frame),
                        ("closed", getattr(cell, "closed_frame", None))):
        if frame is not None:
            frames[name] = {"rgb": np.asarray(frame.rgb, dtype=np.uint8),
                            "depth": np.asarray(frame.depth_m, dtype=np.float32), "calibration": cal}
    return RunLog(meta, cell.telemetry.arrays(), frames)


def _calibration_dict(cal: CameraCalibration) -> dict:
    import dataclasses

    return dataclasses.asdict(cal)


# =========================================================================================== run
def _predict_with_disturbance(cell: Cell, config: PickConfig, run: PipelineRun) -> None:
    """The planner's prediction for the displacement plus the vibration's and pushes' displacement envelope
    (cell.sim.disturbance.cell_envelope), replacing the displacement-only one on ``run``."""
    env = cell_envelope(config, cell)
    report = run.plan.report
    res = caging_outcome(run.plan.external, report.contour, report.gripper, config.displacement, env)
    run.predicted = res["outcome"]
    run.prediction = {"model": "displacement + envelope", "displacement": list(config.displacement), **res}
    slip = None
    if res["code"] == 0:    # a disturbed part may slip past a shallow contact (cell.pipeline.shallow_slip)
        slip = slip_prediction(run.plan.slip_contour, run.plan, config.displacement, report.contour.centroid,
                               config.sigma_tolerance)
    run.prediction["shallow_slip"] = None if slip is None else slip.to_dict()
    if slip is not None and slip.off:
        run.predicted = OUTCOME_NAMES[1]
        run.prediction.update(model="displacement + envelope + shallow slip", outcome=run.predicted,
                              slip_reason=slip_reason(slip, config.min_contact_wall))


def _prediction_certainty(cell: Cell, config: PickConfig, run: PipelineRun) -> None:
    """Whether the perceived outline's error bound (cell.pipeline.perception.outline_error_bound) can change
    the prediction on ``run`` (cell.sim.disturbance.caging_certainty): added to ``run.prediction``."""
    report = run.plan.report
    error = outline_error_bound(run.state.perception, cell.calibration)
    env = cell_envelope(config, cell)
    run.prediction = {**(run.prediction or {}), **caging_certainty(run.plan.external, report.contour, report.gripper,
                                                                    config.displacement, env, error, run.prediction,
                                                                    shallow=run.plan.shallow)}
    if run.prediction.get("slip_reason"):  # the shallow-slip model changed the slice's answer (code 0, judged above)
        run.prediction.update(code=1, uncertain=True,
                              uncertain_reasons=[*run.prediction["uncertain_reasons"], run.prediction["slip_reason"]])


def run_pick(config: PickConfig, keep_log: bool = False) -> PickResult:
    """Run one pick in the simulated cell (see the module doc). Never raises for a failed run: faults
    become outcomes. ``keep_log`` (or ``config.record``, a path the log is written to) records the run's
    telemetry: ``result.log`` (cell.bench.recording.RunLog) and ``result.checks`` (cell.bench.commissioning)."""
    t_start = time.perf_counter()
    timings: dict = {}
    cell = None
    images: dict = {}
    grasp_rgb = [None]
    record = keep_log or config.record is not None
    result = None
    try:
        t0 = time.perf_counter()
        cell = build_cell(config, record=record)
        if config.images_dir is not None:
            from cell.sim.render import FrameRecorder, run_camera, viewing_camera

            ctr = config.object_pose[:2]
            # the GIF (and the final state) keep the part in view through the lift; grasp.png looks at the fingers
            cell.recorder = FrameRecorder(cell.sim, run_camera(ctr, lift=config.lift_height), config.gif_fps)
            cell.recorder_hi = viewing_camera(ctr, 640, 480)
        timings["setup_s"] = time.perf_counter() - t0

        def on_stage(name: str, run: PipelineRun) -> None:
            if name == "planned":
                if config.vibration.active and run.plan.external is not None:
                    _predict_with_disturbance(cell, config, run)
                if run.predicted is not None and run.plan.external is not None:
                    _prediction_certainty(cell, config, run)
                apply_displacement(cell, run.plan.report.contour.centroid, config.displacement)
            elif name == "closed" and record:      # the second decision point: the grasp is judged here
                cell.closed_frame = render(cell.sim, cell.calibration)
            elif name == "evaluated" and config.images_dir is not None:
                grasp_rgb[0] = _grasp_image(cell, run.state, run.plan, run.evaluation)

        result = run_pipeline(cell.hardware, config, on_stage)
    except Exception as exc:  # the cell could not be built: report it, never raise
        log.debug("cell set-up failed", exc_info=True)
        msg = str(exc).splitlines()[0] if str(exc) else ""
        oc = exc.outcome if isinstance(exc, Fault) else Outcome.ERROR
        why = exc.reason if isinstance(exc, Fault) else f"{type(exc).__name__}: {msg}"
        result = PickResult(oc, why, config)
    try:
        result.timings = {**timings, **result.timings}
        if cell is not None and cell.recorder is not None and "physics_s" in result.timings:
            result.timings["physics_s"] -= cell.recorder.render_s
        if cell is not None and record and cell.telemetry is not None:
            try:
                result.log = _run_log(cell, result)
                from cell.bench.commissioning import run_checks

                result.checks = run_checks(result.log, result.log.meta["limits"])
                result.log.meta["checks"] = [c.to_dict() for c in result.checks]
                if config.record is not None:
                    result.log.save(config.record)
            except Exception as exc:
                log.warning("could not record the run: %s", exc)
        if config.images_dir is not None:
            t0 = time.perf_counter()
            try:
                st = result.run.state if result.run is not None else None
                _write_images(config, cell, st, result.plan, grasp_rgb[0], images, result.outcome.value)
            except Exception as exc:
                log.warning("could not write the report images: %s", exc)
            result.timings["images_s"] = time.perf_counter() - t0
    finally:
        if cell is not None:
            result.sim_s = cell.sim.time
            cell.close()
    result.images = images
    result.wall_s = time.perf_counter() - t_start
    return result
