"""Recorded runs of the cell: per-tick telemetry, a compact on-disk run log, golden-run comparison and a
timeline figure. Pure numpy (+ matplotlib for the figure, imported lazily); no simulator import.

* :class:`TelemetryBuffer`: the simulator appends one row per control tick (one physics step of ``dt`` s);
  amortised O(1) (capacity doubles).
* :class:`RunLog`: ``meta`` (JSON-able dict), ``channels`` (arrays, one row per tick, see :data:`CHANNELS`)
  and ``frames`` (decision-point camera frames). :meth:`RunLog.save` writes ONE compressed ``.npz``
  (float channels as float32 except ``t``, float64), atomically; :meth:`RunLog.load` checks the format
  version, the channels and their lengths and raises :class:`RunLogError` (one line naming the file).
* :func:`compare_runs`: golden-run regression. The runs are aligned PHASE BY PHASE by the time since the
  phase start (the new run interpolated onto the golden's phase-relative tick times over the common
  duration); every channel/phase whose difference exceeds its :class:`Tolerances` entry becomes a
  :class:`Departure` (first time, max difference, component). Meta (outcome, plan) and the phase
  structure (phases present, durations) are compared too.
* :func:`plot_timeline`: a PNG of the run (joints, velocities, sigma, finger forces, contacts, phases).

Units: s, m, rad, N; world (table) frame. Tick k at time ``t[k]`` holds the state after that tick's
physics step and the command applied in it. In reports joints and fingers are numbered from 1 (as in
files); ``Departure.index`` is the 0-based column.

On-disk layout (``FORMAT_VERSION`` 1): members ``meta`` (UTF-8 JSON as uint8 bytes), ``channel/<name>``,
``frame/<name>/rgb`` (H, W, 3) uint8, ``frame/<name>/depth`` (H, W) float32 m and
``frame/<name>/calibration`` (UTF-8 JSON).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import tempfile
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cell.core.interfaces import PHASES
from cell.core.util import to_jsonable

__all__ = [
    "FORMAT_VERSION", "PHASES", "CHANNELS", "REQUIRED_CHANNELS", "DEFAULT_CONTACTS", "RunLogError",
    "TelemetryBuffer", "RunLog", "Tolerances", "Departure", "Comparison", "compare_runs", "plot_timeline",
    "CALIBRATION_FIELDS",
]

log = logging.getLogger(__name__)

#: version of the on-disk layout written by :meth:`RunLog.save` and accepted by :meth:`RunLog.load`
FORMAT_VERSION = 1

#: the phases of a pick, in order; the ``phase`` channel holds an int8 index into this tuple

#: the usual contact channels (the simulator chooses the names; "fingers-workpiece" is the only wanted contact)
DEFAULT_CONTACTS = ("arm-table", "gripper-table", "arm-mount", "gripper-mount", "robot-other-objects",
                    "arm-workpiece", "fingers-workpiece")

#: channel name -> (shape, unit); N = ticks, J = joints, F = fingers, C = len(meta["contact_names"])
CHANNELS: dict[str, tuple[str, str]] = {
    "t": ("(N,) float64: simulated time of the tick", "s"),
    "phase": ("(N,) int8: index into meta['phases'] (PHASES)", "-"),
    "q_cmd": ("(N, J): commanded joint positions", "rad"),
    "dq_cmd": ("(N, J): commanded joint velocities", "rad/s"),
    "q_meas": ("(N, J): measured joint positions", "rad"),
    "dq_meas": ("(N, J): measured joint velocities", "rad/s"),
    "sigma_cmd": ("(N,): commanded gripper opening", "m"),
    "sigma_meas": ("(N,): measured gripper opening", "m"),
    "finger_force": ("(N, F): normal force of each finger on the workpiece", "N"),
    "tcp": ("(N, 3): measured tcp position (x, y, z), world", "m"),
    "object_pose": ("(N, 4): workpiece ground truth (x, y, theta, z), NaN if unknown", "m, m, rad, m"),
    "contacts": ("(N, C) bool: contact between the named body groups", "-"),
}
REQUIRED_CHANNELS = tuple(CHANNELS)

_UNITS = {"t": "s", "q_cmd": "rad", "dq_cmd": "rad/s", "q_meas": "rad", "dq_meas": "rad/s", "sigma_cmd": "m",
          "sigma_meas": "m", "finger_force": "N", "tcp": "m", "object_pose": "m", "contacts": "s"}
_WIDTH = {"q_cmd": "J", "dq_cmd": "J", "q_meas": "J", "dq_meas": "J", "finger_force": "F", "tcp": 3,
          "object_pose": 4, "contacts": "C"}


class RunLogError(ValueError):
    """A run log that cannot be written or read (one-line message naming the file and the problem)."""


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())




# =========================================================================================== buffer
class TelemetryBuffer:
    """Per-tick telemetry of one run, appended by the simulator once per control tick.

    n_joints, n_fingers: widths of the joint and finger channels; contact_names: the contact channels
    (order kept). Storage is float64 and grows by doubling (amortised O(1) appends)."""

    _FLOAT = ("t", "q_cmd", "dq_cmd", "q_meas", "dq_meas", "sigma_cmd", "sigma_meas", "finger_force", "tcp",
              "object_pose")

    def __init__(self, n_joints: int, n_fingers: int, contact_names: Sequence[str], capacity: int = 256):
        if int(n_joints) < 1 or int(n_fingers) < 0:
            raise ValueError(f"need n_joints >= 1 and n_fingers >= 0, got {n_joints}, {n_fingers}")
        names = tuple(str(c) for c in contact_names)
        if len(set(names)) != len(names):
            raise ValueError(f"contact names must be unique, got {names}")
        self.n_joints, self.n_fingers, self.contact_names = int(n_joints), int(n_fingers), names
        self._cidx = {c: i for i, c in enumerate(names)}
        self._pidx = {p: i for i, p in enumerate(PHASES)}
        self._n = 0
        self._shapes = {"t": (), "phase": (), "q_cmd": (self.n_joints,), "dq_cmd": (self.n_joints,),
                        "q_meas": (self.n_joints,), "dq_meas": (self.n_joints,), "sigma_cmd": (),
                        "sigma_meas": (), "finger_force": (self.n_fingers,), "tcp": (3,), "object_pose": (4,),
                        "contacts": (len(names),)}
        self._data = self._alloc(max(int(capacity), 1))

    def _alloc(self, cap: int) -> dict[str, np.ndarray]:
        dtypes = {"phase": np.int8, "contacts": bool}
        return {k: np.zeros((cap,) + s, dtype=dtypes.get(k, np.float64)) for k, s in self._shapes.items()}

    def __len__(self) -> int:
        return self._n

    def append(self, t: float, phase: str, q_cmd, dq_cmd, q_meas, dq_meas, sigma_cmd: float, sigma_meas: float,
               finger_force, tcp, object_pose, contacts: Mapping[str, bool]) -> None:
        """Add one tick. t: s (strictly increasing); phase: a name of :data:`PHASES`; q/dq: (n_joints,) rad,
        rad/s; sigma: m; finger_force: (n_fingers,) N; tcp: (3,) m; object_pose: (x, y, theta, z) or None
        (unknown -> NaN); contacts: name -> bool for the configured names (names left out are False)."""
        i = self._n
        if i == len(self._data["t"]):
            new = self._alloc(2 * i)
            for k, a in self._data.items():
                new[k][:i] = a
            self._data = new
        d = self._data
        t = float(t)
        if not math.isfinite(t) or (i and t <= d["t"][i - 1]):
            raise ValueError(f"tick time must be finite and increasing, got {t!r} after "
                             f"{d['t'][i - 1] if i else None!r}")
        try:
            d["phase"][i] = self._pidx[phase]
        except KeyError:
            raise ValueError(f"unknown phase {phase!r}; phases are {', '.join(PHASES)}") from None
        values = {"q_cmd": q_cmd, "dq_cmd": dq_cmd, "q_meas": q_meas, "dq_meas": dq_meas, "sigma_cmd": sigma_cmd,
                  "sigma_meas": sigma_meas, "finger_force": finger_force, "tcp": tcp,
                  "object_pose": np.full(4, np.nan) if object_pose is None else object_pose}
        for k, v in values.items():
            a = np.asarray(v, dtype=float)
            if a.shape != self._shapes[k]:
                raise ValueError(f"{k} must have shape {self._shapes[k]}, got {a.shape}")
            d[k][i] = a
        d["t"][i] = t
        row = d["contacts"][i]
        row[:] = False
        for name, on in contacts.items():
            j = self._cidx.get(name)
            if j is None:
                raise ValueError(f"unknown contact channel {name!r}; configured: {', '.join(self.contact_names)}")
            row[j] = bool(on)
        self._n = i + 1

    def arrays(self) -> dict[str, np.ndarray]:
        """Trimmed copies of every channel (see :data:`CHANNELS`)."""
        return {k: a[:self._n].copy() for k, a in self._data.items()}


# =========================================================================================== meta checks
#: the fields of a frame's calibration (cell.core.camera.CameraCalibration, as dataclasses.asdict writes it)
CALIBRATION_FIELDS = ("width", "height", "fx", "fy", "cx", "cy", "near", "far", "position", "rotation")
#: plan fields the comparison and the replay read (PickPlan.to_dict), all required in a recorded plan
_PLAN_REQUIRED = ("grasp_index", "pose", "sigma_t", "sigma0")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _numbers(v, n: int) -> bool:
    return isinstance(v, (list, tuple)) and len(v) == n and all(_is_number(x) for x in v)


def _calibration_problem(cal, image_shape=None) -> str | None:
    """What is wrong with a recorded calibration dict (None: nothing): the CameraCalibration fields, each a
    finite number of the right kind, a camera the calibration class accepts, and the frame's size (rows,
    columns) when ``image_shape`` is given."""
    if not isinstance(cal, Mapping):
        return f"must be an object with {', '.join(CALIBRATION_FIELDS)}, got {type(cal).__name__}"
    unknown = [k for k in cal if k not in CALIBRATION_FIELDS]
    if unknown:
        return f"unknown field(s) {', '.join(map(repr, unknown))} (fields: {', '.join(CALIBRATION_FIELDS)})"
    missing = [k for k in CALIBRATION_FIELDS if k not in cal]
    if missing:
        return f"missing field(s) {', '.join(missing)}"
    for k in ("width", "height"):
        if not (isinstance(cal[k], int) and not isinstance(cal[k], bool)) or cal[k] < 2:
            return f"{k} must be an integer number of pixels >= 2, got {cal[k]!r}"
    for k in ("fx", "fy", "cx", "cy", "near", "far"):
        if not _is_number(cal[k]):
            return f"{k} must be a finite number, got {cal[k]!r}"
    if not _numbers(cal["position"], 3):
        return f"position must be 3 finite numbers (m), got {cal['position']!r}"
    rot = cal["rotation"]
    rot = rot.tolist() if isinstance(rot, np.ndarray) else rot
    if not (isinstance(rot, (list, tuple)) and len(rot) == 3 and all(_numbers(r, 3) for r in rot)):
        return f"rotation must be 3 rows of 3 finite numbers, got {cal['rotation']!r}"
    if image_shape is not None and (cal["height"], cal["width"]) != tuple(image_shape):
        return (f"is for a {cal['width']} x {cal['height']} image but the frame is {image_shape[1]} x "
                f"{image_shape[0]} pixels")
    from cell.core.camera import CameraCalibration

    try:
        CameraCalibration(**{**cal, "position": tuple(cal["position"]), "rotation": tuple(map(tuple, rot))})
    except (TypeError, ValueError) as exc:
        return " ".join(str(exc).split())
    return None


def _meta_problem(meta: Mapping) -> str | None:
    """What is wrong with the meta items the comparison and the replay read (None: nothing): the outcome (a
    string or null) and the plan (null, or an object with grasp_index, pose [x, y, theta], sigma_t, sigma0)."""
    outcome = meta.get("outcome")
    if outcome is not None and not isinstance(outcome, str):
        return f"meta 'outcome' must be a string or null, got {outcome!r}"
    config = meta.get("config")
    layout = config.get("layout") if isinstance(config, Mapping) else None
    camera = layout.get("camera") if isinstance(layout, Mapping) else None
    if camera is not None:
        problem = _calibration_problem(camera)
        if problem:
            return f"meta 'config' layout camera calibration: {problem}"
    plan = meta.get("plan")
    if plan is None:
        return None
    if not isinstance(plan, Mapping):
        return f"meta 'plan' must be an object or null, got {_short(plan)}"
    missing = [k for k in _PLAN_REQUIRED if k not in plan]
    if missing:
        return f"meta 'plan' lacks {', '.join(missing)}"
    gi = plan["grasp_index"]
    if not isinstance(gi, int) or isinstance(gi, bool) or gi < 0:
        return f"meta 'plan' grasp_index must be an integer >= 0, got {_short(gi)}"
    if not _numbers(plan["pose"], 3):
        return f"meta 'plan' pose must be 3 finite numbers [x, y, theta], got {_short(plan['pose'])}"
    for k in ("sigma_t", "sigma0"):
        if not (_is_number(plan[k]) and plan[k] > 0):
            return f"meta 'plan' {k} must be a positive number (m), got {_short(plan[k])}"
    for k in ("sigma1", "clearance", "tolerance", "angle_tolerance_deg", "persistence"):
        if plan.get(k) is not None and not _is_number(plan[k]):
            return f"meta 'plan' {k} must be a finite number or null, got {_short(plan[k])}"
    if "n_grasps" in plan and (not isinstance(plan["n_grasps"], int) or isinstance(plan["n_grasps"], bool)
                               or plan["n_grasps"] < 0):
        return f"meta 'plan' n_grasps must be an integer >= 0, got {_short(plan['n_grasps'])}"
    return None


def _short(v, n: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= n else r[:n - 3] + "..."


# =========================================================================================== run log
def _member_json(obj) -> np.ndarray:
    return np.frombuffer(json.dumps(to_jsonable(obj, strict=False)).encode("utf-8"), dtype=np.uint8)


@dataclass(eq=False)
class RunLog:
    """One recorded run.

    meta: JSON-able dict (scenario, config, seed, outcome, reason, plan, evaluation, lift, checks, versions,
    dt (s), phases, contact_names, joint_names, limits, format_version). channels: see :data:`CHANNELS`
    (one row per tick; extra channels with N rows are kept). frames: name -> {"rgb": (H, W, 3) uint8,
    "depth": (H, W) float32 m, "calibration": dict}. Validated on construction (RunLogError)."""

    meta: dict
    channels: dict[str, np.ndarray]
    frames: dict[str, dict] = field(default_factory=dict)
    source: str = field(default="<memory>", repr=False)

    def __post_init__(self):
        self.meta = dict(self.meta)
        self.meta.setdefault("format_version", FORMAT_VERSION)
        self.meta.setdefault("phases", list(PHASES))
        c = self.channels.get("contacts")
        if "contact_names" not in self.meta and c is not None and np.ndim(c) == 2 and c.shape[1] == 0:
            self.meta["contact_names"] = []
        self.channels = {k: np.asarray(v) for k, v in self.channels.items()}
        self.validate()

    # ------------------------------------------------------------------ construction and checks
    @classmethod
    def from_buffer(cls, buffer: TelemetryBuffer, meta: Mapping, frames: Mapping[str, Mapping] | None = None
                    ) -> RunLog:
        """A run log of the buffer's ticks with ``meta`` (contact names, phases, n_joints, n_fingers and, when
        missing, dt (median tick spacing) filled in) and ``frames``."""
        ch = buffer.arrays()
        m = dict(meta)
        m["contact_names"] = list(buffer.contact_names)
        m["phases"] = list(PHASES)
        m.setdefault("n_joints", buffer.n_joints)
        m.setdefault("n_fingers", buffer.n_fingers)
        if "dt" not in m and len(buffer) >= 2:
            m["dt"] = float(np.median(np.diff(ch["t"])))
        return cls(m, ch, {k: dict(v) for k, v in (frames or {}).items()})

    def _fail(self, problem: str):
        raise RunLogError(f"{self.source}: {problem}")

    def validate(self) -> None:
        """Raise RunLogError unless every required channel is there with consistent rows and widths."""
        missing = [k for k in REQUIRED_CHANNELS if k not in self.channels]
        if missing:
            self._fail(f"missing channel(s) {', '.join(missing)}")
        n = self.channels["t"].shape[0] if self.channels["t"].ndim == 1 else -1
        if n < 0:
            self._fail(f"channel 't' must be 1-D, got shape {self.channels['t'].shape}")
        widths = {"J": None, "F": None, "C": len(self.meta.get("contact_names", ())), 3: 3, 4: 4}
        if "contact_names" not in self.meta:
            self._fail("meta has no 'contact_names' for the contacts channel")
        for k, a in self.channels.items():
            if a.shape[:1] != (n,):
                self._fail(f"channel {k!r} has {a.shape[0] if a.ndim else 0} rows, 't' has {n} "
                           f"(inconsistent lengths)")
            want = _WIDTH.get(k)
            if k in REQUIRED_CHANNELS and want is None and a.ndim != 1:
                self._fail(f"channel {k!r} must be 1-D, got shape {a.shape}")
            if want is not None:
                if a.ndim != 2:
                    self._fail(f"channel {k!r} must be 2-D (N, {want}), got shape {a.shape}")
                if widths.get(want) is None:
                    widths[want] = a.shape[1]
                elif a.shape[1] != widths[want]:
                    self._fail(f"channel {k!r} has {a.shape[1]} columns, expected {widths[want]}")
        t = self.channels["t"]
        if n and (not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0)):
            self._fail("channel 't' must be finite and strictly increasing")
        if self.channels["contacts"].dtype != bool:
            self._fail(f"channel 'contacts' must be bool, got {self.channels['contacts'].dtype}")
        ph = self.channels["phase"]
        if n and (not np.issubdtype(ph.dtype, np.integer) or ph.min() < 0 or ph.max() >= len(self.phases)):
            self._fail(f"channel 'phase' must hold indices into the {len(self.phases)} phases")
        for name, fr in self.frames.items():
            if "/" in name or not name:
                self._fail(f"frame name {name!r} must be non-empty without '/'")
            rgb, depth = np.asarray(fr.get("rgb")), np.asarray(fr.get("depth"))
            if rgb.ndim != 3 or rgb.shape[2] != 3 or depth.shape != rgb.shape[:2]:
                self._fail(f"frame {name!r} needs rgb (H, W, 3) and depth (H, W), got {rgb.shape} and {depth.shape}")
            if "calibration" in fr:
                problem = _calibration_problem(fr["calibration"], rgb.shape[:2])
                if problem:
                    self._fail(f"frame {name!r} calibration: {problem}")
        problem = _meta_problem(self.meta)
        if problem:
            self._fail(problem)

    # ------------------------------------------------------------------ properties
    def __len__(self) -> int:
        return int(self.channels["t"].shape[0])

    @property
    def phases(self) -> tuple[str, ...]:
        """Phase names the ``phase`` channel indexes (the file's, normally :data:`PHASES`)."""
        return tuple(self.meta.get("phases", PHASES))

    @property
    def contact_names(self) -> tuple[str, ...]:
        return tuple(self.meta.get("contact_names", ()))

    @property
    def n_joints(self) -> int:
        return int(self.channels["q_cmd"].shape[1])

    @property
    def joint_names(self) -> tuple[str, ...]:
        names = self.meta.get("joint_names")
        if names and len(names) == self.n_joints:
            return tuple(str(n) for n in names)
        return tuple(f"joint {j + 1}" for j in range(self.n_joints))

    @property
    def t(self) -> np.ndarray:
        return self.channels["t"]

    @property
    def dt(self) -> float:
        """Tick period (s): meta['dt'], else the median tick spacing (0 for fewer than two ticks)."""
        dt = self.meta.get("dt")
        if isinstance(dt, (int, float)) and dt > 0:
            return float(dt)
        return float(np.median(np.diff(self.t))) if len(self) >= 2 else 0.0

    def phase_names(self) -> list[str]:
        """Phase name of every tick."""
        names = self.phases
        return [names[i] for i in self.channels["phase"]]

    def phase_at(self, k: int) -> str:
        return self.phases[int(self.channels["phase"][k])]

    def phases_present(self) -> list[str]:
        """Phases with at least one tick, in order of first appearance."""
        ph = self.channels["phase"]
        _, first = np.unique(ph, return_index=True)
        return [self.phases[int(ph[i])] for i in sorted(first)]

    def phase_mask(self, name: str) -> np.ndarray:
        """Boolean mask (N,) of the ticks in phase ``name`` (all False if absent; ValueError if unknown)."""
        if name not in self.phases:
            raise ValueError(f"unknown phase {name!r}; phases are {', '.join(self.phases)}")
        return self.channels["phase"] == self.phases.index(name)

    def phase_slice(self, name: str) -> slice:
        """slice(first, last + 1) of the ticks of phase ``name`` (slice(0, 0) if absent). Phases are normally
        one contiguous block; :meth:`phase_mask` is exact otherwise."""
        idx = np.flatnonzero(self.phase_mask(name))
        return slice(int(idx[0]), int(idx[-1]) + 1) if idx.size else slice(0, 0)

    def _tick_durations(self) -> np.ndarray:
        t = self.t
        if not len(t):
            return np.zeros(0)
        return np.diff(t, append=t[-1] + self.dt)

    def duration(self, phase: str) -> float:
        """Time spent in ``phase`` (s): each tick lasts until the next (the last one ``dt``)."""
        return float(self._tick_durations()[self.phase_mask(phase)].sum())

    def phase_start(self, phase: str) -> float | None:
        """Time (s) of the first tick of ``phase`` (None if absent)."""
        idx = np.flatnonzero(self.phase_mask(phase))
        return float(self.t[idx[0]]) if idx.size else None

    @property
    def cycle_time(self) -> float:
        """Total recorded duration (s), from the first tick to the end of the last one."""
        return float(self._tick_durations().sum())

    # ------------------------------------------------------------------ I/O
    def save(self, path) -> Path:
        """Write one compressed .npz at ``path`` (atomically: temp file + os.replace); returns the path."""
        path = Path(path)
        self.validate()
        meta = dict(self.meta)
        meta["format_version"] = FORMAT_VERSION
        meta["phases"] = list(self.phases)
        members: dict[str, np.ndarray] = {}
        try:
            members["meta"] = _member_json(meta)
            for k, a in self.channels.items():
                if k != "t" and np.issubdtype(a.dtype, np.floating):
                    a = a.astype(np.float32)
                elif k == "t":
                    a = a.astype(np.float64)
                members[f"channel/{k}"] = a
            for name, fr in self.frames.items():
                members[f"frame/{name}/rgb"] = np.asarray(fr["rgb"], dtype=np.uint8)
                members[f"frame/{name}/depth"] = np.asarray(fr["depth"], dtype=np.float32)
                members[f"frame/{name}/calibration"] = _member_json(fr.get("calibration", {}))
        except (TypeError, ValueError) as exc:
            raise RunLogError(f"{path}: cannot write run log: {_one_line(exc)}") from None
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez_compressed(fh, **members)
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        log.info("run log %s: %d ticks, %d frame(s), %d bytes", path, len(self), len(self.frames),
                 path.stat().st_size)
        return path

    @classmethod
    def load(cls, path) -> RunLog:
        """Read a log written by :meth:`save`; RunLogError (one line naming the file) if the file is missing,
        not a run log, of another format version, misses channels or has inconsistent lengths."""
        path = Path(path)
        if not path.is_file():
            raise RunLogError(f"{path}: no such run log file")
        if not zipfile.is_zipfile(path):
            raise RunLogError(f"{path}: not a readable run log (not an .npz archive: truncated or another format)")
        try:
            with np.load(path, allow_pickle=False) as z:
                names = list(z.files)
                if "meta" not in names:
                    raise RunLogError(f"{path}: not a run log (no 'meta' member)")
                try:
                    meta = json.loads(z["meta"].tobytes().decode("utf-8"))
                except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                    raise RunLogError(f"{path}: not a run log (unreadable meta: {_one_line(exc)})") from None
                if not isinstance(meta, dict):
                    raise RunLogError(f"{path}: not a run log (meta is not a JSON object)")
                version = meta.get("format_version")
                if version != FORMAT_VERSION:
                    raise RunLogError(f"{path}: run log format version {version!r}, this reader supports "
                                      f"{FORMAT_VERSION}")
                channels = {n[len("channel/"):]: z[n] for n in names if n.startswith("channel/")}
                frames: dict[str, dict] = {}
                for n in names:
                    if n.startswith("frame/"):
                        parts = n.split("/")
                        if len(parts) != 3 or parts[2] not in ("rgb", "depth", "calibration"):
                            raise RunLogError(f"{path}: not a run log (unexpected member {n!r})")
                        v = z[n]
                        if parts[2] == "calibration":
                            v = json.loads(v.tobytes().decode("utf-8"))
                        frames.setdefault(parts[1], {})[parts[2]] = v
        except RunLogError:
            raise
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
            raise RunLogError(f"{path}: not a readable run log ({_one_line(exc)})") from None
        for name, fr in frames.items():
            missing = {"rgb", "depth", "calibration"} - set(fr)
            if missing:
                raise RunLogError(f"{path}: frame {name!r} lacks {', '.join(sorted(missing))}")
        return cls(meta, channels, frames, source=str(path))


# =========================================================================================== comparison
@dataclass(frozen=True)
class Tolerances:
    """Golden-run comparison tolerances (absolute): joint position (rad), joint velocity (rad/s), sigma (m),
    tcp position per component (m), finger force (N), object position (m) and angle (rad), phase duration
    (s), plan target position (m) and angle (rad), plan sigma_t (m), contact time (s: mismatched contact
    time allowed per channel and phase; a contact present in one run and absent in the other is always a
    departure). The outcome and the plan's grasp index must be equal."""

    joint_position: float = 2e-3
    joint_velocity: float = 2e-2
    sigma: float = 5e-4
    tcp_position: float = 1e-3
    finger_force: float = 2.0
    object_position: float = 1e-3
    object_angle: float = 0.02
    phase_duration: float = 0.05
    target_position: float = 5e-4
    target_angle: float = 1e-3
    sigma_t: float = 5e-4
    contact_time: float = 0.05

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"tolerance {f.name} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class Departure:
    """Where the new run departs from the golden one. channel: channel name or a meta item ("outcome",
    "grasp_index", "target_pose", "sigma_t", "phases", "duration"); phase: phase name or None; t_first:
    first time (s, golden timeline) the difference exceeds the tolerance (None for meta items); max_abs:
    largest |difference| (channel unit; for contacts: mismatched seconds); tolerance; index: 0-based
    column (joint/finger/component/contact) or None; detail: human-readable description."""

    channel: str
    phase: str | None
    t_first: float | None
    max_abs: float | None
    tolerance: float | None
    index: int | None
    detail: str

    def to_dict(self) -> dict:
        return to_jsonable(dataclasses.asdict(self), strict=True)

    def line(self) -> str:
        where = f"{self.phase:<12s} " if self.phase else f"{'(run)':<12s} "
        when = f"t={self.t_first:.4f} s  " if self.t_first is not None else ""
        return f"DEPARTURE {where}{self.channel:<13s} {when}{self.detail}"


@dataclass(frozen=True)
class Comparison:
    """Result of :func:`compare_runs`: departures (empty when ok) and, per phase and channel, the max
    |difference| found over the aligned samples (reported even within tolerance)."""

    departures: list[Departure]
    tolerances: Tolerances
    max_diffs: dict[str, dict[str, float]] = field(default_factory=dict)
    golden: str = ""
    new: str = ""

    @property
    def ok(self) -> bool:
        return not self.departures

    def summary(self) -> str:
        head = f"compare {self.golden} (golden) vs {self.new} (new): "
        if self.ok:
            return head + "no departure beyond tolerance"
        return "\n".join([head + f"{len(self.departures)} departure(s)"] + [d.line() for d in self.departures])

    def to_dict(self) -> dict:
        return to_jsonable({"ok": self.ok, "golden": self.golden, "new": self.new,
                           "tolerances": dataclasses.asdict(self.tolerances),
                           "departures": [d.to_dict() for d in self.departures], "max_diffs": self.max_diffs},
                         strict=True)


def _component_labels(channel: str, width: int, log_: RunLog) -> list[str]:
    if channel in ("q_cmd", "dq_cmd", "q_meas", "dq_meas"):
        names = log_.meta.get("joint_names")
        return [f"joint {j + 1}" + (f" ({names[j]})" if names and len(names) == width else "")
                for j in range(width)]
    if channel == "finger_force":
        return [f"finger {k + 1}" for k in range(width)]
    if channel == "tcp":
        return ["x", "y", "z"]
    if channel == "object_pose":
        return ["x", "y", "theta", "z"]
    if channel == "contacts":
        return list(log_.contact_names)
    return [""] * width


def _interp_rows(x_new: np.ndarray, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Linear interpolation of the rows of Y (m, c) at x_new (within [x[0], x[-1]]); exact at the knots."""
    if len(x) == 1:
        return np.repeat(Y[:1], len(x_new), axis=0)
    i = np.clip(np.searchsorted(x, x_new, side="right") - 1, 0, len(x) - 2)
    w = np.clip((x_new - x[i]) / (x[i + 1] - x[i]), 0.0, 1.0)[:, None]
    out = Y[i] + w * (Y[i + 1] - Y[i])
    out = np.where(w == 0.0, Y[i], out)
    return np.where(w == 1.0, Y[i + 1], out)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _as2d(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return a[:, None] if a.ndim == 1 else a


#: continuous channels compared, with (column group, tolerance field, angle?) entries
_COMPARED = {
    "q_cmd": [(None, "joint_position", False)], "q_meas": [(None, "joint_position", False)],
    "dq_cmd": [(None, "joint_velocity", False)], "dq_meas": [(None, "joint_velocity", False)],
    "sigma_cmd": [(None, "sigma", False)], "sigma_meas": [(None, "sigma", False)],
    "tcp": [(None, "tcp_position", False)], "finger_force": [(None, "finger_force", False)],
    "object_pose": [((0, 1, 3), "object_position", False), ((2,), "object_angle", True)],
}


def _compare_phase(g: RunLog, n: RunLog, phase: str, tol: Tolerances, out: list[Departure],
                   maxd: dict[str, float]) -> None:
    ig, inn = np.flatnonzero(g.phase_mask(phase)), np.flatnonzero(n.phase_mask(phase))
    tg, tn = g.t[ig], n.t[inn]
    rg, rn = tg - tg[0], tn - tn[0]
    common = min(rg[-1], rn[-1])
    keep = rg <= common + 1e-9
    rg_k, tg_k = rg[keep], tg[keep]
    t_new0 = float(tn[0])
    for ch, groups in _COMPARED.items():
        G_all, N_all = _as2d(g.channels[ch])[ig][keep], _as2d(n.channels[ch])[inn]
        if G_all.shape[1] != N_all.shape[1]:
            out.append(Departure(ch, phase, float(tg[0]), None, None, None,
                                 f"width differs: golden {G_all.shape[1]}, new {N_all.shape[1]} columns"))
            continue
        labels = _component_labels(ch, G_all.shape[1], g)
        unit = _UNITS.get(ch, "")
        for cols, tol_name, angle in groups:
            cols = list(range(G_all.shape[1])) if cols is None else list(cols)
            if not cols:
                continue
            G, Nn = G_all[:, cols], N_all[:, cols].copy()
            if angle:
                for c in range(Nn.shape[1]):
                    fin = np.isfinite(Nn[:, c])
                    Nn[fin, c] = np.unwrap(Nn[fin, c])
            D = _interp_rows(rg_k, rn, Nn) - G
            if angle:
                D = _wrap(D)
            A = np.abs(D)
            key = ch if len(groups) == 1 else f"{ch}:{tol_name}"
            finite = np.isfinite(A)
            maxd[key] = float(A[finite].max()) if finite.any() else float("nan")
            limit = float(getattr(tol, tol_name))
            with np.errstate(invalid="ignore"):
                exceed = A > limit
            if not exceed.any():
                continue
            rows = np.flatnonzero(exceed.any(axis=1))
            r0 = int(rows[0])
            c0 = int(np.argmax(np.where(exceed[r0], A[r0], -np.inf)))
            col_ex = np.flatnonzero(exceed.any(axis=0))
            worst_c = int(col_ex[np.argmax(np.nanmax(np.where(exceed[:, col_ex], A[:, col_ex], np.nan), axis=0))])
            max_abs = float(np.nanmax(A[:, col_ex]))
            u = "rad" if angle else unit
            comp = labels[cols[c0]]
            which = f"[{comp}]" if comp else ""
            others = [labels[cols[c]] for c in col_ex if c != c0]
            detail = (f"{which} max |diff| {max_abs:.3e} {u}"
                      + (f" (at {labels[cols[worst_c]]})" if worst_c != c0 and labels[cols[worst_c]] else "")
                      + f" > tol {limit:.3e} {u}; new run t={t_new0 + rg_k[r0]:.4f} s"
                      + (f"; also {', '.join(others)}" if others else ""))
            out.append(Departure(ch, phase, float(tg_k[r0]), max_abs, limit, cols[c0], detail.strip()))
    # contacts: sampled (previous-or-equal tick), mismatched time per channel
    Cg, Cn = g.channels["contacts"][ig][keep], n.channels["contacts"][inn]
    names_g, names_n = g.contact_names, n.contact_names
    dur = np.diff(tg, append=tg[-1] + g.dt)[keep]
    j = np.clip(np.searchsorted(rn, rg_k + 1e-9, side="right") - 1, 0, len(rn) - 1)
    worst = 0.0
    for ci, name in enumerate(names_g):
        if name not in names_n:
            if Cg[:, ci].any():
                out.append(Departure("contacts", phase, float(tg_k[np.argmax(Cg[:, ci])]), None, None, ci,
                                     f"[{name}] channel missing in the new run"))
            continue
        a, b = Cg[:, ci], Cn[:, names_n.index(name)]
        mism = a != b[j]
        sec = float(dur[mism].sum())
        worst = max(worst, sec)
        if not mism.any():
            continue
        only = (a.any() != b.any())
        if sec > tol.contact_time or only:
            why = ("present in " + ("golden" if a.any() else "new") + " run only") if only else "onset/offset shifted"
            out.append(Departure("contacts", phase, float(tg_k[np.argmax(mism)]), sec, tol.contact_time, ci,
                                 f"[{name}] differs for {sec:.4f} s ({why}) > tol {tol.contact_time:.3g} s"))
    maxd["contacts"] = worst


def _plan_item(meta: Mapping, key: str):
    plan = meta.get("plan")
    return plan.get(key) if isinstance(plan, Mapping) else None


def _compare_meta(g: RunLog, n: RunLog, tol: Tolerances, out: list[Departure]) -> None:
    og, on = g.meta.get("outcome"), n.meta.get("outcome")
    if og != on:
        out.append(Departure("outcome", None, None, None, None, None, f"golden {og!r}, new {on!r}"))
    pg, pn = g.meta.get("plan"), n.meta.get("plan")
    if isinstance(pg, Mapping) != isinstance(pn, Mapping):
        out.append(Departure("plan", None, None, None, None, None,
                             f"plan present in the {'golden' if isinstance(pg, Mapping) else 'new'} run only"))
        return
    if not isinstance(pg, Mapping):
        return
    if pg.get("grasp_index") != pn.get("grasp_index"):
        out.append(Departure("grasp_index", None, None, None, None, None,
                             f"golden {pg.get('grasp_index')!r}, new {pn.get('grasp_index')!r}"))
    a, b = pg.get("pose"), pn.get("pose")
    if a is not None or b is not None:
        if a is None or b is None or len(a) != len(b) or len(a) < 2:
            out.append(Departure("target_pose", None, None, None, None, None, f"golden {a!r}, new {b!r}"))
        else:
            a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            dp = float(np.hypot(*(b[:2] - a[:2])))
            if not dp <= tol.target_position:
                out.append(Departure("target_pose", None, None, dp, tol.target_position, 0,
                                     f"target position moved {dp:.3e} m > tol {tol.target_position:.3e} m"))
            if len(a) > 2:
                da = float(abs(_wrap(b[2] - a[2])))
                if not da <= tol.target_angle:
                    out.append(Departure("target_pose", None, None, da, tol.target_angle, 2,
                                         f"target angle moved {da:.3e} rad > tol {tol.target_angle:.3e} rad"))
    a, b = pg.get("sigma_t"), pn.get("sigma_t")
    if a is not None or b is not None:
        d = abs(float(b) - float(a)) if a is not None and b is not None else float("inf")
        if not d <= tol.sigma_t:
            out.append(Departure("sigma_t", None, None, d, tol.sigma_t, None,
                                 f"golden {a!r} m, new {b!r} m (|diff| {d:.3e} > tol {tol.sigma_t:.3e} m)"))


def compare_runs(golden: RunLog, new: RunLog, tol: Tolerances | None = None) -> Comparison:
    """Golden-run regression of ``new`` against ``golden`` (see the module doc). The runs may differ in
    tick count: each phase is compared over the shorter of the two phase durations, the new run linearly
    interpolated at the golden's phase-relative tick times (contacts: the latest new tick at or before).
    NaN samples (unknown object pose) are skipped."""
    tol = Tolerances() if tol is None else tol
    out: list[Departure] = []
    _compare_meta(golden, new, tol, out)
    pg, pn = golden.phases_present(), new.phases_present()
    for p in pg:
        if p not in pn:
            out.append(Departure("phases", p, golden.phase_start(p), None, None, None,
                                 f"phase {p!r} missing in the new run"))
    for p in pn:
        if p not in pg:
            out.append(Departure("phases", p, None, None, None, None, f"phase {p!r} only in the new run"))
    maxd: dict[str, dict[str, float]] = {}
    for p in (p for p in PHASES if p in pg and p in pn):
        dg, dn = golden.duration(p), new.duration(p)
        if abs(dn - dg) > tol.phase_duration:
            out.append(Departure("duration", p, golden.phase_start(p), abs(dn - dg), tol.phase_duration, None,
                                 f"golden {dg:.4f} s, new {dn:.4f} s (|diff| {abs(dn - dg):.4f} > tol "
                                 f"{tol.phase_duration:.3g} s)"))
        maxd[p] = {"duration": abs(dn - dg)}
        _compare_phase(golden, new, p, tol, out, maxd[p])
    return Comparison(out, tol, maxd, golden.source, new.source)


# =========================================================================================== figure
_PHASE_COLOURS = ("#dddddd", "#fde0c5", "#cfe3f7", "#d8f0d2", "#f7d6e6", "#e8ddf5", "#fff3b0", "#d4f1f1")


def plot_timeline(log_: RunLog, path, title: str | None = None, dpi: int = 110) -> Path:
    """Write a PNG timeline of the run at ``path``: joint positions (commanded dashed, measured solid),
    joint velocities, sigma (mm, commanded/measured), finger forces (N), the contact channels as a raster
    (red: unwanted contact, green: fingers on the workpiece) and the phases as shaded, labelled bands."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    if not len(log_):
        raise RunLogError(f"{log_.source}: the run log has no ticks to plot")
    t = np.asarray(log_.t, dtype=float)
    ch = log_.channels
    fig = Figure(figsize=(13, 11.5))
    FigureCanvasAgg(fig)
    names = log_.contact_names
    hr = [3, 2.2, 1.5, 1.5, max(0.9, 0.28 * len(names) + 0.3)]
    axes = fig.subplots(5, 1, sharex=True, gridspec_kw={"height_ratios": hr, "hspace": 0.12})
    colours = [f"C{j % 10}" for j in range(log_.n_joints)]
    jn = log_.joint_names
    ax = axes[0]
    for j in range(log_.n_joints):
        ax.plot(t, ch["q_meas"][:, j], color=colours[j], lw=1.3, label=jn[j])
        ax.plot(t, ch["q_cmd"][:, j], color=colours[j], lw=1.0, ls=(0, (4, 3)))
    ax.set_ylabel("joint position [rad]")
    handles, labels = ax.get_legend_handles_labels()
    from matplotlib.lines import Line2D
    handles += [Line2D([], [], color="k", lw=1.3), Line2D([], [], color="k", lw=1.0, ls=(0, (4, 3)))]
    labels += ["measured", "commanded"]
    ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)
    ax = axes[1]
    for j in range(log_.n_joints):
        ax.plot(t, ch["dq_meas"][:, j], color=colours[j], lw=1.3)
        ax.plot(t, ch["dq_cmd"][:, j], color=colours[j], lw=1.0, ls=(0, (4, 3)))
    lim = log_.meta.get("limits")
    if isinstance(lim, Mapping) and lim.get("velocity") is not None:
        v = np.asarray(lim["velocity"], dtype=float)
        label = "velocity limit" if np.ptp(v) == 0 else "velocity limit (lowest joint)"
        for s in (v.min(), -v.min()):
            ax.axhline(s, color="0.3", lw=0.9, ls=":", label=label if s > 0 else None)
        ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)
    ax.set_ylabel("joint velocity [rad/s]")
    ax = axes[2]
    ax.plot(t, 1e3 * np.asarray(ch["sigma_meas"], float), color="C0", lw=1.4, label="measured")
    ax.plot(t, 1e3 * np.asarray(ch["sigma_cmd"], float), color="C3", lw=1.0, ls=(0, (4, 3)), label="commanded")
    st = _plan_item(log_.meta, "sigma_t")
    if isinstance(st, (int, float)):
        ax.axhline(1e3 * st, color="0.4", lw=0.8, ls=":", label="sigma_t (plan)")
    ax.set_ylabel("sigma [mm]")
    ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)
    ax = axes[3]
    for k in range(ch["finger_force"].shape[1]):
        ax.plot(t, ch["finger_force"][:, k], lw=1.2, label=f"finger {k + 1}")
    ax.set_ylabel("finger force [N]")
    if ch["finger_force"].shape[1]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)
    ax = axes[4]
    dur = np.diff(t, append=t[-1] + log_.dt) if len(t) else np.zeros(0)
    for i, name in enumerate(names):
        on = np.asarray(ch["contacts"][:, i], bool)
        if on.any():
            edges = np.flatnonzero(np.diff(np.r_[0, on.astype(np.int8), 0]))
            bars = [(t[a], t[b - 1] + dur[b - 1] - t[a]) for a, b in zip(edges[::2], edges[1::2])]
            ax.broken_barh(bars, (i - 0.38, 0.76), color="#2ca02c" if name == "fingers-workpiece" else "#d62728")
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_ylim(len(names) - 0.5, -0.5)
    ax.set_ylabel("contacts")
    ax.set_xlabel("time [s]")
    # phase bands on every axis, labels on top of the first
    for p in log_.phases_present():
        idx = np.flatnonzero(log_.phase_mask(p))
        a, b = t[idx[0]], t[idx[-1]] + dur[idx[-1]]
        col = _PHASE_COLOURS[log_.phases.index(p) % len(_PHASE_COLOURS)]
        for axx in axes:
            axx.axvspan(a, b, color=col, alpha=0.55, lw=0, zorder=0)
            axx.axvline(a, color="0.55", lw=0.6, zorder=0.5)
        axes[0].text(0.5 * (a + b), 1.01, p, transform=axes[0].get_xaxis_transform(), ha="center", va="bottom",
                     fontsize=8, rotation=0 if (b - a) > 0.06 * max(log_.cycle_time, 1e-9) else 60)
    for axx in axes:
        axx.grid(True, lw=0.4, alpha=0.5)
        axx.margins(x=0)
    meta = log_.meta
    head = title or " | ".join(str(x) for x in (
        meta.get("scenario", Path(log_.source).name), f"outcome: {meta.get('outcome', '?')}",
        f"seed {meta.get('seed')}" if meta.get("seed") is not None else None,
        f"cycle {log_.cycle_time:.2f} s") if x)
    fig.suptitle(head, fontsize=11, y=0.995)
    fig.subplots_adjust(left=0.12, right=0.84, top=0.93, bottom=0.05)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    log.info("timeline figure %s", path)
    return path
