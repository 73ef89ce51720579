"""What the brute-force reference returns (see :mod:`planner.bruteforce`): one :class:`CageEvent` per
persistent cage (birth and death sigma in m, birth pose in the object frame, their grid errors) and the
:class:`BruteForceResult` with the coarse sweep's component labels for look-ups.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .bruteforce_grid import GridSpec

__all__ = ["CageEvent", "BruteForceResult"]


# ---------------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class CageEvent:
    """One persistent bounded component of the sweep (a cage).

    birth_sigma: grid estimate of sigma_0 (m), the smallest opening in the component.
    birth_pose: (x, y, theta) of the cell where it is born (m, m, rad; theta in [0, symmetry period)).
    death_sigma: sigma (m) at which it first joins another component (sigma_1); None if it never does below
        the top of the sweep.
    merged_with: ``"outside"``, ``"component"`` (another bounded component) or ``"none"`` (never merges).
    label: the component label that :meth:`BruteForceResult.component_at` returns for this cage.
    boundary_death: it died by reaching the x/y box edge rather than by a merge inside the box (the box is then
        too small: its death sigma is a lower bound, not an estimate).
    birth_error / death_error: grid error (m of sigma) of the two estimates (the birth's from the refinement
        grid when ``refined``).
    refined: the birth comes from the local refinement sweep.
    death_refined: the death comes from the re-sweep of the whole cage on a finer grid.
    group_death_sigma: set when the fine re-sweep (``relative_error``) resolved the cage, one component on
        the coarse grid, into a group of cages: the first merge (m) of the fine cage with another, while
        ``death_sigma`` is the group's merge with the outside (its escape) or, for a coarse death into a
        bounded component, with that component, followed through the group's merges (see
        :func:`planner.bruteforce_refine.refine_death`). None otherwise.
    polished: the birth sigma and pose come from the continuous polish
        (:func:`planner.bruteforce_refine.polish_birth`) of the grid's birth: a configuration of the cage's
        component, joined to the birth cell by a free path.
    """

    birth_sigma: float
    birth_pose: tuple[float, float, float]
    death_sigma: float | None
    merged_with: str
    label: int = 0
    boundary_death: bool = False
    birth_error: float = 0.0
    death_error: float = 0.0
    refined: bool = False
    death_refined: bool = False
    polished: bool = False
    group_death_sigma: float | None = None

    @property
    def depth(self) -> float | None:
        """death_sigma - birth_sigma (m), None when it never dies below the top."""
        return None if self.death_sigma is None else self.death_sigma - self.birth_sigma


@dataclass(frozen=True, eq=False)
class BruteForceResult:
    """Output of :func:`planner.bruteforce.brute_force_cages`.

    events: persistent cages sorted by birth sigma. spec: the (coarse) grid. timings_s: wall seconds per stage
    ("raster", "sweep", "refine", "total"). n_births / n_noise / n_vanished: births of the coarse sweep, the
    ones discarded as non-persistent, and bounded components that stopped growing without merging (a
    discretisation artefact, also discarded). n_duplicates: cages whose polished birth is the same
    configuration as an older cage's (one true component the grid split in two; see
    :func:`planner.bruteforce_refine.merge_duplicates`).
    """

    events: list
    spec: GridSpec
    timings_s: dict
    n_births: int
    n_noise: int
    n_vanished: int
    n_duplicates: int = 0
    _error_fn: Callable = field(repr=False, default=None)
    _bounded: tuple = field(repr=False, default=())
    _lookup: Callable = field(repr=False, default=None)

    def error_at(self, sigma: float) -> float:
        """Grid error estimate (m of sigma) of the coarse grid near opening ``sigma``: the sigma change of a
        half-cell-diagonal move in x, y, theta, plus the raster half-pixel and the sub-step interpolation."""
        return float(self._error_fn(float(sigma)))

    @property
    def error(self) -> float:
        """Conservative coarse-grid error over the whole sweep: :meth:`error_at` the top sigma (m)."""
        return self.error_at(self.spec.sigma_top)

    def component_at(self, pose, sigma: float) -> int:
        """Component label (coarse sweep) at the grid cell nearest to ``pose`` (x, y, theta; theta modulo the
        symmetry period) in the layer nearest to ``sigma``: -1 if that cell is not free, 0 for the outside
        component (also for poses outside the box), k > 0 for a bounded component (k = the label of the
        oldest cage merged into it, see :attr:`CageEvent.label`)."""
        s = self.spec
        x, y, th = (float(v) for v in pose)
        a = int(round((x - s.x_min) / s.xy_step))
        b = int(round((y - s.y_min) / s.xy_step))
        i = int(round((th % s.theta_period) / s.theta_step)) % s.theta_steps
        j = int(round((float(sigma) - s.sigma_min) / s.sigma_step))
        j = min(max(j, 0), s.sigma_layers - 1)
        if not (0 <= a < s.nx and 0 <= b < s.ny):
            return 0
        if not self._lookup(j, i, a, b):
            return -1
        idx, lab = self._bounded[j]
        flat = (i * s.nx + a) * s.ny + b
        k = int(np.searchsorted(idx, flat))
        if k < idx.size and idx[k] == flat:
            return int(lab[k])
        return 0

    def in_cage(self, event: CageEvent, pose, sigma: float) -> bool:
        """True when (pose, sigma) lies in ``event``'s caging set: below its death and in its component."""
        if event.death_sigma is not None and sigma >= event.death_sigma:
            return False
        return self.component_at(pose, sigma) == event.label
