"""Cage slices: the free configurations of the gripper at a fixed opening sigma_t, labelled on an
(x, y, theta) grid and split into connected components, each drained by one descent (see planner.target's
module doc for the method); cage membership of configurations (``in_cage``: descents or the slice); the top
of a grasp's cage; the characteristic length of the tolerance metric and the gripper poses seen from a
displaced object.

Frames and units: gripper poses (x, y, theta) in the object (contour) frame, metres and radians; the contour
is the point-finger contour (already grown by the finger radius).
"""
from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ._slice_kernel import component_picks, label6, relabel_count, taxicab_distance
from .contour import Contour
from .descent import Descender, report_descender
from .grippers import Gripper
from .topology import OUTSIDE, UNKNOWN
from .types import CagingReport, Grasp

log = logging.getLogger("planner.target")     # the target's logger: its messages read as before

__all__ = ["TargetError", "CageSlice", "cage_slice", "success_set", "in_cage", "cage_top", "check_grasp",
           "displaced_gripper_poses", "characteristic_length", "MIXED"]

MIXED = -4   # a grid component whose cells close into different components of free space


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
        self._img_t = None     # the raster transposed, for the free-cell kernel (built on first use)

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
        if self._img_t is None:
            self._img_t = np.ascontiguousarray(self.img.T)
        return free_cells(self._img_t, col, row)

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
    #: components whose descents were deferred (``cage_slice(..., defer=True)``): examined on first lookup
    pending: _Pending | None = field(default=None, repr=False, compare=False)

    def complete(self) -> CageSlice:
        """Examine every deferred component (the slice is then the one an eager cage_slice returns); self."""
        if self.pending is not None:
            self._resolve(list(self.pending.todo))
        return self

    def _resolve(self, labs, membership: bool = False) -> None:
        """Examine the deferred components among ``labs``. ``membership``: only as far as whether they drain
        into ``success``: a component whose first descent ends in a known place outside it (OUTSIDE or another
        grasp) drains there or is MIXED, in neither case into success, so its check descents wait (its drain
        stays UNKNOWN, also outside success, until a full examination)."""
        p = self.pending
        for lab in labs:
            lab = int(lab)
            s_ = p.todo.get(lab)
            if s_ is None:
                continue
            if membership:
                if lab in p.not_success:
                    continue
                first = p.first(s_)
                if first != UNKNOWN and first not in self.success:
                    p.not_success.add(lab)
                    continue
            del p.todo[lab]
            p.not_success.discard(lab)
            d = p.examine(s_, lab)
            self.drain[lab] = d
            if "_drain_lut" in self.__dict__:
                self.__dict__["_drain_lut"][lab] = d
        if not p.todo:
            object.__setattr__(self, "pending", None)   # drops the descender, keeps the slice picklable

    @property
    def in_cage(self) -> np.ndarray:
        if self.pending is not None:
            self._resolve(list(self.pending.todo), membership=True)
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

    @functools.cached_property
    def _drain_lut(self) -> np.ndarray:
        """Component label -> drain (UNKNOWN for labels without one), built once (``labels.max()`` alone is a
        pass over millions of cells of a fine slice); a deferred component's entry is set when it is examined."""
        lut = np.full(self.labels.max() + 2, UNKNOWN, dtype=np.int64)
        for k, d in self.drain.items():
            lut[k] = d
        return lut

    def drains(self, poses) -> np.ndarray:
        """Where closing from each gripper pose (m, 3) at this opening ends: grasp index, OUTSIDE or UNKNOWN;
        a pose with a finger inside the object gives UNKNOWN - 1 (= -3)."""
        return self._lookup(poses, membership=False)

    def closes_into(self, poses, success) -> np.ndarray:
        """``np.isin(self.drains(poses), list(success))`` for a ``success`` within this slice's (a deferred
        slice then examines the components met only as far as that answer needs)."""
        if not set(success) <= self.success:
            return np.isin(self.drains(poses), list(success))
        return np.isin(self._lookup(poses, membership=True), list(success))

    def _lookup(self, poses, membership: bool) -> np.ndarray:
        idx, ok = self.cells(poses)
        lab = self.labels[idx[:, 0], idx[:, 1], idx[:, 2]]
        if self.pending is not None:
            self._resolve(np.unique(lab[ok]).tolist(), membership=membership)
        out = self._drain_lut[lab]
        out[lab == 0] = UNKNOWN - 1
        out[~ok] = OUTSIDE
        return out


def cage_slice(report: CagingReport, grasp_index: int, sigma: float, *, xy_step: float | None = None,
               theta_steps: int | None = None, box=None, min_component_cells: int = 6,
               max_descents: int = 40, checks: int = 2, defer: bool = False,
               descender: Descender | None = None) -> CageSlice:
    """Label the free (x, y, theta) configurations at opening ``sigma`` by where closing from them ends.

    The grid covers the contour's bounding box (every pose whose fingers can surround the object) or
    ``box`` = ((xmin, xmax), (ymin, ymax)) in metres; theta always covers one symmetry period.
    Default steps: L/120 in x and y (L = contour size), 2 degrees in theta. ``defer``: a component's descents
    run when a lookup (``drains``) first meets it, the rest on ``complete()`` or ``in_cage`` (its ``drain``
    dict holds UNKNOWN for the components not examined yet; ``in_cage`` and ``closes_into`` examine them only as
    far as membership of the success set needs). ``descender``: a Descender of the report's contour,
    gripper and grasps to use (one is made otherwise; a caller making many slices shares one)."""
    contour, gripper = report.contour, report.gripper
    check_grasp(report, grasp_index)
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
    free = np.ascontiguousarray(raster.free_grid(x, y, offsets))
    # compiled passes (planner._slice_kernel), the same arrays as scipy.ndimage.label, the seam merge,
    # distance_transform_cdt(metric="taxicab"), np.unique and value_indices did, in fewer passes over the grid
    labels, final, n = label6(free)       # ndimage.label's labels are final[labels]
    seam = (final[labels[..., 0]], final[labels[..., -1]])
    counts = relabel_count(labels, _periodic_roots(seam, n)[final].astype(np.int32))  # now the merged labels
    # one descent per (large enough) component, from its deepest cell
    # chamfer distance (cheap) to pick a deep cell of each component as the descent's start
    dist = taxicab_distance(free)
    comp_ids = np.nonzero(counts[1:])[0] + 1
    sizes = counts[comp_ids]
    order = np.argsort(-sizes)
    desc = descender if descender is not None else report_descender(report, contour)
    runs = {}

    def descend(q0):
        """desc.run(q0): the descent is a function of its start, so a start met twice (a component's deepest
        cell drawn again as a check) is descended once."""
        key = q0.tobytes()
        if key not in runs:
            runs[key] = desc.run(q0, {}, record=False)
        return runs[key]

    drain = {}
    # the components that get descents (largest first), their deepest cells and the cells of their seeded
    # checks (ranks in the C order of the component's cells), in one pass over the grid
    chosen = [int(comp_ids[k]) for k in order if sizes[k] >= min_component_cells][:max_descents]
    for k in order:
        drain[int(comp_ids[k])] = UNKNOWN
    slot = np.full(len(counts), -1, np.int64)
    ranks = np.full((len(chosen), checks), -1, np.int64)
    for s_, lab in enumerate(chosen):
        slot[lab] = s_
        perm = np.random.default_rng(lab).permutation(int(counts[lab]))[:checks]
        ranks[s_, :len(perm)] = perm
    deepest, picks = component_picks(labels, dist, slot, ranks) if chosen else (None, None)

    def first(s_: int):
        """The descent from the s_-th chosen component's deepest cell."""
        pos = np.unravel_index(int(deepest[s_]), labels.shape)  # the first deepest cell in C order
        q0 = np.r_[x[pos[0]], y[pos[1]], th[pos[2]], sigma]
        # the grid cell is free by the raster; start the exact descent where the exact test agrees
        return descend(q0)

    def examine(s_: int, lab: int) -> int:
        """Where component ``lab`` (the s_-th chosen) drains: descents from its deepest cell and its checks."""
        res = first(s_)
        # two more exact descents from cells of the component drawn in a seeded order: a grid component
        # whose descents end in grasps of different components of free space (the grid joins them
        # across a barrier thinner than a cell) is MIXED, never counted as a cage
        labs = {int(res.label)} - {UNKNOWN}
        for c in (np.unravel_index(int(f), labels.shape) for f in picks[s_] if f >= 0):
            r2 = descend(np.r_[x[c[0]], y[c[1]], th[c[2]], sigma])
            if r2.label != UNKNOWN:
                labs.add(int(r2.label))
                if res.label == UNKNOWN:
                    res = r2
        if len(labs) > 1 and len({_component_key(report, k, sigma) for k in labs}) > 1:
            return MIXED
        return int(res.label)

    pending = None
    if defer and chosen:
        pending = _Pending(examine, lambda s_: int(first(s_).label), {lab: s_ for s_, lab in enumerate(chosen)})
    else:
        for s_, lab in enumerate(chosen):
            drain[lab] = examine(s_, lab)
    log.debug("cage slice sigma=%.5f: %d components, %d %s", sigma, len(comp_ids), len(chosen),
              "to examine on lookup" if pending else "examined")
    return CageSlice(grasp_index=grasp_index, sigma=float(sigma), x=x, y=y, theta=th, labels=labels, drain=drain,
                     gripper=gripper, success=success_set(report, grasp_index, sigma), pending=pending)


@dataclass
class _Pending:
    """A deferred slice's component examinations: ``examine(slot, label)`` -> drain, ``first(slot)`` -> the
    label its first descent ends in (the same descent examine starts with: run once), the labels to do
    (label -> slot) and those of them known not to drain into the slice's success set. Each examination is
    independent of the others (its own descents from its own cells), so running some, later or never changes
    no examined component's drain."""

    examine: object
    first: object
    todo: dict
    not_success: set = field(default_factory=set)


def success_set(report: CagingReport, grasp_index: int, sigma: float) -> frozenset:
    """The grasps in grasp ``grasp_index``'s component of free space below opening ``sigma`` (itself and the
    younger grasps it has absorbed); empty when that component has opened to the outside."""
    group = report.group_at(grasp_index, sigma)
    return frozenset() if OUTSIDE in group else frozenset(int(k) for k in group)


def _periodic_roots(seam, n: int) -> np.ndarray:
    """The label (n + 1,) each of 0..n takes once components are joined across the theta seam (index 0 and
    nt-1 are neighbours); ``seam``: the labels (of ndimage.label) at theta index 0 and nt-1.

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

    a, b = np.ravel(seam[0]), np.ravel(seam[1])
    sel = (a > 0) & (b > 0)
    for u, v in set(zip(a[sel].tolist(), b[sel].tolist())):
        ru, rv = find(u), find(v)
        if ru != rv:
            parent[ru] = rv
    return np.array([find(k) for k in range(n + 1)], np.int64)


def _component_key(report: CagingReport, k: int, sigma: float):
    """Identifies the component of free space below ``sigma`` that label k (a grasp index or OUTSIDE) is in."""
    if k < 0:
        return ("outside",)
    group = report.group_at(k, sigma)
    return ("outside",) if OUTSIDE in group else (min(group),)


def check_grasp(report: CagingReport, k: int) -> Grasp:
    if not isinstance(k, (int, np.integer)) or not (0 <= k < len(report.grasps)):
        raise TargetError(f"grasp {k} does not exist: the report has {len(report.grasps)} grasp(s)"
                          + (f" (0..{len(report.grasps) - 1})" if report.grasps else ""))
    return report.grasps[k]


def in_cage(report: CagingReport, grasp_index: int, configs, method: str = "descent") -> np.ndarray:
    """Whether each configuration (m, 4) = (x, y, theta, sigma) lies in the maximal caging set of grasp
    ``grasp_index``. ``method`` "descent" (exact, per configuration) or "slice" (groups the configurations
    by sigma into bins of 1/200 of the cage depth and labels one slice per bin)."""
    g = check_grasp(report, grasp_index)
    configs = np.asarray(configs, float).reshape(-1, 4)
    sigma1 = cage_top(report, grasp_index)
    out = np.zeros(len(configs), bool)
    below = (configs[:, 3] < sigma1) & (configs[:, 3] > 0)
    if method == "descent":
        desc = report_descender(report)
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


