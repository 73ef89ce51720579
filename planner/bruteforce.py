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
  separately. In this mode the death re-sweeps follow components (``track_escape`` sweeps,
  :func:`planner.bruteforce_refine.refine_death`): their sigma window comes from the errors the birth and
  death have by then; a coarse cage that the finer grid resolves into a group of cages (whose first merges
  are internal, so no fine record dies within the coarse death's error) takes as its death the group's
  merge with the outside, or with the component of the coarse partner it died into, followed through the
  group's merges (:attr:`CageEvent.group_death_sigma`: the first of those); a cage too large for
  ``death_max_cells`` over its whole life is swept over a window around its death only, told apart from
  its partner by the coarse labels at the window's lowest layer. The error stated is the fine grid's at
  the refined sigma (the error grows with sigma, so it also covers the group's merges below it). The
  default path (``relative_error`` None) is unchanged.

Grid error (:attr:`CageEvent.birth_error`, :attr:`CageEvent.death_error`, :meth:`BruteForceResult.error_at`):
a cell centre is at most half a cell diagonal away from the true grasp or puncture configuration, which moves a
finger by at most
``xy_step/sqrt(2) + R(sigma) * theta_step/2`` (R: the largest finger distance from the palm centre). Undoing
that move by opening costs ``G`` times as much sigma, ``G = 1 / (slowest finger opening rate |d f/d sigma|)``
(1 for the equilateral gripper, 2 for the two-finger gripper), assuming the fingers open roughly along their
contact normals. A finger that does not open (the parallel jaw's bar) cannot be backed off by opening: the palm
must move back, which displaces the opening fingers by as much again, so G doubles for such grippers
(parallel jaw: 2; see :func:`planner.bruteforce_grid.gripper_rates`). The raster half-pixel and the sub-step
interpolation (bounded at sharp corners by the finger's step itself, see
:func:`planner.bruteforce_grid.error_function`) are added on top.

Modules: :mod:`planner.bruteforce_geometry` (dense polygon, signed distance, raster),
:mod:`planner.bruteforce_grid` (:class:`GridSpec`, the gripper's rates, the error model),
:mod:`planner.bruteforce_sweep` (the sweep), :mod:`planner.bruteforce_refine` (refinement, polish,
duplicates), :mod:`planner.bruteforce_result` (:class:`CageEvent`, :class:`BruteForceResult`); this one
runs them (:func:`brute_force_cages`) and re-exports the public names.
"""
from __future__ import annotations

import logging
import math
import time

import numpy as np

from .bruteforce_geometry import ExactSD, Raster, Turning, dense_polygon
from .bruteforce_grid import GridSpec, check_symmetry, error_function, gripper_rates
from .bruteforce_refine import merge_duplicates, polish_birth, refine_birth, refine_death
from .bruteforce_result import BruteForceResult, CageEvent
from .bruteforce_sweep import sweep

__all__ = ["GridSpec", "CageEvent", "BruteForceResult", "brute_force_cages"]

log = logging.getLogger(__name__)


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
    :func:`planner.bruteforce_refine.polish_birth`). relative_error: when set (e.g. 0.25), a cage whose
    birth + death error exceeds that fraction of its depth is refined again on local grids twice as fine
    (birth and death separately, whichever error exceeds half of that budget), up to ``max_factor`` times the
    coarse grid (a divisor of ``raster_factor``) and within ``death_max_cells`` (a death whose whole cage does
    not fit the budget at ``death_factor`` is re-swept at half that factor, down to 2); the errors stated are
    those of the grids used."""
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
        check_symmetry(gripper, spec.theta_period, np.linspace(spec.sigma_min, spec.sigma_top, 4))

    t0 = time.perf_counter()
    hr = spec.xy_step / spec.raster_factor
    gain, radius, rate_max = gripper_rates(gripper, spec.sigmas)
    poly = dense_polygon(contour, spacing=min(4 * hr, spec.xy_step / 2))
    rast = Raster(poly, (spec.x_min, spec.y_min), hr, band=1.5 * rate_max * spec.sigma_step + 4 * hr)
    turning = Turning(poly)  # the outline's curvature at the scale of a finger's sigma step (error model)
    esd = ExactSD(poly) if polish else None
    t_raster = time.perf_counter() - t0

    coarse = sweep(spec, gripper, rast, min_persistence, refine_iterations, keep_bounded=True)
    err_c = error_function(spec, gain, radius, rate_max, hr, turning)
    events: list[CageEvent] = []
    n_noise = 0
    t_local = 0.0
    recs = coarse["records"]
    for rec in recs:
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
            ev = refine_birth(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, rate_max, err_c,
                              f, gain, radius, hr, turning)
        # the coarse births of the cages in the component this one dies into (followed on finer grids)
        partners = None
        cb = coarse["bounded"] if relative_error is not None else None
        if relative_error is not None and rec["merged_with"] == "component":
            partners = [(recs[k - 1]["birth_sigma"], recs[k - 1]["birth_pose"], err_c(recs[k - 1]["birth_sigma"]))
                        for k in rec.get("partner_labels", ()) if k > 0]
        if death_factor > 1 and rec["extent"] is not None and ev.death_sigma is not None and not ev.boundary_death:
            ev = refine_death(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, err_c,
                              death_factor, death_max_cells, gain, radius, rate_max, hr, turning,
                              follow=relative_error is not None, partners=partners, coarse_bounded=cb)
        if relative_error is not None and ev.death_sigma is not None and not ev.boundary_death:
            # finer local grids until the cage's error (birth + death) is at most relative_error of its depth
            fb, fd = f, death_factor
            death_stuck = False
            if (not ev.death_refined and death_factor > 2 and rec["extent"] is not None
                    and ev.birth_error + ev.death_error > relative_error * (ev.death_sigma - ev.birth_sigma)):
                # the whole cage did not fit the budget at death_factor: a coarser re-sweep may
                ff = death_factor // 2
                while ff >= 2 and not ev.death_refined:
                    ev = refine_death(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, err_c,
                                      ff, death_max_cells, gain, radius, rate_max, hr, turning, follow=True,
                                      partners=partners, coarse_bounded=cb)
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
                    ev = refine_birth(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, rate_max,
                                      err_c, fb, gain, radius, hr, turning)
                if (ev.death_error > budget / 2 and rec["extent"] is not None and 2 * fd <= max_factor
                        and spec.raster_factor % (2 * fd) == 0 and not death_stuck):
                    fd *= 2
                    grew = True
                    before = ev.death_error
                    ev = refine_death(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, err_c,
                                      fd, death_max_cells, gain, radius, rate_max, hr, turning, follow=True,
                                      partners=partners, coarse_bounded=cb)
                    death_stuck = not ev.death_error < before  # out of budget or not found: finer will not do
                if not grew:
                    break
        if polish:
            ev = polish_birth(ev, gripper, esd, spec, radius, hr, gain)
        t_local += time.perf_counter() - tl
        events.append(ev)
    events.sort(key=lambda e: e.birth_sigma)
    events, n_dup = merge_duplicates(events, spec.theta_period, radius)
    timings = {"raster": t_raster, "sweep": coarse["t_sweep"], "refine": coarse["t_refine"] + t_local,
               "total": time.perf_counter() - t_start}
    log.info("brute force: %d cells, %d births, %d persistent, %.2f s", spec.n_cells, len(coarse["records"]),
             len(events), timings["total"])
    return BruteForceResult(events=events, spec=spec, timings_s=timings, n_births=len(coarse["records"]),
                            n_noise=n_noise, n_vanished=coarse["n_vanished"], n_duplicates=n_dup, _error_fn=err_c,
                            _bounded=tuple(coarse["bounded"]), _lookup=coarse["lookup"])
