"""The lift's physics substeps (PickConfig.lift_substeps, cell.sim.simulator.Simulator.set_substeps): a prism
squeezed in the parallel jaw at the lift force is a stiff contact problem that the solver blew up at 1/240 s."""
from __future__ import annotations

from pathlib import Path

import pytest

from cell.core.config import PickConfig
from cell.sim.runner import run_pick
from cell.sim.simulator import Simulator, SimulatorError

LOGO = str(Path(__file__).resolve().parents[2] / "data" / "corpus" / "logo.contour.json")


def _drop(substeps: int) -> tuple[float, float]:
    with Simulator() as sim:
        cs = sim.collision_shape(sim.GEOM_BOX, halfExtents=[0.01, 0.01, 0.01])
        body = sim.multi_body(0.1, cs, -1, basePosition=[0, 0, 1.0])
        sim.set_substeps(substeps)
        sim.step(120)                                  # 0.5 s of free fall
        return sim.time, sim.body_pose(body)[0][2]


def test_substeps_split_a_step_without_changing_the_clock_or_the_motion():
    (t1, z1), (t4, z4) = _drop(1), _drop(4)
    assert t1 == t4 == pytest.approx(0.5)
    # free fall: semi-implicit Euler falls g t dt / 2 farther than the exact 1/2 g t^2, so 4 substeps (dt / 4)
    # fall g t (dt - dt / 4) / 2 = 7.7 mm less; PyBullet's default linear damping slows both alike
    assert z1 == pytest.approx(1.0 - 0.5 * 9.81 * 0.25, abs=0.03)
    assert z4 - z1 == pytest.approx(9.81 * 0.5 * (1 / 240 - 1 / 960) / 2, rel=0.05)
    with Simulator() as sim, pytest.raises(SimulatorError, match="substeps must be a positive int"):
        sim.set_substeps(0)


def test_the_logo_held_in_the_parallel_jaw_is_lifted_not_launched():
    cfg = PickConfig(object=LOGO, gripper={"kind": "parallel-jaw"})
    without = run_pick(PickConfig(**{**cfg.__dict__, "lift_substeps": 1}))
    assert without.outcome.value == "physics-failure" and "spinning" in without.reason   # measured at 1/240 s
    res = run_pick(cfg)
    assert res.outcome.value == "grasped-predicted", res.reason
    assert res.lift.held and res.lift.object_rise > 0.08
