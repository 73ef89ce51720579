"""Error-tolerance experiments (cell.experiments, cell.experiments.plots, scripts/tolerance_experiment.py).

Real trials are kept few (each perceived scene costs one caging plan, ~2 s; a trial ~0.7 s). The runner's
bookkeeping (crashes, dead workers, retries) is also checked with a cheap deterministic trial function
(``fake_trial`` below, run in spawned workers), so that those tests assert exact records."""
from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cell import experiments as ex
from cell.experiments.backends import read_results
from cell.experiments.results import summarize, write_summary
from cell.experiments.runner import run_experiment, save_maps
from cell.experiments.schema import load_experiment, parse_experiment
from cell.experiments.spec import ExperimentError, TrialSpec, calibration_bias, effective_displacement, trial_id
from cell.experiments.trial import execute_trial, perceive_trial, run_trial

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "tolerance_experiment.py"
QUICK = ROOT / "configs" / "quick.toml"
HAS_RAY = importlib.util.find_spec("ray") is not None
FAKE = "tests.cell.test_experiment:fake_trial"


@pytest.fixture(autouse=True)
def _mesh_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path_factory.getbasetemp() / "meshes"))


def _write(tmp_path, text: str, name: str = "exp.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _stable(rec: dict) -> dict:
    """A record without its wall-clock part (the only non-reproducible field)."""
    return {k: v for k, v in rec.items() if k != "timing"}


def _lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


# ------------------------------------------------------------------------------------------ a cheap trial
def fake_trial(spec: TrialSpec) -> dict:
    """Deterministic stand-in for the physics: success inside the unit disc of (dx, dy); seed 13 raises,
    seed 14 kills its worker process, seed 15 sleeps 0.3 s (so a run can be interrupted)."""
    if spec.seed == 13:
        raise RuntimeError("injected failure\nsecond line")
    if spec.seed == 14:
        os._exit(3)
    time.sleep(0.3 if spec.seed == 15 else 0.02)
    dx, dy, _ = spec.displacement
    r = math.hypot(dx, dy)
    obs = "grasped-predicted" if r <= 1.0 + 1e-9 else "finger-on-object"
    pred = "predicted-grasp" if r <= 1.2 else "finger-on-object"
    return {"observed": obs, "observed_class": ex.observed_class(obs), "reason": "fake",
            "prediction": {"predicted": pred}, "agree": ex.observed_class(obs) == pred,
            "disturbance": {"magnitude_rel": r, "effective_displacement": [dx, dy, 0.0]}, "plan_key": None}


FAKE_CONFIG = """
name = "fake"
[grid]
strategies = {strategies}
seeds = {seeds}
[displacement]
mode = "grid"
unit = "tolerance"
magnitudes = {magnitudes}
directions = 2
"""


def _fake_config(tmp_path, seeds="[0]", strategies='["caging", "direct"]', magnitudes="[0.0, 1.0, 2.0]") -> Path:
    return _write(tmp_path, FAKE_CONFIG.format(seeds=seeds, strategies=strategies, magnitudes=magnitudes))


# ------------------------------------------------------------------------------------------ config
@pytest.mark.parametrize("text, key", [
    ("foo = 1", "unknown key 'foo'"),
    ("[grid]\nseedz = 3", "[grid] unknown key 'seedz'"),
    ("[grid]\nstrategies = ['caging', 'magic']", "[grid].strategies[2]"),
    ("[grid]\nseeds = [0, -1]", "[grid].seeds[2]"),
    ("[grid]\nobjects = ['no-such-shape']", "[grid].objects[1]"),
    ("[grid]\nfinger_friction = [0.0, 9.0]", "[grid].finger_friction[2]"),
    ("[grid]\nvibration = [{amp = 0.001}]", "[grid].vibration[1] unknown key 'amp'"),
    ("[grid]\nvibration = [{amplitude = 0.001}]", "[grid].vibration[1].frequency"),
    ("[grid]\ncalibration_error = [[0.1, 0.0, 0.0]]", "[grid].calibration_error[1]"),
    ("[displacement]\nmagnitudes = [0.0, -1.0]", "[displacement].magnitudes[2]"),
    ("[displacement]\nmode = 'random'\nmagnitudes = [1.0]", "[displacement].magnitudes"),
    ("[displacement]\nmode = 'spiral'", "[displacement].mode"),
    ("[displacement]\nunit = 'inch'", "[displacement].unit"),
    ("[displacement]\ndirections = [[0, 0, 0]]", "[displacement].directions[1]"),
    ("[displacement]\nmode = 'list'\ndisplacements = [[0.1, 0.0, 0.0]]", "[displacement].displacements[1]"),
    ("[strategy]\ndirect_opening = 0.0", "[strategy].direct_opening"),
    ("[pick]\nbogus = 1", "[pick] unknown key 'bogus'"),
    ("[pick]\nseed = 3", "[pick].seed"),
    ("[pick]\ntable_friction = -1.0", "[pick].table_friction"),
    ("[run]\nworkers = -1", "[run].workers"),
    ("[summary]\nbins = [1.0, 0.5]", "[summary].bins"),
    ("[grid\n", "not valid TOML"),
])
def test_config_errors_are_one_line_naming_the_key(tmp_path, text, key):
    p = _write(tmp_path, text)
    with pytest.raises(ExperimentError) as ei:
        load_experiment(p)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: {key}"), msg


def test_missing_config_file_is_a_one_line_error(tmp_path):
    with pytest.raises(ExperimentError, match="no such file"):
        load_experiment(tmp_path / "nope.toml")


def test_quick_config_expands_to_a_balanced_deduplicated_grid():
    exp = load_experiment(QUICK)
    mags = [0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5]
    n_disp = 1 + (len(mags) - 1) * 8          # magnitude 0 is one displacement, not eight
    assert len(exp.trials) == n_disp * 3 * 2
    ids = [t.id for t in exp.trials]
    assert len(set(ids)) == len(ids)
    for s in ex.STRATEGIES:
        assert sum(t.strategy == s for t in exp.trials) == n_disp * 2
    # every strategy sees the same disturbances and seeds
    keys = {s: sorted((t.seed, t.displacement) for t in exp.trials if t.strategy == s) for s in ex.STRATEGIES}
    assert keys["caging"] == keys["direct"] == keys["naive"]
    r = sorted({round(float(np.linalg.norm(t.displacement)), 9) for t in exp.trials})
    assert r == mags
    # one summary bin per grid magnitude: bins (lo, hi], the first [0, hi]
    assert len(exp.bins) == len(mags) + 1 and exp.bins[0] == 0.0
    for i, m in enumerate(mags):
        assert (exp.bins[i] < m or i == 0) and m <= exp.bins[i + 1]


def test_random_displacements_are_seeded():
    base = {"displacement": {"mode": "random", "samples": 20, "max_magnitude": 2.0, "rotation": True,
                             "sample_seed": 4}, "grid": {"strategies": ["caging"]}}
    a = parse_experiment(base)
    b = parse_experiment(base)
    assert [t.displacement for t in a.trials] == [t.displacement for t in b.trials]
    mags = np.linalg.norm([t.displacement for t in a.trials], axis=1)
    assert mags.max() <= 2.0 + 1e-12 and np.std(mags) > 0.2
    assert np.any(np.abs([t.displacement[2] for t in a.trials]) > 0.1)    # rotations drawn too
    base["displacement"]["sample_seed"] = 5
    c = parse_experiment(base)
    assert [t.displacement for t in a.trials] != [t.displacement for t in c.trials]


def test_vibration_keys_are_the_scenario_vocabulary():
    """grid.vibration takes direction_deg (degrees, as scenario files do); the trial spec holds it in rad."""
    exp = parse_experiment({"grid": {"strategies": ["caging"], "vibration": [{"amplitude": 0.001, "frequency": 5.0,
                                                                             "direction_deg": 90.0}]},
                            "displacement": {"magnitudes": [0.0], "directions": 1}})
    assert {t.vibration["direction"] for t in exp.trials} == {math.radians(90.0)}
    with pytest.raises(ExperimentError) as e:
        parse_experiment({"grid": {"vibration": [{"amplitude": 0.001, "frequency": 5.0, "direction": 1.0}]}})
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("[grid].vibration[1] unknown key 'direction'") and "direction_deg" in msg


def test_one_strategy_registry():
    from cell.bench.scenario import STRATEGIES as SCENARIO
    from cell.core.strategies import REGISTRY

    assert ex.STRATEGIES == tuple(n for n, s in REGISTRY.items() if s.experiment) == ("caging", "direct", "naive")
    assert SCENARIO == {n: s.target for n, s in REGISTRY.items() if s.scenario}


# ------------------------------------------------------------------------------------------ ids
def test_trial_ids_are_deterministic_and_canonical():
    a = TrialSpec(strategy="direct", seed=3, displacement=(1, 0, 0), unit="tolerance",
                  vibration={"frequency": 5, "amplitude": 0.001}, pick={"table_friction": 0.4})
    b = TrialSpec(strategy="direct", seed=3, displacement=(1.0, 0.0, 0.0), unit="tolerance",
                  vibration={"amplitude": 0.001, "frequency": 5.0}, pick={"table_friction": 0.4})
    assert a.id == b.id == trial_id(a.to_dict())
    assert len(a.id) == 16 and int(a.id, 16) >= 0
    assert TrialSpec.from_dict(a.to_dict()) == a
    for change in ({"seed": 4}, {"strategy": "naive"}, {"displacement": (1.0, 1e-9, 0.0)}, {"unit": "m"},
                   {"depth_noise": 0.0}, {"calibration_error": (0.001, 0.0, 0.0)}, {"pick": {"table_friction": 0.5}}):
        other = TrialSpec(**{**a.to_dict(), **change})
        assert other.id != a.id, change
    # the same id in a fresh interpreter (no dependence on hash seeds or process state)
    code = ("from cell.experiments import TrialSpec; print(TrialSpec(strategy='direct', seed=3, "
            "displacement=(1, 0, 0), unit='tolerance', vibration={'amplitude': 0.001, 'frequency': 5}, "
            "pick={'table_friction': 0.4}).id)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env={**os.environ, "PYTHONHASHSEED": "123"}, timeout=60)
    assert out.stdout.strip() == a.id, out.stderr


def test_bad_trial_fields_are_rejected():
    with pytest.raises(ExperimentError, match="strategy"):
        TrialSpec(strategy="fancy")
    with pytest.raises(ExperimentError, match="unknown trial field 'colour'"):
        TrialSpec.from_dict({"colour": "red"})


# ------------------------------------------------------------------------------------------ geometry
def test_effective_displacement_composes_the_calibration_bias_analytically():
    rng = np.random.default_rng(2)
    C = np.array([0.55, 0.0])
    for _ in range(20):
        c = C + rng.normal(0, 0.02, 2)
        d = rng.normal(0, [0.004, 0.004, 0.1])
        e = rng.normal(0, [0.002, 0.002, 0.02])
        eff = effective_displacement(c, d, e, C)
        # brute force: perceived points -> true points (inverse bias) -> commanded displacement about c
        P = c + rng.normal(0, 0.03, (5, 2))
        bias = calibration_bias(C, e)
        R = lambda t: np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])  # noqa: E731
        true = (P - C - e[:2]) @ R(-e[2]).T + C
        assert np.allclose(bias(true), P, atol=1e-12)
        moved = (true - c) @ R(d[2]).T + c + d[:2]
        expect = (P - c) @ R(eff[2]).T + c + np.array(eff[:2])
        assert np.allclose(moved, expect, atol=1e-12)
    # no calibration error: the commanded displacement itself; a pure camera shift t: the object is off by -t
    assert np.allclose(effective_displacement(C, (0.001, 0.002, 0.03), (0, 0, 0), C), (0.001, 0.002, 0.03))
    assert np.allclose(effective_displacement(C + 0.01, (0, 0, 0), (0.002, -0.001, 0.0), C), (-0.002, 0.001, 0.0))


def test_calibration_error_biases_the_perception_as_predicted():
    from cell.pipeline.plan import perceive_object
    from cell.sim.cell import build_cell

    spec = TrialSpec(calibration_error=(0.002, -0.001, 0.0))
    cfg = spec.pick_config()
    cells = [build_cell(cfg), build_cell(cfg)]
    try:
        exact = perceive_object(cells[0].hardware, cfg)
        biased = perceive_trial(cells[1], spec.calibration_error, (0.55, 0.0))
    finally:
        for c in cells:
            c.close()
    shift = np.asarray(biased.perception.contour.centroid) - np.asarray(exact.perception.contour.centroid)
    assert np.allclose(shift, (0.002, -0.001), atol=2e-4), shift
    # the state's pose is the pose the perception saw: the true pose through the bias
    assert np.allclose(np.subtract(biased.true_pose[:2], exact.true_pose[:2]), (0.002, -0.001), atol=1e-9)


# ------------------------------------------------------------------------------------------ real trials
def test_caging_trial_reproduces_run_pick_and_its_prediction():
    from cell.sim.runner import run_pick

    d = (0.0015, -0.001, 0.02)
    spec = TrialSpec(strategy="caging", seed=1, displacement=d, unit="m")
    rec = run_trial(spec)
    ref = run_pick(spec.pick_config(displacement=d))
    assert rec["error"] is None, rec.get("traceback")
    assert rec["observed"] == ref.outcome.value
    assert rec["reason"] == ref.reason
    ev = ref.evaluation
    assert rec["distances"]["sigma_error_mm"] == ev.sigma_error_mm
    assert rec["distances"]["finger_errors_mm"] == list(ev.finger_errors_mm)
    assert rec["prediction"]["predicted"] == ref.predicted_outcome
    assert rec["prediction"]["predicted_basis"] == "cage-slice"
    assert rec["disturbance"]["effective_displacement"] == list(d)
    assert rec["plan"]["tolerance"] == ref.plan.tolerance
    assert rec["disturbance"]["magnitude_rel"] == pytest.approx(
        math.sqrt(d[0] ** 2 + d[1] ** 2 + (rec["plan"]["char_length"] * d[2]) ** 2) / ref.plan.tolerance)
    assert rec["agree"] == (ex.observed_class(rec["observed"]) == rec["prediction"]["predicted"])
    json.dumps(rec, allow_nan=False)


def _tiny_config(tmp_path, **kw) -> Path:
    text = """
name = "tiny"
[grid]
strategies = ["caging", "direct"]
seeds = [0]
[displacement]
mode = "list"
unit = "m"
displacements = [[0.0, 0.0, 0.0], [0.003, 0.0, 0.0]]
"""
    return _write(tmp_path, text, "tiny.toml")


def test_kill_midway_then_resume_loses_and_duplicates_nothing(tmp_path):
    cfg = _tiny_config(tmp_path)
    clean_dir, run_dir = tmp_path / "clean", tmp_path / "run"
    clean = run_experiment(cfg, clean_dir, workers=0, progress=False)
    assert (clean.total, clean.ran, clean.errors) == (4, 4, 0)
    clean_recs = {r["id"]: _stable(r) for r in read_results(clean_dir / ex.RESULTS_FILE)}
    assert set(clean_recs) == {t.id for t in load_experiment(cfg).trials}
    # the grid's physics: both strategies close from the unperturbed scene; 3 mm puts the direct
    # strategy's finger (1.5 mm clearance) on the object
    by = {(r["strategy"], r["spec"]["displacement"][0]): r for r in clean_recs.values()}
    assert by[("caging", 0.0)]["observed"] == "grasped-predicted"
    assert by[("direct", 0.003)]["observed"] == "finger-on-object"
    assert by[("direct", 0.003)]["prediction"]["predicted"] == "finger-on-object"

    # a real run, killed (whole process group, SIGKILL) as soon as its first trial is on disk
    res = run_dir / ex.RESULTS_FILE
    proc = subprocess.Popen([sys.executable, str(SCRIPT), str(cfg), "--out", str(run_dir), "--workers", "1",
                             "--no-figures"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            if res.exists() and res.read_bytes().count(b"\n") >= 1:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the run finished before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    first = read_results(res)
    assert 1 <= len(first) < 4
    # resume: only the missing trials run
    out = subprocess.run([sys.executable, str(SCRIPT), str(cfg), "--out", str(run_dir), "--workers", "1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert f"{len(first)} already done, {4 - len(first)} run now" in out.stdout
    lines = _lines(res)
    assert len(lines) == 4 and len({r["id"] for r in lines}) == 4
    assert {r["id"]: _stable(r) for r in lines} == clean_recs
    # a third run has nothing left to do
    again = run_experiment(cfg, run_dir, workers=1, progress=False, figures=False)
    assert (again.skipped, again.ran) == (4, 0)
    assert len(_lines(res)) == 4
    # ... and keeps the run block of the run that measured the trials
    run_block = json.loads((run_dir / ex.METRICS_FILE).read_text())
    assert run_block["run"]["ran"] == 4 - len(first) and run_block["last_rerun"]["ran"] == 0
    # summary and figures of the resumed run
    rows = list(__import__("csv").DictReader(open(run_dir / ex.SUMMARY_FILE)))
    assert sum(int(r["n"]) for r in rows) == 4
    assert {r["strategy"] for r in rows} == {"caging", "direct"}
    for name in ("success_vs_displacement.png", "tolerance_region.png", "confusion.png"):
        assert (run_dir / name).stat().st_size > 10_000
    assert len(list((run_dir / ex.PLANS_DIR).glob("*.npz"))) == 1


def test_a_partial_last_line_is_cut_and_its_trial_rerun(tmp_path):
    cfg = _fake_config(tmp_path)
    out = tmp_path / "o"
    run_experiment(cfg, out, workers=0, progress=False, figures=False, trial_fn=FAKE)
    res = out / ex.RESULTS_FILE
    full = {r["id"]: _stable(r) for r in read_results(res)}
    raw = res.read_bytes()
    lines = raw.splitlines(keepends=True)
    res.write_bytes(b"".join(lines[:-1]) + lines[-1][:25])        # killed in the middle of the last write
    assert len(read_results(res)) == len(full) - 1
    r = run_experiment(cfg, out, workers=0, progress=False, figures=False, trial_fn=FAKE)
    assert r.ran == 1
    assert {x["id"]: _stable(x) for x in _lines(res)} == full


# ------------------------------------------------------------------------------------------ crashes
def test_crashing_trials_are_recorded_and_the_run_goes_on(tmp_path):
    cfg = _fake_config(tmp_path, seeds="[0, 13, 14]", strategies='["caging"]', magnitudes="[0.0, 2.0]")
    out = tmp_path / "o"
    res = run_experiment(cfg, out, workers=2, progress=False, figures=False, trial_fn=FAKE)
    exp = load_experiment(cfg)
    per_seed = len(exp.trials) // 3
    assert (res.total, res.ran, res.errors) == (3 * per_seed, 3 * per_seed, 2 * per_seed)
    recs = {r["id"]: r for r in _lines(out / ex.RESULTS_FILE)}
    assert set(recs) == {t.id for t in exp.trials}
    for r in recs.values():
        if r["seed"] == 0:
            assert r["error"] is None and r["observed"] in ("grasped-predicted", "finger-on-object")
        elif r["seed"] == 13:
            assert r["error"] == "RuntimeError: injected failure" and r["observed"] == "error"
            assert "Traceback" in r["traceback"] and "fake_trial" in r["traceback"]
        else:
            assert r["error"] == "worker process died (exit code 3) while running this trial"
        assert r["spec"] == TrialSpec.from_dict(r["spec"]).to_dict() and r["id"] == trial_id(r["spec"])
    # without --retry-failed nothing reruns; with it the failed ones rerun (and fail again), never duplicated
    assert run_experiment(cfg, out, workers=2, progress=False, figures=False, trial_fn=FAKE).ran == 0
    again = run_experiment(cfg, out, workers=2, progress=False, figures=False, trial_fn=FAKE, retry_failed=True)
    assert (again.ran, again.errors) == (2 * per_seed, 2 * per_seed)
    lines = _lines(out / ex.RESULTS_FILE)
    assert len(lines) == len({r["id"] for r in lines}) == 3 * per_seed


def test_a_trial_whose_object_file_vanished_is_an_error_record(tmp_path):
    from planner import shapes
    from planner.io import save_contour

    f = tmp_path / "blob.contour.json"
    save_contour(shapes.by_name("pear"), f)
    cfg = _write(tmp_path, f'[grid]\nobjects = ["{f.name}"]\nstrategies = ["direct", "naive"]\n'
                           '[displacement]\nmode = "list"\ndisplacements = [[0.0, 0.0, 0.0]]\n')
    exp = load_experiment(cfg)
    assert exp.trials[0].object == str(f.resolve())      # resolved next to the config
    f.unlink()
    res = run_experiment(exp, tmp_path / "o", workers=0, progress=False, figures=False)
    assert (res.ran, res.errors) == (2, 2)
    for r in _lines(tmp_path / "o" / ex.RESULTS_FILE):
        assert r["error"].startswith("ConfigError: object: contour file not found"), r["error"]


def test_an_unimportable_trial_function_is_refused_before_running(tmp_path):
    cfg = _fake_config(tmp_path)
    with pytest.raises(ExperimentError, match="cannot import the trial function 'no_such_module:f'"):
        run_experiment(cfg, tmp_path / "o", workers=2, progress=False, trial_fn="no_such_module:f")
    # a worker that cannot import it records the failure per trial instead of dying
    rec, extras = execute_trial(TrialSpec().to_dict(), "no_such_module:f")
    assert rec["error"].startswith("cannot import the trial function") and extras == {}
    assert rec["id"] == TrialSpec().id


def test_a_second_run_on_the_same_directory_is_refused(tmp_path):
    import fcntl

    cfg = _fake_config(tmp_path)
    out = tmp_path / "o"
    out.mkdir()
    with open(out / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        with pytest.raises(ExperimentError, match="in use by another run"):
            run_experiment(cfg, out, workers=0, progress=False, trial_fn=FAKE)


# ------------------------------------------------------------------------------------------ summary
def _rec(strategy, mag, observed, predicted, seed=0):
    return {"id": f"{strategy}{mag}{seed}{observed}", "strategy": strategy, "seed": seed, "observed": observed,
            "observed_class": ex.observed_class(observed), "prediction": {"predicted": predicted},
            "agree": ex.observed_class(observed) == predicted, "error": None,
            "disturbance": {"magnitude_rel": mag}, "timing": {"wall_s": 1.0},
            "spec": TrialSpec(strategy=strategy, seed=seed, displacement=(mag, 0, 0), unit="tolerance").to_dict()}


def test_summary_counts_rates_bins_and_csv(tmp_path):
    recs = ([_rec("caging", 0.0, "grasped-predicted", "predicted-grasp", s) for s in range(4)]
            + [_rec("caging", 1.0, "grasped-predicted", "predicted-grasp", s) for s in range(3)]
            + [_rec("caging", 1.0, "lost", "predicted-grasp", 9)]
            + [_rec("direct", 1.0, "finger-on-object", "finger-on-object", s) for s in range(2)]
            + [_rec("direct", 2.0, "ik-failure", "finger-on-object")])
    bins = [0.0, 0.5, 1.0, 1.5, 2.0]
    rows = summarize(recs, bins, "tolerance")
    key = {(r["strategy"], r["bin_lo"]): r for r in rows}
    assert set(key) == {("caging", 0.0), ("caging", 0.5), ("direct", 0.5), ("direct", 1.5)}
    r = key[("caging", 0.5)]                  # magnitude exactly 1.0 falls in (0.5, 1.0]
    assert (r["n"], r["success"], r["agree"], r["observed_escapes"]) == (4, 3, 3, 1)
    assert r["success_rate"] == 0.75 and r["agreement_rate"] == 0.75
    lo, hi = ex.wilson_interval(3, 4)
    assert (r["success_ci_lo"], r["success_ci_hi"]) == (lo, hi) and 0.2 < lo < 0.75 < hi < 1.0
    assert key[("caging", 0.0)]["success_rate"] == 1.0 and key[("caging", 0.0)]["success_ci_lo"] > 0.45
    assert key[("direct", 1.5)]["observed_failure"] == 1 and key[("direct", 1.5)]["agree"] == 0
    path = write_summary(recs, tmp_path / "s.csv", bins)
    import csv

    got = list(csv.DictReader(open(path)))
    assert len(got) == 4 and sum(int(g["n"]) for g in got) == len(recs)
    assert {g["strategy"] for g in got} == {"caging", "direct"}
    h = ex.headline(recs)
    assert h["strategies"]["caging"]["success_in_ball"] == 7 / 8
    assert h["strategies"]["direct"]["n_in_region"] == 2      # the caging prediction covers magnitude 1.0
    assert h["agreement"] == pytest.approx(9 / 11)


def test_figures_are_drawn_from_records_and_maps(tmp_path):
    from cell.experiments.plots import make_figures

    cfg = _fake_config(tmp_path, seeds="[0, 1]")
    out = tmp_path / "o"
    run_experiment(cfg, out, workers=0, progress=False, figures=False, trial_fn=FAKE)
    recs = _lines(out / ex.RESULTS_FILE)
    g = np.linspace(-3, 3, 61)
    X, Y = np.meshgrid(g, g)
    save_maps(out, "k0", {"grid": g, "caging": np.where(np.hypot(X, Y) < 1.2, 0, 3).astype(np.int8),
                              "tolerance": 1.0, "tolerance_xy": 1.2, "tolerance_theta": 0.3})
    for r in recs:
        r["plan_key"] = "k0"
    figs = make_figures(out, recs, "tolerance", "fake", [0.0, 0.5, 1.5, 2.5])
    assert [f.name for f in figs] == ["success_vs_displacement.png", "tolerance_region.png", "confusion.png"]
    for f in figs:
        assert f.stat().st_size > 10_000


# ------------------------------------------------------------------------------------------ backends / CLI
@pytest.mark.skipif(HAS_RAY, reason="ray is installed: the identity test below runs instead")
def test_ray_backend_without_ray_is_a_one_line_error(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPT), str(QUICK), "--out", str(tmp_path / "o"), "--backend", "ray"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0
    assert out.stderr.startswith("error: the ray backend needs the 'ray' package")
    assert not (tmp_path / "o" / ex.RESULTS_FILE).exists()


@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed (optional extra: pip install '.[ray]')")
def test_ray_backend_gives_the_local_records(tmp_path):
    cfg = _fake_config(tmp_path, seeds="[0, 13]")
    a = run_experiment(cfg, tmp_path / "local", workers=2, progress=False, figures=False, trial_fn=FAKE)
    b = run_experiment(cfg, tmp_path / "ray", workers=2, backend="ray", progress=False, figures=False, trial_fn=FAKE)
    assert a.ran == b.ran > 0
    ra = {r["id"]: _stable(r) for r in _lines(tmp_path / "local" / ex.RESULTS_FILE)}
    rb = {r["id"]: _stable(r) for r in _lines(tmp_path / "ray" / ex.RESULTS_FILE)}
    for r in list(ra.values()) + list(rb.values()):
        r.pop("traceback", None)        # the frames of the two callers differ
    assert ra == rb


def test_cli_reports_bad_arguments_in_one_line(tmp_path):
    bad = _write(tmp_path, "[grid]\nseedz = 1")
    for args, needle in (([str(bad)], "[grid] unknown key 'seedz'"), ([str(QUICK), "--workers", "x"], "invalid int"),
                         ([str(QUICK), "--address", "1.2.3.4:1"], "--address applies only")):
        out = subprocess.run([sys.executable, str(SCRIPT), *args, "--out", str(tmp_path / "o")], cwd=ROOT,
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 2, args
        assert out.stderr.count("\n") == 1 and out.stderr.startswith("error: ") and needle in out.stderr, out.stderr


def test_a_relative_part_file_with_a_scale_resolves_against_the_config_folder(tmp_path):
    """grid.objects = ["parts/bracket.stl?scale=0.001"]: the file found beside the config, the scale kept;
    library names unchanged."""
    import shutil

    (tmp_path / "parts").mkdir()
    shutil.copy(ROOT / "data" / "meshes" / "bracket.stl", tmp_path / "parts" / "bracket.stl")
    exp = ex.parse_experiment({"name": "p", "grid": {"objects": ["parts/bracket.stl?scale=0.001", "teddy"]}},
                              base_dir=tmp_path)
    objs = sorted({t.object for t in exp.trials})
    assert objs == sorted([str((tmp_path / "parts" / "bracket.stl").resolve()) + "?scale=0.001", "teddy"])
