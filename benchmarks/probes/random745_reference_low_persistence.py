import numpy as np

from planner.analysis import prepare_contour
from planner.bruteforce import GridSpec, brute_force_cages
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour

g = load_gripper("data/grippers/equilateral.gripper.json")
c = prepare_contour(offset_contour(prepare_contour(load_contour("data/corpus/random-745.contour.json")), 0.005))
spec = GridSpec.auto(c, g)
print(spec)
r = brute_force_cages(c, g, spec, min_persistence=0.5, relative_error=0.25)
for e in r.cages if hasattr(r, "cages") else r.events:
    print(
        "%.3f +- %.3f -> %s +- %.3f (%s) pose %s"
        % (
            e.birth_sigma * 1e3,
            e.birth_error * 1e3,
            None if e.death_sigma is None else "%.3f" % (e.death_sigma * 1e3),
            (e.death_error or 0) * 1e3,
            e.merged_with,
            np.round(e.birth_pose, 4),
        )
    )
