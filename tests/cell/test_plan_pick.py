"""plan_pick's search over grasps (cell.pipeline.plan): which grasps use up the target tries. No PyBullet."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from cell.core.config import PickConfig
from cell.core.gripper_params import GripperParams
from cell.pipeline import plan as plan_mod
from cell.pipeline.plan import PerceptionState, PlanError, plan_pick
from planner import shapes
from planner import target as target_mod
from planner.offset import offset_contour

PJ = GripperParams(kind="parallel-jaw", sigma_max=0.15, c=0.07)


@pytest.fixture(scope="module")
def peanut_state():
    per = SimpleNamespace(finger_contour=offset_contour(shapes.peanut(), 0.005), fit_residual=0.0, height=0.03,
                          outline_height=None)
    return PerceptionState(per, None, None, 0.0)


def _first_fails(monkeypatch, exc_type):
    """planner.target.plan_target raising ``exc_type`` for the most persistent grasp, planning the others."""
    real = target_mod.plan_target
    calls = []

    def fake(report, k, **kw):
        calls.append(k)
        if k == report.ranked(1e-3)[0]:
            raise exc_type(f"grasp {k}: made to fail")
        return real(report, k, **kw)

    monkeypatch.setattr(target_mod, "plan_target", fake)
    monkeypatch.setattr(plan_mod, "_MAX_TARGET_TRIES", 1)
    return calls


def test_a_grasp_found_uncaged_does_not_use_up_a_try(monkeypatch, peanut_state):
    calls = _first_fails(monkeypatch, target_mod.NotCagedError)
    p = plan_pick(peanut_state, PJ, PickConfig(object="peanut", gripper=PJ, target="planner"))
    order = p.report.ranked(1e-3)
    assert calls == order[:2] and p.grasp_index == order[1] and p.source == "planner.target"


def test_a_failed_target_search_uses_up_a_try(monkeypatch, peanut_state):
    calls = _first_fails(monkeypatch, target_mod.TargetError)
    with pytest.raises(PlanError, match="made to fail"):
        plan_pick(peanut_state, PJ, PickConfig(object="peanut", gripper=PJ, target="planner"))
    assert len(calls) == 1


def _local_first(monkeypatch, n_local):
    """plan_target marking the plans of the ``n_local`` most persistent grasps as found on local slices only."""
    import dataclasses

    real = target_mod.plan_target
    calls = []

    def fake(report, k, **kw):
        calls.append(k)
        p = real(report, k, **kw)
        return dataclasses.replace(p, local=True) if k in report.ranked(1e-3)[:n_local] else p

    monkeypatch.setattr(target_mod, "plan_target", fake)
    return calls


def test_a_target_on_local_slices_gives_way_to_a_resolved_cage(monkeypatch, peanut_state):
    calls = _local_first(monkeypatch, 1)
    p = plan_pick(peanut_state, PJ, PickConfig(object="peanut", gripper=PJ, target="planner"))
    order = p.report.ranked(1e-3)
    assert calls == order[:2] and p.grasp_index == order[1] and not p.external.local


def test_a_target_on_local_slices_is_used_when_no_cage_is_resolved(monkeypatch, peanut_state):
    calls = _local_first(monkeypatch, 99)
    p = plan_pick(peanut_state, PJ, PickConfig(object="peanut", gripper=PJ, target="planner"))
    order = p.report.ranked(1e-3)
    assert calls == order[:12] and p.grasp_index == order[0] and p.external.local
