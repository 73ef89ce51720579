"""Commissioning checks of one recorded run (:class:`cell.bench.recording.RunLog`). Pure numpy, no simulator import.

``run_checks(log, limits, expect) -> list[Check]`` evaluates, by name:

* ``joint-position``: measured and commanded q within [lower, upper] over the whole run (value: the
  smallest margin to a limit, rad, negative = outside; limit 0).
* ``joint-velocity``, ``joint-acceleration``, ``joint-jerk``: the COMMANDED trajectory against the
  limits x (1 + 1e-6) (value: worst |x| / limit, limit 1). Velocity is max(|dq_cmd|, |dq_cmd implied by
  the q_cmd step|) (a position step is an infinite-velocity command); acceleration the first difference
  of dq_cmd over the tick spacing; jerk its second difference (non-uniform spacing handled). The
  differences run over the whole run, across phase boundaries: a hold after a rest-to-rest segment is
  continuous and gives no spike, while a jump in dq_cmd is reported (it is an infinite-acceleration
  command). Float32 storage rounding (np.finfo eps x max |value|, propagated through the difference) is
  allowed on top, so a profile that rides its limit passes after a save/load round trip.
* ``joint-velocity-measured``: |dq_meas| vs the velocity limit x 1.1 (value: worst ratio, limit 1.1).
* ``no-collision``: no contact channel other than "fingers-workpiece" (plus ``expect["allowed_contacts"]``)
  true at any tick; "arm-workpiece" is never allowed (value: colliding ticks).
* ``fingers-never-landed``: no "fingers-workpiece" contact before the "closing" phase.
* ``lift-held``: meta["lift"] (or meta["evaluation"]["lift"]) ``held``, and, with a known object pose, the
  object rose >= 80 % (``expect["min_lift_ratio"]``) of the tcp's rise over "lift" + "hold" (value: ratio).
* ``reached-grasp``: max of meta["evaluation"]["finger_errors_mm"] vs ``expect["max_finger_error_mm"]``
  (default 2.0 mm).
* ``cycle-time``: :attr:`RunLog.cycle_time` vs ``expect["max_cycle_time_s"]`` (passes without a limit).

``Check.passed`` is True, False or None; None = NOT EVALUATED (missing data, e.g. a run that ended at
perception), with the reason in ``detail``. :func:`checks_ok` treats None as not failing.
Joints are numbered from 1 in details; times are run times (s).
"""
from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cell.bench.recording import RunLog
from cell.core.config import LIFT_RATIO
from cell.pipeline.motion import JointLimits

__all__ = ["ArmLimits", "Check", "CHECK_NAMES", "EXPECT_KEYS", "run_checks", "format_checks", "checks_ok"]

_logger = logging.getLogger(__name__)

CHECK_NAMES = ("joint-position", "joint-velocity", "joint-acceleration", "joint-jerk", "joint-velocity-measured",
               "no-collision", "fingers-never-landed", "lift-held", "reached-grasp", "cycle-time")
#: keys accepted in ``expect``
EXPECT_KEYS = ("max_finger_error_mm", "max_cycle_time_s", "allowed_contacts", "min_lift_ratio")

_REL = 1e-6            # relative slack on the commanded limits
_MEASURED_FACTOR = 1.1  # measured velocity may exceed the limit by 10 %
_WANTED_CONTACT = "fingers-workpiece"
_NEVER_CONTACT = "arm-workpiece"


@dataclass(frozen=True)
class ArmLimits(JointLimits):
    """Per-joint limits (n_joints,): position lower/upper (rad), velocity (rad/s), acceleration (rad/s^2),
    jerk (rad/s^3): cell.pipeline.motion.JointLimits (same checks) with builders from a mapping of lists
    (meta["limits"], :meth:`from_mapping`) or any object with those attributes (:meth:`coerce`)."""

    @property
    def n_joints(self) -> int:
        return int(self.lower.size)

    @classmethod
    def from_mapping(cls, m: Mapping) -> ArmLimits:
        missing = [k for k in ("lower", "upper", "velocity", "acceleration", "jerk") if k not in m]
        if missing:
            raise ValueError(f"arm limits lack {', '.join(missing)}")
        return cls(*(m[k] for k in ("lower", "upper", "velocity", "acceleration", "jerk")))

    @classmethod
    def coerce(cls, obj) -> ArmLimits:
        """ArmLimits from an ArmLimits, a mapping of lists or an object with the five attributes."""
        if isinstance(obj, ArmLimits):
            return obj
        if isinstance(obj, Mapping):
            return cls.from_mapping(obj)
        if all(hasattr(obj, k) for k in ("lower", "upper", "velocity", "acceleration", "jerk")):
            return cls(obj.lower, obj.upper, obj.velocity, obj.acceleration, obj.jerk)
        raise ValueError(f"cannot build arm limits from {type(obj).__name__}")

    def to_dict(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("lower", "upper", "velocity", "acceleration", "jerk")}


def _num(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class Check:
    """One commissioning check. passed: True / False / None (None = not evaluated; ``detail`` says why).
    value, limit: the measured quantity and its bound (None if not applicable) in ``unit``."""

    name: str
    passed: bool | None
    value: float | None
    limit: float | None
    unit: str
    detail: str

    @property
    def status(self) -> str:
        return {True: "PASS", False: "FAIL", None: "N/A"}[self.passed]

    def to_dict(self) -> dict:
        return {"name": self.name, "passed": self.passed, "value": _num(self.value), "limit": _num(self.limit),
                "unit": self.unit, "detail": self.detail}


def checks_ok(checks: Sequence[Check]) -> bool:
    """True unless a check failed (not-evaluated checks do not fail)."""
    return all(c.passed is not False for c in checks)


def format_checks(checks: Sequence[Check]) -> str:
    """A fixed-width table: check, status, value, limit, unit, detail."""
    def f(v):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4g}"
    rows = [("check", "status", "value", "limit", "unit", "detail")]
    rows += [(c.name, c.status, f(c.value), f(c.limit), c.unit, c.detail) for c in checks]
    w = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = ["  ".join(r[i].ljust(w[i]) for i in range(5)) + "  " + r[5] for r in rows]
    lines.insert(1, "-" * (sum(w) + 10 + 6))
    n_fail = sum(c.passed is False for c in checks)
    n_na = sum(c.passed is None for c in checks)
    lines.append(f"{len(checks)} checks: {len(checks) - n_fail - n_na} passed, {n_fail} failed, {n_na} not evaluated")
    return "\n".join(lines)


# =========================================================================================== helpers
def _where(log_: RunLog, k: int) -> str:
    return f"t={float(log_.t[k]):.4f} s ({log_.phase_at(k)})"


def _eps(a: np.ndarray) -> np.ndarray | float:
    """Storage resolution per column of ``a`` (np.finfo(dtype).eps x max |column|; 0 for non-float): the
    rounding of a float32-stored value is at most half of that."""
    if not np.issubdtype(a.dtype, np.floating) or a.size == 0:
        return 0.0
    m = np.nanmax(np.abs(a), axis=0) if np.isfinite(a).any() else 0.0
    return np.finfo(a.dtype).eps * m


def _ratio_check(name: str, log_: RunLog, x: np.ndarray, ticks: np.ndarray, limit: np.ndarray,
                 allowance: np.ndarray, unit: str, factor: float = 1.0 + _REL, report_limit: float = 1.0,
                 note=None) -> Check:
    """Worst |x| / limit over rows (tick indices ``ticks``) and joints; passes while |x| <= limit x factor
    + allowance. ``note(row, joint) -> str``: optional remark on the first violation."""
    if x.size == 0:
        return Check(name, None, None, report_limit, "ratio", "not enough ticks to evaluate")
    a = np.abs(x)
    ratio = a / limit
    if not np.isfinite(ratio).any():
        return Check(name, None, None, report_limit, "ratio", "no finite samples")
    ratio_f = np.where(np.isfinite(ratio), ratio, -np.inf)
    r, j = np.unravel_index(int(np.argmax(ratio_f)), ratio.shape)
    worst = float(ratio[r, j])
    with np.errstate(invalid="ignore"):
        bad = ~(a <= limit * factor + allowance)
    bad &= ~np.isnan(a)
    k = int(ticks[r])
    desc = f"worst joint {j + 1} at {_where(log_, k)}: {a[r, j]:.4g} {unit} vs limit {limit[j]:.4g} {unit}"
    if not bad.any():
        extra = " (within the storage resolution)" if worst > factor else ""
        return Check(name, True, worst, report_limit, "ratio", desc + extra)
    rows = np.flatnonzero(bad.any(axis=1))
    r0 = int(rows[0])
    j0 = int(np.flatnonzero(bad[r0])[0])
    k0 = int(ticks[r0])
    first = f"first violation joint {j0 + 1} at {_where(log_, k0)}"
    remark = note(r0, j0) if note is not None else ""
    if remark:
        first += f" ({remark})"
    return Check(name, False, worst, report_limit, "ratio", f"{first}; {desc}; {int(bad.sum())} sample(s) over")


def _commanded_checks(log_: RunLog, lim: ArmLimits) -> list[Check]:
    t = np.asarray(log_.t, dtype=np.float64)
    q_raw, dq_raw = log_.channels["q_cmd"], log_.channels["dq_cmd"]
    q, dq = np.asarray(q_raw, np.float64), np.asarray(dq_raw, np.float64)
    n, nj = len(t), q.shape[1]
    e_q, e_dq = _eps(q_raw), _eps(dq_raw)
    h = np.diff(t)[:, None]
    out = []
    # velocity at tick k: dq_cmd, or the velocity implied by the q_cmd step from tick k-1 when larger
    if n:
        v_step = np.vstack([np.zeros((1, nj)), np.diff(q, axis=0) / h])
        use_step = np.abs(v_step) > np.abs(dq)
        v = np.where(use_step, v_step, dq)
        allow = np.where(use_step, np.vstack([np.zeros((1, nj)), 2 * e_q / h]), e_dq)

        def note_v(r, j):
            return "q_cmd step between ticks" if use_step[r, j] else ""
        out.append(_ratio_check("joint-velocity", log_, v, np.arange(n), lim.velocity, allow, "rad/s", note=note_v))
    else:
        out.append(Check("joint-velocity", None, None, 1.0, "ratio", "no ticks"))
    # acceleration at tick k: (dq_k - dq_{k-1}) / (t_k - t_{k-1})
    if n >= 2:
        step = np.diff(dq, axis=0)

        def note_a(r, j):
            return f"velocity step of {step[r, j]:.4g} rad/s in one tick"
        out.append(_ratio_check("joint-acceleration", log_, step / h, np.arange(1, n), lim.acceleration,
                                2 * e_dq / h, "rad/s^2", note=note_a))
    else:
        out.append(Check("joint-acceleration", None, None, 1.0, "ratio", "fewer than 2 ticks"))
    # jerk at tick k (centre): 2 (a_{k+1/2} - a_{k-1/2}) / (t_{k+1} - t_{k-1})
    if n >= 3:
        a = np.diff(dq, axis=0) / h
        span = (t[2:] - t[:-2])[:, None]
        jerk = 2 * np.diff(a, axis=0) / span
        allow = 2 * (2 * e_dq / h[1:] + 2 * e_dq / h[:-1]) / span
        out.append(_ratio_check("joint-jerk", log_, jerk, np.arange(1, n - 1), lim.jerk, allow, "rad/s^3"))
    else:
        out.append(Check("joint-jerk", None, None, 1.0, "ratio", "fewer than 3 ticks"))
    return out


def _position_check(log_: RunLog, lim: ArmLimits) -> Check:
    worst = (math.inf, "", True)
    for ch in ("q_meas", "q_cmd"):
        raw = log_.channels[ch]
        q = np.asarray(raw, np.float64)
        if not len(q) or not np.isfinite(q).any():
            continue
        slack = _eps(raw) + np.finfo(raw.dtype).eps * np.maximum(np.abs(lim.lower), np.abs(lim.upper)) \
            if np.issubdtype(raw.dtype, np.floating) else 0.0
        lo, hi = q - lim.lower, lim.upper - q
        margin = np.fmin(lo, hi)
        margin_f = np.where(np.isfinite(margin), margin, np.inf)
        k, j = np.unravel_index(int(np.argmin(margin_f)), margin.shape)
        m = float(margin[k, j])
        # the storage rounding of float32 values counts as inside
        inside = m >= -float(np.broadcast_to(slack, (q.shape[1],))[j])
        side = "lower" if lo[k, j] < hi[k, j] else "upper"
        bound = lim.lower[j] if side == "lower" else lim.upper[j]
        desc = (f"{'measured' if ch == 'q_meas' else 'commanded'} joint {j + 1} at {_where(log_, int(k))}: "
                f"q={q[k, j]:.5f} rad, {side} limit {bound:.5f} rad")
        if m < worst[0]:
            worst = (m, desc, inside)
    if worst[0] == math.inf:
        return Check("joint-position", None, None, 0.0, "rad", "no joint samples")
    m, desc, inside = worst
    if inside:
        return Check("joint-position", True, max(m, 0.0), 0.0, "rad", f"smallest margin {max(m, 0.0):.4g} rad: {desc}")
    return Check("joint-position", False, m, 0.0, "rad", f"outside by {-m:.4g} rad: {desc}")


def _contact(log_: RunLog, name: str) -> np.ndarray | None:
    names = log_.contact_names
    return np.asarray(log_.channels["contacts"][:, names.index(name)], bool) if name in names else None


def _collision_check(log_: RunLog, allowed: set[str]) -> Check:
    names = log_.contact_names
    if not names:
        return Check("no-collision", None, None, 0.0, "ticks", "no contact channels recorded")
    if not len(log_):
        return Check("no-collision", None, None, 0.0, "ticks", "no ticks")
    forbidden = [i for i, c in enumerate(names) if c not in allowed or c == _NEVER_CONTACT]
    if not forbidden:
        return Check("no-collision", True, 0.0, 0.0, "ticks", "every recorded contact channel is allowed")
    C = np.asarray(log_.channels["contacts"][:, forbidden], bool)
    hit = C.any(axis=1)
    if not hit.any():
        return Check("no-collision", True, 0.0, 0.0, "ticks",
                     f"no contact on {', '.join(names[i] for i in forbidden)}")
    k = int(np.argmax(hit))
    first = [names[forbidden[i]] for i in np.flatnonzero(C[k])]
    per = {names[forbidden[i]]: int(C[:, i].sum()) for i in range(len(forbidden)) if C[:, i].any()}
    phases = sorted({log_.phase_at(i) for i in np.flatnonzero(hit)}, key=log_.phases.index)
    return Check("no-collision", False, float(hit.sum()), 0.0, "ticks",
                 f"first {', '.join(first)} at {_where(log_, k)}; ticks per channel "
                 f"{', '.join(f'{c}: {n}' for c, n in per.items())}; phases {', '.join(phases)}")


def _landed_check(log_: RunLog) -> Check:
    c = _contact(log_, _WANTED_CONTACT)
    if c is None:
        return Check("fingers-never-landed", None, None, 0.0, "ticks", f"no {_WANTED_CONTACT!r} contact channel")
    if "closing" not in log_.phases:
        return Check("fingers-never-landed", None, None, 0.0, "ticks", "the log has no 'closing' phase")
    before = np.isin(log_.channels["phase"], [i for i, p in enumerate(log_.phases)
                                               if i < log_.phases.index("closing")])
    if not before.any():
        return Check("fingers-never-landed", None, None, 0.0, "ticks", "no ticks before 'closing'")
    hit = c & before
    reached = "closing" in log_.phases_present()
    scope = "before closing" if reached else f"in {', '.join(p for p in log_.phases_present())} (closing not reached)"
    if not hit.any():
        return Check("fingers-never-landed", True, 0.0, 0.0, "ticks", f"no finger-workpiece contact {scope}")
    k = int(np.argmax(hit))
    return Check("fingers-never-landed", False, float(hit.sum()), 0.0, "ticks",
                 f"fingers touched the workpiece at {_where(log_, k)}, {int(hit.sum())} tick(s) before closing")


def _lift_meta(meta: Mapping) -> Mapping | None:
    lift = meta.get("lift")
    if not isinstance(lift, Mapping):
        ev = meta.get("evaluation")
        lift = ev.get("lift") if isinstance(ev, Mapping) else None
    return lift if isinstance(lift, Mapping) else None


def _lift_check(log_: RunLog, min_ratio: float) -> Check:
    lift = _lift_meta(log_.meta)
    mask = np.zeros(len(log_), bool)
    for p in ("lift", "hold"):
        if p in log_.phases:
            mask |= log_.phase_mask(p)
    idx = np.flatnonzero(mask)
    ratio_ch = None
    why = ""
    if idx.size >= 2:
        z = np.asarray(log_.channels["object_pose"][idx, 3], np.float64)
        tz = np.asarray(log_.channels["tcp"][idx, 2], np.float64)
        fin = np.flatnonzero(np.isfinite(z))
        if fin.size >= 2 and np.isfinite(tz[[fin[0], fin[-1]]]).all():
            tcp_rise = float(tz[fin[-1]] - tz[fin[0]])
            obj_rise = float(z[fin[-1]] - z[fin[0]])
            if tcp_rise > 1e-6:
                ratio_ch = obj_rise / tcp_rise
                why = f"recorded object rise {obj_rise * 1e3:.2f} mm / tcp rise {tcp_rise * 1e3:.2f} mm"
            else:
                why = f"the tcp did not rise during lift/hold ({tcp_rise * 1e3:.3g} mm)"
    if lift is None and ratio_ch is None:
        reason = "no lift data (meta has no 'lift' and the log no lift ticks with a known object pose)"
        return Check("lift-held", None, None, min_ratio, "ratio", reason + (f"; {why}" if why else ""))
    parts, passed = [], True
    ratio = ratio_ch
    if lift is not None:
        held = lift.get("held")
        if held is None:
            parts.append("meta lift has no 'held'")
        else:
            passed &= bool(held)
            parts.append(f"meta: held={bool(held)}")
        o, tr = lift.get("object_rise"), lift.get("tcp_rise")
        if ratio is None and isinstance(o, (int, float)) and isinstance(tr, (int, float)) and tr > 1e-6:
            ratio = float(o) / float(tr)
            parts.append(f"meta object rise {o * 1e3:.2f} mm / tcp rise {tr * 1e3:.2f} mm")
    if ratio_ch is not None:
        ok = ratio_ch >= min_ratio
        passed &= ok
        parts.append(why + (f" {'>=' if ok else '<'} {min_ratio:.0%}"))
    elif why:
        parts.append(why)
    if lift is not None and lift.get("held") is None and ratio_ch is None:
        return Check("lift-held", None, ratio, min_ratio, "ratio", "; ".join(parts))
    return Check("lift-held", bool(passed), ratio, min_ratio, "ratio", "; ".join(parts))


def _grasp_check(log_: RunLog, max_mm: float) -> Check:
    ev = log_.meta.get("evaluation")
    errs = ev.get("finger_errors_mm") if isinstance(ev, Mapping) else None
    if errs is None:
        return Check("reached-grasp", None, None, max_mm, "mm", "no grasp evaluation in meta (run ended before closing?)")
    e = np.asarray([np.nan if v is None else v for v in np.ravel(errs)], dtype=float)
    if not np.isfinite(e).any():
        return Check("reached-grasp", None, None, max_mm, "mm", "finger errors are all unknown")
    k = int(np.nanargmax(e))
    v = float(e[k])
    return Check("reached-grasp", v <= max_mm, v, max_mm, "mm",
                 f"max finger error {v:.3f} mm at finger {k + 1} (errors {', '.join(f'{x:.2f}' for x in e)} mm)")


def _cycle_check(log_: RunLog, max_s: float | None) -> Check:
    if not len(log_):
        return Check("cycle-time", None, None, max_s, "s", "no ticks")
    v = log_.cycle_time
    if max_s is None:
        return Check("cycle-time", True, v, None, "s", "no limit set")
    return Check("cycle-time", v <= max_s, v, float(max_s), "s", f"cycle {v:.3f} s vs limit {float(max_s):.3f} s")


def run_checks(log: RunLog, limits: ArmLimits | Mapping | Any | None = None,
               expect: Mapping | None = None) -> list[Check]:
    """The commissioning checks of the module doc, in :data:`CHECK_NAMES` order. limits: ArmLimits, a mapping
    of lists or an object with the five limit attributes; None uses meta["limits"]. expect: optional keys
    :data:`EXPECT_KEYS`. Raises ValueError for unusable limits or unknown expect keys."""
    expect = dict(expect or {})
    unknown = sorted(set(expect) - set(EXPECT_KEYS))
    if unknown:
        raise ValueError(f"unknown expect key(s) {', '.join(unknown)}; known: {', '.join(EXPECT_KEYS)}")
    if limits is None:
        if "limits" not in log.meta:
            raise ValueError("no arm limits given and the log's meta has no 'limits'")
        limits = log.meta["limits"]
    lim = ArmLimits.coerce(limits)
    if lim.n_joints != log.n_joints:
        raise ValueError(f"arm limits are for {lim.n_joints} joints, the log has {log.n_joints}")
    allowed = {_WANTED_CONTACT, *map(str, expect.get("allowed_contacts", ()))} - {_NEVER_CONTACT}
    checks = [_position_check(log, lim)]
    checks += _commanded_checks(log, lim)
    dqm = np.asarray(log.channels["dq_meas"], np.float64)
    if len(dqm):
        checks.append(_ratio_check("joint-velocity-measured", log, dqm, np.arange(len(dqm)), lim.velocity, 0.0,
                                   "rad/s", factor=_MEASURED_FACTOR, report_limit=_MEASURED_FACTOR))
    else:
        checks.append(Check("joint-velocity-measured", None, None, _MEASURED_FACTOR, "ratio", "no ticks"))
    checks.append(_collision_check(log, allowed))
    checks.append(_landed_check(log))
    checks.append(_lift_check(log, float(expect.get("min_lift_ratio", LIFT_RATIO))))
    checks.append(_grasp_check(log, float(expect.get("max_finger_error_mm", 2.0))))
    mc = expect.get("max_cycle_time_s")
    checks.append(_cycle_check(log, None if mc is None else float(mc)))
    for c in checks:
        (_logger.info if c.passed is False else _logger.debug)("check %s: %s %s", c.name, c.status, c.detail)
    return checks
