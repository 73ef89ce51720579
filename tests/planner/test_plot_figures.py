"""Figures and printed tables a user reads: the cage-slice figure's per-theta ball sections and target
positions, the contact-space titles per gripper, the ranking table's notes (never cut), no backend forced
at import, one warning per analysis with uncertified grasps, progress lines of the CLI."""
import logging
import math
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import matplotlib.pyplot as plt
import numpy as np
import pytest

from planner import analyze
from planner.cli import NOTE_WIDTH, ranking_lines
from planner.grippers import EquilateralGripper, ParallelJawGripper, TwoFingerGripper
from planner.plot import ball_section_radius, contact_space_title, draw_contact_space, plot_cage_slice, slice_target_xy
from planner.shapes import peanut, pear
from planner.target import displaced_gripper_poses, plan_target

ROOT = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------------------ cage-slice figure helpers
def test_ball_section_radius_per_theta():
    r, Lc = 0.005, 0.04
    assert ball_section_radius(r, Lc, 0.0) == pytest.approx(r)
    assert ball_section_radius(r, Lc, 0.003 / Lc) == pytest.approx(0.004)        # 3-4-5
    assert ball_section_radius(r, Lc, -0.003 / Lc) == pytest.approx(0.004)       # symmetric
    assert ball_section_radius(r, Lc, r / Lc) == pytest.approx(0.0, abs=1e-12)   # the ball's pole
    assert math.isnan(float(ball_section_radius(r, Lc, 1.01 * r / Lc)))          # the slice misses the ball
    d = np.linspace(-2 * r / Lc, 2 * r / Lc, 41)
    rad = ball_section_radius(r, Lc, d)
    inside = np.abs(Lc * d) <= r
    assert np.all(np.isnan(rad[~inside])) and np.all(rad[inside] <= r + 1e-15)
    # never the same circle on every slice: it shrinks away from dtheta = 0
    assert np.all(np.diff(rad[inside][len(rad[inside]) // 2:]) < 0)


def test_slice_target_is_the_rotated_target():
    """On the gripper-angle slice theta_t + delta the target lies where the object turned by -delta (about
    its centroid, not moved) puts the gripper: planner.target.displaced_gripper_poses agrees."""
    pose, c = (0.011, 0.0014, 0.3), (0.002, -0.001)
    for delta in (-0.3, -0.05, 0.0, 0.12):
        want = displaced_gripper_poses(pose, [[0.0, 0.0, -delta]], c)[0]
        assert want[2] == pytest.approx(pose[2] + delta)
        np.testing.assert_allclose(slice_target_xy(pose, c, delta), want[:2], atol=1e-15)
        # translations of length rho keep the gripper on the circle of radius rho around it
        for a in np.linspace(0, 2 * np.pi, 7):
            d = 0.003 * np.array([np.cos(a), np.sin(a)])
            q = displaced_gripper_poses(pose, [[d[0], d[1], -delta]], c)[0]
            assert np.hypot(*(q[:2] - want[:2])) == pytest.approx(0.003)


@pytest.fixture(scope="module")
def pear_plan():
    r = analyze(pear(), EquilateralGripper(0.12))
    return r, plan_target(r, 0)


def test_slice_targets_lie_in_the_cage(pear_plan, tmp_path):
    """The cross drawn on each gripper-angle slice is a pose that closes into the grasp (pure rotations
    within the rotation tolerance), and every pose on its ball section does too."""
    r, plan = pear_plan
    for frac in (-0.9, -0.5, 0.0, 0.5, 0.9):
        delta = frac * plan.tolerance_theta
        xy = slice_target_xy(plan.pose, plan.centroid, delta)
        assert np.isin(plan.drains([[xy[0], xy[1], plan.pose[2] + delta]]), list(plan.success)).all(), frac
        rho = float(ball_section_radius(plan.tolerance, plan.char_length, delta))
        if np.isfinite(rho) and rho > 0:
            a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            ring = np.c_[xy[0] + 0.95 * rho * np.cos(a), xy[1] + 0.95 * rho * np.sin(a),
                         np.full(a.size, plan.pose[2] + delta)]
            assert np.isin(plan.drains(ring), list(plan.success)).all(), frac
    out = plot_cage_slice(r, plan, tmp_path / "slice.png")
    assert out.stat().st_size > 20_000


# ------------------------------------------------------------------------------ contact-space titles
def test_contact_space_titles():
    two = contact_space_title(TwoFingerGripper(0.15), 0, 1)
    assert "F123" not in two and "F_123" not in two and "inside the object" not in two and "two-finger" in two
    eq = contact_space_title(EquilateralGripper(0.12), 0, 1)
    assert "F123" in eq and "finger 3 inside the object" in eq
    assert "F123" in contact_space_title(ParallelJawGripper(0.07, 0.15), 0, 2)
    assert "cage" not in contact_space_title(TwoFingerGripper(0.15), 0, 1, cage=False)


def test_two_finger_plot_title_has_no_F123():
    r = analyze(peanut(), TwoFingerGripper(0.15))
    fig, ax = plt.subplots()
    try:
        draw_contact_space(ax, r, 0, 1, grasp=r.grasps[0] if r.grasps else None, m=60)
        title = ax.get_title()
    finally:
        plt.close(fig)
    assert title.startswith("contact space X12") and "F123" not in title


# ------------------------------------------------------------------------------ ranking table
def _fake(notes):
    grasps = [SimpleNamespace(sigma0=0.03 + 0.001 * k, death_sigma=0.04, persistence=0.002) for k in range(len(notes))]
    rows = [{"grasp": k, "tolerance": 0.001 * k, "error": n} for k, n in enumerate(notes)]
    return SimpleNamespace(grasps=grasps), rows


def test_ranking_table_never_cuts_a_note():
    long = ("no target of grasp 1 keeps every finger 6.0 mm clear of the object inside the cage: reduce the "
            "margin or the finger radius (supercalifragilisticexpialidocious-hyphenated-word-that-is-long)")
    notes = [None, long, "short note", "x" * 150]
    report, rows = _fake(notes)
    lines = ranking_lines(report, rows, chosen=0)
    text = "\n".join(lines)
    assert lines[0].rstrip().endswith("note")
    col = lines[0].index("note")
    # every note's words appear whole, in order, on the row line and its continuation lines
    for k, note in enumerate(notes):
        if not note:
            continue
        start = next(i for i, ln in enumerate(lines) if ln[:col].split()[:2] == [str(k), str(k)])
        chunk = [lines[start][col:]]
        for ln in lines[start + 1:]:
            if ln[:col].strip():
                break
            chunk.append(ln[col:])
        assert " ".join(chunk).split() == note.split(), (note, chunk)
    assert "chosen" in lines[1]
    # wrapped lines are no wider than the note column (a single word longer than it stays whole)
    for ln in lines[1:]:
        words = ln[col:].split()
        assert len(ln[col:]) <= NOTE_WIDTH or len(words) == 1
    assert "radius (supercalifragilistic" in text.replace("\n" + " " * col, " ")


# ------------------------------------------------------------------------------ no backend at import
def test_importing_the_plot_module_sets_no_backend(tmp_path):
    """No matplotlib.use at import; without a display or MPLBACKEND a figure is still written (matplotlib's
    headless fallback)."""
    out = tmp_path / "x.png"
    code = textwrap.dedent(f"""
        import matplotlib
        calls = []
        matplotlib.use = lambda *a, **k: calls.append(a)
        import planner.plot, planner.cli
        assert not calls, calls
        import matplotlib.pyplot as plt
        from planner.grippers import TwoFingerGripper
        from planner.plot import draw_configuration
        from planner.shapes import circle
        fig, ax = plt.subplots()
        draw_configuration(ax, circle(), TwoFingerGripper(0.15), (0, 0, 0), 0.1)
        fig.savefig({str(out)!r})
        print(matplotlib.get_backend().lower())
    """)
    env = {"PATH": "/usr/bin:/bin", "HOME": str(Path.home())}      # no MPLBACKEND, no DISPLAY
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "agg", r.stderr
    assert out.stat().st_size > 5_000
    for f in (ROOT / "planner").glob("*.py"):
        assert "matplotlib.use(" not in f.read_text(), f


def test_no_progress_output_off_a_terminal(capsys):
    """Without --progress and with stderr not a terminal the CLI writes nothing on stderr (the one-line
    error form of bad input stays one line)."""
    from planner.cli import main

    assert main(["cage", str(ROOT / "data/contours/pear.contour.json"),
                 str(ROOT / "data/grippers/equilateral.gripper.json")]) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and "immobilizing grasp(s)" in cap.out


# ------------------------------------------------------------------------------ warnings and progress
def test_uncertified_grasps_give_one_warning(monkeypatch, caplog):
    """Every descent from a critical point stalls: every grasp is uncertified, and the analysis says so in
    one WARNING line (the per-descent and per-grasp details at DEBUG)."""
    import dataclasses

    import planner.topology as topo
    from planner.descent import UNKNOWN

    orig = topo.Descender.run

    def stalled(self, q0, active0=None, **kw):
        res = orig(self, q0, active0, **kw)
        return dataclasses.replace(res, label=UNKNOWN, status="stalled")

    monkeypatch.setattr(topo.Descender, "run", stalled)
    monkeypatch.setattr(topo, "_minimum_from", lambda res, L: None)
    with caplog.at_level(logging.DEBUG, logger="planner"):
        r = analyze(pear(), EquilateralGripper(0.12))
    assert r.grasps and not any(g.certified for g in r.grasps)
    warnings = [rec for rec in caplog.records if rec.levelno >= logging.WARNING and rec.name.startswith("planner")]
    assert len(warnings) == 1, [w.getMessage() for w in warnings]
    assert "uncertified" in warnings[0].getMessage()
    assert any("ended without an answer" in rec.getMessage() and rec.levelno == logging.DEBUG
               for rec in caplog.records)


def test_cli_progress_lines(tmp_path):
    """--progress: INFO lines for the analysis and each grasp's target search on stderr (without it and
    with stderr not a terminal nothing: see test_no_progress_output_off_a_terminal)."""
    args = [sys.executable, "-m", "planner", "target", str(ROOT / "data/contours/pear.contour.json"),
            str(ROOT / "data/grippers/equilateral.gripper.json"), "--max-plans", "1"]
    r = subprocess.run(args + ["--progress"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    err = r.stderr.splitlines()
    assert any("caging analysis" in ln and "done in" in ln for ln in err), r.stderr
    assert any("target search of grasp" in ln and "(1 of 1)" in ln for ln in err), r.stderr
    assert all(ln.startswith("INFO planner: ") for ln in err), r.stderr
    assert r.stdout.startswith("rank grasp")
