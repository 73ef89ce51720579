"""The sweep of the brute-force reference (see :mod:`planner.bruteforce`, "Sweep" and "Sub-step sigma"):
sigma upward layer by layer over a :class:`planner.bruteforce_grid.GridSpec`, each layer's free cells
labelled (26 neighbours, the periodic theta seam glued), joined to the components below, births, merges
and deaths recorded with sub-step sigma (m) and deaths placed by bisection.
"""
from __future__ import annotations

import time

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .bruteforce_geometry import Raster
from .bruteforce_grid import GridSpec

__all__ = ["sweep"]

_FAR = np.float32(1.0)  # signed distance used beyond the raster (m): always "outside"
_STRUCT3 = np.ones((3, 3, 3), bool)  # 26-neighbour adjacency in (theta, x, y)


# ---------------------------------------------------------------------------------------------- the sweep
def sweep(S: GridSpec, gripper, rast: Raster, min_persistence: float, refine_iterations: int,
          keep_bounded: bool, track_escape: bool = False, seeds=None) -> dict:
    """Sweep the grid ``S``; returns records of every birth (dicts), per-layer bounded cells, the cell free
    test and timings. See the docstring of :mod:`planner.bruteforce`.

    track_escape (for the death refinement, off by default): follow each record's component through its
    merges, also after the record dies (elder rule: into the older component), up to its merge with the
    outside, and store that sigma (m; placed by bisection like a death) as ``escape_sigma`` (None when it
    does not happen in the sweep) and ``escape_boundary`` (it got there by reaching the box edge, not a
    merge inside the box), and in ``merges`` the component's merges with other cages before that (see
    ``log_merge``). In this mode only the lowest layer's components that touch the box edge are the
    outside; each of the others gets a record marked ``pre`` (a cage born below the sweep, older than every
    birth in it; its birth sigma is the lowest layer's; its death is not placed by bisection, and its
    merges and escape only when it holds a seed). seeds (track_escape only): flat cell indices
    (theta, x, y) of the lowest layer; ``seed_records`` in the result gives the record of each one's
    component there (-1: not free, -2: the outside)."""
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
    cl_held = np.full(1, None, object)  # track_escape: per cluster, the records whose escape is pending
    seed_records = None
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
                if not track_escape:  # every component of the lowest layer is the outside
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

    watch: set = set()  # the "pre" records of the seeds: the only ones whose merges are followed

    def followed(r: int, j: int) -> bool:
        """Record r's merges and escape are placed by bisection: persistent by layer j, or a seed's."""
        rr = records[r]
        return r in watch if rr.get("pre") else sigmas[j] - rr["birth_sigma"] >= thr

    def escape(c: int, held: list, j: int, free_cur: np.ndarray, substep) -> None:
        """Cluster ``c`` of layer j-1 (holding the records ``held``) joins the outside at layer j: place that
        sigma by bisection (as a death) and store it in the records."""
        if not any(followed(r, j) for r in held):
            s_esc, at_edge = float(sigmas[j]), False  # noise only: not worth the bisection
        else:
            nidx, sn = substep()

            def meets(free_t, with_boundary=True):
                _, _, _, cpt = layer_graph(free_t, False, with_boundary=with_boundary)
                return bool(cpt[0] == cpt[c])

            at_edge = not meets(free_cur, with_boundary=False)
            lo_t, hi_t = float(sigmas[j - 1]), float(sigmas[j])
            for _ in range(refine_iterations):
                mid = 0.5 * (lo_t + hi_t)
                free_t = free_cur.copy()
                free_t.ravel()[nidx[sn > mid]] = False
                if meets(free_t):
                    hi_t = mid
                else:
                    lo_t = mid
            s_esc = hi_t
        for r in held:
            records[r].update(escape_sigma=s_esc, escape_boundary=at_edge)

    def log_merge(cs: list, j: int, free_cur: np.ndarray, substep) -> None:
        """Clusters ``cs`` of layer j-1 merge (not with the outside) at layer j: for each one that holds a
        record persistent by now (or a seed's "pre" record), append (sigma at which it meets the others, by
        bisection; the records the others hold; whether one of them holds none, i.e. is older than the
        sweep) to its records' ``merges``."""
        pers = [c for c in cs if cl_held[c] and any(followed(r, j) for r in cl_held[c])]
        if not pers or (len(pers) == 1 and all(cl_held[d] for d in cs)):
            return  # only noise joins the persistent side: not a merge of cages
        nidx, sn = substep()
        for c in pers:
            pa = np.array([d for d in cs if d != c])

            def meets(free_t):
                _, _, _, cpt = layer_graph(free_t, False)
                return bool(np.any(cpt[pa] == cpt[c]))

            lo_t, hi_t = float(sigmas[j - 1]), float(sigmas[j])
            for _ in range(refine_iterations):
                mid = 0.5 * (lo_t + hi_t)
                free_t = free_cur.copy()
                free_t.ravel()[nidx[sn > mid]] = False
                if meets(free_t):
                    hi_t = mid
                else:
                    lo_t = mid
            others = tuple(r for d in cs if d != c and cl_held[d] for r in cl_held[d])
            older = any(not cl_held[d] for d in cs if d != c)
            for r in cl_held[c]:
                records[r]["merges"].append((hi_t, others, older))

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
        new_held = np.full(n_new, None, object) if track_escape else None
        valid = np.nonzero(pc_new >= 0)[0]
        counts = np.bincount(pc_new[valid], minlength=n_new)
        single = valid[counts[pc_new[valid]] == 1]
        new_rec[pc_new[single]] = cl_rec[single]
        new_lab[pc_new[single]] = cl_lab[single]
        new_age[pc_new[single]] = cl_age[single]
        if track_escape:
            new_held[pc_new[single]] = cl_held[single]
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
                if track_escape:
                    records[rid].update(escape_sigma=None, escape_boundary=False, merges=[])
                    new_held[X] = [rid]
        if first and track_escape:
            # the bounded components of the lowest layer: cages born below the sweep ("pre" records, older
            # than every birth in it), so that a sweep over a window around a death can follow them
            flat = np.flatnonzero(free_cur)
            uniq, at = np.unique(clcell.ravel()[flat], return_index=True)
            rep = dict(zip(uniq.tolist(), flat[at].tolist()))
            for X in births.tolist():
                i, rem = divmod(rep[X], nx * ny)
                a, b = divmod(rem, ny)
                rid = len(records)
                records.append(dict(birth_sigma=float(sigmas[0]), birth_cell=(i, a, b),
                                    birth_pose=(float(S.x_min + a * S.xy_step), float(S.y_min + b * S.xy_step),
                                                float(thetas[i] % S.theta_period)),
                                    death_sigma=None, merged_with="none", label=rid + 1, boundary_death=False,
                                    vanished=False, extent=None, pre=True, escape_sigma=None,
                                    escape_boundary=False, merges=[]))
                new_rec[X] = rid
                new_lab[X] = rid + 1
                new_age[X] = float(sigmas[0]) - 1.0
                new_held[X] = [rid]
            if seeds is not None:
                sd = np.asarray(seeds, np.int64)
                X = clcell.ravel()[sd]
                seed_records = np.where(X > 0, new_rec[X], np.where(free_cur.ravel()[sd], -2, -1))
                watch.update(int(r) for r in np.unique(seed_records) if r >= 0)
        # ---- merges (elder rule for noise, see the docstring of planner.bruteforce)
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
                rec["partner_labels"] = sorted({int(cl_lab[d]) for d in partners})  # 0: the outside
                if sigmas[j] - rec["birth_sigma"] >= thr and not rec.get("pre"):  # a "pre" death: unused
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
            if track_escape:
                if X != 0:
                    new_held[X] = [r for c in cs if cl_held[c] for r in cl_held[c]] or None
                    tr = time.perf_counter()
                    log_merge(cs, j, free_cur, substep)
                    t_refine += time.perf_counter() - tr
                else:
                    tr = time.perf_counter()
                    for c in cs:
                        if c != 0 and cl_held[c]:
                            escape(c, cl_held[c], j, free_cur, substep)
                    t_refine += time.perf_counter() - tr
        cl_lab, cl_rec, cl_age = new_lab, new_rec, new_age
        if track_escape:
            cl_held = new_held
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
                t_sweep=time.perf_counter() - t0 - t_refine, t_refine=t_refine, thr=thr, seed_records=seed_records)
