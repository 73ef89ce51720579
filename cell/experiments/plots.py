"""Figures of an error-tolerance experiment (matplotlib), written next to its results. The backend is
left to the caller (without a display matplotlib falls back to a headless one by itself).

* ``success_vs_displacement.png``: success rate (observed grasped-predicted) against the effective
  displacement magnitude per strategy, 95 % Wilson intervals, one panel per condition;
* ``tolerance_region.png``: per strategy (columns) and disturbance level (rows), the predicted outcome of
  object displacements (dx, dy) at dtheta = 0 (the cage slice at the strategy's opening, from the first
  perceived scene; under a shake or pushes that map swept by the row's displacement envelope), the tolerance
  circle, and every trial with |dtheta| below half a degree drawn at its effective displacement,
  coloured by its observed outcome (a black ring: prediction and physics disagree; a diamond: an uncertain
  prediction, one the perceived outline's error can change);
* ``confusion.png``: predicted against observed outcome per strategy and over all trials.

Crashed trials (records with an ``error``) are no pick outcome: they are left out of every rate, count and
marker, and the number left out is written in the legend or title.

Units on the axes: millimetres and multiples of the caging plan's tolerance.
"""
from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib.colors
import matplotlib.lines
import matplotlib.patches
import matplotlib.pyplot as plt
import numpy as np

from cell.experiments.results import is_error, summarize
from cell.experiments.spec import OBSERVED_CLASSES, PLANS_DIR, PREDICTED_CLASSES, STRATEGIES

log = logging.getLogger(__name__)

__all__ = ["make_figures", "plot_success", "plot_tolerance_region", "plot_confusion", "CLASS_COLORS"]

CLASS_COLORS = {"predicted-grasp": "tab:green", "other-grasp": "tab:orange", "escapes": "tab:red",
                "finger-on-object": "0.35", "failure": "tab:purple"}
STRATEGY_STYLE = {"caging": ("tab:blue", "o"), "direct": ("tab:red", "s"), "naive": ("tab:olive", "^")}
_ROT_LIMIT = math.radians(0.5)


def make_figures(out: str | Path, records: Sequence[dict], unit: str = "tolerance", name: str = "",
                 bins: Sequence[float] = ()) -> list[Path]:
    """The three figures of the experiment into ``out`` (returns their paths); ``bins``: the summary's
    displacement bin edges."""
    out = Path(out)
    maps = load_maps(out)
    figs = [plot_success(records, out / "success_vs_displacement.png", unit, name, bins),
            plot_tolerance_region(records, maps, out / "tolerance_region.png", name),
            plot_confusion(records, out / "confusion.png", name)]
    log.info("figures written: %s", ", ".join(str(f) for f in figs))
    return figs


def load_maps(out: Path) -> dict:
    """The experiment's prediction maps (``plans/<plan_key>.npz``) by plan key."""
    maps = {}
    for f in sorted((out / PLANS_DIR).glob("*.npz")):
        if f.name.endswith(".tmp.npz"):
            continue
        with np.load(f) as z:
            maps[f.stem] = {k: z[k] for k in z.files}
    return maps


def _cond_label(cond_rest: tuple) -> str:
    obj, grip, fr, amp, freq, push, noise, cal = cond_rest
    g = json.loads(grip)
    bits = [Path(obj).stem if "/" in obj else obj, g.get("kind", "?"), f"finger mu {fr:g}"]
    if amp:
        bits.append(f"vibration {amp * 1e3:g} mm @ {freq:g} Hz")
    if push:
        bits.append(f"pushes {push:g} N")
    bits.append(f"depth noise {noise * 1e3:g} mm")
    if json.loads(cal) and any(json.loads(cal)):
        c = json.loads(cal)
        bits.append(f"calibration ({c[0] * 1e3:g}, {c[1] * 1e3:g} mm, {math.degrees(c[2]):g} deg)")
    return ", ".join(bits)


def plot_success(records: Sequence[dict], out: str | Path, unit: str = "tolerance", name: str = "",
                 bins: Sequence[float] = ()) -> Path:
    """Success rate against the effective displacement magnitude (x: the mean magnitude of each bin's
    trials), per strategy, one panel per condition; dotted: the fraction predicted to succeed."""
    out = Path(out)
    all_rows = [r for r in summarize(records, bins, unit) if r["bin_lo"] is not None]
    rows = [r for r in all_rows if r["n"] > 0]           # a bin of crashed trials only has no rate
    conds = sorted({tuple(_row_cond(r)) for r in rows})
    n = max(1, len(conds))
    cols = min(n, 2)
    nrows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(nrows, cols, figsize=(6.4 * cols, 5.0 * nrows), squeeze=False, layout="constrained")
    scale = 1.0 if unit == "tolerance" else 1e3
    for ax, cond in zip(axes.ravel(), conds):
        for s in STRATEGIES:
            rs = sorted([r for r in rows if r["strategy"] == s and tuple(_row_cond(r)) == cond],
                        key=lambda r: r["bin_lo"])
            if not rs:
                continue
            x = np.array([r["magnitude_mean"] for r in rs]) * scale
            y = np.array([r["success_rate"] for r in rs])
            lo = np.array([r["success_ci_lo"] for r in rs])
            hi = np.array([r["success_ci_hi"] for r in rs])
            col, mk = STRATEGY_STYLE[s]
            n_err = sum(r["errors"] for r in all_rows if r["strategy"] == s and tuple(_row_cond(r)) == cond)
            ax.plot(x, y, marker=mk, color=col, label=f"{s} (n = {sum(r['n'] for r in rs)}"
                                                      + (f"; {n_err} crashed, left out)" if n_err else ")"))
            ax.fill_between(x, lo, hi, color=col, alpha=0.15, lw=0)
            pred = np.array([r["predicted_success"] / r["n"] for r in rs])
            ax.plot(x, pred, ls=":", color=col, lw=1.2)
        if unit == "tolerance":
            ax.axvline(1.0, color="k", ls="--", lw=0.8)
            ax.text(1.0, 0.02, " predicted tolerance", fontsize=7, rotation=90, va="bottom")
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("effective displacement |(dx, dy, L_c dtheta)| " +
                      ("(multiples of the caging tolerance)" if unit == "tolerance" else "(mm)"))
        ax.set_ylabel("reached the predicted grasp")
        ax.set_title(_cond_label(cond), fontsize=8)
        ax.grid(alpha=0.3)
        # below the axes: inside, the legend would hide bands and points
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, frameon=False,
                  title="solid: observed, dotted: predicted", title_fontsize=7)
    for ax in axes.ravel()[len(conds):]:
        ax.axis("off")
    fig.suptitle(f"{name}: success rate against displacement (bands: 95 % Wilson intervals)", fontsize=10)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def _row_cond(r: dict) -> list:
    return [r["object"], r["gripper"], r["finger_friction"], r["vibration_amplitude"], r["vibration_frequency"],
            r["push_force"], r["depth_noise"], r["calibration_error"]]


def _disturbance_key(r: dict) -> str:
    """A record's disturbance level (its vibration settings; "" for none) as a sortable key."""
    vib = (r.get("disturbance") or {}).get("vibration") or (r.get("spec") or {}).get("vibration") or {}
    return json.dumps({k: vib[k] for k in sorted(vib)}) if vib else ""


def _disturbance_label(key: str) -> str:
    if not key:
        return "no disturbance"
    vib = json.loads(key)
    parts = []
    if vib.get("amplitude"):
        parts.append(f"shake {vib['amplitude'] * 1e3:g} mm at {vib.get('frequency', 0):g} Hz")
    if vib.get("push_force"):
        parts.append(f"pushes {vib['push_force']:g} N at {vib.get('push_rate', 0):g} /s")
    return ", ".join(parts) or "disturbance " + key


def _row_envelope(rs: Sequence[dict]) -> tuple[np.ndarray, str] | None:
    """The translations (k, 2; m) one row's envelope predictions swept, for its background, and a label: the
    segment [lo, hi] u of the shake when every trial of the row shares one axis (grown by the pushes' radius
    as a ring of points), else the disc of the largest any-axis radius. None without an envelope."""
    envs = [(r.get("prediction") or {}).get("envelope") for r in rs]
    envs = [e for e in envs if e]
    if not envs:
        return None
    dirs = {round(float(e["direction"]), 6) for e in envs if e.get("direction") is not None}
    push = max(float(e.get("push_mm", 0.0)) for e in envs) * 1e-3
    ring = [(0.0, 0.0)] if push <= 0 else [(push * math.cos(a), push * math.sin(a))
                                          for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)] + [(0.0, 0.0)]
    if len(dirs) == 1 and all(e.get("shake_lo_mm") is not None for e in envs):
        d = next(iter(dirs))
        lo = min(float(e["shake_lo_mm"]) for e in envs) * 1e-3
        hi = max(float(e["shake_hi_mm"]) for e in envs) * 1e-3
        t = np.linspace(lo, hi, 41)
        seg = np.c_[t * math.cos(d), t * math.sin(d)]
        pts = (seg[:, None, :] + np.asarray(ring)[None, :, :]).reshape(-1, 2)
        return pts, (f"background: the cage slice swept by the envelope (shake {lo * 1e3:+.2f}..{hi * 1e3:+.2f} mm "
                     f"along {math.degrees(d):.0f} deg" + (f", pushes {push * 1e3:.2f} mm" if push > 0 else "") + ")")
    rad = max(float(e.get("radius_mm", 0.0)) for e in envs) * 1e-3
    a = np.linspace(0, 2 * math.pi, 48, endpoint=False)
    pts = np.vstack([[(0.0, 0.0)]] + [np.c_[f * rad * np.cos(a), f * rad * np.sin(a)] for f in (0.25, 0.5, 0.75, 1.0)])
    return pts, f"background: the cage slice swept by any-axis envelope (disc of {rad * 1e3:.2f} mm)"


def _swept_map(codes: np.ndarray, grid: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The outcome map of a displacement plus every translation of ``offsets`` (m), by the envelope's rule
    (cell.sim.disturbance.envelope_outcome_code: 0 when every translation gives 0, else 3 if any gives 3,
    else the most frequent other code), with the map's own codes looked up at the nearest grid cell; beyond
    the grid a translation counts as ESCAPES (2)."""
    h = float(grid[1] - grid[0])
    n = len(grid)
    shifts = {(int(round(ox / h)), int(round(oy / h))) for ox, oy in offsets}
    big = np.full((n + 2 * n, n + 2 * n), 2, dtype=np.int8)
    big[n:2 * n, n:2 * n] = codes
    all0 = np.ones((n, n), bool)
    any3 = np.zeros((n, n), bool)
    counts = np.zeros((4, n, n), np.int32)
    for sx, sy in shifts:                     # map rows are dy, columns dx
        if abs(sx) >= n or abs(sy) >= n:
            win = np.full((n, n), 2, np.int8)
        else:
            win = big[n + sy:2 * n + sy, n + sx:2 * n + sx]
        all0 &= win == 0
        any3 |= win == 3
        for c in (1, 2):
            counts[c] += win == c
    out = np.where(counts[2] > counts[1], 2, 1).astype(np.int8)
    out[any3] = 3
    out[all0] = 0
    return out


def plot_tolerance_region(records: Sequence[dict], maps: dict, out: str | Path, name: str = "") -> Path:
    """Predicted outcome of displacements (dx, dy) at dtheta = 0 per strategy (columns) and disturbance level
    (rows: no disturbance, then each vibration / push setting) with the trials' observed outcomes drawn on it
    (first scene's map; the other scenes' predicted-region boundaries as thin lines). A disturbed row's
    background is the first scene's map swept by that row's displacement envelope (:func:`_swept_map`), on
    the map's own grid: the trials' own predictions test the envelope against the exact outline."""
    out = Path(out)
    strategies = [s for s in STRATEGIES if any(r.get("strategy") == s for r in records)]
    levels = sorted({_disturbance_key(r) for r in records if not is_error(r)}) or [""]
    ncols, nrows = max(1, len(strategies)), len(levels)
    fig, axes = plt.subplots(nrows, ncols, figsize=(max(5.2 * ncols, 8.0), 4.9 * nrows + 1.2), squeeze=False,
                             layout="constrained")
    keys = []
    for r in records:
        k = r.get("plan_key")
        if k and k in maps and k not in keys:
            keys.append(k)
    cmap = matplotlib.colors.ListedColormap([CLASS_COLORS[c] for c in PREDICTED_CLASSES])
    for row, level in enumerate(levels):
        for ax, s in zip(axes[row], strategies):
            rs = [r for r in records if r.get("strategy") == s and not is_error(r) and _disturbance_key(r) == level]
            _region_panel(ax, s, rs, maps, keys, cmap, _disturbance_label(level) if nrows > 1 else "")
    handles = [matplotlib.lines.Line2D([], [], ls="", marker="o", color=CLASS_COLORS[c], label=f"observed {c}")
               for c in OBSERVED_CLASSES]
    handles += [matplotlib.patches.Patch(color=CLASS_COLORS[c], alpha=0.35, label=f"predicted {c}")
                for c in PREDICTED_CLASSES]
    handles += [matplotlib.lines.Line2D([], [], ls="", marker="o", mfc="w", mec="k", label="disagrees with prediction"),
                matplotlib.lines.Line2D([], [], ls="", marker="D", mfc="0.6", mec="none",
                                        label="uncertain prediction (diamond)"),
                matplotlib.lines.Line2D([], [], ls="--", color="k", label="translation tolerance"),
                matplotlib.lines.Line2D([], [], ls=":", color="k", label="tolerance ball radius")]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(4, max(2, ncols + 1)), fontsize=7, frameon=False)
    fig.suptitle(f"{name}: predicted tolerance region (dtheta = 0 slice) and observed outcomes\n"
                 "(trials of several seeds at one displacement are spread on a small ring)", fontsize=10)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def _region_panel(ax, s: str, rs: Sequence[dict], maps: dict, keys: list, cmap, level: str) -> None:
    """One panel of :func:`plot_tolerance_region`: strategy ``s``, the records ``rs`` of one disturbance level."""
    pts = []
    for r in rs:
        d = (r.get("disturbance") or {}).get("effective_displacement")
        if d is None or abs(d[2]) > _ROT_LIMIT:
            continue
        pts.append((d[0], d[1], r))
    R = 0.0
    if keys:
        m0 = maps[keys[0]]
        g = m0["grid"]
        R = float(g[-1])
        field = "caging" if s == "caging" else s
        if field in m0:
            env = _row_envelope(rs)
            base = np.asarray(m0[field])
            shown = base if env is None else _swept_map(base, np.asarray(g), env[0])
            slip = env is not None and s == "caging" and "caging_slip" in m0
            if slip:      # a disturbed part slips past the grasp's shallow contact there (prediction.shallow_slip)
                shown = np.where((shown == 0) & (np.asarray(m0["caging_slip"]) == 1), 1, shown).astype(np.int8)
            ax.imshow(shown, origin="lower", extent=[g[0] * 1e3, g[-1] * 1e3, g[0] * 1e3, g[-1] * 1e3],
                      cmap=cmap, vmin=-0.5, vmax=3.5, interpolation="nearest", alpha=0.35)
            for k in keys[1:]:
                mk = maps[k]
                if field in mk:
                    gk = np.asarray(mk["grid"])
                    ck = np.asarray(mk[field]) if env is None else _swept_map(np.asarray(mk[field]), gk, env[0])
                    ax.contour(gk * 1e3, gk * 1e3, (ck == 0).astype(float), levels=[0.5], colors="tab:green",
                               linewidths=0.6, alpha=0.7)
            basis = "cage slice" if s != "naive" else ""
            text = (f"background: prediction ({basis or 'n/a'}) of scene 1" if env is None
                    else env[1].replace(" (", ",\n(", 1) + ", scene 1"
                    + (",\nother-grasp where the shallow contact slips" if slip else ""))
            ax.text(0.01, 0.01, text + (f"; green lines: the other {len(keys) - 1} scene(s)" if len(keys) > 1 else ""),
                    transform=ax.transAxes, fontsize=6.5, va="bottom")
        else:
            ax.text(0.5, 0.97, "no cage at this opening (above sigma_1):\npredictions by closing descent per trial",
                    transform=ax.transAxes, ha="center", va="top", fontsize=7)
        tol = float(m0["tolerance_xy"])
        ax.add_patch(plt.Circle((0, 0), tol * 1e3, fill=False, ec="k", ls="--", lw=1.0))
        ax.add_patch(plt.Circle((0, 0), float(m0["tolerance"]) * 1e3, fill=False, ec="k", ls=":", lw=0.8))
    # markers: one per trial; trials at the same displacement (seeds) spread on a tiny ring
    by_pos: dict = {}
    for x, y, r in pts:
        by_pos.setdefault((round(x, 6), round(y, 6)), []).append(r)
    ring = 0.035 * max(R, max([math.hypot(x, y) for x, y, _ in pts] + [1e-3])) * 1e3
    for (x, y), group in by_pos.items():
        for i, r in enumerate(sorted(group, key=lambda r: r["seed"])):
            a = 2 * math.pi * i / len(group)
            ox, oy = (ring * math.cos(a), ring * math.sin(a)) if len(group) > 1 else (0.0, 0.0)
            col = CLASS_COLORS[r.get("observed_class", "failure")]
            unc = bool((r.get("prediction") or {}).get("uncertain"))
            ax.scatter([x * 1e3 + ox], [y * 1e3 + oy], s=22, c=[col], linewidths=1.0, zorder=3,
                       marker="D" if unc else "o", edgecolors="k" if not r.get("agree") else "none")
    lim = 1.05 * max(R, max([math.hypot(x, y) for x, y, _ in pts] + [1e-3])) * 1e3
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    n_agree = sum(bool(r.get("agree")) for _, _, r in pts)
    n_succ = sum(r.get("observed") == "grasped-predicted" for _, _, r in pts)
    n_unc = sum(bool((r.get("prediction") or {}).get("uncertain")) for _, _, r in pts)
    ax.set_title((f"{level}\n" if level else "") + f"{s}: {len(pts)} trials (|dtheta| < 0.5 deg), {n_succ} reached "
                 f"the grasp,\nprediction agrees in {n_agree}; {n_unc} uncertain (the outline's error can change them)",
                 fontsize=8.5)
    ax.set_xlabel("object dx (mm, effective)")
    ax.set_ylabel("object dy (mm)")


def plot_confusion(records: Sequence[dict], out: str | Path, name: str = "") -> Path:
    """Predicted (rows) against observed (columns) outcome counts per strategy and over all trials."""
    out = Path(out)
    crashed = {s: sum(1 for r in records if is_error(r) and r.get("strategy") == s) for s in STRATEGIES}
    crashed["all"] = sum(1 for r in records if is_error(r))
    records = [r for r in records if not is_error(r)]
    groups = [(s, [r for r in records if r.get("strategy") == s]) for s in STRATEGIES]
    groups = [g for g in groups if g[1]] + [("all", list(records))]
    fig, axes = plt.subplots(1, len(groups), figsize=(4.1 * len(groups), 4.0), squeeze=False)
    rows = PREDICTED_CLASSES + ("none",)
    for ax, (label, rs) in zip(axes.ravel(), groups):
        M = np.zeros((len(rows), len(OBSERVED_CLASSES)), int)
        for r in rs:
            p = (r.get("prediction") or {}).get("predicted") or "none"
            M[rows.index(p), OBSERVED_CLASSES.index(r.get("observed_class", "failure"))] += 1
        keep = [i for i in range(len(rows)) if M[i].sum() > 0 or rows[i] != "none"]
        M = M[keep]
        ax.imshow(M, cmap="Blues", vmin=0, vmax=max(1, M.max()))
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                if M[i, j]:
                    ax.text(j, i, str(M[i, j]), ha="center", va="center", fontsize=9,
                            color="w" if M[i, j] > 0.6 * M.max() else "k")
        ax.set_xticks(range(len(OBSERVED_CLASSES)), OBSERVED_CLASSES, rotation=35, ha="right", fontsize=7)
        ax.set_yticks(range(len(keep)), [rows[i] for i in keep], fontsize=7)
        ax.set_xlabel("observed (physics)", fontsize=8)
        ax.set_ylabel("predicted (planner)", fontsize=8)
        agree = sum(bool(r.get("agree")) for r in rs)
        ax.set_title(f"{label}: agreement {agree}/{len(rs)} = {agree / max(1, len(rs)):.1%}"
                     + (f"\n({crashed[label]} crashed trial(s) left out)" if crashed.get(label) else ""), fontsize=9)
    fig.suptitle(f"{name}: predicted against observed outcome", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
