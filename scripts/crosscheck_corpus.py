#!/usr/bin/env python
"""Cross-check the analytic planner against the brute-force reference on real outlines (issue 10).

For every outline (point-finger ``*.contour.json``, grown by ``--finger-radius`` first) this runs
``planner.analyze`` and ``planner.bruteforce.brute_force_cages`` and matches every persistent brute-force
cage whose depth is clearly above its grid error with an analytic grasp (birth vs sigma_0 and pose) and its
puncture (death vs sigma_1, or vs a later merge of the grasp's group when the reference absorbed the
shallow grasps in between: the escape when it says ``merged_with outside``; or when its finer grid resolved
the cage into a group whose merges it followed, ``CageEvent.group_death_sigma``). It also checks the physical
bound (no escape above D / sqrt 3 for the equilateral gripper, D for the two-finger one, D the grown
outline's diameter) and lists deep analytic cages the reference does not see.

    python scripts/crosscheck_corpus.py data/corpus --gripper equilateral --json out.json
    python scripts/crosscheck_corpus.py a.contour.json b.contour.json --finger-radius 0 --grid fine

Tolerance. The reference's own grid error (``CageEvent.birth_error`` / ``death_error``, see
``planner.bruteforce_grid.error_function``; the reference is used as it is, nothing patched):

    err(sigma) = G (xy_step / sqrt 2 + R(sigma) theta_step / 2 + pixel / sqrt 2) + sub-step term

(G = 1 / slowest finger opening rate: 1 equilateral, 2 two-finger; R the largest finger distance from the
palm centre; the sub-step term at most half a sigma step at sharp corners), on the grid each estimate comes
from. The grid is chosen per cage: births on the 4x local refinement (then polished, see
``planner.bruteforce_refine.polish_birth``), deaths on the ``--death-factor`` (default 4) re-sweep of the whole
cage, and every cage whose birth + death error exceeds ``1 / --depth-factor`` (default 1/4) of its depth is
refined again on local grids 8x and 16x finer (``brute_force_cages(relative_error=...)``); an outline with a cage
still unresolved then is run again on a raster twice as fine (ESCALATED_RASTER) with a death re-sweep budget of
ESCALATED_MAX_CELLS cells, and that run is the reference. The tolerance of a match is that error plus 0.05 mm
for the analysis.

Every persistent brute-force cage is reported with a status: ``matched``; a disagreement (``no-grasp``,
``death-early``, ``death-off``, ``death-missed``, ``death-unexplained``, ``reference-above-bound``);
``reference-not-a-birth`` for a cage no grasp matches whose birth the analysis disproves (:func:`birth_certificate`:
a checked closing path from just above the reference's birth configuration to below its birth; how well the grid
places the death of such a record does not matter); ``reference-late-death`` for a cage whose matched grasp has a
checked escape path (:func:`escape_certificate`) below the reference's death minus its error, and
``escape-overstated`` (a disagreement: the analysis' error) when such a path escapes below the analysis' own
escape (see :func:`certify_death`, which also tightens the death of a cage whose grid error is too large a part
of its depth to [reference death - error, the path's largest opening]); or
``unresolved`` when even the finest local grid leaves its error above 1 / depth-factor of its depth (its
match against the analysis is still recorded in ``match_status``, at the error reached). A cage is
``checked`` when it is resolved and did not reach the box edge.

Output: a table per outline on stdout, progress (tqdm) on stderr, everything (with every brute-force cage,
its match and every grasp) in ``--json``. Deterministic (sorted inputs, no randomness).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from planner.analysis import analyze, prepare_contour  # noqa: E402
from planner.bruteforce import GridSpec, brute_force_cages  # noqa: E402
from planner.io import load_contour, load_gripper  # noqa: E402

log = logging.getLogger("crosscheck_corpus")

GRIPPER_FILES = {name: ROOT / "data" / "grippers" / f"{name}.gripper.json"
                 for name in ("equilateral", "two-finger", "parallel-jaw")}
ANALYTIC_TOL = 5e-5       # m: allowance for the analytic planner's own numerical error
GRID_SCALES = {"default": 1.0, "fine": 0.75, "coarse": 1.25}  # xy and sigma steps relative to GridSpec.auto
REFINE_FACTOR = 4
MAX_FACTOR = 16           # finest local grid (x the default one) the per-cage refinement may use
BOUND_TOL = 1e-6          # m: slack on the physical bound
ESCALATED_RASTER = 32     # raster factor of the second reference run for an outline with unresolved cages
ESCALATED_MAX_CELLS = 1e9  # its cell budget for a death re-sweep


# ---------------------------------------------------------------------------------------------- inputs
def outline_files(args_paths) -> list[Path]:
    out = []
    for p in map(Path, args_paths):
        if p.is_dir():
            out += sorted(p.glob("*.contour.json"))
        else:
            out.append(p)
    return sorted(dict.fromkeys(out), key=lambda q: (q.name, str(q)))


def load_gripper_named(name: str):
    return load_gripper(GRIPPER_FILES[name])


def grown_contour(path: Path, finger_radius: float):
    c = prepare_contour(load_contour(path))
    if finger_radius > 0:
        from planner.offset import offset_contour
        c = prepare_contour(offset_contour(c, finger_radius))
    return c


def diameter(contour) -> float:
    """Largest distance between two points of the contour (m), from a dense sample's convex hull."""
    from scipy.spatial import ConvexHull
    _, p = contour.sample(64)
    p = np.asarray(p, float)
    h = p[ConvexHull(p).vertices]
    d = np.linalg.norm(h[:, None, :] - h[None, :, :], axis=-1)
    return float(d.max())


def physical_bound(gripper, D: float):
    """Largest escape opening a grasp can have (m), or None when no simple bound is known (parallel jaw)."""
    if gripper.type_name == "equilateral":
        return D / math.sqrt(3)   # fingers sqrt(3) sigma apart
    if gripper.type_name == "two-finger":
        return D                  # fingers sigma apart
    return None


# ---------------------------------------------------------------------------------------------- matching
def _radius(gripper, sigma: float) -> float:
    return float(np.max(np.linalg.norm(gripper.fingers(np.zeros(3), sigma), axis=-1)))


def pose_distance(gripper, p, q, sigma: float) -> float:
    """|dx, dy| + R(sigma) |dtheta| with theta compared modulo the symmetry period (m)."""
    P = gripper.symmetry_period
    dth = (q[2] - p[2] + P / 2) % P - P / 2
    return math.hypot(q[0] - p[0], q[1] - p[1]) + _radius(gripper, sigma) * abs(dth)


def in_component(bf, pose, sigma: float, label: int) -> bool:
    s = bf.spec
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dt in (-1, 0, 1):
                q = (pose[0] + dx * s.xy_step, pose[1] + dy * s.xy_step, pose[2] + dt * s.theta_step)
                if bf.component_at(q, sigma) == label:
                    return True
    return False


def group_of(report, g) -> list:
    """The grasps whose component joins the outside at the same critical point as ``g``'s."""
    if g.escape is None:
        return [h for h in report.grasps if h.escape is None]
    return [h for h in report.grasps if h.escape is not None and (
        h.escape is g.escape or abs(h.escape.sigma - g.escape.sigma) < 1e-9)]


def merge_chain(report, g, sigma_top: float) -> list[tuple[float, str]]:
    """The openings at which ``g``'s component merges, as far as the report tells: its puncture, the
    punctures of the other grasps of its group above it (merges inside the group) and every merge of its
    own component between its puncture and its escape (the report's merge events, ``report.merges``: also
    a merge of two parts of the group that is no grasp's puncture, e.g. random-745's grasp 0 joining grasps
    6 and 7 at 35.32 mm after each had merged with another), its escape."""
    out = []
    if g.sigma1 is not None:
        out.append((g.sigma1, "puncture"))
    esc = g.escape_sigma
    lo = g.sigma1 if g.sigma1 is not None else -np.inf
    hi = esc if esc is not None else np.inf
    events = getattr(report, "merges", None)
    if events:
        k = next(i for i, h in enumerate(report.grasps) if h is g)
        parent: dict = {}

        def root(x):
            while parent.setdefault(x, x) != x:
                x = parent[x]
            return x

        for s, a, b in events:
            ra, rb = root(a), root(b)
            if ra == rb:
                continue
            if root(k) in (ra, rb) and lo + 1e-12 < s < hi - 1e-12:
                out.append((s, "group-merge"))
            parent[ra] = rb
    for h in group_of(report, g):
        if h is not g and h.sigma1 is not None and lo + 1e-12 < h.sigma1 < hi - 1e-12:
            out.append((h.sigma1, "group-merge"))
    if esc is not None and (g.sigma1 is None or esc > g.sigma1 + 1e-12):
        out.append((esc, "escape"))
    return sorted(set(out))


def match_outline(report, bf, gripper, depth_factor: float, bound=None) -> dict:
    spec = bf.spec
    grasps = list(report.grasps)
    thr = 2 * spec.sigma_step  # the reference's persistence threshold (min_persistence 2 steps)
    pose_tol = lambda s: 3 * (spec.xy_step + _radius(gripper, s) * spec.theta_step)  # noqa: E731
    top = spec.sigma_top
    cages, used = [], set()
    for e in bf.events:
        tb, td = e.birth_error, e.death_error
        end = e.death_sigma if e.death_sigma is not None else top
        depth = end - e.birth_sigma
        rec = dict(birth_sigma=e.birth_sigma, birth_pose=list(e.birth_pose), death_sigma=e.death_sigma,
                   merged_with=e.merged_with, birth_refined=e.refined, death_refined=e.death_refined,
                   birth_polished=bool(getattr(e, "polished", False)), boundary_death=e.boundary_death,
                   group_death_sigma=getattr(e, "group_death_sigma", None),
                   birth_tol=tb, death_tol=td, depth=depth,
                   error_fraction=(tb + td) / depth if depth > 0 else math.inf)
        rec["resolved"] = bool(depth > 0 and tb + td <= depth / depth_factor + 1e-12)
        rec["checked"] = rec["resolved"] and not e.boundary_death
        cages.append(rec)
        if bound is not None and e.birth_sigma > bound + tb:
            # no cage can exist above the physical bound: the reference is wrong there (reported, checked)
            rec.update(status="reference-above-bound", checked=not e.boundary_death, grasp=None)
            continue
        _match_cage(rec, e, report, bf, gripper, grasps, used, thr, pose_tol, top)
        if rec["status"] == "reference-not-a-birth":
            # the birth is disproved by a checked closing path (which depends on the birth's error only): how
            # well the grid places the death of a cage that is not one does not matter
            rec.update(resolved=True, checked=not e.boundary_death)
        certify_death(rec, e, report, depth_factor)
        if not rec["resolved"]:
            rec["match_status"] = rec["status"]
            rec["status"] = "unresolved"
    # deep analytic cages the reference does not report
    missing = []
    for k, g in enumerate(grasps):
        if k in used:
            continue
        d = (g.sigma1 if g.sigma1 is not None else gripper.sigma_max) - g.sigma0
        e = bf.error_at(g.sigma0)
        if d > max(3 * 2 * e, thr + 2 * e) and g.sigma0 < top:
            missing.append(dict(grasp=k, sigma0=g.sigma0, sigma1=g.sigma1, escape=g.escape_sigma, depth=d,
                                pose=list(g.grasp.pose)))
    return dict(cages=cages, analytic_only=missing)


#: a certificate path's configurations are re-checked at this many points per segment between them
CERT_SAMPLES = 21
#: m: the deepest finger penetration a certificate path may show (the curve's own evaluation noise)
CERT_PENETRATION = 1e-9
#: m: the exact gap a repaired certificate vertex is pushed to (see :func:`_repair_path`)
CERT_TARGET = 1e-9
#: halvings a repaired segment may take (its chord's penetration shrinks 4x with each)
CERT_DEPTH = 12
#: m: the exact gap a repaired escape-path configuration is pushed to (the fingers' chords between repaired points
#: bend by up to about this much where a finger rounds a sharp concave spot)
CERT_ESCAPE_TARGET = 1e-7
#: the clearances tried in turn (m)
CERT_ESCAPE_TARGETS = (1e-7, 1e-6, 1e-5)
#: m: the largest finger motion between two re-checked points of an escape certificate's path
CERT_STEP = 1e-5
#: weight of sigma against the pose when an escape path's configuration is repaired (see :func:`_project_free`)
CERT_LIFT = 0.3


def _exact_gaps(contour, gripper, Q: np.ndarray) -> np.ndarray:
    """Exact signed distance (m, positive outside) of every finger at each configuration (m, 4): (m, K)."""
    Q = np.atleast_2d(np.asarray(Q, float))
    F = np.asarray(gripper.fingers(Q[:, :3], Q[:, 3]), float).reshape(len(Q), -1, 2)
    return contour.signed_distance(F.reshape(-1, 2))[0].reshape(len(Q), -1)


def _segment_worst(contour, gripper, a: np.ndarray, b: np.ndarray) -> float:
    t = np.linspace(0.0, 1.0, CERT_SAMPLES)[:, None]
    return float(_exact_gaps(contour, gripper, a + t * (b - a)).min())


def _project_free(contour, gripper, q: np.ndarray, iters: int = 30, lift: float = 0.0,
                  target: float | None = None) -> np.ndarray | None:
    """q moved in (x, y, theta) at its own sigma until every finger's exact gap is >= CERT_TARGET (Gauss-Newton,
    least-norm steps; the gap's gradient is the outward normal at the closest point). Every finger within
    ``band`` (m) of the curve has a row: those below the target are pushed to twice it, the others keep their
    gap (to first order), so that a finger touching the curve is not pushed in while another is pushed out.
    None when that does not converge."""
    q_start = q
    if target is None:
        target = CERT_TARGET if lift <= 0 else CERT_ESCAPE_TARGET
    q = np.asarray(q, float).copy()
    L = float(contour.size)
    h = 1e-7
    band = 1e-6
    for _ in range(iters):
        F = np.asarray(gripper.fingers(q[:3], q[3]), float).reshape(-1, 2)
        sd, s = contour.signed_distance(F)
        if not (sd < target).any():
            return q
        low = sd < band
        n = np.asarray(contour.normal(np.asarray(s)[low]), float).reshape(-1, 2)
        scales = np.array([1.0, 1.0, 1.0 / L, lift])[: 4 if lift > 0 else 3]  # theta by the contour size
        J = np.empty((int(low.sum()), len(scales)))
        for j, scale in enumerate(scales):
            e = np.zeros(4)
            e[j] = h * scale
            dF = (np.asarray(gripper.fingers(q[:3] + e[:3], q[3] + e[3]), float).reshape(-1, 2)
                  - np.asarray(gripper.fingers(q[:3] - e[:3], q[3] - e[3]), float).reshape(-1, 2)) / (2 * h)
            J[:, j] = np.einsum("kc,kc->k", n, dF[low])
        step = np.linalg.lstsq(J, np.maximum(2 * target - sd[low], 0.0), rcond=None)[0]
        q[: len(scales)] += step * scales
    F = np.asarray(gripper.fingers(q[:3], q[3]), float).reshape(-1, 2)
    if float(contour.signed_distance(F)[0].min()) >= target:
        return q
    if lift > 0 and iters > 0:
        # Gauss-Newton can cycle where a finger sits at the apex of a sharp concave spot (its closest point jumps
        # between the two sides): open the gripper a little first, then project from there
        q0 = np.asarray(q_start, float)
        for rise in (1e-8, 1e-7, 1e-6, 1e-5):
            p = _project_free(contour, gripper, q0 + np.array([0.0, 0.0, 0.0, rise]), iters, lift=0.0,
                              target=target)
            if p is not None:
                return p
    return None


def _refine_segment(contour, gripper, a: np.ndarray, b: np.ndarray, depth: int, lift: float = 0.0,
                    target: float | None = None) -> list | None:
    """Configurations after ``a`` up to ``b`` (both free) whose straight segments pass the re-check: midpoints
    (sigma the mean of its ends, so a monotone path stays monotone; with ``lift`` > 0, an escape path's, sigma
    may rise and the re-check is the dense one of :func:`_segment_worst_gaps`) projected onto free space where
    a segment does not."""
    if lift > 0:
        worst = float(_segment_worst_gaps(contour, gripper, np.array([a, b]))[0])
    else:
        worst = _segment_worst(contour, gripper, a, b)
    if worst >= -CERT_PENETRATION:
        return [b]
    if depth <= 0:
        return None
    m = _project_free(contour, gripper, 0.5 * (a + b), lift=lift, target=target)
    if m is None:
        return None
    left = _refine_segment(contour, gripper, a, m, depth - 1, lift, target)
    right = None if left is None else _refine_segment(contour, gripper, m, b, depth - 1, lift, target)
    return None if right is None else left + right


def _repair_path(contour, gripper, P: np.ndarray, sigma_end: float) -> np.ndarray | None:
    """A descent path whose re-check fails, made into one that passes, or None. The descent treats a sharp
    concave spot of the curve (radius of curvature below 3e-4 L) as the wedge of its two tangent lines, so in a
    narrow one its fingers go up to microns inside the exact curve (random-466, two-finger: 1.6 and 2.9 um at
    the grasp at 63.80 mm, both fingers in such notches). The path is cut at its first configuration below
    ``sigma_end`` (or, when that one cannot be freed, at a point of its last segment still below
    ``sigma_end``), every configuration is moved at its own sigma onto the exact free space
    (:func:`_project_free`), and segments that still cut into the curve are split (:func:`_refine_segment`)."""
    below = np.nonzero(P[:, 3] < sigma_end)[0]
    if not len(below) or below[0] == 0:
        return None
    k = int(below[0])
    out = [P[0]]
    for q in P[1:k]:
        p = _project_free(contour, gripper, q)
        if p is None:
            return None
        out.append(p)
    a, b = out[-1], P[k]
    t_cross = (a[3] - sigma_end) / (a[3] - b[3])   # where the last segment crosses sigma_end
    end = None
    for i in range(10):
        t = t_cross + (1.0 - t_cross) * 0.5 ** i
        end = _project_free(contour, gripper, a + t * (b - a))
        if end is not None and end[3] < sigma_end:
            break
        end = None
    if end is None:
        return None
    out.append(end)
    path = [out[0]]
    for u, v in zip(out[:-1], out[1:]):
        seg = _refine_segment(contour, gripper, u, v, CERT_DEPTH)
        if seg is None:
            return None
        path += seg
    return np.array(path)


def birth_certificate(contour, gripper, pose, sigma_b: float, tol: float, grasps,
                      polished: bool = False) -> dict | None:
    """Proof that no cage is born at (pose, sigma_b) within ``tol``: a closing path from (pose, sigma_b + tol)
    that is monotone in sigma, keeps every finger out of the object (exact signed distance at
    CERT_SAMPLES points of every straight segment between its configurations, at most CERT_PENETRATION
    inside) and ends below sigma_b - tol. The configuration at sigma_b + tol then lies in a component of
    that sublevel set that already holds a configuration at the lower end, so it was born below
    sigma_b - tol: the reference's birth is a grid artefact (a closing motion finer than its cells, e.g. a
    finger leaving the curve tangentially, or a pocket between narrow concave notches that the reference's
    error model, which assumes the fingers open along their contact normals, does not cover). The path
    comes from the planner's descent (planner.descent.Descender), repaired where it cuts into the exact curve
    (:func:`_repair_path`: the descent's wedges at sharp concave spots), and is judged only by the re-check.
    None when no such path is found (the start is not free, the descent does not get below sigma_b - tol,
    or the re-check fails and the repair does not mend it).

    ``polished``: the birth is the reference's polish (``planner.bruteforce_refine.polish_birth``), an exactly free
    configuration it joined to the cage's grid cell by a checked free path at openings up to the cell's. When the
    start above is inside the object (opening moves a finger into it, e.g. a parallel jaw's thumb), the path may
    start at that configuration itself: the cage's component then holds it, and with it the path's lower end."""
    from planner.descent import Descender

    q0 = np.r_[np.asarray(pose, float), float(sigma_b) + float(tol)]
    if float(contour.signed_distance(gripper.fingers(q0[:3], q0[3]))[0].min()) <= 0.0:
        q0 = np.r_[np.asarray(pose, float), float(sigma_b)]
        if not polished or float(contour.signed_distance(gripper.fingers(q0[:3], q0[3]))[0].min()) < -CERT_PENETRATION:
            return None
    res = Descender(contour, gripper, [g.grasp for g in grasps]).run(q0, record=True)
    P = np.asarray(res.path, float)
    if len(P) < 2 or P[-1, 3] >= sigma_b - tol or np.any(np.diff(P[:, 3]) > 0.0):
        return None
    t = np.linspace(0.0, 1.0, CERT_SAMPLES)
    Q = (P[:-1, None, :] + t[None, :, None] * (P[1:, None, :] - P[:-1, None, :])).reshape(-1, 4)
    worst = float(_exact_gaps(contour, gripper, Q).min())
    repaired = None
    if worst < -CERT_PENETRATION:
        R = _repair_path(contour, gripper, P, sigma_b - tol)
        if R is None or np.any(np.diff(R[:, 3]) > 0.0) or R[-1, 3] >= sigma_b - tol:
            return None
        Q = (R[:-1, None, :] + t[None, :, None] * (R[1:, None, :] - R[:-1, None, :])).reshape(-1, 4)
        repaired = dict(descent_worst_gap=worst, descent_steps=int(len(P) - 1), descent_end_sigma=float(P[-1, 3]))
        worst = float(_exact_gaps(contour, gripper, Q).min())
        if worst < -CERT_PENETRATION:
            return None
        P = R
    cert = dict(start_sigma=float(q0[3]), end_sigma=float(P[-1, 3]), end_status=res.status, end_label=int(res.label),
                steps=int(len(P) - 1), worst_gap=worst)
    if repaired is not None:
        cert["repaired"] = repaired
    return cert


def _segment_worst_gaps(contour, gripper, P: np.ndarray) -> np.ndarray:
    """Worst exact finger gap (m) on each straight segment of the path ``P`` (m, 4): sampled so that no finger
    moves more than CERT_STEP between samples (at least CERT_SAMPLES a segment, both ends included)."""
    F = np.asarray(gripper.fingers(P[:, :3], P[:, 3]), float)          # (m, K, 2)
    move = np.linalg.norm(np.diff(F, axis=0), axis=-1).max(axis=1)      # (m - 1,): largest finger chord
    # theta moves a finger on an arc: its sagitta is below the chord for the small steps of a path
    n = np.clip(np.ceil(move / CERT_STEP).astype(np.int64), CERT_SAMPLES - 1, 20000) + 1
    seg = np.repeat(np.arange(len(P) - 1), n)
    t = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    t = t / np.repeat(n - 1, n)
    Q = P[seg] + t[:, None] * (P[seg + 1] - P[seg])
    worst = np.full(len(P) - 1, np.inf)
    np.minimum.at(worst, seg, _exact_gaps(contour, gripper, Q).min(axis=1))
    return worst


def _checked_path(contour, gripper, P: np.ndarray) -> tuple[np.ndarray | None, float]:
    """``P`` (m, 4) made into a path whose straight segments pass the exact re-check (:func:`_segment_worst_gaps`,
    at most CERT_PENETRATION inside): a vertex inside the object moved onto free space, sigma included
    (:func:`_project_free` with CERT_LIFT), a segment that still cuts into the curve split
    (:func:`_refine_segment`) and re-checked. Returns (path, worst gap) or (None, worst gap of ``P``).
    Monotonicity is not asked for (an escape path rises)."""
    per_seg = _segment_worst_gaps(contour, gripper, P)
    worst0 = float(per_seg.min())
    if worst0 >= -CERT_PENETRATION:
        return P, worst0
    vert = _exact_gaps(contour, gripper, P).min(axis=1)
    for target in CERT_ESCAPE_TARGETS:   # a wider clearance where the chords between repaired points still dip
        R = _repaired(contour, gripper, P, per_seg, vert, target)
        if R is None:
            continue
        worst = float(_segment_worst_gaps(contour, gripper, R).min())
        if worst >= -CERT_PENETRATION:
            return R, worst
    return None, worst0


def _repaired(contour, gripper, P, per_seg, vert, target) -> np.ndarray | None:
    """One repair of :func:`_checked_path` at clearance ``target`` (m), or None."""
    Q = P.copy()
    # the vertices inside the object, and those touching it at the end of a segment that dips in (a straight
    # approach to a finger resting in a notch's tip dips in however it is split): moved out to the clearance
    bad = per_seg < -CERT_PENETRATION
    near = np.zeros(len(P), bool)
    near[:-1] |= bad
    near[1:] |= bad
    for i in np.nonzero((vert < -CERT_PENETRATION) | (near & (vert < target)))[0]:
        q = _project_free(contour, gripper, P[i], lift=CERT_LIFT, target=target)
        if q is None:
            return None
        Q[i] = q
    moved = np.any(Q != P, axis=1)
    out = [Q[0]]
    for i in range(len(Q) - 1):
        if per_seg[i] >= -CERT_PENETRATION and not moved[i] and not moved[i + 1]:
            out.append(Q[i + 1])
            continue
        piece = _refine_segment(contour, gripper, Q[i], Q[i + 1], CERT_DEPTH, CERT_LIFT, target)
        if piece is None:
            return None
        out += piece
    return np.array(out)


def escape_certificate(report, k: int, sigma_top: float, targets=None) -> dict | None:
    """Proof that grasp ``k``'s component of the sublevel set {sigma <= U} holds the outside, U the largest
    opening along a path from the grasp to a freely closed gripper: an upper bound of the grasp's escape,
    independent of the analysis' claims. The path is assembled from the planner's own motions, but judged only
    by the exact re-check (:func:`_checked_path`): for each index-1 critical point of the report up to
    ``sigma_top`` (m), in increasing sigma, the closing descents from its two side starts
    (``planner.topology.side_starts``) join the two components they reach, until grasp k's holds the outside;
    the path runs from the grasp's configuration up each joining descent (reversed) through its critical point
    and down the other side, grasp to grasp, to the descent that closes the gripper without touching (sigma below
    the descender's ``sigma_out``, far below every grasp). ``targets``: grasp indices instead of the outside (a
    path to one of them: an upper bound of the opening at which k's component merges with theirs).
    Configurations are taken modulo the gripper's symmetry (theta + its period is the same set of finger
    positions). None when no such path passes the re-check."""
    from planner.descent import OUTSIDE, UNKNOWN, Descender
    from planner.families import is_flat, walk_family
    from planner.topology import side_starts

    contour, gripper = report.contour, report.gripper
    grasps = list(report.grasps)
    index1 = [c for c in report.critical_points if c.index == 1]
    aliases = [(m, i) for i, g in enumerate(grasps) for m in getattr(g, "members", ())]
    desc = Descender(contour, gripper, [g.grasp for g in grasps], others=index1, aliases=aliases)
    period = float(gripper.symmetry_period)
    parent: dict = {}

    def root(x):
        while parent.setdefault(x, x) != x:
            x = parent[x]
        return x

    goal = {OUTSIDE} if targets is None else set(int(t) for t in targets)

    def reached() -> bool:
        return any(root(k) == root(t) for t in goal)

    def grasp_q(i: int) -> np.ndarray:
        gp = grasps[i].grasp
        return np.r_[np.asarray(gp.pose, float), float(gp.sigma)][None, :]

    def aligned(piece: np.ndarray, end: np.ndarray) -> np.ndarray:
        """``piece`` shifted in theta by whole symmetry periods to start nearest ``end``."""
        piece = piece.copy()
        piece[:, 2] += round((end[2] - piece[0, 2]) / period) * period
        return piece

    adj: dict = {}
    cps = sorted((c for c in index1 if c.sigma <= sigma_top + 1e-12), key=lambda c: c.sigma)
    # the joins of a continuous family's members (planner.families: at their common opening, no critical point
    # of their own): the straight segment between the two grasps, or the walk along the family to where it
    # leaves it, used only when the path passes the re-check
    # a probe join (planner.topology.probe_joins: grasp a's configuration, a straight rise to the probe point,
    # a closing descent from there to b) is recorded as a "probe" puncture or escape of the probed grasp
    probes: dict = {}   # opening -> the probe points recorded there (on any grasp the union punctured)
    for g in grasps:
        for c in (g.puncture, g.escape):
            if c is not None and c.kind == "probe" and all(c is not o for o in probes.get(float(c.sigma), ())):
                probes.setdefault(float(c.sigma), []).append(c)

    def probe_of(s_m: float, a: int):
        """The probe point of grasp a's probe join at s_m: the one nearest a's configuration (it lies within
        about 4e-3 L of it, see planner.topology.probe_joins)."""
        qa = np.asarray(grasps[a].grasp.pose, float)
        best, dist = None, np.inf
        for c in probes.get(s_m, ()):
            d = np.asarray(c.pose, float) - qa
            d[2] = (d[2] + 0.5 * period) % period - 0.5 * period
            n = float(np.hypot(d[0], d[1]) + contour.size * abs(d[2]))
            if n < dist:
                best, dist = c, n
        return best if dist < 0.05 * contour.size else None
    joins = []
    for s_m, a, b in getattr(report, "merges", ()):
        if s_m > sigma_top + 1e-12 or a < 0:
            continue
        pc = probe_of(float(s_m), a)
        if pc is not None:
            joins.append((float(s_m), 2, (a, b, pc)))
        else:
            joins.append((float(s_m), 1, (a, b)))
    # (a merge at a critical point's opening is tried after it: usually that point's descents made it already)
    events = sorted([(c.sigma, 0, c) for c in cps] + joins, key=lambda e: (e[0], e[1]))
    for _, kind, cp in events:
        if reached():
            break
        if kind == 2:
            a, b, pc = cp
            if root(a) == root(b):
                continue
            q = np.r_[np.asarray(pc.pose, float), float(pc.sigma)]
            end = desc.run(q, record=True)
            if int(end.label) != int(b):
                continue
            pb = np.asarray(end.path, float)
            adj.setdefault(a, []).append((b, [q[None, :], pb]))
            adj.setdefault(b, []).append((a, [pb[::-1], q[None, :], grasp_q(a)]))
            parent[root(a)] = root(b)
            continue
        if kind == 1:
            a, b = (int(v) for v in cp)
            if root(a) == root(b):
                continue
            pieces = None
            if b >= 0:
                qa, qb = grasp_q(a), grasp_q(b)
                seg = np.vstack([qa, aligned(qb, qa[0])])
                if float(_segment_worst_gaps(contour, gripper, seg).min()) >= -CERT_PENETRATION:
                    pieces = [seg[1:]]
            if pieces is None:
                # a walk along a's family at its opening (planner.families.walk_family), then the closing descent
                # from where it leaves the family; the path is judged by the re-check only
                flat = is_flat(gripper, contour, grasps[a].grasp)
                for link in (walk_family(desc, grasps[a].grasp, record=True) if flat else ()):
                    if int(link.label) != b:
                        continue
                    walk = np.array(link.path, float).reshape(-1, 4)
                    q = np.asarray(link.q, float)
                    end = desc.run(q, record=True) if b == OUTSIDE or \
                        abs(float(q[3]) - float(grasps[b].grasp.sigma)) > 1e-9 else None
                    tail = [np.asarray(end.path, float)] if end is not None and int(end.label) == b else []
                    if end is not None and not tail:
                        continue
                    pieces = [walk, q[None, :], *tail]
                    break
            if pieces is None:
                continue
            back = [p[::-1] for p in reversed(pieces)] + [grasp_q(a)]
            adj.setdefault(a, []).append((b, pieces))
            adj.setdefault(b, []).append((a, back))
            parent[root(a)] = root(b)
            continue
        sides = side_starts(contour, gripper, cp, list(report.chains))
        if len(sides) != 2:
            continue
        ends = [desc.run(q0, record=True) for q0, _ in sides]
        a, b = (int(e.label) for e in ends)
        if UNKNOWN in (a, b) or root(a) == root(b):
            continue
        q_cp = np.r_[np.asarray(cp.pose, float), float(cp.sigma)]
        pa, pb = np.asarray(ends[0].path, float), np.asarray(ends[1].path, float)
        adj.setdefault(a, []).append((b, [pa[::-1], q_cp[None, :], pb]))
        adj.setdefault(b, []).append((a, [pb[::-1], q_cp[None, :], pa]))
        parent[root(a)] = root(b)
    if not reached():
        log.info("escape certificate of grasp %d: the descents from %d index-1 points up to %.6f m do not join it "
                 "to its target", k, len(cps), sigma_top)
        return None
    prev, queue = {k: None}, [k]          # breadth-first: the chain of joins from the grasp to the goal
    while queue and not goal.intersection(prev):
        u = queue.pop(0)
        if u == OUTSIDE:
            continue                    # two closings outside are not joined by any path built here
        for v, pieces in adj.get(u, ()):
            if v not in prev:
                prev[v] = (u, pieces)
                queue.append(v)
    hops, v = [], next(t for t in goal if t in prev)
    last = v
    while prev[v] is not None:
        u, pieces = prev[v]
        hops.append((u, pieces))
        v = u
    hops.reverse()
    if last != OUTSIDE:
        hops.append((last, []))         # end at the target grasp's own configuration

    path = [grasp_q(k)]
    for u, pieces in hops:
        for piece in ([grasp_q(u)] if u != k else []) + pieces:
            path.append(aligned(piece, path[-1][-1]))   # the copy of the piece nearest the path
    P = np.vstack(path)
    keep = np.r_[True, np.any(np.abs(np.diff(P, axis=0)) > 0.0, axis=1)]
    P = P[keep]
    R, worst = _checked_path(contour, gripper, P)
    if R is None:
        log.info("escape certificate of grasp %d: the path does not pass the re-check (worst gap %.3g m)", k, worst)
        return None
    return dict(max_sigma=float(R[:, 3].max()), end_sigma=float(R[-1, 3]), hops=len(hops), vertices=int(len(R)),
                worst_gap=worst, repaired=R is not P)


def merge_partners(report, k: int, sigma: float) -> set | None:
    """The grasps (or {OUTSIDE}) of the component that grasp k's component merges with at opening ``sigma`` (m),
    from the report's merge events; None when no merge of k's component happens there."""
    from planner.descent import OUTSIDE

    parent: dict = {}

    def root(x):
        while parent.setdefault(x, x) != x:
            x = parent[x]
        return x

    for s_m, a, b in getattr(report, "merges", ()):
        ra, rb = root(a), root(b)
        if ra == rb:
            continue
        if abs(s_m - sigma) < 1e-12 and root(k) in (ra, rb):
            other = rb if root(k) == ra else ra
            members = {x for x in [OUTSIDE, *range(len(report.grasps))] if root(x) == other}
            return {OUTSIDE} if OUTSIDE in members else members
        parent[ra] = rb
    return None


def certify_death(rec: dict, e, report, depth_factor: float) -> None:
    """Tighten or overturn the reference's death of a matched cage by an exact escape path
    (:func:`escape_certificate`) of its grasp at the grasp's escape (a cage that dies into the outside), or by a
    checked path to a grasp of the component the analysis' matched merge joins it with (one that dies into
    another bounded component, :func:`merge_partners`): the path's largest opening U is an upper bound of the
    true death, the reference's death minus its error the lower one. Applied only where
    it decides something: a cage whose grid error is too large a part of its depth (the death is then known
    within [reference death - error, min(reference death + error, U)]: its death and one-sided error become
    that interval's top and width, as the reference's own birth polish does for births), or a ``death-off``
    whose escape lies below the reference's lower bound (status ``reference-late-death`` when U is below it:
    the reference's grid missed a passage, typically a finger sliding through a narrow concave notch, which
    its error model, fingers opening along their normals, does not cover). Writes into ``rec``."""
    if e.death_sigma is None or rec.get("grasp") is None or e.boundary_death:
        return
    targets = None
    if e.merged_with == "outside":
        esc = rec.get("escape")
    elif rec["status"] == "matched" and rec.get("death_diff") is not None:
        # a death into another bounded component: the merge of the chain the reference's death matched
        esc = e.death_sigma - rec["death_diff"]
        targets = merge_partners(report, rec["grasp"], esc)
        if targets is None:
            return
    else:
        return
    lo = e.death_sigma - e.death_error
    late = rec["status"] == "death-off" and esc is not None and esc < lo - ANALYTIC_TOL
    if esc is None or not (late or rec["status"] == "matched" and not rec["resolved"]):
        return
    cert = escape_certificate(report, rec["grasp"], esc, targets)
    if cert is None:
        return
    if targets is not None:
        cert["targets"] = sorted(int(t) for t in targets)
    rec["escape_certificate"] = cert
    U = cert["max_sigma"]
    if U < esc - ANALYTIC_TOL:
        rec.update(status="escape-overstated")  # a checked path escapes below the analysis' escape: its error
        return
    if late and U < lo - ANALYTIC_TOL:
        depth = U - e.birth_sigma
        resolved = bool(depth > 0 and e.birth_error <= depth / depth_factor + 1e-12)
        rec.update(status="reference-late-death", resolved=resolved, checked=resolved)
        return
    hi = min(e.death_sigma + e.death_error, U)
    if late or hi < lo or abs(esc - hi) > (hi - lo) + ANALYTIC_TOL:
        return
    depth = hi - e.birth_sigma
    rec.update(reference_death_sigma=e.death_sigma, reference_death_tol=e.death_error, death_sigma=hi,
               death_tol=hi - lo, depth=depth, death_certified=True,
               error_fraction=(e.birth_error + hi - lo) / depth if depth > 0 else math.inf)
    rec["resolved"] = bool(depth > 0 and e.birth_error + (hi - lo) <= depth / depth_factor + 1e-12)
    rec["checked"] = rec["resolved"]


def _match_cage(rec: dict, e, report, bf, gripper, grasps, used: set, thr: float, pose_tol, top: float) -> None:
    """Match one brute-force cage ``e`` with a grasp and its death with the grasp's merge chain; writes
    ``status`` (and the matched grasp and the differences) into ``rec``."""
    tb, td = e.birth_error, e.death_error
    cands = []
    for k, g in enumerate(grasps):
        if abs(g.sigma0 - e.birth_sigma) > tb + ANALYTIC_TOL:
            continue
        pd = pose_distance(gripper, e.birth_pose, g.grasp.pose, g.sigma0)
        if pd <= pose_tol(g.sigma0) or in_component(bf, g.grasp.pose, g.sigma0 + 2 * tb, e.label):
            cands.append((abs(g.sigma0 - e.birth_sigma), pd, k))
    if not cands:
        near = min(grasps, key=lambda g: abs(g.sigma0 - e.birth_sigma), default=None)
        rec.update(status="no-grasp", grasp=None,
                   nearest_sigma0=None if near is None else near.sigma0,
                   nearest_pose=None if near is None else list(near.grasp.pose))
        cert = birth_certificate(report.contour, gripper, e.birth_pose, e.birth_sigma, tb, grasps,
                                 polished=bool(getattr(e, "polished", False)))
        if cert is not None:
            rec.update(status="reference-not-a-birth", certificate=cert)
        return
    _, pd, k = min(cands)
    g = grasps[k]
    used.add(k)
    rec.update(grasp=k, grasp_sigma0=g.sigma0, grasp_pose=list(g.grasp.pose), pose_distance=pd,
               sigma1=g.sigma1, escape=g.escape_sigma, birth_diff=g.sigma0 - e.birth_sigma,
               puncture_kind=None if g.puncture is None else g.puncture.kind,
               certified=bool(getattr(g, "certified", True)))
    err = td + ANALYTIC_TOL
    chain = merge_chain(report, g, top)
    rec["chain"] = [[s, why] for s, why in chain]
    status, via = None, None
    if e.death_sigma is None:
        if not chain or chain[0][0] >= top - err:
            status, via = "matched", "none"
        else:
            status = "death-missed"  # the reference never sees it die; the analysis says it does
    else:
        hits = [(abs(e.death_sigma - s), s, why) for s, why in chain if abs(e.death_sigma - s) <= err]
        if not chain and e.death_sigma >= top - err:
            status, via = "matched", "top"
        elif hits:
            _, s, why = min(hits)
            # a later merge than the puncture is the reference's death only when every grasp the component
            # swallowed before it is too shallow for the reference (absorbed, not persistent)
            ok = why == "puncture"
            if not ok and getattr(e, "group_death_sigma", None) is not None:
                # the reference's finer grid resolved the cage into a group and followed its merges: its death
                # is the group's merge with the outside (the escape) or with the partner's component (a merge
                # of the grasp's group), whatever the depths of the grasps merged before it
                want = [h for h in hits if h[2] == ("escape" if e.merged_with == "outside" else "group-merge")]
                if want:
                    _, s, why = min(want)
                    ok = True
            if not ok:
                shallow = [h for h in group_of(report, g) if h is not g and h.sigma1 is not None
                           and h.sigma0 >= g.sigma0 - tb and (h.sigma1 - h.sigma0) < thr + 2 * err
                           and h.sigma1 < s - 1e-12]
                ok = bool(shallow) or why == "escape" and e.merged_with == "outside"
            if ok:
                status, via = "matched", why
                rec["death_diff"] = e.death_sigma - s
            else:
                status = "death-unexplained"
        else:
            status = "death-early" if (not chain or e.death_sigma < chain[0][0]) else "death-off"
        if status != "matched":
            near = min(chain, key=lambda c: abs(c[0] - e.death_sigma), default=None)
            rec["death_diff"] = None if near is None else e.death_sigma - near[0]
    rec.update(status=status, death_via=via)
    if status != "matched" and e.death_sigma is None and chain:
        rec["death_diff"] = chain[0][0] - top


def grasp_dict(g) -> dict:
    return dict(sigma0=g.sigma0, sigma1=g.sigma1, escape=g.escape_sigma, pose=list(g.grasp.pose),
                fingers=list(g.grasp.fingers), contacts=list(g.grasp.contacts), kind=g.grasp.kind,
                puncture_kind=None if g.puncture is None else g.puncture.kind,
                puncture_pose=None if g.puncture is None else list(g.puncture.pose),
                certified=bool(getattr(g, "certified", True)), family_size=g.family_size,
                found_by_descent=bool(getattr(g, "found_by_descent", False)))


def bound_violations(report, gripper, D: float) -> list[dict]:
    b = physical_bound(gripper, D)
    if b is None:
        return []
    out = []
    for k, g in enumerate(report.grasps):
        esc = g.escape_sigma
        if esc is not None and esc > b + BOUND_TOL:
            out.append(dict(grasp=k, sigma0=g.sigma0, escape=esc, bound=b, why="escape above the bound"))
        elif esc is None and gripper.sigma_max > b + BOUND_TOL and getattr(g, "certified", True):
            out.append(dict(grasp=k, sigma0=g.sigma0, escape=None, bound=b,
                            why="no escape below sigma_max but certified"))
    return out


# ---------------------------------------------------------------------------------------------- one outline
def crosscheck(path: Path, gname: str, finger_radius: float, grid: str, depth_factor: float = 4.0,
               death_factor: int = 4, death_max_cells: float = 2e8, bruteforce: bool = True) -> dict:
    out = dict(outline=path.name, path=str(path), gripper=gname, finger_radius=finger_radius, grid=grid)
    gripper = load_gripper_named(gname)
    try:
        contour = grown_contour(path, finger_radius)
    except Exception as exc:  # the offset is being hardened elsewhere: note it and go on
        out.update(status="offset-error", error=f"{type(exc).__name__}: {exc}")
        return out
    out["spans"] = contour.n
    D = diameter(contour)
    out["diameter"] = D
    out["bound"] = physical_bound(gripper, D)
    t0 = time.perf_counter()
    try:
        report = analyze(contour, gripper)
    except Exception as exc:
        out.update(status="analysis-error", error=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=4))
        return out
    out["t_analysis"] = time.perf_counter() - t0
    out["analysis_timings"] = report.timings_s
    out["degenerate"] = report.degenerate
    out["grasps"] = [grasp_dict(g) for g in report.grasps]
    out["bound_violations"] = bound_violations(report, gripper, D)
    if not bruteforce:
        out["status"] = "ok"
        return out
    base = GridSpec.auto(contour, gripper)
    sc = GRID_SCALES[grid]
    # the reference's lowest layer counts as the outside (GridSpec.auto: 0.1 L, too small to surround the part for a
    # gripper whose opening is its finger spacing); a parallel jaw's jaws keep their spacing c at any opening (sigma
    # is the thumb's distance), and its grasps can lie below that layer: then its reference starts at half the
    # lowest grasp's opening
    lowest = min((g.sigma0 for g in report.grasps), default=np.inf)
    bottom = None
    if gripper.type_name == "parallel-jaw" and lowest < base.sigma_min + 2 * base.sigma_step:
        bottom = 0.5 * lowest

    def reference(raster_factor: int, max_cells: float):
        """The brute-force reference at this grid (timings, grid and tolerances into ``out``) and its matching."""
        spec = GridSpec.auto(contour, gripper, xy_step=base.xy_step * sc, sigma_step=base.sigma_step * sc,
                             raster_factor=raster_factor, sigma_bottom=bottom)
        t0 = time.perf_counter()
        bf = brute_force_cages(contour, gripper, spec, refine_factor=REFINE_FACTOR, death_factor=death_factor,
                               death_max_cells=max_cells, relative_error=1.0 / depth_factor, max_factor=MAX_FACTOR)
        out["t_bruteforce"] = time.perf_counter() - t0
        out["bruteforce_timings"] = bf.timings_s
        out["grid_spec"] = dict(xy_step=spec.xy_step, theta_steps=spec.theta_steps, sigma_step=spec.sigma_step,
                                cells=spec.n_cells, refine_factor=REFINE_FACTOR, death_factor=death_factor,
                                max_factor=MAX_FACTOR, relative_error=1.0 / depth_factor,
                                persistence=2 * spec.sigma_step, sigma_top=spec.sigma_top,
                                raster_factor=raster_factor, death_max_cells=max_cells, sigma_bottom=spec.sigma_min)
        ev = bf.events
        out["tolerance_mm"] = dict(coarse=1e3 * bf.error_at(spec.sigma_top),
                                   birth=1e3 * max((e.birth_error for e in ev), default=0.0),
                                   death=1e3 * max((e.death_error for e in ev), default=0.0),
                                   analytic=1e3 * ANALYTIC_TOL)
        return match_outline(report, bf, gripper, depth_factor, out["bound"])

    matched = reference(base.raster_factor, death_max_cells)
    unresolved = [c for c in matched["cages"] if not c["resolved"]]
    if unresolved and death_max_cells < ESCALATED_MAX_CELLS:
        # the reference could not resolve every cage: once more on a finer raster (its pixel term is half the
        # fine grid's error at 16x) with a larger cell budget for the death re-sweeps; its answer replaces the
        # first one's (recorded in "first_pass")
        log.info("%s %s: %d unresolved cage(s); the reference again with raster factor %d and %.0e cells",
                 path.name, gname, len(unresolved), ESCALATED_RASTER, ESCALATED_MAX_CELLS)
        out["first_pass"] = dict(unresolved=[dict(birth_sigma=c["birth_sigma"], death_sigma=c["death_sigma"],
                                                  error_fraction=c["error_fraction"]) for c in unresolved],
                                 t_bruteforce=out["t_bruteforce"])
        matched = reference(ESCALATED_RASTER, ESCALATED_MAX_CELLS)
    out.update(matched)
    out["status"] = "ok"
    return out


def summary_row(r: dict) -> dict:
    cages = r.get("cages", [])
    chk = [c for c in cages if c["checked"]]
    bad = [c for c in chk if c["status"] not in ("matched", "reference-not-a-birth")]
    refuted = [c for c in chk if c["status"] == "reference-not-a-birth"]
    unres = [c for c in cages if not c["resolved"]]
    return dict(outline=r["outline"], gripper=r["gripper"], status=r["status"], spans=r.get("spans"),
                grasps=len(r.get("grasps", [])), bf=len(cages), checked=len(chk),
                matched=len(chk) - len(bad) - len(refuted), refuted=refuted, unmatched=bad, unresolved=unres,
                analytic_only=r.get("analytic_only", []),
                max_error_fraction=max((c["error_fraction"] for c in chk), default=None),
                violations=r.get("bound_violations", []), t_analysis=r.get("t_analysis"),
                t_bruteforce=r.get("t_bruteforce"))


def _mm(v):
    return "-" if v is None else f"{v * 1e3:.2f}"


def print_table(results: list[dict], file=sys.stdout) -> None:
    hdr = (f"{'outline':<24} {'gripper':<12} {'spans':>5} {'grasps':>6} {'bf':>3} {'chk':>3} {'match':>5} "
           f"{'unres':>5} {'viol':>4} {'an s':>6} {'bf s':>6}  err/depth  disagreements")
    print(hdr, file=file)
    for r in results:
        s = summary_row(r)
        if r["status"] != "ok":
            print(f"{s['outline']:<24} {s['gripper']:<12} {r['status']}: {r.get('error', '')[:90]}", file=file)
            continue

        def cage(c):
            return (f"[{c['status']}{'/' + c['match_status'] if c.get('match_status') else ''}] "
                    f"birth {_mm(c['birth_sigma'])}+-{_mm(c['birth_tol'])} death {_mm(c['death_sigma'])}"
                    f"+-{_mm(c['death_tol'])} "
                    + (f"vs s0 {_mm(c.get('grasp_sigma0'))} s1 {_mm(c.get('sigma1'))} esc {_mm(c.get('escape'))}"
                       if c.get("grasp") is not None else "no grasp"))

        um = "; ".join(cage(c) for c in s["unmatched"] + s["unresolved"])
        if s["refuted"]:
            um += ("; " if um else "") + "reference births disproved: " + ", ".join(
                f"{_mm(c['birth_sigma'])} (path to {_mm(c['certificate']['end_sigma'])})" for c in s["refuted"])
        if s["analytic_only"]:
            um += ("; " if um else "") + "analytic-only: " + ", ".join(
                f"s0 {_mm(a['sigma0'])} s1 {_mm(a['sigma1'])}" for a in s["analytic_only"])
        if s["violations"]:
            um += ("; " if um else "") + "bound: " + ", ".join(
                f"s0 {_mm(v['sigma0'])} esc {_mm(v['escape'])} > {_mm(v['bound'])}" for v in s["violations"])
        fr = s["max_error_fraction"]
        frs = "-" if fr is None else f"{100 * fr:.0f} %"
        print(f"{s['outline']:<24} {s['gripper']:<12} {s['spans']:>5} {s['grasps']:>6} {s['bf']:>3} "
              f"{s['checked']:>3} {s['matched']:>5} {len(s['unresolved']):>5} {len(s['violations']):>4} "
              f"{(s['t_analysis'] or 0):6.2f} {(s['t_bruteforce'] or 0):6.1f}  {frs:>9}  {um}", file=file)


def _json_default(o):
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", help="*.contour.json files or folders of them")
    ap.add_argument("--finger-radius", type=float, default=0.005, help="finger radius (m), default 0.005")
    ap.add_argument("--gripper", action="append", choices=sorted(GRIPPER_FILES),
                    help="gripper (repeatable; default equilateral)")
    ap.add_argument("--grid", choices=sorted(GRID_SCALES), default="default",
                    help="brute-force grid: GridSpec.auto steps times 1 (default), 0.75 (fine) or 1.25 (coarse)")
    ap.add_argument("--death-factor", type=int, default=4, help="brute-force death refinement factor")
    ap.add_argument("--depth-factor", type=float, default=4.0,
                    help="refine each cage until its depth >= this times (birth tol + death tol); a cage "
                         "that cannot be refined that far is reported unresolved")
    ap.add_argument("--no-bruteforce", action="store_true", help="only the analysis and the physical bound")
    ap.add_argument("--json", help="write all results to this file")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.ERROR, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    files = outline_files(args.paths)
    if not files:
        print("error: no *.contour.json outlines given", file=sys.stderr)
        return 2
    grippers = args.gripper or ["equilateral"]
    from tqdm import tqdm
    jobs = [(f, g) for g in grippers for f in files]
    results = []
    for f, g in tqdm(jobs, file=sys.stderr, desc="crosscheck", unit="outline"):
        results.append(crosscheck(f, g, args.finger_radius, args.grid, depth_factor=args.depth_factor,
                                  death_factor=args.death_factor, bruteforce=not args.no_bruteforce))
    print(f"finger radius {args.finger_radius * 1e3:.1f} mm, grid {args.grid}; tolerances are per cage "
          f"(max over the sweep shown), + {ANALYTIC_TOL * 1e3:.2f} mm analytic")
    print_table(results)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(args=vars(args), results=results), indent=1,
                                              default=_json_default) + "\n")
    bad = sum(len(summary_row(r)["unmatched"]) + len(summary_row(r)["unresolved"])
              + len(r.get("bound_violations", [])) for r in results)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
