"""Statistics of the records: outcome rates with Wilson intervals per strategy, condition and
displacement bin (:func:`summarize`, :func:`write_summary`) and the headline numbers (:func:`headline`).
"""
from __future__ import annotations

import csv
import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from cell.experiments.spec import EPS, OBSERVED_CLASSES, STRATEGIES

log = logging.getLogger(__name__)

__all__ = [
    "wilson_interval",    "summarize", "write_summary", "headline", "is_error",
]

# =========================================================================================== summary
def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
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
    when n = 0); success_ci_*: 95 % Wilson interval; agree = the closing's class (closed_class) equals the predicted one;
    magnitude_mean: the mean magnitude of the bin's trials with an outcome."""
    bins = list(bins)
    vals = [_bin_value(r, unit) for r in records]
    if len(bins) < 2:
        top = max([v for v in vals if v is not None] + [0.0])
        step = 0.25 if unit == "tolerance" else 0.001
        bins = list(np.arange(0.0, top + step + EPS, step))
    if any(v is not None and v > bins[-1] + EPS for v in vals):
        bins = bins + [math.inf]                                  # an overflow bin beyond the last edge
    groups: dict = {}
    for r, v in zip(records, vals):
        if v is None:
            b = None
        else:
            b = next(i for i in range(len(bins) - 1) if v <= bins[i + 1] + EPS)
        groups.setdefault((_condition(r), b), []).append(r)
    rows = []
    for (cond, b), group in sorted(groups.items(), key=lambda kv: (kv[0][0], -1 if kv[0][1] is None else kv[0][1])):
        rs = [r for r in group if not is_error(r)]
        n_err = len(group) - len(rs)
        n = len(rs)
        succ = sum(r.get("observed") == "grasped-predicted" for r in rs)
        lo, hi = wilson_interval(succ, n) if n else (None, None)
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
    agreement among the ``n_predicted`` trials that have a prediction. Agreement compares the prediction with
    where the closing ended (the record's ``closed_class``: what a caging prediction is about);
    ``agreement_predicted_final`` compares it with the final outcome, the lift included, and
    ``lift_held_after_predicted_closing`` is the fraction of the ``n_closed_predicted`` trials whose closing
    ended in the predicted grasp that the lift then held (grasped-predicted). ``n_certain`` predictions are
    certain (the perceived outline's error bound cannot change them; ``coverage_certain`` of the predicted
    ones) and ``agreement_certain`` is their agreement; per strategy likewise, and the success inside the
    certain predicted region (``success_in_certain_region``). Crashed trials (see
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
    region, certain_region = {}, {}
    for r in records:
        if r.get("strategy") == "caging" and r.get("prediction"):
            region[_scene_disp(r)] = r["prediction"]["predicted"] == "predicted-grasp"
            certain_region[_scene_disp(r)] = region[_scene_disp(r)] and not r["prediction"].get("uncertain")
    for s in STRATEGIES:
        rs = [r for r in records if r.get("strategy") == s]
        if not rs and not errors_by_strategy.get(s):
            continue
        ball = [r for r in rs if ((r.get("disturbance") or {}).get("magnitude_rel") is not None
                                  and r["disturbance"]["magnitude_rel"] <= 1 + 1e-6)]
        reg = [r for r in rs if region.get(_scene_disp(r))]
        creg = [r for r in rs if certain_region.get(_scene_disp(r))]
        cert = [r for r in rs if _certain(r)]
        out["strategies"][s] = {
            "n": len(rs), "errors": errors_by_strategy.get(s, 0), "success_rate": _rate(rs),
            "n_in_ball": len(ball), "success_in_ball": _rate(ball),
            "n_in_region": len(reg), "success_in_region": _rate(reg),
            "n_in_certain_region": len(creg), "success_in_certain_region": _rate(creg),
            "agreement": sum(bool(r.get("agree")) for r in rs) / len(rs) if rs else None,
            "n_certain": len(cert),
            "agreement_certain": sum(bool(r.get("agree")) for r in cert) / len(cert) if cert else None}
    out["agreement"] = sum(bool(r.get("agree")) for r in records) / len(records) if records else None
    # the trials the planner made a prediction for (a plan-failure has none: no cage to predict from)
    predicted = [r for r in records if (r.get("prediction") or {}).get("predicted") is not None]
    out["n_predicted"] = len(predicted)
    out["agreement_predicted"] = (sum(bool(r.get("agree")) for r in predicted) / len(predicted)
                                  if predicted else None)
    # the same against the final outcome, the lift included (a part that reached the predicted grasp and
    # slipped out of the fingers in the lift agrees above, not here)
    out["agreement_predicted_final"] = (sum(bool(r.get("agree_final", r.get("agree"))) for r in predicted)
                                        / len(predicted) if predicted else None)
    # the predictions the perceived outline's error cannot change (prediction.uncertain false)
    certain = [r for r in predicted if _certain(r)]
    out["n_certain"] = len(certain)
    out["coverage_certain"] = len(certain) / len(predicted) if predicted else None
    out["agreement_certain"] = sum(bool(r.get("agree")) for r in certain) / len(certain) if certain else None
    closed_pred = [r for r in predicted if r.get("closed_class") == "predicted-grasp"]
    out["n_closed_predicted"] = len(closed_pred)
    out["lift_held_after_predicted_closing"] = (sum(r.get("observed") == "grasped-predicted" for r in closed_pred)
                                                / len(closed_pred) if closed_pred else None)
    by_basis = {}
    for r in records:
        basis = (r.get("prediction") or {}).get("predicted_basis") or "none"
        by_basis.setdefault(basis, []).append(bool(r.get("agree")))
    out["agreement_by_basis"] = {k: {"n": len(v), "agreement": sum(v) / len(v)} for k, v in sorted(by_basis.items())}
    walls = [r.get("timing", {}).get("wall_s") for r in records]
    walls = [w for w in walls if w]
    out["mean_trial_wall_s"] = float(np.mean(walls)) if walls else None
    return out


def _certain(r: dict) -> bool:
    """A prediction the perceived outline's error cannot change (cell.experiments.predict.predict_outcome)."""
    p = r.get("prediction") or {}
    return p.get("predicted") is not None and not p.get("uncertain")


def _scene_disp(r: dict) -> str:
    sp = dict(r["spec"])
    sp.pop("strategy", None)
    return json.dumps(sp, sort_keys=True)


def _rate(rs: Sequence[dict]) -> float | None:
    return sum(r.get("observed") == "grasped-predicted" for r in rs) / len(rs) if rs else None
