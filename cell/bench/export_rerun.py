"""Export a recorded run (cell.bench.recording.RunLog, ``.npz``) to a rerun recording (``.rrd``).

The ``.rrd`` opens in the rerun viewer (``rerun RUN.rrd``, from the ``rerun-sdk`` package: the optional
``viewer`` extra, ``pip install -e '.[viewer]'``) and in rerun's own readers (``rerun.chunk.RrdReader``).
rerun is imported inside :func:`export_run` only, so this module imports without it.

Everything is on ONE timeline, :data:`TIMELINE` (``sim_time``: the run's simulated time in seconds,
the log's ``channel/t``). Frames: ``world`` is the table frame (metres, z up, the table top at z = 0).
The entity paths (see docs/viewer.md):

* ``world/table``: the table top (a box, static).
* ``world/camera``: the camera pose (camera-to-world) and pinhole (RDF: x right, y down, z the optical
  axis) of each recorded frame, at the frame's time; ``world/camera/rgb`` the image,
  ``world/camera/depth`` the depth (m along the optical axis), ``world/camera/outline`` the perceived
  outline projected into the image (pixels).
* ``world/perception/outline``: the fitted outline, a closed 3-D line strip at the height it was
  fitted at (the top face of a prism, the slab's bottom for a 3-D part); ``world/perception/finger_outline``
  the outline grown by the finger radius (what the planner worked on) at the fingertips' grasp height.
  Both come from running the perception again on the recorded ``perception`` frame (cell.bench.replay).
* ``world/plan/target_fingers``, ``world/plan/grasp_fingers``: the planned finger centres at the target
  (pose, sigma_t) and at the predicted grasp (grasp pose, sigma0), at the fingertips' grasp height.
* ``world/fingers``: the actual finger centres at every tick: the tool frame from the forward kinematics of
  the measured joints (``q_meas``) at the measured tcp position, the fingers of the measured opening
  ``sigma_meas`` in it (the tcp frame is the fingertip plane).
* ``world/tcp``: the measured tcp at every tick; ``world/tcp_path`` the whole path (static), one strip
  per phase.
* ``world/part``: the part's true pose (``object_pose``: translation and yaw) at every tick it is known;
  ``world/part/mesh`` and ``world/part/outline`` its prism (bottom and top outline) in the part frame
  (static). For a mesh part, the perceived outline carried into the part frame.
* ``timeseries/<channel>``: the scalar channels, one series per column (``q_cmd``, ``q_meas`` rad;
  ``dq_cmd``, ``dq_meas`` rad/s; ``sigma_cmd``, ``sigma_meas`` m; ``finger_force`` N; ``tcp`` m;
  ``contacts`` 0/1).
* ``events/phases`` (a text entry at each phase start), ``events/frames`` (camera frames),
  ``events/outcome`` (the outcome and its reason, at the last tick), ``events/checks`` (the commissioning
  checks, at the last tick); ``run/summary`` (static markdown: run, plan, outcome).

Derived quantities (the outline, the fingers) need the run's recorded config; when something cannot be
derived (an old or synthetic log, a perception that fails) it is left out with a warning in the log and
the rest is exported.

(Longer than 600 lines on purpose: one exporter; the entity paths of docs/viewer.md and their writers belong
together.)
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import logging
import math
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from cell.bench.recording import RunLog, RunLogError

__all__ = ["TIMELINE", "ENTITIES", "SERIES", "ExportError", "RerunMissingError", "export_run", "read_rrd", "preview",
           "main"]

log = logging.getLogger(__name__)

#: the one timeline of the export: simulated time (s)
TIMELINE = "sim_time"

#: the entity paths written (those of derived data only when it could be derived)
ENTITIES = {
    "table": "world/table",
    "camera": "world/camera",
    "rgb": "world/camera/rgb",
    "depth": "world/camera/depth",
    "outline_px": "world/camera/outline",
    "outline": "world/perception/outline",
    "finger_outline": "world/perception/finger_outline",
    "target_fingers": "world/plan/target_fingers",
    "grasp_fingers": "world/plan/grasp_fingers",
    "fingers": "world/fingers",
    "tcp": "world/tcp",
    "tcp_path": "world/tcp_path",
    "part": "world/part",
    "part_mesh": "world/part/mesh",
    "part_outline": "world/part/outline",
    "phases": "events/phases",
    "frames": "events/frames",
    "outcome": "events/outcome",
    "checks": "events/checks",
    "summary": "run/summary",
}
#: scalar channels exported as time series (``timeseries/<name>``)
SERIES = ("q_cmd", "q_meas", "dq_cmd", "dq_meas", "sigma_cmd", "sigma_meas", "finger_force", "tcp", "contacts")

INSTALL_HINT = "install the viewer extra: pip install -e '.[viewer]'"

_GOOD_OUTCOMES = ("grasped-predicted",)
_FAILURE_OUTCOMES = ("ik-failure", "plan-failure", "perception-failure", "error", "physics-failure")
_PHASE_COLOURS = [(150, 150, 150), (120, 120, 220), (60, 140, 240), (40, 190, 200), (240, 170, 40),
                  (240, 120, 40), (80, 200, 80), (40, 150, 60)]


class ExportError(ValueError):
    """An export that cannot be done (one line naming the file and the problem)."""


class RerunMissingError(ImportError):
    """rerun-sdk is not installed."""


def _import_rerun():
    try:
        import rerun as rr
    except ImportError:
        raise RerunMissingError(f"rerun-sdk is not installed: {INSTALL_HINT}") from None
    return rr


def check_output(out_rrd_path) -> Path:
    """The output path, checked before any work: an existing folder to write into, not a folder itself
    (ExportError otherwise)."""
    out = Path(out_rrd_path)
    if out.is_dir():
        raise ExportError(f"output {out}: is a folder, give a file name (e.g. run.rrd)")
    if not out.parent.is_dir():
        raise ExportError(f"output {out}: the folder {out.parent} does not exist")
    if not os.access(out.parent, os.W_OK):
        raise ExportError(f"output {out}: the folder {out.parent} is not writable")
    return out


# =========================================================================================== derived data
@dataclass
class _Derived:
    """What the export computes from the log (each item None when it cannot be derived)."""

    config: object = None
    gripper: object = None                  # planner gripper
    finger_radius: float = 0.005
    grasp_z: float | None = None            # fingertips' grasp height (m)
    rotations: np.ndarray | None = None     # (N, 3, 3) tool frame (FK of q_meas)
    fingers: np.ndarray | None = None       # (N, F, 3) actual finger centres
    target_fingers: np.ndarray | None = None
    grasp_fingers: np.ndarray | None = None
    perception: object = None               # cell.pipeline.perception.Perception of the replayed frame
    outline_z: float | None = None
    part_polygon: np.ndarray | None = None  # (k, 2) part frame
    part_height: float | None = None
    part_triangles: np.ndarray | None = None
    notes: list = field(default_factory=list)

    def skip(self, what: str, why) -> None:
        msg = f"{what} left out: {' '.join(str(why).split())}"
        self.notes.append(msg)
        log.warning("export: %s", msg)


def _derive(run: RunLog, replay_perception: bool) -> _Derived:
    d = _Derived()
    meta = run.meta
    from cell.core.config import PickConfig

    try:
        if not isinstance(meta.get("config"), dict):
            raise ValueError(f"meta 'config' is {type(meta.get('config')).__name__}, not the run's pick configuration")
        d.config = PickConfig.from_dict(meta["config"])
    except Exception as exc:    # an old or synthetic log: export the channels alone
        d.skip("the config-derived items (fingers, outline, part)", f"the recorded config is not usable: {exc}")
        return d
    cfg = d.config
    params = cfg.params
    d.finger_radius = float(params.finger_radius)
    try:
        d.gripper = params.planner_gripper()
    except Exception as exc:
        d.skip("the fingers", f"no planner gripper for the recorded gripper: {exc}")
    motion = meta.get("motion") or {}
    z = motion.get("z_grasp")
    d.grasp_z = float(z) if isinstance(z, (int, float)) else float(cfg.fingertip_height)

    ch = run.channels
    n = len(run)
    if n and d.gripper is not None:
        try:
            from cell.sim.kinematics import UrdfKinematics

            bx, by, bz, byaw = (float(v) for v in cfg.layout.robot_base)
            kin = UrdfKinematics.for_gripper(params, (bx, by, bz), byaw)
            q = np.asarray(ch["q_meas"], dtype=float)
            if q.shape[1] != kin.n or not np.all(np.isfinite(q)):
                raise ValueError(f"{q.shape[1]} measured joints (finite: {bool(np.all(np.isfinite(q)))}), the arm "
                                 f"has {kin.n}")
            d.rotations = kin.fk_matrix(q)[:, :3, :3]
            tcp = np.asarray(ch["tcp"], dtype=float)
            sig = np.asarray(ch["sigma_meas"], dtype=float)
            lo, hi = params.sigma_lower, params.sigma_max
            local = np.stack([d.gripper.local_fingers(float(np.clip(s, lo, hi))) if math.isfinite(s)
                              else np.full((d.gripper.n_fingers, 2), np.nan)
                              for s in sig])                                     # (N, F, 2)
            local3 = np.concatenate([local, np.zeros(local.shape[:2] + (1,))], axis=2)
            d.fingers = tcp[:, None, :] + np.einsum("nij,nfj->nfi", d.rotations, local3)
        except Exception as exc:
            d.skip("the actual fingers", exc)

    plan = meta.get("plan")
    if isinstance(plan, dict) and d.gripper is not None:
        try:
            d.target_fingers = _at_z(d.gripper.fingers(np.asarray(plan["pose"], float), float(plan["sigma_t"])),
                                     d.grasp_z)
            if plan.get("grasp_pose") is not None:
                d.grasp_fingers = _at_z(d.gripper.fingers(np.asarray(plan["grasp_pose"], float),
                                                          float(plan["sigma0"])), d.grasp_z)
        except Exception as exc:
            d.skip("the planned fingers", exc)

    if replay_perception and "perception" in run.frames and "calibration" in run.frames["perception"]:
        try:
            from cell.bench.replay import ReplayCamera
            from cell.pipeline.plan import perceive_object

            hw = SimpleNamespace(camera=ReplayCamera(run.frames["perception"]), gripper=SimpleNamespace(params=params),
                                 truth=None)
            per = perceive_object(hw, cfg).perception
            d.perception = per
            d.outline_z = float(per.outline_height if per.outline_height is not None else per.height)
        except Exception as exc:
            d.skip("the perceived outline", f"perception of the recorded frame failed: {exc}")

    try:
        _derive_part(d, run)
    except Exception as exc:
        d.skip("the part's shape", exc)
    return d


def _derive_part(d: _Derived, run: RunLog) -> None:
    cfg = d.config
    if cfg.is_mesh_part:    # the perceived outline, carried into the part frame at the perception pose
        per = d.perception
        pose0 = (run.meta.get("object_poses") or {}).get("perception")
        if per is None or not pose0:
            raise ValueError("a mesh part and no perceived outline to show it by")
        x, y, th = float(pose0[0]), float(pose0[1]), float(pose0[2])
        P = _contour_points(per.contour) - (x, y)
        c, s = math.cos(th), math.sin(th)
        d.part_polygon = P @ np.array([[c, -s], [s, c]])        # R(-th) applied to row vectors
        d.part_height = float(per.height)
        return
    from cell.core.config import object_contour

    contour = object_contour(cfg.object)
    d.part_height = float(cfg.object_height)
    try:
        from cell.sim.objects import prism_mesh

        mesh = prism_mesh(contour, d.part_height)
        d.part_polygon, d.part_triangles = np.asarray(mesh.polygon, float), np.asarray(mesh.triangles, int)
    except Exception as exc:
        log.info("export: no prism mesh (%s), outline only", exc)
        d.part_polygon = _contour_points(contour)


def _contour_points(contour, per_span: int = 12) -> np.ndarray:
    return np.asarray(contour.sample(per_span)[1], dtype=float)


def _at_z(xy, z: float) -> np.ndarray:
    xy = np.asarray(xy, dtype=float)
    return np.concatenate([xy, np.full((len(xy), 1), z)], axis=1)


def _closed(P: np.ndarray) -> np.ndarray:
    return np.vstack([P, P[:1]])


def _prism_mesh_arrays(P: np.ndarray, h: float, tris: np.ndarray):
    """Vertices (2k, 3) and triangles of the prism over polygon P (k, 2): caps and side walls."""
    k = len(P)
    V = np.vstack([np.c_[P, np.zeros(k)], np.c_[P, np.full(k, h)]])
    i = np.arange(k)
    j = (i + 1) % k
    sides = np.vstack([np.c_[i, j, k + j], np.c_[i, k + j, k + i]])
    bottom = tris[:, ::-1]
    top = tris + k
    return V, np.vstack([bottom, top, sides]).astype(np.uint32)


# =========================================================================================== times
def _frame_time(run: RunLog, name: str) -> float:
    """When a recorded frame was taken (s): 'perception' after the settle (before the first transfer
    tick), 'closed' at the end of the grasp settle (before the lift); otherwise the last tick."""
    t = run.t
    if not len(t):
        return 0.0

    def last_of(*phases):
        for p in phases:
            if p in run.phases:
                idx = np.flatnonzero(run.phase_mask(p))
                if idx.size:
                    return float(t[idx[-1]])
        return None

    if name == "perception":
        v = last_of("perception", "settle")
        return float(t[0]) if v is None else v
    if name == "closed":
        v = last_of("grasp-settle", "closing")
        return float(t[-1]) if v is None else v
    return float(t[-1])


def _outcome_level(outcome) -> str:
    if outcome in _GOOD_OUTCOMES:
        return "INFO"
    if outcome in _FAILURE_OUTCOMES:
        return "ERROR"
    return "WARN"


def _summary(run: RunLog, d: _Derived) -> str:
    m = run.meta
    cfg = m.get("config") if isinstance(m.get("config"), dict) else {}
    g = cfg.get("gripper")
    kind = g.get("kind") if isinstance(g, dict) else g
    lines = [f"# Run {Path(run.source).name}", "",
             f"* scenario: {m.get('scenario') or '-'}", f"* object: {cfg.get('object', '-')}, gripper: {kind or '-'}, "
             f"seed: {m.get('seed')}",
             f"* outcome: **{m.get('outcome')}**: {m.get('reason') or ''}",
             f"* {len(run)} ticks, {run.cycle_time:.3f} s simulated, dt {run.dt:.6g} s, frames: "
             f"{', '.join(run.frames) or 'none'}"]
    plan = m.get("plan")
    if isinstance(plan, dict):
        x, y, th = plan["pose"]
        s1 = plan.get("sigma1")
        lines.append(f"* plan: grasp {plan['grasp_index']} ({plan.get('source', '-')}), target ({x:.4f}, {y:.4f}) m, "
                     f"{math.degrees(th):.2f} deg, sigma_t {plan['sigma_t'] * 1e3:.2f} mm, sigma0 "
                     f"{plan['sigma0'] * 1e3:.2f} mm, sigma1 " + (f"{s1 * 1e3:.2f} mm" if s1 is not None else "none"))
    ev = m.get("evaluation")
    if isinstance(ev, dict) and ev.get("finger_errors_mm") is not None:
        lines.append("* fingers vs prediction (mm): " + ", ".join(f"{v:.2f}" for v in ev["finger_errors_mm"]))
    if d.notes:
        lines += ["", "Left out of the export:", *(f"* {n}" for n in d.notes)]
    return "\n".join(lines) + "\n"


# =========================================================================================== export
def export_run(run_log_path, out_rrd_path, *, replay_perception: bool = True) -> Path:
    """Write the run log ``run_log_path`` (``.npz``) as a rerun recording at ``out_rrd_path`` (``.rrd``,
    written atomically) and return its path. See the module doc for the entity paths.

    replay_perception: run the perception again on the recorded ``perception`` frame to show the fitted
    outline (a few seconds). Raises RerunMissingError without rerun-sdk, RunLogError for a broken log,
    ExportError for a bad output path (both ValueErrors with one-line messages)."""
    out = check_output(out_rrd_path)
    rr = _import_rerun()
    run = RunLog.load(run_log_path)
    d = _derive(run, replay_perception)
    digest = hashlib.sha256(Path(run_log_path).read_bytes()).hexdigest()[:16]
    rec = rr.RecordingStream("caging-pick-cell", recording_id=f"{Path(run_log_path).stem}-{digest}",
                             send_properties=False)
    rec.set_log_time_enabled(False)         # the one timeline: sim_time (no wall-clock log_time / log_tick)
    rec.set_log_tick_enabled(False)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        rec.save(tmp, default_blueprint=_blueprint(rr, run, d))
        _log_all(rr, rec, run, d)
        rec.flush()
        rec.disconnect()
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    log.info("rerun export %s: %d ticks, %d frame(s), %d bytes", out, len(run), len(run.frames), out.stat().st_size)
    return out


def _blueprint(rr, run: RunLog, d: _Derived):
    import rerun.blueprint as rrb

    series = [rrb.TimeSeriesView(origin=f"timeseries/{k}", name=k) for k in ("q_meas", "sigma_meas", "finger_force")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="world", name="cell (table frame)"),
                         rrb.TextLogView(origin="events", name="events"), row_shares=[3, 1]),
            rrb.Vertical(rrb.Spatial2DView(origin="world/camera", name="camera"), *series,
                         row_shares=[2, 1, 1, 1]),
            column_shares=[3, 2]),
        rrb.TimePanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"), collapse_panels=False)


def _log_all(rr, rec, run: RunLog, d: _Derived) -> None:
    E = ENTITIES
    ch = run.channels
    t = np.asarray(run.t, dtype=float)
    n = len(t)
    times = rr.TimeColumn(TIMELINE, duration=t)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(E["summary"], rr.TextDocument(_summary(run, d), media_type="text/markdown"), static=True)

    # ---- the table
    if d.config is not None:
        lay = d.config.layout
        (cx, cy), (sx, sy), th = lay.table_centre, lay.table_size, float(lay.table_thickness)
        rec.log(E["table"], rr.Boxes3D(centers=[[cx, cy, -th / 2]], half_sizes=[[sx / 2, sy / 2, th / 2]],
                                       colors=[(170, 150, 120, 255)], fill_mode="solid"), static=True)

    # ---- camera frames
    frame_names = sorted(run.frames, key=lambda k: _frame_time(run, k))
    for name in frame_names:
        fr = run.frames[name]
        tf = _frame_time(run, name)
        rec.set_time(TIMELINE, duration=tf)
        cal = fr.get("calibration")
        if cal:
            R = np.asarray(cal["rotation"], dtype=float)
            rec.log(E["camera"], rr.Transform3D(translation=cal["position"], mat3x3=R),
                    rr.Pinhole(focal_length=[cal["fx"], cal["fy"]], principal_point=[cal["cx"], cal["cy"]],
                               width=cal["width"], height=cal["height"], camera_xyz=rr.ViewCoordinates.RDF,
                               image_plane_distance=0.1))
        rec.log(E["rgb"], rr.Image(np.asarray(fr["rgb"], dtype=np.uint8)))
        rec.log(E["depth"], rr.DepthImage(np.asarray(fr["depth"], dtype=np.float32), meter=1.0))
        rec.log(E["frames"], rr.TextLog(f"camera frame '{name}' ({fr['rgb'].shape[1]} x {fr['rgb'].shape[0]} px)",
                                        level="INFO"))

    # ---- perception and plan, at the perception frame's time
    t_per = _frame_time(run, "perception")
    rec.set_time(TIMELINE, duration=t_per)
    per = d.perception
    if per is not None:
        P = _contour_points(per.contour)
        outline = _at_z(_closed(P), d.outline_z)
        rec.log(E["outline"], rr.LineStrips3D([outline], radii=[0.0008], colors=[(255, 220, 0)],
                                              labels=[f"fitted outline ({per.mode}, z {d.outline_z * 1e3:.1f} mm)"]))
        grown = _at_z(_closed(_contour_points(per.finger_contour)), d.grasp_z)
        rec.log(E["finger_outline"], rr.LineStrips3D([grown], radii=[0.0005], colors=[(255, 150, 0)],
                                                     labels=["outline + finger radius"]))
        cal = run.frames["perception"].get("calibration")
        if cal:
            from cell.core.camera import CameraCalibration

            c = CameraCalibration(**{**cal, "position": tuple(cal["position"]),
                                     "rotation": tuple(map(tuple, cal["rotation"]))})
            uv, Z = c.project(outline)
            if np.all(Z > 0):
                rec.log(E["outline_px"], rr.LineStrips2D([uv], radii=[1.0], colors=[(255, 220, 0)]))
    for key, pts, colour, label in (("target_fingers", d.target_fingers, (60, 140, 255), "target"),
                                    ("grasp_fingers", d.grasp_fingers, (220, 40, 40), "grasp")):
        if pts is not None:
            rec.log(E[key], rr.Points3D(pts, radii=[d.finger_radius], colors=[colour],
                                        labels=[f"{label} {i + 1}" for i in range(len(pts))]))

    # ---- per-tick channels
    if n:
        tcp = np.asarray(ch["tcp"], dtype=float)
        rec.send_columns(E["tcp"], indexes=[times], columns=rr.Points3D.columns(positions=tcp).partition([1] * n))
        rec.log(E["tcp"], rr.Points3D.from_fields(radii=[0.004], colors=[(250, 250, 250)]), static=True)
        ph = np.asarray(ch["phase"])
        strips, colours, labels = [], [], []
        for p in run.phases_present():
            idx = np.flatnonzero(ph == run.phases.index(p))
            lo, hi = idx[0], min(idx[-1] + 2, n)         # joined to the next phase's first point
            strips.append(tcp[lo:hi])
            colours.append(_PHASE_COLOURS[run.phases.index(p) % len(_PHASE_COLOURS)])
            labels.append(p)
        rec.log(E["tcp_path"], rr.LineStrips3D(strips, radii=[0.0006], colors=colours, labels=labels), static=True)
        if d.fingers is not None:
            F = d.fingers
            rec.send_columns(E["fingers"], indexes=[times],
                             columns=rr.Points3D.columns(positions=F.reshape(-1, 3)).partition([F.shape[1]] * n))
            rec.log(E["fingers"], rr.Points3D.from_fields(radii=[d.finger_radius], colors=[(40, 200, 80)]),
                    static=True)
        obj = np.asarray(ch["object_pose"], dtype=float)
        ok = np.all(np.isfinite(obj), axis=1)
        if ok.any():
            th = obj[ok, 2]
            quat = np.stack([np.zeros_like(th), np.zeros_like(th), np.sin(th / 2), np.cos(th / 2)], axis=1)
            rec.send_columns(E["part"], indexes=[rr.TimeColumn(TIMELINE, duration=t[ok])],
                             columns=rr.Transform3D.columns(translation=obj[ok][:, [0, 1, 3]], quaternion=quat))
        if d.part_polygon is not None:
            P, h = d.part_polygon, float(d.part_height or 0.0)
            rings = [_at_z(_closed(P), 0.0), _at_z(_closed(P), h)]
            rec.log(E["part_outline"], rr.LineStrips3D(rings, radii=[0.0004], colors=[(200, 60, 40)]), static=True)
            if d.part_triangles is not None:
                V, T = _prism_mesh_arrays(P, h, d.part_triangles)
                rec.log(E["part_mesh"], rr.Mesh3D(vertex_positions=V, triangle_indices=T,
                                                  albedo_factor=(220, 90, 50, 160)), static=True)
        _log_series(rr, rec, run, times)

    # ---- events
    ph = np.asarray(ch["phase"])
    if n:
        starts = np.flatnonzero(np.r_[True, ph[1:] != ph[:-1]])
        rec.send_columns(E["phases"], indexes=[rr.TimeColumn(TIMELINE, duration=t[starts])],
                         columns=rr.TextLog.columns(text=[f"phase {run.phases[int(ph[k])]}" for k in starts],
                                                    level=["INFO"] * len(starts)))
    t_end = float(t[-1]) if n else 0.0
    rec.set_time(TIMELINE, duration=t_end)
    outcome = run.meta.get("outcome")
    rec.log(E["outcome"], rr.TextLog(f"outcome {outcome}: {run.meta.get('reason') or ''}",
                                     level=_outcome_level(outcome)))
    for c in run.meta.get("checks") or []:
        if isinstance(c, dict):
            status = {True: "PASS", False: "FAIL"}.get(c.get("passed"), "not evaluated")
            rec.log(E["checks"], rr.TextLog(f"check {c.get('name')}: {status}: {c.get('detail', '')}",
                                            level="WARN" if c.get("passed") is False else "INFO"))


def _log_series(rr, rec, run: RunLog, times) -> None:
    ch = run.channels
    n = len(run)
    for name in SERIES:
        a = np.asarray(ch[name])
        a = a.astype(float).reshape(n, -1)
        k = a.shape[1]
        if k == 0:
            continue
        if name in ("q_cmd", "q_meas", "dq_cmd", "dq_meas"):
            names = [f"{name} {j + 1} ({jn})" for j, jn in enumerate(run.joint_names)]
        elif name == "finger_force":
            names = [f"finger {j + 1}" for j in range(k)]
        elif name == "tcp":
            names = ["tcp x", "tcp y", "tcp z"]
        elif name == "contacts":
            names = list(run.contact_names)
        else:
            names = [name]
        path = f"timeseries/{name}"
        rec.log(path, rr.SeriesLines(names=names[:k]), static=True)
        rec.send_columns(path, indexes=[times], columns=rr.Scalars.columns(scalars=a.ravel()).partition([k] * n))


# =========================================================================================== reading back
def read_rrd(rrd_path) -> dict[str, dict]:
    """The first recording of an ``.rrd`` read back with rerun's own reader (``rerun.chunk.RrdReader``):
    entity path (without the leading '/') -> {"time": (rows,) float s on :data:`TIMELINE` (None for static
    data), "<Archetype:component>": list of one value (a Python list) per row}, rows sorted by time; static
    rows under the key ``entity + ":static"``."""
    rr = _import_rerun()
    try:
        store = rr.chunk.RrdReader(str(rrd_path)).stream().collect()
    except Exception as exc:
        raise ExportError(f"{rrd_path}: not a readable rerun recording: {' '.join(str(exc).split())}") from None
    out: dict[str, dict] = {}
    for chunk in store.stream():
        b = chunk.to_record_batch()
        names = [n for n in b.schema.names if not n.startswith("rerun.controls")]
        key = chunk.entity_path.lstrip("/") + (":static" if chunk.is_static else "")
        ent = out.setdefault(key, {"time": [] if not chunk.is_static else None})
        if not chunk.is_static:
            ent["time"].extend(v / 1e9 for v in b.column(TIMELINE).cast("int64").to_pylist())
        for nme in names:
            if nme != TIMELINE:
                ent.setdefault(nme, []).extend(b.column(nme).to_pylist())
    for ent in out.values():
        if ent["time"] is not None:
            order = np.argsort(ent["time"], kind="stable")
            ent["time"] = np.asarray(ent["time"], dtype=float)[order]
            for k, v in ent.items():
                if k != "time" and len(v) == len(order):
                    ent[k] = [v[i] for i in order]
    return out


def preview(rrd_path, png_path) -> Path:
    """A matplotlib figure drawn only from the data read back from ``rrd_path`` (:func:`read_rrd`): the
    perception camera image with the projected outline, a top view of the table (part at the start and
    end, perceived outline, planned and actual fingers at the grasp, tcp path), the measured joints and
    the opening over sim_time with the phase starts. A check of the export where no viewer can run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    png = check_output(png_path)
    data = read_rrd(rrd_path)
    E = ENTITIES
    fig = plt.figure(figsize=(15, 8.4), layout="constrained")
    gs = fig.add_gridspec(2, 3, width_ratios=[1.1, 1.1, 1.3])
    ax_img, ax_top = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[:, 1])
    ax_q, ax_s = fig.add_subplot(gs[0, 2]), fig.add_subplot(gs[1, 2], sharex=None)
    ax_3d = fig.add_subplot(gs[1, 0], projection="3d")

    rgb = data.get(E["rgb"])
    if rgb:
        fmt, buf = rgb["Image:format"][0][0], rgb["Image:buffer"][0][0]
        img = np.asarray(buf, dtype=np.uint8).reshape(fmt["height"], fmt["width"], 3)
        ax_img.imshow(img)
        px = data.get(E["outline_px"])
        if px:
            uv = np.asarray(px["LineStrips2D:strips"][0][0])
            ax_img.plot(uv[:, 0], uv[:, 1], color="gold", lw=1.2, label="perceived outline (projected)")
            ax_img.legend(loc="lower right", fontsize=8)
            (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
            r = 0.9 * max(u1 - u0, v1 - v0)            # a crop around the part
            cu, cv = (u0 + u1) / 2, (v0 + v1) / 2
            ax_img.set_xlim(max(cu - 1.33 * r, 0), min(cu + 1.33 * r, img.shape[1] - 1))
            ax_img.set_ylim(min(cv + r, img.shape[0] - 1), max(cv - r, 0))
        ax_img.set_title(f"{E['rgb']} at t = {rgb['time'][0]:.2f} s")
    ax_img.set_axis_off()

    def strips(key, comp="LineStrips3D:strips", row=-1):
        ent = data.get(key) or data.get(key + ":static")
        return [np.asarray(s) for s in ent[comp][row]] if ent else []

    part = data.get(E["part"])
    ring = strips(E["part_outline"])
    if part and ring:
        P = ring[0][:, :2]
        for i, (lab, col) in enumerate(((f"part at t = {part['time'][0]:.2f} s", "0.6"),
                                        (f"part at t = {part['time'][-1]:.2f} s", "tab:red"))):
            k = 0 if i == 0 else len(part["time"]) - 1
            x, y, _ = part["Transform3D:translation"][k][0]
            qx, qy, qz, qw = part["Transform3D:quaternion"][k][0]
            th = 2 * math.atan2(qz, qw)
            c, s = math.cos(th), math.sin(th)
            W = P @ np.array([[c, s], [-s, c]]) + (x, y)
            ax_top.plot(W[:, 0], W[:, 1], color=col, lw=1.0, ls="--" if i == 0 else "-", label=lab)
    for key, col, lab in ((E["outline"], "goldenrod", "perceived outline"),
                          (E["finger_outline"], "orange", "outline + finger radius")):
        for st in strips(key):
            ax_top.plot(st[:, 0], st[:, 1], color=col, lw=1.0, label=lab)
    path = data.get(E["tcp_path"] + ":static")
    if path:
        for st, lab in zip(path["LineStrips3D:strips"][0], path["LineStrips3D:labels"][0]):
            st = np.asarray(st)
            if lab in ("descent", "closing", "grasp-settle", "lift"):
                ax_top.plot(st[:, 0], st[:, 1], ".", ms=2, label=f"tcp ({lab})")
    fingers = data.get(E["fingers"])
    tf = None
    for key, mk, col, lab in ((E["target_fingers"], "o", "tab:blue", "planned fingers at the target"),
                              (E["grasp_fingers"], "x", "tab:red", "predicted grasp")):
        ent = data.get(key)
        if ent:
            F = np.asarray(ent["Points3D:positions"][0])
            ax_top.plot(F[:, 0], F[:, 1], mk, color=col, ms=9, mfc="none", mew=1.5, label=lab)
    ev = data.get(E["phases"])
    if fingers:
        lift = None
        if ev:
            starts = {t.split()[-1]: tt for t, tt in zip((x[0] for x in ev["TextLog:text"]), ev["time"])}
            lift = starts.get("lift")
        tt = fingers["time"]
        k = int(np.searchsorted(tt, lift) - 1) if lift is not None else len(tt) - 1
        tf = tt[max(k, 0)]
        F = np.asarray(fingers["Points3D:positions"][max(k, 0)])
        ax_top.plot(F[:, 0], F[:, 1], "+", color="tab:green", ms=12, mew=2, label=f"actual fingers at t = {tf:.2f} s")
    ax_top.set_aspect("equal")
    ax_top.set_xlabel("x (m, table frame)")
    ax_top.set_ylabel("y (m)")
    handles, labels = ax_top.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    ax_top.legend(uniq.values(), uniq.keys(), fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2)
    outcome = data.get(E["outcome"])
    ax_top.set_title("top view: " + (outcome["TextLog:text"][0][0].split(":")[0] if outcome else ""))
    if ring or path:
        ctr = ring[0][:, :2].mean(axis=0) if not part else np.asarray(part["Transform3D:translation"][0][0][:2])
        ax_top.set_xlim(ctr[0] - 0.08, ctr[0] + 0.08)
        ax_top.set_ylim(ctr[1] - 0.08, ctr[1] + 0.08)

    tcp = data.get(E["tcp"])
    if tcp:
        T = np.asarray([p[0] for p in tcp["Points3D:positions"]])
        ax_3d.plot(T[:, 0], T[:, 1], T[:, 2], lw=1, color="0.2")
        if fingers:
            Fs = np.asarray(fingers["Points3D:positions"], dtype=float)
            for j in range(Fs.shape[1]):
                ax_3d.plot(Fs[:, j, 0], Fs[:, j, 1], Fs[:, j, 2], lw=0.6, color="tab:green")
        ax_3d.set_title(f"{E['tcp']} (black) and {E['fingers']} (green), m", fontsize=9)
        ax_3d.set_xlabel("x")
        ax_3d.set_ylabel("y")
        ax_3d.set_zlabel("z")

    for ax, key, unit in ((ax_q, "timeseries/q_meas", "rad"), (ax_s, "timeseries/sigma_meas", "m")):
        ent = data.get(key)
        if not ent:
            continue
        V = np.asarray(ent["Scalars:scalars"], dtype=float)
        names = (data.get(key + ":static") or {}).get("SeriesLines:names", [[]])[0]
        for j in range(V.shape[1]):
            label = names[j] if j < len(names) else None
            ax.plot(ent["time"], V[:, j], lw=1, label=f"joint {j + 1}" if key.endswith("q_meas") else label)
        ax.set_ylabel(f"{key.split('/')[-1]} ({unit})")
        ax.set_title(key, fontsize=9)
        if ev:
            for t0, txt in zip(ev["time"], ev["TextLog:text"]):
                ax.axvline(t0, color="0.7", lw=0.7)
                ax.text(t0, 1.0, " " + txt[0].split()[-1], transform=ax.get_xaxis_transform(), fontsize=7,
                        rotation=90, va="top", ha="left", color="0.35")
    ax_q.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    ax_s.set_xlabel(f"{TIMELINE} (s)")
    fig.suptitle(f"{Path(rrd_path).name}: read back from the rerun recording (rerun.chunk.RrdReader)", fontsize=11)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


# =========================================================================================== command line
class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line on stderr, status 2
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def main(argv=None) -> int:
    """``scripts/export_rerun.py RUN.npz [--out RUN.rrd]``: 0 written, 2 bad input (one ``error:`` line)."""
    ap = _Parser(description="Export a recorded run (.npz, scripts/run_cell.py --record) to a rerun recording "
                             "(.rrd; open it with `rerun RUN.rrd`). Entity paths, units and frames: docs/viewer.md. "
                             f"Needs rerun-sdk ({INSTALL_HINT}).")
    ap.add_argument("log", help="run log (.npz written by scripts/run_cell.py --record)")
    ap.add_argument("--out", "-o", default=None, help="recording to write (default: the log's name with .rrd)")
    ap.add_argument("--no-perception", action="store_true",
                    help="do not run the perception again on the recorded frame (no fitted outline; faster)")
    ap.add_argument("--preview", metavar="PNG", default=None,
                    help="also draw a matplotlib figure from the written recording, read back with rerun's reader")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="log progress")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    for name in ("planner", "cell.pipeline.perception", "cell.pipeline"):     # perception replay chatter
        logging.getLogger(name).setLevel(logging.INFO if args.verbose else logging.ERROR)
    out = Path(args.out) if args.out else Path(args.log).with_suffix(".rrd")
    try:
        if out.suffix.lower() != ".rrd":
            raise ExportError(f"output {out} must be a .rrd file")
        check_output(out)
        if args.preview is not None:
            if Path(args.preview).suffix.lower() != ".png":
                raise ExportError(f"--preview {args.preview} must be a .png file")
            check_output(args.preview)
        _import_rerun()
        if not Path(args.log).is_file():
            raise RunLogError(f"{args.log}: no such run log file")
        export_run(args.log, out, replay_perception=not args.no_perception)
        if args.preview is not None:
            preview(out, args.preview)
    except (RerunMissingError, RunLogError, ExportError, OSError) as exc:
        sys.stderr.write(f"error: {' '.join(str(exc).split())}\n")
        return 2
    print(out)
    if args.preview is not None:
        print(args.preview)
    return 0
