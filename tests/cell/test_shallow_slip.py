"""The shallow-slip model of a disturbed part (cell.pipeline.shallow_slip): where the closing ends on the slab
above a shallow contact, its use by plan_pick, and the rendered teddy and random_urdfs/008 it was measured on."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cell.core.config import PickConfig
from cell.core.gripper_params import GripperParams
from cell.pipeline import plan as plan_mod
from cell.pipeline.plan import plan_pick
from cell.pipeline.shallow_slip import slip_closing, slip_reason
from planner.grippers import EquilateralGripper
from planner.shapes import circle
from tests.cell.test_contact_walls import _Plan, _state  # the same fake plan and perception state


def _radius(contour) -> float:
    pts = contour.eval(np.linspace(0.0, contour.n, 720, endpoint=False))
    return float(np.linalg.norm(pts - contour.centroid, axis=1).mean())


@pytest.mark.parametrize("shrink, off", [(1.5e-3, True), (0.5e-3, False), (0.0, False)])
def test_the_closing_on_a_smaller_disc_ends_at_its_radius_and_is_off_past_the_sigma_tolerance(shrink, off):
    # an equilateral gripper closes on a disc of radius r at sigma = r (a family of grasps)
    g = EquilateralGripper(0.12)
    planned = circle(radius=0.04)
    r0 = _radius(planned)
    slab = circle(radius=0.04 - shrink)
    res = slip_closing(slab, g, (0.001, -0.002, 0.3), 0.05, r0, 1e-3)
    assert res is not None
    assert res.sigma_end == pytest.approx(_radius(slab), abs=2e-5)
    assert res.off is off
    assert res.to_dict()["off_grasp"] is off
    if off:
        line = slip_reason(res, 0.003)
        assert f"{(_radius(slab) - r0) * 1e3:+.2f} mm off sigma_0" in line and "3.0 mm higher" in line


def test_a_start_with_a_finger_inside_the_slab_gives_no_slip_answer():
    g = EquilateralGripper(0.12)
    assert slip_closing(circle(radius=0.04), g, (0.0, 0.0, 0.0), 0.02, 0.039, 1e-3) is None


# ------------------------------------------------------------------------------------ plan_pick keeps the slab
def _fake(monkeypatch, shallow: bool):
    asked = []

    def perceive(frame, cal, params, config, h):
        asked.append(round(h * 1e3, 1))
        return SimpleNamespace(outline_height=h, height=0.06, finger_contour=f"finger contour at {h * 1e3:.1f} mm")

    def plan_on(state, params, config):
        return _Plan(1, ("finger 1 ...",) if shallow else (), (0.02, 0.001, 0.03))

    monkeypatch.setattr(plan_mod, "_perceive_frame", perceive)
    monkeypatch.setattr(plan_mod, "plan_on", plan_on)
    return asked


def test_a_shallow_grasp_carries_the_finger_contour_of_the_slab_min_contact_wall_higher(monkeypatch):
    asked = _fake(monkeypatch, shallow=True)
    plan = plan_pick(_state(), GripperParams(kind="equilateral"), PickConfig(object="teddy", min_contact_wall=0.003))
    assert plan.shallow and plan.slip_contour == "finger contour at 21.0 mm"
    assert asked[-1] == 21.0


def test_a_grasp_on_walls_or_the_rule_switched_off_has_no_slip_slab(monkeypatch):
    _fake(monkeypatch, shallow=False)
    assert plan_pick(_state(), GripperParams(kind="equilateral"), PickConfig(object="teddy")).slip_contour is None
    _fake(monkeypatch, shallow=True)
    plan = plan_pick(_state(), GripperParams(kind="equilateral"), PickConfig(object="teddy", min_contact_wall=0.0))
    assert plan.slip_contour is None


# ------------------------------------------------------------------------------------ on rendered parts
@pytest.mark.parametrize("part, off", [("teddy", True), ("random_urdfs/008", False)])
def test_the_shaken_teddy_slips_off_its_shallow_grasp_and_random_urdfs_008_does_not(part, off):
    # measured (configs/parts.toml, 2 mm shake): the teddy closed 1.9-2.0 mm below sigma_0 in 9 of 9 trials,
    # random_urdfs/008 into its grasp in 7 of 7
    from cell.pipeline.plan import perceive_object
    from cell.pipeline.shallow_slip import slip_prediction
    from cell.sim.cell import build_cell

    cfg = PickConfig(object=part, object_pose=(0.55, 0.0, 0.4), table_friction=0.4)
    cell = build_cell(cfg)
    try:
        state = perceive_object(cell.hardware, cfg)
        plan = plan_pick(state, cell.hardware.gripper.params, cfg)
    finally:
        cell.close()
    assert plan.shallow and plan.slip_contour is not None
    slip = slip_prediction(plan.slip_contour, plan, (0.0, 0.0, 0.0), plan.report.contour.centroid,
                           cfg.sigma_tolerance)
    assert slip is not None and slip.off is off
    assert slip.sigma_end < plan.sigma0 + 1e-4        # the higher slab is never wider at the contacts


@pytest.mark.parametrize("shrink, expect", [(1.5e-3, 1), (0.5e-3, 0)])
def test_the_slip_map_marks_the_displacements_whose_closing_ends_off_the_grasp(shrink, expect):
    from cell.experiments.predict import _slip_map

    planned = circle(radius=0.04)
    g = EquilateralGripper(0.12)
    cp = SimpleNamespace(slip_contour=circle(radius=0.04 - shrink), report=SimpleNamespace(contour=planned, gripper=g),
                         pose=(0.0, 0.0, 0.3), sigma_t=0.05, sigma0=_radius(planned))
    plans = SimpleNamespace(caging=cp, sigma_tolerance=1e-3)
    grid = np.linspace(-1e-3, 1e-3, 7)
    DX, DY = np.meshgrid(grid, grid, indexing="xy")
    disp = np.c_[DX.ravel(), DY.ravel(), np.zeros(DX.size)]
    where = np.ones(DX.shape, bool)
    where[:, :3] = False                              # outside the predicted region: not evaluated
    m = _slip_map(plans, disp, DX.shape, where)
    assert m.shape == DX.shape and (m[:, 3:] == expect).all() and (m[:, :3] == 0).all()
    assert _slip_map(SimpleNamespace(caging=SimpleNamespace(slip_contour=None)), disp, DX.shape, where) is None
