"""The shipped scenario suite (scenarios/*.toml) run end to end, and the pytest plugin (cell.bench.pytest_plugin)
driven as a user would: ``pytest -p cell.bench.pytest_plugin --scenarios DIR`` in a subprocess.

(pytest >= 8 refuses ``pytest_plugins`` outside the root conftest, so this module does not load the plugin:
it parametrises over :func:`cell.bench.pytest_plugin.collect_params` and runs :func:`check_scenario` directly.)
The suite takes ~25 s on 2 cores (each scenario 0.4-6 s)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cell.bench.commissioning import CHECK_NAMES
from cell.bench.pytest_plugin import DEFAULT_SCENARIOS, check_scenario, collect_params
from cell.core.config import Outcome

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(autouse=True)
def _mesh_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path_factory.getbasetemp() / "meshes"))


def test_default_folder_is_the_repositorys():
    assert DEFAULT_SCENARIOS == SCENARIOS
    ids = [p.id for p in collect_params()]
    assert ids == [p.id for p in collect_params(SCENARIOS)]
    assert {"pear-centred", "peanut-parallel-jaw", "tapered-l-displaced", "pear-vibrated", "two-objects",
            "moved-cell", "too-large"} <= set(ids)


@pytest.mark.parametrize("path", collect_params(SCENARIOS))
def test_shipped_scenario(path):
    sr = check_scenario(path)                          # pytest.fail with the unmet expectations
    res, s = sr.result, sr.scenario
    assert res.outcome.value in s.expect.outcomes
    assert [c.name for c in sr.checks] == list(CHECK_NAMES)     # the run was recorded and checked
    if s.expect.expects_grasp:
        # every check was evaluated and passed, and the scenario's bounds were the checks' limits
        assert all(c.passed is True for c in sr.checks), [c.name for c in sr.checks if c.passed is not True]
        by = {c.name: c for c in sr.checks}
        assert by["reached-grasp"].limit == s.expect.max_finger_error_mm
        assert by["cycle-time"].limit == s.expect.max_cycle_time_s
        assert res.lift.held and res.evaluation.nearest_grasp == res.plan.grasp_index
    if s.name == "two-objects":
        assert len(s.config.extra_objects) == 1 and s.config.pick_near is not None
        assert {c.name: c for c in sr.checks}["no-collision"].value == 0
    if s.name == "tapered-l-displaced":
        # the displacement is about half of the plan's tolerance, and the planner predicted this outcome
        d = s.config.displacement
        assert 0.4 <= (d[0] ** 2 + d[1] ** 2) ** 0.5 / res.plan.tolerance <= 0.6
        assert res.predicted_outcome == "predicted-grasp"
    if s.name == "moved-cell":
        lay = s.config.layout
        assert lay.camera is not None and lay.robot_base != (0.0, 0.0, 0.0, 0.0)
        # the plan (perceived by the calibrated camera) lies on the object
        assert abs(res.plan.pose[0] - s.config.object_pose[0]) < 0.03
    if s.name == "too-large":
        assert res.outcome == Outcome.PLAN_FAILURE and res.evaluation is None


# ----------------------------------------------------------------------------------------- the plugin
_WRONG_EXPECTATION = """\
[scenario]
name = "expects-a-grasp"
[gripper]
sigma_max = 0.07
[[objects]]
contour = "parts/pear_x2.contour.json"
pose = [0.55, 0.0, 0.0]
[expect]
outcome = "grasped-predicted"
reason = "closed into grasp"
"""


@pytest.fixture
def tiny_suite(tmp_path):
    """A folder with one passing scenario (too_large, 0.4 s), one with an unmet expectation and one broken file."""
    folder = tmp_path / "suite"
    (folder / "parts").mkdir(parents=True)
    shutil.copy(SCENARIOS / "too_large.toml", folder / "too_large.toml")
    shutil.copy(SCENARIOS / "parts" / "pear_x2.contour.json", folder / "parts")
    (folder / "wrong.toml").write_text(_WRONG_EXPECTATION)
    (folder / "broken.toml").write_text('[camera]\nfovv = 60\n[[objects]]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\n')
    (folder / "notes.txt").write_text("not a scenario")
    return folder


def _pytest(*args, cwd):
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "cell.bench.pytest_plugin", "-p", "no:cacheprovider",
                           *args], capture_output=True, text=True, cwd=cwd, timeout=300, env=env)


def test_plugin_collects_and_runs_a_folder(tiny_suite, tmp_path):
    r = _pytest("--scenarios", str(tiny_suite), "-q", "-rA", cwd=tmp_path)
    out = r.stdout
    assert r.returncode == 1, out + r.stderr
    assert "2 failed, 1 passed" in out
    # the broken file: its test id is the file stem and the failure is its one-line ScenarioError
    assert f"{tiny_suite / 'broken.toml'}: [camera] unknown key 'fovv' (known: " in out
    assert "FAILED suite/broken.toml::broken" in out
    # the unmet expectations, one line each, under the scenario's name
    assert "scenario expects-a-grasp: FAILED (2 expectations not met)" in out
    assert "  - outcome: expected grasped-predicted, got plan-failure" in out
    assert "  - reason: expected it to contain 'closed into grasp'" in out
    assert "PASSED suite/too_large.toml::too-large" in out
    assert "Traceback" not in out


def test_plugin_scenario_file_parameter_and_runner_fixture(tiny_suite, tmp_path):
    tests = tmp_path / "tests"
    tests.mkdir()
    (tests / "test_mine.py").write_text(textwrap.dedent("""
        def test_each(scenario_file, scenario_runner):
            sr = scenario_runner(scenario_file)
            assert sr.passed
        """))
    r = _pytest("--scenarios", str(tiny_suite), str(tests), "--collect-only", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    ids = sorted(line.split("::")[-1] for line in r.stdout.splitlines() if "::" in line)
    assert ids == ["test_each[broken]", "test_each[expects-a-grasp]", "test_each[too-large]"]
    # test paths given: only those are collected (not the scenario folder itself)
    assert not any(".toml" in line for line in r.stdout.splitlines())
    r = _pytest("--scenarios", str(tiny_suite), str(tests), "-q", "-k", "too-large or broken", cwd=tmp_path)
    assert "1 failed, 1 passed" in r.stdout, r.stdout
    assert "[camera] unknown key 'fovv'" in r.stdout


def test_plugin_rejects_a_missing_folder(tmp_path):
    r = _pytest("--scenarios", str(tmp_path / "nope"), "-q", cwd=tmp_path)
    assert r.returncode == 4 and "not a directory" in r.stderr
