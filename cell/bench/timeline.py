"""The timeline figure of a run log (:func:`plot_timeline`): joints, sigma, forces, contacts per phase."""
from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from cell.bench.comparison import plan_item
from cell.bench.recording import RunLog, RunLogError

log = logging.getLogger(__name__)

__all__ = ["plot_timeline"]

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
    st = plan_item(log_.meta, "sigma_t")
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
