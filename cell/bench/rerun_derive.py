"""What the rerun export draws, derived from a recorded run (cell.bench.recording.RunLog): the recorded
config, the actual and planned fingers, the perceived outline (perception replayed on the recorded frame),
the part's shape (:func:`derive` -> :class:`Derived`; each item None with a note when it cannot be derived),
when each camera frame was taken, the outcome's log level and the run's markdown summary."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from cell.bench.recording import RunLog

__all__ = ["Derived", "derive", "derive_part", "contour_points", "at_z", "closed", "prism_mesh_arrays", "frame_time",
           "outcome_level", "summary"]

# the exporter's one logger (its warnings name what was left out of an export)
log = logging.getLogger("cell.bench.export_rerun")

GOOD_OUTCOMES = ("grasped-predicted",)
FAILURE_OUTCOMES = ("ik-failure", "plan-failure", "perception-failure", "error", "physics-failure")


@dataclass
class Derived:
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


def derive(run: RunLog, replay_perception: bool) -> Derived:
    d = Derived()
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
            d.target_fingers = at_z(d.gripper.fingers(np.asarray(plan["pose"], float), float(plan["sigma_t"])),
                                     d.grasp_z)
            if plan.get("grasp_pose") is not None:
                d.grasp_fingers = at_z(d.gripper.fingers(np.asarray(plan["grasp_pose"], float),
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
        derive_part(d, run)
    except Exception as exc:
        d.skip("the part's shape", exc)
    return d


def derive_part(d: Derived, run: RunLog) -> None:
    cfg = d.config
    if cfg.is_mesh_part:    # the perceived outline, carried into the part frame at the perception pose
        per = d.perception
        pose0 = (run.meta.get("object_poses") or {}).get("perception")
        if per is None or not pose0:
            raise ValueError("a mesh part and no perceived outline to show it by")
        x, y, th = float(pose0[0]), float(pose0[1]), float(pose0[2])
        P = contour_points(per.contour) - (x, y)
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
        d.part_polygon = contour_points(contour)


def contour_points(contour, per_span: int = 12) -> np.ndarray:
    return np.asarray(contour.sample(per_span)[1], dtype=float)


def at_z(xy, z: float) -> np.ndarray:
    xy = np.asarray(xy, dtype=float)
    return np.concatenate([xy, np.full((len(xy), 1), z)], axis=1)


def closed(P: np.ndarray) -> np.ndarray:
    return np.vstack([P, P[:1]])


def prism_mesh_arrays(P: np.ndarray, h: float, tris: np.ndarray):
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
def frame_time(run: RunLog, name: str) -> float:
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


def outcome_level(outcome) -> str:
    if outcome in GOOD_OUTCOMES:
        return "INFO"
    if outcome in FAILURE_OUTCOMES:
        return "ERROR"
    return "WARN"


def summary(run: RunLog, d: Derived) -> str:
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
