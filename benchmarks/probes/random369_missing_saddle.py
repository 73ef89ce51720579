"""random-369 (grown by 5 mm), equilateral gripper: the grasps at 21.18-21.21 mm that end with no escape below the
physical bound (59.44 mm). Is an index-1 point missing, or do their components of free space never open?

For each uncertified grasp this labels the free (x, y, theta) cells of slices at increasing sigma (the
exact inside raster of planner.cage_slice, 6-connected, theta periodic over the symmetry period) in a box of
palm positions, follows the grasp's slice component from slice to slice (the labels of its previous cells that
are still free) and prints its size, whether it touches the box edge (could leave) and which other grasps' cells
it holds. It also lists the analysis' three-finger "tops": F_123 maxima with every multiplier negative (a local
maximum of sigma over free space) and where closing descents from both sides of each end.

Found (2026-12-18): both components grow to ~1e4 cells at 24.5 mm, then shrink and vanish at 27.25 / 27.5 mm
(h = 0.25 mm, 480 theta steps; the same at 0.5 mm), never touching the box edge nor another grasp: bounded
components of free space (two fingers in one side notch of the waist, one in the other, the fingers
interlocked with the object), topped by the F_123 maxima at 27.48 and 27.70 mm whose fingers all pull. No
index-1 point is missing: these cages have no puncture and no escape at any opening.

    .venv/bin/python benchmarks/probes/random369_missing_saddle.py [H THETA_STEPS BOX]
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy import ndimage

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from planner import analyze  # noqa: E402
from planner.analysis import prepare_contour  # noqa: E402
from planner.cage_slice import _InsideRaster, _periodic_roots  # noqa: E402
from planner.contour import Contour  # noqa: E402
from planner.descent import report_descender  # noqa: E402
from planner.io import load_contour, load_gripper  # noqa: E402
from planner.offset import offset_contour  # noqa: E402
from planner.topology import side_starts  # noqa: E402


def slice_labels(rast, gripper, x, y, th, sigma):
    """Labels of the free (x, y, theta) cells of the slice at opening sigma (6-connected, theta periodic: joined across
    the seam by planner.cage_slice's own union-find) and the labels touching the box edge."""
    off = gripper.fingers(np.c_[np.zeros((len(th), 2)), th], np.full(len(th), sigma))
    free = rast.free_grid(x, y, off)
    lab, n = ndimage.label(free, ndimage.generate_binary_structure(3, 1))
    lab = _periodic_roots((lab[:, :, 0], lab[:, :, -1]), n)[lab]
    edge = set(np.unique(np.r_[lab[0].ravel(), lab[-1].ravel(), lab[:, 0].ravel(), lab[:, -1].ravel()]).tolist())
    return lab, edge - {0}


def cell_of(x, y, h, nt, period):
    """The function giving the slice-grid cell (i, j, theta index) of a pose (x, y, theta), or None outside the box."""
    def cell(p):
        i, j = int(round((p[0] - x[0]) / h)), int(round((p[1] - y[0]) / h))
        if not (0 <= i < len(x) and 0 <= j < len(y)):
            return None
        return i, j, int(round((p[2] % period) / (period / nt))) % nt
    return cell


def grasp_labels(rep, lab, cell, sigma, nt, reach):
    """Per grasp born below sigma: the slice label most common among the free cells nearest its pose (windows of
    growing radius, fewer than ``reach`` cells)."""
    glab = {}
    for k, g in enumerate(rep.grasps):
        cl = cell(g.grasp.pose) if g.sigma0 < sigma else None
        if cl is None:
            continue
        i, j, t = cl
        for r in range(reach):
            win = lab[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1, [(t + d) % nt for d in range(-r, r + 1)]]
            if (win > 0).any():
                glab[k] = int(np.bincount(win[win > 0]).argmax())
                break
    return glab


def analysed(outline: str):
    """(contour, gripper, report, uncertified grasp indices) of corpus ``outline`` grown by 5 mm, equilateral."""
    c = offset_contour(prepare_contour(load_contour(ROOT / "data" / "corpus" / f"{outline}.contour.json")), 0.005)
    contour = prepare_contour(Contour(c.control_points))
    gripper = load_gripper(ROOT / "data/grippers/equilateral.gripper.json")
    rep = analyze(contour, gripper)
    return contour, gripper, rep, [k for k, g in enumerate(rep.grasps) if not g.certified]


def main(argv):
    h = float(argv[0]) if argv else 0.0005
    nt = int(argv[1]) if len(argv) > 1 else 240
    box = float(argv[2]) if len(argv) > 2 else 0.03
    contour, gripper, rep, lost = analysed("random-369")
    print("uncertified:", [(k, round(rep.grasps[k].sigma0 * 1e3, 3)) for k in lost], "bound %.2f mm" % (rep.caging_bound * 1e3))
    desc = report_descender(rep)
    L = contour.size
    for cp in rep.critical_points:
        if cp.kind == "three-finger" and cp.index == 1 and max(cp.multipliers) < 0 and cp.sigma < rep.caging_bound:
            ends = [desc.run(q0, act) for q0, act in side_starts(contour, gripper, cp, list(rep.chains), L=L)]
            print("top %.3f mm, multipliers %s: sides end in %s" % (cp.sigma * 1e3, np.round(cp.multipliers, 3),
                                                                  [(e.label, round(e.sigma * 1e3, 3)) for e in ends]))
    period = gripper.symmetry_period
    x = np.arange(-box, box, h)
    y = np.arange(-box, box, h)
    th = np.arange(nt) * period / nt
    rast = _InsideRaster(contour, h / 4)

    cell = cell_of(x, y, h, nt, period)

    track: dict[int, np.ndarray] = {}
    s0 = min(rep.grasps[k].sigma0 for k in lost)
    for sigma in s0 + 3e-4 + 2.5e-4 * np.arange(40):
        lab, edge = slice_labels(rast, gripper, x, y, th, sigma)
        sizes = np.bincount(lab.ravel())
        glab = grasp_labels(rep, lab, cell, sigma, nt, 4)
        for k in lost:
            if k not in track and k in glab and not any(glab.get(o) == glab[k] for o in track):
                track[k] = lab == glab[k]
        out = []
        for k, mask in list(track.items()):
            vals = np.unique(lab[mask & (lab > 0)])
            if vals.size == 0:
                out.append(f"grasp {k}: vanished")
                del track[k]
                continue
            mates = sorted(o for o, lo in glab.items() if lo in vals)
            out.append(f"grasp {k}: {sum(sizes[v] for v in vals)} cells, box edge {any(v in edge for v in vals)}, "
                       f"grasps {mates}")
            track[k] = np.isin(lab, vals)
        print("sigma %.2f mm: %s" % (sigma * 1e3, "; ".join(out) or "-"), flush=True)
        if not track and sigma > s0 + 1e-3:
            break


if __name__ == "__main__":
    main(sys.argv[1:])
