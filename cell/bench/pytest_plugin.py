"""pytest plugin: every scenario file of a folder is one test (cell.bench.scenario).

    pytest -p cell.bench.pytest_plugin scenarios/               # the repository's scenario folder
    pytest -p cell.bench.pytest_plugin --scenarios my_cell/     # another folder of *.toml scenario files

(or ``pytest_plugins = ["cell.bench.pytest_plugin"]`` in a ROOT conftest.py). What it adds:

* ``--scenarios DIR`` (default: the repository's ``scenarios/``). Given on the command line without test
  paths, pytest collects DIR; otherwise the ``*.toml`` files directly in DIR are collected whenever
  pytest's collection reaches them (e.g. ``pytest -p cell.bench.pytest_plugin scenarios/``).
* one test item per scenario file, its id the scenario's name (the file stem if the file does not load).
  It runs the scenario (cell.bench.scenario.run_scenario) and fails with the unmet expectations, one line
  each; a file that does not load fails with its one-line ScenarioError. The run's summary and the
  checks table are attached as a report section (shown for failures, or with ``-rA``).
* a ``scenario_file`` argument: a test function that takes it is parametrised over DIR's files
  (:func:`collect_params`), and the ``scenario_runner`` fixture (:func:`check_scenario`): load, run and
  ``pytest.fail`` with the unmet expectations.

Modules that do not load the plugin can use :func:`collect_params` and :func:`check_scenario` directly
(``@pytest.mark.parametrize("path", collect_params(folder))``).
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from cell.bench.scenario import Scenario, ScenarioError, ScenarioResult, discover, load_scenario, run_scenario

__all__ = ["DEFAULT_SCENARIOS", "ScenarioFailed", "ScenarioFile", "ScenarioItem", "collect_params",
           "check_scenario", "scenario_dir"]

#: the repository's scenario folder (the default of --scenarios)
DEFAULT_SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


class ScenarioFailed(AssertionError):
    """A scenario ran but did not meet its expectations (``str``: the verdict, one line per failure)."""

    def __init__(self, outcome: ScenarioResult):
        super().__init__(outcome.verdict())
        self.outcome = outcome


def _report(sr: ScenarioResult) -> str:
    from cell.bench.commissioning import format_checks

    text = sr.result.summary()
    if sr.checks:
        text += "\n" + format_checks(sr.checks)
    return text


def collect_params(folder: str | os.PathLike | None = None) -> list:
    """``pytest.param(path, id=<scenario name>)`` for every scenario file of ``folder`` (default: the
    repository's scenarios/); a file that does not load keeps its stem as id (its test then fails with
    the ScenarioError)."""
    out = []
    for path in discover(DEFAULT_SCENARIOS if folder is None else folder):
        try:
            name = load_scenario(path).name
        except ScenarioError:
            name = path.stem
        out.append(pytest.param(path, id=name))
    return out


def check_scenario(scenario: str | os.PathLike | Scenario, record=None, images_dir=None) -> ScenarioResult:
    """Load (a path) and run a scenario; ``pytest.fail`` (no traceback) with the ScenarioError or the
    unmet expectations, one line each. Returns the ScenarioResult when it passed."""
    if not isinstance(scenario, Scenario):
        try:
            scenario = load_scenario(scenario)
        except ScenarioError as exc:
            pytest.fail(str(exc), pytrace=False)
    sr = run_scenario(scenario, record=record, images_dir=images_dir)
    if not sr.passed:
        pytest.fail(sr.verdict() + "\n" + _report(sr), pytrace=False)
    return sr


# =========================================================================================== hooks
def pytest_addoption(parser):
    group = parser.getgroup("scenarios", "cell scenario files (cell.bench.pytest_plugin)")
    group.addoption("--scenarios", metavar="DIR", default=None,
                    help=f"folder of *.toml scenario files, one test each (default: {DEFAULT_SCENARIOS})")


def scenario_dir(config) -> Path:
    """The scenario folder of this session (--scenarios or the default), resolved."""
    v = config.getoption("scenarios", default=None)
    return Path(v).expanduser().resolve() if v else DEFAULT_SCENARIOS


def pytest_configure(config):
    config.addinivalue_line("markers", "scenario: a cell scenario file run as a test (cell.bench.pytest_plugin)")
    if config.getoption("scenarios", default=None):
        folder = scenario_dir(config)
        if not folder.is_dir():
            raise pytest.UsageError(f"--scenarios {config.getoption('scenarios')}: not a directory")
        if config.args_source != pytest.Config.ArgsSource.ARGS:   # no test paths given: collect the folder
            config.args = [str(folder)]


def pytest_collect_file(file_path: Path, parent):
    if file_path.suffix == ".toml" and file_path.resolve().parent == scenario_dir(parent.config):
        return ScenarioFile.from_parent(parent, path=file_path)
    return None


def pytest_generate_tests(metafunc):
    if "scenario_file" not in metafunc.fixturenames:
        return
    if any("scenario_file" in str(m.args[0] if m.args else "") for m in metafunc.definition.iter_markers("parametrize")):
        return                                            # the test parametrises it itself
    metafunc.parametrize("scenario_file", collect_params(scenario_dir(metafunc.config)))


@pytest.fixture
def scenario_runner():
    """:func:`check_scenario`: ``scenario_runner(path_or_scenario, record=None, images_dir=None)``."""
    return check_scenario


# =========================================================================================== collector
class ScenarioFile(pytest.File):
    """A scenario TOML file: one :class:`ScenarioItem`."""

    def collect(self):
        try:
            scenario = load_scenario(self.path)
        except ScenarioError as exc:
            yield ScenarioItem.from_parent(self, name=self.path.stem, scenario=None, error=exc)
            return
        yield ScenarioItem.from_parent(self, name=scenario.name, scenario=scenario, error=None)


class ScenarioItem(pytest.Item):
    """Runs one scenario; fails with its ScenarioError or its unmet expectations (one line each)."""

    def __init__(self, *, scenario: Scenario | None, error: ScenarioError | None, **kwargs):
        super().__init__(**kwargs)
        self.scenario = scenario
        self.error = error
        self.add_marker(pytest.mark.scenario)

    def runtest(self):
        if self.error is not None:
            raise self.error
        sr = run_scenario(self.scenario)
        self.add_report_section("call", "scenario", _report(sr))
        if not sr.passed:
            raise ScenarioFailed(sr)

    def repr_failure(self, excinfo, style=None):
        if isinstance(excinfo.value, (ScenarioError, ScenarioFailed)):
            return str(excinfo.value)
        return super().repr_failure(excinfo, style)

    def reportinfo(self):
        return self.path, None, f"scenario {self.name}"
