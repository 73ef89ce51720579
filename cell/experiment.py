"""Error-tolerance experiments: many pick trials under controlled disturbances, caging against baselines,
the planner's prediction against the physics.

A **trial** (:class:`TrialSpec`) is object, gripper, strategy, seed and disturbance: a displacement
(dx, dy, dtheta) of the object after perception, a vibration (cell.pick.Vibration fields) during the
approach and the closing, depth noise of the camera and a calibration error of the camera's believed
pose (tx, ty, yaw). :func:`run_trial` runs it in its own PyBullet client and returns a JSON-able record:
the observed outcome with the distances that decide it, and the planner's predicted outcome for the same
disturbance. Trials are identified by a hash of their spec (:func:`trial_id`), so a rerun of an
experiment skips what is already in its results file.

Strategies (all judged against the same immobilizing grasp, the one the caging planner targets):

* ``caging``: planner.target's maximal-tolerance target inside the grasp's cage (cell.pick.plan_pick).
* ``direct``: the immobilizing grasp's own pose with the fingers opened ``direct_opening`` beyond
  sigma_0 (what a planner without caging does).
* ``naive``: the perceived centroid, theta = 0, opened to sigma_max - ``naive_margin``.

Predictions (codes and names of planner.target): the disturbance the planner is asked about is the
*effective* displacement, the rigid motion of the true object relative to where perception saw it: the
commanded displacement composed with the calibration error's bias (depth noise is not predicted).
Vibration and pushes are predicted through their displacement envelope (cell.disturbance: the extra
translation of the object relative to the gripper while the fingers come down and close, from the
amplitude, frequency, ramp, push force, rate and duration, the object's mass and the table friction):
the outcome is then the one of the whole set 'effective displacement + envelope' (``PREDICTED`` only if
all of it closes into the grasp, ``finger-on-object`` if a finger meets the object anywhere in it), and
the record says what was assumed (``disturbance_model``, ``envelope``, ``predicted_nominal``,
``predicted_any_direction``, ``uncertain``). Below the grasp's puncture opening sigma_1 the prediction
is the cage-slice lookup (``caging``: planner.target.predict; ``direct``: a cage slice at its own opening, refined near the
grasp): inside the cage it is a guarantee; a finger whose disc overlaps the displaced (perceived)
contour, by the exact signed distance, predicts ``finger-on-object`` whatever the slice's raster cell
says. At or above sigma_1 (``naive``) no cage exists and the
prediction is the planner's quasi-static frictionless closing descent (planner.topology.descend) from
the displaced configuration, a model prediction without guarantee. Every record also holds the descent
prediction of every strategy (``predicted_descent``) as a cross-check of the slices.

Displacement units: ``"m"`` gives (dx, dy, dtheta) in m, m, rad; ``"tolerance"`` gives (a, b, c) in
multiples of the caging plan's tolerance t in the planner's metric (dx, dy, L_c dtheta):
dx = a t, dy = b t, dtheta = c t / L_c (so |(a, b, c)| = 1 is the edge of the tolerance ball).

Running many trials: :func:`run_experiment` expands an :class:`Experiment` (from TOML,
:func:`load_experiment`) and runs the missing trials on a pool of spawned worker processes (one PyBullet
client each) or on Ray, appending each record to ``results.jsonl`` (flush + fsync) as it finishes;
:func:`write_summary` writes ``summary.csv`` per strategy, condition and displacement bin.

Frames and units: the table frame (= the perceived contour's frame), metres, radians, seconds.
"""
from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import importlib
import itertools
import json
import logging
import math
import os
import sys
import time
import tomllib
import traceback
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

log = logging.getLogger(__name__)

__all__ = [
    "STRATEGIES", "OBSERVED_CLASSES", "PREDICTED_CLASSES", "ExperimentError", "TrialSpec", "Experiment",
    "trial_id", "run_trial", "load_experiment", "parse_experiment", "run_experiment",
    "RunResult", "read_results", "summarize", "write_summary", "headline", "observed_class", "is_error",
    "calibration_bias", "effective_displacement", "RESULTS_FILE", "SUMMARY_FILE", "METRICS_FILE", "PLANS_DIR",
]

STRATEGIES = ("caging", "direct", "naive")
#: planner.target's outcome names, in code order (PREDICTED, OTHER_GRASP, ESCAPES, FINGER_ON_OBJECT)
PREDICTED_CLASSES = ("predicted-grasp", "other-grasp", "escapes", "finger-on-object")
#: observed outcomes mapped onto the prediction's classes, plus every run that did not end in one of them
OBSERVED_CLASSES = PREDICTED_CLASSES + ("failure",)
_OBSERVED_MAP = {"grasped-predicted": "predicted-grasp", "grasped-other": "other-grasp", "lost": "escapes",
                 "finger-on-object": "finger-on-object"}

RESULTS_FILE = "results.jsonl"
SUMMARY_FILE = "summary.csv"
METRICS_FILE = "metrics.json"
PLANS_DIR = "plans"

#: environment for worker processes: single-threaded BLAS (2 shared cores; also keeps numerics identical
#: between the backends)
_WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
_EPS = 1e-9


class ExperimentError(ValueError):
    """A bad experiment configuration or run request (one line naming the key or the problem)."""


# =========================================================================================== trial spec
def _f(x) -> float:
    return float(x)


def _canon(v):
    """Canonical JSON-able value: tuples -> lists, numpy scalars -> Python, ints kept, dict keys sorted."""
    if isinstance(v, Mapping):
        return {str(k): _canon(v[k]) for k in sorted(v)}
    if isinstance(v, (list, tuple)):
        return [_canon(x) for x in v]
    if isinstance(v, np.ndarray):
        return _canon(v.tolist())
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if math.isfinite(v) else None
    return v


@dataclass(frozen=True)
class TrialSpec:
    """One trial (SI units, table frame).

    object: a planner.shapes name, a ``*.contour.json`` path or a cell.objects mesh name. gripper: a dict
    ``{"kind": ..., optional "sigma_max", "c", physical GripperParams fields}``. strategy: one of
    :data:`STRATEGIES`. seed: seeds the cell (depth noise, vibration, IK). displacement: (dx, dy, dtheta)
    after perception in ``unit`` ("m": m, m, rad; "tolerance": multiples of the caging plan's tolerance
    in (dx, dy, L_c dtheta), see the module doc). vibration: cell.pick.Vibration fields ({} = none).
    depth_noise: camera depth noise std (m). calibration_error: (tx, ty, yaw) (m, m, rad) by which the
    camera's believed pose is off its true one (a shift in the table plane and a turn about the vertical
    through the camera). finger_friction: finger contact friction while approaching and closing.
    direct_opening (m): the direct strategy's opening beyond sigma_0. naive_margin (m): the naive
    strategy's opening below sigma_max. pick: further cell.pick.PickConfig fields (object_pose,
    table_friction, ...)."""

    object: str = "pear"
    gripper: Mapping = field(default_factory=lambda: {"kind": "equilateral"})
    strategy: str = "caging"
    seed: int = 0
    displacement: tuple[float, float, float] = (0.0, 0.0, 0.0)
    unit: str = "m"
    vibration: Mapping = field(default_factory=dict)
    depth_noise: float = 5e-4
    calibration_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    finger_friction: float = 0.0
    direct_opening: float = 0.0015
    naive_margin: float = 0.002
    pick: Mapping = field(default_factory=dict)

    def __post_init__(self):
        s = object.__setattr__
        if self.strategy not in STRATEGIES:
            raise ExperimentError(f"strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}")
        if self.unit not in ("m", "tolerance"):
            raise ExperimentError(f"unit must be 'm' or 'tolerance', got {self.unit!r}")
        if isinstance(self.gripper, str):
            s(self, "gripper", {"kind": self.gripper})
        s(self, "gripper", {k: _f(v) if isinstance(v, int) and not isinstance(v, bool) else v
                            for k, v in _canon(dict(self.gripper)).items()})
        s(self, "vibration", {k: _f(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v
                              for k, v in _canon(dict(self.vibration)).items()})
        s(self, "pick", _float_fields(_canon(dict(self.pick))))
        s(self, "object", str(self.object))
        s(self, "seed", int(self.seed))
        s(self, "displacement", tuple(_f(x) for x in self.displacement))
        s(self, "calibration_error", tuple(_f(x) for x in self.calibration_error))
        for name in ("depth_noise", "finger_friction", "direct_opening", "naive_margin"):
            s(self, name, _f(getattr(self, name)))

    def to_dict(self) -> dict:
        """Canonical JSON-able dict (the input of :func:`trial_id`)."""
        return _canon({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    @classmethod
    def from_dict(cls, d: Mapping) -> "TrialSpec":
        names = {f.name for f in dataclasses.fields(cls)}
        extra = set(d) - names
        if extra:
            raise ExperimentError(f"unknown trial field {sorted(extra)[0]!r}")
        return cls(**dict(d))

    @property
    def id(self) -> str:
        return trial_id(self)

    def pick_config(self, displacement=(0.0, 0.0, 0.0)):
        """The cell.pick.PickConfig of this trial (ConfigError for a bad field)."""
        from .pick import PickConfig

        g = dict(self.gripper)
        return PickConfig(object=self.object, gripper=g, seed=self.seed, finger_friction=self.finger_friction,
                          displacement=tuple(displacement), vibration=dict(self.vibration),
                          depth_noise=self.depth_noise, **dict(self.pick))


def _float_fields(pick: dict) -> dict:
    """PickConfig fields typed float (or tuples of floats) as floats, so that 1 and 1.0 name the same trial."""
    from .pick import PickConfig

    types = {f.name: str(f.type) for f in dataclasses.fields(PickConfig)}
    out = {}
    for k, v in pick.items():
        if "float" in types.get(k, "") and "int" not in types.get(k, ""):
            if isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            elif isinstance(v, list):
                v = [float(x) if isinstance(x, int) and not isinstance(x, bool) else x for x in v]
        out[k] = v
    return out


def trial_id(spec: TrialSpec | Mapping) -> str:
    """Deterministic id of a trial: the first 16 hex digits of the SHA-256 of its canonical spec JSON."""
    if not isinstance(spec, TrialSpec):
        spec = TrialSpec.from_dict(spec)
    text = json.dumps(spec.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# =========================================================================================== geometry helpers
def _rot(th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def calibration_bias(camera_xy, error) -> Callable[[np.ndarray], np.ndarray]:
    """The map true table point -> perceived table point of a straight-down camera whose believed pose is
    off by error = (tx, ty, yaw): perceived = C + t + R(yaw) (P - C), C the camera's (x, y)."""
    C = np.asarray(camera_xy, float)
    t = np.asarray(error[:2], float)
    R = _rot(float(error[2]))

    def bias(P):
        P = np.asarray(P, float)
        return (P - C) @ R.T + C + t

    return bias


def effective_displacement(centroid, displacement, calibration_error, camera_xy) -> tuple[float, float, float]:
    """The true object's rigid motion relative to its perception, in planner.target's convention (turn by
    dtheta about the perceived ``centroid``, then shift by (dx, dy)): the commanded ``displacement``
    (applied to the true object about the perceived centroid) after the calibration bias's inverse."""
    dx, dy, dth = (float(v) for v in displacement)
    tx, ty, yaw = (float(v) for v in calibration_error)
    if tx == ty == yaw == 0.0:
        return dx, dy, dth
    c = np.asarray(centroid, float)
    C = np.asarray(camera_xy, float)
    # perceived -> true (inverse of the bias), then the commanded displacement
    true_c = C + _rot(-yaw) @ (c - C - np.array([tx, ty]))
    moved = c + _rot(dth) @ (true_c - c) + np.array([dx, dy])
    d = moved - c
    return float(d[0]), float(d[1]), float(dth - yaw)


def _metric(d, Lc: float) -> float:
    return float(math.sqrt(d[0] ** 2 + d[1] ** 2 + (Lc * d[2]) ** 2))


# =========================================================================================== plans (cached)
@dataclass(eq=False)
class _Plans:
    """The plans of one perceived scene: the caging PickPlan, each strategy's PickPlan, the direct
    strategy's cage slices, and the prediction maps for the figures."""

    key: str
    caging: Any
    targets: dict
    direct_slices: tuple | None
    maps: dict


_PLAN_CACHE: "OrderedDict[str, _Plans | Exception]" = OrderedDict()
_PLAN_CACHE_SIZE = 8


def _plan_key(state, cfg, spec: TrialSpec) -> str:
    per = state.perception
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(per.finger_contour.control_points, dtype=float).tobytes())
    h.update(np.float64(per.height).tobytes())
    h.update(repr(getattr(per, "outline_height", None)).encode())   # a mesh part's slab height (None: a prism)
    h.update(repr(cfg.params).encode())
    h.update(json.dumps([cfg.target, cfg.sigma_margin, cfg.sigma_tolerance, cfg.fingertip_height,
                         cfg.outline_height, spec.direct_opening, spec.naive_margin]).encode())
    return h.hexdigest()[:16]


def _plan_failure_types():
    from . import pick

    return tuple(t for t in (getattr(pick, "PlanError", None), getattr(pick, "_PlanError", None)) if t)


def _get_plans(state, cfg, spec: TrialSpec) -> _Plans:
    """The scene's plans from the per-process cache, computed on a miss (plan_pick is a pure function of
    the perceived contour and these settings, so the cache does not change any result)."""
    key = _plan_key(state, cfg, spec)
    hit = _PLAN_CACHE.get(key)
    if hit is not None:
        _PLAN_CACHE.move_to_end(key)
        if isinstance(hit, Exception):
            raise hit
        return hit
    try:
        plans = _compute_plans(key, state, cfg, spec)
    except _plan_failure_types() as exc:
        _remember(key, exc)
        raise
    _remember(key, plans)
    return plans


def _remember(key, value) -> None:
    _PLAN_CACHE[key] = value
    while len(_PLAN_CACHE) > _PLAN_CACHE_SIZE:
        _PLAN_CACHE.popitem(last=False)


def _compute_plans(key: str, state, cfg, spec: TrialSpec) -> _Plans:
    from planner.target import cage_slice
    from .pick import PickPlan, plan_pick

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
                                     float("nan"), caging.angle_tolerance, "direct", report, None)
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
                                    float("nan"), caging.angle_tolerance, "naive", report, None)
    plans = _Plans(key, caging, targets, direct_slices, {})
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


def _predict(plans: _Plans, strategy: str, d_eff, env=None) -> dict:
    """The planner's predicted outcome for a strategy's target and the effective displacement (module doc);
    ``env``: the disturbance's cell.disturbance.Envelope (None or zero: the displacement alone)."""
    from planner.target import OUTCOME_NAMES, displaced_gripper_poses, predict
    from planner.topology import descend

    target = plans.targets[strategy]
    report, k = target.report, target.grasp_index
    contour, gripper = report.contour, report.gripper
    centroid = tuple(float(v) for v in contour.centroid)
    pose = displaced_gripper_poses(target.pose, [d_eff], centroid)[0]
    F = gripper.fingers(pose, target.sigma_t)
    clr = float(contour.signed_distance(F)[0].min())
    if clr <= 0:
        code_d, label = 3, None
    else:
        res = descend(contour, gripper, np.r_[pose, target.sigma_t], {}, [gr.grasp for gr in report.grasps])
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
    elif clr <= 0:
        # the slice is a raster (cells of ~0.3 mm): the exact finger-object test decides a finger landing
        code, basis = 3, "cage-slice"
    else:
        code, basis = slice_code, "cage-slice"
    out = {"predicted": OUTCOME_NAMES[code], "predicted_basis": basis,
           "predicted_slice": None if slice_code is None else OUTCOME_NAMES[slice_code],
           "predicted_descent": OUTCOME_NAMES[code_d], "descent_label": label,
           "guaranteed": bool(basis == "cage-slice" and code == 0 and in_cage_level),
           "target_clearance_mm": clr * 1e3,
           "predicted_nominal": OUTCOME_NAMES[code], "disturbance_model": "none", "envelope": None,
           "predicted_any_direction": None, "success_fraction_any_direction": None, "uncertain": False}
    if env is None or env.zero:
        return out
    ev = _envelope_prediction(plans, strategy, d_eff, env, basis)
    code = ev["code"]
    out.update(predicted=OUTCOME_NAMES[code], disturbance_model="envelope", envelope=ev["envelope"],
               predicted_any_direction=OUTCOME_NAMES[ev["code_any"]],
               success_fraction_any_direction=ev["success_fraction"], uncertain=ev["uncertain"],
               guaranteed=bool(basis == "cage-slice" and code == 0 and in_cage_level))
    return out


#: at most this many envelope points per set test (the lattice step doubles until it fits)
_ENVELOPE_MAX_POINTS = 20000
#: shake axes tried when the axis is unknown (evenly spaced in [0, pi))
_ENVELOPE_DIRECTIONS = 36
#: m: an envelope point is clear of the part only if every finger is this far from the perceived outline:
#: planner.target's default target margin (the planner keeps the fingers 0.5 mm clear at the target for
#: the outline's error and the contact detection; the cage slice's free space has no such margin). The
#: displacement alone (zero envelope) keeps the slice's own test, so those predictions are unchanged.
_ENVELOPE_CLEARANCE = 5e-4


def _envelope_code(codes) -> int:
    """One outcome for a set of displacements the object sweeps (or may reach): PREDICTED when every one
    closes into the grasp; else FINGER_ON_OBJECT when a finger meets the object at any of them (the object
    passes there while the fingers come down); else the most frequent of the other outcomes."""
    codes = np.asarray(codes, dtype=np.int64).ravel()
    if codes.size == 0 or (codes == 0).all():
        return 0
    if (codes == 3).any():
        return 3
    return int(np.bincount(codes[codes != 0], minlength=4).argmax())


def _envelope_step(plans: _Plans, strategy: str) -> float:
    """Lattice step (m) of the envelope's set test: half the finest slice cell the strategy's lookups use
    (the caging plan's slices for the descent-based naive strategy)."""
    steps = []
    if strategy == "direct" and plans.direct_slices is not None:
        steps += [s for sl in plans.direct_slices for s in sl.steps[:2]]
    ext = plans.caging.external
    if ext is not None and not steps:
        steps += list(ext.slice.steps[:2]) + (list(ext.fine_slice.steps[:2]) if ext.fine_slice is not None else [])
    return 0.5 * min(steps) if steps else 1.5e-4


def _fit_offsets(make, step: float):
    """make(step) -> offsets; the step doubled until at most _ENVELOPE_MAX_POINTS points."""
    offs = make(step)
    while len(offs) > _ENVELOPE_MAX_POINTS:
        step *= 2.0
        offs = make(step)
    return offs, step


def _envelope_prediction(plans: _Plans, strategy: str, d_eff, env, basis: str) -> dict:
    """The outcome for the effective displacement plus the disturbance's envelope (cell.disturbance):
    a set test of the envelope's translations on the strategy's cage slice with the exact finger test (every
    finger _ENVELOPE_CLEARANCE clear; ``cage-slice``), or closing descents from the envelope's extreme points
    (``descent``: no cage).

    code: the outcome with the envelope as the disturbance gives it (the shake along its known axis);
    code_any: the outcome when the shake axis is unknown (a disc of the shake's radius plus the pushes:
    PREDICTED only if every axis gives it); success_fraction: the fraction of axes that give PREDICTED;
    uncertain: the axes (or, for descents, the extreme points) disagree."""
    from planner.target import displaced_gripper_poses, predict
    from planner.topology import descend

    target = plans.targets[strategy]
    report, k = target.report, target.grasp_index
    contour, gripper = report.contour, report.gripper
    centroid = tuple(float(v) for v in contour.centroid)
    d0 = np.asarray(d_eff, float)
    grasps = [gr.grasp for gr in report.grasps]

    def displaced(offs):
        D = np.repeat(d0[None, :], len(offs), 0)
        D[:, :2] += offs
        return D

    min_clr = [math.inf]

    def sample_codes(offs, descents=False, record=False):
        """Outcome codes of the displacements d_eff + offs: 3 where a finger comes within
        _ENVELOPE_CLEARANCE of the displaced contour (exact signed distance), else the slice lookup, the
        closing descent (``descents``) or, without a slice, 0 (the finger test only)."""
        D = displaced(offs)
        poses = displaced_gripper_poses(target.pose, D, centroid)
        clr = contour.signed_distance(gripper.fingers(poses, target.sigma_t))[0].min(axis=-1)
        if record and len(clr):
            min_clr[0] = min(min_clr[0], float(clr.min()))
        clr = clr - _ENVELOPE_CLEARANCE
        if basis != "cage-slice" and not descents:
            return np.where(clr <= 0, 3, 0).astype(np.int64)
        if descents:
            codes = np.full(len(D), 3, dtype=np.int64)
            for i in np.flatnonzero(clr > 0):
                lab = int(descend(contour, gripper, np.r_[poses[i], target.sigma_t], {}, grasps).label)
                codes[i] = 0 if lab == k else (1 if lab >= 0 else 2)
            return codes
        if strategy == "caging":
            sl = predict(target.external, D)
        else:
            sl = _slices_predict(plans.direct_slices, k, poses)
        return np.where(clr <= 0, 3, sl).astype(np.int64)

    h0 = _envelope_step(plans, strategy)
    info = env.to_dict()
    if basis == "cage-slice":
        offs, h = _fit_offsets(env.offsets, h0)
        code = _envelope_code(sample_codes(offs, record=True))
        n_samples = len(offs)
        if env.shake > 0:
            per_dir = []
            for kd in range(_ENVELOPE_DIRECTIONS):
                a = math.pi * kd / _ENVELOPE_DIRECTIONS
                o, _ = _fit_offsets(lambda s, a=a: _set_offsets(a, -env.shake, env.shake, env.push, s), h0)
                per_dir.append(_envelope_code(sample_codes(o)))
            per_dir = np.asarray(per_dir)
        else:                      # pushes only: the envelope is a disc whatever the axis
            per_dir = np.asarray([code])
        frac = float((per_dir == 0).mean())
        code_any = _envelope_code(per_dir)
        uncertain = bool(0.0 < frac < 1.0)
    else:
        # no cage: closing descents from the envelope's extreme points (the segment's ends, a ring of 8 on a
        # disc) and the displacement itself; a finger test on the whole envelope's cover
        offs, h = _fit_offsets(env.offsets, h0)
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
        code = 3 if touch else _envelope_code(codes)
        codes_any = np.r_[codes, sample_codes(np.asarray(ring), descents=True)] if env.known_direction else codes
        touch_any = bool((sample_codes(_fit_offsets(lambda s: _set_offsets(None, 0.0, 0.0, env.radius, s), h0)[0])
                          == 3).any())
        code_any = 3 if touch_any else _envelope_code(codes_any)
        frac = 0.0 if touch_any else float((codes_any == 0).mean())
        uncertain = bool(len(set(codes_any.tolist())) > 1)
        n_samples = len(offs)
    info.update(samples=int(n_samples), step_mm=h * 1e3, min_clearance_mm=min_clr[0] * 1e3,
                clearance_margin_mm=_ENVELOPE_CLEARANCE * 1e3)
    return {"code": int(code), "code_any": int(code_any), "success_fraction": frac, "uncertain": uncertain,
            "envelope": info}


def _set_offsets(direction, lo, hi, radius, step):
    from .disturbance import set_offsets

    return set_offsets(direction, lo, hi, radius, step)


def _disturbance_envelope(cfg, cell):
    """The cell.disturbance.Envelope of the trial's vibration and pushes (None when there are none): the
    object's true mass from the simulator, the object-table friction of the config (the object's own friction
    is 1, PyBullet multiplies them), the shake axis the config gives or, when it leaves it open, the one the
    cell drew for this trial (part of the disturbance the experiment applies, like the displacement)."""
    from .disturbance import envelope

    vib = cfg.vibration
    if not vib.active:
        return None
    mass = float(cfg.object_mass)
    try:
        from ._bullet import import_pybullet

        mass = float(import_pybullet().getDynamicsInfo(cell.object, -1, physicsClientId=cell.sim.client)[0])
    except Exception:                                   # a cell without a PyBullet body: the config's mass
        pass
    drawn = float(cell.shake_dir) if vib.shaking and vib.direction is None else None
    return envelope(vib, table_friction=cfg.table_friction, mass=mass, direction=drawn, time_step=cfg.time_step)


def _prediction_maps(plans: _Plans) -> dict:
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
    maps = {"grid": g, "caging": predict(ext, disp).reshape(DX.shape).astype(np.int8),
            "tolerance": ext.tolerance, "tolerance_xy": ext.tolerance_xy, "tolerance_theta": ext.tolerance_theta,
            "char_length": ext.char_length, "sigma0": cp.sigma0,
            "sigma1": cp.sigma1 if cp.sigma1 is not None else float("nan"), "sigma_t": cp.sigma_t}
    if plans.direct_slices is not None:
        t = plans.targets["direct"]
        poses = displaced_gripper_poses(t.pose, disp, tuple(t.report.contour.centroid))
        maps["direct"] = _slices_predict(plans.direct_slices, t.grasp_index, poses).reshape(DX.shape).astype(np.int8)
        maps["sigma_direct"] = t.sigma_t
    return maps


# =========================================================================================== one trial
def observed_class(outcome: str | None) -> str:
    """An observed cell.pick outcome value mapped onto :data:`OBSERVED_CLASSES`."""
    return _OBSERVED_MAP.get(outcome or "", "failure")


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
    """A cell.interfaces.Camera: the cell's camera, perceived through the believed (biased) calibration."""

    def __init__(self, camera, calibration):
        self._camera, self._calibration = camera, calibration

    @property
    def calibration(self):
        return self._calibration

    def capture(self):
        return self._camera.capture()


def _perceive(cell, calibration_error, camera_xy):
    """Render the true camera, perceive with the believed (biased) calibration. Returns a
    cell.pick.PerceptionState whose ``true_pose`` is the object pose as the perception saw it (the
    true pose through the bias), so that the evaluation's 'motion since perception' includes the bias."""
    from .pick import perceive_object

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
    from .interfaces import CellHardware
    from .pick import apply_displacement, build_cell
    from .pipeline import PlanError, run_pipeline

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
            plans = _get_plans(state, cfg, spec)
        except _plan_failure_types() as exc:
            raise PlanError(str(exc)) from None
        rec["plan_key"] = plans.key
        rec["plan"] = _plan_summary(plans.caging)
        rec["plan"]["outline_height"] = getattr(state.perception, "outline_height", None)   # m; None: a prism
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
                m = _metric(d_eff, Lc)
                dist.update(magnitude=m, magnitude_rel=m / ext.tolerance if ext.tolerance > 0 else None,
                            magnitude_cmd=_metric(d_cmd, Lc))
            t1 = time.perf_counter()
            rec["prediction"] = _predict(plans, spec.strategy, d_eff, _disturbance_envelope(cfg, cell))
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
    from .sim import TABLE_CENTRE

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
    pred = rec["prediction"]["predicted"] if rec.get("prediction") else None
    rec["agree"] = bool(pred is not None and pred == rec["observed_class"])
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
    target_clearance_mm), agree, error (None, or "Type: message" when the trial crashed, with
    ``traceback``), timing (wall seconds, per phase, worker pid: the only non-reproducible part).
    ``trial_fn`` replaces the trial body (for tests): it gets the TrialSpec and returns record fields."""
    t0 = time.perf_counter()
    spec_obj = spec if isinstance(spec, TrialSpec) else TrialSpec.from_dict(spec)
    base = {"id": trial_id(spec_obj), "spec": spec_obj.to_dict(), "strategy": spec_obj.strategy,
            "seed": spec_obj.seed}
    try:
        body = (trial_fn or _trial_body)(spec_obj)
        timings = body.pop("_timings", {})
        rec = {**base, **_canon(body), "error": None}
    except Exception as exc:
        timings = {}
        rec = _error_record(base, f"{type(exc).__name__}: {_first_line(exc)}",
                            "".join(traceback.format_exception(exc)[-6:]))
    rec["timing"] = {"wall_s": time.perf_counter() - t0, "phases": _canon(timings), "worker": os.getpid()}
    return rec


def _first_line(exc: BaseException) -> str:
    s = str(exc)
    return s.splitlines()[0] if s else ""


def _error_record(base: Mapping, error: str, tb: str | None = None) -> dict:
    rec = dict(base)
    rec.update(observed="error", observed_class="failure", reason=error, distances={}, disturbance=None,
               plan=None, target=None, prediction=None, plan_key=None, agree=False, error=error)
    if tb:
        rec["traceback"] = tb
    return rec


def _execute(spec_dict: dict, trial_fn_path: str | None = None, have: frozenset = frozenset()) -> tuple[dict, dict]:
    """Worker entry: (record, extras); extras carry the trial's plan's prediction maps (for the figures)
    unless the runner already ``have`` them."""
    try:
        fn = _import_callable(trial_fn_path) if trial_fn_path else None
    except Exception as exc:   # an unimportable trial function fails its trials, not the worker
        return _crash(spec_dict, f"cannot import the trial function {trial_fn_path!r}: {type(exc).__name__}: "
                                 f"{_first_line(exc)}"), {}
    rec = run_trial(spec_dict, fn)
    extras = {}
    key = rec.get("plan_key")
    hit = _PLAN_CACHE.get(key) if key else None
    if key not in have and isinstance(hit, _Plans) and hit.maps:
        extras["maps"] = {key: hit.maps}
    return rec, extras


def _import_callable(path: str) -> Callable:
    mod, _, name = path.partition(":")
    if not name:
        raise ExperimentError(f"trial function must be 'module:function', got {path!r}")
    return getattr(importlib.import_module(mod), name)


# =========================================================================================== experiments
_TOP_KEYS = {"name", "description", "grid", "displacement", "strategy", "pick", "run", "summary"}
_GRID_KEYS = {"objects", "grippers", "strategies", "seeds", "finger_friction", "depth_noise", "vibration",
              "calibration_error"}
_DISP_KEYS = {"mode", "unit", "magnitudes", "directions", "direction_offset_deg", "displacements", "samples",
              "min_magnitude", "max_magnitude", "rotation", "sample_seed"}
_STRATEGY_KEYS = {"direct_opening", "naive_margin"}
_RUN_KEYS = {"workers", "trial_timeout"}
_SUMMARY_KEYS = {"bins"}
_VIBRATION_KEYS = {"amplitude", "frequency", "direction", "push_force", "push_rate", "push_duration", "ramp"}
#: PickConfig fields an experiment sets itself (not allowed in [pick])
_PICK_RESERVED = {"object", "gripper", "seed", "displacement", "vibration", "depth_noise", "finger_friction",
                  "sigma_max", "c", "images_dir", "gui"}


@dataclass(frozen=True)
class Experiment:
    """An expanded experiment: its name, the trials (deduplicated, in run order), the displacement unit,
    the summary's bin edges, default workers and the per-trial timeout (s, None = none), and the source."""

    name: str
    description: str
    trials: tuple[TrialSpec, ...]
    unit: str
    bins: tuple[float, ...]
    workers: int | None
    trial_timeout: float | None
    source: str = ""


def _err(where: str, msg: str) -> ExperimentError:
    return ExperimentError(f"{where}{msg}")


def _check_keys(table: Mapping, known: set, name: str, where: str) -> None:
    if not isinstance(table, Mapping):
        raise _err(where, f"[{name}] must be a table")
    for k in table:
        if k not in known:
            raise _err(where, f"unknown key {name}.{k} (known: {', '.join(sorted(known))})")


def _num(v, key: str, where: str, lo=None, hi=None, strict_lo=False, integer=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise _err(where, f"{key} must be {'an integer' if integer else 'a number'}, got {v!r}")
    if not math.isfinite(v):
        raise _err(where, f"{key} must be finite, got {v!r}")
    if lo is not None and (v < lo or (strict_lo and v == lo)):
        raise _err(where, f"{key} must be {'>' if strict_lo else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise _err(where, f"{key} must be <= {hi:g}, got {v:g}")
    return int(v) if integer else float(v)


def _list(v, key: str, where: str, allow_scalar=True) -> list:
    if isinstance(v, list):
        if not v:
            raise _err(where, f"{key} must not be empty")
        return v
    if allow_scalar:
        return [v]
    raise _err(where, f"{key} must be a list, got {v!r}")


def _triple(v, key: str, where: str) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise _err(where, f"{key} must be 3 numbers [x, y, theta], got {v!r}")
    return tuple(_num(x, f"{key}[{i}]", where) for i, x in enumerate(v))


def load_experiment(path: str | os.PathLike) -> Experiment:
    """Read and validate an experiment TOML file (ExperimentError with one line naming the key)."""
    path = Path(path)
    where = f"{path}: "
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ExperimentError(f"{path}: no such file") from None
    except OSError as exc:
        raise ExperimentError(f"{path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentError(f"{path}: not valid TOML ({_first_line(exc)})") from None
    return parse_experiment(data, where=where, base_dir=path.parent, source=str(path))


def parse_experiment(data: Mapping, *, where: str = "", base_dir: str | os.PathLike | None = None,
                     source: str = "") -> Experiment:
    """Validate an experiment given as the TOML's dict (see configs/quick.toml for the schema)."""
    from .pick import ConfigError, PickConfig

    _check_keys(data, _TOP_KEYS, "experiment", where)
    for k in _TOP_KEYS - {"name", "description"}:
        if k in data and not isinstance(data[k], Mapping):
            raise _err(where, f"[{k}] must be a table")
    name = data.get("name", Path(source).stem if source else "experiment")
    if not isinstance(name, str) or not name:
        raise _err(where, f"name must be a non-empty string, got {name!r}")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise _err(where, "description must be a string")
    grid = data.get("grid", {})
    _check_keys(grid, _GRID_KEYS, "grid", where)
    disp = data.get("displacement", {})
    _check_keys(disp, _DISP_KEYS, "displacement", where)
    strat = data.get("strategy", {})
    _check_keys(strat, _STRATEGY_KEYS, "strategy", where)
    run = data.get("run", {})
    _check_keys(run, _RUN_KEYS, "run", where)
    summ = data.get("summary", {})
    _check_keys(summ, _SUMMARY_KEYS, "summary", where)
    pick = dict(data.get("pick", {}))
    pick_fields = {f.name for f in dataclasses.fields(PickConfig)}
    for k in pick:
        if k in _PICK_RESERVED:
            raise _err(where, f"pick.{k} is set by the experiment ([grid] or the strategies), not in [pick]")
        if k not in pick_fields:
            raise _err(where, f"unknown key pick.{k} (a cell.pick.PickConfig field)")

    # ---- grid axes
    objects = [str(_path_or_name(o, base_dir, where))
               for o in _list(grid.get("objects", ["pear"]), "grid.objects", where)]
    grippers = []
    for i, g in enumerate(_list(grid.get("grippers", ["equilateral"]), "grid.grippers", where)):
        if isinstance(g, str):
            grippers.append({"kind": g})
        elif isinstance(g, Mapping) and "kind" in g:
            grippers.append(dict(g))
        else:
            raise _err(where, f"grid.grippers[{i}] must be a kind name or a table with 'kind', got {g!r}")
    strategies = _list(grid.get("strategies", list(STRATEGIES)), "grid.strategies", where)
    for i, s in enumerate(strategies):
        if s not in STRATEGIES:
            raise _err(where, f"grid.strategies[{i}] must be one of {', '.join(STRATEGIES)}, got {s!r}")
    seeds_v = grid.get("seeds", [0])
    if isinstance(seeds_v, int) and not isinstance(seeds_v, bool):
        seeds = list(range(_num(seeds_v, "grid.seeds", where, 1, 100000, integer=True)))
    else:
        seeds = [_num(s, f"grid.seeds[{i}]", where, 0, 2 ** 32 - 1, integer=True)
                 for i, s in enumerate(_list(seeds_v, "grid.seeds", where))]
    frictions = [_num(v, f"grid.finger_friction[{i}]", where, 0.0, 5.0)
                 for i, v in enumerate(_list(grid.get("finger_friction", [0.0]), "grid.finger_friction", where))]
    noises = [_num(v, f"grid.depth_noise[{i}]", where, 0.0, 0.01)
              for i, v in enumerate(_list(grid.get("depth_noise", [5e-4]), "grid.depth_noise", where))]
    vibs = []
    for i, v in enumerate(_list(grid.get("vibration", [{}]), "grid.vibration", where)):
        key = f"grid.vibration[{i}]"
        if not isinstance(v, Mapping):
            raise _err(where, f"{key} must be a table like {{amplitude = 0.001, frequency = 5.0}}, got {v!r}")
        for k in v:
            if k not in _VIBRATION_KEYS:
                raise _err(where, f"unknown key {key}.{k} (known: {', '.join(sorted(_VIBRATION_KEYS))})")
        vibs.append({k: _num(x, f"{key}.{k}", where) for k, x in v.items()})
    cal_v = grid.get("calibration_error", [[0.0, 0.0, 0.0]])
    if isinstance(cal_v, list) and cal_v and not isinstance(cal_v[0], list):
        cal_v = [cal_v]
    cals = [_triple(v, f"grid.calibration_error[{i}]", where)
            for i, v in enumerate(_list(cal_v, "grid.calibration_error", where))]
    for i, c in enumerate(cals):
        if math.hypot(c[0], c[1]) > 0.02 or abs(c[2]) > 0.2:
            raise _err(where, f"grid.calibration_error[{i}] = {list(c)} is implausibly large (|tx, ty| <= 0.02 m, "
                              "|yaw| <= 0.2 rad)")

    # ---- displacements
    unit, displacements, nominal = _displacements(disp, where)
    direct_opening = _num(strat.get("direct_opening", 0.0015), "strategy.direct_opening", where, 0.0, 0.02,
                          strict_lo=True)
    naive_margin = _num(strat.get("naive_margin", 0.002), "strategy.naive_margin", where, 0.0, 0.05)
    workers = run.get("workers")
    if workers is not None:
        workers = _num(workers, "run.workers", where, 0, 256, integer=True)
    timeout = run.get("trial_timeout", 600.0)
    timeout = None if timeout == 0 else _num(timeout, "run.trial_timeout", where, 0.0, 86400.0, strict_lo=True)
    if "bins" in summ:
        bins = [_num(b, f"summary.bins[{i}]", where, 0.0)
                for i, b in enumerate(_list(summ["bins"], "summary.bins", where, False))]
        if len(bins) < 2 or any(b2 <= b1 for b1, b2 in zip(bins, bins[1:])):
            raise _err(where, "summary.bins must be at least two increasing edges")
    else:
        bins = _default_bins(nominal, disp.get("mode", "grid"))

    # ---- validate each scene once through PickConfig (its messages name the field)
    for obj, grip, fr, nz, vib in itertools.product(objects, grippers, frictions, noises, vibs):
        try:
            TrialSpec(object=obj, gripper=grip, finger_friction=fr, depth_noise=nz, vibration=vib,
                      pick=pick).pick_config()
        except ConfigError as exc:
            raise _err(where, f"{_which(exc)}{_first_line(exc)}") from None
        except TypeError as exc:
            raise _err(where, f"pick: {_first_line(exc)}") from None

    trials = []
    seen = set()
    for obj, grip, fr, nz, cal, vib, seed in itertools.product(objects, grippers, frictions, noises, cals, vibs, seeds):
        for d in displacements:
            for s in strategies:
                t = TrialSpec(object=obj, gripper=grip, strategy=s, seed=seed, displacement=d, unit=unit,
                              vibration=vib, depth_noise=nz, calibration_error=cal, finger_friction=fr,
                              direct_opening=direct_opening, naive_margin=naive_margin, pick=pick)
                tid = t.id
                if tid not in seen:
                    seen.add(tid)
                    trials.append(t)
    return Experiment(name=name, description=desc, trials=tuple(trials), unit=unit, bins=tuple(bins),
                      workers=workers, trial_timeout=timeout, source=source)


def _which(exc) -> str:
    """The config key a PickConfig error message is about (its messages start with the field's name)."""
    msg = str(exc)
    if msg.startswith(("vibration", "push")):
        return "grid.vibration: "
    if msg.startswith(("gripper", "unknown gripper", "c (finger spacing)")):
        return "grid.grippers: "
    if msg.startswith(("unknown object", "contour file", "bad contour", "object must")):
        return "grid.objects: "
    return "pick: "


def _path_or_name(o, base_dir, where) -> str:
    """A grid.objects entry with a relative file path resolved against the config's folder (a part spec's
    ``?scale=...&density=...`` suffix kept); names (``pear``, ``teddy``, ``random_urdfs/004``) unchanged."""
    if not isinstance(o, str) or not o:
        raise _err(where, f"grid.objects entries must be names or contour file paths, got {o!r}")
    src, sep, query = o.partition("?")
    if (src.endswith(".json") or "/" in src or "." in Path(src).name) and base_dir is not None \
            and not Path(src).is_absolute():
        cand = Path(base_dir) / src
        if cand.exists():
            return str(cand.resolve()) + sep + query
    return o


def _displacements(disp: Mapping, where: str):
    """(unit, displacement triples, nominal magnitudes) from the [displacement] table."""
    mode = disp.get("mode", "grid")
    if mode not in ("grid", "random", "list"):
        raise _err(where, f"displacement.mode must be 'grid', 'random' or 'list', got {mode!r}")
    unit = disp.get("unit", "tolerance" if mode != "list" else "m")
    if unit not in ("tolerance", "m"):
        raise _err(where, f"displacement.unit must be 'tolerance' or 'm', got {unit!r}")
    hi = 20.0 if unit == "tolerance" else 0.05
    allowed = {"grid": {"mode", "unit", "magnitudes", "directions", "direction_offset_deg"},
               "random": {"mode", "unit", "samples", "min_magnitude", "max_magnitude", "rotation", "sample_seed"},
               "list": {"mode", "unit", "displacements"}}[mode]
    for k in disp:
        if k not in allowed:
            raise _err(where, f"displacement.{k} does not apply to mode {mode!r} (keys: {', '.join(sorted(allowed))})")
    if mode == "list":
        if "displacements" not in disp:
            raise _err(where, "displacement.displacements is required for mode 'list'")
        ds = [_triple(v, f"displacement.displacements[{i}]", where)
              for i, v in enumerate(_list(disp["displacements"], "displacement.displacements", where, False))]
        for i, d in enumerate(ds):
            if unit == "m" and (math.hypot(d[0], d[1]) > 0.05 or abs(d[2]) > math.pi):
                raise _err(where, f"displacement.displacements[{i}] = {list(d)} is too large (|dx, dy| <= 0.05 m, "
                                  "|dtheta| <= pi)")
        return unit, ds, sorted({float(np.linalg.norm(d)) for d in ds})
    if mode == "grid":
        mags = [_num(v, f"displacement.magnitudes[{i}]", where, 0.0, hi)
                for i, v in enumerate(_list(disp.get("magnitudes", [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]),
                                            "displacement.magnitudes", where))]
        dirs_v = disp.get("directions", 8)
        off = math.radians(_num(disp.get("direction_offset_deg", 0.0), "displacement.direction_offset_deg", where))
        if isinstance(dirs_v, int) and not isinstance(dirs_v, bool):
            n = _num(dirs_v, "displacement.directions", where, 1, 360, integer=True)
            dirs = [(math.cos(off + 2 * math.pi * i / n), math.sin(off + 2 * math.pi * i / n), 0.0) for i in range(n)]
        else:
            dirs = []
            for i, v in enumerate(_list(dirs_v, "displacement.directions", where, False)):
                u = np.array(_triple(v, f"displacement.directions[{i}]", where))
                nu = float(np.linalg.norm(u))
                if nu == 0:
                    raise _err(where, f"displacement.directions[{i}] must not be zero")
                dirs.append(tuple(u / nu))
        ds, seen = [], set()
        for r in mags:
            for u in dirs:
                d = tuple(float(r * x) for x in u)
                key = tuple(round(x, 12) for x in d)
                if key not in seen:
                    seen.add(key)
                    ds.append(d)
        return unit, ds, sorted(set(mags))
    n = _num(disp.get("samples", 50), "displacement.samples", where, 1, 100000, integer=True)
    lo = _num(disp.get("min_magnitude", 0.0), "displacement.min_magnitude", where, 0.0, hi)
    top = _num(disp.get("max_magnitude", 2.5 if unit == "tolerance" else 0.01), "displacement.max_magnitude", where,
               0.0, hi)
    if top < lo:
        raise _err(where, "displacement.max_magnitude must be >= min_magnitude")
    rot = disp.get("rotation", False)
    if not isinstance(rot, bool):
        raise _err(where, f"displacement.rotation must be true or false, got {rot!r}")
    seed = _num(disp.get("sample_seed", 0), "displacement.sample_seed", where, 0, 2 ** 32 - 1, integer=True)
    rng = np.random.default_rng(seed)
    r = rng.uniform(lo, top, n)
    if rot:
        u = rng.normal(size=(n, 3))
    else:
        a = rng.uniform(0.0, 2 * math.pi, n)
        u = np.c_[np.cos(a), np.sin(a), np.zeros(n)]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if unit == "m" and rot:
        raise _err(where, "displacement.rotation needs unit 'tolerance' (the metric's L_c comes from the plan)")
    return unit, [tuple(float(x) for x in r[i] * u[i]) for i in range(n)], []


def _default_bins(nominal: list, mode: str) -> list:
    """Bin edges: one bin per grid magnitude (edges halfway between them), else bins of 0.25 (tolerances)."""
    if mode == "grid" and nominal:
        m = sorted(nominal)
        if len(m) == 1:
            return [0.0, m[0] + max(m[0], 1e-3)]
        mids = [(a + b) / 2 for a, b in zip(m, m[1:])]
        return [0.0] + mids + [m[-1] + (m[-1] - mids[-1])]
    return []   # filled from the data (see summarize)


# =========================================================================================== results file
def read_results(path: str | os.PathLike, repair: bool = False) -> list[dict]:
    """Records of a results JSONL file (last record per id wins). An incomplete last line (a run killed
    mid-write) is ignored, and cut off when ``repair`` is set; other unreadable lines are skipped."""
    path = Path(path)
    if not path.exists():
        return []
    raw = path.read_bytes()
    cut = raw.rfind(b"\n") + 1
    if cut < len(raw):
        log.warning("%s: ignoring an incomplete last line (%d bytes)", path, len(raw) - cut)
        if repair:
            with open(path, "r+b") as fh:
                fh.truncate(cut)
                fh.flush()
                os.fsync(fh.fileno())
    out: dict[str, dict] = {}
    for n, line in enumerate(raw[:cut].splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            tid = rec["id"]
        except (ValueError, KeyError, TypeError):
            log.warning("%s:%d: unreadable record skipped", path, n)
            continue
        if tid in out:
            log.warning("%s:%d: trial %s appears twice; keeping the later record", path, n, tid)
        out[tid] = rec
    return list(out.values())


class _Writer:
    """Appends records to the JSONL file: one line each, flushed and fsynced before the next."""

    def __init__(self, path: Path):
        self.fh = open(path, "ab")

    def write(self, rec: dict) -> None:
        self.fh.write((json.dumps(rec, sort_keys=True, allow_nan=False) + "\n").encode())
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


@contextlib.contextmanager
def _lock(out: Path):
    import fcntl

    fh = open(out / ".lock", "w")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ExperimentError(f"{out} is in use by another run of an experiment") from None
        yield
    finally:
        fh.close()


# =========================================================================================== backends
def _silence_pybullet_banner() -> None:
    """Import pybullet with its build banner silenced (see cell._bullet: the one place that does it)."""
    from ._bullet import import_pybullet

    import_pybullet()


def _worker_main(conn, trial_fn_path: str | None) -> None:
    """Worker process loop: receive (index, spec dict, known plan keys), send (index, (record, extras));
    None ends it."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)       # workers print nothing on stdout (PyBullet's C-level messages)
        os.close(devnull)
    except OSError:
        pass
    _silence_pybullet_banner()
    logging.basicConfig(level=logging.WARNING, format="worker %(process)d: %(levelname)s %(name)s: %(message)s")
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        i, spec, have = task
        out = _execute(spec, trial_fn_path, have)
        try:
            conn.send((i, out))
        except (BrokenPipeError, OSError):
            return


class _Proc:
    def __init__(self, ctx, trial_fn_path):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, trial_fn_path), daemon=True)
        self.proc.start()
        child.close()
        self.task = None      # (index, spec dict)
        self.started = 0.0

    def give(self, task, have) -> None:
        self.task = task
        self.started = time.monotonic()
        self.conn.send((task[0], task[1], frozenset(have)))

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.proc.kill()
        else:
            try:
                self.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=5)
        self.conn.close()


def _local_backend(tasks: list, workers: int, trial_fn_path: str | None, timeout: float | None,
                   have: set) -> Iterator[tuple[dict, dict]]:
    """Run tasks (spec dicts) on ``workers`` spawned processes; yields (record, extras) as they finish.
    A worker that dies or exceeds ``timeout`` (wall seconds) yields an error record for its trial and
    is replaced. ``have``: plan keys whose maps the caller holds (read at each dispatch)."""
    import multiprocessing as mp
    from multiprocessing.connection import wait

    if workers == 0:
        for spec in tasks:
            yield _execute(spec, trial_fn_path, frozenset(have))
        return
    for k, v in _WORKER_ENV.items():
        os.environ.setdefault(k, v)
    ctx = mp.get_context("spawn")
    queue = deque(enumerate(tasks))
    procs = [_Proc(ctx, trial_fn_path) for _ in range(min(workers, len(tasks)))]
    try:
        for w in procs:
            if queue:
                w.give(queue.popleft(), have)
        while any(w.task is not None for w in procs):
            busy = [w for w in procs if w.task is not None]
            ready = set(wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=1.0))
            for idx, w in enumerate(list(procs)):
                if w.task is None:
                    continue
                result = None
                if w.conn in ready:
                    try:
                        _, result = w.conn.recv()
                    except (EOFError, OSError):
                        result = None
                if result is None and (w.conn in ready or w.proc.sentinel in ready):
                    w.proc.join(timeout=5)
                    code = w.proc.exitcode
                    result = (_crash(w.task[1], f"worker process died (exit code {code}) while running this trial"), {})
                    w.task = None
                    w.stop(kill=True)
                    w = procs[idx] = _Proc(ctx, trial_fn_path)
                elif result is None and timeout is not None and time.monotonic() - w.started > timeout:
                    result = (_crash(w.task[1], f"trial timed out after {timeout:g} s (worker killed)"), {})
                    w.task = None
                    w.stop(kill=True)
                    w = procs[idx] = _Proc(ctx, trial_fn_path)
                if result is not None:
                    w.task = None
                    yield result
                    if queue:
                        w.give(queue.popleft(), have)
    finally:
        for w in procs:
            w.stop(kill=w.task is not None)


def _crash(spec: Mapping, error: str) -> dict:
    spec_obj = TrialSpec.from_dict(spec)
    base = {"id": trial_id(spec_obj), "spec": spec_obj.to_dict(), "strategy": spec_obj.strategy,
            "seed": spec_obj.seed}
    rec = _error_record(base, error)
    rec["timing"] = {"wall_s": None, "phases": {}, "worker": None}
    return rec


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ExperimentError("the ray backend needs the 'ray' package: pip install 'caging-pick-cell[ray]'") from None
    return ray


def _ray_backend(tasks: list, workers: int | None, trial_fn_path: str | None, timeout: float | None,
                 address: str | None, have: set) -> Iterator[tuple[dict, dict]]:
    """Run tasks as Ray tasks (one CPU each) on a local Ray instance (``workers`` CPUs) or the cluster at
    ``address``; yields (record, extras) as they finish. Failed or timed-out tasks yield error records."""
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        kw = dict(include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": dict(_WORKER_ENV)})
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=workers or os.cpu_count(), object_store_memory=200 * 1024 ** 2, **kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_execute)
        cpus = int(ray.cluster_resources().get("CPU", workers or 1))
        window = max(1, 2 * cpus)
        queue = deque(tasks)
        flight: dict = {}
        while queue or flight:
            while queue and len(flight) < window:
                spec = queue.popleft()
                flight[remote.remote(spec, trial_fn_path, frozenset(have))] = (spec, time.monotonic())
            ready, _ = ray.wait(list(flight), num_returns=1, timeout=1.0)
            for ref in ready:
                spec, _t = flight.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as exc:  # RayTaskError, WorkerCrashedError, TaskCancelledError
                    yield _crash(spec, f"ray task failed: {type(exc).__name__}: {_first_line(exc)}"), {}
            if timeout is not None:
                now = time.monotonic()
                for ref, (spec, t0) in list(flight.items()):
                    if now - t0 > timeout + 2 * len(flight):   # queued tasks wait: be generous
                        ray.cancel(ref, force=True)
                        flight.pop(ref)
                        yield _crash(spec, f"trial timed out after {timeout:g} s (ray task cancelled)"), {}
    finally:
        if started:
            ray.shutdown()


def _ray_execute(spec: dict, trial_fn_path: str | None, have: frozenset):
    _silence_pybullet_banner()
    return _execute(spec, trial_fn_path, have)


# =========================================================================================== runner
@dataclass(frozen=True)
class RunResult:
    """What a run did: total trials of the experiment, already done before, run now, errors among those
    run now, wall seconds of the run, and the output files."""

    total: int
    skipped: int
    ran: int
    errors: int
    wall_s: float
    results: Path
    summary: Path
    figures: tuple[Path, ...] = ()

    @property
    def trials_per_minute(self) -> float:
        return 60.0 * self.ran / self.wall_s if self.wall_s > 0 else float("nan")


def run_experiment(experiment: Experiment | str | os.PathLike, out: str | os.PathLike, *, workers: int | None = None,
                   backend: str = "local", address: str | None = None, retry_failed: bool = False,
                   limit: int | None = None, progress: bool | None = None, figures: bool = True,
                   trial_fn: str | None = None) -> RunResult:
    """Run the experiment's missing trials and write results.jsonl, summary.csv, metrics.json, plans/ and
    the figures into ``out``.

    workers: worker processes (local) or CPUs of a local Ray instance (default: the config's [run] workers,
    else os.cpu_count()); 0 runs the trials in this process (local backend only). backend: 'local' or
    'ray' (``address``: an existing Ray cluster). retry_failed: rerun trials whose record has an error
    (their old records are removed first). limit: run at most this many of the missing trials.
    progress: tqdm bar (None: only on a terminal). trial_fn: 'module:function' replacing the trial body
    (tests). Resuming: trials whose id is in results.jsonl are skipped, so a killed run continues where
    it stopped, and nothing is lost or duplicated."""
    if not isinstance(experiment, Experiment):
        experiment = load_experiment(experiment)
    if backend not in ("local", "ray"):
        raise ExperimentError(f"backend must be 'local' or 'ray', got {backend!r}")
    if address and backend != "ray":
        raise ExperimentError("--address applies only to the ray backend")
    if backend == "ray":
        _import_ray()
    if workers is None:
        workers = experiment.workers if experiment.workers is not None else (os.cpu_count() or 1)
    if workers < 0 or (backend == "ray" and workers == 0):
        raise ExperimentError(f"workers must be >= {1 if backend == 'ray' else 0}, got {workers}")
    if limit is not None and limit < 0:
        raise ExperimentError(f"limit must be >= 0, got {limit}")
    if trial_fn is not None:
        try:
            _import_callable(trial_fn)
        except ExperimentError:
            raise
        except Exception as exc:
            raise ExperimentError(f"cannot import the trial function {trial_fn!r}: {_first_line(exc)}") from None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res_path = out / RESULTS_FILE
    t_start = time.perf_counter()
    with _lock(out):
        records = read_results(res_path, repair=True)
        if retry_failed:
            failed = {r["id"] for r in records if r.get("error")}
            if failed:
                records = [r for r in records if r["id"] not in failed]
                _rewrite(res_path, records)
                log.info("retrying %d failed trial(s)", len(failed))
        done = {r["id"] for r in records}
        wanted = {t.id for t in experiment.trials}
        foreign = done - wanted
        if foreign:
            log.warning("%s holds %d record(s) of trials not in this experiment (kept, left out of the summary)",
                        res_path, len(foreign))
        todo = [t for t in experiment.trials if t.id not in done]
        if limit is not None:
            todo = todo[:limit]
        skipped = len(wanted & done)
        (out / "experiment.json").write_text(json.dumps(
            {"name": experiment.name, "description": experiment.description, "source": experiment.source,
             "unit": experiment.unit, "bins": list(experiment.bins), "n_trials": len(experiment.trials)}, indent=1))
        log.info("%s: %d trials, %d done, %d to run on %s (%d workers)", experiment.name, len(experiment.trials),
                 skipped, len(todo), backend, workers)
        tasks = [t.to_dict() for t in todo]
        have = {f.stem for f in (out / PLANS_DIR).glob("*.npz") if not f.name.endswith(".tmp.npz")}
        if backend == "ray":
            stream = _ray_backend(tasks, workers, trial_fn, experiment.trial_timeout, address, have)
        else:
            stream = _local_backend(tasks, workers, trial_fn, experiment.trial_timeout, have)
        writer = _Writer(res_path)
        bar = _progress(skipped + len(todo), skipped, progress, experiment.name)
        n_err = ran = 0
        t_run = time.perf_counter()
        try:
            for rec, extras in stream:
                writer.write(rec)
                ran += 1
                n_err += bool(rec.get("error"))
                for key, maps in extras.get("maps", {}).items():
                    if key not in have:
                        _save_maps(out, key, maps)
                        have.add(key)
                bar.update(1)
                if rec.get("error"):
                    log.warning("trial %s crashed: %s", rec["id"], rec["error"])
        finally:
            writer.close()
            bar.close()
            if hasattr(stream, "close"):
                stream.close()
        wall = time.perf_counter() - t_run
        all_recs = [r for r in read_results(res_path) if r["id"] in wanted]
        summary = write_summary(all_recs, out / SUMMARY_FILE, experiment.bins, experiment.unit)
        metrics = headline(all_recs)
        metrics["run"] = {"backend": backend, "workers": workers, "ran": ran, "errors": n_err, "wall_s": wall,
                          "trials_per_minute": 60.0 * ran / wall if wall > 0 else None,
                          "total_wall_s": time.perf_counter() - t_start}
        several = len({str(r["spec"].get("object")) for r in all_recs}) > 1
        if several:       # a part library: per-object numbers, table and figures (cell.experiment_objects)
            from .experiment_objects import OBJECTS_CSV, object_metrics, write_object_summary

            metrics["objects"] = object_metrics(all_recs)
            write_object_summary(all_recs, out / OBJECTS_CSV)
        (out / METRICS_FILE).write_text(json.dumps(_canon(metrics), indent=1))
        figs: tuple = ()
        if figures and all_recs:
            from .experiment_plots import make_figures

            try:
                figs = tuple(make_figures(out, all_recs, experiment.unit, experiment.name, experiment.bins))
                if several:
                    from .experiment_objects import make_object_figures

                    figs += tuple(make_object_figures(out, all_recs, experiment.unit, experiment.name,
                                                      experiment.bins))
            except Exception as exc:   # figures must never lose a run's results
                log.warning("could not draw the figures: %s", exc, exc_info=True)
    return RunResult(len(experiment.trials), skipped, ran, n_err, wall, res_path, summary, figs)


def _rewrite(path: Path, records: list[dict]) -> None:
    tmp = path.with_suffix(".jsonl.tmp")
    with open(tmp, "wb") as fh:
        for r in records:
            fh.write((json.dumps(r, sort_keys=True, allow_nan=False) + "\n").encode())
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _save_maps(out: Path, key: str, maps: dict) -> None:
    d = out / PLANS_DIR
    d.mkdir(exist_ok=True)
    tmp = d / f"{key}.tmp.npz"
    np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in maps.items()})
    os.replace(tmp, d / f"{key}.npz")


class _LogBar:
    """Progress as log lines when tqdm is off (stderr not a terminal): one INFO line each time another tenth
    of this run's trials is done (and at the end)."""

    def __init__(self, total, initial, name):
        self.total, self.n, self.name = total, initial, name
        self.t0 = time.perf_counter()
        self.start = initial
        self.tenths = 0          # tenths of this run's trials already logged

    def update(self, k):
        self.n += k
        todo = self.total - self.start
        done = self.n - self.start
        tenths = 10 if todo <= 0 or self.n >= self.total else (10 * done) // todo
        if tenths > self.tenths:
            self.tenths = tenths
            dt = time.perf_counter() - self.t0
            rate = done / dt if dt > 0 else 0.0
            eta = (self.total - self.n) / rate if rate > 0 else float("nan")
            log.info("%s: %d/%d trials (%d %%), %.1f trials/min, ETA %.0f s", self.name, self.n, self.total,
                     10 * tenths, 60 * rate, eta)

    def close(self):
        pass


def _progress(total: int, initial: int, progress: bool | None, name: str):
    use = sys.stderr.isatty() if progress is None else progress
    if use:
        from tqdm import tqdm

        return tqdm(total=total, initial=initial, desc=name, unit="trial", dynamic_ncols=True, smoothing=0.1)
    return _LogBar(total, initial, name)


# =========================================================================================== summary
def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, c - h), min(1.0, c + h)


def _bin_value(rec: dict, unit: str) -> float | None:
    d = rec.get("disturbance") or {}
    if unit == "tolerance":
        v = d.get("magnitude_rel")
        if v is None:
            sp = rec.get("spec", {})
            v = float(np.linalg.norm(sp.get("displacement", [0, 0, 0]))) if not any(sp.get("calibration_error", [0])) \
                else None
        return v
    v = d.get("magnitude")
    if v is None:
        sp = rec.get("spec", {})
        dd = sp.get("displacement", [0, 0, 0])
        v = math.hypot(dd[0], dd[1]) if not dd[2] else None
    return v


def _condition(rec: dict) -> tuple:
    sp = rec["spec"]
    vib = sp.get("vibration") or {}
    return (sp["strategy"], sp["object"], json.dumps(sp["gripper"], sort_keys=True), sp["finger_friction"],
            vib.get("amplitude", 0.0), vib.get("frequency", 0.0), vib.get("push_force", 0.0), sp["depth_noise"],
            json.dumps(sp.get("calibration_error")))


_SUMMARY_COLUMNS = ["strategy", "object", "gripper", "finger_friction", "vibration_amplitude", "vibration_frequency",
                    "push_force", "depth_noise", "calibration_error", "unit", "bin_lo", "bin_hi", "magnitude_mean", "n",
                    "errors",
                    "success", "success_rate", "success_ci_lo", "success_ci_hi", "predicted_success", "agree",
                    "agreement_rate"] + [f"observed_{c}" for c in OBSERVED_CLASSES] + ["mean_wall_s"]


def is_error(rec: Mapping) -> bool:
    """Whether a trial record is a crashed trial (its ``error`` set): counted apart as an error, never as a
    pick failure, and left out of every success and agreement rate."""
    return bool(rec.get("error"))


def summarize(records: Sequence[dict], bins: Sequence[float] = (), unit: str = "tolerance") -> list[dict]:
    """Rows per strategy, condition (object, gripper, friction, vibration, noise, calibration) and bin of
    the effective displacement magnitude (in tolerances or metres per ``unit``; bins (lo, hi], the first
    [lo, hi], values beyond the last edge in an overflow bin (last, inf]). n = trials that ran to an outcome;
    errors = crashed trials of the row, counted apart (not in n, not in any rate or observed_* count).
    success = observed grasped-predicted; success_rate = success / n and agreement_rate = agree / n (None
    when n = 0); success_ci_*: 95 % Wilson interval; agree = observed class equals the predicted one;
    magnitude_mean: the mean magnitude of the bin's trials with an outcome."""
    bins = list(bins)
    vals = [_bin_value(r, unit) for r in records]
    if len(bins) < 2:
        top = max([v for v in vals if v is not None] + [0.0])
        step = 0.25 if unit == "tolerance" else 0.001
        bins = list(np.arange(0.0, top + step + _EPS, step))
    if any(v is not None and v > bins[-1] + _EPS for v in vals):
        bins = bins + [math.inf]                                  # an overflow bin beyond the last edge
    groups: dict = {}
    for r, v in zip(records, vals):
        if v is None:
            b = None
        else:
            b = next(i for i in range(len(bins) - 1) if v <= bins[i + 1] + _EPS)
        groups.setdefault((_condition(r), b), []).append(r)
    rows = []
    for (cond, b), group in sorted(groups.items(), key=lambda kv: (kv[0][0], -1 if kv[0][1] is None else kv[0][1])):
        rs = [r for r in group if not is_error(r)]
        n_err = len(group) - len(rs)
        n = len(rs)
        succ = sum(r.get("observed") == "grasped-predicted" for r in rs)
        lo, hi = _wilson(succ, n) if n else (None, None)
        agree = sum(bool(r.get("agree")) for r in rs)
        walls = [r.get("timing", {}).get("wall_s") for r in rs]
        walls = [w for w in walls if w is not None]
        mags = [v for v in (_bin_value(r, unit) for r in rs) if v is not None]
        row = {"strategy": cond[0], "object": cond[1], "gripper": cond[2], "finger_friction": cond[3],
               "vibration_amplitude": cond[4], "vibration_frequency": cond[5], "push_force": cond[6],
               "depth_noise": cond[7], "calibration_error": cond[8], "unit": unit,
               "bin_lo": None if b is None else bins[b], "bin_hi": None if b is None else bins[b + 1],
               "magnitude_mean": float(np.mean(mags)) if mags else None, "n": n,
               "errors": n_err, "success": succ, "success_rate": succ / n if n else None,
               "success_ci_lo": lo, "success_ci_hi": hi,
               "predicted_success": sum((r.get("prediction") or {}).get("predicted") == "predicted-grasp" for r in rs),
               "agree": agree, "agreement_rate": agree / n if n else None,
               "mean_wall_s": float(np.mean(walls)) if walls else None}
        for c in OBSERVED_CLASSES:
            row[f"observed_{c}"] = sum(r.get("observed_class") == c for r in rs)
        rows.append(row)
    return rows


#: summary.csv: the calibration error (JSON [tx, ty, yaw] in the rows of :func:`summarize`) as three columns
_CALIBRATION_COLUMNS = ("calibration_error_x", "calibration_error_y", "calibration_error_yaw")


def _flat_gripper(text: str) -> dict:
    """A gripper spec (JSON text of :func:`summarize`) as flat columns: ``gripper`` the kind, and
    ``gripper_<field>`` per further field (a list field: ``gripper_<field>_<i>`` per element)."""
    g = json.loads(text) if text else {}
    out = {"gripper": g.get("kind", "")}
    for k, v in sorted(g.items()):
        if k == "kind":
            continue
        if isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                out[f"gripper_{k}_{i}"] = x
        elif isinstance(v, Mapping):
            for kk, x in sorted(v.items()):
                out[f"gripper_{k}_{kk}"] = x
        else:
            out[f"gripper_{k}"] = v
    return out


def _flat_row(row: Mapping) -> dict:
    """A :func:`summarize` row as summary.csv cells: no JSON text in any column."""
    out = {}
    for k, v in row.items():
        if k == "gripper":
            out.update(_flat_gripper(v))
        elif k == "calibration_error":
            cal = json.loads(v) if isinstance(v, str) else v
            for name, x in zip(_CALIBRATION_COLUMNS, cal if cal is not None else (None,) * 3):
                out[name] = x
        else:
            out[k] = v
    return out


def _summary_columns(flat_rows: Sequence[Mapping]) -> list[str]:
    """summary.csv's columns: _SUMMARY_COLUMNS with ``gripper`` followed by every ``gripper_*`` field any row
    has (sorted) and ``calibration_error`` replaced by its three components."""
    extra = sorted({k for r in flat_rows for k in r if k.startswith("gripper_")})
    cols = []
    for c in _SUMMARY_COLUMNS:
        if c == "gripper":
            cols += ["gripper"] + extra
        elif c == "calibration_error":
            cols += list(_CALIBRATION_COLUMNS)
        else:
            cols.append(c)
    return cols


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def write_summary(records: Sequence[dict], path: str | os.PathLike, bins: Sequence[float] = (),
                  unit: str | None = None) -> Path:
    """Write :func:`summarize` as CSV (unit: from the records' specs when not given): one plain value per
    cell, the gripper spec and the calibration error flattened into columns (see docs/cell-formats.md)."""
    if unit is None:
        units = {r.get("spec", {}).get("unit", "m") for r in records}
        unit = units.pop() if len(units) == 1 else "m"
    rows = [_flat_row(r) for r in summarize(records, bins, unit)]
    cols = _summary_columns(rows)
    path = Path(path)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for row in rows:
            w.writerow({k: _cell(row.get(k)) for k in cols})
    return path


def headline(records: Sequence[dict]) -> dict:
    """The experiment's key numbers: per strategy the success rate overall, inside the tolerance ball
    (effective displacement within the caging plan's tolerance), inside the predicted region (the caging
    prediction is 'predicted-grasp' for that displacement) and the agreement rate; overall agreement, and
    agreement per prediction basis ('cage-slice': the caging guarantee, 'descent': the closing model
    outside any cage, 'none': no prediction (the run failed before planning)); ``agreement_predicted``: the
    agreement among the ``n_predicted`` trials that have a prediction. Crashed trials (see
    :func:`is_error`) are counted apart: ``errors`` (overall and per strategy); ``n`` counts the trials that
    ran to an outcome, the denominators of every rate (None when there is none)."""
    n_errors = sum(is_error(r) for r in records)
    errors_by_strategy: dict = {}
    for r in records:
        if is_error(r):
            errors_by_strategy[r.get("strategy")] = errors_by_strategy.get(r.get("strategy"), 0) + 1
    records = [r for r in records if not is_error(r)]
    out: dict = {"n": len(records), "errors": n_errors, "strategies": {}}
    # the caging prediction per (scene, displacement): the predicted region, also for the baselines' trials
    region = {}
    for r in records:
        if r.get("strategy") == "caging" and r.get("prediction"):
            region[_scene_disp(r)] = r["prediction"]["predicted"] == "predicted-grasp"
    for s in STRATEGIES:
        rs = [r for r in records if r.get("strategy") == s]
        if not rs and not errors_by_strategy.get(s):
            continue
        ball = [r for r in rs if ((r.get("disturbance") or {}).get("magnitude_rel") is not None
                                  and r["disturbance"]["magnitude_rel"] <= 1 + 1e-6)]
        reg = [r for r in rs if region.get(_scene_disp(r))]
        out["strategies"][s] = {
            "n": len(rs), "errors": errors_by_strategy.get(s, 0), "success_rate": _rate(rs),
            "n_in_ball": len(ball), "success_in_ball": _rate(ball),
            "n_in_region": len(reg), "success_in_region": _rate(reg),
            "agreement": sum(bool(r.get("agree")) for r in rs) / len(rs) if rs else None}
    out["agreement"] = sum(bool(r.get("agree")) for r in records) / len(records) if records else None
    # the trials the planner made a prediction for (a plan-failure has none: no cage to predict from)
    predicted = [r for r in records if (r.get("prediction") or {}).get("predicted") is not None]
    out["n_predicted"] = len(predicted)
    out["agreement_predicted"] = (sum(bool(r.get("agree")) for r in predicted) / len(predicted)
                                  if predicted else None)
    by_basis = {}
    for r in records:
        basis = (r.get("prediction") or {}).get("predicted_basis") or "none"
        by_basis.setdefault(basis, []).append(bool(r.get("agree")))
    out["agreement_by_basis"] = {k: {"n": len(v), "agreement": sum(v) / len(v)} for k, v in sorted(by_basis.items())}
    walls = [r.get("timing", {}).get("wall_s") for r in records]
    walls = [w for w in walls if w]
    out["mean_trial_wall_s"] = float(np.mean(walls)) if walls else None
    return out


def _scene_disp(r: dict) -> str:
    sp = dict(r["spec"])
    sp.pop("strategy", None)
    return json.dumps(sp, sort_keys=True)


def _rate(rs: Sequence[dict]) -> float | None:
    return sum(r.get("observed") == "grasped-predicted" for r in rs) / len(rs) if rs else None
