"""Probe: does the closing from the target, on the slab re-perceived a few mm higher, end elsewhere?"""

import sys

import numpy as np

from cell.experiments.spec import TrialSpec
from cell.pipeline.plan import _perceive_frame, perceive_object, plan_pick
from cell.sim.cell import build_cell
from planner.analysis import analyze
from planner.topology import descend

obj = sys.argv[1]
spec = TrialSpec(object=obj, pick={"object_pose": [0.55, 0.0, 0.4], "table_friction": 0.4})
cfg = spec.pick_config()
cell = build_cell(cfg)
hw = cell.hardware
st = perceive_object(hw, cfg)
plan = plan_pick(st, hw.gripper.params, cfg)
per = plan.perception or st.perception
h0 = per.outline_height
print(
    obj,
    "h0 %.1f mm" % (h0 * 1e3),
    "grasp",
    plan.grasp_index,
    "sigma0 %.2f sigma_t %.2f" % (plan.sigma0 * 1e3, plan.sigma_t * 1e3),
    "walls",
    np.round(np.array(plan.contact_walls) * 1e3, 2),
    plan.shallow,
)
rep = plan.report
q0 = np.r_[plan.pose, plan.sigma_t]
for dh in (0.0, 0.5e-3, 1.0e-3, 1.5e-3, 2.0e-3, 3.0e-3):
    p2 = _perceive_frame(st.frame, st.calibration, hw.gripper.params, cfg, h0 + dh)
    rep2 = analyze(p2.contour, rep.gripper) if False else None
    res = descend(p2.finger_contour, rep.gripper, q0, {}, [g.grasp for g in rep.grasps])
    print(
        " +%.1f mm: end sigma %.2f mm, status %s label %d, pose %s"
        % (dh * 1e3, res.sigma * 1e3, res.status, res.label, np.round(res.pose, 4))
    )
cell.close()
