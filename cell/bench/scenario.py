"""Scenario files: a cell, its parts and what the run must show, as one TOML file (an integration test).

A scenario describes the cell layout, the gripper, the objects on the table, the disturbances, the
job's parameters and the expectations; :func:`load_scenario` validates it strictly into a
:class:`Scenario` (a :class:`cell.core.config.PickConfig` + an :class:`Expectation`), :func:`run_scenario`
runs it in the simulated cell (``cell.pick.run_pick(config, keep_log=True)``) and
:func:`check_expectation` lists every unmet expectation, one line each. ``scripts/run_cell.py --scenario
FILE`` and the pytest plugin ``cell.bench.pytest_plugin`` (``pytest -p cell.bench.pytest_plugin --scenarios DIR``)
are thin layers over these.

The file's schema and its validation live in :mod:`cell.bench.scenario_schema`, the value types in
:mod:`cell.bench.scenario_types`; this module re-exports both (the public entry points stay here) and runs
scenarios and checks their expectations.

Expectation semantics (:func:`check_expectation`): the outcome must be one of the accepted ones; the
reason must contain the substring; each given bound must hold (a bound on a run that never closed the
gripper is unmet); ``checks = "all"`` requires every EVALUATED check (passed is not None) to pass, but
only when a grasp outcome (grasped-predicted / grasped-other) is accepted: for an expected failure
(plan-failure, lost, ...) no check is required. A listed check must have been evaluated and passed.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cell.bench.scenario_schema import SECTIONS, discover, load_scenario, parse_scenario
from cell.bench.scenario_types import GRASP_OUTCOMES, STRATEGIES, Expectation, Scenario, ScenarioError

__all__ = ["ScenarioError", "Expectation", "Scenario", "ScenarioResult", "SECTIONS", "GRASP_OUTCOMES",
           "STRATEGIES", "load_scenario", "parse_scenario", "discover", "check_expectation", "run_scenario"]

log = logging.getLogger(__name__)


# =========================================================================================== checking
@dataclass
class ScenarioResult:
    """A scenario's run: the Scenario, the cell.pick.PickResult, the unmet expectations (one line each;
    empty = passed) and the commissioning checks (cell.bench.commissioning.Check; empty when the run kept no log)."""

    scenario: Scenario
    result: Any
    failures: list[str]
    checks: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.failures

    def verdict(self) -> str:
        """One line, then one indented line per unmet expectation."""
        if self.passed:
            return f"scenario {self.scenario.name}: PASSED (expectations met)"
        n = len(self.failures)
        return "\n".join([f"scenario {self.scenario.name}: FAILED ({n} expectation{'s' if n > 1 else ''} not met)"]
                         + [f"  - {f}" for f in self.failures])

    def to_dict(self) -> dict:
        s = self.scenario
        return {"scenario": {"name": s.name, "description": s.description, "path": str(s.path) if s.path else None,
                             "expect": s.expect.to_dict()},
                "passed": self.passed, "failures": list(self.failures),
                "checks": [c.to_dict() for c in self.checks], "result": self.result.to_dict()}


def _fmt(v) -> str:
    return "-" if v is None else (f"{v:.4g}" if isinstance(v, (int, float)) else str(v))


def _check_line(c) -> str:
    lim = f" (limit {_fmt(c.limit)} {c.unit})" if c.limit is not None else ""
    return f"check {c.name} failed: {_fmt(c.value)} {c.unit}{lim}: {c.detail}"


def check_expectation(scenario: Scenario, result) -> list[str]:
    """Every unmet expectation of ``scenario`` by the run ``result`` (cell.pick.PickResult), one line each
    (outcome, reason substring, error bounds, checks; see the module doc). Empty = all met."""
    ex = scenario.expect
    out: list[str] = []
    outcome = getattr(result.outcome, "value", str(result.outcome))
    if outcome not in ex.outcomes:
        want = ex.outcomes[0] if len(ex.outcomes) == 1 else "one of " + ", ".join(ex.outcomes)
        out.append(f"outcome: expected {want}, got {outcome} ({result.reason})")
    if ex.reason is not None and ex.reason not in result.reason:
        out.append(f"reason: expected it to contain {ex.reason!r}, got {result.reason!r}")
    ev = result.evaluation
    if ex.max_finger_error_mm is not None:
        errs = [v for v in (ev.finger_errors_mm if ev is not None else ()) if math.isfinite(v)]
        if not errs:
            out.append(f"max_finger_error_mm: no grasp was evaluated (outcome {outcome})")
        elif max(errs) > ex.max_finger_error_mm:
            out.append(f"max_finger_error_mm: finger error {max(errs):.3f} mm > {ex.max_finger_error_mm:g} mm")
    if ex.max_sigma_error_mm is not None:
        if ev is None:
            out.append(f"max_sigma_error_mm: no grasp was evaluated (outcome {outcome})")
        elif not abs(ev.sigma_error_mm) <= ex.max_sigma_error_mm:
            out.append(f"max_sigma_error_mm: sigma error {ev.sigma_error_mm:+.3f} mm, |.| > "
                       f"{ex.max_sigma_error_mm:g} mm")
    checks = list(getattr(result, "checks", None) or [])
    by_name = {c.name: c for c in checks}
    if ex.max_cycle_time_s is not None:
        log_ = getattr(result, "log", None)
        cyc = log_.cycle_time if log_ is not None else getattr(by_name.get("cycle-time"), "value", None)
        if cyc is None:
            out.append("max_cycle_time_s: the run kept no log (no cycle time)")
        elif cyc > ex.max_cycle_time_s:
            out.append(f"max_cycle_time_s: cycle time {cyc:.3f} s > {ex.max_cycle_time_s:g} s")
    # checks covered by a bound above are reported once, by the bound
    covered = {name for name, b in (("reached-grasp", ex.max_finger_error_mm), ("cycle-time", ex.max_cycle_time_s))
               if b is not None}
    if ex.checks == "all":
        if ex.expects_grasp and not checks:
            out.append("checks: the run has no commissioning checks (it kept no log)")
        elif ex.expects_grasp:
            out += [_check_line(c) for c in checks if c.passed is False and c.name not in covered]
    else:
        for name in ex.checks:
            c = by_name.get(name)
            if c is None:
                out.append(f"check {name}: not evaluated (the run has no such check)")
            elif c.passed is None:
                out.append(f"check {name}: not evaluated ({c.detail})")
            elif c.passed is False and name not in covered:
                out.append(_check_line(c))
    return out


def _golden_departures(golden_path: str, run_log, max_lines: int = 12) -> list[str]:
    """One failure line per departure of the run from the golden run (cell.bench.comparison.compare_runs)."""
    from cell.bench.comparison import compare_runs
    from cell.bench.recording import RunLog, RunLogError

    if run_log is None:
        return ["golden: the run kept no log to compare"]
    try:
        golden = RunLog.load(golden_path)
    except RunLogError as exc:
        return [f"golden: {exc}"]
    deps = compare_runs(golden, run_log).departures
    lines = [f"golden: {d.line()}" for d in deps[:max_lines]]
    if len(deps) > max_lines:
        lines.append(f"golden: ... and {len(deps) - max_lines} more departure(s)")
    return lines


def run_scenario(scenario: Scenario, record: str | os.PathLike | None = None,
                 images_dir: str | os.PathLike | None = None) -> ScenarioResult:
    """Run the scenario in the simulated cell (``cell.pick.run_pick(config, keep_log=True)``), recompute
    the commissioning checks with the scenario's bounds, and check the expectations. ``record``: write the
    run log (cell.bench.recording.RunLog .npz, meta carrying the scenario name, its expectation and verdict)
    there; ``images_dir``: the run's images (PickConfig.images_dir). OSError if the log cannot be written."""
    from cell.bench.commissioning import run_checks
    from cell.sim.runner import run_pick

    cfg = dataclasses.replace(scenario.config, record=None,
                              images_dir=str(images_dir) if images_dir is not None else scenario.config.images_dir)
    log.info("scenario %s: running", scenario.name)
    result = run_pick(cfg, keep_log=True)
    run_log = getattr(result, "log", None)
    extra = scenario.expect.commissioning_expect()
    if run_log is not None and extra:
        try:
            result.checks = run_checks(run_log, None, extra)
        except ValueError as exc:
            log.warning("scenario %s: could not re-run the checks with its bounds: %s", scenario.name, exc)
    failures = check_expectation(scenario, result)
    if scenario.expect.golden is not None:
        failures += _golden_departures(scenario.expect.golden, run_log)
    checks = list(getattr(result, "checks", None) or [])
    if run_log is not None:
        run_log.meta.update({
            "scenario": scenario.name, "scenario_file": str(scenario.path) if scenario.path else None,
            "expect": scenario.expect.to_dict(), "checks": [c.to_dict() for c in checks],
            "expectation": {"passed": not failures, "failures": list(failures)}})
        if record is not None:
            if isinstance(run_log.meta.get("config"), dict):
                run_log.meta["config"]["record"] = str(record)
            Path(record).parent.mkdir(parents=True, exist_ok=True)
            run_log.save(record)
    elif record is not None:
        failures.append(f"record: the run kept no log to write to {record}")
    log.info("scenario %s: %s", scenario.name, "passed" if not failures else f"{len(failures)} failure(s)")
    return ScenarioResult(scenario, result, failures, checks)
