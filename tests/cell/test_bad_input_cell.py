"""Bad input to the cell's tools: broken run logs (compare_runs, replay_run, plot_run: exit 2, one ``error:``
line, not a departure), crashed experiment trials (counted apart, never a failure, out of every rate) and
scenario cell geometry checked at load (cell.core.layout_checks): each within seconds; good input unchanged."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cell.experiments as ex
from cell.bench.comparison import compare_runs
from cell.bench.recording import RunLog, RunLogError
from cell.bench.scenario import ScenarioError, load_scenario
from cell.core.layout_checks import JOINT_RANGES, joint_limit_problems, min_move_time
from tests.cell.test_recording import make_run

ROOT = Path(__file__).resolve().parents[2]


def _script(name: str, *args, timeout: float = 60) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / name), *map(str, args)], capture_output=True,
                       text=True, timeout=timeout, cwd=ROOT)
    return r, time.monotonic() - t0


def _one_error_line(r: subprocess.CompletedProcess, *needles: str) -> str:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stdout[-1000:], r.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# =========================================================================================== run logs
@pytest.fixture(scope="module")
def golden_path(tmp_path_factory) -> Path:
    return make_run().save(tmp_path_factory.mktemp("logs") / "golden.npz")


def _broken(golden_path: Path, tmp_path: Path, name: str, meta_change=None, cal_change=None) -> Path:
    """A copy of the golden log with its meta and/or its perception frame's calibration edited on disk."""
    with np.load(golden_path) as z:
        members = {k: z[k] for k in z.files}
    if meta_change:
        meta = json.loads(members["meta"].tobytes())
        meta_change(meta)
        members["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    if cal_change:
        key = "frame/perception/calibration"
        cal = json.loads(members[key].tobytes())
        cal_change(cal)
        members[key] = np.frombuffer(json.dumps(cal).encode(), np.uint8)
    path = tmp_path / f"{name}.npz"
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **members)
    return path


def _set(key, value):
    def change(d):
        d[key] = value
    return change


def _set_plan(key, value):
    def change(meta):
        meta["plan"][key] = value
    return change


def _drop(key):
    def change(d):
        del d[key]
    return change


BROKEN_PLANS = [
    ("plan-string", _set("plan", "garbage"), "meta 'plan' must be an object or null"),
    ("plan-list", _set("plan", [1, 2, 3]), "meta 'plan' must be an object or null"),
    ("plan-no-pose", lambda m: m["plan"].pop("pose"), "meta 'plan' lacks pose"),
    ("plan-pose-text", _set_plan("pose", "here"), "meta 'plan' pose must be 3 finite numbers"),
    ("plan-pose-short", _set_plan("pose", [0.5, 0.0]), "meta 'plan' pose must be 3 finite numbers"),
    ("plan-grasp-index", _set_plan("grasp_index", "first"), "grasp_index must be an integer"),
    ("plan-sigma-t", _set_plan("sigma_t", -0.05), "sigma_t must be a positive number"),
    ("outcome-number", _set("outcome", 7), "meta 'outcome' must be a string"),
    ("config-camera", lambda m: m["config"].update(layout={"camera": {"width": 640, "fx": "x"}}),
     "meta 'config' layout camera calibration: missing field(s) height"),
]
BROKEN_CALIBRATIONS = [
    ("cal-fx-text", _set("fx", "abc"), "fx must be a finite number"),
    ("cal-fx-negative", _set("fx", -500.0), "focal lengths must be positive"),
    ("cal-no-near", _drop("near"), "missing field(s) near"),
    ("cal-unknown", _set("zoom", 2), "unknown field(s) 'zoom'"),
    ("cal-position", _set("position", [0.5, 0.0]), "position must be 3 finite numbers"),
    ("cal-rotation", _set("rotation", [[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "rotation must be a proper rotation"),
    ("cal-size", _set("width", 65), "is for a 65 x 48 image but the frame is 64 x 48"),
    ("cal-near-far", _set("far", 0.05), "need 0 < near < far"),
]


@pytest.mark.parametrize("name, change, needle", BROKEN_PLANS + BROKEN_CALIBRATIONS,
                         ids=[c[0] for c in BROKEN_PLANS + BROKEN_CALIBRATIONS])
def test_compare_runs_reports_a_broken_log_not_a_departure(golden_path, tmp_path, name, change, needle):
    if name.startswith("cal-"):
        bad = _broken(golden_path, tmp_path, name, cal_change=change)
    else:
        bad = _broken(golden_path, tmp_path, name, meta_change=change)
    r, dt = _script("compare_runs.py", golden_path, bad)
    line = _one_error_line(r, str(bad), needle)
    if name.startswith("cal-"):
        assert "frame 'perception' calibration" in line
    assert dt < 30
    with pytest.raises(RunLogError, match="calibration" if name.startswith("cal-") else "meta"):
        RunLog.load(bad)


@pytest.mark.parametrize("script", ["replay_run.py", "plot_run.py"])
def test_replay_and_plot_report_a_garbage_plan_as_a_broken_file(golden_path, tmp_path, script):
    bad = _broken(golden_path, tmp_path, "garbage-plan", meta_change=_set("plan", "garbage"))
    r, dt = _script(script, bad, *(["-o", tmp_path / "t.png"] if script == "plot_run.py" else []))
    _one_error_line(r, "meta 'plan' must be an object or null")
    assert dt < 30


def test_replay_reports_a_garbage_config_as_a_broken_file(golden_path, tmp_path):
    bad = _broken(golden_path, tmp_path, "garbage-config", meta_change=_set("config", "garbage"))
    r, dt = _script("replay_run.py", bad)
    _one_error_line(r, "meta 'config' must be the run's pick configuration")
    bad = _broken(golden_path, tmp_path, "bad-config", meta_change=_set("config", {"object": "pear", "seed": -4}))
    r, _ = _script("replay_run.py", bad)
    _one_error_line(r, "meta 'config' is not a valid pick configuration")


@pytest.mark.parametrize("args, needle", [
    (["--position-tol=-1"], "--position-tol must be a finite number >= 0"),
    (["--timeline", "/no/such/folder/t.png"], "folder /no/such/folder does not exist"),
])
def test_replay_bad_arguments(golden_path, args, needle):
    r, _ = _script("replay_run.py", golden_path, *args)
    _one_error_line(r, needle)


def test_plot_run_into_a_missing_folder(golden_path, tmp_path):
    r, _ = _script("plot_run.py", golden_path, "-o", tmp_path / "missing" / "t.png")
    _one_error_line(r, "does not exist")


def test_good_logs_still_load_and_compare(golden_path, tmp_path):
    run = RunLog.load(golden_path)
    assert compare_runs(run, make_run()).ok
    no_plan = _broken(golden_path, tmp_path, "no-plan", meta_change=_set("plan", None))
    assert RunLog.load(no_plan).meta["plan"] is None         # a run that failed before planning is no error
    r, _ = _script("compare_runs.py", golden_path, no_plan)
    assert r.returncode == 1 and "plan present in the golden run only" in r.stdout, r.stderr


# =========================================================================================== experiments
def _rec(strategy, mag, observed, predicted, seed=0, error=None):
    rec = {"id": f"{strategy}{mag}{seed}{observed}{error}", "strategy": strategy, "seed": seed,
           "observed": observed, "observed_class": ex.observed_class(observed),
           "prediction": {"predicted": predicted, "predicted_basis": "cage-slice"},
           "agree": ex.observed_class(observed) == predicted, "error": None,
           "disturbance": {"magnitude_rel": mag}, "timing": {"wall_s": 1.0},
           "spec": ex.TrialSpec(strategy=strategy, seed=seed, displacement=(mag, 0, 0), unit="tolerance").to_dict()}
    if error:   # as cell.experiments writes a crashed trial
        rec.update(observed="error", observed_class="failure", reason=error, disturbance=None, prediction=None,
                   agree=False, error=error)
    return rec


def test_crashed_trials_are_counted_apart_and_left_out_of_every_rate(tmp_path):
    ok = [_rec("caging", 0.5, "grasped-predicted", "predicted-grasp", s) for s in range(3)]
    ok += [_rec("caging", 0.5, "lost", "predicted-grasp", 9)]
    crashed = [_rec("caging", 0.5, None, None, s, error="RuntimeError: boom") for s in (20, 21)]
    only_crashed = [_rec("direct", 0.5, None, None, 30, error="worker process died")]
    recs = ok + crashed + only_crashed
    rows = {r["strategy"]: r for r in ex.summarize(recs, [0.0, 1.0], "tolerance")}
    c = rows["caging"]
    assert (c["n"], c["errors"], c["success"], c["agree"]) == (4, 2, 3, 3)
    assert c["success_rate"] == 0.75 and c["agreement_rate"] == 0.75        # not 3/6 and 3/6
    assert (c["success_ci_lo"], c["success_ci_hi"]) == ex.wilson_interval(3, 4)
    assert c["observed_failure"] == 0 and c["observed_escapes"] == 1        # a crash is not a pick failure
    d = rows["direct"]
    assert (d["n"], d["errors"], d["success_rate"], d["agreement_rate"]) == (0, 1, None, None)
    h = ex.headline(recs)
    assert (h["n"], h["errors"]) == (4, 3)
    assert h["strategies"]["caging"]["n"] == 4 and h["strategies"]["caging"]["errors"] == 2
    assert h["strategies"]["caging"]["success_rate"] == 0.75 and h["agreement"] == 0.75
    assert h["strategies"]["direct"] == {"n": 0, "errors": 1, "success_rate": None, "n_in_ball": 0,
                                         "success_in_ball": None, "n_in_region": 0, "success_in_region": None,
                                         "n_in_certain_region": 0, "success_in_certain_region": None,
                                         "agreement": None, "n_certain": 0, "agreement_certain": None}
    assert "none" not in h["agreement_by_basis"]                            # crashes have no prediction basis
    got = list(csv.DictReader(open(ex.write_summary(recs, tmp_path / "s.csv", [0.0, 1.0], "tolerance"))))
    assert sum(int(g["n"]) + int(g["errors"]) for g in got) == len(recs)
    assert {g["strategy"]: g["success_rate"] for g in got} == {"caging": "0.75", "direct": ""}


def test_a_run_with_crashes_keeps_every_trial_and_rates_only_the_finished(tmp_path):
    from tests.cell.test_experiment import FAKE, _fake_config

    cfg = _fake_config(tmp_path, seeds="[0, 13]", strategies='["caging"]', magnitudes="[0.0, 2.0]")
    out = tmp_path / "o"
    res = ex.run_experiment(cfg, out, workers=0, progress=False, figures=True, trial_fn=FAKE)
    recs = ex.read_results(out / ex.RESULTS_FILE)
    assert len(recs) == res.total and res.errors == res.total // 2 > 0            # nothing lost
    m = json.loads((out / ex.METRICS_FILE).read_text())
    finished = [r for r in recs if not r["error"]]
    assert (m["n"], m["errors"]) == (len(finished), res.errors)
    assert m["strategies"]["caging"]["errors"] == res.errors
    want = sum(r["observed"] == "grasped-predicted" for r in finished) / len(finished)
    assert m["strategies"]["caging"]["success_rate"] == pytest.approx(want)
    assert m["agreement"] == pytest.approx(sum(r["agree"] for r in finished) / len(finished))
    assert [f.name for f in res.figures] == ["success_vs_displacement.png", "tolerance_region.png", "confusion.png"]


def test_the_confusion_figure_leaves_crashes_out(tmp_path, monkeypatch):
    import cell.experiments.plots as plots

    seen = []
    real = plots.plt.subplots

    def spy(*a, **k):
        fig, axes = real(*a, **k)
        seen.append(axes)
        return fig, axes

    monkeypatch.setattr(plots.plt, "subplots", spy)
    recs = [_rec("caging", 0.5, "grasped-predicted", "predicted-grasp", s) for s in range(2)]
    recs += [_rec("caging", 0.5, None, None, 7, error="RuntimeError: boom")]
    plots.plot_confusion(recs, tmp_path / "c.png", "t")
    titles = [ax.get_title() for ax in seen[0].ravel()]
    assert titles[0].startswith("caging: agreement 2/2 = 100.0%") and "1 crashed trial(s) left out" in titles[0]
    texts = [t.get_text() for t in seen[0].ravel()[0].texts]
    assert texts == ["2"]                                   # one cell: predicted-grasp x predicted-grasp
    plots.plot_success(recs, tmp_path / "s.png", "tolerance", "t", [0.0, 1.0])
    labels = [t.get_text() for t in seen[-1].ravel()[0].get_legend().get_texts()]
    assert labels == ["caging (n = 2; 1 crashed, left out)"]


# =========================================================================================== scenario geometry
PEAR = '[[objects]]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\n'
CALIBRATED = 'fx = 1000.0\n'


def _scenario(tmp_path, text: str, name: str = "cell.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, key, needle", [
    ("[camera]\nposition = [0.55, 0.0, -0.2]\nlook_at = [0.55, 0.0, 0.0]\nup = [1.0, 0.0, 0.0]\n" + CALIBRATED + PEAR,
     "[camera].position", "below the table top"),
    ("[camera]\nposition = [0.55, 0.0, 0.02]\nlook_at = [0.55, 0.3, 0.0]\n" + CALIBRATED + PEAR,
     "[camera].position", "below the parts' tops"),
    ("[camera]\nposition = [0.55, 0.0, 0.7]\nlook_at = [0.55, 0.0, 1.5]\nup = [1.0, 0.0, 0.0]\n" + CALIBRATED + PEAR,
     "[camera].look_at", "look up"),
    ("[camera]\nposition = [0.55, 0.0, 0.7]\nrotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n" + CALIBRATED + PEAR,
     "[camera].rotation", "look up"),
    ("[camera]\nposition = [0.55, 0.0, 0.7]\nlook_at = [0.95, 0.0, 0.7]\n" + CALIBRATED + PEAR,
     "[camera].look_at", "look sideways"),
    ("[camera_mount]\nposition = [0.55, 0.0]\n" + PEAR, "[camera_mount].position", "where [[objects]][1] (pear) stands"),
    ("[camera_mount]\nposition = [0.58, 0.01]\n" + PEAR, "[camera_mount].position", "where [[objects]][1] (pear) stands"),
    ('[[objects]]\nshape = "pear"\npose = [0.84, 0.0, 0.0]\n', "[[objects]][1].pose", "overhang the table edge"),
    (PEAR + 'pick = true\n[[objects]]\nshape = "peanut"\npose = [0.55, 0.44, 90.0]\n', "[[objects]][2].pose",
     "overhang the table edge"),
    ("[cell]\njoint_jerk_limits = 1e-9\n" + PEAR, "[cell].joint_jerk_limits", "would never end"),
    ("[cell]\njoint_velocity_limits = 1e-4\n" + PEAR, "[cell].joint_velocity_limits", "would never end"),
    ("[cell]\njoint_acceleration_limits = [5.0, 5.0, 5.0, 1e-6, 5.0, 5.0, 5.0]\n" + PEAR,
     "[cell].joint_acceleration_limits", "(joint 4)"),
])
def test_scenario_cell_geometry_is_checked_at_load(tmp_path, text, key, needle):
    path = _scenario(tmp_path, text)
    t0 = time.monotonic()
    with pytest.raises(ScenarioError) as ei:
        load_scenario(path)
    msg = str(ei.value)
    assert time.monotonic() - t0 < 10
    assert "\n" not in msg and msg.startswith(f"{path}: {key} ") and needle in msg, msg


def test_run_cell_refuses_a_never_ending_scenario_at_once(tmp_path):
    path = _scenario(tmp_path, "[cell]\njoint_jerk_limits = 1e-9\n" + PEAR)
    r, dt = _script("run_cell.py", "--scenario", path, timeout=120)
    _one_error_line(r, str(path), "[cell].joint_jerk_limits", "95.8 min")
    assert dt < 60


def test_the_rate_limit_bound():
    # 1e-9 rad/s^3 over joint 1's 340 degrees: (32 x 5.934 / 1e-9)^(1/3) s = 5748 s = 1.6 h
    assert min_move_time(JOINT_RANGES[0], 1.71, 5.0, 1e-9) == pytest.approx(5748, rel=1e-3)
    # the defaults (iiwa data-sheet speeds, 5 rad/s^2, 50 rad/s^3) cross every range in a few seconds
    from cell.core.config import CellLayout
    lay = CellLayout()
    assert joint_limit_problems(lay.joint_velocity_limits, lay.joint_acceleration_limits, lay.joint_jerk_limits) == []
    assert max(min_move_time(D, v, a, j) for D, v, a, j in zip(JOINT_RANGES, lay.joint_velocity_limits,
                                                                lay.joint_acceleration_limits,
                                                                lay.joint_jerk_limits)) < 5
    # a slow but real collaborative setting (0.3 rad/s, 0.5 rad/s^2, 2 rad/s^3) is accepted
    assert joint_limit_problems((0.3,) * 7, (0.5,) * 7, (2.0,) * 7) == []


def test_shipped_scenarios_and_good_layouts_still_load(tmp_path):
    for f in sorted((ROOT / "scenarios").glob("*.toml")):
        load_scenario(f)
    s = load_scenario(_scenario(tmp_path, "[camera]\nposition = [0.55, 0.02, 0.70]\nlook_at = [0.55, 0.0, 0.0]\n"
                                          + CALIBRATED + '[[objects]]\nshape = "pear"\npose = [0.78, 0.0, 0.0]\n'))
    assert s.config.object_pose[0] == 0.78 and math.isclose(s.config.layout.camera.position[2], 0.70)
