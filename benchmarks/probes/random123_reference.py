"""random-123, equilateral: the brute-force reference with the cross-check's settings (4x deaths, 25 % refinement,
2e8 cells), logging its refinement; prints every persistent cage."""

import logging

from planner.analysis import prepare_contour
from planner.bruteforce import GridSpec, brute_force_cages
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour


def main(level=logging.INFO):
    logging.basicConfig(level=level, format="%(name)s: %(message)s")
    logging.getLogger("planner.stratum3").setLevel(logging.ERROR)
    g = load_gripper("data/grippers/equilateral.gripper.json")
    c = prepare_contour(offset_contour(prepare_contour(load_contour("data/corpus/random-123.contour.json")), 0.005))
    r = brute_force_cages(c, g, GridSpec.auto(c, g), refine_factor=4, death_factor=4, death_max_cells=2e8,
                          relative_error=0.25, max_factor=16)
    for e in r.events:
        death = None if e.death_sigma is None else f"{e.death_sigma * 1e3:.3f}"
        print(f"{e.birth_sigma * 1e3:.3f} +- {e.birth_error * 1e3:.3f} -> {death} +- {(e.death_error or 0) * 1e3:.3f} "
              f"({e.merged_with}) refined {e.refined}/{e.death_refined}")


if __name__ == "__main__":
    main()
