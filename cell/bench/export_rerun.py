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

The parts: cell.bench.rerun_entities (the timeline, the entity paths, the errors), cell.bench.rerun_derive
(what the run log gives: fingers, outlines, part, times, summary), this module (writing the entities; the
command) and cell.bench.rerun_read (reading an export back, the preview figure); this module re-exports the
public names of all of them.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import logging
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from cell.bench.recording import RunLog, RunLogError
from cell.bench.rerun_derive import (
    Derived,
    at_z,
    closed,
    contour_points,
    derive,
    frame_time,
    outcome_level,
    prism_mesh_arrays,
    summary,
)
from cell.bench.rerun_entities import (
    ENTITIES,
    INSTALL_HINT,
    SERIES,
    TIMELINE,
    ExportError,
    RerunMissingError,
    check_output,
    import_rerun,
)
from cell.bench.rerun_read import preview, read_rrd

__all__ = ["TIMELINE", "ENTITIES", "SERIES", "ExportError", "RerunMissingError", "export_run", "read_rrd", "preview",
           "main"]

log = logging.getLogger(__name__)

_PHASE_COLOURS = [(150, 150, 150), (120, 120, 220), (60, 140, 240), (40, 190, 200), (240, 170, 40),
                  (240, 120, 40), (80, 200, 80), (40, 150, 60)]


# =========================================================================================== export
def export_run(run_log_path, out_rrd_path, *, replay_perception: bool = True) -> Path:
    """Write the run log ``run_log_path`` (``.npz``) as a rerun recording at ``out_rrd_path`` (``.rrd``,
    written atomically) and return its path. See the module doc for the entity paths.

    replay_perception: run the perception again on the recorded ``perception`` frame to show the fitted
    outline (a few seconds). Raises RerunMissingError without rerun-sdk, RunLogError for a broken log,
    ExportError for a bad output path (both ValueErrors with one-line messages)."""
    out = check_output(out_rrd_path)
    rr = import_rerun()
    run = RunLog.load(run_log_path)
    d = derive(run, replay_perception)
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


def _blueprint(rr, run: RunLog, d: Derived):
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


def _log_all(rr, rec, run: RunLog, d: Derived) -> None:
    E = ENTITIES
    ch = run.channels
    t = np.asarray(run.t, dtype=float)
    n = len(t)
    times = rr.TimeColumn(TIMELINE, duration=t)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(E["summary"], rr.TextDocument(summary(run, d), media_type="text/markdown"), static=True)

    # ---- the table
    if d.config is not None:
        lay = d.config.layout
        (cx, cy), (sx, sy), th = lay.table_centre, lay.table_size, float(lay.table_thickness)
        rec.log(E["table"], rr.Boxes3D(centers=[[cx, cy, -th / 2]], half_sizes=[[sx / 2, sy / 2, th / 2]],
                                       colors=[(170, 150, 120, 255)], fill_mode="solid"), static=True)

    # ---- camera frames
    frame_names = sorted(run.frames, key=lambda k: frame_time(run, k))
    for name in frame_names:
        fr = run.frames[name]
        tf = frame_time(run, name)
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
    t_per = frame_time(run, "perception")
    rec.set_time(TIMELINE, duration=t_per)
    per = d.perception
    if per is not None:
        P = contour_points(per.contour)
        outline = at_z(closed(P), d.outline_z)
        rec.log(E["outline"], rr.LineStrips3D([outline], radii=[0.0008], colors=[(255, 220, 0)],
                                              labels=[f"fitted outline ({per.mode}, z {d.outline_z * 1e3:.1f} mm)"]))
        grown = at_z(closed(contour_points(per.finger_contour)), d.grasp_z)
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
            rings = [at_z(closed(P), 0.0), at_z(closed(P), h)]
            rec.log(E["part_outline"], rr.LineStrips3D(rings, radii=[0.0004], colors=[(200, 60, 40)]), static=True)
            if d.part_triangles is not None:
                V, T = prism_mesh_arrays(P, h, d.part_triangles)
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
                                     level=outcome_level(outcome)))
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
        import_rerun()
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
