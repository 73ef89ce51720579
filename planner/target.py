"""Cage membership, cage slices, the maximal-tolerance target and the prediction of displacements.

Frames and units: gripper poses (x, y, theta) in the object (contour) frame, metres and radians; the
contour is the point-finger contour (already grown by the finger radius). Object displacements
(dx, dy, dtheta) are a translation of the object in its own frame's axes plus a rotation dtheta about
the object's area centroid. Tolerances are radii in the metric sqrt(dx^2 + dy^2 + (L_c dtheta)^2) with
a characteristic length L_c (default: the mean distance of the contour from its centroid).

Membership of the maximal caging set K of grasp I (sigma_0, puncture sigma_1):
q = (x, y, theta, sigma) is in K iff it is free, sigma < sigma_1, and a sigma-decreasing path in free
space from q ends at I. Two methods, one checking the other:

* ``descent``: the planner's quasi-static frictionless closing descent (planner.topology), exact up to
  the descent's tolerances, about 10-50 ms per configuration;
* ``slice``: at a fixed opening sigma_t the free configurations are labelled on an (x, y, theta) grid
  (theta periodic over the gripper's symmetry period, so relabelled copies of I are the same grasp),
  split into connected components, and ONE descent from the deepest cell of each component tells
  where the whole component drains (all of a component is connected at level sigma_t < sigma_1, so it
  lies in one component of F_{sigma_t}; that component is K's slice exactly when it drains to I).
  Lookups are then vectorised array indexing: thousands of predictions in milliseconds.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from .contour import Contour
from .descent import Descender
from .grippers import Gripper
from .topology import OUTSIDE, UNKNOWN
from .types import CagingReport, Grasp

log = logging.getLogger(__name__)
_progress = logging.getLogger("planner.progress")   # progress lines of the long steps (shown by the CLI)

__all__ = ["TargetError", "CageSlice", "Plan", "cage_slice", "in_cage", "plan_target", "predict",
           "rank_grasps", "NotCagedError", "PREDICTED", "OTHER_GRASP", "ESCAPES", "FINGER_ON_OBJECT", "OUTCOME_NAMES",
           "displaced_gripper_poses", "characteristic_length"]

PREDICTED, OTHER_GRASP, ESCAPES, FINGER_ON_OBJECT = 0, 1, 2, 3
MIXED = -4   # a grid component whose cells close into different components of free space

OUTCOME_NAMES = {PREDICTED: "predicted-grasp", OTHER_GRASP: "other-grasp", ESCAPES: "escapes",
                 FINGER_ON_OBJECT: "finger-on-object"}


class TargetError(ValueError):
    """No meaningful target: unknown grasp, no puncture below sigma_max, margins leave nothing feasible."""


def characteristic_length(contour: Contour) -> float:
    """Default L_c (m): mean distance of the contour from its area centroid (turns dtheta into metres)."""
    _, pts = contour.sample(32)
    return float(np.mean(np.linalg.norm(pts - contour.centroid, axis=1)))


class _InsideRaster:
    """Boolean occupancy raster of the object (cv2.fillPoly of a dense polygon) for fast inside tests."""

    def __init__(self, contour: Contour, resolution: float):
        _, pts = contour.sample(64)
        lo, hi = contour.bbox
        self.h = resolution
        self.origin = lo - 2 * resolution
        shape = np.ceil((hi - lo) / resolution).astype(int) + 5
        self.img = np.zeros((shape[1], shape[0]), np.uint8)
        pix = np.round((pts - self.origin) / resolution * 16).astype(np.int32)  # 4-bit sub-pixel shift
        cv2.fillPoly(self.img, [pix.reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=4)

    def free_grid(self, x: np.ndarray, y: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Cells (x_i, y_j, theta_t) where no finger is inside, for per-theta finger offsets (nt, nf, 2):
        (nx, ny, nt); separable pixel indices, points off the raster outside (its border pixels are empty and
        indices are clipped onto them); one compiled pass (planner._grid_kernel)."""
        from ._grid_kernel import free_cells

        nt, nf = offsets.shape[0], offsets.shape[1]
        col = np.empty((len(x), nt, nf), np.int64)
        row = np.empty((len(y), nt, nf), np.int64)
        for k in range(nf):
            col[:, :, k] = np.round((x[:, None] + offsets[None, :, k, 0] - self.origin[0]) / self.h).astype(np.int64)
            row[:, :, k] = np.round((y[:, None] + offsets[None, :, k, 1] - self.origin[1]) / self.h).astype(np.int64)
        np.clip(col, 0, self.img.shape[1] - 1, out=col)
        np.clip(row, 0, self.img.shape[0] - 1, out=row)
        return free_cells(self.img, col, row)

    def contains(self, p: np.ndarray) -> np.ndarray:
        ij = np.round((p - self.origin) / self.h).astype(np.int64)
        ok = (ij[..., 0] >= 0) & (ij[..., 1] >= 0) & (ij[..., 0] < self.img.shape[1]) & (ij[..., 1] < self.img.shape[0])
        out = np.zeros(p.shape[:-1], bool)
        out[ok] = self.img[ij[..., 1][ok], ij[..., 0][ok]] > 0
        return out


@dataclass(frozen=True, eq=False)
class CageSlice:
    """Free configurations of the gripper at opening ``sigma`` on a grid, labelled by where closing ends.

    x, y: cell centres (m, object frame); theta: cell centres over one symmetry period (rad, periodic).
    labels: (nx, ny, nt) component label per cell, 0 where a finger is inside the object.
    drain: component label -> index of the grasp (into report.grasps) the closing descent ends in, or
        OUTSIDE (-1, escapes), UNKNOWN (-2, too small to examine or the descent stalled) or MIXED (-4: exact
        descents from its cells end in different components of free space: the grid joins them).
    grasp_index: the grasp whose cage this slice is about; ``success``: the grasps closing may end in for the
        outcome to count as that grasp (its component of free space below ``sigma``: the grasp itself and any
        younger grasps its cage has absorbed, e.g. ripples of a perceived outline; empty once the component has
        opened to the outside); ``in_cage`` the cells that drain into one of them.
    """

    grasp_index: int
    sigma: float
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    labels: np.ndarray
    drain: dict
    gripper: Gripper = field(repr=False)
    success: frozenset = frozenset()

    @property
    def in_cage(self) -> np.ndarray:
        good = [lab for lab, d in self.drain.items() if d in self.success]
        return np.isin(self.labels, good)

    @property
    def steps(self) -> tuple[float, float, float]:
        return (float(self.x[1] - self.x[0]), float(self.y[1] - self.y[0]), float(self.theta[1] - self.theta[0]))

    def cells(self, poses) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices (m, 3) of gripper poses (m, 3) and a mask of those inside the grid box."""
        poses = np.asarray(poses, float).reshape(-1, 3)
        period = self.gripper.symmetry_period
        dx, dy, dt = self.steps
        ix = np.round((poses[:, 0] - self.x[0]) / dx).astype(np.int64)
        iy = np.round((poses[:, 1] - self.y[0]) / dy).astype(np.int64)
        it = np.round(((poses[:, 2] % period) - self.theta[0]) / dt).astype(np.int64) % len(self.theta)
        ok = (ix >= 0) & (iy >= 0) & (ix < len(self.x)) & (iy < len(self.y))
        return np.stack([np.clip(ix, 0, len(self.x) - 1), np.clip(iy, 0, len(self.y) - 1), it], 1), ok

    def drains(self, poses) -> np.ndarray:
        """Where closing from each gripper pose (m, 3) at this opening ends: grasp index, OUTSIDE or UNKNOWN;
        a pose with a finger inside the object gives UNKNOWN - 1 (= -3)."""
        idx, ok = self.cells(poses)
        lab = self.labels[idx[:, 0], idx[:, 1], idx[:, 2]]
        lut = np.full(self.labels.max() + 2, UNKNOWN, dtype=np.int64)
        for k, d in self.drain.items():
            lut[k] = d
        out = lut[lab]
        out[lab == 0] = UNKNOWN - 1
        out[~ok] = OUTSIDE
        return out


def cage_slice(report: CagingReport, grasp_index: int, sigma: float, *, xy_step: float | None = None,
               theta_steps: int | None = None, box=None, min_component_cells: int = 6,
               max_descents: int = 40, checks: int = 2) -> CageSlice:
    """Label the free (x, y, theta) configurations at opening ``sigma`` by where closing from them ends.

    The grid covers the contour's bounding box (every pose whose fingers can surround the object) or
    ``box`` = ((xmin, xmax), (ymin, ymax)) in metres; theta always covers one symmetry period.
    Default steps: L/120 in x and y (L = contour size), 2 degrees in theta."""
    contour, gripper = report.contour, report.gripper
    _check_grasp(report, grasp_index)
    L = contour.size
    h = xy_step if xy_step is not None else L / 120
    period = gripper.symmetry_period
    nt = theta_steps if theta_steps is not None else max(24, int(round(period / math.radians(2.0))))
    lo, hi = contour.bbox
    if box is not None:
        (lo0, hi0), (lo1, hi1) = box
        lo, hi = np.array([lo0, lo1]), np.array([hi0, hi1])
    x = np.arange(lo[0] + h / 2, hi[0], h)
    y = np.arange(lo[1] + h / 2, hi[1], h)
    if len(x) < 2 or len(y) < 2:
        raise TargetError("cage slice box is smaller than two grid steps")
    th = (np.arange(nt) + 0.5) * period / nt
    raster = _InsideRaster(contour, max(h / 4, 2e-5))
    # finger k at cell (i, j, t) = (x_i, y_j) + R(theta_t) l_k(sigma): the offsets depend on theta only
    offsets = gripper.fingers(np.c_[np.zeros((nt, 2)), th], np.full(nt, sigma))  # (nt, n, 2)
    free = raster.free_grid(x, y, offsets)
    labels, n = ndimage.label(free)
    labels = _merge_periodic(labels, n)
    # one descent per (large enough) component, from its deepest cell
    # chamfer distance (cheap) to pick a deep cell of each component as the descent's start
    dist = ndimage.distance_transform_cdt(free, metric="taxicab")
    comp_ids, sizes = np.unique(labels[labels > 0], return_counts=True)
    order = np.argsort(-sizes)
    grasps = [g.grasp for g in report.grasps]
    desc = Descender(contour, gripper, grasps)
    drain = {}
    # the components that get descents (largest first), their deepest cells and their cells, each in one
    # pass over the grid (per-component scans cost O(cells) each)
    chosen = [int(comp_ids[k]) for k in order if sizes[k] >= min_component_cells][:max_descents]
    for k in order:
        drain[int(comp_ids[k])] = UNKNOWN
    members = ndimage.value_indices(labels, ignore_value=0) if chosen else {}
    examined = 0
    for lab in chosen:
        idx = members[lab]  # the component's cells in C order: the first deepest one, as maximum_position
        pos = [int(i[int(np.argmax(dist[idx]))]) for i in idx]
        q0 = np.r_[x[pos[0]], y[pos[1]], th[pos[2]], sigma]
        # the grid cell is free by the raster; start the exact descent where the exact test agrees
        res = desc.run(q0, {}, record=False)
        # two more exact descents from cells of the component drawn in a seeded order: a grid component
        # whose descents end in grasps of different components of free space (the grid joins them
        # across a barrier thinner than a cell) is MIXED, never counted as a cage
        cells = np.stack(members[lab], axis=1)
        rng = np.random.default_rng(lab)
        labs = {int(res.label)} - {UNKNOWN}
        for c in cells[rng.permutation(len(cells))[:checks]]:
            r2 = desc.run(np.r_[x[c[0]], y[c[1]], th[c[2]], sigma], {}, record=False)
            if r2.label != UNKNOWN:
                labs.add(int(r2.label))
                if res.label == UNKNOWN:
                    res = r2
        if len(labs) > 1 and len({_component_key(report, k, sigma) for k in labs}) > 1:
            drain[lab] = MIXED
        else:
            drain[lab] = int(res.label)
        examined += 1
    log.debug("cage slice sigma=%.5f: %d components, %d examined", sigma, len(comp_ids), examined)
    return CageSlice(grasp_index=grasp_index, sigma=float(sigma), x=x, y=y, theta=th, labels=labels, drain=drain,
                     gripper=gripper, success=success_set(report, grasp_index, sigma))


def success_set(report: CagingReport, grasp_index: int, sigma: float) -> frozenset:
    """The grasps in grasp ``grasp_index``'s component of free space below opening ``sigma`` (itself and the
    younger grasps it has absorbed); empty when that component has opened to the outside."""
    group = report.group_at(grasp_index, sigma)
    return frozenset() if OUTSIDE in group else frozenset(int(k) for k in group)


def _merge_periodic(labels: np.ndarray, n: int) -> np.ndarray:
    """Join components across the theta seam (index 0 and nt-1 are neighbours).

    Deliberately a local union-find, not scipy's DisjointSet: the merged component keeps the label this
    union order roots it at, and the label values matter downstream (they seed each component's random
    checks and break ties in the size order of descents). DisjointSet roots by set size and a canonical
    relabelling (e.g. smallest label) gives other values, so either would change plan_target's answers."""
    parent = np.arange(n + 1)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    a, b = labels[..., 0].ravel(), labels[..., -1].ravel()
    sel = (a > 0) & (b > 0)
    for u, v in set(zip(a[sel].tolist(), b[sel].tolist())):
        ru, rv = find(u), find(v)
        if ru != rv:
            parent[ru] = rv
    roots = np.array([find(k) for k in range(n + 1)])
    return roots[labels]


def _component_key(report: CagingReport, k: int, sigma: float):
    """Identifies the component of free space below ``sigma`` that label k (a grasp index or OUTSIDE) is in."""
    if k < 0:
        return ("outside",)
    group = report.group_at(k, sigma)
    return ("outside",) if OUTSIDE in group else (min(group),)


def _check_grasp(report: CagingReport, k: int) -> Grasp:
    if not isinstance(k, (int, np.integer)) or not (0 <= k < len(report.grasps)):
        raise TargetError(f"grasp {k} does not exist: the report has {len(report.grasps)} grasp(s)"
                          + (f" (0..{len(report.grasps) - 1})" if report.grasps else ""))
    return report.grasps[k]


def in_cage(report: CagingReport, grasp_index: int, configs, method: str = "descent") -> np.ndarray:
    """Whether each configuration (m, 4) = (x, y, theta, sigma) lies in the maximal caging set of grasp
    ``grasp_index``. ``method`` "descent" (exact, per configuration) or "slice" (groups the configurations
    by sigma into bins of 1/200 of the cage depth and labels one slice per bin)."""
    g = _check_grasp(report, grasp_index)
    configs = np.asarray(configs, float).reshape(-1, 4)
    sigma1 = cage_top(report, grasp_index)
    out = np.zeros(len(configs), bool)
    below = (configs[:, 3] < sigma1) & (configs[:, 3] > 0)
    if method == "descent":
        desc = Descender(report.contour, report.gripper, [x.grasp for x in report.grasps])
        F = report.gripper.fingers(configs[:, :3], configs[:, 3])
        d, _ = report.contour.signed_distance(F)
        free = np.all(d > 0, axis=1)
        for k in np.nonzero(below & free)[0]:
            out[k] = desc.run(configs[k], {}).label in success_set(report, grasp_index, configs[k, 3])
        return out
    if method != "slice":
        raise ValueError(f"unknown membership method {method!r} (descent or slice)")
    width = max((sigma1 - g.sigma0) / 200, 1e-6)
    bins = np.floor(configs[:, 3] / width)
    for b in np.unique(bins[below]):
        sel = below & (bins == b)
        sl = cage_slice(report, grasp_index, float(np.median(configs[sel, 3])))
        out[sel] = np.isin(sl.drains(configs[sel, :3]), list(sl.success))
    return out


def cage_top(report: CagingReport, grasp_index: int) -> float:
    """The opening (m) below which grasp ``grasp_index``'s cage (its component, with the younger grasps it has
    absorbed) holds: its elder-rule death sigma, or sigma_max when that does not happen below it."""
    g = report.grasps[grasp_index]
    return g.death_sigma if g.death_sigma is not None else report.gripper.sigma_max


# ------------------------------------------------------------------------------------- displacements
def displaced_gripper_poses(target_pose, displacements, centroid) -> np.ndarray:
    """Gripper poses in the frame of the displaced object: the object moved by (dx, dy) and turned by
    dtheta about ``centroid`` (m, object frame); the gripper stayed at ``target_pose``. (m, 3)."""
    d = np.asarray(displacements, float).reshape(-1, 3)
    p = np.asarray(target_pose, float)
    c = np.asarray(centroid, float)
    rel = p[:2] - c - d[:, :2]
    cs, sn = np.cos(-d[:, 2]), np.sin(-d[:, 2])
    rot = np.stack([cs * rel[:, 0] - sn * rel[:, 1], sn * rel[:, 0] + cs * rel[:, 1]], 1)
    return np.c_[rot + c, p[2] - d[:, 2]]


@dataclass(frozen=True, eq=False)
class Plan:
    """A caging target for one immobilizing grasp.

    pose: gripper pose (x, y, theta) at the target, object frame; sigma_t: opening at the target (m).
    tolerance: radius (m, metric with L_c) of the ball of object displacements (dx, dy, L_c dtheta) that all
        still close into the grasp; tolerance_xy (m): pure translations; tolerance_theta (rad): pure rotations.
    clearance: smallest finger-to-contour distance at the target (m, point-finger contour: physical edge
        clearance for fingers of the contour's offset radius).
    slice: the labelled cage slice at sigma_t used for predictions (a local one around the grasp when ``local``).
    """

    grasp_index: int
    grasp: Grasp
    pose: tuple[float, float, float]
    sigma_t: float
    tolerance: float
    tolerance_xy: float
    tolerance_theta: float
    clearance: float
    char_length: float
    centroid: tuple[float, float]
    slice: CageSlice = field(repr=False)
    fine_slice: CageSlice | None = field(default=None, repr=False)
    naive_tolerance: float = float("nan")
    candidates: tuple = ()
    local: bool = False     # found on the local slices around the grasp: the default grid did not resolve the cage

    def drains(self, poses) -> np.ndarray:
        """Slice lookup for gripper poses at sigma_t: the fine local slice where it covers them, else the
        coarse one (see CageSlice.drains)."""
        return _drains(self.slice, self.fine_slice, poses)

    @property
    def success(self) -> frozenset:
        """The grasps that count as this plan's grasp (see CageSlice.success)."""
        return self.slice.success


def _outcomes_from_drain(drain: np.ndarray, success) -> np.ndarray:
    ok = np.isin(drain, list(success))
    out = np.full(drain.shape, ESCAPES, dtype=np.int64)
    out[ok] = PREDICTED
    out[(drain >= 0) & ~ok] = OTHER_GRASP
    out[drain == UNKNOWN - 1] = FINGER_ON_OBJECT
    return out


def _drains(coarse: CageSlice, fine: CageSlice | None, poses) -> np.ndarray:
    poses = np.asarray(poses, float).reshape(-1, 3)
    out = coarse.drains(poses)
    if fine is not None:
        _, ok = fine.cells(poses)
        if ok.any():
            out[ok] = fine.drains(poses[ok])
    return out


def predict(plan: Plan, displacements) -> np.ndarray:
    """Predicted outcome of closing from the plan's target after the object was displaced by each
    (dx, dy, dtheta) (m, 3): PREDICTED, OTHER_GRASP, ESCAPES or FINGER_ON_OBJECT (a finger lands on the
    object as it comes down). Vectorised (slice lookups)."""
    poses = displaced_gripper_poses(plan.pose, displacements, plan.centroid)
    return _outcomes_from_drain(plan.drains(poses), plan.success)


def _directions(n_random: int = 200, seed: int = 0) -> np.ndarray:
    """Unit directions in (dx, dy, L dtheta): the 26 grid directions plus seeded random ones."""
    g = np.array([[a, b, c] for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)], float)
    r = np.random.default_rng(seed).normal(size=(n_random, 3))
    d = np.vstack([g, r])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _tolerance(sl: CageSlice, grasp_index: int, pose, centroid, Lc: float, dirs: np.ndarray,
               r_max: float, fine: CageSlice | None = None) -> float:
    """Smallest first-exit radius over the directions (m in the displacement metric), marched in steps of
    half a grid cell of the finest slice that covers the poses."""
    ref = fine if fine is not None else sl
    step = min(ref.steps[0], ref.steps[1]) * 0.5
    radii = np.arange(0.0, r_max + step, step)
    disp = dirs[:, None, :] * radii[None, :, None]
    disp = disp.reshape(-1, 3) * np.array([1.0, 1.0, 1.0 / Lc])
    poses = displaced_gripper_poses(pose, disp, centroid)
    ok = np.isin(_drains(sl, fine, poses), list(sl.success)).reshape(len(dirs), len(radii))
    first_bad = np.where(~ok.all(axis=1), np.argmin(ok, axis=1), len(radii))
    if np.any(first_bad == 0):
        return 0.0
    return float(radii[first_bad.min() - 1])


def plan_target(report: CagingReport, grasp_index: int = 0, *, margin: float = 0.0005,
                puncture_margin: float = 0.15, sigma_max_margin: float = 0.002, char_length: float | None = None,
                n_sigma: int = 6, xy_step: float | None = None, refine: int = 4,
                candidates_per_sigma: int = 20) -> Plan:
    """The target (pose, sigma_t) inside grasp ``grasp_index``'s cage that maximises the displacement
    tolerance, subject to: every finger at least ``margin`` (m) from the (point-finger) contour at the
    target, sigma_t at most sigma_1 - puncture_margin * (sigma_1 - sigma_0) with sigma_1 the cage's top
    (:func:`cage_top`: the grasp's component, younger absorbed grasps included; closing into any of them
    counts, see ``Plan.success``), and at most
    sigma_max - sigma_max_margin. Candidates: ``n_sigma`` openings in (sigma_0, that bound]; at each, the
    ``candidates_per_sigma`` cells of the cage slice deepest in the (x, y, L_c theta) metric that clear the margin;
    the winner has the largest
    displacement tolerance (smallest first-exit radius over 226 directions)."""
    g = _check_grasp(report, grasp_index)
    contour, gripper = report.contour, report.gripper
    if not g.certified:
        raise TargetError(f"grasp {grasp_index} is not certified ({g.uncertified_reason}): no target is planned "
                          "in a cage that could not be established")
    Lc = characteristic_length(contour) if char_length is None else float(char_length)
    # the cage: the grasp's component below its elder-rule death (its own cage joined with younger grasps',
    # e.g. ripples of a perceived outline), or the gripper's stroke when it does not die below sigma_max
    s0, s1 = g.sigma0, cage_top(report, grasp_index)
    top = min(s1 - puncture_margin * (s1 - s0), gripper.sigma_max - sigma_max_margin)
    if top <= s0:
        raise TargetError(f"the margins leave no opening between sigma_0 = {s0 * 1e3:.2f} mm and "
                          f"sigma_1 = {s1 * 1e3:.2f} mm (puncture_margin {puncture_margin}, "
                          f"sigma_max margin {sigma_max_margin * 1e3:.1f} mm)")
    _check_neighbourhood(report, grasp_index, top)
    # the top opening first: the largest cage slice; if no cell of it clears the margin, none will lower down
    sigmas = s0 + (top - s0) * np.linspace(1.0 / n_sigma, 1.0, n_sigma)[::-1]
    dirs = _directions()
    centroid = tuple(contour.centroid)
    h = xy_step if xy_step is not None else contour.size / 120
    seen = _SearchStats()
    local = False
    cands = _slice_candidates(report, grasp_index, sigmas, margin, candidates_per_sigma, Lc, dirs, centroid, seen,
                              lambda sig: cage_slice(report, grasp_index, sig, xy_step=xy_step), stop_early=True)
    if not cands:
        # the cage may be too small for the grid (a parallel jaw's cage a few mm and degrees across is a handful
        # of cells, split by the 6-connected labelling and below the components examined): the same search on
        # local slices around the grasp, ``refine`` times finer in x, y and theta, at every opening
        nt = max(24, int(round(gripper.symmetry_period / math.radians(2.0))))
        reach = _LOCAL_REACH_CELLS * h
        pose0 = g.grasp.pose
        box = ((pose0[0] - reach, pose0[0] + reach), (pose0[1] - reach, pose0[1] + reach))
        seen.local_step = h / refine
        cands = _slice_candidates(report, grasp_index, sigmas, margin, candidates_per_sigma, Lc, dirs, centroid, seen,
                                  lambda sig: cage_slice(report, grasp_index, sig, xy_step=h / refine,
                                                         theta_steps=nt * refine, box=box), stop_early=False)
        if cands:
            log.info("grasp %d: no target on the cage slices (step %.2f mm); %d candidates on local slices of "
                     "step %.2f mm", grasp_index, h * 1e3, len(cands), h / refine * 1e3)
        refine_best = max(2, refine // 2)   # the local slices are refine times finer already
        local = bool(cands)
    else:
        refine_best = refine
    if not cands:
        where = f"cage slices of step {h * 1e3:.2f} mm and local ones of {h / refine * 1e3:.2f} mm"
        if not seen.cage_cells:
            raise TargetError(f"the cage of grasp {grasp_index} has no cell on the {where} at openings "
                              f"{s0 * 1e3:.2f}-{top * 1e3:.2f} mm: too thin to place a target")
        raise TargetError(f"no target of grasp {grasp_index} keeps every finger {margin * 1e3:.1f} mm clear of the "
                          f"object inside the cage (the best of its deepest cage cells: {seen.best_clearance * 1e3:.2f} mm, "
                          f"on the {where}): "
                          "reduce the margin or the finger radius")
    # the best few on the coarse slices, re-measured on fine local slices
    cands.sort(key=lambda cnd: -cnd[0])
    best = None
    for tol0, sig, pose, clr, sl in cands[:3]:
        tol, fine, reach = _refined_tolerance(report, grasp_index, sl, pose, tol0, Lc, dirs, refine_best)
        if best is None or tol > best[0]:
            best = (tol, sig, pose, clr, sl, fine)
    tol, sig, pose, clr, sl, fine = best
    dirs_xy = np.c_[np.cos(np.linspace(0, 2 * np.pi, 72, endpoint=False)),
                    np.sin(np.linspace(0, 2 * np.pi, 72, endpoint=False)), np.zeros(72)]
    tol_xy = _tolerance(sl, grasp_index, pose, centroid, Lc, dirs_xy, r_max=contour.size / 2, fine=fine)
    tol_th = _tolerance(sl, grasp_index, pose, centroid, Lc, np.array([[0, 0, 1.0], [0, 0, -1.0]]),
                        r_max=Lc * math.pi, fine=fine) / Lc
    tol = min(tol, tol_xy, Lc * tol_th)  # the ball cannot exceed the pure-translation/rotation radii
    naive = naive_tolerance(report, grasp_index, char_length=Lc, xy_step=xy_step, refine=refine)
    return Plan(grasp_index=grasp_index, grasp=g, pose=pose, sigma_t=sig, tolerance=tol, tolerance_xy=tol_xy,
                tolerance_theta=tol_th, clearance=clr, char_length=Lc, centroid=centroid, slice=sl,
                fine_slice=fine, naive_tolerance=naive, candidates=tuple(c[:4] for c in cands[:10]), local=local)


#: half-width of the local slices' box around the grasp (in steps of the coarse grid) when the cage slices hold
#: no target: a cage the coarse grid cannot resolve is at most a few of its cells across
_LOCAL_REACH_CELLS = 6


@dataclass
class _SearchStats:
    """What a target search saw: cage cells on its slices and the best exact finger clearance among the deepest."""

    cage_cells: int = 0
    best_clearance: float = -math.inf
    local_step: float | None = None


def _slice_candidates(report, grasp_index, sigmas, margin, candidates_per_sigma, Lc, dirs, centroid,
                      seen: _SearchStats, make_slice, stop_early: bool) -> list:
    """Candidate targets (tolerance, sigma, pose, clearance, slice) on the slices ``make_slice(sigma)`` at each
    opening of ``sigmas`` (highest first): the cage cells deepest in the (x, y, L_c theta) metric whose fingers
    clear ``margin``, plus the grasp pose itself when it does. ``stop_early``: stop at the first slice with no
    candidate when none was found above it (the cage slices are nested: a lower one is no wider)."""
    g = report.grasps[grasp_index]
    contour, gripper = report.contour, report.gripper
    cands = []
    for sig in sigmas:
        sl = make_slice(float(sig))
        cage = sl.in_cage
        if not cage.any():
            if not cands and stop_early:
                break
            continue
        seen.cage_cells += int(cage.sum())
        dx, dy, dt = sl.steps
        depth, (i0, j0, k0) = _cage_depth(cage, (dx, dy, Lc * dt))
        flat = np.argsort(depth.ravel())[::-1][:400]
        flat = flat[depth.ravel()[flat] > 0]
        if not len(flat):
            continue
        a, b, c = np.unravel_index(flat, depth.shape)
        ii, jj, kk = a + i0, b + j0, (c + k0) % cage.shape[2]
        poses = np.c_[sl.x[ii], sl.y[jj], sl.theta[kk]]
        # exact finger clearance of the deepest cells; keep those clearing the margin, best depth first
        F = gripper.fingers(poses, np.full(len(poses), sig))
        clr_all = contour.signed_distance(F.reshape(-1, 2))[0].reshape(len(poses), -1).min(axis=1)
        seen.best_clearance = max(seen.best_clearance, float(clr_all.max()))
        keep = np.nonzero(clr_all >= margin)[0][:candidates_per_sigma]
        # the grasp's own pose at this opening is always a candidate (so the plan is never worse than it)
        gpose = np.asarray(g.grasp.pose)
        g_clr = float(contour.signed_distance(gripper.fingers(gpose, sig))[0].min())
        todo = [(tuple(float(v) for v in poses[q]), float(clr_all[q]), float(depth[a[q], b[q], c[q]])) for q in keep]
        if g_clr >= margin:
            todo.append((tuple(float(v) for v in gpose), g_clr, 2 * dx))
        for pose, clr, dep in todo:
            tol = _tolerance(sl, grasp_index, pose, centroid, Lc, dirs, r_max=4 * dep + 4 * dx)
            cands.append((tol, float(sig), pose, clr, sl))
        if not cands and stop_early:
            break      # not even the top slice has a cell clearing the margin: the lower ones will not
    return cands


class NotCagedError(TargetError):
    """Closing from just above the grasp, a configuration joined to it by a free segment of openings, ends
    outside its cage: the grasp is not a minimum of the opening in free space there (e.g. a finger on a
    kink of the grown outline), so the report's cage around it does not exist."""


def _check_neighbourhood(report: CagingReport, grasp_index: int, top: float) -> None:
    """Raise NotCagedError when the closing descent from (grasp pose, sigma_0 + delta), delta = min(0.1 mm,
    5 % of the usable cage depth), ends in neither the grasp nor its group at that opening, while the
    segment of openings from the grasp up to it is free (so it lies in the grasp's component of free
    space below sigma_0 + delta). A segment with a finger inside, or a descent without an answer, proves
    nothing: the search goes on."""
    g = report.grasps[grasp_index]
    contour, gripper = report.contour, report.gripper
    delta = min(1e-4, 0.05 * (top - g.sigma0))
    pose = np.asarray(g.grasp.pose, float)
    sig = g.sigma0 + delta * np.linspace(0.125, 1.0, 8)
    F = gripper.fingers(np.repeat(pose[None], len(sig), axis=0), sig)
    if contour.signed_distance(F.reshape(-1, 2))[0].min() < -1e-6 * contour.size:
        return
    res = Descender(contour, gripper, [x.grasp for x in report.grasps]).run(np.r_[pose, sig[-1]], {}, record=False)
    if res.label == UNKNOWN:
        return
    ok = success_set(report, grasp_index, float(sig[-1])) | {grasp_index}
    if res.label not in ok:
        where = "outside (the gripper closes freely)" if res.label == OUTSIDE else f"in grasp {res.label}"
        raise NotCagedError(f"grasp {grasp_index} has no cage: closing from {delta * 1e3:.2f} mm above it ends "
                            f"{where}")


def _cage_depth(cage: np.ndarray, sampling) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Euclidean distance (metric ``sampling``) of each cage cell to the nearest non-cage cell, on the cage's
    bounding box grown by one cell (theta periodic: the whole period, tiled, when the cage spans it).
    Returns the depth array and the offset (i0, j0, k0) of its origin in the slice grid."""
    idx = np.argwhere(cage)
    lo = np.maximum(idx.min(axis=0) - 1, 0)
    hi = np.minimum(idx.max(axis=0) + 2, cage.shape)
    nt = cage.shape[2]
    if hi[2] - lo[2] >= nt - 2:
        sub = cage[lo[0]:hi[0], lo[1]:hi[1], :]
        tiled = np.concatenate([sub, sub, sub], axis=2)
        depth = ndimage.distance_transform_edt(tiled, sampling=sampling)[:, :, nt:2 * nt]
        return depth, (int(lo[0]), int(lo[1]), 0)
    # not spanning the period: crop in theta too, with the wrap handled by rolling the cage to start at lo
    ks = np.arange(lo[2] - 1, hi[2] + 1) % nt
    sub = np.pad(cage[lo[0]:hi[0], lo[1]:hi[1], :][:, :, ks], ((1, 1), (1, 1), (0, 0)))
    depth = ndimage.distance_transform_edt(sub, sampling=sampling)[1:-1, 1:-1, :]
    return depth, (int(lo[0]), int(lo[1]), int(ks[0]))


def _refined_tolerance(report, grasp_index, sl, pose, tol0, Lc, dirs, refine):
    """Tolerance re-marched on a local slice at 1/refine of the grid step (twice the theta resolution)
    around ``pose``. Returns (tolerance, fine slice, reach of its box)."""
    h = sl.steps[0]
    reach = 2.5 * tol0 + 6 * h
    box = ((pose[0] - reach, pose[0] + reach), (pose[1] - reach, pose[1] + reach))
    fine = cage_slice(report, grasp_index, sl.sigma, xy_step=h / refine, theta_steps=len(sl.theta) * 2, box=box)
    tol = _tolerance(sl, grasp_index, pose, tuple(report.contour.centroid), Lc, dirs, r_max=reach, fine=fine)
    return tol, fine, reach


def naive_tolerance(report: CagingReport, grasp_index: int, *, char_length: float | None = None,
                    xy_step: float | None = None, refine: int = 4) -> float:
    """Tolerance (m, same metric and refinement) of the naive target: the grasp's own pose opened halfway
    to the top of its cage (:func:`cage_top`); NaN when the cage has no top below sigma_max."""
    g = _check_grasp(report, grasp_index)
    if not g.certified or g.death_sigma is None:
        return float("nan")
    Lc = characteristic_length(report.contour) if char_length is None else char_length
    sig = 0.5 * (g.sigma0 + g.death_sigma)
    sl = cage_slice(report, grasp_index, sig, xy_step=xy_step)
    dirs = _directions()
    tol0 = _tolerance(sl, grasp_index, g.grasp.pose, tuple(report.contour.centroid), Lc, dirs,
                      r_max=report.contour.size / 2)
    return _refined_tolerance(report, grasp_index, sl, g.grasp.pose, tol0, Lc, dirs, refine)[0]


#: default persistence threshold (m) below which a cage is not worth a target: depth that a perception
#: error of a few tenths of a millimetre could create or destroy
DEFAULT_MIN_PERSISTENCE = 1e-3


def rank_grasps(report: CagingReport, *, min_persistence: float = DEFAULT_MIN_PERSISTENCE,
                max_plans: int | None = None, **kwargs) -> list[dict]:
    """The certified grasps whose persistence (cage depth before joining an older grasp's component or the
    outside, :attr:`Grasp.persistence`) is at least ``min_persistence`` (m), each with its plan (or the
    reason there is none), ranked by displacement tolerance, then by persistence. Only the ``max_plans``
    most persistent are planned (all when None). The other grasps stay in the report (micro-cages of a
    perceived outline's ripples): they are not targets."""
    rows = []
    order = report.ranked(min_persistence)
    todo = order[:max_plans] if max_plans is not None else order
    for q, k in enumerate(todo):
        g = report.grasps[k]
        _progress.info("target search of grasp %d (%d of %d) ...", k, q + 1, len(todo))
        t0 = time.perf_counter()
        try:
            p = plan_target(report, k, **kwargs)
            rows.append({"grasp": k, "plan": p, "tolerance": p.tolerance, "persistence": g.persistence,
                         "cage_depth": g.cage_depth, "error": None})
        except TargetError as e:
            rows.append({"grasp": k, "plan": None, "tolerance": 0.0, "persistence": g.persistence,
                         "cage_depth": g.cage_depth, "error": str(e)})
        _progress.info("target search of grasp %d: done in %.1f s", k, time.perf_counter() - t0,
                       extra={"done": True})
    rows.sort(key=lambda r: (-r["tolerance"], -min(r["persistence"], 1e9)))
    return rows
