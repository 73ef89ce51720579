"""Shallow contacts of a 3-D part (cell.pipeline.contact_walls) and what the pick does with them: the wall at a
contact from the depth image, the plan's choice of outline height (cell.pipeline.plan.plan_pick) and the
prediction's uncertainty (cell.sim.disturbance.shallow_contact_uncertainty). No PyBullet except the last
test, which perceives the rendered teddy and mug."""
from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from cell.core.config import PART_OUTLINE_RETRY_FRACTIONS, PickConfig
from cell.core.gripper_params import GripperParams
from cell.pipeline import plan as plan_mod
from cell.pipeline.contact_walls import WALL_RADIUS, contact_walls, shallow_contact_reasons
from cell.pipeline.plan import PerceptionState, PlanError, plan_pick
from cell.sim.disturbance import shallow_contact_uncertainty


def _ring(n=400, r=0.03):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[r * np.cos(a), r * np.sin(a)], a


def test_the_wall_is_the_tallest_outline_point_near_the_contact_above_the_fingertips():
    xy, a = _ring()
    # a wall 25 mm tall all round but for a sloped sector near angle 0 where the surface crosses 10 mm at 11 mm
    z = np.where(np.abs(np.angle(np.exp(1j * a))) < 0.2, 0.011, 0.025)
    per = SimpleNamespace(outline_height=0.010, outline_z=z, outline_xy=xy)
    w = contact_walls(per, [[0.03, 0.0], [0.0, 0.03], [-0.03, 0.0], [0.0, 0.0]])
    assert w[0] == pytest.approx(0.001)
    assert w[1] == pytest.approx(0.015) and w[2] == pytest.approx(0.015)
    assert math.isnan(w[3])                               # no outline point within WALL_RADIUS of the centre
    # a contact next to the sloped sector sees the wall beside it within the radius: the tallest point counts
    edge = 0.2 * 0.03 + 0.5 * WALL_RADIUS
    w_edge = contact_walls(per, [[0.03 * math.cos(edge / 0.03), 0.03 * math.sin(edge / 0.03)]])
    assert w_edge[0] == pytest.approx(0.015)


def test_a_prism_outline_has_no_walls_to_judge():
    xy, _ = _ring()
    assert contact_walls(SimpleNamespace(outline_height=None, outline_z=None, outline_xy=xy), xy[:3]) is None
    assert shallow_contact_reasons(None, 0.003) == []


def test_shallow_contacts_are_named_by_finger_from_one():
    lines = shallow_contact_reasons(np.array([0.012, 0.0011, np.nan]), 0.003)
    assert len(lines) == 2
    assert lines[0].startswith("finger 2 touches a sloped face: 1.1 mm") and "below 3.0 mm" in lines[0]
    assert lines[1].startswith("finger 3: no outline point")
    assert shallow_contact_reasons(np.array([0.012, 0.0011]), 0.0) == []          # 0 switches it off
    assert shallow_contact_reasons(np.array([0.003, 0.02]), 0.003) == []          # at the bound: a wall


def test_only_a_prediction_of_the_planned_grasp_rests_on_its_contacts():
    shallow = ("finger 2 touches a sloped face: ...",)
    assert shallow_contact_uncertainty(0, shallow) == ["the planned grasp has a shallow contact: " + shallow[0]]
    for code in (1, 2, 3):                     # another grasp, an escape, a finger landing on the part
        assert shallow_contact_uncertainty(code, shallow) == []
    assert shallow_contact_uncertainty(0, ()) == []


# ------------------------------------------------------------------------------------ plan_pick's heights
def _fake_planning(monkeypatch, shallow_at: set, fail_at: set = frozenset(), weakest: dict | None = None):
    """plan_on faked: a plan whose shallow lines depend on the perception's outline height (mm, rounded);
    _perceive_frame faked: a perception at the asked height; ``weakest``: the weakest contact's wall (m) by
    height (default 1 mm where shallow, 10 mm elsewhere). Returns the heights planned on, in order."""
    seen = []

    def perceive(frame, cal, params, config, h):
        return SimpleNamespace(outline_height=h, height=0.06, finger_contour=None)

    def plan_on(state, params, config):
        h = round(state.perception.outline_height * 1e3, 1)
        seen.append(h)
        if h in fail_at:
            raise PlanError(f"no plan at {h} mm")
        w = (weakest or {}).get(h, 0.001 if h in shallow_at else 0.010)
        return _Plan(int(h), ("finger 1 ...",) if h in shallow_at else (), (0.02, w, 0.03))

    monkeypatch.setattr(plan_mod, "_perceive_frame", perceive)
    monkeypatch.setattr(plan_mod, "plan_on", plan_on)
    return seen


@dataclasses.dataclass(frozen=True)
class _Plan:
    grasp_index: int
    shallow: tuple
    contact_walls: tuple
    perception: object = None
    outline_heights: tuple = ()
    slip_contour: object = None


EQ = GripperParams(kind="equilateral")


def _state(h=0.018):
    return PerceptionState(SimpleNamespace(outline_height=h, height=0.06), frame=object(), true_pose=None,
                           wall_s=0.0, calibration=object())


def test_a_shallow_contact_moves_the_slab_up_to_the_first_height_whose_contacts_stand_on_walls(monkeypatch):
    seen = _fake_planning(monkeypatch, shallow_at={18.0, 24.0})
    plan = plan_pick(_state(), EQ, PickConfig(object="teddy"))
    assert seen == [18.0, 24.0, 30.0] and PART_OUTLINE_RETRY_FRACTIONS[:2] == (0.4, 0.5)
    assert plan.grasp_index == 30 and plan.perception.outline_height == pytest.approx(0.030)
    assert plan.outline_heights == pytest.approx((0.018, 0.024, 0.030))


def test_when_every_height_has_a_shallow_contact_the_default_slab_is_kept(monkeypatch):
    # the teddy's measured weakest walls (18.3, 24.5, 30.6 mm slabs): below the threshold they differ by about the
    # depth noise, so more of them is no reason to leave the default
    seen = _fake_planning(monkeypatch, shallow_at={18.0, 24.0, 30.0}, weakest={18.0: 0.0011, 24.0: 0.0016, 30.0: 0.0006})
    plan = plan_pick(_state(), EQ, PickConfig(object="teddy"))
    assert seen == [18.0, 24.0, 30.0]
    assert plan.grasp_index == 18 and plan.perception is None and plan.shallow
    assert plan.outline_heights == pytest.approx((0.018, 0.024, 0.030))


def test_a_plan_failure_on_the_default_slab_is_not_retried_at_other_heights(monkeypatch):
    seen = _fake_planning(monkeypatch, shallow_at=set(), fail_at={18.0})
    with pytest.raises(PlanError, match="no plan at 18.0 mm"):
        plan_pick(_state(), EQ, PickConfig(object="teddy"))
    assert seen == [18.0]


def test_a_higher_slab_without_a_plan_is_passed_over(monkeypatch):
    seen = _fake_planning(monkeypatch, shallow_at={18.0}, fail_at={24.0})
    plan = plan_pick(_state(), EQ, PickConfig(object="teddy"))
    assert seen == [18.0, 24.0, 30.0] and plan.grasp_index == 30


@pytest.mark.parametrize("config", [PickConfig(object="teddy", outline_height=0.018),     # the user's height
                                    PickConfig(object="teddy", min_contact_wall=0.0)])    # switched off
def test_a_given_outline_height_or_no_wall_rule_is_never_changed(monkeypatch, config):
    seen = _fake_planning(monkeypatch, shallow_at={18.0})
    plan = plan_pick(_state(), EQ, config)
    assert seen == [18.0] and plan.grasp_index == 18


# ------------------------------------------------------------------------------------ on rendered parts
def test_the_depth_image_tells_the_teddys_sloped_limb_from_the_mugs_wall(sim):
    from cell.core.camera import default_overhead_camera
    from cell.pipeline.perception import perceive
    from cell.sim.objects import spawn_mesh
    from cell.sim.render import render

    cam = default_overhead_camera(0.0)
    places = {"teddy": (-0.09, 0.0, 0.4), "mug": (0.09, 0.0, 0.4)}
    for name, pose in places.items():
        spawn_mesh(sim, name, pose)
    frame = render(sim, cam)
    walls = {}
    for name, h in (("teddy", 0.0183), ("mug", 0.018)):
        per = perceive(frame, cam, 0.0, outline_height=h, pick_near=places[name][:2])
        walls[name] = contact_walls(per, per.outline_xy)
    # the mug's slab boundary is its wall (rim 60 mm up; measured: median 32 mm, 4 % shallow: the handle's ends)
    assert np.nanmedian(walls["mug"]) > 0.025 and np.mean(walls["mug"] < 0.003) < 0.1
    # the lying teddy's limbs cross the fingertip height on sloped faces (measured: 35 % of its outline shallow),
    # its belly is a wall
    assert np.mean(walls["teddy"] < 0.003) > 0.2 and np.nanmax(walls["teddy"]) > 0.02


def test_a_finger_beside_a_sloped_face_gets_no_margin_and_one_beside_a_wall_or_a_prism_does():
    from cell.pipeline.contact_walls import finger_margins
    from planner.shapes import circle

    c = circle(radius=0.03)
    s = np.linspace(0.0, c.n, 400, endpoint=False)
    xy = c.eval(s)
    a = np.arctan2(xy[:, 1] - c.centroid[1], xy[:, 0] - c.centroid[0])
    z = np.where(np.abs(a) < 0.2, 0.011, 0.025)          # a sloped sector about angle 0, a 15 mm wall elsewhere
    per = SimpleNamespace(contour=c, outline_height=0.010, outline_z=z, outline_xy=xy)
    fingers = c.centroid + np.array([[0.0302, 0.0], [0.0, 0.0302], [-0.0302, 0.0]])
    assert finger_margins(per, fingers, 5e-4, 0.003) == pytest.approx([0.0, 5e-4, 5e-4])
    assert finger_margins(per, fingers, 5e-4, 0.0) == pytest.approx([5e-4] * 3)              # rule off
    prism = SimpleNamespace(contour=c, outline_height=None, outline_z=None, outline_xy=xy)
    assert finger_margins(prism, fingers, 5e-4, 0.003) == pytest.approx([5e-4] * 3)
    assert finger_margins(None, fingers, 5e-4, 0.003) == pytest.approx([5e-4] * 3)
