"""unseen-964 (pybullet_data random_urdfs/964, not in the corpus), two-finger: the reference's 5 mm deep cage born
at 49.16 +- 0.12 mm (death 54.17 +- 0.32 mm, into the outside) that no grasp matches (``reference-not-a-birth``).

Prints (1) the reference's cage (the cross-check's settings) and the death re-sweeps' persistent records around
it: none is born near the cage's birth pose; the one the refinement took is born at 51.67-51.72 mm at grasp 2's
pose and escapes at 54.17-54.38 mm (the analysis' grasp 2: 51.466 mm, escape 54.055 mm), so the reported cage is
a spurious coarse pocket's birth spliced to grasp 2's escape; (2) the planner's closing descent from the
reference's birth configuration opened by its birth error: its exact finger gaps against the descent kernel's
(finger 0 slides 3.6 mm of sigma in a sharp concave notch, 58-79 deg turn of the normal, which the kernel
treats as the wedge of its tangent lines: up to 0.09 um inside the exact curve at a vertex, 1.1 um on a chord),
(3) the whole descent repaired onto the exact free space (``_repair_path`` of the cross-check, down to sigma < 0:
the gripper closed completely, i.e. the outside), and (4) the lifted path: the descent's poses opened to a
constant level c, with the exact finger clearance along its segments and along the closing at its last pose:
at c = 49.5 mm the birth configuration reaches the outside through a tube at least 0.12 mm wide (0.31 mm at
50 mm, 1.05 mm at 52 mm), too thin for the coarse grid (about 1.4 mm of finger error) below about 54 mm.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/probes/unseen964_notch_passage.py \
        [data/holdout/holdout-964.contour.json] [--no-reference]
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
spec_ = importlib.util.spec_from_file_location("crosscheck_corpus", ROOT / "scripts" / "crosscheck_corpus.py")
cc = importlib.util.module_from_spec(spec_)
spec_.loader.exec_module(cc)

import planner.bruteforce_refine as refine  # noqa: E402
from planner.analysis import analyze  # noqa: E402
from planner.bruteforce import GridSpec, brute_force_cages  # noqa: E402
from planner.descent import Descender  # noqa: E402

# the reference cage as the cross-check reported it (default grid, 4x deaths, 25 % refinement, 2e8 cells)
BIRTH_POSE = (-0.021433753428355254, 0.0013366663635203141, 2.0570622405736843)
BIRTH, BIRTH_ERR = 0.049162040742265045, 0.00012142253831900628
mm = 1e3


def reference(c, g) -> None:
    _sweep = refine.sweep

    def logged_sweep(sub, *args, **kwargs):
        out = _sweep(sub, *args, **kwargs)
        top = sub.sigma_min + sub.sigma_step * (sub.sigma_layers - 1)
        if kwargs.get("track_escape") and sub.sigma_min <= BIRTH + 0.006 and top >= BIRTH:
            print(f"  death sweep: sigma {sub.sigma_min * mm:.3f}..{top * mm:.3f} step {sub.sigma_step * mm:.4f} mm, "
                  f"xy {sub.xy_step * mm:.3f} mm, x {sub.x_min * mm:.1f}+{sub.nx}, y {sub.y_min * mm:.1f}+{sub.ny}, "
                  f"theta {sub.n_theta}")
            for k, r in enumerate(out["records"]):
                if r["vanished"] or (r["death_sigma"] or top) - r["birth_sigma"] < out["thr"]:
                    continue
                f = lambda v: "-" if v is None else f"{v * mm:.3f}"  # noqa: E731
                merges = ", ".join(f"{s * mm:.3f} with {list(o)}{' +older' if old else ''}" for s, o, old in r["merges"])
                print(f"     rec {k} birth {f(r['birth_sigma'])} at {tuple(round(v, 4) for v in r['birth_pose'])} "
                      f"death {f(r['death_sigma'])} ({r['merged_with']}, boundary {r['boundary_death']}) escape "
                      f"{f(r['escape_sigma'])} (edge {r['escape_boundary']}) merges: {merges}")
        return out

    refine.sweep = logged_sweep
    try:
        bf = brute_force_cages(c, g, GridSpec.auto(c, g), refine_factor=cc.REFINE_FACTOR, death_factor=4,
                               death_max_cells=2e8, relative_error=0.25, max_factor=cc.MAX_FACTOR)
    finally:
        refine.sweep = _sweep
    for e in bf.events:
        print(f"  reference cage: birth {e.birth_sigma * mm:.3f} +- {e.birth_error * mm:.3f} at "
              f"{tuple(round(float(v), 5) for v in e.birth_pose)}, death "
              f"{'-' if e.death_sigma is None else f'{e.death_sigma * mm:.3f}'} +- {(e.death_error or 0) * mm:.3f} "
              f"({e.merged_with}), refined {e.refined}/{e.death_refined}")


def main(path: str, with_reference: bool) -> None:
    g = cc.load_gripper_named("two-finger")
    c = cc.grown_contour(Path(path), 0.005)
    r = analyze(c, g)
    print(f"{Path(path).name}, two-finger: {c.n} spans, L {c.size * mm:.2f} mm, {len(r.grasps)} grasps:")
    for k, h in enumerate(r.grasps):
        print(f"  grasp {k}: s0 {h.sigma0 * mm:.3f} s1 {h.sigma1 * mm:.3f} escape {h.escape_sigma * mm:.3f} mm, "
              f"pose {tuple(round(float(v), 4) for v in h.grasp.pose)}")
    if with_reference:
        print("(1) the reference")
        reference(c, g)
    print("(2) descent from the reference's birth + its error")
    q0 = np.r_[BIRTH_POSE, BIRTH + BIRTH_ERR]
    D = Descender(c, g, [h.grasp for h in r.grasps])
    res = D.run(q0, record=True)
    P = np.asarray(res.path, float)
    print(f"  {res.status} (label {res.label}), end sigma {P[-1, 3] * mm:.4f} mm, {len(P) - 1} steps")
    for j, q in enumerate(P):
        F = np.asarray(g.fingers(q[:3], q[3]), float).reshape(-1, 2)
        ex, s = c.signed_distance(F)
        print(f"  {j:2d}: sigma {q[3] * mm:8.4f} mm, exact gaps {np.array2string(ex * 1e6, precision=4)} um, "
              f"kernel {np.array2string(np.asarray(D.signed_gaps(q)[0]) * 1e6, precision=4)} um, feet {np.round(s, 4)}")
    for w in (0.002, 0.01, 0.06):
        n = c.normal(np.array([45.0 - w, 45.0 + w]))
        print(f"  notch at s = 45 (finger 0): the normal turns {np.degrees(np.arccos(np.clip(n[0] @ n[1], -1, 1))):.1f} "
              f"deg over +-{w}")
    t = np.linspace(0.0, 1.0, 41)[:, None]
    seg = [cc._exact_gaps(c, g, P[j] + t * (P[j + 1] - P[j])).min() for j in range(len(P) - 1)]
    print(f"  the descent's worst exact gap on its segments (41 points each): {min(seg) * 1e6:.3f} um")
    print("(3) the descent repaired onto the exact free space down to sigma < 0")
    R = cc._repair_path(c, g, P, -0.001)
    if R is None:
        print("  repair failed")
    else:
        ts = np.linspace(0.0, 1.0, cc.CERT_SAMPLES)[:, None]
        worst = min(cc._exact_gaps(c, g, R[j] + ts * (R[j + 1] - R[j])).min() for j in range(len(R) - 1))
        print(f"  {len(R) - 1} segments, end sigma {R[-1, 3] * mm:.3f} mm, monotone {bool(np.all(np.diff(R[:, 3]) <= 0))}, "
              f"worst exact gap {worst:.3g} m ({cc.CERT_SAMPLES} points per segment)")
    print("(4) the descent's poses lifted to a constant level c")
    F = np.asarray(g.fingers(P[:, :3], P[:, 3]), float).reshape(len(P), -1, 2)
    print(f"  largest finger move between path vertices {np.abs(np.diff(F, axis=0)).max() * mm:.2f} mm")
    for lev in (0.0492, 0.0495, 0.050, 0.051, 0.052, 0.053, 0.054):
        up = cc._exact_gaps(c, g, np.c_[np.repeat(P[:1, :3], 50, 0), np.linspace(P[0, 3], lev, 50)]).min()
        Lp = np.array([np.r_[P[j, :3], lev] for j in range(len(P)) if P[j, 3] <= lev])
        tube = min(cc._exact_gaps(c, g, Lp[i] + t * (Lp[i + 1] - Lp[i])).min() for i in range(len(Lp) - 1))
        down = cc._exact_gaps(c, g, np.c_[np.repeat(P[-1:, :3], 400, 0), np.linspace(P[-1, 3], lev, 400)]).min()
        print(f"  c = {lev * mm:.1f} mm: opening at the birth pose {up * 1e6:8.1f} um, lifted path {tube * 1e6:8.1f} um, "
              f"closing at its last pose {down * 1e6:8.1f} um (least exact finger clearance)")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    main(args[0] if args else "data/holdout/holdout-964.contour.json", "--no-reference" not in sys.argv)
