"""Golden-run comparison of two run logs (cell.bench.recording.RunLog), phase by phase:
:class:`Tolerances`, :class:`Departure`, :class:`Comparison`, :func:`compare_runs`."""
from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from cell.bench.recording import UNITS, RunLog
from cell.core.interfaces import PHASES
from cell.core.util import to_jsonable

log = logging.getLogger(__name__)

__all__ = ["Tolerances", "Departure", "Comparison", "compare_runs"]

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
        unit = UNITS.get(ch, "")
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


def plan_item(meta: Mapping, key: str):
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


