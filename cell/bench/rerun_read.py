"""Reading a rerun export back with rerun's own reader (:func:`read_rrd`) and drawing a matplotlib check
figure from what was read (:func:`preview`): the export seen where no viewer can run."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cell.bench.rerun_entities import ENTITIES, TIMELINE, ExportError, check_output, import_rerun

__all__ = ["read_rrd", "preview"]


def read_rrd(rrd_path) -> dict[str, dict]:
    """The first recording of an ``.rrd`` read back with rerun's own reader (``rerun.chunk.RrdReader``):
    entity path (without the leading '/') -> {"time": (rows,) float s on :data:`TIMELINE` (None for static
    data), "<Archetype:component>": list of one value (a Python list) per row}, rows sorted by time; static
    rows under the key ``entity + ":static"``."""
    rr = import_rerun()
    try:
        store = rr.chunk.RrdReader(str(rrd_path)).stream().collect()
    except Exception as exc:
        raise ExportError(f"{rrd_path}: not a readable rerun recording: {' '.join(str(exc).split())}") from None
    out: dict[str, dict] = {}
    for chunk in store.stream():
        b = chunk.to_record_batch()
        names = [n for n in b.schema.names if not n.startswith("rerun.controls")]
        key = chunk.entity_path.lstrip("/") + (":static" if chunk.is_static else "")
        ent = out.setdefault(key, {"time": [] if not chunk.is_static else None})
        if not chunk.is_static:
            ent["time"].extend(v / 1e9 for v in b.column(TIMELINE).cast("int64").to_pylist())
        for nme in names:
            if nme != TIMELINE:
                ent.setdefault(nme, []).extend(b.column(nme).to_pylist())
    for ent in out.values():
        if ent["time"] is not None:
            order = np.argsort(ent["time"], kind="stable")
            ent["time"] = np.asarray(ent["time"], dtype=float)[order]
            for k, v in ent.items():
                if k != "time" and len(v) == len(order):
                    ent[k] = [v[i] for i in order]
    return out


def preview(rrd_path, png_path) -> Path:
    """A matplotlib figure drawn only from the data read back from ``rrd_path`` (:func:`read_rrd`): the
    perception camera image with the projected outline, a top view of the table (part at the start and
    end, perceived outline, planned and actual fingers at the grasp, tcp path), the measured joints and
    the opening over sim_time with the phase starts. A check of the export where no viewer can run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    png = check_output(png_path)
    data = read_rrd(rrd_path)
    E = ENTITIES
    fig = plt.figure(figsize=(15, 8.4), layout="constrained")
    gs = fig.add_gridspec(2, 3, width_ratios=[1.1, 1.1, 1.3])
    ax_img, ax_top = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[:, 1])
    ax_q, ax_s = fig.add_subplot(gs[0, 2]), fig.add_subplot(gs[1, 2], sharex=None)
    ax_3d = fig.add_subplot(gs[1, 0], projection="3d")

    rgb = data.get(E["rgb"])
    if rgb:
        fmt, buf = rgb["Image:format"][0][0], rgb["Image:buffer"][0][0]
        img = np.asarray(buf, dtype=np.uint8).reshape(fmt["height"], fmt["width"], 3)
        ax_img.imshow(img)
        px = data.get(E["outline_px"])
        if px:
            uv = np.asarray(px["LineStrips2D:strips"][0][0])
            ax_img.plot(uv[:, 0], uv[:, 1], color="gold", lw=1.2, label="perceived outline (projected)")
            ax_img.legend(loc="lower right", fontsize=8)
            (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
            r = 0.9 * max(u1 - u0, v1 - v0)            # a crop around the part
            cu, cv = (u0 + u1) / 2, (v0 + v1) / 2
            ax_img.set_xlim(max(cu - 1.33 * r, 0), min(cu + 1.33 * r, img.shape[1] - 1))
            ax_img.set_ylim(min(cv + r, img.shape[0] - 1), max(cv - r, 0))
        ax_img.set_title(f"{E['rgb']} at t = {rgb['time'][0]:.2f} s")
    ax_img.set_axis_off()

    def strips(key, comp="LineStrips3D:strips", row=-1):
        ent = data.get(key) or data.get(key + ":static")
        return [np.asarray(s) for s in ent[comp][row]] if ent else []

    part = data.get(E["part"])
    ring = strips(E["part_outline"])
    if part and ring:
        P = ring[0][:, :2]
        for i, (lab, col) in enumerate(((f"part at t = {part['time'][0]:.2f} s", "0.6"),
                                        (f"part at t = {part['time'][-1]:.2f} s", "tab:red"))):
            k = 0 if i == 0 else len(part["time"]) - 1
            x, y, _ = part["Transform3D:translation"][k][0]
            qx, qy, qz, qw = part["Transform3D:quaternion"][k][0]
            th = 2 * math.atan2(qz, qw)
            c, s = math.cos(th), math.sin(th)
            W = P @ np.array([[c, s], [-s, c]]) + (x, y)
            ax_top.plot(W[:, 0], W[:, 1], color=col, lw=1.0, ls="--" if i == 0 else "-", label=lab)
    for key, col, lab in ((E["outline"], "goldenrod", "perceived outline"),
                          (E["finger_outline"], "orange", "outline + finger radius")):
        for st in strips(key):
            ax_top.plot(st[:, 0], st[:, 1], color=col, lw=1.0, label=lab)
    path = data.get(E["tcp_path"] + ":static")
    if path:
        for st, lab in zip(path["LineStrips3D:strips"][0], path["LineStrips3D:labels"][0]):
            st = np.asarray(st)
            if lab in ("descent", "closing", "grasp-settle", "lift"):
                ax_top.plot(st[:, 0], st[:, 1], ".", ms=2, label=f"tcp ({lab})")
    fingers = data.get(E["fingers"])
    tf = None
    for key, mk, col, lab in ((E["target_fingers"], "o", "tab:blue", "planned fingers at the target"),
                              (E["grasp_fingers"], "x", "tab:red", "predicted grasp")):
        ent = data.get(key)
        if ent:
            F = np.asarray(ent["Points3D:positions"][0])
            ax_top.plot(F[:, 0], F[:, 1], mk, color=col, ms=9, mfc="none", mew=1.5, label=lab)
    ev = data.get(E["phases"])
    if fingers:
        lift = None
        if ev:
            starts = {t.split()[-1]: tt for t, tt in zip((x[0] for x in ev["TextLog:text"]), ev["time"])}
            lift = starts.get("lift")
        tt = fingers["time"]
        k = int(np.searchsorted(tt, lift) - 1) if lift is not None else len(tt) - 1
        tf = tt[max(k, 0)]
        F = np.asarray(fingers["Points3D:positions"][max(k, 0)])
        ax_top.plot(F[:, 0], F[:, 1], "+", color="tab:green", ms=12, mew=2, label=f"actual fingers at t = {tf:.2f} s")
    ax_top.set_aspect("equal")
    ax_top.set_xlabel("x (m, table frame)")
    ax_top.set_ylabel("y (m)")
    handles, labels = ax_top.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    ax_top.legend(uniq.values(), uniq.keys(), fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2)
    outcome = data.get(E["outcome"])
    ax_top.set_title("top view: " + (outcome["TextLog:text"][0][0].split(":")[0] if outcome else ""))
    if ring or path:
        ctr = ring[0][:, :2].mean(axis=0) if not part else np.asarray(part["Transform3D:translation"][0][0][:2])
        ax_top.set_xlim(ctr[0] - 0.08, ctr[0] + 0.08)
        ax_top.set_ylim(ctr[1] - 0.08, ctr[1] + 0.08)

    tcp = data.get(E["tcp"])
    if tcp:
        T = np.asarray([p[0] for p in tcp["Points3D:positions"]])
        ax_3d.plot(T[:, 0], T[:, 1], T[:, 2], lw=1, color="0.2")
        if fingers:
            Fs = np.asarray(fingers["Points3D:positions"], dtype=float)
            for j in range(Fs.shape[1]):
                ax_3d.plot(Fs[:, j, 0], Fs[:, j, 1], Fs[:, j, 2], lw=0.6, color="tab:green")
        ax_3d.set_title(f"{E['tcp']} (black) and {E['fingers']} (green), m", fontsize=9)
        ax_3d.set_xlabel("x")
        ax_3d.set_ylabel("y")
        ax_3d.set_zlabel("z")

    for ax, key, unit in ((ax_q, "timeseries/q_meas", "rad"), (ax_s, "timeseries/sigma_meas", "m")):
        ent = data.get(key)
        if not ent:
            continue
        V = np.asarray(ent["Scalars:scalars"], dtype=float)
        names = (data.get(key + ":static") or {}).get("SeriesLines:names", [[]])[0]
        for j in range(V.shape[1]):
            label = names[j] if j < len(names) else None
            ax.plot(ent["time"], V[:, j], lw=1, label=f"joint {j + 1}" if key.endswith("q_meas") else label)
        ax.set_ylabel(f"{key.split('/')[-1]} ({unit})")
        ax.set_title(key, fontsize=9)
        if ev:
            for t0, txt in zip(ev["time"], ev["TextLog:text"]):
                ax.axvline(t0, color="0.7", lw=0.7)
                ax.text(t0, 1.0, " " + txt[0].split()[-1], transform=ax.get_xaxis_transform(), fontsize=7,
                        rotation=90, va="top", ha="left", color="0.35")
    ax_q.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    ax_s.set_xlabel(f"{TIMELINE} (s)")
    fig.suptitle(f"{Path(rrd_path).name}: read back from the rerun recording (rerun.chunk.RrdReader)", fontsize=11)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
