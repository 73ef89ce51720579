"""random-466, two-finger: the reference's cage born at 65.26 +- 0.86 mm that no grasp matched (``no-grasp``).

Prints (1) the reference's cage (the cross-check's settings) and the analysis' grasp at 63.80 mm beside it,
(2) for grids 1x, 4x, 8x, 16x finer than the coarse one, the lowest opening at which a cell near that grasp is
free by the exact signed distance, against the grid's stated error (the grasp's fingers sit in two narrow
concave notches of the grown outline: the error model, which assumes the fingers open along their contact
normals, is too small there), (3) the planner's descent from just above the reference's birth: its exact
finger gaps against the descent kernel's (the kernel treats a sharp concave spot as the wedge of its tangent
lines: microns inside the exact curve), and (4) the cross-check's birth certificate (repaired path).

    PYTHONPATH=. .venv/bin/python benchmarks/probes/random466_notch_birth.py
"""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
spec_ = importlib.util.spec_from_file_location("crosscheck_corpus", ROOT / "scripts" / "crosscheck_corpus.py")
cc = importlib.util.module_from_spec(spec_)
spec_.loader.exec_module(cc)

from planner.analysis import analyze  # noqa: E402
from planner.bruteforce import GridSpec, brute_force_cages  # noqa: E402
from planner.bruteforce_geometry import Turning, dense_polygon  # noqa: E402
from planner.bruteforce_grid import error_function, gripper_rates  # noqa: E402
from planner.descent import Descender  # noqa: E402


def main() -> None:
    g = cc.load_gripper_named("two-finger")
    c = cc.grown_contour(ROOT / "data" / "corpus" / "random-466.contour.json", 0.005)
    r = analyze(c, g)
    spec = GridSpec.auto(c, g)
    bf = brute_force_cages(c, g, spec, refine_factor=cc.REFINE_FACTOR, death_factor=4, death_max_cells=2e8,
                           relative_error=0.25, max_factor=cc.MAX_FACTOR)
    mm = 1e3
    e = min(bf.events, key=lambda ev: abs(ev.birth_sigma - 0.06526))
    print(f"reference cage: birth {e.birth_sigma * mm:.3f} +- {e.birth_error * mm:.3f} mm at "
          f"{tuple(round(float(v), 5) for v in e.birth_pose)}, death {e.death_sigma * mm:.3f} +- {e.death_error * mm:.3f} mm "
          f"({e.merged_with})")
    k = min(range(len(r.grasps)), key=lambda i: cc.pose_distance(g, e.birth_pose, r.grasps[i].grasp.pose, 0.064)
            + abs(r.grasps[i].sigma0 - e.birth_sigma))
    gr = r.grasps[k]
    q2, s2 = np.asarray(gr.grasp.pose, float), gr.sigma0
    F = np.asarray(g.fingers(q2, s2), float)
    sd, s = c.signed_distance(F)
    print(f"grasp {k}: sigma0 {s2 * mm:.3f} mm, pose {tuple(round(float(v), 5) for v in q2)}, contacts {np.round(s, 4)}, "
          f"exact gaps {sd}, puncture {gr.sigma1 * mm:.3f}, escape {gr.escape_sigma * mm:.3f} mm")
    for si in s:   # the notch each finger sits in: the normal's turn across +-0.06 of the parameter
        n = c.normal(np.array([si - 0.06, si + 0.06]))
        turn = np.degrees(np.arccos(np.clip(n[0] @ n[1], -1, 1)))
        print(f"   contact s={si:.4f}: normal turns {turn:.0f} deg over +-0.06 (notch opening about {180 - turn:.0f} deg)")
    hr = spec.xy_step / spec.raster_factor
    gain, radius, rate_max = gripper_rates(g, spec.sigmas)
    turning = Turning(dense_polygon(c, spacing=min(4 * hr, spec.xy_step / 2)))
    sig = np.arange(s2 - 1e-4, s2 + 4e-3, 2e-6)
    for f in (1, 4, 8, 16):
        xs, ts = spec.xy_step / f, spec.theta_step / f
        a0, b0 = np.round((q2[0] - spec.x_min) / xs), np.round((q2[1] - spec.y_min) / xs)
        i0 = np.round(q2[2] / ts)
        best = np.inf
        for da in range(-3, 4):
            for db in range(-3, 4):
                for di in range(-3, 4):
                    p = np.array([spec.x_min + (a0 + da) * xs, spec.y_min + (b0 + db) * xs, (i0 + di) * ts])
                    d = cc._exact_gaps(c, g, np.c_[np.repeat(p[None], len(sig), 0), sig]).min(axis=1)
                    ok = np.nonzero(d >= 0)[0]
                    if len(ok):
                        best = min(best, sig[ok[0]])
        sub = dataclasses.replace(spec, xy_step=xs, theta_steps=spec.theta_steps * f, sigma_step=spec.sigma_step / f,
                                  raster_factor=spec.raster_factor // f)
        stated = error_function(sub, gain, radius, rate_max, hr, turning)(best)
        print(f"grid {f:2d}x: lowest exactly free cell near the grasp at {best * mm:.3f} mm, {(best - s2) * mm:.3f} mm "
              f"above it; the grid's stated birth error there {stated * mm:.3f} mm")
    q0 = np.r_[e.birth_pose, e.birth_sigma + e.birth_error]
    D = Descender(c, g, [h.grasp for h in r.grasps])
    res = D.run(q0, record=True)
    P = np.asarray(res.path, float)
    print(f"descent from {q0[3] * mm:.3f} mm: {res.status}, label {res.label}, end {P[-1, 3] * mm:.4f} mm "
          f"({(P[-1, 3] - s2) * 1e6:.2f} um below the grasp), {len(P) - 1} steps")
    for j, q in enumerate(P):
        print(f"   {j}: sigma {q[3] * mm:.4f} exact gaps {cc._exact_gaps(c, g, q)[0]} kernel gaps {D.signed_gaps(q)[0]}")
    cert = cc.birth_certificate(c, g, e.birth_pose, e.birth_sigma, e.birth_error, r.grasps)
    print("certificate:", cert)


if __name__ == "__main__":
    sys.exit(main())
