"""Independent brute-force reference for caging sets (a cross-check of the analytic planner).

Definitions (paper, Section 1.1). A configuration is ``q = (x, y, theta, sigma)``: the gripper pose in the
object frame (m, m, rad) and its opening (m). Free space F is every q whose fingers all lie outside the
object; ``F_c = {q in F : sigma <= c}``. The caging set of an immobilizing grasp I (at sigma_0) is the
component of F_c that contains I, for c below the puncture value sigma_1: the c at which that component first
joins another component of F_c (another grasp's component, or the unbounded "outside" component in which the
gripper is not around the object).

This module finds those components directly, without any of the analytic machinery (strata, contact spaces,
equilibrium tests, topological check). It only uses :meth:`Contour.sample` (a dense polygon of the point-finger
contour), :meth:`Gripper.fingers` and :attr:`Gripper.symmetry_period`.

Method
------
* Grid: cell centres on ``x, y`` (a box around the object: its bounding box grown by a margin, see
  :meth:`GridSpec.auto`), ``theta`` over ONE symmetry period ``[0, period)`` and periodic (a rotation by the
  period maps the finger SET onto itself, checked with :meth:`Gripper.fingers`, so the relabelled copies are one
  physical configuration and the seam ``theta = period ~ 0`` is glued), and sigma layers
  ``sigma_min + j * sigma_step``.
* Inside test: a fine signed-distance raster of the dense polygon (``raster_factor`` pixels per xy step; sign
  from ``cv2.fillPoly`` and, within two pixels of the curve, from a point-in-polygon test (never from the side
  of the nearest segment, wrong at sharp corners); exact point-to-polyline distance in a band around the
  curve). A finger is looked up at
  its nearest pixel, so the test is off by at most half a pixel diagonal (0.06 mm for a 1.4 mm xy step), far
  below the grid step. A cell is free when every finger at the cell centre is outside.
* Sweep: sigma upward, layer by layer. Each layer is labelled with ``scipy.ndimage.label`` (26 neighbours in
  x, y, theta; the periodic theta seam is added as graph edges) and joined to the components below it (the same
  cell in the layer below) by a small union-find (``scipy.sparse.csgraph.connected_components``). Components
  touching the x/y box boundary, and every component of the lowest layer, are the OUTSIDE component. A
  component with no link to anything below is a BIRTH; a component that joins two or more from below is a
  MERGE. A cage dies at a merge with the outside, with a bounded component that already holds dead cages, with
  an older cage, or with a younger cage that is itself persistent; a younger non-persistent component
  (discretisation noise) is absorbed by the older one.
* Sub-step sigma: each finger's signed distance is interpolated linearly between two layers, which gives the
  sigma at which a newly freed cell became free. A birth takes the smallest such value in the new component;
  a death is placed inside its step by bisection on that value (re-labelling the layer with only the cells
  free below the trial sigma). Sigma itself is thus resolved far below ``sigma_step``.
* Persistence: a cage that dies within ``min_persistence`` sigma steps of its birth is noise.
* Local refinement of births (``refine_factor``): the birth of every persistent cage is swept again on a grid
  ``refine_factor`` times finer in x, y, theta and sigma, in a box of +-4 coarse cells around its birth cell
  (in theta: as many steps as move the farthest finger by 4 xy steps; the box edges count as outside) and a
  sigma window around the coarse birth. The lowest birth of that sweep within the combined error window gives
  the birth sigma and pose.
* Local refinement of deaths (``death_factor``): the whole cage (its extent just before it dies, plus four
  coarse cells; the box edges count as outside) is swept again on a grid ``death_factor`` times finer over a
  sigma window around its life; the refined death replaces the coarse one unless the cage is too large for
  ``death_max_cells`` or is not found there. A cage that dies by reaching the edge of that box is swept again
  in boxes with twice and four times the pad (within the budget); an escape that still leaves the largest
  box that fits is taken there. The same sweep refines a birth that the small birth box could not hold.
* Sweep top: by default a few steps above ``gripper.caging_bound(D)`` (D the contour's diameter): no cage
  exists above it. Theta steps are sized for the farthest finger wherever a cage can live: at the lower of
  the sweep top, that bound and the reach (the opening above which no finger that opens can touch the object
  together with another finger; the parallel jaw's bar alone has only its own fingers to resolve there).
* Birth polish (``polish``): from the refined birth cell, sigma is minimised continuously over (x, y, theta,
  sigma) with every finger's exact distance to the dense polygon kept non-negative (SLSQP); the result
  replaces the grid's birth when a free path joins it to the birth cell (it is then in the cage's component).
  The grid places a birth within its error only, and along a flat valley (the pear: 0.1 mm of sigma over
  0.2 rad) anywhere along it; the polish puts it on the valley floor. The polished sigma is an upper bound of
  the cage's lowest opening and the grid's birth minus its error a lower bound: the stated birth error is the
  width of that interval (at most the grid's).
* Adaptive refinement (``relative_error``): a cage whose birth + death error exceeds that fraction of its
  depth is refined again on local grids twice, four times as fine (up to ``max_factor``), birth and death
  separately.

Grid error (:attr:`CageEvent.birth_error`, :attr:`CageEvent.death_error`, :meth:`BruteForceResult.error_at`):
a cell centre is at most half a cell diagonal away from the true grasp or puncture configuration, which moves a
finger by at most
``xy_step/sqrt(2) + R(sigma) * theta_step/2`` (R: the largest finger distance from the palm centre). Undoing
that move by opening costs ``G`` times as much sigma, ``G = 1 / (slowest finger opening rate |d f/d sigma|)``
(1 for the equilateral gripper, 2 for the two-finger gripper), assuming the fingers open roughly along their
contact normals. A finger that does not open (the parallel jaw's bar) cannot be backed off by opening: the palm
must move back, which displaces the opening fingers by as much again, so G doubles for such grippers
(parallel jaw: 2; see :func:`_gripper_rates`). The raster half-pixel and the sub-step interpolation (bounded
at sharp corners by the finger's step itself, see :func:`_error_function`) are added on top.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["GridSpec", "CageEvent", "BruteForceResult", "brute_force_cages"]

log = logging.getLogger(__name__)

_FAR = np.float32(1.0)  # signed distance used beyond the raster (m): always "outside"
_STRUCT3 = np.ones((3, 3, 3), bool)  # 26-neighbour adjacency in (theta, x, y)
_BIRTH_PAD = 4  # half-width (coarse cells) of the first birth refinement box
_DEATH_PAD = 4  # coarse cells added around a cage's extent for its death refinement


# ---------------------------------------------------------------------------------------------- grid spec
@dataclass(frozen=True)
class GridSpec:
    """The 4-D grid of the sweep. Cell centres (object frame):

    * ``x = x_min + a * xy_step`` (a < nx), ``y = y_min + b * xy_step`` (b < ny)  [m]
    * ``theta = theta_min + i * theta_step`` with ``theta_step = theta_period / theta_steps``  [rad]; i runs
      over ``theta_steps`` values (the whole period, periodic) or, for a window, over ``theta_count`` values
      (not periodic: the window's end faces count as box boundary)
    * ``sigma = sigma_min + j * sigma_step`` (j < sigma_layers)  [m]

    ``raster_factor``: inside-test raster pixels per xy step (raster pixel = xy_step / raster_factor).
    """

    x_min: float
    y_min: float
    nx: int
    ny: int
    xy_step: float
    theta_period: float
    theta_steps: int
    sigma_min: float
    sigma_step: float
    sigma_layers: int
    raster_factor: int = 16
    theta_min: float = 0.0
    theta_count: int | None = None

    def __post_init__(self) -> None:
        for name in ("xy_step", "theta_period", "sigma_min", "sigma_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"GridSpec.{name} must be a positive number, got {v!r}")
        for name, lo in (("nx", 3), ("ny", 3), ("theta_steps", 3), ("sigma_layers", 2), ("raster_factor", 1)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= lo):
                raise ValueError(f"GridSpec.{name} must be an integer >= {lo}, got {v!r}")
        if self.theta_period > 2 * math.pi + 1e-9:
            raise ValueError(f"GridSpec.theta_period must be at most 2 pi, got {self.theta_period!r}")
        if self.theta_count is not None:
            if not (isinstance(self.theta_count, (int, np.integer)) and 3 <= self.theta_count < self.theta_steps):
                raise ValueError(f"GridSpec.theta_count must be an integer in [3, theta_steps), "
                                 f"got {self.theta_count!r}")
        elif self.theta_min != 0.0:
            raise ValueError("a periodic GridSpec (theta_count None) must start at theta_min = 0")

    @property
    def periodic(self) -> bool:
        """True when theta covers the whole symmetry period with a glued seam."""
        return self.theta_count is None

    @property
    def n_theta(self) -> int:
        return self.theta_steps if self.theta_count is None else int(self.theta_count)

    @property
    def theta_step(self) -> float:
        return self.theta_period / self.theta_steps

    @property
    def sigma_top(self) -> float:
        return self.sigma_min + (self.sigma_layers - 1) * self.sigma_step

    @property
    def xs(self) -> np.ndarray:
        return self.x_min + self.xy_step * np.arange(self.nx)

    @property
    def ys(self) -> np.ndarray:
        return self.y_min + self.xy_step * np.arange(self.ny)

    @property
    def thetas(self) -> np.ndarray:
        return self.theta_min + self.theta_step * np.arange(self.n_theta)

    @property
    def sigmas(self) -> np.ndarray:
        return self.sigma_min + self.sigma_step * np.arange(self.sigma_layers)

    @property
    def n_cells(self) -> int:
        return self.nx * self.ny * self.n_theta * self.sigma_layers

    def refined(self, factor: int = 2) -> GridSpec:
        """The same box and sigma range with every step divided by ``factor`` (periodic grids only)."""
        f = int(factor)
        if f < 1 or f != factor:
            raise ValueError(f"refinement factor must be a positive integer, got {factor!r}")
        if not self.periodic:
            raise ValueError("only a periodic GridSpec can be refined as a whole")
        return GridSpec(
            x_min=self.x_min, y_min=self.y_min, nx=(self.nx - 1) * f + 1, ny=(self.ny - 1) * f + 1,
            xy_step=self.xy_step / f, theta_period=self.theta_period, theta_steps=self.theta_steps * f,
            sigma_min=self.sigma_min, sigma_step=self.sigma_step / f,
            sigma_layers=(self.sigma_layers - 1) * f + 1, raster_factor=self.raster_factor)

    @classmethod
    def auto(cls, contour, gripper, xy_step: float | None = None, theta_steps: int | None = None,
             sigma_step: float | None = None, sigma_top: float | None = None, *,
             margin: float | None = None, sigma_bottom: float | None = None,
             raster_factor: int = 16) -> GridSpec:
        """A grid for ``contour`` and ``gripper`` (lengths in m). Defaults, with L the larger side of the
        contour's bounding box (about 0.1 m for the test shapes):

        * ``xy_step = L / 64``; ``sigma_step = L / 64`` (sub-step interpolation resolves sigma within a step).
        * ``theta_steps``: one rotation step moves the farthest finger from the palm centre by at most one xy
          step anywhere a cage can live (its distance at ``min(sigma_top, default_sigma_top)``, at least L/2).
        * ``sigma_top``: :meth:`default_sigma_top` (the physical caging bound plus a few steps, at most
          ``gripper.sigma_max``); ``sigma_bottom = 0.1 L``: a gripper that small cannot surround any part of
          the ~10 cm test shapes, so that layer is all "outside".
        * ``margin = 0.15 L`` around the bounding box. A cage needs the object between the fingers, which keeps
          the palm centre near the object; a cage that nevertheless reaches the box edge is flagged
          (:attr:`CageEvent.boundary_death`) and logged.
        """
        pts = _dense_polygon(contour)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        L = float(max(hi - lo))
        if not L > 0:
            raise ValueError("contour is degenerate: zero extent")
        xy_step = L / 64 if xy_step is None else float(xy_step)
        sigma_step = L / 64 if sigma_step is None else float(sigma_step)
        if not (xy_step > 0 and sigma_step > 0):
            raise ValueError(f"steps must be positive, got xy_step={xy_step!r}, sigma_step={sigma_step!r}")
        period = float(gripper.symmetry_period)
        if sigma_top is None:
            sigma_top = cls.default_sigma_top(contour, gripper, xy_step, sigma_step, pts=pts)
        sigma_top = float(sigma_top)
        if sigma_top > gripper.sigma_max * (1 + 1e-9):
            raise ValueError(f"sigma_top {sigma_top!r} exceeds the gripper's sigma_max {gripper.sigma_max!r}")
        sigma_bottom = 0.1 * L if sigma_bottom is None else float(sigma_bottom)
        if theta_steps is None:
            # one rotation step moves the farthest finger by at most one xy step wherever a cage can live (the
            # finger distance grows with sigma: at a wide opening it is far more than L/2). Above the physical
            # caging bound nothing is caged, so an explicit sigma_top beyond it does not refine theta further
            # (the error model still uses the finger distance at each opening there).
            cage_top = min(sigma_top, cls.default_sigma_top(contour, gripper, xy_step, sigma_step, pts=pts),
                           _reach_top(gripper, _diameter(pts), sigma_bottom, sigma_top, xy_step, sigma_step))
            R = max(L / 2, _finger_radius(gripper, np.linspace(min(sigma_bottom, cage_top), cage_top, 5)))
            # above the reach only fingers that do not open can be in contact together (the parallel jaw's
            # bar): their distance from the palm is what a theta step must resolve there
            R = max(R, _fixed_finger_radius(gripper, sigma_top))
            theta_steps = max(12, int(math.ceil(period * R / xy_step)))
        theta_steps = int(theta_steps)
        if not 0 < sigma_bottom < sigma_top:
            raise ValueError(f"need 0 < sigma_bottom < sigma_top, got {sigma_bottom!r} and {sigma_top!r}")
        margin = 0.15 * L if margin is None else float(margin)
        if margin < 0:
            raise ValueError(f"margin must be non-negative, got {margin!r}")
        layers = int(math.floor((sigma_top - sigma_bottom) / sigma_step + 1e-9)) + 1
        nx = int(math.ceil((hi[0] - lo[0] + 2 * margin) / xy_step)) + 1
        ny = int(math.ceil((hi[1] - lo[1] + 2 * margin) / xy_step)) + 1
        cx, cy = (lo + hi) / 2
        return cls(x_min=float(cx - (nx - 1) * xy_step / 2), y_min=float(cy - (ny - 1) * xy_step / 2),
                   nx=nx, ny=ny, xy_step=xy_step, theta_period=period, theta_steps=theta_steps,
                   sigma_min=sigma_bottom, sigma_step=sigma_step, sigma_layers=layers,
                   raster_factor=int(raster_factor))


    @staticmethod
    def default_sigma_top(contour, gripper, xy_step: float, sigma_step: float, *, pts=None) -> float:
        """Top of the default sweep (m): ``gripper.caging_bound(D)`` (D the contour's diameter, from the dense
        polygon) plus ``2 err + 2 sigma_step`` (err: the coarse grid error there, so that a cage dying right
        at the bound, e.g. a disc's, is still seen to die), at most ``gripper.sigma_max``. Above the bound every
        pair of fingers that opens is farther apart than the object is wide, so no cage exists there (nothing
        to sweep). Grippers without a finite bound sweep to sigma_max."""
        top = float(gripper.sigma_max)
        bound_fn = getattr(gripper, "caging_bound", None)
        if bound_fn is None:
            return top
        if pts is None:
            pts = _dense_polygon(contour)
        bound = float(bound_fn(_diameter(pts)))
        if not (math.isfinite(bound) and bound > 0):
            return top
        sg = np.array([bound, min(top, 2 * bound)])
        gain, _, _ = _gripper_rates(gripper, sg)
        R = _finger_radius(gripper, sg)
        theta_step = float(gripper.symmetry_period) / max(12, math.ceil(gripper.symmetry_period * R / xy_step))
        err = gain * (xy_step / math.sqrt(2) + R * theta_step / 2) + sigma_step
        return min(top, bound + 2 * err + 2 * sigma_step)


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
    polished: the birth sigma and pose come from the continuous polish (:func:`_polish_birth`) of the grid's
        birth: a configuration of the cage's component, joined to the birth cell by a free path.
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

    @property
    def depth(self) -> float | None:
        """death_sigma - birth_sigma (m), None when it never dies below the top."""
        return None if self.death_sigma is None else self.death_sigma - self.birth_sigma


@dataclass(frozen=True, eq=False)
class BruteForceResult:
    """Output of :func:`brute_force_cages`.

    events: persistent cages sorted by birth sigma. spec: the (coarse) grid. timings_s: wall seconds per stage
    ("raster", "sweep", "refine", "total"). n_births / n_noise / n_vanished: births of the coarse sweep, the
    ones discarded as non-persistent, and bounded components that stopped growing without merging (a
    discretisation artefact, also discarded). n_duplicates: cages whose polished birth is the same
    configuration as an older cage's (one true component the grid split in two; see :func:`_merge_duplicates`).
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


# ---------------------------------------------------------------------------------------------- geometry
def _dense_polygon(contour, spacing: float | None = None) -> np.ndarray:
    """Dense counter-clockwise polygon of the contour (m), vertices about ``spacing`` apart."""
    _, p = contour.sample(16)
    if spacing is not None:
        seg = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
        per = int(math.ceil(16 * seg.max() / spacing))
        _, p = contour.sample(max(16, per))
    p = np.asarray(p, dtype=float)
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    if not abs(area) > 0:
        raise ValueError("contour encloses no area")
    return p[::-1].copy() if area < 0 else p


def _diameter(pts: np.ndarray) -> float:
    """Largest distance between two points of ``pts`` (m): the farthest pair of their convex hull."""
    from scipy.spatial import ConvexHull
    from scipy.spatial.distance import pdist
    return float(pdist(pts[ConvexHull(pts).vertices]).max())


def _reach_top(gripper, D: float, lo: float, hi: float, xy_step: float, sigma_step: float) -> float:
    """The opening (m) above which every finger that moves with sigma is farther than ``D`` (the object's
    diameter) from every other finger, plus a margin of a few steps; ``hi`` when there is none below it.
    Above it a moving finger never touches the object together with another finger, so no grasp or puncture
    involves a moving finger there (a cage of the fixed fingers alone, the parallel jaw's bar around a neck,
    does not care how far the thumb is). Equilateral: D / sqrt 3; two-finger: D; parallel jaw:
    sqrt(D^2 - c^2 / 4). Found on 257 openings (to a sigma step), independently of the gripper's own bound."""
    sg = np.linspace(float(lo), float(hi), 257)
    loc = np.asarray(gripper.fingers(np.zeros((sg.size, 3)), sg)).reshape(sg.size, -1, 2)
    moving = np.max(np.linalg.norm(loc - loc[:1], axis=-1), axis=0) > 1e-12
    if not moving.any() or loc.shape[1] < 2:
        return float(hi)
    d = np.linalg.norm(loc[:, :, None, :] - loc[:, None, :, :], axis=-1)  # (n, K, K)
    K = loc.shape[1]
    pair = moving[:, None] & ~np.eye(K, dtype=bool)
    near = np.any(np.where(pair[None], d, np.inf) <= D, axis=(1, 2))  # some moving finger within D of another
    if not near.any():
        return float(lo)
    j = int(np.nonzero(near)[0][-1])
    if j >= sg.size - 1:
        return float(hi)
    return min(float(hi), float(sg[j + 1]) + 2 * xy_step + 3 * sigma_step)


def _fixed_finger_radius(gripper, sigma: float) -> float:
    """Largest distance (m) from the palm centre of a finger that does not move with sigma (0 if none)."""
    a = np.asarray(gripper.fingers(np.zeros(3), 0.5 * float(sigma)))
    b = np.asarray(gripper.fingers(np.zeros(3), float(sigma)))
    fixed = np.linalg.norm(a - b, axis=-1) <= 1e-12
    return float(np.max(np.linalg.norm(b[fixed], axis=-1))) if fixed.any() else 0.0


def _finger_radius(gripper, sigmas) -> float:
    """Largest finger distance (m) from the palm centre over the openings ``sigmas``."""
    return float(max(np.max(np.linalg.norm(np.asarray(gripper.fingers(np.zeros(3), float(sg))), axis=-1))
                     for sg in np.atleast_1d(sigmas)))


def _polyline_distance(poly: np.ndarray, q: np.ndarray, k: int = 3, tree=None) -> np.ndarray:
    """Distance (m) from points q (m, 2) to the closed polyline ``poly`` (the segments at its ``k`` vertices
    nearest to each point; the vertices are much closer together than the distances asked for)."""
    n = poly.shape[0]
    _, near = (cKDTree(poly) if tree is None else tree).query(q, k=k)
    near = near.reshape(q.shape[0], k)
    best = np.full(q.shape[0], np.inf)
    for c in range(k):
        for off in (-1, 0):
            s0 = (near[:, c] + off) % n
            a = poly[s0]
            ab = poly[(s0 + 1) % n] - a
            t = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300),
                        0.0, 1.0)
            np.minimum(best, np.linalg.norm(q - a - t[:, None] * ab, axis=1), out=best)
    return best


def _inside_polygon(poly: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Point-in-polygon test (bool per point of q) for the closed polygon ``poly``. The sign of a distance
    must come from a test like this, not from the side of the nearest segment: when the nearest point of the
    curve is a vertex at a sharp corner, the two segments that meet there are equally near and the side of
    (at least) one of them is wrong (r300 grown by 5 mm: a point 2.86 mm inside a concave corner got +2.86)."""
    from matplotlib.path import Path
    return Path(poly).contains_points(q)


def _polyline_signed_distance(poly: np.ndarray, q: np.ndarray, k: int = 3):
    """Distance (m) from points q (m, 2) to the closed CCW polyline ``poly`` and its sign (+1 outside, from
    a point-in-polygon test)."""
    return _polyline_distance(poly, q, k), np.where(_inside_polygon(poly, q), -1.0, 1.0)


class _ExactSD:
    """Signed distance (m, positive outside) of the dense polygon at arbitrary points and its gradient:
    exact distance to the segments at the ``k`` nearest vertices, sign from a point-in-polygon test (used by
    the birth polish, a few points at a time)."""

    def __init__(self, poly: np.ndarray, k: int = 8):
        from matplotlib.path import Path
        self.poly, self.k = poly, k
        self.tree = cKDTree(poly)
        self.path = Path(poly)
        self.ab = np.roll(poly, -1, axis=0) - poly
        self.len2 = np.maximum(np.einsum("ij,ij->i", self.ab, self.ab), 1e-300)

    def grad(self, q: np.ndarray):
        """(signed distance (n,), unit gradient (n, 2)) at the points q (n, 2)."""
        q = np.asarray(q, float).reshape(-1, 2)
        n = self.poly.shape[0]
        _, near = self.tree.query(q, k=self.k)
        near = np.asarray(near).reshape(q.shape[0], self.k)
        s0 = ((near[:, :, None] + np.array([-1, 0])) % n).reshape(q.shape[0], -1)  # (m, 2k) segments
        a = self.poly[s0]
        ab = self.ab[s0]
        t = np.clip(np.einsum("mjk,mjk->mj", q[:, None, :] - a, ab) / self.len2[s0], 0.0, 1.0)
        foot = a + t[..., None] * ab
        dv = q[:, None, :] - foot
        dist = np.linalg.norm(dv, axis=-1)
        j = np.argmin(dist, axis=1)
        r = np.arange(q.shape[0])
        d = dist[r, j]
        g = dv[r, j] / np.maximum(d, 1e-300)[:, None]
        sign = np.where(self.path.contains_points(q), -1.0, 1.0)
        return sign * d, sign[:, None] * g

    def __call__(self, q: np.ndarray) -> np.ndarray:
        return self.grad(q)[0]


class _Raster:
    """Signed distance (m, positive outside) of the dense polygon on pixel centres ``(X0 + i h, Y0 + j h)``.

    Exact point-to-polyline distance within ``band`` of the curve and +-band beyond (only the sign matters
    there). Sign from ``cv2.fillPoly``, except within two pixels of the curve, where the fill's boundary
    pixels are ambiguous: there it comes from a point-in-polygon test (:func:`_inside_polygon`). The fill
    rounds vertices to 1/256 pixel, so farther than two pixels from the curve its sign is exact. Outside the
    raster everything is outside the object."""

    def __init__(self, poly: np.ndarray, origin, h: float, band: float):
        lo = poly.min(axis=0) - band - 3 * h
        hi = poly.max(axis=0) + band + 3 * h
        # pixel grid aligned with `origin`
        i0 = int(math.floor((lo[0] - origin[0]) / h))
        j0 = int(math.floor((lo[1] - origin[1]) / h))
        self.W = int(math.ceil((hi[0] - origin[0]) / h)) - i0 + 1
        self.H = int(math.ceil((hi[1] - origin[1]) / h)) - j0 + 1
        self.X0, self.Y0, self.h = origin[0] + i0 * h, origin[1] + j0 * h, h
        img = np.zeros((self.W, self.H), np.uint8)  # rows = x index, cols = y index
        shift = 8
        pix = np.round(np.c_[(poly[:, 1] - self.Y0) / h, (poly[:, 0] - self.X0) / h] * (1 << shift))
        pix = pix.astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(img, [pix], 1, lineType=cv2.LINE_8, shift=shift)
        sd = np.where(img.astype(bool), -band, band).astype(np.float32)
        bandmask = np.zeros((self.W, self.H), np.uint8)
        cv2.polylines(bandmask, [pix], True, 1, thickness=max(3, int(math.ceil(2 * band / h)) + 3),
                      lineType=cv2.LINE_8, shift=shift)
        bi, bj = np.nonzero(bandmask)
        q = np.c_[self.X0 + bi * h, self.Y0 + bj * h]
        d = _polyline_distance(poly, q)
        sgn = np.where(img[bi, bj].astype(bool), -1.0, 1.0)
        near = d <= 2 * h
        sgn[near] = np.where(_inside_polygon(poly, q[near]), -1.0, 1.0)
        keep = d < band
        sd[bi[keep], bj[keep]] = (sgn * d)[keep].astype(np.float32)
        self.sd = sd

    def index_of(self, x: float, y: float) -> tuple[int, int]:
        """Integer pixel index of a point that lies on the pixel lattice."""
        return int(round((x - self.X0) / self.h)), int(round((y - self.Y0) / self.h))


def _check_symmetry(gripper, period: float, sigmas) -> None:
    """Raise if rotating by ``period`` does not map the finger set onto itself."""
    for sg in sigmas:
        f0 = np.asarray(gripper.fingers(np.zeros(3), sg))
        f1 = np.asarray(gripper.fingers(np.array([0.0, 0.0, period]), sg))
        d = np.linalg.norm(f0[:, None, :] - f1[None, :, :], axis=-1)
        tol = 1e-9 * max(1.0, float(np.abs(f0).max()))
        if np.max(np.min(d, axis=1)) > tol or np.max(np.min(d, axis=0)) > tol:
            raise ValueError(f"gripper finger set is not invariant under a rotation by its symmetry period "
                             f"{period!r} (sigma={sg!r}): cannot glue the theta seam")


def _gripper_rates(gripper, sigmas: np.ndarray):
    """(gain G, radius coefficients (r0, r1) with R(sigma) <= r0 + r1 sigma, fastest opening rate).

    G = 1 / (slowest opening rate of a finger that moves with sigma), doubled when some finger does not move
    with sigma (the parallel jaw's bar): opening cannot undo a fixed finger's displacement; the palm has to
    move back by as much, which displaces the opening fingers by as much again (star, parallel jaw: the grid
    death at a three-finger puncture with both jaw fingers in contact is 1.1 mm late on a 2x death grid whose
    undoubled error is 0.94 mm)."""
    sg = np.linspace(float(sigmas[0]), float(sigmas[-1]), 33)
    loc = np.stack([np.asarray(gripper.fingers(np.zeros(3), s)) for s in sg])  # (n, K, 2)
    rate = np.linalg.norm(np.diff(loc, axis=0), axis=-1) / np.diff(sg)[:, None]
    rmin = np.min(np.where(rate > 1e-9, rate, np.inf))
    gain = float(1.0 / rmin) if np.isfinite(rmin) else 1.0
    if np.any(np.max(rate, axis=0) <= 1e-9) and np.isfinite(rmin):
        gain *= 2.0
    rad = np.max(np.linalg.norm(loc, axis=-1), axis=1)
    r1, r0 = np.polyfit(sg, rad, 1)
    r0 = float(r0 + np.max(rad - (r0 + r1 * sg)))  # upper envelope
    return gain, (r0, float(r1)), float(rate.max())


class _Turning:
    """Largest total turning (rad) of the closed polyline over any arc of a given length: the curvature of
    the outline at a scale, robust to tiny sharp spots (a corner of turning alpha counts as alpha, not as
    alpha / (its tiny spacing), the way the largest curvature of a polyline would)."""

    def __init__(self, poly: np.ndarray):
        seg = np.diff(np.vstack([poly, poly[:1]]), axis=0)
        lens = np.linalg.norm(seg, axis=1)
        keep = lens > 1e-12 * max(float(lens.max()), 1e-300)  # repeated vertices have no direction
        seg, lens = seg[keep], lens[keep]
        ang = np.arctan2(seg[:, 1], seg[:, 0])
        turn = np.abs(np.angle(np.exp(1j * (np.roll(ang, -1) - ang))))  # at the vertex after segment k
        self.s = np.concatenate([[0.0], np.cumsum(np.r_[lens, lens])])  # arc length at vertex k (twice round)
        self.T = np.concatenate([[0.0], np.cumsum(np.r_[turn, turn])])  # turning before vertex k
        self.n = lens.size
        self.total = float(self.s[self.n])

    def __call__(self, ell: float) -> float:
        ell = min(float(ell), self.total)
        k = np.arange(self.n)
        end = np.searchsorted(self.s, self.s[k] + ell, side="right")  # vertices within [s_k, s_k + ell]
        return float(np.max(self.T[end] - self.T[k]))


def _error_function(spec: GridSpec, gain: float, radius, rate_max: float, hr: float, turning: _Turning):
    """sigma -> grid error (m), see the module docstring.

    Sub-step term. A finger that becomes free between two layers moves by at most ``ell = rate_max *
    sigma_step`` over that step; its signed distance is interpolated linearly, and the error of that is the
    largest deviation ``delta`` of the distance along the finger's path from its chord. Near a smooth arc of
    curvature k (a pass at grazing incidence, the worst) that is the sagitta ``k ell^2 / 8``; past a sharp
    corner of turning alpha it is at most ``(ell / 4)(sin phi1 + sin phi2) <= ell alpha / 4`` (the distance
    is piecewise linear with a kink at the corner, phi1 + phi2 = alpha); both are at most ``ell Theta / 4``
    with Theta the total turning of the outline over an arc of length ell (:class:`_Turning`, the arc the
    path's nearest points can cover). The distance is 1-Lipschitz in the finger position, so also ``delta
    <= ell / 2``. Opening along the contact normal turns a distance error into ``gain`` times as much sigma,
    and whatever the geometry the interpolated sigma and the true one both lie inside the step, so the term
    is ``min(sigma_step, gain * min(ell / 2, ell Theta / 4))``. The largest curvature (about 1e8 1/m at an
    offset's pinned corners, i.e. a sagitta of metres) is NOT a bound: the step across a sharp corner bounds
    its own sagitta.
    """
    ell = rate_max * spec.sigma_step
    delta = min(ell / 2, ell * turning(ell) / 4)
    interp = min(spec.sigma_step, gain * delta)

    def err(sigma: float) -> float:
        R = radius[0] + radius[1] * sigma
        move = spec.xy_step / math.sqrt(2) + R * spec.theta_step / 2 + hr / math.sqrt(2)
        return gain * move + interp

    return err


# ---------------------------------------------------------------------------------------------- the sweep
def _sweep(S: GridSpec, gripper, rast: _Raster, min_persistence: float, refine_iterations: int,
           keep_bounded: bool) -> dict:
    """Sweep the grid ``S``; returns records of every birth (dicts), per-layer bounded cells, the cell free
    test and timings. See the module docstring."""
    nth, nx, ny, nl = S.n_theta, S.nx, S.ny, S.sigma_layers
    thetas, sigmas = S.thetas, S.sigmas
    dsig = S.sigma_step
    periodic = S.periodic
    hr = rast.h
    m = int(round(S.xy_step / hr))
    if abs(m * hr - S.xy_step) > 1e-9 * S.xy_step:
        raise ValueError("xy_step must be a whole number of raster pixels")
    R, W, H = rast.sd, rast.W, rast.H
    gx, gy = rast.index_of(S.x_min, S.y_min)

    poses = np.zeros((nth, 3))
    poses[:, 2] = thetas
    off = np.stack([np.asarray(gripper.fingers(poses, np.full(nth, sg))) for sg in sigmas])  # (L, th, K, 2)
    K = off.shape[2]
    moving = np.max(np.abs(off - off[:1]), axis=(0, 1, 3)) > 1e-12
    shx = np.rint(off[..., 0] / hr).astype(np.int64) + gx  # raster index of finger k for cell a = 0
    shy = np.rint(off[..., 1] / hr).astype(np.int64) + gy

    def _ranges(i0: int, n: int, size: int):
        """Grid indices a in [a_lo, a_hi) with raster index i0 + a*m inside [0, size)."""
        a_lo = 0 if i0 >= 0 else (-i0 + m - 1) // m
        a_hi = min(n, (size - 1 - i0) // m + 1) if size - 1 - i0 >= 0 else 0
        return a_lo, a_hi

    def finger_sd(j: int, k: int, out: np.ndarray) -> None:
        """Signed distance of finger k at layer j for every (theta, x, y) cell, written into out."""
        out.fill(_FAR)
        for i in range(nth):
            i0, j0 = int(shx[j, i, k]), int(shy[j, i, k])
            a_lo, a_hi = _ranges(i0, nx, W)
            b_lo, b_hi = _ranges(j0, ny, H)
            if a_lo < a_hi and b_lo < b_hi:
                out[i, a_lo:a_hi, b_lo:b_hi] = R[i0 + a_lo * m: i0 + (a_hi - 1) * m + 1: m,
                                                 j0 + b_lo * m: j0 + (b_hi - 1) * m + 1: m]

    def lookup_free(j: int, i: int, a: int, b: int) -> bool:
        for k in range(K):
            ix = int(shx[j, i, k]) + a * m
            iy = int(shy[j, i, k]) + b * m
            if 0 <= ix < W and 0 <= iy < H and R[ix, iy] <= 0:
                return False
        return True

    shape3 = (nth, nx, ny)
    fixed_free = np.ones(shape3, bool)  # fingers that do not move with sigma (parallel jaw): evaluated once
    buf = np.empty(shape3, np.float32)
    for k in np.nonzero(~moving)[0]:
        finger_sd(0, int(k), buf)
        fixed_free &= buf > 0
    mov = [int(k) for k in np.nonzero(moving)[0]]
    nmov = len(mov)

    t0 = time.perf_counter()
    sd_prev = np.empty((nmov,) + shape3, np.float32)
    sd_cur = np.empty_like(sd_prev)
    free_prev = np.zeros(shape3, bool)
    clcell_prev = np.zeros(shape3, np.int64)  # cluster of each cell of the layer below (where free)
    cl_rec = np.array([-1])       # per cluster: alive record index or -1 (cluster 0 = outside)
    cl_lab = np.array([0])        # per cluster: component label (0 = outside)
    cl_age = np.array([-np.inf])  # per cluster: birth sigma of its oldest member (-inf: outside)
    thr = min_persistence * dsig
    records: list[dict] = []
    bounded: list[tuple[np.ndarray, np.ndarray]] = []
    n_vanished = 0
    t_refine = 0.0

    def layer_graph(free_t: np.ndarray, first: bool, with_boundary: bool = True):
        """Label one layer and join it to the clusters below (vertical links), across the theta seam and to
        the box boundary (-> outside). Returns (labels, n, component per label, component per cluster)."""
        lab, n = ndimage.label(free_t, structure=_STRUCT3)
        rows, cols = [], []
        if n:
            if first:
                rows.append(np.arange(n))
                cols.append(np.full(n, n))
            else:
                both = free_prev & free_t
                key = clcell_prev[both] * (n + 1) + lab[both]
                if key.size:
                    keep = np.empty(key.size, bool)
                    keep[0] = True
                    np.not_equal(key[1:], key[:-1], out=keep[1:])
                    key = np.unique(key[keep])
                    rows.append(key % (n + 1) - 1)
                    cols.append(n + key // (n + 1))
            if periodic:  # theta seam: cell (N-1, a, b) touches (0, a+da, b+db)
                sa, sb = lab[0], lab[-1]
                for da in (-1, 0, 1):
                    for db in (-1, 0, 1):
                        A = sa[max(da, 0):nx + min(da, 0), max(db, 0):ny + min(db, 0)]
                        B = sb[max(-da, 0):nx + min(-da, 0), max(-db, 0):ny + min(-db, 0)]
                        seam = (A > 0) & (B > 0)
                        if np.any(seam):
                            rows.append(A[seam].astype(np.int64) - 1)
                            cols.append(B[seam].astype(np.int64) - 1)
            if with_boundary:
                faces = [lab[:, 0, :], lab[:, -1, :], lab[:, :, 0], lab[:, :, -1]]
                if not periodic:  # the ends of a theta window
                    faces += [lab[0], lab[-1]]
                edge = np.concatenate([f.ravel() for f in faces])
                edge = np.unique(edge[edge > 0])
                rows.append(edge.astype(np.int64) - 1)
                cols.append(np.full(edge.size, n))  # the outside = cluster 0 below
        nn = n + cl_rec.size
        r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        c = np.concatenate(cols) if cols else np.zeros(0, np.int64)
        _, comp = connected_components(coo_matrix((np.ones(r.size, np.int8), (r, c)), shape=(nn, nn)),
                                       directed=False)
        return lab, n, comp[:n], comp[n:]

    def substep_sigma(j: int, idx: np.ndarray) -> np.ndarray:
        """sigma at which the newly freed cells ``idx`` (flat) became free: per-finger linear interpolation of
        the signed distance between layers j-1 and j."""
        t = np.zeros(idx.size, np.float64)
        for kk in range(nmov):
            p = sd_prev[kk].ravel()[idx].astype(np.float64)
            c = sd_cur[kk].ravel()[idx].astype(np.float64)
            cross = p <= 0
            t = np.maximum(t, np.where(cross, p / np.where(cross, p - c, -1.0), 0.0))
        return sigmas[j - 1] + dsig * np.clip(t, 0.0, 1.0)

    for j in range(nl):
        for kk, k in enumerate(mov):
            finger_sd(j, k, sd_cur[kk])
        free_cur = fixed_free.copy()
        for kk in range(nmov):
            free_cur &= sd_cur[kk] > 0
        first = j == 0
        lab, n, comp_lab, comp_pc = layer_graph(free_cur, first)
        ncomp = int(max(comp_lab.max(initial=-1), comp_pc.max(initial=-1))) + 1
        out_comp = int(comp_pc[0])
        others = np.unique(comp_lab)
        others = others[others != out_comp]
        newid_of_comp = np.full(ncomp, -1, np.int64)
        newid_of_comp[out_comp] = 0
        newid_of_comp[others] = np.arange(1, others.size + 1)
        n_new = others.size + 1
        cl_of_lab = np.zeros(n + 1, np.int64)
        cl_of_lab[1:] = newid_of_comp[comp_lab]
        pc_new = newid_of_comp[comp_pc] if not first else np.array([0])
        pc_new[0] = 0
        for c in np.nonzero(pc_new < 0)[0]:
            if cl_rec[c] >= 0:
                n_vanished += 1
                records[cl_rec[c]]["vanished"] = True
        new_rec = np.full(n_new, -1, np.int64)
        new_lab = np.zeros(n_new, np.int64)
        new_age = np.full(n_new, -np.inf)
        valid = np.nonzero(pc_new >= 0)[0]
        counts = np.bincount(pc_new[valid], minlength=n_new)
        single = valid[counts[pc_new[valid]] == 1]
        new_rec[pc_new[single]] = cl_rec[single]
        new_lab[pc_new[single]] = cl_lab[single]
        new_age[pc_new[single]] = cl_age[single]
        members: dict[int, list[int]] = {}
        for c in valid[counts[pc_new[valid]] >= 2]:
            members.setdefault(int(pc_new[c]), []).append(int(c))
        births = np.nonzero(counts == 0)[0]
        births = births[births != 0]
        clcell = cl_of_lab[lab]
        cache: dict = {}

        def substep():
            if "idx" not in cache:
                cache["idx"] = np.flatnonzero(free_cur & ~free_prev)
                cache["s"] = substep_sigma(j, cache["idx"])
            return cache["idx"], cache["s"]

        # ---- births: the smallest sub-step sigma in each new component
        if births.size and not first:
            isborn = np.zeros(n_new, bool)
            isborn[births] = True
            idx = np.flatnonzero(isborn[clcell] & free_cur)
            sv = substep_sigma(j, idx)
            cv = clcell.ravel()[idx]
            order = np.lexsort((sv, cv))
            for q in order[np.r_[True, cv[order][1:] != cv[order][:-1]]]:
                X = int(cv[q])
                i, rem = divmod(int(idx[q]), nx * ny)
                a, b = divmod(rem, ny)
                rid = len(records)
                records.append(dict(birth_sigma=float(sv[q]), birth_cell=(i, a, b),
                                    birth_pose=(float(S.x_min + a * S.xy_step), float(S.y_min + b * S.xy_step),
                                                float(thetas[i] % S.theta_period)),
                                    death_sigma=None, merged_with="none", label=rid + 1,
                                    boundary_death=False, vanished=False, extent=None))
                new_rec[X] = rid
                new_lab[X] = rid + 1
                new_age[X] = float(sv[q])
        # ---- merges (elder rule for noise, see the module docstring)
        for X, cs in members.items():
            # the merged component keeps the label of its oldest member (0 when it is the outside)
            new_lab[X] = 0 if 0 in cs else int(cl_lab[min(cs, key=lambda c: (cl_age[c], cl_lab[c]))])
            new_age[X] = min(float(cl_age[c]) for c in cs)
            alive = sorted((c for c in cs if cl_rec[c] >= 0), key=lambda c: (cl_age[c], cl_lab[c]), reverse=True)
            persistent: dict[int, bool] = {}
            survivor = -1
            for c in alive:  # youngest first
                key_c = (cl_age[c], cl_lab[c])
                partners = [d for d in cs if d != c and
                            (cl_rec[d] < 0 or (cl_age[d], cl_lab[d]) < key_c or persistent.get(d, False))]
                if not partners:
                    survivor = c
                    continue
                rec = records[cl_rec[c]]
                rec["death_sigma"] = float(sigmas[j])
                rec["merged_with"] = "outside" if 0 in partners else "component"
                if sigmas[j] - rec["birth_sigma"] >= thr:
                    tr = time.perf_counter()
                    if keep_bounded:
                        ii, aa, bb = np.nonzero(free_prev & (clcell_prev == c))
                        rec["extent"] = (int(aa.min()), int(aa.max()), int(bb.min()), int(bb.max()), np.unique(ii))
                    nidx, sn = substep()
                    pa = np.array(partners)

                    def meets(free_t, with_boundary=True):
                        _, _, _, cpt = layer_graph(free_t, False, with_boundary=with_boundary)
                        return bool(np.any(cpt[pa] == cpt[c]))

                    if not meets(free_cur, with_boundary=False):
                        rec["boundary_death"] = True
                    lo_t, hi_t = float(sigmas[j - 1]), float(sigmas[j])
                    for _ in range(refine_iterations):
                        mid = 0.5 * (lo_t + hi_t)
                        free_t = free_cur.copy()
                        free_t.ravel()[nidx[sn > mid]] = False
                        if meets(free_t):
                            hi_t = mid
                        else:
                            lo_t = mid
                    rec["death_sigma"] = hi_t
                    t_refine += time.perf_counter() - tr
                persistent[c] = rec["death_sigma"] - rec["birth_sigma"] >= thr
            new_rec[X] = cl_rec[survivor] if survivor >= 0 else -1
        cl_lab, cl_rec, cl_age = new_lab, new_rec, new_age
        if keep_bounded:
            lab_glab = cl_lab[cl_of_lab]
            lab_glab[0] = 0
            glab = lab_glab[lab]
            nz = np.flatnonzero(glab)
            bounded.append((nz.astype(np.int64), glab.ravel()[nz].astype(np.int64)))
        clcell_prev = clcell
        free_prev = free_cur
        sd_prev, sd_cur = sd_cur, sd_prev
    return dict(records=records, bounded=bounded, lookup=lookup_free, n_vanished=n_vanished,
                t_sweep=time.perf_counter() - t0 - t_refine, t_refine=t_refine, thr=thr)


def _birth_spec(S: GridSpec, rec: dict, err: float, f: int, pad: int, radius=None) -> GridSpec | None:
    """A grid ``f`` times finer in x, y, theta and sigma around the birth cell of ``rec`` (``pad`` coarse
    cells each way in x and y, and in theta as many steps as move the farthest finger by ``pad`` xy steps
    (``radius``: its distance coefficients), at least ``pad``; its edges count as outside) over sigma in
    [birth - 2 err - step, birth + err + 2 steps]: it holds the young cage, whose smallest opening it
    resolves better."""
    i, a, b = rec["birth_cell"]
    pad_t = pad if radius is None else min(_theta_pad(S, radius, rec["birth_sigma"], pad), (S.n_theta - 2) // 2)
    a_lo, a_hi = max(0, a - pad), min(S.nx - 1, a + pad)
    b_lo, b_hi = max(0, b - pad), min(S.ny - 1, b + pad)
    lo = max(S.sigma_min, rec["birth_sigma"] - 2 * err - S.sigma_step)
    hi = min(S.sigma_top, rec["birth_sigma"] + err + 2 * S.sigma_step)
    step = S.sigma_step / f
    layers = int(math.floor((hi - lo) / step + 1e-9)) + 1
    if layers < 3 or min(a_hi - a_lo, b_hi - b_lo) < 2 or 2 * pad_t >= S.n_theta - 1:
        return None
    return GridSpec(x_min=S.x_min + a_lo * S.xy_step, y_min=S.y_min + b_lo * S.xy_step,
                    nx=(a_hi - a_lo) * f + 1, ny=(b_hi - b_lo) * f + 1, xy_step=S.xy_step / f,
                    theta_period=S.theta_period, theta_steps=S.theta_steps * f, sigma_min=lo, sigma_step=step,
                    sigma_layers=layers, raster_factor=S.raster_factor // f,
                    theta_min=S.theta_min + (i - pad_t) * S.theta_step, theta_count=2 * pad_t * f + 1)


def _death_spec(S: GridSpec, rec: dict, err: float, f: int, max_cells: float, pad: int = _DEATH_PAD,
                pad_t: int | None = None) -> GridSpec | None:
    """A grid ``f`` times finer around the whole cage of ``rec`` (its extent just before it dies, plus
    ``pad`` coarse cells in x and y and ``pad_t`` (default ``pad``) in theta; the edges count as outside)
    over sigma in [birth - 2 err - step, death + 2 err + step]; None when that holds more than ``max_cells``
    cells."""
    a_lo, a_hi, b_lo, b_hi, ths = rec["extent"]
    pad_t = pad if pad_t is None else int(pad_t)
    a_lo, b_lo = max(0, a_lo - pad), max(0, b_lo - pad)
    a_hi, b_hi = min(S.nx - 1, a_hi + pad), min(S.ny - 1, b_hi + pad)
    N = S.n_theta
    occ = np.zeros(N, bool)
    occ[ths] = True
    theta_min, count = 0.0, None
    if not occ.all():  # the window: the complement of the largest circular gap of unoccupied theta
        gap = ~occ
        start = int(np.nonzero(gap)[0][0])
        run, best_len, best_end = 0, 0, 0
        for k, g in enumerate(np.r_[np.roll(gap, -start), np.roll(gap, -start)]):
            run = run + 1 if g else 0
            if run > best_len:
                best_len, best_end = run, k
        span = N - min(best_len, N)
        if span + 2 * pad_t < N - 1:
            theta_min = ((start + best_end + 1) % N - pad_t) * S.theta_step
            count = (span - 1 + 2 * pad_t) * f + 1
    lo = max(S.sigma_min, rec["birth_sigma"] - 2 * err - S.sigma_step)
    hi = min(S.sigma_top, rec["death_sigma"] + 2 * err + S.sigma_step)
    step = S.sigma_step / f
    layers = int(math.floor((hi - lo) / step + 1e-9)) + 1
    nth = count if count is not None else S.theta_steps * f
    cells = ((a_hi - a_lo) * f + 1) * ((b_hi - b_lo) * f + 1) * nth * layers
    if layers < 3 or cells > max_cells:
        return None
    return GridSpec(x_min=S.x_min + a_lo * S.xy_step, y_min=S.y_min + b_lo * S.xy_step,
                    nx=(a_hi - a_lo) * f + 1, ny=(b_hi - b_lo) * f + 1, xy_step=S.xy_step / f,
                    theta_period=S.theta_period, theta_steps=S.theta_steps * f, sigma_min=lo, sigma_step=step,
                    sigma_layers=layers, raster_factor=S.raster_factor // f, theta_min=theta_min,
                    theta_count=count)


def _theta_pad(S: GridSpec, radius, sigma: float, pad: int) -> int:
    """Theta steps (at least ``pad``) that move the farthest finger at opening ``sigma`` by ``pad`` xy steps:
    a box padded by ``pad`` cells is as wide in theta as in x and y, whatever the theta step."""
    R = radius[0] + radius[1] * sigma
    return max(pad, int(math.ceil(pad * S.xy_step / (R * S.theta_step) - 1e-9)))


def _refine_death(ev: CageEvent, rec: dict, spec: GridSpec, gripper, rast, min_persistence, refine_iterations,
                  err_c, f, max_cells, gain, radius, rate_max, hr, turning) -> CageEvent:
    """Re-sweep a whole cage on a finer grid around it; return the event with the refined death (or ``ev``
    when the cage is too large for ``max_cells`` or is not found). A cage that dies by reaching the edge of
    that box (its extent on the fine grid exceeds the coarse one: a merge with a big neighbour whose saddle
    lies beyond the pad, or a flat valley) is swept again in a box with twice the pad, and again, while the
    box fits ``max_cells``; only then is the coarse death kept. The same sweep refines the birth when the
    local birth refinement could not (a young cage elongated beyond its small box)."""
    err0 = max(err_c(rec["birth_sigma"]), ev.death_error)
    base_t = _theta_pad(spec, radius, ev.death_sigma, _DEATH_PAD)
    edge = None  # (grow, record, err_f) of the largest box in which the cage reached the edge
    for grow in (1, 2, 4):
        sub = _death_spec(spec, rec, err0, f, max_cells, pad=_DEATH_PAD * grow, pad_t=base_t * grow)
        if sub is None:
            # Out of budget. An escape (a merge with the outside on the coarse grid) leads out of any box:
            # there, reaching the edge of a box grown beyond the cage's coarse extent by twice the pad is the
            # escape itself (pear: 42.652 mm at pad 8 vs 42.695 mm at pad 16, where it no longer touches it).
            if edge is not None and edge[0] >= 2 and ev.merged_with == "outside":
                best, err_f = edge[1], edge[2]
                break
            return ev
        out = _sweep(sub, gripper, rast, min_persistence, refine_iterations, keep_bounded=False)
        err_f = _error_function(sub, gain, radius, rate_max, hr, turning)
        cands = [r for r in out["records"] if not r["vanished"] and r["death_sigma"] is not None
                 and abs(r["birth_sigma"] - ev.birth_sigma) <= ev.birth_error + err_f(r["birth_sigma"])
                 and abs(r["death_sigma"] - ev.death_sigma) <= ev.death_error + err_f(r["death_sigma"])
                 and r["death_sigma"] - r["birth_sigma"] >= out["thr"]]
        if not cands:
            log.info("death refinement did not find the cage born at sigma=%.5f", ev.birth_sigma)
            return ev
        best = min(cands, key=lambda r: abs(r["birth_sigma"] - ev.birth_sigma))
        if not best["boundary_death"]:
            break
        edge = (grow, best, err_f)
        log.info("cage born at sigma=%.5f reached the edge of its death box (pad %d): growing it",
                 ev.birth_sigma, _DEATH_PAD * grow)
    else:
        if not (edge[0] >= 2 and ev.merged_with == "outside"):
            return ev
        best, err_f = edge[1], edge[2]
    birth = dict(birth_sigma=ev.birth_sigma, birth_pose=ev.birth_pose, birth_error=ev.birth_error,
                 refined=ev.refined)
    eb = err_f(best["birth_sigma"])
    if not ev.refined and eb < ev.birth_error:
        birth = dict(birth_sigma=best["birth_sigma"], birth_pose=best["birth_pose"], birth_error=eb, refined=True)
    return CageEvent(death_sigma=best["death_sigma"], merged_with=ev.merged_with, label=ev.label,
                     boundary_death=False, death_error=err_f(best["death_sigma"]), death_refined=True, **birth)


def _polish_birth(ev: CageEvent, gripper, esd: _ExactSD, spec: GridSpec, radius, hr: float,
                  gain: float = 1.0) -> CageEvent:
    """Continuous polish of a cage's birth (sigma and pose; the grid only places it within its error, and
    along a flat valley of the grasp, e.g. the pear's, rotating the gripper by 0.2 rad raises sigma by 0.1 mm,
    so the lowest cell can sit anywhere along it). From the birth cell, free a little above its birth sigma,
    minimise sigma over (x, y, theta, sigma) with every finger's exact signed distance to the dense polygon
    kept non-negative (SLSQP), inside a box of +-6 coarse cells. The result replaces the grid birth only
    when it is free and a straight free path (or the pose moved at the start's sigma, then closed) joins it
    to the start: it then lies in the cage's component and its sigma is an upper bound of the cage's lowest
    opening (an estimate of it when SLSQP converged), while the grid's birth minus its error is a lower bound:
    the stated error becomes the width of that interval (one-sided: the true value can only be lower)."""
    from scipy.optimize import minimize
    err = float(ev.birth_error)
    R = max(float(radius[0] + radius[1] * ev.birth_sigma), 1e-6)  # theta scaled by the finger distance
    P = float(spec.theta_period)

    def fingers(V: np.ndarray) -> np.ndarray:
        V = np.atleast_2d(V)
        poses = np.c_[V[:, 0], V[:, 1], V[:, 2] / R]
        return np.asarray(gripper.fingers(poses, V[:, 3])).reshape(V.shape[0], -1, 2)

    def gap(v: np.ndarray) -> np.ndarray:
        return esd(fingers(v)[0])

    hjac = 1e-7

    def gap_jac(v: np.ndarray) -> np.ndarray:
        """d gap / d v (K, 4): the distance gradient at each finger times the finger's motion (central
        differences of gripper.fingers, exact for its smooth kinematics)."""
        V = np.vstack([v + hjac * np.eye(4), v - hjac * np.eye(4)])
        F = fingers(V)  # (8, K, 2)
        J = (F[:4] - F[4:]) / (2 * hjac)  # (4, K, 2)
        _, gr = esd.grad(fingers(v)[0])
        return np.einsum("kc,ikc->ki", gr, J)

    # the sweep's free test is the raster's (nearest pixel): up to half a pixel diagonal off the exact one,
    # so the start (a free cell) and the path back to it may be inside the exact polygon by that much
    slack = 0.75 * hr
    x0, y0, th0 = (float(u) for u in ev.birth_pose)
    start = None
    for tol in (0.0, slack):  # strictly free if raising sigma can make it so, else within the raster's slack
        for k in (0.0, 0.25, 0.5, 1.0, 2.0):
            v = np.array([x0, y0, th0 * R, ev.birth_sigma + k * err])
            if float(gap(v).min()) > -tol:
                start = v
                break
        if start is not None:
            break
    if start is None:
        log.debug("polish %.5f: the birth cell is not free", ev.birth_sigma)
        return ev
    box = 6 * spec.xy_step
    lo_s = max(spec.sigma_min, ev.birth_sigma - 3 * err)
    bounds = [(start[0] - box, start[0] + box), (start[1] - box, start[1] + box),
              (start[2] - box, start[2] + box), (lo_s, start[3] + err)]
    v = start
    for _ in range(2):  # a warm restart when the first run ends off the constraints (SLSQP line search)
        try:
            res = minimize(lambda v: v[3], v, jac=lambda v: np.array([0.0, 0.0, 0.0, 1.0]), method="SLSQP",
                           bounds=bounds, constraints=[dict(type="ineq", fun=gap, jac=gap_jac)],
                           options=dict(maxiter=200, ftol=1e-11))
        except (ValueError, np.linalg.LinAlgError) as exc:
            log.debug("polish %.5f: %s", ev.birth_sigma, exc)
            return ev
        v = np.clip(np.array(res.x, float), [b[0] for b in bounds], [b[1] for b in bounds])
        if res.success and float(gap(v).min()) > -1e-3 * slack:
            break
    for _ in range(40):  # SLSQP ends on the constraint to round-off: lift sigma until free
        if float(gap(v).min()) > -1e-3 * slack:
            break
        v[3] += 1e-9
    else:
        log.debug("polish %.5f: SLSQP ended inside the object (%s)", ev.birth_sigma, res.message)
        return ev
    if not (v[3] <= start[3] + err and v[3] >= lo_s):
        log.debug("polish %.5f: sigma %.6f out of its window", ev.birth_sigma, v[3])
        return ev

    def free_path(a: np.ndarray, b: np.ndarray) -> bool:
        n = 64
        for _ in range(3):
            t = np.linspace(0.0, 1.0, n)[:, None]
            F = fingers(a + t * (b - a))
            step = float(np.max(np.linalg.norm(np.diff(F, axis=0), axis=-1))) if n > 1 else 0.0
            if step <= hr or n >= 4096:
                break
            n = min(4096, int(math.ceil(n * step / hr)) + 1)
        return bool(np.all(esd(F.reshape(-1, 2)) > -slack))

    corner = np.array([v[0], v[1], v[2], start[3]])
    if not (free_path(start, v) or (free_path(start, corner) and free_path(corner, v))):
        log.info("birth polish of the cage born at sigma=%.5f: no free path back to its cell", ev.birth_sigma)
        return ev
    if not (v[3] <= ev.birth_sigma or res.success):
        log.debug("polish %.5f: SLSQP did not converge (%s)", ev.birth_sigma, res.message)
        return ev
    pose = (float(v[0]), float(v[1]), float((v[2] / R) % P))
    # the cage's lowest opening lies in [grid birth - grid error, v[3]]: v[3] is in the component, the grid
    # error bounds how far below the grid's birth it can be; so the one-sided error of v[3] is the width of
    # that interval (at least the raster's half pixel), never more than the grid's
    floor = gain * hr / math.sqrt(2)
    error = err if v[3] > ev.birth_sigma else max(float(v[3]) - (ev.birth_sigma - err), floor)
    return dataclasses.replace(ev, birth_sigma=float(v[3]), birth_pose=pose, birth_error=min(error, err),
                               polished=True)


def _merge_duplicates(events: list, period: float, radius, tol_sigma: float = 1e-6,
                      tol_pose: float = 1e-4) -> tuple[list, int]:
    """Drop cages whose polished birth is the configuration of another polished cage (sigma within
    ``tol_sigma``, pose within ``tol_pose`` m with theta scaled by the finger distance, modulo the period).
    Both are joined by free paths below their deaths to that one configuration, so the grid split one true
    component in two (a thin passage it did not resolve); the true component joins the outside or another
    cage as soon as either part does, so the one with the earlier death is kept (text-glyph-0 grown 5 mm,
    two-finger: two cages born at 18.257 mm at the same pose, dying at 27.34 and 28.02 mm). Returns (events,
    number dropped)."""
    keep: list = []
    dropped = 0
    for e in events:
        dup = None
        if e.polished:
            R = radius[0] + radius[1] * e.birth_sigma
            for k, o in enumerate(keep):
                if not o.polished or abs(o.birth_sigma - e.birth_sigma) > tol_sigma:
                    continue
                dth = (e.birth_pose[2] - o.birth_pose[2] + period / 2) % period - period / 2
                if math.hypot(e.birth_pose[0] - o.birth_pose[0], e.birth_pose[1] - o.birth_pose[1]) \
                        + R * abs(dth) <= tol_pose:
                    dup = k
                    break
        if dup is None:
            keep.append(e)
            continue
        dropped += 1
        o = keep[dup]
        end_o = math.inf if o.death_sigma is None else o.death_sigma
        end_e = math.inf if e.death_sigma is None else e.death_sigma
        log.info("cages born at sigma=%.6f (deaths %s, %s) are one component the grid split: keeping the "
                 "earlier death", e.birth_sigma, o.death_sigma, e.death_sigma)
        if end_e < end_o:
            keep[dup] = e
    return keep, dropped


def brute_force_cages(contour, gripper, spec: GridSpec | None = None, *, min_persistence: float = 2.0,
                      refine_factor: int = 4, death_factor: int = 2, death_max_cells: float = 2.5e7,
                      refine_iterations: int = 7, polish: bool = True, relative_error: float | None = None,
                      max_factor: int = 16) -> BruteForceResult:
    """Sweep the sublevel sets F_c of free space (see the module docstring) and return the persistent cages.

    contour: the point-finger contour (object frame, m); gripper: a :class:`planner.grippers.Gripper`;
    spec: the coarse grid (default :meth:`GridSpec.auto`). min_persistence: minimum lifetime of a reported
    cage in sigma steps. refine_factor: local refinement of every cage's birth on a grid that many times
    finer (1 = none; must divide ``spec.raster_factor``). death_factor: refinement of every death by a
    re-sweep of the whole cage on a grid that many times finer (1 = none; must divide ``raster_factor``),
    skipped for a cage whose box would exceed ``death_max_cells`` cells. refine_iterations: bisection steps
    that place a death inside its sigma step. polish: the continuous polish of every birth (sigma and pose,
    :func:`_polish_birth`). relative_error: when set (e.g. 0.25), a cage whose birth + death error exceeds
    that fraction of its depth is refined again on local grids twice as fine (birth and death separately,
    whichever error exceeds half of that budget), up to ``max_factor`` times the coarse grid (a divisor of
    ``raster_factor``) and within ``death_max_cells`` (a death whose whole cage does not fit the budget at
    ``death_factor`` is re-swept at half that factor, down to 2); the errors stated are those of the grids
    used."""
    t_start = time.perf_counter()
    if spec is None:
        spec = GridSpec.auto(contour, gripper)
    if not isinstance(spec, GridSpec):
        raise TypeError(f"spec must be a GridSpec, got {type(spec).__name__}")
    if not spec.periodic:
        raise ValueError("the sweep grid must cover the whole symmetry period (theta_count None)")
    if spec.sigma_top > gripper.sigma_max * (1 + 1e-9):
        raise ValueError(f"grid top sigma {spec.sigma_top!r} exceeds the gripper's sigma_max "
                         f"{gripper.sigma_max!r}")
    if min_persistence < 0:
        raise ValueError(f"min_persistence must be non-negative, got {min_persistence!r}")
    f = int(refine_factor)
    if f < 1 or f != refine_factor or spec.raster_factor % f:
        raise ValueError(f"refine_factor must be a positive integer dividing raster_factor "
                         f"{spec.raster_factor}, got {refine_factor!r}")
    if death_factor < 1 or int(death_factor) != death_factor or spec.raster_factor % int(death_factor):
        raise ValueError(f"death_factor must be a positive integer dividing raster_factor "
                         f"{spec.raster_factor}, got {death_factor!r}")
    death_factor = int(death_factor)
    if abs(spec.theta_period - gripper.symmetry_period) > 1e-12:
        raise ValueError(f"grid theta period {spec.theta_period!r} differs from the gripper's symmetry period "
                         f"{gripper.symmetry_period!r}")
    if spec.theta_period < 2 * math.pi - 1e-12:
        _check_symmetry(gripper, spec.theta_period, np.linspace(spec.sigma_min, spec.sigma_top, 4))

    t0 = time.perf_counter()
    hr = spec.xy_step / spec.raster_factor
    gain, radius, rate_max = _gripper_rates(gripper, spec.sigmas)
    poly = _dense_polygon(contour, spacing=min(4 * hr, spec.xy_step / 2))
    rast = _Raster(poly, (spec.x_min, spec.y_min), hr, band=1.5 * rate_max * spec.sigma_step + 4 * hr)
    turning = _Turning(poly)  # the outline's curvature at the scale of a finger's sigma step (error model)
    esd = _ExactSD(poly) if polish else None
    t_raster = time.perf_counter() - t0

    coarse = _sweep(spec, gripper, rast, min_persistence, refine_iterations, keep_bounded=True)
    err_c = _error_function(spec, gain, radius, rate_max, hr, turning)
    events: list[CageEvent] = []
    n_noise = 0
    t_local = 0.0
    for rec in coarse["records"]:
        if rec["vanished"]:
            continue
        end = rec["death_sigma"] if rec["death_sigma"] is not None else spec.sigma_top
        if end - rec["birth_sigma"] < coarse["thr"]:
            n_noise += 1
            continue
        ev = CageEvent(birth_sigma=rec["birth_sigma"], birth_pose=rec["birth_pose"],
                       death_sigma=rec["death_sigma"], merged_with=rec["merged_with"], label=rec["label"],
                       boundary_death=rec["boundary_death"], birth_error=err_c(rec["birth_sigma"]),
                       death_error=err_c(end), refined=False)
        if rec["boundary_death"]:
            log.warning("cage born at sigma=%.5f reached the x/y box boundary at sigma=%.5f: grow the margin",
                        rec["birth_sigma"], rec["death_sigma"])
        tl = time.perf_counter()
        if f > 1:
            ev = _refine(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, rate_max, err_c,
                         f, gain, radius, hr, turning)
        if death_factor > 1 and rec["extent"] is not None and ev.death_sigma is not None and not ev.boundary_death:
            ev = _refine_death(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, err_c,
                               death_factor, death_max_cells, gain, radius, rate_max, hr, turning)
        if relative_error is not None and ev.death_sigma is not None and not ev.boundary_death:
            # finer local grids until the cage's error (birth + death) is at most relative_error of its depth
            fb, fd = f, death_factor
            death_stuck = False
            if (not ev.death_refined and death_factor > 2 and rec["extent"] is not None
                    and ev.birth_error + ev.death_error > relative_error * (ev.death_sigma - ev.birth_sigma)):
                # the whole cage did not fit the budget at death_factor: a coarser re-sweep may
                ff = death_factor // 2
                while ff >= 2 and not ev.death_refined:
                    ev = _refine_death(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, err_c,
                                       ff, death_max_cells, gain, radius, rate_max, hr, turning)
                    ff //= 2
                death_stuck = not ev.death_refined
            while True:
                depth = ev.death_sigma - ev.birth_sigma
                budget = relative_error * depth
                if ev.birth_error + ev.death_error <= budget or depth <= 0:
                    break
                grew = False
                # the birth takes the whole remaining budget once the death cannot be refined further
                birth_budget = budget - ev.death_error if death_stuck else budget / 2
                if (ev.birth_error > birth_budget and 2 * fb <= max_factor
                        and spec.raster_factor % (2 * fb) == 0):
                    fb *= 2
                    grew = True
                    ev = _refine(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, rate_max,
                                 err_c, fb, gain, radius, hr, turning)
                if (ev.death_error > budget / 2 and rec["extent"] is not None and 2 * fd <= max_factor
                        and spec.raster_factor % (2 * fd) == 0 and not death_stuck):
                    fd *= 2
                    grew = True
                    before = ev.death_error
                    ev = _refine_death(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, err_c,
                                       fd, death_max_cells, gain, radius, rate_max, hr, turning)
                    death_stuck = not ev.death_error < before  # out of budget or not found: finer will not do
                if not grew:
                    break
        if polish:
            ev = _polish_birth(ev, gripper, esd, spec, radius, hr, gain)
        t_local += time.perf_counter() - tl
        events.append(ev)
    events.sort(key=lambda e: e.birth_sigma)
    events, n_dup = _merge_duplicates(events, spec.theta_period, radius)
    timings = {"raster": t_raster, "sweep": coarse["t_sweep"], "refine": coarse["t_refine"] + t_local,
               "total": time.perf_counter() - t_start}
    log.info("brute force: %d cells, %d births, %d persistent, %.2f s", spec.n_cells, len(coarse["records"]),
             len(events), timings["total"])
    return BruteForceResult(events=events, spec=spec, timings_s=timings, n_births=len(coarse["records"]),
                            n_noise=n_noise, n_vanished=coarse["n_vanished"], n_duplicates=n_dup, _error_fn=err_c,
                            _bounded=tuple(coarse["bounded"]), _lookup=coarse["lookup"])


def _refine(ev: CageEvent, rec: dict, spec: GridSpec, gripper, rast, min_persistence, refine_iterations,
            rate_max, err_c, f, gain, radius, hr, turning) -> CageEvent:
    """Re-sweep the birth of one cage on a finer local grid; return the event with the refined birth (or
    ``ev`` unchanged if the local sweep does not find it)."""
    eb = err_c(ev.birth_sigma)
    best = None
    # first a fine small box; if the young cage leaves it at once (flat valleys), a wider, coarser one
    for ff, pad in ((f, _BIRTH_PAD), (f // 2, 2 * _BIRTH_PAD)):
        if ff < 2:
            break
        sub = _birth_spec(spec, rec, eb, ff, pad, radius)
        if sub is None:
            continue
        out = _sweep(sub, gripper, rast, min_persistence, refine_iterations, keep_bounded=False)
        err_f = _error_function(sub, gain, radius, rate_max, hr, turning)
        # The young cage soon reaches the edge of the small box, so lifetimes mean nothing here: take the
        # lowest birth within the error window (fragments of one basin are born at nearly the same sigma).
        for r in out["records"]:
            ef = err_f(r["birth_sigma"])
            if not ev.birth_sigma - eb - ef <= r["birth_sigma"] <= ev.birth_sigma + ef:
                continue
            if best is None or r["birth_sigma"] < best["birth_sigma"]:
                best = r
        if best is not None:
            break
    if best is None:
        log.info("refinement did not find the cage born at sigma=%.5f; keeping the coarse birth", ev.birth_sigma)
        return ev
    return CageEvent(birth_sigma=best["birth_sigma"], birth_pose=best["birth_pose"], death_sigma=ev.death_sigma,
                     merged_with=ev.merged_with, label=ev.label, boundary_death=ev.boundary_death,
                     birth_error=err_f(best["birth_sigma"]), death_error=ev.death_error, refined=True,
                     death_refined=ev.death_refined)
