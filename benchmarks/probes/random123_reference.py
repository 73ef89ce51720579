import logging, numpy as np

logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
for n in ("planner.stratum3",):
    logging.getLogger(n).setLevel(logging.ERROR)
from planner.analysis import prepare_contour
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour
from planner.bruteforce import brute_force_cages, GridSpec

g = load_gripper("data/grippers/equilateral.gripper.json")
c = prepare_contour(offset_contour(prepare_contour(load_contour("data/corpus/random-123.contour.json")), 0.005))
r = brute_force_cages(
    c, g, GridSpec.auto(c, g), refine_factor=4, death_factor=4, death_max_cells=2e8, relative_error=0.25, max_factor=16
)
for e in r.events:
    print(
        "%.3f +- %.3f -> %s +- %.3f (%s) refined %s/%s"
        % (
            e.birth_sigma * 1e3,
            e.birth_error * 1e3,
            None if e.death_sigma is None else "%.3f" % (e.death_sigma * 1e3),
            (e.death_error or 0) * 1e3,
            e.merged_with,
            e.refined,
            e.death_refined,
        )
    )
