"""Local refinement of the brute-force reference's cages (see :mod:`planner.bruteforce`): births and deaths
swept again on finer local grids around each cage, the continuous birth polish (SLSQP on the exact signed
distance), and the merging of cages whose polished births are one configuration. Sigma in m, poses
(x, y, theta) in the object frame.
"""
from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from .bruteforce_geometry import ExactSD
from .bruteforce_grid import GridSpec, error_function
from .bruteforce_result import CageEvent
from .bruteforce_sweep import sweep

__all__ = ["refine_birth", "refine_death", "polish_birth", "merge_duplicates"]

log = logging.getLogger("planner.bruteforce")  # the reference's one logger, as before the split (issue 12)

_BIRTH_PAD = 4  # half-width (coarse cells) of the first birth refinement box
_DEATH_PAD = 4  # coarse cells added around a cage's extent for its death refinement


# ---------------------------------------------------------------------------------------------- refinement
def refine_birth(ev: CageEvent, rec: dict, spec: GridSpec, gripper, rast, min_persistence, refine_iterations,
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
        out = sweep(sub, gripper, rast, min_persistence, refine_iterations, keep_bounded=False)
        err_f = error_function(sub, gain, radius, rate_max, hr, turning)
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
                     death_refined=ev.death_refined, group_death_sigma=ev.group_death_sigma)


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
                pad_t: int | None = None, window: tuple[float, float] | None = None) -> GridSpec | None:
    """A grid ``f`` times finer around the whole cage of ``rec`` (its extent just before it dies, plus
    ``pad`` coarse cells in x and y and ``pad_t`` (default ``pad``) in theta; the edges count as outside)
    over sigma in [birth - 2 err - step, death + 2 err + step] (or ``window``, m); None when that holds more
    than ``max_cells`` cells."""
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
    if window is not None:
        lo, hi = max(S.sigma_min, window[0]), min(S.sigma_top, window[1])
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


def refine_death(ev: CageEvent, rec: dict, spec: GridSpec, gripper, rast, min_persistence, refine_iterations,
                 err_c, f, max_cells, gain, radius, rate_max, hr, turning, follow: bool = False,
                 partners: list | None = None, coarse_bounded: list | None = None) -> CageEvent:
    """Re-sweep a whole cage on a finer grid around it; return the event with the refined death (or ``ev``
    when the cage is too large for ``max_cells`` or is not found). A cage that dies by reaching the edge of
    that box (its extent on the fine grid exceeds the coarse one: a merge with a big neighbour whose saddle
    lies beyond the pad, or a flat valley) is swept again in a box with twice the pad, and again, while the
    box fits ``max_cells``; only then is the coarse death kept. The same sweep refines the birth when the
    local birth refinement could not (a young cage elongated beyond its small box).

    follow (the cross-check's refinement, ``relative_error``): the sigma window is cut to the errors the
    birth and death have now (instead of twice the coarse death error each way), and for a cage that joins
    the outside on the coarse grid, the fine component of the record born at the coarse birth is followed
    through its merges to its merge with the outside (when the fine grid resolves the coarse cage into a
    group of cages, their first merges are internal: random-745's grasp 0 joins grasp 6's group at 35.4 mm
    and escapes at 36.06 mm): that sigma is the refined death, with the fine grid's error at it (the error
    grows with sigma, so it also bounds the group's internal merges below it); the record's own first merge,
    when earlier, is kept as ``group_death_sigma``. The record's own death is taken only when that escape is
    not found within the coarse death's error. Likewise for a cage that dies into
    another bounded component on the coarse grid (``partners``: the coarse births (sigma, pose, error) of
    the cages that component holds, see ``partner_labels`` of the sweep's records): the refined death is the
    first merge of the fine component with one holding a fine record born at a partner's birth. When the
    whole cage does not fit ``max_cells`` or is not found, it is swept over a window around its death only
    (:func:`_local_death`, with ``coarse_bounded``: the coarse sweep's per-layer labels)."""
    err0 = max(err_c(rec["birth_sigma"]), ev.death_error)
    window = None
    if follow:
        # the sigma window from the errors the cage's birth and death have now (the birth's from its local
        # refinement) and the fine grid's: it holds every fine record that _death_candidates can accept
        fine = dataclasses.replace(spec, nx=3, ny=3, xy_step=spec.xy_step / f, theta_steps=spec.theta_steps * f,
                                   sigma_step=spec.sigma_step / f, sigma_layers=2, raster_factor=spec.raster_factor // f,
                                   theta_min=0.0, theta_count=None)
        ef = error_function(fine, gain, radius, rate_max, hr, turning)
        window = (ev.birth_sigma - ev.birth_error - ef(ev.birth_sigma) - 2 * fine.sigma_step,
                  ev.death_sigma + ev.death_error + ef(ev.death_sigma + ev.death_error) + 2 * fine.sigma_step)
    base_t = _theta_pad(spec, radius, ev.death_sigma, _DEATH_PAD)

    def local() -> CageEvent:
        if not follow or coarse_bounded is None:
            return ev
        return _local_death(ev, rec, spec, gripper, rast, min_persistence, refine_iterations, f, max_cells,
                            ef, base_t, partners, coarse_bounded, error_function_of=lambda sub: error_function(
                                sub, gain, radius, rate_max, hr, turning))

    edge = None  # (grow, record, err_f, key) of the largest box in which the cage reached the edge
    for grow in (1, 2, 4):
        sub = _death_spec(spec, rec, err0, f, max_cells, pad=_DEATH_PAD * grow, pad_t=base_t * grow,
                          window=window)
        if sub is None:
            # Out of budget. An escape (a merge with the outside on the coarse grid) leads out of any box:
            # there, reaching the edge of a box grown beyond the cage's coarse extent by twice the pad is the
            # escape itself (pear: 42.652 mm at pad 8 vs 42.695 mm at pad 16, where it no longer touches it).
            if edge is not None and edge[0] >= 2 and ev.merged_with == "outside":
                _, best, err_f, death_key = edge
                break
            log.info("death refinement of the cage born at sigma=%.5f: the %dx re-sweep (pad %d) exceeds %.3g "
                     "cells", ev.birth_sigma, f, _DEATH_PAD * grow, max_cells)
            return local()
        out = sweep(sub, gripper, rast, min_persistence, refine_iterations, keep_bounded=False,
                    track_escape=follow)
        err_f = error_function(sub, gain, radius, rate_max, hr, turning)
        # the coarse death is a merge with the outside (or a partner): on the fine grid, that of the cage's
        # component, followed through its merges; the fine record's own death only when that is not found
        keys = [("death_sigma", "boundary_death")]
        if follow and ev.merged_with == "outside":
            keys.insert(0, ("escape_sigma", "escape_boundary"))
        if follow and ev.merged_with == "component" and partners:
            _partner_merges(ev, out, err_f, partners, spec, radius)
            keys.insert(0, ("partner_sigma", "partner_boundary"))
        for key in keys:
            cands = _death_candidates(ev, out, err_f, key[0])
            if cands:
                break
        death_key, edge_key = key
        if cands and death_key != "death_sigma":
            log.info("cage born at sigma=%.5f: its merges followed to the %s on the fine grid", ev.birth_sigma,
                     ev.merged_with)
        if not cands:
            log.info("death refinement did not find the cage born at sigma=%.5f", ev.birth_sigma)
            return local()
        best = min(cands, key=lambda r: abs(r["birth_sigma"] - ev.birth_sigma))
        if not best[edge_key]:
            break
        edge = (grow, best, err_f, death_key)
        log.info("cage born at sigma=%.5f reached the edge of its death box (pad %d): growing it",
                 ev.birth_sigma, _DEATH_PAD * grow)
    else:
        if not (edge[0] >= 2 and ev.merged_with == "outside"):
            return local()
        _, best, err_f, death_key = edge
    birth = dict(birth_sigma=ev.birth_sigma, birth_pose=ev.birth_pose, birth_error=ev.birth_error,
                 refined=ev.refined)
    eb = err_f(best["birth_sigma"])
    if not ev.refined and eb < ev.birth_error:
        birth = dict(birth_sigma=best["birth_sigma"], birth_pose=best["birth_pose"], birth_error=eb, refined=True)
    death = best[death_key]
    # a group on the fine grid: the cage's own first merge (with another cage of it) comes before
    group = None
    if death_key != "death_sigma" and best["death_sigma"] is not None and best["death_sigma"] < death - 1e-9:
        group = best["death_sigma"]
    return CageEvent(death_sigma=death, merged_with=ev.merged_with, label=ev.label, boundary_death=False,
                     death_error=err_f(death), death_refined=True, group_death_sigma=group, **birth)


def _fine_cells(S: GridSpec, sub: GridSpec, f: int, flat: np.ndarray) -> np.ndarray:
    """The cells of ``sub`` (``f`` times finer than ``S``) at the coarse cells ``flat`` ((theta, x, y) flat
    indices of ``S``), as flat indices of ``sub``; the ones outside it dropped."""
    i, rem = np.divmod(np.asarray(flat, np.int64), S.nx * S.ny)
    a, b = np.divmod(rem, S.ny)
    a = (a - int(round((sub.x_min - S.x_min) / S.xy_step))) * f
    b = (b - int(round((sub.y_min - S.y_min) / S.xy_step))) * f
    t = np.rint((S.theta_min + i * S.theta_step - sub.theta_min) / sub.theta_step).astype(np.int64) % sub.theta_steps
    ok = (a >= 0) & (a < sub.nx) & (b >= 0) & (b < sub.ny) & (t < sub.n_theta)
    return (t[ok] * sub.nx + a[ok]) * sub.ny + b[ok]


def _local_death(ev: CageEvent, rec: dict, spec: GridSpec, gripper, rast, min_persistence, refine_iterations,
                 f: int, max_cells: float, ef, base_t: int, partners, coarse_bounded: list,
                 error_function_of) -> CageEvent:
    """Refine the death of ``ev`` on a grid ``f`` times finer swept over a sigma window around its death only
    (its present death error and the fine grid's, each way), in the box of its whole cage (its extent plus
    two coarse cells, then four and eight if it reaches the box edge): for a cage too large for
    ``max_cells`` over its whole life. The cage and the
    component it dies into are the fine components, at the window's lowest layer, holding the cells the
    coarse sweep labels as them in its last layer before the death (``coarse_bounded``; ``rec`` and
    ``partner_labels``). The refined death is the first sigma at which one of the cage's fine components
    joins the outside (a coarse death ``merged_with`` "outside") or one of the partner's (a coarse death into
    a bounded component; when the box holds no bounded component of the partner's, the edge-connected
    component: the same assumption as the whole-cage re-sweep's, whose box edges count as outside), followed
    through their
    merges with the other cages in the window; its error is
    the fine grid's error there. Returns ``ev`` unchanged when the cells are ambiguous (one fine component
    holds cells of both), the cage is not found, or its death falls outside the present death error."""
    step_f = spec.sigma_step / f
    lo = ev.death_sigma - ev.death_error - ef(ev.death_sigma) - 2 * step_f
    hi = ev.death_sigma + ev.death_error + ef(ev.death_sigma + ev.death_error) + 2 * step_f
    jc = int(math.floor((rec["death_sigma"] - spec.sigma_min) / spec.sigma_step - 1e-9))
    if not (0 <= jc < len(coarse_bounded)):
        return ev
    flat, lab = coarse_bounded[jc]
    mine_c = flat[lab == rec["label"]]
    outside = ev.merged_with == "outside"
    plabels = [k for k in rec.get("partner_labels", ()) if k > 0]
    theirs_c = flat[np.isin(lab, plabels)] if not outside else flat[:0]
    if mine_c.size == 0 or (not outside and theirs_c.size == 0):
        return ev
    for grow in (0.5, 1, 2):  # the coarse merge is within a cell of the cage's extent: half the pad first
        pad, pad_t = int(_DEATH_PAD * grow), max(1, int(base_t * grow))
        sub = _death_spec(spec, rec, 0.0, f, max_cells, pad=pad, pad_t=pad_t, window=(lo, hi))
        if sub is None:
            log.info("local death refinement of the cage born at sigma=%.5f: the %dx window sweep (pad %d) exceeds "
                     "%.3g cells", ev.birth_sigma, f, pad, max_cells)
            return ev
        mine, theirs = _fine_cells(spec, sub, f, mine_c), _fine_cells(spec, sub, f, theirs_c)
        out = sweep(sub, gripper, rast, min_persistence, refine_iterations, keep_bounded=False, track_escape=True,
                    seeds=np.r_[mine, theirs])
        sr = out["seed_records"]
        sm, st = sr[:mine.size], sr[mine.size:]
        ours, part = set(sm[sm >= 0].tolist()), set(st[st >= 0].tolist())
        # no bounded component of the partner in the box at its lowest layer: the partner lies beyond the box
        # edge (or is connected to it), and joining it is joining the edge-connected component, as an escape
        via_edge = not outside and not part
        recs = out["records"]
        if not ours or ours & part or (not outside and not part and not via_edge):
            log.info("local death refinement of the cage born at sigma=%.5f: its fine components not told apart "
                     "(%d, %d, shared %d; seeds %d/%d of %d/%d coarse cells, %d/%d free)", ev.birth_sigma, len(ours),
                     len(part), len(ours & part), mine.size, theirs.size, mine_c.size, theirs_c.size,
                     int(np.sum(sm != -1)), int(np.sum(st != -1)))
            if not ours and grow < 2:
                continue  # its cells are on the box edge there: a wider box
            return ev
        escapes = [(recs[r]["escape_sigma"], recs[r]["escape_boundary"]) for r in ours
                   if recs[r]["escape_sigma"] is not None]
        esc = min(escapes) if escapes else None
        merges = sorted(m for r in ours for m in recs[r]["merges"])
        if outside or via_edge:
            death, at_edge = esc if esc is not None else (None, False)
        else:
            death = next((s_m for s_m, others, _ in merges if part.intersection(others)), None)
            at_edge = esc is not None and (death is None or esc[0] < death) and esc[1]
            if esc is not None and (death is None or esc[0] < death) and not esc[1]:
                return ev  # it joins the outside first: not the coarse cage's story
        if at_edge and grow < 2:
            continue
        if death is None or at_edge:
            return ev
        err_f = error_function_of(sub)
        if abs(death - ev.death_sigma) > ev.death_error + err_f(death):
            log.info("local death refinement of the cage born at sigma=%.5f: death %.5f outside the window",
                     ev.birth_sigma, death)
            return ev
        first = merges[0][0] if merges and merges[0][0] < death else None
        group = first if first is not None or len(ours) > 1 else None
        if group is None and ev.group_death_sigma is not None:
            group = ev.group_death_sigma
        log.info("cage born at sigma=%.5f: death %.5f +- %.5f from a %dx window sweep (%d fine components)",
                 ev.birth_sigma, death, err_f(death), f, len(ours))
        return dataclasses.replace(ev, death_sigma=death, death_error=err_f(death), death_refined=True,
                                   boundary_death=False, group_death_sigma=group)
    return ev


def _partner_merges(ev: CageEvent, out: dict, err_f, partners: list, spec: GridSpec, radius) -> None:
    """For each fine record (a ``track_escape`` sweep) born at ``ev``'s birth, store as ``partner_sigma``
    the first merge (m) of its component with one holding a record born at a partner's birth (sigma within
    the partner's coarse error plus the fine one, pose within three coarse cells), when its component has
    not reached the outside or the box edge before; ``partner_boundary`` is False (a merge inside the
    box)."""
    recs = out["records"]
    P = spec.theta_period

    def born_at(r, sigma, pose, err) -> bool:
        if abs(r["birth_sigma"] - sigma) > err + err_f(r["birth_sigma"]):
            return False
        R = radius[0] + radius[1] * sigma
        dth = (r["birth_pose"][2] - pose[2] + P / 2) % P - P / 2
        d = math.hypot(r["birth_pose"][0] - pose[0], r["birth_pose"][1] - pose[1]) + R * abs(dth)
        return d <= 3 * (spec.xy_step + R * spec.theta_step)

    held = {k for k, r in enumerate(recs) if not r["vanished"] and not r.get("pre")
            and any(born_at(r, *p) for p in partners)}
    for r in recs:
        r["partner_sigma"], r["partner_boundary"] = None, False
        if r["vanished"] or abs(r["birth_sigma"] - ev.birth_sigma) > ev.birth_error + err_f(r["birth_sigma"]):
            continue
        for s, others, _ in sorted(r.get("merges", ())):
            if any(o in held for o in others):
                if r.get("escape_sigma") is None or r["escape_sigma"] >= s:
                    r["partner_sigma"] = s
                break


def _death_candidates(ev: CageEvent, out: dict, err_f, key: str) -> list:
    """The fine sweep's persistent records that are ``ev``: born within the birth errors of ``ev``'s birth,
    with ``key`` ("death_sigma"; "escape_sigma" for the merge of its component with the outside,
    "partner_sigma" for its merge with a partner, see :func:`_partner_merges`) within the death errors of
    ``ev``'s death."""
    return [r for r in out["records"] if not r["vanished"] and not r.get("pre") and r.get(key) is not None
            and abs(r["birth_sigma"] - ev.birth_sigma) <= ev.birth_error + err_f(r["birth_sigma"])
            and abs(r[key] - ev.death_sigma) <= ev.death_error + err_f(r[key])
            and r[key] - r["birth_sigma"] >= out["thr"]]


def polish_birth(ev: CageEvent, gripper, esd: ExactSD, spec: GridSpec, radius, hr: float,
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


def merge_duplicates(events: list, period: float, radius, tol_sigma: float = 1e-6,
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
