"""Figures of a caging analysis, in the style of the paper's figures 4 and 6 (matplotlib, Agg).

* Object panels: the contour with the fingers at the immobilizing grasp (open circles), at its
  puncture (filled circles) and at a configuration inside the cage (grey).
* Contact space X_ij of the grasp's finger pair: forbidden regions (third finger inside the object,
  light grey), configurations that do not exist (hatched), the three-finger stratum F_123 (black),
  critical points by class, and the cage (component of sigma < sigma_1 containing the grasp) shaded.
"""
from __future__ import annotations

import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import ndimage  # noqa: E402

from .strata2 import contact_space_grid  # noqa: E402
from .types import CagingReport, Grasp  # noqa: E402

log = logging.getLogger(__name__)

__all__ = ["plot_report", "plot_cage_slice", "draw_configuration", "draw_contact_space", "cage_mask"]

_ROLE_STYLE = {
    "grasp": dict(marker="o", color="tab:blue", label="immobilizing grasp (index 0)"),
    "puncture": dict(marker="X", color="tab:red", label="puncture candidate (index 1)"),
    "false": dict(marker=".", color="0.45", label="false critical point"),
    "maximum": dict(marker="^", color="tab:green", label="maximum (index 2)"),
}


def draw_configuration(ax, contour, gripper, pose, sigma, *, style="open", color="k", label=None, radius=None):
    """Draw the contour (once per axes) and the fingers at (pose, sigma) as circles (object frame, mm)."""
    if not getattr(ax, "_contour_drawn", False):
        _, pts = contour.sample(32)
        pts = np.vstack([pts, pts[:1]]) * 1e3
        ax.fill(pts[:, 0], pts[:, 1], color="0.85", zorder=0)
        ax.plot(pts[:, 0], pts[:, 1], color="k", lw=1.0, zorder=1)
        ax._contour_drawn = True
    F = gripper.fingers(np.asarray(pose, float), float(sigma)) * 1e3
    r = (radius if radius is not None else 0.012 * contour.size) * 1e3
    for k, f in enumerate(F):
        circ = plt.Circle(f, r, fill=(style == "filled"), facecolor=color if style == "filled" else "none",
                          edgecolor=color, lw=1.5, zorder=3, label=label if k == 0 else None)
        ax.add_patch(circ)
        ax.annotate(str(k + 1), f, color=color, fontsize=7, ha="center", va="center", zorder=4,
                    xytext=(0, 1.9 * r), textcoords="offset points")
    tri = np.vstack([F, F[:1]])
    ax.plot(tri[:, 0], tri[:, 1], color=color, lw=0.6, ls=":", zorder=2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm, object frame)")
    ax.set_ylabel("y (mm)")


def _grasp_pair(gripper, grasp: Grasp):
    fingers = set(grasp.grasp.fingers)
    for (i, j) in gripper.contact_pairs:
        if i in fingers and j in fingers:
            return i, j
    return gripper.contact_pairs[0]


def cage_mask(grid: dict, s_grasp: tuple[float, float], sigma1: float | None) -> np.ndarray:
    """Cells of X_ij (grid from contact_space_grid) in the component of {free, sigma < sigma_1} that contains
    the grasp's contact point (nearest such cell), with periodic wrap in both parameters."""
    sig = grid["sigma"]
    free = np.isfinite(sig)
    third = grid.get("third_distance")
    if third is not None and np.any(np.isfinite(third)):
        free &= ~(third < 0)
    mask = free & (np.nan_to_num(sig, nan=np.inf) < (np.inf if sigma1 is None else sigma1))
    if not mask.any():
        return mask
    s = grid["s"]
    n_s = len(s)
    lab, nlab = ndimage.label(mask)
    # periodic wrap: merge labels across the seams
    parent = list(range(nlab + 1))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in list(zip(lab[0, :], lab[-1, :])) + list(zip(lab[:, 0], lab[:, -1])):
        if a and b:
            parent[find(a)] = find(b)
    roots = np.array([find(k) for k in range(nlab + 1)])
    lab = roots[lab]
    period = s[-1] + (s[1] - s[0])
    ia = int(np.argmin(np.abs((s - s_grasp[0] + period / 2) % period - period / 2)))
    ib = int(np.argmin(np.abs((s - s_grasp[1] + period / 2) % period - period / 2)))
    # nearest masked cell to the grasp point
    idx = np.argwhere(mask)
    da = np.abs((idx[:, 0] - ia + n_s / 2) % n_s - n_s / 2)
    db = np.abs((idx[:, 1] - ib + n_s / 2) % n_s - n_s / 2)
    k = int(np.argmin(da ** 2 + db ** 2))
    if da[k] + db[k] > 0.03 * n_s:
        return np.zeros_like(mask)
    return lab == lab[tuple(idx[k])]


def draw_contact_space(ax, report: CagingReport, i: int, j: int, grasp: Grasp | None = None, m: int = 300):
    """X_ij with forbidden and non-existent regions, F_123, critical points and the grasp's cage."""
    contour, gripper = report.contour, report.gripper
    grid = contact_space_grid(contour, gripper, i, j, m=m)
    s = grid["s"]
    n = contour.n
    ext = [s[0], s[-1], s[0], s[-1]]
    sig = grid["sigma"]
    exists = np.isfinite(sig)
    third = grid.get("third_distance")
    img = np.ones(sig.shape + (3,))
    if third is not None and np.any(np.isfinite(third)):
        forb = exists & (third < 0)
        img[forb] = 0.8
    img[~exists] = 0.93
    ax.imshow(img.transpose(1, 0, 2), origin="lower", extent=ext, interpolation="nearest", aspect="equal")
    if (~exists).any():
        ax.contourf(s, s, (~exists).T.astype(float), levels=[0.5, 1.5], hatches=["////"], colors="none")
    levels = np.linspace(np.nanmin(sig), min(np.nanmax(sig), gripper.sigma_max), 12) if exists.any() else None
    if levels is not None:
        ax.contour(s, s, np.where(exists, sig, np.nan).T, levels=levels, colors="0.6", linewidths=0.4)
    if grasp is not None:
        # just below sigma_1: at sigma_1 itself grid cells on both sides of the puncture saddle touch
        top = None if grasp.sigma1 is None else grasp.sigma0 + 0.995 * (grasp.sigma1 - grasp.sigma0)
        cm = cage_mask(grid, _pair_params(grasp.grasp, i, j, contour, gripper), top)
        if cm.any():
            shade = np.zeros(sig.shape + (4,))
            shade[cm] = (0.15, 0.15, 0.35, 0.65)
            ax.imshow(shade.transpose(1, 0, 2), origin="lower", extent=ext, interpolation="nearest", aspect="equal")
    for ch in report.chains:
        a, b = ch.s[:, i], ch.s[:, j]
        if ch.closed:
            a, b = np.r_[a, a[:1]], np.r_[b, b[:1]]
        # split the polyline where it wraps around the periodic seams
        cut = np.nonzero((np.abs(np.diff(a)) > n / 2) | (np.abs(np.diff(b)) > n / 2))[0] + 1
        for seg_a, seg_b in zip(np.split(a, cut), np.split(b, cut)):
            ax.plot(seg_a, seg_b, color="k", lw=0.9)
    seen = set()
    for cp in report.critical_points:
        st = _ROLE_STYLE[cp.role]
        pij = _pair_params(cp, i, j, contour, gripper)
        if pij is None:
            continue
        lab = st["label"] if cp.role not in seen else None
        seen.add(cp.role)
        ax.scatter([pij[0]], [pij[1]], marker=st["marker"], color=st["color"], s=28, zorder=5, label=lab,
                   edgecolors="k", linewidths=0.4)
    ax.set_xlim(0, n)
    ax.set_ylim(0, n)
    ax.set_xlabel(f"s{i + 1} (finger {i + 1} contact parameter)")
    ax.set_ylabel(f"s{j + 1} (finger {j + 1})")
    ax.set_title(f"contact space X{i + 1}{j + 1}: forbidden (grey), no configuration (hatched), F123 (black), cage (dark)",
                 fontsize=8)
    ax.legend(fontsize=6, loc="upper right", framealpha=0.85)


def _pair_params(cp, i, j, contour, gripper):
    """(s_i, s_j) of a critical point in X_ij (via its contacts, or the finger positions projected)."""
    d = cp.contacts_dict()
    if i in d and j in d:
        return d[i], d[j]
    F = gripper.fingers(np.asarray(cp.pose), cp.sigma)
    s, dist = contour.closest(F[[i, j]])
    if np.all(dist < 1e-6 * contour.size):
        return float(s[0]), float(s[1])
    return None


def _inside_cage_example(report: CagingReport, g: Grasp):
    """A configuration inside the cage for the figure: the grasp opened halfway to its puncture."""
    if g.puncture is None:
        return None
    sig = 0.5 * (g.sigma0 + g.sigma1)
    return g.grasp.pose, sig


def plot_report(report: CagingReport, out: str | Path, grasp: int = 0) -> Path:
    """Write the figure for grasp number ``grasp`` of the report to ``out`` (PNG/PDF/SVG by suffix)."""
    out = Path(out)
    contour, gripper = report.contour, report.gripper
    fig = plt.figure(figsize=(11, 9.5))
    gs = fig.add_gridspec(2, 2, height_ratios=[1, 1.35])
    ax1, ax2 = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1])
    ax3 = fig.add_subplot(gs[1, :])
    g = report.grasps[grasp] if report.grasps else None
    if g is not None:
        draw_configuration(ax1, contour, gripper, g.grasp.pose, g.sigma0, style="open", color="tab:blue",
                           label=f"grasp sigma0 = {g.sigma0 * 1e3:.2f} mm")
        ax1.set_title(f"grasp {grasp}: {g.grasp.kind} immobilizing grasp", fontsize=9)
        ax1.legend(fontsize=7, loc="lower right")
        if g.puncture is not None:
            draw_configuration(ax2, contour, gripper, g.puncture.pose, g.sigma1, style="filled", color="tab:red",
                               label=f"puncture sigma1 = {g.sigma1 * 1e3:.2f} mm ({g.puncture.kind})")
            inside = _inside_cage_example(report, g)
            draw_configuration(ax2, contour, gripper, inside[0], inside[1], style="open", color="0.5",
                               label=f"inside the cage, sigma = {inside[1] * 1e3:.2f} mm")
            ax2.set_title("puncture of its cage (filled) and a caging configuration (grey)", fontsize=9)
        else:
            draw_configuration(ax2, contour, gripper, g.grasp.pose, gripper.sigma_max, style="open", color="0.5",
                               label=f"no puncture below sigma_max = {gripper.sigma_max * 1e3:.0f} mm")
            ax2.set_title("no puncture below sigma_max", fontsize=9)
        ax2.legend(fontsize=7, loc="lower right")
        i, j = _grasp_pair(gripper, g)
    else:
        for ax in (ax1, ax2):
            draw_configuration(ax, contour, gripper, (0, 0, 0), gripper.sigma_max, color="0.5")
        ax1.set_title("no immobilizing grasp", fontsize=9)
        i, j = gripper.contact_pairs[0]
    for ax in (ax1, ax2):
        lo, hi = contour.bbox
        pad = 0.35 * contour.size
        ax.set_xlim((lo[0] - pad) * 1e3, (hi[0] + pad) * 1e3)
        ax.set_ylim((lo[1] - pad) * 1e3, (hi[1] + pad) * 1e3)
    draw_contact_space(ax3, report, i, j, grasp=g)
    fig.suptitle(f"{gripper.type_name} gripper, {contour.n}-span contour: {len(report.grasps)} grasp(s)"
                 + (" [degenerate]" if report.degenerate else ""), fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    log.info("figure written to %s", out)
    return out


def plot_cage_slice(report: CagingReport, plan, out: str | Path) -> Path:
    """The cage slice at sigma_t: for several gripper angles around the target, the (x, y) cells of the
    grasp's cage (fine local slice), the target and its translational tolerance circle; the predicted
    outcome of object displacements (dx, dy) at dtheta = 0; and the object with the fingers at the target."""
    from .target import OUTCOME_NAMES, predict

    out = Path(out)
    contour, gripper = report.contour, report.gripper
    sl = plan.fine_slice if plan.fine_slice is not None else plan.slice
    fig, axes = plt.subplots(2, 3, figsize=(13, 8.5))
    cage = sl.in_cage
    th0 = plan.pose[2]
    offsets = np.array([-1.0, -0.5, 0.0, 0.5]) * max(plan.tolerance_theta, sl.steps[2])
    ext = np.array([sl.x[0], sl.x[-1], sl.y[0], sl.y[-1]]) * 1e3
    for ax, dth in zip(axes.ravel()[:4], offsets):
        th = th0 + dth
        k = int(np.round(((th % gripper.symmetry_period) - sl.theta[0]) / sl.steps[2])) % len(sl.theta)
        free = sl.labels[:, :, k] > 0
        img = np.where(cage[:, :, k], 2, np.where(free, 1, 0)).T
        ax.imshow(img, origin="lower", extent=ext, cmap=matplotlib.colors.ListedColormap(["0.75", "white", "tab:blue"]),
                  vmin=0, vmax=2, interpolation="nearest")
        ax.plot(plan.pose[0] * 1e3, plan.pose[1] * 1e3, "k+", ms=12, mew=2, label="target")
        circ = plt.Circle((plan.pose[0] * 1e3, plan.pose[1] * 1e3), plan.tolerance_xy * 1e3, fill=False,
                          ec="tab:red", lw=1.2, label=f"xy tolerance {plan.tolerance_xy * 1e3:.2f} mm")
        ax.add_patch(circ)
        ax.set_title(f"gripper theta = target {np.degrees(dth):+.1f} deg", fontsize=9)
        ax.set_xlabel("gripper x (mm, object frame)")
        ax.set_ylabel("gripper y (mm)")
        ax.legend(fontsize=7, loc="upper right")
    # predicted outcome of object displacements (dx, dy), dtheta = 0
    ax = axes.ravel()[4]
    R = 3 * plan.tolerance_xy
    g = np.linspace(-R, R, 121)
    DX, DY = np.meshgrid(g, g, indexing="xy")
    o = predict(plan, np.c_[DX.ravel(), DY.ravel(), np.zeros(DX.size)]).reshape(DX.shape)
    cmap = matplotlib.colors.ListedColormap(["tab:green", "tab:orange", "tab:red", "0.3"])
    ax.imshow(o, origin="lower", extent=[-R * 1e3, R * 1e3, -R * 1e3, R * 1e3], cmap=cmap, vmin=-0.5, vmax=3.5,
              interpolation="nearest")
    ax.add_patch(plt.Circle((0, 0), plan.tolerance_xy * 1e3, fill=False, ec="k", lw=1.0, ls="--"))
    handles = [matplotlib.patches.Patch(color=cmap(i), label=OUTCOME_NAMES[i]) for i in range(4)]
    ax.legend(handles=handles, fontsize=7, loc="upper right")
    ax.set_title("predicted outcome of object displacement (dtheta = 0)", fontsize=9)
    ax.set_xlabel("dx (mm)")
    ax.set_ylabel("dy (mm)")
    # object with fingers at the target
    ax = axes.ravel()[5]
    g0 = plan.grasp
    draw_configuration(ax, contour, gripper, g0.grasp.pose, g0.sigma0, style="open", color="tab:blue",
                       label=f"grasp sigma0 {g0.sigma0 * 1e3:.2f} mm")
    draw_configuration(ax, contour, gripper, plan.pose, plan.sigma_t, style="filled", color="tab:green",
                       label=f"target sigma_t {plan.sigma_t * 1e3:.2f} mm")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(f"tolerance {plan.tolerance * 1e3:.2f} mm (ball, L_c {plan.char_length * 1e3:.0f} mm), "
                 f"{np.degrees(plan.tolerance_theta):.1f} deg; naive {plan.naive_tolerance * 1e3:.2f} mm", fontsize=8)
    fig.suptitle(f"cage slice of grasp {plan.grasp_index} at sigma_t = {plan.sigma_t * 1e3:.2f} mm "
                 f"(sigma0 {g0.sigma0 * 1e3:.2f}, sigma1 {g0.sigma1 * 1e3:.2f} mm): blue = cage, white = free, "
                 "grey = finger in object", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
