"""For each part of a parts.toml run: each trial's fingers at the displaced target: clearance to the perceived
finger contour and the wall (outline_z - outline height) at the nearest outline point."""

import collections
import json
import sys

import numpy as np

from cell.experiments.spec import TrialSpec
from cell.pipeline.contact_walls import contact_walls
from cell.pipeline.plan import perceive_object, plan_pick
from cell.sim.cell import build_cell
from planner.target import displaced_gripper_poses

recs = [json.loads(l) for l in open(sys.argv[1])]
byobj = collections.defaultdict(list)
for r in recs:
    if r.get("prediction") and r["strategy"] == "caging":
        byobj[r["spec"]["object"]].append(r)
out = []
for obj, rs in byobj.items():
    spec = TrialSpec(object=obj, pick={"object_pose": [0.55, 0.0, 0.4], "table_friction": 0.4})
    cfg = spec.pick_config()
    cell = build_cell(cfg)
    hw = cell.hardware
    st = perceive_object(hw, cfg)
    plan = plan_pick(st, hw.gripper.params, cfg)
    per = plan.perception or st.perception
    rep = plan.report
    for r in rs:
        d = r["disturbance"]["effective_displacement"]
        pose = displaced_gripper_poses(plan.pose, [d], tuple(rep.contour.centroid))[0]
        F = rep.gripper.fingers(pose, plan.sigma_t)
        clr = rep.contour.signed_distance(F)[0]
        k = int(np.argmin(clr))
        # the nearest point of the object outline to that finger, and its wall
        s, _ = per.contour.closest(F[k : k + 1])
        P = per.contour.eval(s)
        w = contact_walls(per, P)[0]
        p = r["prediction"]
        e = p.get("envelope") or {}
        out.append(
            dict(
                obj=obj,
                vib=bool(r["spec"]["vibration"]),
                clr=float(clr[k]) * 1e3,
                wall=float(w) * 1e3,
                env=e.get("min_clearance_mm"),
                pred=p["predicted"],
                obs=r["closed_class"],
            )
        )
        print(
            obj,
            out[-1]["vib"],
            round(out[-1]["clr"], 2),
            round(out[-1]["wall"], 2),
            out[-1]["env"] and round(out[-1]["env"], 2),
            p["predicted"],
            r["closed_class"],
            flush=True,
        )
    cell.close()
json.dump(out, open(sys.argv[2], "w"))
