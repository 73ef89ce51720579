"""random-745, equilateral: the death re-sweeps of the reference's cages born at 30.105 mm (grasps 0 and 1) in boxes
grown by 4, 8 and 16 coarse cells around the cage (``track_escape``: each record's death, its merges and its escape):
is its death at 35.43 mm a merge with the outside, or with grasp 6's group, which leaves the small box's edge?

    .venv/bin/python benchmarks/probes/random745_death_box.py [FACTOR PAD ...]   (default 4 4 4 8 2 16)
"""

import sys
import time

from planner.analysis import prepare_contour
from planner.bruteforce import GridSpec
from planner.bruteforce_geometry import Raster, Turning, dense_polygon
from planner.bruteforce_grid import error_function, gripper_rates
from planner.bruteforce_refine import _DEATH_PAD, _death_spec, _theta_pad
from planner.bruteforce_sweep import sweep
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour


def main(pairs):
    g = load_gripper("data/grippers/equilateral.gripper.json")
    c = prepare_contour(offset_contour(prepare_contour(load_contour("data/corpus/random-745.contour.json")), 0.005))
    spec = GridSpec.auto(c, g)
    hr = spec.xy_step / spec.raster_factor
    gain, radius, rate_max = gripper_rates(g, spec.sigmas)
    poly = dense_polygon(c, spacing=min(4 * hr, spec.xy_step / 2))
    rast = Raster(poly, (spec.x_min, spec.y_min), hr, band=1.5 * rate_max * spec.sigma_step + 4 * hr)
    turning = Turning(poly)
    err_c = error_function(spec, gain, radius, rate_max, hr, turning)
    coarse = sweep(spec, g, rast, 2.0, 7, keep_bounded=True)
    recs = coarse["records"]
    mm = lambda v: "-" if v is None else f"{v * 1e3:.3f}"  # noqa: E731
    for k, r in enumerate(recs):
        d = r["death_sigma"]
        if r["vanished"] or d is None or d - r["birth_sigma"] < coarse["thr"]:
            continue
        print(f"coarse rec {k}: birth {mm(r['birth_sigma'])} at {tuple(round(v, 4) for v in r['birth_pose'])} death "
              f"{mm(d)} +- {err_c(d) * 1e3:.3f} ({r['merged_with']}, partners {r.get('partner_labels')})")
    targets = [r for r in recs if not r["vanished"] and r["death_sigma"] is not None
               and abs(r["birth_sigma"] - 0.0301) < 1.5e-3 and r["death_sigma"] - r["birth_sigma"] > coarse["thr"]]
    for r in targets:
        for f, pad in pairs:
            base_t = _theta_pad(spec, radius, r["death_sigma"], _DEATH_PAD)
            sub = _death_spec(spec, r, err_c(r["death_sigma"]), f, 1e10, pad=pad, pad_t=base_t * pad // _DEATH_PAD)
            cells = sub.nx * sub.ny * sub.n_theta * sub.sigma_layers
            t = time.perf_counter()
            out = sweep(sub, g, rast, 2.0, 7, keep_bounded=False, track_escape=True)
            print(f"cage born {mm(r['birth_sigma'])}: {f}x pad {pad}: {cells:.2e} cells, {time.perf_counter() - t:.0f} s, "
                  f"error at 36 mm {error_function(sub, gain, radius, rate_max, hr, turning)(0.036) * 1e3:.3f} mm")
            for q, fr in enumerate(out["records"]):
                top = sub.sigma_min + sub.sigma_step * (sub.sigma_layers - 1)
                if fr["vanished"] or (fr["death_sigma"] or top) - fr["birth_sigma"] < out["thr"]:
                    continue
                merges = ", ".join(f"{mm(s)} with {list(o)}{' +older' if old else ''}" for s, o, old in fr["merges"])
                print(f"   rec {q} birth {mm(fr['birth_sigma'])} at {tuple(round(v, 4) for v in fr['birth_pose'])} "
                      f"death {mm(fr['death_sigma'])} ({fr['merged_with']}, boundary {fr['boundary_death']}) escape "
                      f"{mm(fr['escape_sigma'])} (edge {fr['escape_boundary']}) merges: {merges}", flush=True)


if __name__ == "__main__":
    v = [int(a) for a in sys.argv[1:]] or [4, 4, 4, 8, 2, 16]
    main(list(zip(v[::2], v[1::2])))
