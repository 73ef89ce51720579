"""The complete caging analysis of a contour for a one-parameter gripper.

Pipeline (paper, Sections 3-5): two-finger strata critical points (double normals) ->
three-finger contact stratum F_123 and its extrema -> classification (Morse index on the stratum,
frictionless equilibrium test, false critical points pruned) -> relabelled copies merged ->
topological check (puncture of each immobilizing grasp).
"""
from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import replace

import numpy as np

from .contour import Contour
from .descent import warm_up
from .grippers import Gripper
from .strata2 import two_finger_critical_points
from .stratum3 import three_finger_critical_points, three_finger_stratum
from .topology import assign_punctures, is_top
from .types import CagingReport, CriticalPoint, Grasp

log = logging.getLogger(__name__)

__all__ = ["analyze", "PlannerError", "prepare_contour"]


class PlannerError(ValueError):
    """The analysis cannot give a meaningful answer for this input (e.g. the object is too large)."""


def prepare_contour(contour: Contour) -> Contour:
    """Validate a contour and return it counter-clockwise (a clockwise one is reversed with a warning)."""
    contour.validate()
    oriented, flipped = contour.oriented()
    if flipped:
        log.warning("contour is clockwise: reversed to counter-clockwise (the planner expects counter-clockwise control points)")
    return oriented


def _dedupe(gripper: Gripper, cps: list[CriticalPoint], L: float) -> list[CriticalPoint]:
    """Merge critical points that are relabelled copies of one physical configuration (same canonical
    pose and sigma within 1e-7 L, same kind and index), keeping one representative with theta in
    [0, symmetry_period). A minimum and a saddle that close are two critical points, not copies: a grasp and
    the saddle that punctures it at once (e.g. a finger at a fit's pinned corner, where the curve turns concave
    and then convex within microns; tests/planner/test_twin_critical_points.py)."""
    out: list[CriticalPoint] = []
    if not cps:
        return out
    srt = sorted(cps, key=lambda c: c.sigma)
    poses, mappings = gripper.canonical_relabel_batch([cp.pose for cp in srt])   # canonical_relabel per row
    sig = np.array([cp.sigma for cp in srt], dtype=float)
    keys_all = np.empty((len(srt), 4))          # np.r_[pose[:2], L * pose[2], sigma] per row
    keys_all[:, :2] = poses[:, :2]
    keys_all[:, 2] = L * poses[:, 2]
    keys_all[:, 3] = sig
    keys: list[np.ndarray] = []
    win = 1e-7 * L
    for r, cp in enumerate(srt):
        key = keys_all[r]
        # candidates: same kind, sigma within the tolerance (out is sorted by sigma: check the tail only)
        dup = False
        for k_, o in zip(reversed(keys), reversed(out)):
            if cp.sigma - o.sigma > win:
                break
            if o.kind == cp.kind and o.index == cp.index and _close(key, k_, L):
                dup = True
                break
        if dup:
            continue
        mapping = mappings[r]
        new_labels = [mapping[f] for f in cp.fingers]
        order = sorted(range(len(new_labels)), key=new_labels.__getitem__)   # distinct labels: np.argsort's order
        pick = lambda seq: tuple(seq[k] for k in order)  # noqa: E731
        out.append(CriticalPoint(
            kind=cp.kind, fingers=pick(new_labels), contacts=pick(cp.contacts),
            pose=tuple(poses[r].tolist()), sigma=cp.sigma, index=cp.index,
            multipliers=pick(cp.multipliers), is_equilibrium=cp.is_equilibrium,
            hessian_eigs=cp.hessian_eigs,
            descent_directions=tuple(pick(d) for d in cp.descent_directions),
            degenerate=cp.degenerate, chain=cp.chain, chain_position=cp.chain_position))
        keys.append(key)
    return out


def _close(a: np.ndarray, b: np.ndarray, L: float) -> bool:
    """Keys (x, y, L theta, sigma) within 1e-7 L (theta periodic). Decided in Python floats unless the distance
    is within 0.1 % of the tolerance, where the numpy norm decides (the exact test this replaced)."""
    x0, y0, t0, s0 = a.tolist()
    x1, y1, t1, s1 = b.tolist()
    dth = abs(((t0 - t1) / L + math.pi) % (2 * math.pi) - math.pi) * L
    d2 = (x0 - x1) ** 2 + (y0 - y1) ** 2 + dth * dth + (s0 - s1) ** 2
    tol = 1e-7 * L
    if d2 < (0.999 * tol) ** 2:
        return True
    if d2 > (1.001 * tol) ** 2:
        return False
    dth = abs(((a[2] - b[2]) / L + np.pi) % (2 * np.pi) - np.pi) * L
    return float(np.linalg.norm([a[0] - b[0], a[1] - b[1], dth, a[3] - b[3]])) < tol


def _critical_points(contour: Contour, gripper: Gripper, samples_per_span: int, timings: dict):
    t0 = time.perf_counter()
    two = two_finger_critical_points(contour, gripper)
    timings["two_finger_strata"] = time.perf_counter() - t0
    chains = []
    three: list[CriticalPoint] = []
    if gripper.n_fingers == 3:
        t0 = time.perf_counter()
        chains = three_finger_stratum(contour, gripper, samples_per_span=samples_per_span)
        timings["three_finger_stratum"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        three = three_finger_critical_points(contour, gripper, chains)
        timings["three_finger_critical_points"] = time.perf_counter() - t0
    return two, three, chains


def analyze(contour: Contour, gripper: Gripper, *, samples_per_span: int = 8,
            check_size: bool = True) -> CagingReport:
    """Immobilizing grasps of ``contour`` (point-finger contour, metres, CCW) for ``gripper`` and the
    puncture of each grasp's maximal caging set. Returns a :class:`CagingReport`; raises
    :class:`PlannerError` when the object is too large for the gripper's sigma_max."""
    t_start = time.perf_counter()
    timings: dict = {"kernel_load": warm_up()}   # numba: compiled once per machine, loaded once per process
    contour = prepare_contour(contour)
    L = contour.size
    two, three, chains = _critical_points(contour, gripper, samples_per_span, timings)

    t0 = time.perf_counter()
    cps = _dedupe(gripper, [c for c in two + three if c.sigma <= gripper.sigma_max], L)
    grasp_cps = [c for c in cps if c.role == "grasp"]
    candidates = [c for c in cps if c.role == "puncture"]
    timings["classification"] = time.perf_counter() - t0
    if not grasp_cps and check_size:
        _raise_if_too_large(contour, gripper, samples_per_span)

    t0 = time.perf_counter()
    bound = gripper.caging_bound(contour.diameter)
    # the tops of bounded components only explain "no escape found below the physical bound" (see
    # _uncertified_reason): none are sought when sigma_max does not reach the bound (or there is none)
    reaches = gripper.sigma_max > bound + 1e-9 * L
    tops = [c for c in cps if is_top(c) and c.sigma < bound] if reaches else []
    topo = assign_punctures(contour, gripper, grasp_cps, candidates, chains, tops=tops)
    timings["topological_check"] = time.perf_counter() - t0

    grasps = []
    for k, (g, p, e) in enumerate(zip(topo.grasps, topo.punctures, topo.escapes)):
        why = _uncertified_reason(topo.uncertain[k], e, gripper, bound, contour.diameter, L,
                                  topo.tops[k] if k < len(topo.tops) else ())
        if why:
            log.debug("grasp at sigma %.6f m is not certified: %s", g.sigma, why)
        grasps.append(Grasp(g, p, copies=gripper.copies, escape=e, death_sigma=topo.deaths[k],
                            certified=why is None, uncertified_reason=why, found_by_descent=topo.found_by_descent[k]))
    grasps, merges, _ = _fold_families(grasps, topo, L)
    n_unc = sum(not g.certified for g in grasps)
    if n_unc:   # one line per analysis; the reasons are in the report (and at DEBUG above)
        log.warning("%d of %d grasp(s) are uncertified (a closing descent they rest on ended without an answer, "
                    "or the answer breaks the physical bound): see the report's uncertified_reason", n_unc,
                    len(grasps))
    degenerate = any(rec["kind"] == "family" for rec in topo.records) or any(
        c.degenerate for c in cps if c.role in ("grasp", "puncture"))
    if degenerate:
        log.warning("shape is degenerate for this gripper: continuous families of critical points")
    timings["total"] = time.perf_counter() - t_start - timings["kernel_load"]
    return CagingReport(gripper=gripper, contour=contour, grasps=tuple(grasps), critical_points=tuple(cps),
                        chains=tuple(chains), degenerate=degenerate, timings_s=timings, merges=tuple(merges),
                        caging_bound=bound)


def _uncertified_reason(uncertain, escape, gripper: Gripper, bound: float, diameter: float, L: float,
                        tops=()) -> str | None:
    """Why a grasp's answer cannot be certified, or None: a descent it rests on ended without an answer, or
    the answer breaks the physical bound (an escape above the opening at which at most one finger can touch,
    or none found although sigma_max lies above that opening). ``tops``: the openings of the local maxima of
    sigma over free space that closing descents join to the grasp's component (named in the reason: the bound
    assumes the component reaches it, which a bounded component does not)."""
    if uncertain:
        return uncertain
    if escape is None and gripper.sigma_max > bound + 1e-9 * L:
        why = (f"no escape found below the physical bound {bound * 1e3:.2f} mm (the outline's diameter is "
               f"{diameter * 1e3:.2f} mm: above that opening at most one finger touches it), "
               f"though sigma_max is {gripper.sigma_max * 1e3:.1f} mm")
        if tops:
            why += (f"; its component reaches local maxima of sigma over free space at "
                    f"{', '.join(f'{t * 1e3:.3f}' for t in tops)} mm (two or three touching fingers that all "
                    f"pull: the gripper cannot open further there), so it may be a bounded component of free space (the fingers "
                    f"interlocked with the object) that has no escape at any opening; not proven")
        return why
    if escape is not None and escape.sigma > bound + 1e-7 * L:
        return (f"escape at {escape.sigma * 1e3:.3f} mm lies above the physical bound {bound * 1e3:.3f} mm")
    return None


def _fold_families(grasps: list[Grasp], topo, L: float):
    """Fold the members of a continuous family of grasps into the family's eldest member, which then carries
    ``family_size``: a grasp whose component joins an older grasp's within 1e-6 L of its own sigma_0 (joined
    at constant sigma by the topological check, fingers sliding along parallel flat sides or an arc, or
    separated only by numerical ripples of the spline). The merge events are remapped to the kept indices.
    Returns (grasps, merges, any_family)."""
    n = len(grasps)
    parent = list(range(n))
    for k in range(n):
        a = topo.absorbed_by[k] if k < len(topo.absorbed_by) else None
        if (topo.deaths[k] is not None and isinstance(a, int) and a >= 0
                and topo.deaths[k] - grasps[k].sigma0 < 1e-6 * L):
            parent[k] = a

    def root(k):
        while parent[k] != k:
            k = parent[k]
        return k

    roots = sorted({root(k) for k in range(n)})
    new_index = {r: i for i, r in enumerate(roots)}
    sizes = {r: 0 for r in roots}
    members: dict[int, list] = {r: list(grasps[r].members) for r in roots}
    for k in range(n):
        sizes[root(k)] += grasps[k].family_size
        if root(k) != k:
            members[root(k)] += [grasps[k].grasp, *grasps[k].members]
    kept = [replace(grasps[r], family_size=sizes[r], members=tuple(members[r])) for r in roots]

    def remap(x):
        return new_index[root(x)] if isinstance(x, int) and 0 <= x < n else x

    merges = []
    for s, a, b in topo.merges:
        a2, b2 = remap(a), remap(b)
        if a2 != b2:
            merges.append((s, a2, b2))
    return kept, merges, len(roots) < n


def _raise_if_too_large(contour: Contour, gripper: Gripper, samples_per_span: int) -> None:
    """No grasp below sigma_max: if grasps exist at a larger opening, the gripper is too small."""
    big = copy.copy(gripper)
    big.sigma_max = max(gripper.sigma_max * 4, 2 * contour.size)
    two, three, _ = _critical_points(contour, big, samples_per_span, {})
    need = [c.sigma for c in two + three if c.role == "grasp"]
    if need:
        raise PlannerError(
            f"object too large for the gripper: its smallest immobilizing grasp needs sigma = {min(need):.4f} m "
            f"but sigma_max = {gripper.sigma_max:.4f} m")
    # otherwise: the shape has no immobilizing grasp for this gripper at any opening (reported as empty)

