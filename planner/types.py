"""Value types of the caging analysis (small frozen dataclasses; units in the field docs).

Fingers are 0-based in code (``0, 1, 2``) and 1-based in files and reports. Poses are
``(x, y, theta)`` of the gripper in the object frame (m, m, rad); sigma is the opening (m);
contacts are curve parameters ``s`` in ``[0, n)`` of the contour.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CriticalPoint", "ContactChain", "Grasp", "CagingReport"]

TWO_FINGER = "two-finger"
THREE_FINGER = "three-finger"


@dataclass(frozen=True)
class CriticalPoint:
    """A critical point of sigma on a contact stratum of free space.

    kind: ``"two-finger"`` (on F_ij) or ``"three-finger"`` (on F_123).
    fingers: the touching fingers (0-based), aligned with ``contacts`` and ``multipliers``.
    contacts: curve parameter s of each touching finger's contact point.
    pose: gripper pose (x, y, theta) in the object frame (m, m, rad). sigma: opening (m).
    index: Morse index of sigma restricted to the stratum (two-finger: number of negative
        eigenvalues of the Hessian of sigma(s_i, s_j); three-finger: 0 for a minimum along F_123,
        1 for a maximum).
    multipliers: KKT multipliers mu_a of grad sigma = sum mu_a grad d_a (d_a = signed distance of
        finger a, positive outside): contact force magnitudes up to a common positive scale.
    is_equilibrium: every multiplier > 0: a frictionless equilibrium grasp. False: a false critical
        point (some finger would have to pull).
    hessian_eigs: eigenvalues of the stratum Hessian (two-finger: of sigma(s_i, s_j), in m per
        parameter^2; three-finger: the second derivative of sigma along the chain's slice parameter).
    descent_directions: unit directions in contact coordinates along which sigma decreases fastest
        (two-finger saddle: the eigenvector of the negative eigenvalue, (ds_i, ds_j); empty otherwise).
    degenerate: the Hessian is (numerically) singular: part of a continuous family.
    """

    kind: str
    fingers: tuple[int, ...]
    contacts: tuple[float, ...]
    pose: tuple[float, float, float]
    sigma: float
    index: int
    multipliers: tuple[float, ...]
    is_equilibrium: bool
    hessian_eigs: tuple[float, ...] = ()
    descent_directions: tuple[tuple[float, ...], ...] = ()
    degenerate: bool = False
    chain: int | None = None        # three-finger: index of the ContactChain it lies on
    chain_position: float | None = None  # three-finger: fractional index along that chain

    @property
    def role(self) -> str:
        """``"grasp"`` (immobilizing: index 0 and equilibrium), ``"puncture"`` (index-1 equilibrium),
        ``"false"`` (fails the equilibrium test) or ``"maximum"`` (two-finger index 2: ignored)."""
        if not self.is_equilibrium:
            return "false"
        if self.index == 0:
            return "grasp"
        if self.index == 1:
            return "puncture"
        return "maximum"

    def contacts_dict(self) -> dict[int, float]:
        return dict(zip(self.fingers, self.contacts))


@dataclass(frozen=True)
class ContactChain:
    """One connected component of the three-finger contact stratum F_123 (a closed loop or an arc).

    s: (m, 3) curve parameters of fingers 0, 1, 2 at successive points along the component.
    sigma: (m,) opening at those points (m). poses: (m, 3) gripper poses.
    closed: True for a closed loop, False for an arc (ends where the construction stops, e.g. at
        sigma = 0 or where the configuration ceases to exist).
    """

    s: np.ndarray
    sigma: np.ndarray
    poses: np.ndarray
    closed: bool


@dataclass(frozen=True)
class Grasp:
    """An immobilizing grasp and the puncture of its maximal caging set.

    grasp: the index-0 equilibrium critical point (sigma_0 = grasp.sigma).
    puncture: the index-1 critical point where the grasp's cage first joins another component of
        free space, or None when none lies below the gripper's sigma_max.
    copies: number of relabelled copies of this physical grasp in C-space (3 for the equilateral
        gripper, 2 for the two-finger gripper, 1 otherwise); only one representative is reported,
        with theta in [0, 2 pi / copies).
    family_size: on a degenerate shape (continuous families of critical points), how many found
        grasps of the same family (same sigma within tolerance) this entry stands for.
    escape: the critical point at which the component holding this grasp (after merging with other
        grasps' cages at their punctures) joins the outside; below it, closing from that component ends in
        one of its grasps (a "group cage"). None when it does not happen below sigma_max.
    death_sigma: opening (m) at which the component around this grasp first joins a component holding an
        OLDER grasp (smaller sigma_0) or the outside (the elder rule of persistence); below it the component
        holds only this grasp and younger ones (ripples of a perceived outline, the rest of a continuous
        family). None when it does not happen below sigma_max. ``persistence`` = death_sigma - sigma_0.
    certified: True when every descent the answer rests on ended at a known grasp or outside and the answer
        respects the physical bound (no escape above the opening at which at most one finger can touch the
        object). An uncertified grasp is never used for a target; ``uncertified_reason`` says why.
    found_by_descent: the grasp was found by a descent of the topological check (a minimum the
        enumeration of critical points missed), certified by its positive multipliers.
    members: the grasp critical points folded into this one (a continuous family's other members, or minima
        whose cage joins this grasp's within 1e-6 L of their own sigma_0: ripples of a perceived outline); a
        closing descent that stops at one of them ends in this grasp (planner.descent.report_descender).
    """

    grasp: CriticalPoint
    puncture: CriticalPoint | None
    copies: int = 1
    family_size: int = 1   # > 1 on degenerate shapes: grasps of one continuous family merged into this one
    escape: CriticalPoint | None = None
    death_sigma: float | None = None
    certified: bool = True
    uncertified_reason: str | None = None
    found_by_descent: bool = False
    members: tuple = ()

    @property
    def persistence(self) -> float:
        """death_sigma - sigma_0 (m): how deep this grasp's cage is before it joins an older grasp's component
        or the outside (inf when that does not happen below sigma_max)."""
        return float("inf") if self.death_sigma is None else self.death_sigma - self.sigma0

    @property
    def escape_sigma(self) -> float | None:
        """Opening (m) at which this grasp's component, with any grasps it merged with, joins the outside;
        None when that does not happen below sigma_max. Equals sigma1 when the puncture opens to the outside."""
        return None if self.escape is None else self.escape.sigma

    @property
    def sigma0(self) -> float:
        return self.grasp.sigma

    @property
    def sigma1(self) -> float | None:
        return None if self.puncture is None else self.puncture.sigma

    @property
    def cage_depth(self) -> float:
        """sigma_1 - sigma_0 (m); 0 when there is no puncture below sigma_max."""
        return 0.0 if self.puncture is None else self.puncture.sigma - self.grasp.sigma


@dataclass(frozen=True)
class CagingReport:
    """Result of :func:`planner.analyze`: grasps with their punctures, every critical point found,
    the F_123 chains, a degeneracy flag, and wall-clock timings per stage (s)."""

    gripper: object
    contour: object
    grasps: tuple[Grasp, ...]
    critical_points: tuple[CriticalPoint, ...]
    chains: tuple[ContactChain, ...]
    degenerate: bool
    timings_s: dict = field(default_factory=dict)
    merges: tuple = ()          # (sigma, a, b): the unions of components in increasing sigma (grasp indices, -1 outside)
    caging_bound: float = float("inf")  # opening (m) above which at most one finger can touch the object

    def group_at(self, k: int, sigma: float) -> frozenset:
        """Indices of the grasps in grasp k's component of free space below opening ``sigma`` (m): closing
        from anywhere in that component ends in one of them (-1 in the set: it has opened to the outside)."""
        from .topology import component_at
        return component_at(self.merges, len(self.grasps), k, sigma)

    def ranked(self, min_persistence: float = 0.0) -> list[int]:
        """Indices of the certified grasps whose persistence is at least ``min_persistence`` (m), deepest
        first (ties: smaller sigma_0 first)."""
        ok = [k for k, g in enumerate(self.grasps) if g.certified and g.persistence >= min_persistence]
        return sorted(ok, key=lambda k: (-min(self.grasps[k].persistence, 1e9), self.grasps[k].sigma0))
