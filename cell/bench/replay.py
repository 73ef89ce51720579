"""Replaying a recorded run (cell.bench.recording.RunLog).

* :func:`replan`: feed the run's recorded camera frame back through the pipeline's perception and
  planner (a :class:`ReplayCamera` in place of the camera; no simulator, no PyBullet) and return the
  plan; :func:`plan_departures` lists where it departs from the plan the run recorded. A change in
  perception or planner code that would change what the cell does shows up here, from the log alone.
* :func:`playback_gif`: a kinematic playback of the run: the arm at its measured joints, the fingers at
  the measured sigma and the object at its recorded pose, rendered from a viewing camera into a GIF
  (uses PyBullet for rendering only, imported inside the function).

Units: m, rad, s; the table frame.
"""
from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from cell.bench.recording import RunLog, RunLogError
from cell.core.camera import CameraCalibration, Frame
from cell.core.config import PickConfig

__all__ = ["ReplayCamera", "replan", "plan_departures", "playback_gif"]

log = logging.getLogger(__name__)


class ReplayCamera:
    """A cell.core.interfaces.Camera serving a recorded frame (rgb, depth) with its calibration."""

    def __init__(self, frame: dict):
        cal = dict(frame["calibration"])
        cal["position"] = tuple(float(v) for v in cal["position"])
        cal["rotation"] = tuple(tuple(float(v) for v in row) for row in cal["rotation"])
        self._cal = CameraCalibration(**cal)
        self._frame = Frame(np.asarray(frame["rgb"], dtype=np.uint8), np.asarray(frame["depth"], dtype=float),
                            np.full(np.shape(frame["depth"]), -1, dtype=np.int32))

    @property
    def calibration(self) -> CameraCalibration:
        return self._cal

    def capture(self) -> Frame:
        return self._frame


class _Params:
    """The minimum of a Gripper the perception step reads (params)."""

    def __init__(self, params):
        self.params = params


def replan(run_log: RunLog, frame: str = "perception"):
    """(PerceptionState, PickPlan) from the recorded ``frame`` and the run's config: the perception and
    planning steps of cell.pipeline, run again. Raises RunLogError if the log has no such frame, or the
    pipeline's PerceptionError / PlanError."""
    from types import SimpleNamespace

    from cell.pipeline.plan import perceive_object, plan_pick

    if frame not in run_log.frames:
        raise RunLogError(f"{run_log.source}: no camera frame {frame!r} recorded "
                          f"(frames: {', '.join(run_log.frames) or 'none'})")
    config = _recorded_config(run_log)
    try:
        camera = ReplayCamera(run_log.frames[frame])
    except (KeyError, TypeError, ValueError) as exc:
        raise RunLogError(f"{run_log.source}: frame {frame!r} calibration: {' '.join(str(exc).split())}") from None
    hw = SimpleNamespace(camera=camera, gripper=_Params(config.params), truth=None)
    state = perceive_object(hw, config)
    return state, plan_pick(state, config.params, config)


def _recorded_config(run_log: RunLog) -> PickConfig:
    """The run's PickConfig from meta['config']; RunLogError (a broken file) when it is missing or invalid."""
    data = run_log.meta.get("config")
    if not isinstance(data, dict):
        raise RunLogError(f"{run_log.source}: meta 'config' must be the run's pick configuration (an object), got "
                          f"{type(data).__name__}")
    try:
        return PickConfig.from_dict(data)
    except (KeyError, TypeError, ValueError) as exc:   # ConfigError is a ValueError
        raise RunLogError(f"{run_log.source}: meta 'config' is not a valid pick configuration: "
                          f"{' '.join(str(exc).split())}") from None


def plan_departures(recorded: dict | None, plan, position_tol: float = 5e-4, angle_tol: float = math.radians(0.5),
                    sigma_tol: float = 5e-4) -> list[str]:
    """Lines describing where ``plan`` (a PickPlan) departs from a recorded plan dict (PickPlan.to_dict)
    beyond the tolerances (m, rad, m); empty when it matches."""
    if recorded is None:
        return ["the run recorded no plan"]
    out = []
    if int(recorded["grasp_index"]) != plan.grasp_index:
        out.append(f"grasp index {plan.grasp_index} (recorded {recorded['grasp_index']})")
    if recorded.get("n_grasps") is not None and int(recorded["n_grasps"]) != len(plan.report.grasps):
        out.append(f"{len(plan.report.grasps)} grasps (recorded {recorded['n_grasps']})")
    dp = math.hypot(plan.pose[0] - recorded["pose"][0], plan.pose[1] - recorded["pose"][1])
    if dp > position_tol:
        out.append(f"target position moved {dp * 1e3:.3f} mm (tolerance {position_tol * 1e3:.3f} mm)")
    dth = abs((plan.pose[2] - recorded["pose"][2] + math.pi) % (2 * math.pi) - math.pi)
    if dth > angle_tol:
        out.append(f"target angle moved {math.degrees(dth):.3f} deg (tolerance {math.degrees(angle_tol):.3f} deg)")
    for key, val in (("sigma_t", plan.sigma_t), ("sigma0", plan.sigma0)):
        if abs(val - recorded[key]) > sigma_tol:
            out.append(f"{key} {val * 1e3:.3f} mm (recorded {recorded[key] * 1e3:.3f} mm, tolerance "
                       f"{sigma_tol * 1e3:.3f} mm)")
    return out


def playback_gif(run_log: RunLog, path, fps: float = 10.0, width: int = 320, height: int = 240) -> Path:
    """Render the recorded run kinematically (measured arm joints and sigma, recorded object pose) from
    a viewing camera over the object into a GIF at ``fps`` frames per recorded second."""

    from cell.core.config import TABLE_TOP_Z, object_contour
    from cell.core.meshes import MESHES
    from cell.sim.objects import spawn_mesh, spawn_prism
    from cell.sim.render import render as render_view
    from cell.sim.render import save_gif, viewing_camera
    from cell.sim.robot import Robot
    from cell.sim.simulator import Simulator

    config = _recorded_config(run_log)
    ch = run_log.channels
    t, q, sig, obj = ch["t"], ch["q_meas"], ch["sigma_meas"], ch["object_pose"]
    lay = config.layout
    frames = []
    with Simulator(time_step=float(run_log.dt)) as sim:
        from cell.core.gripper_params import CameraMountParams, TableParams

        sim.load_table(TableParams(size_x=lay.table_size[0], size_y=lay.table_size[1], thickness=lay.table_thickness),
                       (*lay.table_centre, TABLE_TOP_Z))
        if lay.camera_mount is not None:
            sim.load_camera_mount(CameraMountParams(height=lay.camera_mount_height, bar_length=lay.camera_bar_length),
                                  (lay.camera_mount[0], lay.camera_mount[1], TABLE_TOP_Z), lay.camera_mount[2])
        bx, by, bz, byaw = lay.robot_base
        robot = Robot(sim, config.params, base_position=(bx, by, bz), base_yaw=byaw)
        if config.object in MESHES:
            body = spawn_mesh(sim, config.object, config.object_pose, TABLE_TOP_Z)
        else:
            body = spawn_prism(sim, object_contour(config.object), config.object_height, config.object_pose,
                               table_z=TABLE_TOP_Z)
        for o in config.extra_objects:
            spawn_prism(sim, object_contour(o.object), o.height, o.pose, table_z=TABLE_TOP_Z,
                        rgba=(0.3, 0.5, 0.8, 1.0)) if o.object not in MESHES else spawn_mesh(sim, o.object,
                                                                                            o.pose, TABLE_TOP_Z)
        cam = viewing_camera(config.object_pose[:2], width, height)
        info = sim.dynamics_info(body, -1)
        lpos, lorn = info[3], info[4]          # the body's inertial (base) frame in its link frame
        next_t = t[0] if len(t) else 0.0
        for k in range(len(t)):
            if t[k] + 1e-12 < next_t:
                continue
            next_t += 1.0 / fps
            robot.reset_q(np.clip(q[k], robot.lower, robot.upper))
            robot.gripper.reset_sigma(float(np.clip(sig[k], config.params.sigma_lower, config.params.sigma_max)))
            if np.all(np.isfinite(obj[k])):
                x, y, th, z = (float(v) for v in obj[k])
                # the recorded pose is the link frame's (yaw only): place the base frame accordingly
                pos, orn = sim.multiply_transforms([x, y, z], [0, 0, math.sin(th / 2), math.cos(th / 2)], lpos, lorn)
                sim.reset_body(body, pos, orn)
            frames.append(render_view(sim, cam).rgb.copy())
        robot.close()
    return save_gif(path, frames, fps)
