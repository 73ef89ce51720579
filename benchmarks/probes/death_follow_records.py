"""The brute-force reference with the cross-check's settings (4x deaths, 25 % refinement, 2e8 cells) on one corpus
outline grown by 5 mm, printing the persistent records of every death re-sweep (``track_escape``: death, escape,
the merges followed) whose window overlaps [LO, HI] mm, then every cage.

    .venv/bin/python benchmarks/probes/death_follow_records.py random-123 equilateral [LO HI]
"""

import logging
import sys

import planner.bruteforce_refine as refine
from planner.analysis import prepare_contour
from planner.bruteforce import GridSpec, brute_force_cages
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour

_sweep = refine.sweep


def main(name: str, gripper: str, lo: float = 0.0, hi: float = 1e3) -> None:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    logging.getLogger("planner.stratum3").setLevel(logging.ERROR)
    logging.getLogger("planner.offset").setLevel(logging.ERROR)

    def logged_sweep(sub, *args, **kwargs):
        out = _sweep(sub, *args, **kwargs)
        top = sub.sigma_min + sub.sigma_step * (sub.sigma_layers - 1)
        if kwargs.get("track_escape") and sub.sigma_min * 1e3 <= hi and top * 1e3 >= lo:
            cells = sub.nx * sub.ny * sub.n_theta * sub.sigma_layers
            print(f"death sweep: sigma {sub.sigma_min * 1e3:.3f}..{top * 1e3:.3f} step {sub.sigma_step * 1e3:.4f} mm, "
                  f"xy {sub.xy_step * 1e3:.3f} mm, {sub.nx}x{sub.ny}x{sub.n_theta}, {cells:.2e} cells")
            for k, r in enumerate(out["records"]):
                if r["vanished"] or (r["death_sigma"] or top) - r["birth_sigma"] < out["thr"]:
                    continue
                mm = lambda v: "-" if v is None else f"{v * 1e3:.3f}"  # noqa: E731
                merges = ", ".join(f"{s * 1e3:.3f} with {list(o)}{' +older' if old else ''}" for s, o, old in r["merges"])
                print(f"   rec {k} birth {mm(r['birth_sigma'])} at {tuple(round(v, 4) for v in r['birth_pose'])} death "
                      f"{mm(r['death_sigma'])} ({r['merged_with']}, boundary {r['boundary_death']}) escape "
                      f"{mm(r['escape_sigma'])} (edge {r['escape_boundary']}) merges: {merges}")
        return out

    refine.sweep = logged_sweep
    g = load_gripper(f"data/grippers/{gripper}.gripper.json")
    c = prepare_contour(offset_contour(prepare_contour(load_contour(f"data/corpus/{name}.contour.json")), 0.005))
    r = brute_force_cages(c, g, GridSpec.auto(c, g), refine_factor=4, death_factor=4, death_max_cells=2e8,
                          relative_error=0.25, max_factor=16)
    for e in r.events:
        death = None if e.death_sigma is None else f"{e.death_sigma * 1e3:.3f}"
        grp = "" if e.group_death_sigma is None else f" group's first merge {e.group_death_sigma * 1e3:.3f}"
        print(f"{e.birth_sigma * 1e3:.3f} +- {e.birth_error * 1e3:.3f} -> {death} +- {(e.death_error or 0) * 1e3:.3f} "
              f"({e.merged_with}) refined {e.refined}/{e.death_refined}{grp}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], *(float(v) for v in sys.argv[3:5]))
