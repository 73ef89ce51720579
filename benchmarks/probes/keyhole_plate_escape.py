"""keyhole-plate (grown by 5 mm), equilateral gripper: the grasps at 22.852 / 22.869 mm that end with no escape below
the physical bound (81.26 mm). Where does their component of free space join another one or the outside?

The grasps hold the plate's bottom bar: two fingers on the floor of the keyhole's cavity (grown: x in
[-30.1, 30.1] mm, y in [-11.2, 15.2] mm, reached from the outside only through the 22.4 mm slot above it) pushing
down, the third below the plate pushing up. Neither inner finger can leave: the slot's mouth is 91 mm above the
plate's underside (the outer finger would need sigma >= 91 / sqrt 3 = 52.5 mm, while two fingers fit in the cavity
only up to its diagonal, 65.7 mm apart, sigma <= 37.9 mm), and the outer finger cannot pass a corner of the
plate (seen from there the cavity spans less than the 60 degrees between the two inner fingers). So the
component is bounded: a cage with no puncture and no escape at any opening.

This labels the free (x, y, theta) cells of slices at increasing sigma (the exact inside raster of
planner.cage_slice, 6-connected, theta periodic over the symmetry period, the random-369 probe's labelling) in a
box of palm positions, follows the first uncertified grasp's slice component from slice to slice (the labels of
its previous cells that are still free) and prints its size, extent, whether it touches the box edge and which
grasps' cells it holds. It also lists the analysis' tops (planner.topology.is_top) and where the closing descents
from just below each end (planner.topology.top_starts).

Found (2026-12-18, h = 0.4 mm, 300 theta steps, box x [-35, 35] y [-55, 10] mm): the component (palm x within
+-9.8 mm, y in [-28, -11] mm, theta 5-55 deg) grows to ~2.9e4 cells at 30.5 mm, shrinks, and vanishes between
37.75 and 38.0 mm, never touching the box edge nor another grasp's cells (the 1 mm / 120-step slices over the
whole +-110 mm box agree). Its tops are the TWO-finger maxima at 37.982 / 37.985 mm (index 2 on X_01, both
multipliers -0.577: fingers pulling at opposite corners of the cavity, (30.1, -11.2) and (-30.1, 15.3) mm, the
third free below the plate), which planner.topology.is_top ignored before (three-finger maxima only): no index-1
point is missing.

    .venv/bin/python benchmarks/probes/keyhole_plate_escape.py [H THETA_STEPS XLO:XHI:YLO:YHI SIGMA_STEP]
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks" / "probes"))

from random369_missing_saddle import analysed, cell_of, grasp_labels, slice_labels  # noqa: E402

from planner.cage_slice import _InsideRaster  # noqa: E402
from planner.descent import report_descender  # noqa: E402
from planner.topology import is_top, top_starts  # noqa: E402


def main(argv):
    h = float(argv[0]) if argv else 0.0004
    nt = int(argv[1]) if len(argv) > 1 else 300
    bx = [float(v) for v in argv[2].split(":")] if len(argv) > 2 else [-0.035, 0.035, -0.055, 0.01]
    ds = float(argv[3]) if len(argv) > 3 else 0.00025
    contour, gripper, rep, lost = analysed("keyhole-plate")
    print("bound %.2f mm; uncertified:" % (rep.caging_bound * 1e3))
    for k in lost:
        g = rep.grasps[k].grasp
        print("  grasp %d at %.3f mm, fingers (mm) %s" % (k, g.sigma * 1e3,
              np.round(gripper.fingers(np.array(g.pose), g.sigma) * 1e3, 1).tolist()))
        print("    ", rep.grasps[k].uncertified_reason)
    desc = report_descender(rep)
    L = contour.size
    for cp in rep.critical_points:
        if is_top(cp) and cp.sigma < rep.caging_bound:
            ends = [desc.run(q0, act) for q0, act in top_starts(contour, gripper, cp, list(rep.chains), L=L)]
            print("top %s %.3f mm, multipliers %s, fingers (mm) %s: descents end in %s" % (
                cp.kind, cp.sigma * 1e3, np.round(cp.multipliers, 3),
                np.round(gripper.fingers(np.array(cp.pose), cp.sigma) * 1e3, 1).tolist(),
                sorted({int(e.label) for e in ends})))
    period = gripper.symmetry_period
    x = np.arange(bx[0], bx[1], h)
    y = np.arange(bx[2], bx[3], h)
    th = np.arange(nt) * period / nt
    rast = _InsideRaster(contour, h / 4)

    cell = cell_of(x, y, h, nt, period)

    K = lost[0]
    track = None
    s0 = rep.grasps[K].sigma0
    for sigma in s0 + 1.5e-4 + ds * np.arange(int(0.02 / ds)):
        lab, edge = slice_labels(rast, gripper, x, y, th, sigma)
        glab = grasp_labels(rep, lab, cell, sigma, nt, 6)
        if track is None:
            if K not in glab:
                print("sigma %.3f mm: grasp %d's cell not free yet" % (sigma * 1e3, K))
                continue
            track = lab == glab[K]
        vals = np.unique(lab[track & (lab > 0)])
        if vals.size == 0:
            print("sigma %.3f mm: vanished" % (sigma * 1e3))
            break
        mask = np.isin(lab, vals)
        ii, jj, tt = np.nonzero(mask)
        mates = sorted(o for o, lo in glab.items() if lo in vals)
        print("sigma %.3f mm: %d cells (%d slice labels), box edge %s, grasps %s, palm x [%.1f, %.1f] y [%.1f, %.1f] mm,"
              " theta [%.0f, %.0f] deg" % (sigma * 1e3, mask.sum(), vals.size, any(v in edge for v in vals), mates,
                                          x[ii.min()] * 1e3, x[ii.max()] * 1e3, y[jj.min()] * 1e3, y[jj.max()] * 1e3,
                                          np.degrees(th[tt.min()]), np.degrees(th[tt.max()])), flush=True)
        track = mask


if __name__ == "__main__":
    main(sys.argv[1:])
