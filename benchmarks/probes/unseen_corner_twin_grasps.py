"""Twin micro-grasps at pairs of sharp concave corners (unseen outlines, left alone): the report holds the same
grasp twice, once enumerated on the exact curve (fingers on the rounded corners, just off the knots) and once
found by a descent (``found_by_descent``: fingers at the knots, where the descent kernel's wedge of the two
tangent lines lies 0.1-0.2 um inside the exact curve, so its sigma_0 is up to 0.23 um lower). The descent's
minimum is not matched to the enumerated twin because ``Descender._match`` caps its tolerance (1e-4 L in
(x, y, L theta, 4 sigma)) at 4 x the grasp's arrival radius, a quarter of the distance to the nearest other
critical point: the twin's own saddle, a fraction of a micron away. Prints, per twin pair: sigma_0, the depth
(sigma_1 - sigma_0) of each, the exact and the kernel finger gaps at each, which one a descent found, and the
pair's distance in ``_match``'s metric against the enumerated one's 4 x radius. Every pair seen is a
sub-micron-deep grasp (persistence < 0.3 um), far below any persistence threshold a target uses.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/probes/unseen_corner_twin_grasps.py \
        [DIR] [NNN:GRIPPER ...]     # default data/holdout and the 9 pairs found on 2026-12-18
"""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
spec_ = importlib.util.spec_from_file_location("crosscheck_corpus", ROOT / "scripts" / "crosscheck_corpus.py")
cc = importlib.util.module_from_spec(spec_)
spec_.loader.exec_module(cc)

from planner.analysis import analyze  # noqa: E402
from planner.descent import report_descender  # noqa: E402

CASES = ("268:equilateral", "268:two-finger", "442:equilateral", "442:two-finger", "500:two-finger",
         "674:two-finger", "732:equilateral", "732:two-finger", "819:equilateral")


def twins(report, gripper):
    P = gripper.symmetry_period
    G = report.grasps
    for i in range(len(G)):
        for j in range(i + 1, len(G)):
            a, b = G[i].grasp, G[j].grasp
            dth = (b.pose[2] - a.pose[2] + P / 2) % P - P / 2
            if (abs(a.sigma - b.sigma) < 1e-6 and math.hypot(a.pose[0] - b.pose[0], a.pose[1] - b.pose[1]) < 1e-4
                    and abs(dth) < 1e-3):
                yield i, j


def main(folder: Path, cases) -> None:
    for case in cases:
        name, gname = case.split(":")
        g = cc.load_gripper_named(gname)
        c = cc.grown_contour(folder / f"holdout-{name}.contour.json", 0.005)
        r = analyze(c, g)
        D = report_descender(r, c)
        for i, j in twins(r, g):
            print(f"unseen-{name} {gname}: grasps {i} and {j}")
            for k in (i, j):
                h = r.grasps[k]
                cp = h.grasp
                F = np.asarray(g.fingers(np.asarray(cp.pose), cp.sigma), float).reshape(-1, 2)
                ex = c.signed_distance(F)[0][list(cp.fingers)]
                kg = np.asarray(D.signed_gaps(np.r_[cp.pose, cp.sigma])[0])[list(cp.fingers)]
                print(f"   {k}: sigma0 {cp.sigma * 1e3:.7f} mm, depth {(h.sigma1 - h.sigma0) * 1e6:.3f} um "
                      f"({h.puncture.kind}), found_by_descent {h.found_by_descent}, contacts "
                      f"{tuple(round(s, 5) for s in cp.contacts)}, exact gaps {np.array2string(ex * 1e6, precision=4)} um, "
                      f"kernel {np.array2string(kg * 1e6, precision=4)} um")
            a, b = r.grasps[i].grasp, r.grasps[j].grasp
            d = float(np.sqrt(D._pose_distance2(np.r_[b.pose, b.sigma], D._gq[i:i + 1])[0] + (4 * (b.sigma - a.sigma)) ** 2))
            print(f"   distance {d * 1e6:.3f} um in _match's metric; 4 x arrival radius (report descender): "
                  f"grasp {i} {4e6 * D._radius[i]:.3f} um, grasp {j} {4e6 * D._radius[j]:.3f} um; "
                  f"1e-4 L = {c.size * 1e2:.1f} um")


if __name__ == "__main__":
    args = sys.argv[1:]
    folder = Path(args.pop(0)) if args and ":" not in args[0] else Path("data/holdout")
    main(folder, args or CASES)
