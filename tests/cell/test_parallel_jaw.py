"""The parallel-jaw gripper closes into the planner's grasp: fingers only, a frictionless closing on a prism.

The gripper alone (palm fixed at the grasp pose of ``planner.analyze`` on the finger-radius grown outline)
closes from sigma_0 + 4 mm on a prism moved 1.5 mm off the fixed bar toward the thumb, with the cell's
physics settings (PickConfig defaults: time step, solver iterations, drive force and speed, object mass,
table friction). The object slides onto the bar and must stall at the exact sigma_0.

The defect this guards against: with PyBullet's default rigid finger contact (ERP 0.2) the solver's
unconverged residual of a light object pinched between the 0.5 kg thumb and the rigid bar (fixed joints)
became 0.3-1.2 mm of penetration into the fixed fingers, and the stall sigma was 0.4-1.3 mm BELOW sigma_0
(here: ellipse -0.41 mm / 0.60 mm deep, peanut grasp 3 -0.77 mm / 0.80 mm; -1.2..-1.3 mm in the cell)
while the equilateral gripper ended within +0.1 mm. cell.robot now gives the finger contacts ERP 0.9
(stiffness 1e7 N/m): ellipse +0.15 mm / 0.07 mm, peanut +0.13 mm / 0.10 mm, equilateral +0.07 mm.

Tolerances: sigma_end - sigma_0 in [-0.1, +0.4] mm (the table friction may stop the object a hair
early; it never ends below sigma_0 by more than the 0.1 mm collision margins) and no finger more than
0.2 mm inside the object.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cell.core.config import PickConfig
from cell.core.gripper_params import GripperParams
from cell.sim.objects import object_pose, spawn_prism
from cell.sim.robot import FINGER_CONTACT_ERP, FINGER_CONTACT_STIFFNESS, load_gripper
from cell.sim.simulator import Simulator
from planner import shapes
from planner.analysis import analyze
from planner.offset import offset_contour

RHO = 0.005
HEIGHT = 0.03
PJ = GripperParams(kind="parallel-jaw", sigma_max=0.15, c=0.07, finger_radius=RHO)
EQ = GripperParams(kind="equilateral", sigma_max=0.12, finger_radius=RHO)
#: the cell's physics and drive settings
CELL = {f.name: f.default for f in dataclasses.fields(PickConfig)}

SIGMA_LOW, SIGMA_HIGH = -1e-4, 4e-4     # m: allowed sigma_end - sigma_0
MAX_PENETRATION = 2e-4                  # m: deepest finger contact inside the object


@pytest.fixture(autouse=True)
def _mesh_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path_factory.getbasetemp() / "meshes"))


_REPORTS: dict = {}


def _report(shape: str, params: GripperParams):
    key = (shape, params.kind)
    if key not in _REPORTS:
        grown = offset_contour(shapes.by_name(shape), RHO, tol=1e-5)
        _REPORTS[key] = analyze(grown, params.planner_gripper())
    return _REPORTS[key]


def _compose(a, b):
    """Pose b (x, y, theta) given in the frame of pose a, in the world."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def close_on_grasp(shape: str, params: GripperParams, k: int, shift: float = 1.5e-3, **gripper_kwargs) -> dict:
    """Fingers-only closing into grasp k of ``shape``: the object starts ``shift`` m off the grasp along the
    gripper's +y (the parallel jaw's thumb side, away from its fixed bar). Returns the stall sigma error,
    the deepest finger penetration (m) and the object's motion."""
    grasp = _report(shape, params).grasps[k]
    s0 = grasp.sigma0
    gripper_pose = (0.0, 0.0, 0.4)
    # object pose such that the gripper is at the grasp pose in the object frame, then shifted by `shift`
    gx, gy, gt = grasp.grasp.pose
    obj_theta = gripper_pose[2] - gt
    c, s = math.cos(obj_theta), math.sin(obj_theta)
    obj = (gripper_pose[0] - (c * gx - s * gy), gripper_pose[1] - (s * gx + c * gy), obj_theta)
    assert np.allclose(_compose(obj, grasp.grasp.pose), gripper_pose)
    off = (-math.sin(gripper_pose[2]) * shift, math.cos(gripper_pose[2]) * shift)
    obj = (obj[0] + off[0], obj[1] + off[1], obj[2])
    with Simulator(seed=0, time_step=CELL["time_step"], solver_iterations=CELL["solver_iterations"]) as sim:
        table = sim.load_table(position=(0.0, 0.0, 0.0), lateral_friction=CELL["table_friction"])
        sim.change_dynamics(table, -1, collisionMargin=1e-4)
        body = spawn_prism(sim, shapes.by_name(shape), HEIGHT, obj, mass=CELL["object_mass"], friction=1.0)
        g = load_gripper(sim, params, position=(gripper_pose[0], gripper_pose[1], params.finger_length + 0.005),
                         yaw=gripper_pose[2], collision_margin=1e-4, sigma_init=s0 + 4e-3,
                         finger_friction=CELL["finger_friction"], **gripper_kwargs)
        sim.step(1)
        g.set_sigma(params.sigma_lower, speed=CELL["closing_speed"], force=PickConfig().closing_force)
        sim.step(int(round(1.5 / sim.time_step)))
        sigma = g.sigma()
        depth = -min([c.distance for c in g.contacts()] + [0.0])
        fingers = g.in_contact().tolist()
        moved = object_pose(sim, body)
    return {"sigma_error": sigma - s0, "penetration": depth, "in_contact": fingers,
            "moved": (moved[0] - obj[0], moved[1] - obj[1], moved[2] - obj[2])}


@pytest.mark.parametrize("shape,k", [("ellipse", 0), ("peanut", 3)], ids=["ellipse", "peanut-grasp3"])
def test_parallel_jaw_stalls_at_sigma0(shape, k):
    r = close_on_grasp(shape, PJ, k)
    assert r["in_contact"] == [True, True, True]
    assert SIGMA_LOW <= r["sigma_error"] <= SIGMA_HIGH, f"stall sigma {r['sigma_error'] * 1e3:+.3f} mm off sigma_0"
    assert r["penetration"] < MAX_PENETRATION, f"a finger {r['penetration'] * 1e3:.3f} mm inside the object"
    assert math.hypot(*r["moved"][:2]) > 1e-3          # the object did slide onto the bar


def test_equilateral_control_stalls_at_sigma0():
    r = close_on_grasp("ellipse", EQ, 0, shift=0.0)
    assert r["in_contact"] == [True, True, True]
    assert SIGMA_LOW <= r["sigma_error"] <= SIGMA_HIGH
    assert r["penetration"] < MAX_PENETRATION


def test_rigid_default_contact_shows_the_defect():
    """The experiment is sharp: PyBullet's default finger contact (contact_stiffness None) leaves the
    parallel jaw more than 0.25 mm below sigma_0 with a fixed finger deep in the object."""
    r = close_on_grasp("ellipse", PJ, 0, contact_stiffness=None)
    assert r["sigma_error"] < -2.5e-4
    assert r["penetration"] > 2.5e-4


def test_finger_contact_settings_reach_every_finger_and_survive_friction_changes():
    with Simulator(seed=0) as sim:
        g = load_gripper(sim, PJ, collision_margin=1e-4)
        g.set_finger_friction(1.0)
        kdt = FINGER_CONTACT_STIFFNESS * sim.time_step
        for link in g.finger_links:
            info = sim.dynamics_info(g.body, link)
            assert info[1] == 1.0
            assert info[9] == pytest.approx(FINGER_CONTACT_STIFFNESS)
            assert kdt / (kdt + info[8]) == pytest.approx(FINGER_CONTACT_ERP)   # ERP = k dt / (k dt + d)
        palm = sim.dynamics_info(g.body, -1)
        assert palm[9] != pytest.approx(FINGER_CONTACT_STIFFNESS)               # only the fingers
        with pytest.raises(ValueError):
            g.set_contact_stiffness(0.0)
        with pytest.raises(ValueError):
            g.set_contact_stiffness(1e7, erp=1.5)
