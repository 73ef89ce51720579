"""The three-finger contact stratum F_123 and the critical points of sigma on it (paper, Sections 3.3, 4, 6).

F_123 is the set of gripper configurations with all three fingers on the contour. It is written in the
contact parameters ``(s_0, s_1, s_2)`` of fingers 0, 1, 2 (each periodic in ``[0, n)``, ``n`` = number of
spans) and is one-dimensional: closed loops, and arcs that end where the configuration ceases to exist
(sigma -> 0). Internally a point of F_123 is the state ``z = (x, y, theta, sigma, s_0, s_1, s_2)`` (m, m,
rad, m, curve parameters) solving the six equations ``fingers(x, y, theta, sigma) - r(s) = 0`` (object
frame); this works for any gripper and gives every point with its pose and opening.

Construction (Figure 3): for each sliced finger f and each grid value ``s_f = i + t/N`` (``N`` =
``samples_per_span``), all points of F_123 in the plane ``s_f = const`` are found (the PLIST), by asking
the gripper which method applies:

1. ``gripper.linear_third_finger(f, f+1) = (A, B)``: the third finger ``A r(s_f) + B r_j(u)`` is quadratic in
   u, so span k's implicit conic gives a quartic in u per span pair (j, k), pruned by bounding boxes (the
   image of span j's Bezier hull against span k's box) and by the Bernstein sign test, solved for all
   surviving pairs by a compiled real-root isolation (:func:`planner._stratum3_kernel.real_roots_unit`).
2. ``gripper.fixed_pair = (i, j, c)`` (parallel jaw, Section 6): the circle ``|x - r(s_i)| = c`` against every
   span (a quartic per span), then the perpendicular bisector of the pair against every span (a quadratic),
   thumb on the layout's side; slices of s_i and s_j only, linked in (s_i, s_j) squares.
3. otherwise: the third finger from ``gripper.third_finger`` on dense samples of each span, sign changes of
   span k's conic value, and a vectorised bracketing root finder (Illinois regula falsi).

Every root is polished by Newton on the six equations with ``s_f`` held at its grid value, so each PLIST
point has all three fingers on the curve to ~1e-15 m. The plane ``s_f = const`` and its neighbours cut the
periodic space into cubes of side 1/N; a point lies on the face shared by two cubes and, with the curve's
orientation (the generalised cross product of the six equation gradients, a smooth tangent field), it is the
exit of one cube and the entry of the other. A cube with one entry and one exit links them; any other cube
(the curve passes twice, turns back through one face, or may end at sigma = 0 inside it) is resolved by
tracing the curve from each entry (predictor-corrector continuation, steps rejected when the tangent turns
by more than ``_MAX_TURN`` of :mod:`planner.stratum3_equations` or the corrector moves far, so a trace
cannot jump to a nearby branch) until it meets a PLIST point: the next grid-plane crossing is the exit it
really reaches, and ending on a met point (not on a detected face crossing) keeps the chain whole when the
curve pokes out of the cube and back between two steps or a root was missed. Arcs are completed to their
ends (sigma -> 0): the states the last point's trace passed, and a trace backwards from the first point
(parallel jaw: an arc may move only in the thumb's unsliced parameter inside a square, where no PLIST point
lies). Roots that Newton pulls onto the trivial solution (sigma = 0, two fingers at one point, e.g. at a
kink of a perceived outline) are not configurations and are dropped (``_TRIVIAL_TOL``).

Choice of N = 8 (the default): a component of F_123 is missed only if it fits inside one open cube (for
the parallel jaw: square), i.e. moves less than 1/N in every sliced parameter. On the test shapes
(``planner.shapes``: pear, peanut, star, ellipse, rounded_l) every component spans at least 1.44 spans in
some parameter (equilateral gripper; 2.29 for ParallelJaw(c=0.03)), i.e. more than 11 cubes at N = 8.
N = 8 is also the smallest N at which every test shape, with both grippers, gives the same components and
critical points as N = 24 (N = 6 loses critical points of the parallel jaw on rounded_l, N = 4 on star),
and it keeps the 24-span equilateral case (stratum + critical points) near 50-70 ms of CPU.
Limitation: a minimum/maximum pair of sigma inside one cube whose sigma values differ by less than about
1e-6 m may be missed (a micro-wiggle; raise N to resolve it).

Fixed-pair chains: links longer than 1/N in the thumb's parameter (which is not sliced) are subdivided by
continuation, so consecutive points of every chain are within one cube in all three parameters.

Critical points (Section 4): extrema of sigma along each chain, bracketed by sign changes of d sigma/d l at
the chain points, refined with the curve parametrised by the parameter that is monotone over the
bracket (the other five unknowns by Newton) until d sigma / d(parameter) = 0, and classified with
:func:`planner.equilibrium.contact_multipliers`.

Modules (this one re-exports their public names): :mod:`planner.stratum3_equations` (the equations and
continuation), :mod:`planner.stratum3_plist` (the PLIST), :mod:`planner.stratum3_chains` (linking into chains,
:func:`three_finger_stratum`), :mod:`planner.stratum3_critical` (:func:`three_finger_critical_points`).
"""
from __future__ import annotations

from .stratum3_chains import three_finger_stratum
from .stratum3_critical import MULTIPLIER_TOL, three_finger_critical_points
from .stratum3_plist import DEFAULT_SAMPLES_PER_SPAN, three_finger_points

__all__ = [
    "three_finger_points",
    "three_finger_stratum",
    "three_finger_critical_points",
    "DEFAULT_SAMPLES_PER_SPAN",
    "MULTIPLIER_TOL",
]
