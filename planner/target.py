"""Cage membership, cage slices, the maximal-tolerance target and the prediction of displacements (the
cage slices and membership live in planner.cage_slice and are re-exported here).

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

import numpy as np
from scipy import ndimage

from .cage_slice import (
    CageSlice,
    TargetError,
    cage_slice,
    cage_top,
    characteristic_length,
    check_grasp,
    displaced_gripper_poses,
    in_cage,
    success_set,
)
from .descent import Descender, report_descender
from .topology import OUTSIDE, UNKNOWN
from .types import CagingReport, Grasp

log = logging.getLogger(__name__)
_progress = logging.getLogger("planner.progress")   # progress lines of the long steps (shown by the CLI)

__all__ = ["TargetError", "CageSlice", "Plan", "cage_slice", "in_cage", "plan_target", "predict",
           "rank_grasps", "NotCagedError", "PREDICTED", "OTHER_GRASP", "ESCAPES", "FINGER_ON_OBJECT", "OUTCOME_NAMES",
           "displaced_gripper_poses", "characteristic_length", "cage_top", "success_set"]

PREDICTED, OTHER_GRASP, ESCAPES, FINGER_ON_OBJECT = 0, 1, 2, 3

OUTCOME_NAMES = {PREDICTED: "predicted-grasp", OTHER_GRASP: "other-grasp", ESCAPES: "escapes",
                 FINGER_ON_OBJECT: "finger-on-object"}


@dataclass(frozen=True, eq=False)
class Plan:
    """A caging target for one immobilizing grasp.

    pose: gripper pose (x, y, theta) at the target, object frame; sigma_t: opening at the target (m).
    tolerance: radius (m, metric with L_c) of the ball of object displacements (dx, dy, L_c dtheta) that all
        still close into the grasp with every finger at least plan_target's ``tolerance_margin`` clear of the
        contour; tolerance_xy (m): pure translations; tolerance_theta (rad): pure rotations.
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


def _closes_into(coarse: CageSlice, fine: CageSlice | None, poses) -> np.ndarray:
    """``np.isin(_drains(coarse, fine, poses), list(coarse.success))``, with the slices' membership lookups."""
    poses = np.asarray(poses, float).reshape(-1, 3)
    out = coarse.closes_into(poses, coarse.success)
    if fine is not None:
        _, ok = fine.cells(poses)
        if ok.any():
            out[ok] = fine.closes_into(poses[ok], coarse.success)
    return out


def _drains(coarse: CageSlice, fine: CageSlice | None, poses) -> np.ndarray:
    poses = np.asarray(poses, float).reshape(-1, 3)
    out = coarse.drains(poses)
    if fine is not None:
        _, ok = fine.cells(poses)
        if ok.any():
            out[ok] = fine.drains(poses[ok])
    return out


def predict(plan: Plan, displacements, contour=None, margin: float = 0.0) -> np.ndarray:
    """Predicted outcome of closing from the plan's target after the object was displaced by each
    (dx, dy, dtheta) (m, 3): PREDICTED, OTHER_GRASP, ESCAPES or FINGER_ON_OBJECT (a finger lands on the
    object as it comes down). Vectorised (slice lookups). With ``contour`` (the plan's point-finger contour)
    and ``margin`` (m) > 0, FINGER_ON_OBJECT wherever a finger comes within ``margin`` of it (exact distance:
    the finger clearance plan_target's ``margin`` asks of the target and of its tolerance)."""
    poses = displaced_gripper_poses(plan.pose, displacements, plan.centroid)
    out = _outcomes_from_drain(plan.drains(poses), plan.success)
    if contour is not None and margin > 0:
        F = plan.slice.gripper.fingers(poses, np.full(len(poses), plan.sigma_t))
        clr = contour.signed_distance(F.reshape(-1, 2))[0].reshape(len(poses), -1).min(axis=1)
        out[clr <= margin] = FINGER_ON_OBJECT
    return out


def _directions(n_random: int = 200, seed: int = 0) -> np.ndarray:
    """Unit directions in (dx, dy, L dtheta): the 26 grid directions plus seeded random ones."""
    g = np.array([[a, b, c] for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)], float)
    r = np.random.default_rng(seed).normal(size=(n_random, 3))
    d = np.vstack([g, r])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _tolerance(sl: CageSlice, grasp_index: int, pose, centroid, Lc: float, dirs: np.ndarray,
               r_max: float, fine: CageSlice | None = None, gaps=None, min_clearance: float = 0.0) -> float:
    """Smallest first-exit radius over the directions (m in the displacement metric), marched in steps of
    half a grid cell of the finest slice that covers the poses. A displaced pose exits when it does not close
    into the grasp or, with ``gaps`` given (points (..., 2) -> exact signed distance to the point-finger
    contour, Descender.point_gaps), when a finger comes within ``min_clearance`` (m) of the contour (the
    target's own margin: a displacement the plan survives leaves the fingers as clear of the perceived outline
    as the target must be).

    The radii are looked up in blocks, nearest first, and the march stops at the first block where some
    direction exits: the smallest first exit is in it (none before), so the answer is the one of marching
    every radius (each pose is computed elementwise from its own direction and radius, as before). The
    clearance is checked radius by radius up to the block's first exit from the cage, and only where a bound
    cannot certify it: between the displacements r1 u and r u (u a unit direction of the metric) a finger at
    distance rho from the centroid moves at most (r - r1) (|u_xy| + |u_theta| (rho + r |u_xy|) / L_c), so its
    last evaluated clearance minus that bound, when at least min_clearance, certifies it."""
    ref = fine if fine is not None else sl
    step = min(ref.steps[0], ref.steps[1]) * 0.5
    radii = np.arange(0.0, r_max + step, step)
    scale = np.array([1.0, 1.0, 1.0 / Lc])
    check = gaps is not None and min_clearance > 0
    if check:
        F0 = sl.gripper.fingers(np.asarray(pose, float), sl.sigma)
        rho = np.linalg.norm(F0 - np.asarray(centroid, float), axis=1)             # (nf,)
        u_xy, u_th = np.linalg.norm(dirs[:, :2], axis=1)[:, None], np.abs(dirs[:, 2])[:, None]
        c_last = np.repeat(gaps(F0)[None, :], len(dirs), axis=0)                    # (dirs, nf) last evaluated
        r_last = np.zeros_like(c_last)
    start, block = 0, _MARCH_BLOCK
    while start < len(radii):
        r = radii[start:start + block]
        disp = dirs[:, None, :] * r[None, :, None]
        disp = disp.reshape(-1, 3) * scale
        poses = displaced_gripper_poses(pose, disp, centroid)
        ok = _closes_into(sl, fine, poses).reshape(len(dirs), len(r))
        if check:
            poses3 = poses.reshape(len(dirs), len(r), 3)
            cage_out = np.nonzero(~ok.all(axis=0))[0]
            for j in range(cage_out[0] if len(cage_out) else len(r)):
                move = u_xy + u_th * (rho[None, :] + r[j] * u_xy) / Lc
                need = c_last - (r[j] - r_last) * move < min_clearance           # (dirs, nf)
                rows = np.nonzero(need.any(axis=1))[0]
                if not len(rows):
                    continue
                w = need[rows]
                F = sl.gripper.fingers(poses3[rows, j], np.full(len(rows), sl.sigma))
                g = gaps(F[w])
                c_rows, r_rows = c_last[rows], r_last[rows]
                c_rows[w], r_rows[w] = g, r[j]
                c_last[rows], r_last[rows] = c_rows, r_rows
                bad = g < min_clearance
                if bad.any():
                    ok[rows[np.nonzero(w)[0][bad]], j] = False
                    break
        out = ~ok.all(axis=1)
        if out.any():
            first_bad = start + int(np.argmin(ok[out], axis=1).min())
            return 0.0 if first_bad == 0 else float(radii[first_bad - 1])
        start += block
        block *= 2
    return float(radii[-1])


#: candidates re-measured on fine local slices (the best by their coarse tolerance)
_TOP_CANDIDATES = 3

#: radii of the first block of the tolerance march (doubling after each block without an exit)
_MARCH_BLOCK = 8


def plan_target(report: CagingReport, grasp_index: int = 0, *, margin: float = 0.0005,
                puncture_margin: float = 0.15, sigma_max_margin: float = 0.002, char_length: float | None = None,
                n_sigma: int = 6, xy_step: float | None = None, refine: int = 4,
                candidates_per_sigma: int = 20, tolerance_margin: float | None = None) -> Plan:
    """The target (pose, sigma_t) inside grasp ``grasp_index``'s cage that maximises the displacement
    tolerance, subject to: every finger at least ``margin`` (m) from the (point-finger) contour at the
    target, sigma_t at most sigma_1 - puncture_margin * (sigma_1 - sigma_0) with sigma_1 the cage's top
    (:func:`cage_top`: the grasp's component, younger absorbed grasps included; closing into any of them
    counts, see ``Plan.success``), and at most
    sigma_max - sigma_max_margin. Candidates: ``n_sigma`` openings in (sigma_0, that bound]; at each, the
    ``candidates_per_sigma`` cells of the cage slice deepest in the (x, y, L_c theta) metric that clear the margin;
    the winner has the largest
    displacement tolerance (smallest first-exit radius over 226 directions). A displacement counts as survived
    when the displaced configuration closes into the grasp with every finger at least ``tolerance_margin`` (m;
    None: ``margin``) from the contour: the tolerance never includes a displacement the target itself would be
    refused for."""
    g = check_grasp(report, grasp_index)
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
    # one descender for every slice of this search (the same contour, gripper and grasps each time)
    desc = report_descender(report, contour)
    tm = margin if tolerance_margin is None else float(tolerance_margin)
    clear = {"gaps": desc.point_gaps, "min_clearance": tm}
    cands = _slice_candidates(report, grasp_index, sigmas, margin, candidates_per_sigma, Lc, dirs, centroid, seen,
                              lambda sig: cage_slice(report, grasp_index, sig, xy_step=xy_step, descender=desc,
                                                     defer=True), stop_early=True, clear=clear)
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
                                                         theta_steps=nt * refine, box=box, descender=desc,
                                                         defer=True),
                                  stop_early=False, clear=clear)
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
    # the best few on the coarse slices, re-measured on fine local slices: one per coarse slice, whose box
    # covers each of its candidates' reach (the best few often share an opening and most of their boxes)
    cands.sort(key=lambda cnd: -cnd[0])
    best = None
    top3 = cands[:_TOP_CANDIDATES]
    fines = {}
    for tol0, sig, pose, clr, sl in top3:
        if id(sl) not in fines:
            mine = [(c[0], c[2]) for c in top3 if c[4] is sl]
            fines[id(sl)] = _fine_slice(report, grasp_index, sl, mine, refine_best, desc)
        fine = fines[id(sl)]
        tol = _tolerance(sl, grasp_index, pose, centroid, Lc, dirs, r_max=_fine_reach(sl, tol0), fine=fine, **clear)
        if best is None or tol > best[0]:
            best = (tol, sig, pose, clr, sl, fine)
    tol, sig, pose, clr, sl, fine = best
    # the search's slices examined their components only as far as its membership lookups needed (cage_slice's
    # defer); the plan's own two are completed: every component examined, as eager slices, for predictions
    sl.complete()
    fine.complete()
    dirs_xy = np.c_[np.cos(np.linspace(0, 2 * np.pi, 72, endpoint=False)),
                    np.sin(np.linspace(0, 2 * np.pi, 72, endpoint=False)), np.zeros(72)]
    tol_xy = _tolerance(sl, grasp_index, pose, centroid, Lc, dirs_xy, r_max=contour.size / 2, fine=fine, **clear)
    tol_th = _tolerance(sl, grasp_index, pose, centroid, Lc, np.array([[0, 0, 1.0], [0, 0, -1.0]]),
                        r_max=Lc * math.pi, fine=fine, **clear) / Lc
    tol = min(tol, tol_xy, Lc * tol_th)  # the ball cannot exceed the pure-translation/rotation radii
    naive = naive_tolerance(report, grasp_index, char_length=Lc, xy_step=xy_step, refine=refine, descender=desc,
                            tolerance_margin=tm)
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
                      seen: _SearchStats, make_slice, stop_early: bool, clear=None) -> list:
    """Candidate targets (tolerance, sigma, pose, clearance, slice) on the slices ``make_slice(sigma)`` at each
    opening of ``sigmas`` (highest first): the cage cells deepest in the (x, y, L_c theta) metric whose fingers
    clear ``margin``, plus the grasp pose itself when it does. ``stop_early``: stop at the first slice with no
    candidate when none was found above it (the cage slices are nested: a lower one is no wider). ``clear``:
    :func:`_tolerance`'s finger-clearance arguments: the candidates' tolerances then count it, computed only for
    as many as :func:`_best_with_clearance` needs."""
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
            cands.append((tol, float(sig), pose, clr, sl, 4 * dep + 4 * dx))
        if not cands and stop_early:
            break      # not even the top slice has a cell clearing the margin: the lower ones will not
    if clear and cands:
        cands = _best_with_clearance(cands, grasp_index, centroid, Lc, dirs, clear)
    return [c[:5] for c in cands]


def _best_with_clearance(cands, grasp_index, centroid, Lc, dirs, clear, keep: int = _TOP_CANDIDATES) -> list:
    """The candidates (tolerance of the cage alone, sigma, pose, clearance, slice, march radius) with their
    tolerances re-marched with the finger clearance (:func:`_tolerance` with ``clear``), best cage tolerance first,
    until the next one's cage tolerance (an upper bound: the clearance only adds exits) cannot beat the
    ``keep``-th best found: the ``keep`` best by the re-marched tolerance are exactly those of marching every
    candidate. Returns the re-marched ones."""
    order = sorted(range(len(cands)), key=lambda q: -cands[q][0])
    done: list = []
    for q in order:
        tol_cage, sig, pose, clr, sl, r_max = cands[q]
        if len(done) >= keep and tol_cage < sorted((c[1][0] for c in done), reverse=True)[keep - 1]:
            break
        tol = _tolerance(sl, grasp_index, pose, centroid, Lc, dirs, r_max=r_max, **clear)
        done.append((q, (tol, sig, pose, clr, sl, r_max)))
    # in the candidates' own order (the caller's stable sort breaks ties of the tolerance as before)
    return [c for _, c in sorted(done, key=lambda t: t[0])]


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
    res = report_descender(report, contour).run(np.r_[pose, sig[-1]], {}, record=False)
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


def _fine_reach(sl, tol0: float) -> float:
    """Half-width (m) of the fine local box around a candidate whose coarse tolerance is ``tol0``, and the
    largest radius its fine march examines."""
    return 2.5 * tol0 + 6 * sl.steps[0]


def _fine_slice(report, grasp_index, sl, candidates, refine, descender=None):
    """The local slice at 1/refine of ``sl``'s grid step (twice its theta resolution) on the box covering every
    ``candidates`` (tol0, pose) within its reach (:func:`_fine_reach`). Its components met by a march only are
    examined (``cage_slice(..., defer=True)``: ``complete()`` it to keep it)."""
    h = sl.steps[0]
    lo = np.min([np.asarray(p[:2]) - _fine_reach(sl, t) for t, p in candidates], axis=0)
    hi = np.max([np.asarray(p[:2]) + _fine_reach(sl, t) for t, p in candidates], axis=0)
    return cage_slice(report, grasp_index, sl.sigma, xy_step=h / refine, theta_steps=len(sl.theta) * 2,
                      box=((lo[0], hi[0]), (lo[1], hi[1])), defer=True, descender=descender)


def naive_tolerance(report: CagingReport, grasp_index: int, *, char_length: float | None = None,
                    xy_step: float | None = None, refine: int = 4, descender: Descender | None = None,
                    tolerance_margin: float = 0.0005) -> float:
    """Tolerance (m, same metric, refinement and finger ``tolerance_margin`` as :func:`plan_target`'s) of the
    naive target: the grasp's own pose opened halfway to the top of its cage (:func:`cage_top`); NaN when the
    cage has no top below sigma_max. ``descender``: the slices' Descender (see :func:`cage_slice`)."""
    g = check_grasp(report, grasp_index)
    if not g.certified or g.death_sigma is None:
        return float("nan")
    Lc = characteristic_length(report.contour) if char_length is None else char_length
    sig = 0.5 * (g.sigma0 + g.death_sigma)
    # only marched (no in_cage): the components the marches meet are examined (see cage_slice's defer)
    if descender is None:
        descender = report_descender(report)
    sl = cage_slice(report, grasp_index, sig, xy_step=xy_step, descender=descender, defer=True)
    dirs = _directions()
    clear = {"gaps": descender.point_gaps, "min_clearance": float(tolerance_margin)}
    tol0 = _tolerance(sl, grasp_index, g.grasp.pose, tuple(report.contour.centroid), Lc, dirs,
                      r_max=report.contour.size / 2, **clear)
    # re-marched on a fine local slice around the pose, as the target's best candidates are
    fine = _fine_slice(report, grasp_index, sl, [(tol0, g.grasp.pose)], refine, descender)
    return _tolerance(sl, grasp_index, g.grasp.pose, tuple(report.contour.centroid), Lc, dirs,
                      r_max=_fine_reach(sl, tol0), fine=fine, **clear)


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
