"""Figures of a caging analysis, in the style of the paper's figures 4 and 6 (matplotlib; the backend is
left to the caller: a script without a display gets matplotlib's headless fallback).

* Object panels: the contour with the fingers at the immobilizing grasp (open circles), at its
  puncture (filled circles) and at a configuration inside the cage (grey).
* Contact space X_ij of the grasp's finger pair: forbidden regions (third finger inside the object,
  light grey), configurations that do not exist (hatched), the three-finger stratum F_123 (black),
  critical points by class, and the cage (component of sigma < sigma_1 containing the grasp) shaded.
"""
from __future__ import annotations

import logging
from pathlib import Path

import matplotlib.colors
import matplotlib.lines
import matplotlib.patches
import matplotlib.pyplot as plt
import numpy as np
from scipy import ndimage
from scipy.cluster.hierarchy import DisjointSet

from .strata2 import contact_space_grid
from .types import CagingReport, Grasp

log = logging.getLogger(__name__)

__all__ = ["plot_report", "plot_cage_slice", "draw_configuration", "draw_contact_space", "cage_mask",
           "contact_space_title", "ball_section_radius", "slice_target_xy"]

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
    # (only the partition matters here: the mask below is one merged set, whatever its label value)
    seams = DisjointSet(range(nlab + 1))
    for a, b in list(zip(lab[0, :], lab[-1, :])) + list(zip(lab[:, 0], lab[:, -1])):
        if a and b:
            seams.merge(int(a), int(b))
    roots = np.array([seams[k] for k in range(nlab + 1)])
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
    ax.set_title(contact_space_title(gripper, i, j, cage=grasp is not None), fontsize=8)
    ax.legend(fontsize=6, loc="upper right", framealpha=0.85)


def contact_space_title(gripper, i: int, j: int, cage: bool = True) -> str:
    """Title of the X_ij panel: only what the panel can show for this gripper (a two-finger gripper has no
    third finger, hence no forbidden region and no three-finger stratum F_123)."""
    k = gripper.third_index(i, j)
    parts = []
    if k is not None:
        parts.append(f"finger {k + 1} inside the object (grey)")
    parts.append("no configuration (hatched)")
    if gripper.n_fingers == 3:
        parts.append("F123 (black)")
    if cage:
        parts.append("cage (dark)")
    return f"contact space X{i + 1}{j + 1} of the {gripper.type_name} gripper: " + ", ".join(parts)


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


def ball_section_radius(radius: float, char_length: float, dtheta) -> np.ndarray:
    """Radius (m) of the cross-section at rotation offset ``dtheta`` (rad, scalar or array) of the ball of
    object displacements sqrt(dx^2 + dy^2 + (L_c dtheta)^2) <= radius: sqrt(radius^2 - (L_c dtheta)^2),
    NaN where that is negative (the slice misses the ball)."""
    d = np.asarray(dtheta, float)
    r2 = float(radius) ** 2 - (float(char_length) * d) ** 2
    return np.where(r2 >= 0, np.sqrt(np.maximum(r2, 0.0)), np.nan)


def slice_target_xy(pose, centroid, dtheta_gripper: float) -> np.ndarray:
    """Where the target lies (m, object frame) on the gripper-angle slice theta_target + ``dtheta_gripper``:
    the gripper pose seen from the object turned by -dtheta_gripper about its centroid and not moved
    (planner.target.displaced_gripper_poses with displacement (0, 0, -dtheta_gripper)), i.e. the target
    position rotated by dtheta_gripper about the centroid. Object translations (dx, dy) move the gripper
    pose by a rotated (-dx, -dy) of the same length, so the ball's section is the disc around this point."""
    p = np.asarray(pose, float)[:2]
    c = np.asarray(centroid, float)
    cs, sn = np.cos(dtheta_gripper), np.sin(dtheta_gripper)
    rel = p - c
    return c + np.array([cs * rel[0] - sn * rel[1], sn * rel[0] + cs * rel[1]])


#: cell classes of a cage-slice panel: (name, colour)
_SLICE_CLASSES = (("finger inside the object", "0.72"), ("free: escapes or not examined", "white"),
                  ("free: closes into another grasp", "tab:orange"), ("cage: closes into the grasp", "tab:blue"))


def _slice_classes(sl, k: int) -> np.ndarray:
    """(nx, ny) class index into _SLICE_CLASSES of the slice's theta layer k."""
    lab = sl.labels[:, :, k]
    cage = sl.in_cage[:, :, k]
    other = np.zeros(lab.shape, bool)
    others = [l for l, d in sl.drain.items() if d >= 0 and d not in sl.success]
    if others:
        other = np.isin(lab, others)
    out = np.where(lab > 0, 1, 0)
    out[other] = 2
    out[cage] = 3
    return out


def plot_cage_slice(report: CagingReport, plan, out: str | Path) -> Path:
    """The cage slice at sigma_t: on four gripper-angle slices (theta_target + offset) the (x, y) cells of
    the grasp's cage (fine local slice), where the target lies on that slice (the object turned by
    -offset about its centroid) and the section of the tolerance ball there (radius
    sqrt(r^2 - (L_c offset)^2), none where the slice misses the ball); the predicted outcome of object
    displacements (dx, dy) at dtheta = 0; and the object with the fingers at the target."""
    from .target import OUTCOME_NAMES, cage_top, predict

    out = Path(out)
    contour, gripper = report.contour, report.gripper
    sl = plan.fine_slice if plan.fine_slice is not None else plan.slice
    fig, axes = plt.subplots(2, 3, figsize=(13, 10), layout="constrained")
    fig.get_layout_engine().set(h_pad=0.12, hspace=0.04)
    th0 = plan.pose[2]
    r, Lc = plan.tolerance, plan.char_length
    th_ball = r / Lc            # the ball's half-extent in theta
    dt = sl.steps[2]
    # the pure-rotation limit (the target on the cage's edge, beyond the ball), inside the ball on both sides, 0
    wanted = [-max(plan.tolerance_theta, dt), -0.75 * th_ball, 0.0, 0.75 * th_ball]
    ext = np.array([sl.x[0] - sl.steps[0] / 2, sl.x[-1] + sl.steps[0] / 2,
                    sl.y[0] - sl.steps[1] / 2, sl.y[-1] + sl.steps[1] / 2]) * 1e3
    cmap = matplotlib.colors.ListedColormap([c for _, c in _SLICE_CLASSES])
    period = gripper.symmetry_period
    seen = set()
    for ax, want in zip(axes.ravel()[:4], wanted):
        k = int(np.round((((th0 + want) % period) - sl.theta[0]) / dt)) % len(sl.theta)
        dth = float((sl.theta[k] - th0 + period / 2) % period - period / 2)   # the slice's true offset
        cls = _slice_classes(sl, k)
        seen |= set(np.unique(cls).tolist())
        ax.imshow(cls.T, origin="lower", extent=ext, cmap=cmap, vmin=-0.5, vmax=len(_SLICE_CLASSES) - 0.5,
                  interpolation="nearest")
        c = slice_target_xy(plan.pose, plan.centroid, dth) * 1e3
        ax.plot(c[0], c[1], "k+", ms=12, mew=2, label="target (object turned, not moved)")
        rho = float(ball_section_radius(r, Lc, dth))
        if np.isfinite(rho):
            ax.add_patch(plt.Circle(c, rho * 1e3, fill=False, ec="tab:red", lw=1.4,
                                    label=f"tolerance ball section, radius {rho * 1e3:.2f} mm"))
            sub = f"ball section radius {rho * 1e3:.2f} mm"
        else:
            sub = f"outside the tolerance ball (|L_c dtheta| {Lc * abs(dth) * 1e3:.1f} > {r * 1e3:.2f} mm)"
        if dth == 0.0 or abs(dth) < 0.5 * dt:
            ax.add_patch(plt.Circle(c, plan.tolerance_xy * 1e3, fill=False, ec="k", ls="--", lw=1.0,
                                    label=f"pure-translation tolerance {plan.tolerance_xy * 1e3:.2f} mm"))
        ax.set_title(f"gripper theta = target {np.degrees(dth):+.1f} deg (object turned {np.degrees(-dth):+.1f} deg)"
                     f"\n{sub}", fontsize=8.5)
        ax.set_xlabel("gripper x (mm, object frame)")
        ax.set_ylabel("gripper y (mm)")
        ax.legend(fontsize=6.5, loc="upper right", framealpha=0.85)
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
    handles.append(matplotlib.lines.Line2D([], [], color="k", ls="--", lw=1.0,
                                           label=f"pure-translation tolerance {plan.tolerance_xy * 1e3:.2f} mm"))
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
    top = cage_top(report, plan.grasp_index)
    top_txt = (f"cage top {top * 1e3:.2f} mm" if g0.death_sigma is not None
               else f"caged up to sigma_max {top * 1e3:.1f} mm")
    fig.suptitle(f"cage slice of grasp {plan.grasp_index} at sigma_t = {plan.sigma_t * 1e3:.2f} mm "
                 f"(sigma0 {g0.sigma0 * 1e3:.2f} mm, {top_txt}): gripper poses (x, y) on four "
                 "gripper-angle slices", fontsize=9)
    handles = [matplotlib.patches.Patch(facecolor=col, edgecolor="0.3", lw=0.5, label=name)
               for q, (name, col) in enumerate(_SLICE_CLASSES) if q in seen]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False,
               title="slice cells (gripper pose at sigma_t, one colour per class present)", title_fontsize=8)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
