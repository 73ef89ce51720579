"""The one strategy registry: every name a scenario's ``[job] strategy`` or an experiment's ``grid.strategies`` may
use, what it means and where it applies.

* ``caging``: planner.target's maximal-tolerance target inside the grasp's cage (PickConfig.target ``planner``);
  scenarios and experiments.
* ``midpoint``, ``auto``: the pick's other target modes (PickConfig.target of the same name); scenarios.
* ``direct``, ``naive``: the experiments' baselines (the immobilizing grasp's own pose opened a little beyond
  sigma_0; the perceived centroid opened to sigma_max - margin); experiments only.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Strategy", "REGISTRY", "SCENARIO_STRATEGIES", "EXPERIMENT_STRATEGIES"]


@dataclass(frozen=True)
class Strategy:
    name: str
    target: str | None       # the PickConfig.target mode a pick with this strategy runs (None: set per trial)
    scenario: bool           # allowed as a scenario's [job] strategy
    experiment: bool         # allowed in an experiment's grid.strategies


REGISTRY: dict[str, Strategy] = {s.name: s for s in (
    Strategy("caging", "planner", scenario=True, experiment=True),
    Strategy("midpoint", "midpoint", scenario=True, experiment=False),
    Strategy("auto", "auto", scenario=True, experiment=False),
    Strategy("direct", None, scenario=False, experiment=True),
    Strategy("naive", None, scenario=False, experiment=True),
)}

#: scenario strategy -> PickConfig.target
SCENARIO_STRATEGIES = {s.name: s.target for s in REGISTRY.values() if s.scenario}
#: the experiments' strategies, in their report order
EXPERIMENT_STRATEGIES = tuple(s.name for s in REGISTRY.values() if s.experiment)
