"""Offsetting a contour by a finger radius: the boundary of the Minkowski sum with a disc.

A finger of radius rho touching the object has its centre on the contour grown by rho; the planner
works with point fingers on that grown contour (see docs/formats.md). All lengths are metres in the
object frame.

Method: sample the contour densely, move every sample by rho along the outward normal, and drop every
raw offset point that lies closer than rho (1 - 1e-6) to the original curve: such points come from
swallowtails (where the contour is concave with curvature tighter than 1/rho) or from the two walls of
a slot narrower than 2 rho, and are not on the Minkowski boundary. The surviving runs meet at sharp
concave corners; the exact corner (the crossing of the two runs' last raw steps) is inserted and the
runs are chained into closed loops, of which the outer one is refit as a closed quadratic B-spline.

Corners: the fit pins each concave corner at a knot (two nearly coincident control points along the
corner's bisecting direction of travel, see :mod:`planner.fit`), so the curve passes through the
corner and turns there within about 1e-3 of a span (micrometres). The local error at a corner is
therefore only the error of the corner position (the crossing of two chords of the raw offset, of
order h^2 / (8 R) for sample spacing h and offset radius of curvature R): measured |distance - rho|
at the corners 0 (rounded_l, rho 12 mm), 2e-8 m (peanut, 30 mm), 1.3e-7 m (star, 10 mm), and the fit
passes through the corner to 1e-6 m (tests/planner/test_offset.py). The normal of the fitted curve
sweeps through the corner's normal cone within that micrometre-scale turn, where the curvature is
huge (~1e8 1/m): callers that need curvature should treat such a point as a corner.

Everywhere the fit stays within ``tol`` of the raw Minkowski boundary, and no point of it comes closer
than rho - tol to the object.

Enclosed voids of the Minkowski sum (a cavity whose mouth is narrower than 2 rho) are dropped with an
INFO log: the finger centre cannot reach them from outside, so only the outer boundary is returned.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .contour import Contour, ContourError, polygon_signed_area
from .fit import FitResult, fit_search

__all__ = ["offset_contour", "minkowski_boundary", "MinkowskiBoundary"]

log = logging.getLogger(__name__)

# Raw offset points closer than rho * (1 - _KEEP_REL) to the original curve are dropped.
_KEEP_REL = 1e-6
# Default sampling of the original contour: about this many samples in all, at least 24 per span, at
# most _SPACING apart along the offset (up to 4x as many samples).
_SAMPLES = 1000
_SPACING = 2e-4


@dataclass(frozen=True)
class MinkowskiBoundary:
    """Dense ordered points (k, 2) on the outer boundary of (object + disc of radius rho), CCW, metres.

    ``corner_index`` (c,): indices into ``points`` of the sharp concave corners where two offset runs
    meet; ``corner_direction`` (c, 2): unit bisector of the incoming and outgoing directions there."""

    points: np.ndarray
    corner_index: np.ndarray
    corner_direction: np.ndarray

    @property
    def corners(self) -> np.ndarray:
        """Corner positions (c, 2) in metres."""
        return self.points[self.corner_index]


def _check_contour(contour) -> None:
    if not isinstance(contour, Contour):
        raise TypeError(f"contour must be a planner.contour.Contour, got {type(contour).__name__}")


def minkowski_boundary(contour: Contour, rho: float, per_span: int | None = None) -> MinkowskiBoundary:
    """Raw (unfitted) outer boundary of the Minkowski sum of the object with a disc of radius rho (m).

    ``per_span``: samples per span of ``contour`` (default about 1000 samples in all, at least 24 per
    span). Raises ValueError for a rho that is not a positive finite length."""
    _check_contour(contour)
    if not (np.isfinite(rho) and rho > 0):
        raise ValueError(f"finger radius rho must be a positive finite length (m), got {rho!r}")
    c, _ = contour.oriented()
    if per_span is None:
        s = _offset_samples(c, rho)
        r = c.eval(s)
    else:
        s, r = c.sample(per_span)
    q = r + rho * c.normal(s)
    _, d = c.closest(q)
    keep = d >= rho * (1 - _KEEP_REL)
    none = np.zeros(0, dtype=int)
    if keep.all():
        return MinkowskiBoundary(q, none, np.zeros((0, 2)))
    if not keep.any():  # impossible for a valid contour: its extreme points always survive
        raise ValueError("offset removed every point: the contour is degenerate")

    # runs of kept points, in cyclic order
    m = q.shape[0]
    order = np.roll(np.arange(m), -int(np.argmax(keep & ~np.roll(keep, 1))))  # start at a run start
    k = keep[order]
    starts = np.nonzero(k & ~np.roll(k, 1))[0]
    ends = np.nonzero(k & ~np.roll(k, -1))[0]
    runs = [order[a:b + 1] for a, b in zip(starts, ends)]

    # each run ends where its branch crosses the start of another run: match ends to starts
    end_pts = np.array([q[run[-1]] for run in runs])
    start_pts = np.array([q[run[0]] for run in runs])
    _, succ = linear_sum_assignment(np.linalg.norm(end_pts[:, None, :] - start_pts[None, :, :], axis=-1))

    def corner(a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Crossing of run a's last raw step (into the dropped points) with run b's first raw step, and
        the bisector of the two directions."""
        p0, p1 = q[runs[a][-1]], q[(runs[a][-1] + 1) % m]
        q0, q1 = q[(runs[b][0] - 1) % m], q[runs[b][0]]
        u, v = p1 - p0, q1 - q0
        g = u / np.linalg.norm(u) + v / np.linalg.norm(v)
        g = g / np.linalg.norm(g)
        den = u[0] * v[1] - u[1] * v[0]
        w = q0 - p0
        if abs(den) > 1e-12 * np.linalg.norm(u) * np.linalg.norm(v):
            alpha = (w[0] * v[1] - w[1] * v[0]) / den
            beta = (w[0] * u[1] - w[1] * u[0]) / den
            if -0.5 <= alpha <= 1.5 and -0.5 <= beta <= 1.5:
                return p0 + alpha * u, g
        return 0.5 * (p0 + q1), g

    # chain the runs into closed loops: (points, corner indices, corner directions)
    loops = []
    seen = np.zeros(len(runs), dtype=bool)
    for r0 in range(len(runs)):
        if seen[r0]:
            continue
        pts, ci, cg, a, count = [], [], [], r0, 0
        while not seen[a]:
            seen[a] = True
            b = int(succ[a])
            x, g = corner(a, b)
            pts.extend([q[runs[a]], x[None, :]])
            count += len(runs[a]) + 1
            ci.append(count - 1)
            cg.append(g)
            a = b
        loops.append((np.concatenate(pts), np.array(ci, dtype=int), np.array(cg)))
    areas = [polygon_signed_area(p) for p, _, _ in loops]
    best = int(np.argmax(areas))
    if len(loops) > 1:
        log.info("offset by rho=%.4g m: dropped %d enclosed void(s) of the Minkowski sum", rho, len(loops) - 1)
    return MinkowskiBoundary(*loops[best])


def _offset_samples(c: Contour, rho: float) -> np.ndarray:
    """Curve parameters (m,) whose raw offset points are evenly spaced along the offset (the offset's
    arc length is ds + rho dtheta: a near-sharp convex corner, where the spline's parameter speed
    nearly vanishes, becomes an arc of radius rho that needs its own samples); about _SAMPLES points,
    at least 24 per span, at most _SPACING apart (up to four times as many points)."""
    fine = 64
    s = np.arange(c.n * fine) / fine
    q = c.eval(s) + rho * c.normal(s)
    step = np.linalg.norm(np.roll(q, -1, axis=0) - q, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(step)])
    m = int(min(max(_SAMPLES, 24 * c.n, cum[-1] / _SPACING), 4 * max(_SAMPLES, 24 * c.n)))
    u = np.arange(m) * cum[-1] / m
    return np.interp(u, cum, np.append(s, c.n))


#: tolerance factors tried in turn when no fit is both simple and within the tolerance (the bound the result's
#: ``tol`` then reports)
_RELAX_FACTORS = (1.5, 2.0, 3.0)


def offset_contour(contour: Contour, rho: float, tol: float = 1e-4, n_control: int | None = None, *,
                   input_error: float = 0.0, max_control: int | None = None,
                   full_output: bool = False) -> Contour | FitResult:
    """The contour grown by a finger of radius ``rho`` (m): the outer boundary of the Minkowski sum of the
    object with a disc of radius rho, refit as a closed quadratic B-spline (CCW, simple, validated).

    With ``n_control`` None the number of control points is searched upward from the input's n plus two per
    concave corner (x1.3 steps, at most ``max_control``, default max(96, 2 n + 4 corners)) until every raw
    boundary point is within the tolerance of the fit, no point of the fit comes closer than rho - tolerance to
    the object and the object lies inside it; sharp concave corners are pinned (see the module docstring). The
    tolerance is ``max(tol, input_error / 2)``: ``input_error`` (m) is how well ``contour`` itself is known
    (e.g. the max error of its own fit to measured points), a bound the offset need not beat.

    If no fit meets the tolerance, the best simple, non-penetrating fit among those nearest the tolerance is
    returned and its error logged (WARNING). If none is both simple and within rho - tolerance of the object (a
    slot barely wider than 2 rho pinches the grown boundary), the search is repeated with the tolerance 1.5, 2
    and 3 times larger (WARNING; the FitResult's ``tol`` is the bound used; the fits are computed once for all
    attempts), and only at the last one are smaller fits far outside the tolerance tried before ContourError.

    ``full_output`` returns the :class:`planner.fit.FitResult` (achieved ``max_error``, ``tol``) instead of the
    Contour. rho == 0 returns ``contour`` unchanged (a FitResult with zero error with ``full_output``); rho < 0
    or a non-positive tol raise ValueError."""
    _check_contour(contour)
    if not np.isfinite(rho) or rho < 0:
        raise ValueError(f"finger radius rho must be a finite length >= 0 (m), got {rho!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive finite length (m), got {tol!r}")
    if not (np.isfinite(input_error) and input_error >= 0):
        raise ValueError(f"input_error must be a finite length >= 0 (m), got {input_error!r}")
    if rho == 0:
        return FitResult(contour, 0.0, 0.0, tol, 0.0, True) if full_output else contour
    c, _ = contour.oriented()
    mb = minkowski_boundary(c, rho)
    tol_eff = max(float(tol), 0.5 * float(input_error))
    _, inner = c.sample(16)

    def grown_ok(fit: Contour) -> str | None:
        _, d = c.closest(fit.sample(32)[1])
        if d.min() < rho - tol_eff:
            return f"the fit comes {rho - d.min():.3g} m closer to the object than rho"
        if not fit.contains(inner).all():
            return "the object is not inside the fit"
        return None

    if max_control is None:
        max_control = max(96, 2 * c.n + 4 * mb.corner_index.size)
    tols = [tol_eff * f for f in (1.0,) + _RELAX_FACTORS]
    memo: dict = {}     # the fits and the fold checks do not depend on the tolerance: computed once for all attempts
    for i, tol_eff in enumerate(tols):       # grown_ok reads tol_eff: the bound of this attempt
        try:
            res = fit_search(mb.points, n_control=n_control, tol=tol_eff, max_control=max_control, accept=grown_ok,
                             corners=(mb.corner_index, mb.corner_direction), relax=True, memo=memo,
                             last_resort=i == len(tols) - 1,
                             start_n=None if n_control is not None else c.n + 2 * mb.corner_index.size)
            break
        except ContourError as exc:
            # no fit both simple and within rho - tol of the object: a slightly looser bound often has one (a
            # slot barely wider than 2 rho pinches the grown boundary, and the tight bound leaves no room)
            if n_control is not None or i == len(tols) - 1:
                raise
            log.warning("offset by rho=%.4g m: no simple fit within %.3g m (%s); trying %.3g m", rho, tol_eff,
                        str(exc).splitlines()[0], tols[i + 1])
    if not res.met:
        log.warning("offset by rho=%.4g m: tolerance %.3g m not met, best fit %.3g m with %d control points",
                    rho, tol_eff, res.max_error, res.n)
    log.info("offset by rho=%.4g m: %d concave corner(s), %d control points, max error %.3g m", rho,
             mb.corner_index.size, res.n, res.max_error)
    return res if full_output else res.contour
