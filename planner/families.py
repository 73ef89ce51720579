"""Continuous families of two-finger grasps: fingers sliding at constant sigma along parallel flat sides
(or concentric arcs). Such a "grasp" is a minimum of sigma that is not strict: along the family sigma does
not change, so its component of free space is the whole family, and wherever the family ends in a slope
(the end of a parallel strip) closing continues downwards, possibly to the outside.

:func:`walk_family` follows a family from one member in both directions, in contact coordinates
(s_i, s_j): it steps along the flat direction of the Hessian of sigma(s_i, s_j), re-centres on the valley
floor (a 1-D minimisation across it), and at every step runs the closing descent of :mod:`planner.descent`.
The walk reports where the family leads: a descent that goes lower than the family's sigma (an exit: to
the outside or to a lower grasp), a known grasp reached at the same sigma (the same family), or nothing
(the family rises at both ends: a bounded family, a genuine cage).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .descent import UNKNOWN, Descender
from .types import CriticalPoint

log = logging.getLogger(__name__)

__all__ = ["FamilyLink", "is_flat", "walk_family"]

#: relative size of the smallest Hessian eigenvalue below which a two-finger minimum is a family
FLAT_RTOL = 1e-3


@dataclass(frozen=True)
class FamilyLink:
    """What a family walk found: ``label`` (a grasp index, OUTSIDE, or UNKNOWN) reached at ``sigma`` (the
    family's opening, m) from configuration ``q`` (x, y, theta, sigma) of the family."""

    label: int
    sigma: float
    q: tuple
    path: tuple = ()    # with ``record``: the configurations of the walk from the grasp up to q (x, y, theta, sigma)


def _sigma_at(gripper, contour, i, j, si, sj):
    pose, sigma, valid = gripper.pose_from_pair(i, j, contour.eval(np.array(si % contour.n)),
                                                contour.eval(np.array(sj % contour.n)))
    return np.asarray(pose, float), float(sigma), bool(valid)


def _valley_offset(gripper, contour, i, j, s, perp, half):
    """The offset a in [-half, half] (spans) along ``perp`` that minimises sigma(s + a perp): two vectorised
    grid passes (41 points each) and a parabola through the best three."""
    lo, hi = -half, half
    best = 0.0
    for _ in range(3):
        a = np.linspace(lo, hi, 41)
        pts = s[None, :] + a[:, None] * perp[None, :]
        _, sig, valid = gripper.pose_from_pair(i, j, contour.eval(pts[:, 0] % contour.n),
                                               contour.eval(pts[:, 1] % contour.n))
        sig = np.where(valid, sig, np.inf)
        k = int(np.argmin(sig))
        best = float(a[k])
        if 0 < k < 40 and np.all(np.isfinite(sig[k - 1:k + 2])):
            y0, y1, y2 = sig[k - 1], sig[k], sig[k + 1]
            den = y0 - 2 * y1 + y2
            if den > 0:
                best = float(a[k] + 0.5 * (a[1] - a[0]) * (y0 - y2) / den)
        da = a[1] - a[0]
        lo, hi = best - 2 * da, best + 2 * da
    return best


def _hessian(gripper, contour, i, j, si, sj, h=1e-3, shift=(0.0, 0.0)):
    """Hessian of sigma(s_i, s_j) by central differences around (s_i, s_j) + shift (spans)."""
    f = lambda a, b: _sigma_at(gripper, contour, i, j, a, b)[1]  # noqa: E731
    si, sj = si + shift[0], sj + shift[1]
    f0 = f(si, sj)
    fxx = (f(si + h, sj) - 2 * f0 + f(si - h, sj)) / h ** 2
    fyy = (f(si, sj + h) - 2 * f0 + f(si, sj - h)) / h ** 2
    fxy = (f(si + h, sj + h) - f(si + h, sj - h) - f(si - h, sj + h) + f(si - h, sj - h)) / (4 * h * h)
    return np.array([[fxx, fxy], [fxy, fyy]])


def _flat_direction(gripper, contour, i, j, si, sj):
    """Unit flat direction (ds_i, ds_j) of sigma(s_i, s_j) at or right beside (s_i, s_j) (a member at the end
    of a family, e.g. on a knot where a straight stretch ends, is flat on one side only), or None."""
    for shift in ((0.0, 0.0), (2e-3, 2e-3), (-2e-3, -2e-3), (2e-3, -2e-3), (-2e-3, 2e-3)):
        H = _hessian(gripper, contour, i, j, si, sj, shift=shift)
        w, V = np.linalg.eigh(H)
        a = np.abs(w)
        if a.max() > 0 and a.min() < FLAT_RTOL * a.max():
            return V[:, int(np.argmin(a))]
    return None


def is_flat(gripper, contour, cp: CriticalPoint) -> bool:
    """True for a two-finger minimum whose Hessian of sigma(s_i, s_j) has a (numerically) zero eigenvalue."""
    if len(cp.fingers) != 2:
        return False
    if len(cp.hessian_eigs) == 2:
        # enumerated (planner.strata2): its contact-space Hessian is known, and its degeneracy flag covers
        # members at the end of a family, where the Hessian is flat on one side only
        w = np.abs(np.asarray(cp.hessian_eigs, float))
        return bool(cp.degenerate or (w.max() > 0 and w.min() < FLAT_RTOL * w.max()))
    (i, j), (si, sj) = cp.fingers, cp.contacts
    if gripper.third_index(i, j) is not None and (i, j) not in gripper.contact_pairs:
        i, j, si, sj = j, i, sj, si
    try:
        return _flat_direction(gripper, contour, i, j, si, sj) is not None
    except Exception:  # a pair the gripper cannot parametrise
        return False


def walk_family(desc: Descender, cp: CriticalPoint, step: float = 0.05, max_steps: int | None = None,
                record: bool = False, memo: dict | None = None) -> list[FamilyLink]:
    """Follow the family of two-finger grasp ``cp`` both ways (see the module docstring). ``step``: contact
    parameter advance per step (spans). Returns the links found (at most one per direction); with ``record``
    each holds the walk's configurations (``FamilyLink.path``).

    ``memo``: a dict kept by the caller across walks of the same grasp on the same contour and gripper (the
    rounds of the topological check): the walk's geometry (valley steps, configurations, the third finger's
    gap) does not depend on the known grasps, so it is computed once and replayed; the closing descents and
    the grasp matches, which do, are run every time."""
    contour, gripper, L = desc.c, desc.g, desc.L
    (i, j), (si0, sj0) = cp.fingers, cp.contacts
    if (i, j) not in gripper.contact_pairs:
        i, j, si0, sj0 = j, i, sj0, si0
    sig_f = float(cp.sigma)
    eps = 1e-6 * L
    key = (id(cp), float(step))
    kept = memo.get(key) if memo is not None else None
    if kept is None or kept[0] is not cp:
        kept = (cp, _flat_direction(gripper, contour, i, j, si0, sj0), {+1.0: [], -1.0: []})
        if memo is not None:
            memo[key] = kept
    _, v0, geometry = kept
    if v0 is None:
        return []
    max_steps = max_steps or int(4 * contour.n / step)
    k = gripper.third_index(i, j)
    links = []
    for sign in (+1.0, -1.0):
        s = np.array([si0, sj0], float)
        v = sign * v0
        link = None
        walked: list = []
        steps = geometry[sign]
        for step_no in range(max_steps):
            if step_no < len(steps):
                nxt, pose, sigma, valid, blocked = steps[step_no]
            else:
                cand = s + step * v
                perp = np.array([-v[1], v[0]])
                nxt = cand + _valley_offset(gripper, contour, i, j, cand, perp, 2 * step) * perp
                pose, sigma, valid = _sigma_at(gripper, contour, i, j, *nxt)
                blocked = False
                if valid and not sigma > sig_f + eps and k is not None:
                    gaps, _ = desc.signed_gaps(np.r_[pose, sigma])
                    blocked = bool(gaps[k] < -1e-9 * L)
                steps.append((nxt, pose, sigma, valid, blocked))
            if not valid or sigma > sig_f + eps:
                break                      # the family rises here: it ends
            q = np.r_[pose, sigma]
            if record:
                walked.append(tuple(float(x) for x in q))
            if blocked:
                break                      # the third finger is blocked by the object
            # the closing descent from here (every few steps, and wherever the valley floor has dropped):
            # lower than the family means the family ends in a slope there
            if sigma < sig_f - eps or step_no % 4 == 3:
                r = desc.run(q, record=False)
                if r.sigma < sig_f - eps and r.label != UNKNOWN:
                    link = FamilyLink(int(r.label), sig_f, tuple(q), tuple(walked))
                    break
            m = desc._match(q, tol=1e-3)
            if m != UNKNOWN and abs(desc.grasps[m].sigma - sig_f) < eps and desc.grasps[m] is not cp:
                link = FamilyLink(int(m), sig_f, tuple(q), tuple(walked))
                break
            d = nxt - s
            v = d / np.linalg.norm(d) if np.linalg.norm(d) > 0 else v
            s = nxt
        if link is not None:
            links.append(link)
    return links
