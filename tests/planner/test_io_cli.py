"""File formats and the command line: conventions' JSON, one-line errors with exit status 2."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.cli import main
from planner.contour import ContourError
from planner.io import InputError, contour_from_dict, load_contour, save_contour
from planner.shapes import pear

DATA = Path(__file__).resolve().parents[2] / "data"


def _write(tmp_path, name, obj):
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


def test_contour_round_trip(tmp_path):
    p = tmp_path / "pear.contour.json"
    save_contour(pear(), p)
    c = load_contour(p)
    assert np.array_equal(c.control_points, pear().control_points)


@pytest.mark.parametrize("obj,msg", [
    ({"kind": "open-bspline", "degree": 2, "control_points": [[0, 0], [1, 0], [0, 1]]}, "open contours"),
    ({"kind": "closed-bspline", "degree": 3, "control_points": [[0, 0], [1, 0], [0, 1]]}, "degree"),
    ({"kind": "closed-bspline", "degree": 2, "control_points": [[0, 0], [1, 0]]}, "at least 3"),
    ({"kind": "closed-bspline", "degree": 2, "control_points": [[0, 0], [1, "a"], [0, 1]]}, "not a pair of numbers"),
    ({"kind": "closed-bspline", "degree": 2, "control_points": "nope"}, "must be a list"),
    ({"kind": "closed-bspline", "degree": 2, "control_points": [[0, 0], [0, 0], [0, 0]]}, "degenerate"),
])
def test_bad_contours(obj, msg):
    with pytest.raises(ContourError, match=msg):
        contour_from_dict(obj)


def test_non_finite_contour_value(tmp_path):
    p = _write(tmp_path, "nan.contour.json", '{"kind": "closed-bspline", "degree": 2, '
               '"control_points": [[0, 0], [1, 0], [NaN, 1]]}')
    with pytest.raises(ContourError, match="not finite"):
        load_contour(p)


def test_not_json_and_missing(tmp_path):
    with pytest.raises(InputError, match="not valid JSON"):
        load_contour(_write(tmp_path, "x.contour.json", "{oops"))
    with pytest.raises(InputError, match="no such file"):
        load_contour(tmp_path / "missing.json")


def _run_cli(args):
    """Run the CLI in a subprocess: returns (exit code, stdout, stderr)."""
    r = subprocess.run([sys.executable, "-m", "planner", *map(str, args)], capture_output=True, text=True, timeout=300)
    return r.returncode, r.stdout, r.stderr


@pytest.mark.parametrize("contour,gripper,msg", [
    ('{"kind": "closed-bspline"', {"type": "equilateral", "sigma_max": 0.12}, "not valid JSON"),
    ({"kind": "closed-bspline", "degree": 2, "control_points": [[0, 0], [1, 0]]},
     {"type": "equilateral", "sigma_max": 0.12}, "at least 3"),
    (None, {"type": "hexapod", "sigma_max": 0.12}, "unknown gripper type"),
    (None, {"type": "parallel-jaw", "sigma_max": 0.12}, "needs field"),
])
def test_cli_bad_input_one_line_exit_2(tmp_path, contour, gripper, msg):
    cpath = DATA / "contours" / "pear.contour.json" if contour is None else _write(tmp_path, "c.contour.json", contour)
    gpath = _write(tmp_path, "g.gripper.json", gripper)
    code, out, err = _run_cli(["cage", cpath, gpath])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and msg in lines[0]
    assert "Traceback" not in err


def test_cli_object_too_large(tmp_path):
    gpath = _write(tmp_path, "g.gripper.json", {"type": "equilateral", "sigma_max": 0.02})
    code, out, err = _run_cli(["cage", DATA / "contours" / "pear.contour.json", gpath])
    assert code == 2 and "too large" in err and len(err.strip().splitlines()) == 1


def test_cli_clockwise_contour_is_reversed_with_warning(tmp_path, capsys):
    cw = {"kind": "closed-bspline", "degree": 2, "control_points": pear().control_points[::-1].tolist()}
    cpath = _write(tmp_path, "cw.contour.json", cw)
    out_json = tmp_path / "r.json"
    code, _, err = _run_cli(["cage", cpath, DATA / "grippers" / "equilateral.gripper.json", "--json", out_json])
    assert code == 0
    assert "clockwise" in err and "reversed" in err
    ccw = tmp_path / "r2.json"
    assert main(["cage", str(DATA / "contours" / "pear.contour.json"),
                 str(DATA / "grippers" / "equilateral.gripper.json"), "--json", str(ccw)]) == 0
    a, b = json.loads(out_json.read_text()), json.loads(ccw.read_text())
    assert [g["sigma"] for g in a["grasps"]] == pytest.approx([g["sigma"] for g in b["grasps"]], abs=1e-9)


def test_cli_report_follows_conventions(tmp_path):
    out_json = tmp_path / "report.json"
    code = main(["cage", str(DATA / "contours" / "pear.contour.json"),
                 str(DATA / "grippers" / "equilateral.gripper.json"), "--json", str(out_json)])
    assert code == 0
    rep = json.loads(out_json.read_text())
    assert rep["gripper"] == {"type": "equilateral", "sigma_max": 0.12}
    assert rep["contour"].endswith("pear.contour.json")
    assert isinstance(rep["degenerate"], bool) and "total" in rep["timings_s"]
    assert rep["grasps"], "the pear has immobilizing grasps for the equilateral gripper"
    for g in rep["grasps"]:
        assert set(g) >= {"sigma", "pose", "contacts", "puncture", "copies"}
        assert g["copies"] == 3 and len(g["pose"]) == 3 and 0 <= g["pose"][2] < 2 * np.pi / 3 + 1e-9
        assert set(g["contacts"]) <= {"1", "2", "3"} and len(g["contacts"]) >= 2
        if g["puncture"] is not None:
            p = g["puncture"]
            assert p["kind"] in ("two-finger", "three-finger") and p["sigma"] > g["sigma"]
            assert set(p) >= {"sigma", "pose", "kind", "contacts"}


def test_cli_target_json_and_bad_grasp(tmp_path):
    out_json = tmp_path / "target.json"
    code, out, err = _run_cli(["target", DATA / "contours" / "pear.contour.json",
                               DATA / "grippers" / "equilateral.gripper.json", "--json", out_json])
    assert code == 0, err
    doc = json.loads(out_json.read_text())
    assert doc["grasp"] == 0 and len(doc["target"]["pose"]) == 3 and doc["tolerance_m"] > 0
    assert doc["ranking"][0]["grasp"] == 0
    code, out, err = _run_cli(["target", DATA / "contours" / "pear.contour.json",
                               DATA / "grippers" / "equilateral.gripper.json", "--grasp", "7"])
    assert code == 2 and "does not exist" in err and len(err.strip().splitlines()) == 1
