"""Scenario value types: :class:`ScenarioError`, :class:`Expectation` (what a run must show, see
cell.bench.scenario) and :class:`Scenario` (a validated scenario file, see cell.bench.scenario_schema), and
the two registries the scenario files use (``[job] strategy`` values, the grasp outcomes)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cell.core.config import Outcome, PickConfig
from cell.core.strategies import SCENARIO_STRATEGIES

__all__ = ["ScenarioError", "Expectation", "Scenario", "GRASP_OUTCOMES", "STRATEGIES"]

#: [job] strategy -> PickConfig.target (the one registry: cell.core.strategies)
STRATEGIES = SCENARIO_STRATEGIES
#: outcomes that mean the gripper closed on the object and lifted it
GRASP_OUTCOMES = frozenset({Outcome.GRASPED_PREDICTED.value, Outcome.GRASPED_OTHER.value})


class ScenarioError(ValueError):
    """An invalid scenario file (one line naming the file and the key)."""


@dataclass(frozen=True)
class Expectation:
    """What a scenario's run must show (see cell.bench.scenario). outcomes: accepted Outcome values; reason: a
    substring of the run's reason (None: any); max_finger_error_mm (mm, finger centres vs the prediction),
    max_sigma_error_mm (mm, |sigma - sigma_0|), max_cycle_time_s (s, recorded run duration): None = no
    bound; checks: "all" or the names of the commissioning checks that must pass; allowed_contacts,
    min_lift_ratio: passed to cell.bench.commissioning.run_checks (None / () = its defaults); golden: a recorded
    run (cell.bench.recording.RunLog .npz) the run must not depart from beyond cell.bench.comparison.Tolerances."""

    outcomes: tuple[str, ...] = (Outcome.GRASPED_PREDICTED.value,)
    reason: str | None = None
    max_finger_error_mm: float | None = None
    max_sigma_error_mm: float | None = None
    max_cycle_time_s: float | None = None
    checks: str | tuple[str, ...] = "all"
    allowed_contacts: tuple[str, ...] = ()
    min_lift_ratio: float | None = None
    golden: str | None = None

    @property
    def expects_grasp(self) -> bool:
        """Whether a grasp outcome is accepted (then ``checks = "all"`` applies)."""
        return any(o in GRASP_OUTCOMES for o in self.outcomes)

    def commissioning_expect(self) -> dict:
        """The ``expect`` mapping of cell.bench.commissioning.run_checks for this expectation (only given keys)."""
        d: dict[str, Any] = {}
        if self.max_finger_error_mm is not None:
            d["max_finger_error_mm"] = self.max_finger_error_mm
        if self.max_cycle_time_s is not None:
            d["max_cycle_time_s"] = self.max_cycle_time_s
        if self.allowed_contacts:
            d["allowed_contacts"] = list(self.allowed_contacts)
        if self.min_lift_ratio is not None:
            d["min_lift_ratio"] = self.min_lift_ratio
        return d

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["outcomes"] = list(self.outcomes)
        d["checks"] = self.checks if isinstance(self.checks, str) else list(self.checks)
        d["allowed_contacts"] = list(self.allowed_contacts)
        return d


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: name, description, the file it came from (``path``, None if built in
    memory), the run's PickConfig (radians, resolved contour paths) and the Expectation. object_names: the
    objects' names in file order; pick_index: the 0-based index of the object to pick among them."""

    name: str
    description: str
    path: Path | None
    config: PickConfig
    expect: Expectation
    object_names: tuple[str, ...] = ()
    pick_index: int = 0
