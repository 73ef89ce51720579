"""Probe a shaken descent: per physics step in the 'descent' phase, the closest distance of each finger to the
part (PyBullet getClosestPoints), the tcp height, and the part's offset from its start."""

import sys

import numpy as np
import pybullet as p

import cell.sim.cell as C
from cell.core.config import PickConfig
from cell.sim.runner import run_pick

obj = sys.argv[1]
dx, dy = float(sys.argv[2]), float(sys.argv[3])
rows = []
orig = C.Cell._after_step


def after(self):
    if self.current_phase == "descent":
        fl = self.robot.gripper.finger_links
        d = []
        for L in fl:
            cps = p.getClosestPoints(self.robot.body, self.object, 0.01, linkIndexA=L, physicsClientId=self.sim.client)
            d.append(min([c[8] for c in cps], default=0.01))
        pos, _ = self.sim.body_pose(self.object)
        rows.append((self.sim.time, self.robot.tcp_pose()[0][2], pos[0], pos[1], *d))
    orig(self)


C.Cell._after_step = after
cfg = PickConfig(
    object=obj,
    object_pose=(0.55, 0.0, 0.4),
    table_friction=0.4,
    displacement=(dx, dy, 0.0),
    vibration={"amplitude": 0.002, "frequency": 5.0},
)
res = run_pick(cfg)
print(res.outcome.value, res.reason)
R = np.array(rows)
R[:, 2:4] -= R[0, 2:4]
mind = R[:, 4:].min(axis=1)
k = int(np.argmin(mind))
print(
    "descent %.2f s, tcp z %.1f -> %.1f mm; min finger distance %.2f mm, t=%.3f (tcp z %.1f mm), part offset (%.2f, %.2f) mm"
    % (
        R[-1, 0] - R[0, 0],
        R[0, 1] * 1e3,
        R[-1, 1] * 1e3,
        mind[k] * 1e3,
        R[k, 0] - R[0, 0],
        R[k, 1] * 1e3,
        R[k, 2] * 1e3,
        R[k, 3] * 1e3,
    )
)
# time the min distance stays below 1 mm, and the part's excursion range over the descent
low = mind < 1e-3
print("steps within 1 mm: %d of %d (%.3f s)" % (low.sum(), len(R), low.sum() * (R[1, 0] - R[0, 0])))
print(
    "part offset range x %.2f..%.2f y %.2f..%.2f mm"
    % (R[:, 2].min() * 1e3, R[:, 2].max() * 1e3, R[:, 3].min() * 1e3, R[:, 3].max() * 1e3)
)
for i in range(0, len(R), max(1, len(R) // 25)):
    print(
        "  t %.3f z %.1f off (%.2f, %.2f) d %s"
        % (R[i, 0] - R[0, 0], R[i, 1] * 1e3, R[i, 2] * 1e3, R[i, 3] * 1e3, np.round(R[i, 4:] * 1e3, 2))
    )
