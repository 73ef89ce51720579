"""Bad input to ``python -m planner``: each case ends at once with ONE line ``error: ...`` on stderr and exit
status 2 (no traceback, no LAPACK noise, no hang); good input still gives the same answers."""
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from planner.cli import main
from planner.contour import Contour
from planner.grippers import gripper_from_dict
from planner.io import MAX_CONTROL_POINTS, MAX_COORDINATE, MAX_SIZE, MIN_SIZE, check_scale, contour_from_dict

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "data"
PEAR = DATA / "contours" / "pear.contour.json"
EQUILATERAL = DATA / "grippers" / "equilateral.gripper.json"
PEAR_POINTS = np.array(json.loads(PEAR.read_text())["control_points"])


def _contour_file(tmp_path, points, name="c.contour.json", **extra):
    p = tmp_path / name
    p.write_text(json.dumps({"kind": "closed-bspline", "degree": 2, "control_points": np.asarray(points).tolist(),
                             **extra}))
    return p


def _fails(args, needle, timeout=30):
    """Run the CLI: exit 2, exactly one stderr line 'error: ...' containing ``needle``, within ``timeout``."""
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "planner", *map(str, args)], capture_output=True, text=True,
                       timeout=timeout, cwd=ROOT)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert needle in lines[0], lines[0]
    assert "DLASCL" not in r.stdout + r.stderr and "Traceback" not in r.stderr
    return lines[0], time.monotonic() - t0


# ------------------------------------------------------------------------------------------ contour files
@pytest.mark.parametrize("transform, needle", [
    (lambda P: P * 1e6, "object too large for the gripper"),
    (lambda P: P * 1e-9, "too small to be resolved"),
    (lambda P: P + 1e6, "from the origin"),
])
def test_scaled_and_shifted_pear(tmp_path, transform, needle):
    line, _ = _fails(["cage", _contour_file(tmp_path, transform(PEAR_POINTS)), EQUILATERAL], needle)
    if "too large" in needle:
        assert "sigma_max = 0.12 m" in line and "needs sigma = 3.849e+04 m" in line   # the pear's 38.49 mm x 1e6
    if "small" in needle:
        assert f"{MIN_SIZE * 1e3:g} mm" in line
    if "origin" in needle:
        assert "object's own frame" in line


@pytest.mark.parametrize("key, value", [("holes", []), ("units", "mm"), ("comment", 3)])
def test_unknown_or_bad_contour_keys(tmp_path, key, value):
    needle = "unknown field(s) 'holes'" if key == "holes" else ("'units'" if key == "units" else "'comment' must be")
    _fails(["cage", _contour_file(tmp_path, PEAR_POINTS, **{key: value}), EQUILATERAL], needle)


def test_duplicated_consecutive_control_point(tmp_path):
    P = np.insert(PEAR_POINTS, 4, PEAR_POINTS[3], axis=0)
    line, _ = _fails(["cage", _contour_file(tmp_path, P), EQUILATERAL], "control points 3 and 4")
    assert "coincide" in line and "SVD" not in line
    # the wrap-around pair (last, first) too
    P = np.vstack([PEAR_POINTS, PEAR_POINTS[:1]])
    _fails(["cage", _contour_file(tmp_path, P), EQUILATERAL], f"control points {len(P) - 1} and 0")


def test_too_many_control_points(tmp_path):
    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    line, dt = _fails(["cage", _contour_file(tmp_path, np.c_[0.05 * np.cos(t), 0.03 * np.sin(t)]), EQUILATERAL],
                      "2000 control points")
    assert f"at most {MAX_CONTROL_POINTS}" in line and dt < 20


@pytest.mark.parametrize("spp, needle", [("100000", "between 1 and 64"), ("0", "between 1 and 64"),
                                         ("-3", "between 1 and 64"), ("1.5", "invalid int value")])
def test_samples_per_span_bounded(spp, needle):
    _, dt = _fails(["cage", PEAR, EQUILATERAL, "--samples-per-span", spp], needle)
    assert dt < 20


def test_samples_per_span_budget_on_a_large_outline(tmp_path):
    t = np.linspace(0, 2 * np.pi, MAX_CONTROL_POINTS, endpoint=False)
    c = _contour_file(tmp_path, np.c_[0.05 * np.cos(t), 0.03 * np.sin(t)])
    _fails(["cage", c, EQUILATERAL, "--samples-per-span", "9"], "use at most 8")


# ------------------------------------------------------------------------------------------ target options
@pytest.mark.parametrize("option, value, needle", [
    ("--margin", "-0.01", "--margin must be a non-negative"),
    ("--margin", "inf", "--margin must be a non-negative"),
    ("--puncture-margin", "-0.5", "strictly between 0 and 1"),
    ("--puncture-margin", "0", "strictly between 0 and 1"),
    ("--puncture-margin", "1", "strictly between 0 and 1"),
    ("--puncture-margin", "1.5", "strictly between 0 and 1"),
    ("--char-length", "0", "--char-length must be a positive"),
    ("--char-length", "-1", "--char-length must be a positive"),
    ("--char-length", "nan", "--char-length must be a positive"),
    ("--min-persistence", "-1e-3", "--min-persistence must be"),
    ("--max-plans", "0", "--max-plans must be at least 1"),
    ("--grasp", "-1", "--grasp must be a grasp number"),
])
def test_target_option_out_of_range(option, value, needle):
    _, dt = _fails(["target", PEAR, EQUILATERAL, f"{option}={value}"], needle)
    assert dt < 20            # refused before the analysis (a bad --char-length used to wait 34 s)


# ------------------------------------------------------------------------------------------ output paths
@pytest.mark.parametrize("command, option, kind", [
    ("cage", "--json", "missing"), ("cage", "--json", "folder"),
    ("target", "--json", "missing"), ("target", "--plot", "folder"), ("target", "--plot", "suffix"),
    ("plot", "--out", "missing"), ("plot", "--out", "folder"),
])
def test_output_paths_checked_before_the_work(tmp_path, command, option, kind):
    path = {"missing": tmp_path / "no" / "such" / "out.png", "folder": tmp_path,
            "suffix": tmp_path / "slice.figure"}[kind]
    if option == "--json" and kind == "missing":
        path = path.with_suffix(".json")
    needle = {"missing": "does not exist", "folder": "is a folder", "suffix": "suffix"}[kind]
    line, dt = _fails([command, PEAR, EQUILATERAL, option, path], needle)
    assert option in line and dt < 20
    assert not (tmp_path / "no").exists()


# ------------------------------------------------------------------------------------------ help text
@pytest.mark.parametrize("sub", [[], ["cage"], ["target"], ["plot"]])
def test_help_points_at_the_repository_docs(sub, capsys):
    with pytest.raises(SystemExit) as e:
        main([*sub, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "docs/formats.md" in out and "conventions" not in out and "paper" not in out


# ------------------------------------------------------------------------------------------ good input unchanged
def test_the_pear_report_is_unchanged(tmp_path, capsys):
    out = tmp_path / "report.json"
    assert main(["cage", str(PEAR), str(EQUILATERAL), "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert len(rep["grasps"]) == 1
    g = rep["grasps"][0]
    assert g["sigma"] == pytest.approx(0.0384882, abs=1e-6) and g["certified"] is True
    assert g["puncture"]["kind"] == "two-finger" and g["puncture"]["sigma"] == pytest.approx(0.0425749, abs=1e-6)
    text = capsys.readouterr().out
    assert "1 immobilizing grasp(s)" in text and "38.488" in text and "42.575" in text


def test_a_comment_key_and_a_near_repeat_are_accepted(tmp_path):
    c = contour_from_dict({"kind": "closed-bspline", "degree": 2, "comment": "the pear, object frame (m)",
                           "control_points": PEAR_POINTS.tolist()})
    assert np.array_equal(c.control_points, PEAR_POINTS)
    # a point 1e-9 of the size next to its neighbour is a (legitimate) sharp corner, not a repeat
    P = np.insert(PEAR_POINTS, 4, PEAR_POINTS[3] + 1e-10, axis=0)
    assert contour_from_dict({"kind": "closed-bspline", "degree": 2, "control_points": P.tolist()}).n == 25


def test_the_pear_at_the_edges_of_the_resolved_range_gives_the_same_cage(tmp_path):
    """Within the documented range (1 mm .. 10 m, 100 m from the origin) the answer scales exactly."""
    from planner.analysis import analyze

    for scale, shift in ((0.01, 0.0), (1.0, 0.8 * MAX_COORDINATE), (50.0, 0.0), (200.0, 0.0)):
        P = PEAR_POINTS * scale + shift
        c = contour_from_dict({"kind": "closed-bspline", "degree": 2, "control_points": P.tolist()})
        g = gripper_from_dict({"type": "equilateral", "sigma_max": 0.12 * scale})
        if c.size > MAX_SIZE:
            with pytest.raises(ValueError, match="too large to be resolved"):
                check_scale(c, g)
            continue
        check_scale(c, g)
        r = analyze(c, g)
        assert len(r.grasps) == 1 and r.grasps[0].certified
        assert r.grasps[0].sigma0 / scale == pytest.approx(0.0384882, abs=1e-6)
        assert r.grasps[0].sigma1 / scale == pytest.approx(0.0425749, abs=1e-6)


def test_an_ordinary_object_too_large_for_sigma_max_keeps_its_message(tmp_path):
    g = tmp_path / "g.gripper.json"
    g.write_text(json.dumps({"type": "equilateral", "sigma_max": 0.02}))
    line, _ = _fails(["cage", PEAR, g], "object too large for the gripper")
    assert "sigma_max = 0.0200 m" in line


def test_scale_check_is_silent_for_ordinary_outlines():
    c = Contour(PEAR_POINTS)
    check_scale(c, gripper_from_dict({"type": "equilateral", "sigma_max": 0.12}))
