"""What a user sees of the cell: summary.csv without JSON, experiment figures whose legends and titles stay
in the figure and off the data, no matplotlib backend forced at import, no PyBullet banner, progress lines
of an experiment off a terminal, run images drawn at the outline's height with the lifted part in frame."""
import csv
import json
import logging
import math
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import cell.experiments as ex
from cell.experiments.results import write_summary
from cell.experiments.runner import run_experiment
from cell.experiments.spec import TrialSpec

ROOT = Path(__file__).resolve().parents[2]
FAKE = "tests.cell.test_experiment:fake_trial"
ENV = {"PATH": "/usr/bin:/bin", "HOME": str(Path.home())}      # no MPLBACKEND, no DISPLAY


def _rec(strategy, mag, observed, predicted, gripper, cal=(0.0, 0.0, 0.0), seed=0):
    spec = TrialSpec(strategy=strategy, seed=seed, displacement=(mag, 0, 0), unit="tolerance", gripper=gripper,
                     calibration_error=cal).to_dict()
    return {"id": f"{strategy}{mag}{seed}{observed}{gripper}", "strategy": strategy, "seed": seed,
            "observed": observed, "observed_class": ex.observed_class(observed),
            "prediction": {"predicted": predicted}, "agree": ex.observed_class(observed) == predicted,
            "error": None, "disturbance": {"magnitude_rel": mag, "effective_displacement": [mag * 1e-3, 0.0, 0.0]},
            "timing": {"wall_s": 1.0}, "spec": spec}


def _records():
    pj = {"kind": "parallel-jaw", "c": 0.07, "sigma_max": 0.15}
    return ([_rec("caging", m, "grasped-predicted", "predicted-grasp", "equilateral", seed=s)
             for m in (0.0, 0.5, 1.0) for s in range(2)]
            + [_rec("direct", m, "finger-on-object", "finger-on-object", pj, cal=(0.001, -0.002, 0.01))
               for m in (0.5, 1.5)]
            + [_rec("caging", 2.0, "lost", "predicted-grasp", "equilateral")])


# ------------------------------------------------------------------------------------------ summary.csv
def test_summary_csv_has_no_json(tmp_path):
    path = write_summary(_records(), tmp_path / "summary.csv", [0.0, 0.5, 1.0, 2.0])
    rows = list(csv.DictReader(open(path)))
    assert rows
    header = list(rows[0])
    assert "calibration_error" not in header
    for col in ("gripper", "gripper_c", "gripper_sigma_max", "calibration_error_x", "calibration_error_y",
                "calibration_error_yaw", "n", "success_rate"):
        assert col in header, col
    assert header.index("gripper") < header.index("gripper_c") < header.index("finger_friction")
    for r in rows:
        for k, v in r.items():
            assert not v.startswith(("{", "[", '"')), (k, v)
            try:
                x = json.loads(v)
            except ValueError:
                continue
            assert not isinstance(x, (dict, list)), (k, v)
    pj = [r for r in rows if r["gripper"] == "parallel-jaw"]
    eq = [r for r in rows if r["gripper"] == "equilateral"]
    assert pj and eq
    assert all(float(r["gripper_c"]) == 0.07 and float(r["gripper_sigma_max"]) == 0.15 for r in pj)
    assert all(r["gripper_c"] == "" for r in eq)                   # not set by that gripper: empty
    assert all((float(r["calibration_error_x"]), float(r["calibration_error_y"]), float(r["calibration_error_yaw"]))
               == (0.001, -0.002, 0.01) for r in pj)
    assert all(float(r["calibration_error_x"]) == 0.0 for r in eq)
    assert sum(int(r["n"]) for r in rows) == len(_records())


def test_summary_columns_are_documented():
    text = (ROOT / "docs" / "cell-formats.md").read_text()
    sec = text[text.index("### `summary.csv`"):]
    sec = sec[:sec.index("\n### ", 5)]
    for col in ("gripper_<field>", "calibration_error_x", "calibration_error_y", "calibration_error_yaw"):
        assert f"`{col}`" in sec, col
    assert "JSON text" not in sec.replace("(no JSON text)", "")


# ------------------------------------------------------------------------------------------ figures
@pytest.fixture
def kept_figures(monkeypatch):
    """The figures the plot functions draw, kept open (plt.close is intercepted)."""
    import cell.experiments.plots as ep

    close = ep.plt.close
    kept = []
    monkeypatch.setattr(ep.plt, "close", lambda fig=None: kept.append(fig))
    yield kept
    for f in kept:
        close(f)


def _inside(inner, outer, tol=1.0) -> bool:
    return (inner.x0 >= outer.x0 - tol and inner.y0 >= outer.y0 - tol and inner.x1 <= outer.x1 + tol
            and inner.y1 <= outer.y1 + tol)


def test_success_legend_does_not_cover_the_bands(tmp_path, kept_figures):
    from cell.experiments.plots import plot_success

    plot_success(_records(), tmp_path / "s.png", "tolerance", "test", [0.0, 0.5, 1.0, 2.0])
    fig = kept_figures[-1]
    r = fig.canvas.get_renderer()
    axes = [a for a in fig.axes if a.get_legend() is not None]
    assert axes
    for ax in axes:
        leg = ax.get_legend().get_window_extent(r)
        box = ax.get_window_extent(r)
        assert leg.y1 <= box.y0 + 1 or not leg.overlaps(box), "legend inside the axes"
        assert _inside(leg, fig.bbox)


def test_tolerance_region_title_and_legend_inside(tmp_path, kept_figures):
    """A long title and the figure legend of a one- or several-panel figure stay within the figure."""
    from cell.experiments.plots import plot_tolerance_region

    for recs in (_records(), [r for r in _records() if r["strategy"] == "caging"]):
        plot_tolerance_region(recs, {}, tmp_path / "t.png", "an experiment with a rather long name")
        fig = kept_figures[-1]
        r = fig.canvas.get_renderer()
        fig.canvas.draw()
        assert _inside(fig._suptitle.get_window_extent(r), fig.bbox)
        for leg in fig.legends:
            assert _inside(leg.get_window_extent(r), fig.bbox)
            for ax in fig.axes:
                assert not leg.get_window_extent(r).overlaps(ax.get_window_extent(r))


def test_no_backend_forced_at_import_and_headless_figures(tmp_path):
    code = textwrap.dedent(f"""
        import matplotlib
        calls = []
        matplotlib.use = lambda *a, **k: calls.append(a)
        import cell.experiments.plots, cell.bench.recording, cell.sim.render
        assert not calls, calls
        import json, sys
        sys.path.insert(0, {str(ROOT)!r})
        from tests.cell.test_figures_feedback import _records
        from cell.experiments.plots import plot_success
        plot_success(_records(), {str(tmp_path / 's.png')!r})
        print(matplotlib.get_backend().lower())
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=ENV, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "agg"            # matplotlib's own headless fallback
    assert (tmp_path / "s.png").stat().st_size > 10_000
    for f in (ROOT / "cell").rglob("*.py"):
        for line in f.read_text().splitlines():
            assert not line.startswith(("matplotlib.use(", "mpl.use(")), f"{f.name}: {line}"


# ------------------------------------------------------------------------------------------ stderr noise
@pytest.mark.parametrize("module", ["cell.sim.simulator", "cell.sim.robot", "cell.pick"])
def test_importing_a_simulator_module_prints_no_banner(module):
    r = subprocess.run([sys.executable, "-c", f"import {module}, pybullet; print('ok')"], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout == "ok\n" and "build time" not in r.stderr and r.stderr == "", r.stderr


def test_banner_silencer_leaves_the_streams_working():
    code = ("import sys; from cell.sim.bullet import import_pybullet; p = import_pybullet(); "
            "assert import_pybullet() is p is sys.modules['pybullet']; "
            "print('out'); print('err', file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout == "out\n" and r.stderr == "err\n", (r.stdout, r.stderr)


def test_experiment_logs_progress_every_tenth_off_a_terminal(tmp_path, caplog):
    cfg = tmp_path / "exp.toml"
    cfg.write_text(textwrap.dedent("""
        name = "fake"
        [grid]
        strategies = ["caging", "direct"]
        seeds = [0, 1]
        [displacement]
        mode = "grid"
        unit = "tolerance"
        magnitudes = [0.0, 0.5, 1.0, 1.5, 2.0]
        directions = 2
    """))
    with caplog.at_level(logging.INFO, logger="cell.experiments"):
        res = run_experiment(cfg, tmp_path / "o", workers=0, progress=None, figures=False, trial_fn=FAKE)
    lines = [r.getMessage() for r in caplog.records if "trials/min" in r.getMessage()]
    assert res.total >= 20
    assert len(lines) == 10, lines                            # one line per tenth of the trials
    assert lines[-1].startswith(f"fake: {res.total}/{res.total} trials (100 %)") and "(10 %)" in lines[0]


# ------------------------------------------------------------------------------------------ run images
def test_overlay_drawn_at_the_outline_height():
    from cell.sim.render import overlay_height

    prism = SimpleNamespace(height=0.03, outline_height=None)
    part = SimpleNamespace(height=0.09, outline_height=0.012)   # a 3-D part: slab outline at the fingertips
    assert overlay_height(prism, 0.0) == pytest.approx(0.03)
    assert overlay_height(part, 0.0) == pytest.approx(0.012)
    assert overlay_height(part, 0.7) == pytest.approx(0.712)


def test_run_camera_keeps_the_part_through_the_lift():
    from cell.core.config import PickConfig
    from cell.sim.render import RUN_VIEW_SIZE, project_table_points, run_camera

    cfg = PickConfig()
    ctr = np.asarray(cfg.object_pose[:2])
    cam = run_camera(ctr, lift=cfg.lift_height)
    assert (cam.width, cam.height) == RUN_VIEW_SIZE and RUN_VIEW_SIZE[0] >= 640 and RUN_VIEW_SIZE[1] >= 480
    a = np.linspace(0, 2 * math.pi, 16, endpoint=False)
    ring = ctr + 0.06 * np.c_[np.cos(a), np.sin(a)]            # a part 12 cm across
    for z in np.linspace(0.0, cfg.lift_height + 0.05, 7):      # from the table to the top of the lift
        uv = project_table_points(cam, ring, z)
        assert np.all(np.isfinite(uv))
        assert np.all(uv[:, 0] > 0.03 * cam.width) and np.all(uv[:, 0] < 0.97 * cam.width), z
        assert np.all(uv[:, 1] > 0.03 * cam.height) and np.all(uv[:, 1] < 0.97 * cam.height), z
