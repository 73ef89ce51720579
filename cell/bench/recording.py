"""Recorded runs of the cell: per-tick telemetry and a compact on-disk run log (the golden-run comparison:
cell.bench.comparison; the timeline figure: cell.bench.timeline). Pure numpy; no simulator import.

* :class:`TelemetryBuffer`: the simulator appends one row per control tick (one physics step of ``dt`` s);
  amortised O(1) (capacity doubles).
* :class:`RunLog`: ``meta`` (JSON-able dict), ``channels`` (arrays, one row per tick, see :data:`CHANNELS`)
  and ``frames`` (decision-point camera frames). :meth:`RunLog.save` writes ONE compressed ``.npz``
  (float channels as float32 except ``t``, float64), atomically; :meth:`RunLog.load` checks the format
  version, the channels and their lengths and raises :class:`RunLogError` (one line naming the file).
* cell.bench.comparison.compare_runs: golden-run regression. The runs are aligned PHASE BY PHASE by the time since the
  phase start (the new run interpolated onto the golden's phase-relative tick times over the common
  duration); every channel/phase whose difference exceeds its :class:`Tolerances` entry becomes a
  :class:`Departure` (first time, max difference, component). Meta (outcome, plan) and the phase
  structure (phases present, durations) are compared too.
* cell.bench.timeline.plot_timeline: a PNG of the run (joints, velocities, sigma, finger forces, contacts, phases).

Units: s, m, rad, N; world (table) frame. Tick k at time ``t[k]`` holds the state after that tick's
physics step and the command applied in it. In reports joints and fingers are numbered from 1 (as in
files); ``Departure.index`` is the 0-based column.

On-disk layout (``FORMAT_VERSION`` 1): members ``meta`` (UTF-8 JSON as uint8 bytes), ``channel/<name>``,
``frame/<name>/rgb`` (H, W, 3) uint8, ``frame/<name>/depth`` (H, W) float32 m and
``frame/<name>/calibration`` (UTF-8 JSON).
"""
from __future__ import annotations

import contextlib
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
    "TelemetryBuffer", "RunLog", "CALIBRATION_FIELDS",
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

UNITS = {"t": "s", "q_cmd": "rad", "dq_cmd": "rad/s", "q_meas": "rad", "dq_meas": "rad/s", "sigma_cmd": "m",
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
