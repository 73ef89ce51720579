import numpy as np

from planner import analyze
from planner.analysis import prepare_contour
from planner.descent import Descender
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour
from planner.topology import side_starts

g = load_gripper("data/grippers/equilateral.gripper.json")
c = prepare_contour(offset_contour(prepare_contour(load_contour("data/corpus/random-745.contour.json")), 0.005))
r = analyze(c, g)
D = Descender(c, g, [gr.grasp for gr in r.grasps])
for cp in sorted(r.critical_points, key=lambda c: c.sigma):
    if 0.0338 < cp.sigma < 0.0361 and cp.index == 1:
        print("%s %.4f fingers %s pose %s" % (cp.kind, cp.sigma * 1e3, cp.fingers, np.round(cp.pose, 4)))
        for q, cont in side_starts(c, g, cp, r.chains):
            res = D.run(q, cont)
            path = res.path
            s = path[:, 3]
            mono = np.all(np.diff(s) <= 1e-12)
            # finger gaps along the path (true signed distance of every finger)
            gaps = np.array([c.signed_distance(g.fingers(p[:3], p[3]))[0].min() for p in path])
            print(
                "   side -> label %d status %s sigma_end %.4f steps %d monotone %s min gap %.2e m, path len %.1f mm"
                % (
                    res.label,
                    res.status,
                    res.sigma * 1e3,
                    res.steps,
                    mono,
                    gaps.min(),
                    np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum() * 1e3,
                )
            )
