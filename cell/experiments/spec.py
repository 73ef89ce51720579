"""Trial specification: the strategies, outcome classes, file names, :class:`TrialSpec` and its hash
(:func:`trial_id`), and the calibration-error geometry of a trial.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from cell.core.strategies import EXPERIMENT_STRATEGIES
from cell.core.util import to_jsonable

log = logging.getLogger(__name__)

__all__ = [
    "STRATEGIES", "OBSERVED_CLASSES", "PREDICTED_CLASSES", "ExperimentError", "TrialSpec", "trial_id",
    "calibration_bias", "effective_displacement", "RESULTS_FILE", "SUMMARY_FILE", "METRICS_FILE", "PLANS_DIR",
]

#: the experiments' strategies (the one registry: cell.core.strategies)
STRATEGIES = EXPERIMENT_STRATEGIES
#: planner.target's outcome names, in code order (PREDICTED, OTHER_GRASP, ESCAPES, FINGER_ON_OBJECT)
PREDICTED_CLASSES = ("predicted-grasp", "other-grasp", "escapes", "finger-on-object")
#: observed outcomes mapped onto the prediction's classes, plus every run that did not end in one of them
OBSERVED_CLASSES = PREDICTED_CLASSES + ("failure",)
OBSERVED_MAP = {"grasped-predicted": "predicted-grasp", "grasped-other": "other-grasp", "lost": "escapes",
                 "finger-on-object": "finger-on-object"}

RESULTS_FILE = "results.jsonl"
SUMMARY_FILE = "summary.csv"
METRICS_FILE = "metrics.json"
PLANS_DIR = "plans"

#: environment for worker processes: single-threaded BLAS (2 shared cores; also keeps numerics identical
#: between the backends)
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
EPS = 1e-9


class ExperimentError(ValueError):
    """A bad experiment configuration or run request (one line naming the key or the problem)."""


# =========================================================================================== trial spec
def _f(x) -> float:
    return float(x)


def canonical(v):
    """Canonical JSON-able value: tuples -> lists, numpy scalars -> Python, ints kept, dict keys sorted, non-finite
    floats -> None (cell.core.util.to_jsonable)."""
    return to_jsonable(v, deep=False, sort_keys=True)


@dataclass(frozen=True)
class TrialSpec:
    """One trial (SI units, table frame).

    object: a planner.shapes name, a ``*.contour.json`` path or a cell.sim.objects mesh name. gripper: a dict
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
                            for k, v in canonical(dict(self.gripper)).items()})
        s(self, "vibration", {k: _f(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v
                              for k, v in canonical(dict(self.vibration)).items()})
        s(self, "pick", _float_fields(canonical(dict(self.pick))))
        s(self, "object", str(self.object))
        s(self, "seed", int(self.seed))
        s(self, "displacement", tuple(_f(x) for x in self.displacement))
        s(self, "calibration_error", tuple(_f(x) for x in self.calibration_error))
        for name in ("depth_noise", "finger_friction", "direct_opening", "naive_margin"):
            s(self, name, _f(getattr(self, name)))

    def to_dict(self) -> dict:
        """Canonical JSON-able dict (the input of :func:`trial_id`)."""
        return canonical({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    @classmethod
    def from_dict(cls, d: Mapping) -> TrialSpec:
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
        from cell.core.config import PickConfig

        g = dict(self.gripper)
        return PickConfig(object=self.object, gripper=g, seed=self.seed, finger_friction=self.finger_friction,
                          displacement=tuple(displacement), vibration=dict(self.vibration),
                          depth_noise=self.depth_noise, **dict(self.pick))


def _float_fields(pick: dict) -> dict:
    """PickConfig fields declared as numbers (or vectors of numbers) as floats, so that 1 and 1.0 name the same
    trial (the fields' rules: cell.core.schema)."""
    from cell.core.config import PickConfig
    from cell.core.schema import rules_of

    kinds = {name: rule.kind for name, rule in rules_of(PickConfig).items()}
    out = {}
    for k, v in pick.items():
        if kinds.get(k) in ("number", "vector"):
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


def tolerance_metric(d, Lc: float) -> float:
    return float(math.sqrt(d[0] ** 2 + d[1] ** 2 + (Lc * d[2]) ** 2))


