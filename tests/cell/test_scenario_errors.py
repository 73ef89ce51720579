"""Scenario files' one-line errors (cell.bench.scenario_schema through cell.core.schema): every unknown key,
wrong type, out-of-range value and structural mistake names the file and the key, the key first."""
from __future__ import annotations

import pytest

from cell.bench.scenario import SECTIONS, ScenarioError, load_scenario
from tests.cell.scenario_files import PEAR
from tests.cell.scenario_files import scenario_error as _error


@pytest.fixture(autouse=True)
def _mesh_dir(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path_factory.getbasetemp() / "meshes"))


@pytest.mark.parametrize("section", [s for s in SECTIONS if s != "objects"] + ["objects", "disturbance.vibration"])
def test_unknown_key_in_each_section_is_named(tmp_path, section):
    if section == "objects":
        text = '[[objects]]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\ncolour = "red"\n'
        label = "[[objects]][1]"
    else:
        text = f"[{section}]\ncolour = 1\n" + PEAR
        label = f"[{section}]"
    msg = _error(tmp_path, text)
    assert f"{label} unknown key 'colour' (known: " in msg
    known = SECTIONS.get(section.split(".")[0]) if section != "disturbance.vibration" else ("amplitude", "ramp")
    assert all(k in msg for k in known)


def test_unknown_section_and_top_level_key(tmp_path):
    msg = _error(tmp_path, "[robot]\nspeed = 1\n" + PEAR, "x.toml")
    assert "unknown section [robot]" in msg and "[[objects]]" in msg and "[camera]" in msg
    msg = _error(tmp_path, 'name = "x"\n' + PEAR, "y.toml")
    assert "unknown top-level key 'name'" in msg


@pytest.mark.parametrize("text, key, what", [
    ('[[objects]]\nshape = "pear"\npose = [0.55, 0.0]\n', "[[objects]][1].pose", "must be 3 numbers"),
    ('[[objects]]\nshape = "pear"\npose = "centre"\n', "[[objects]][1].pose", "must be 3 numbers"),
    ('[[objects]]\nshape = "pear"\npose = [0.55, true, 0.0]\n', "[[objects]][1].pose", "must be 3 numbers"),
    ('[[objects]]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\npick = "yes"\n', "[[objects]][1].pick", "true or false"),
    ('[[objects]]\nshape = 3\npose = [0.55, 0.0, 0.0]\n', "[[objects]][1].shape", "must be a string"),
    ('[[objects]]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\nheight = "tall"\n', "[[objects]][1].height",
     "finite number"),
    ("[table]\nsize = 0.6\n" + PEAR, "[table].size", "must be 2 numbers"),
    ("[cell]\nrobot_base = [0.0, 0.0, 0.0]\n" + PEAR, "[cell].robot_base", "must be 4 numbers"),
    ("[job]\nseed = 1.5\n" + PEAR, "[job].seed", "must be an integer"),
    ("[job]\nsolver_iterations = true\n" + PEAR, "[job].solver_iterations", "must be an integer"),
    ('[job]\nclosing_speed = "fast"\n' + PEAR, "[job].closing_speed", "finite number"),
    ('[job]\nstrategy = "greedy"\n' + PEAR, "[job].strategy", "'caging', 'midpoint', 'auto'"),
    ("[gripper]\nkind = 3\n" + PEAR, "[gripper].kind", "must be a string"),
    ('[gripper]\nkind = "four-finger"\n' + PEAR, "[gripper].kind", "'equilateral'"),
    ("[camera]\nwidth = 640.5\nfx = 900.0\nposition = [0.5, 0, 0.7]\nlook_at = [0.5, 0, 0]\n" + PEAR,
     "[camera].width", "must be an integer"),
    ("[camera]\nfx = 900.0\nposition = [0.5, 0, 0.7]\nrotation = [[1, 0, 0], [0, 1, 0]]\n" + PEAR,
     "[camera].rotation", "3 rows of 3 numbers"),
    ("[camera_mount]\nenabled = 0\n" + PEAR, "[camera_mount].enabled", "true or false"),
    ("[disturbance]\ndisplacement = [0.001, 0.0]\n" + PEAR, "[disturbance].displacement", "must be 3 numbers"),
    ('[disturbance]\nvibration = 2\n' + PEAR, "[disturbance.vibration]", "must be a table"),
    ('[expect]\noutcome = "won"\n' + PEAR, "[expect].outcome", "grasped-predicted"),
    ('[expect]\noutcome = 1\n' + PEAR, "[expect].outcome", "a list of strings"),
    ('[expect]\nchecks = "some"\n' + PEAR, "[expect].checks", '"all" or a list'),
    ('[expect]\nchecks = ["no-colision"]\n' + PEAR, "[expect].checks", "no-collision"),
    ('[expect]\nreason = 5\n' + PEAR, "[expect].reason", "must be a string"),
    ('[expect]\nmax_finger_error_mm = "1"\n' + PEAR, "[expect].max_finger_error_mm", "finite number"),
    ('[scenario]\nname = 3\n' + PEAR, "[scenario].name", "must be a string"),
    ('[table]\nfriction = nan\n' + PEAR, "[table].friction", "finite number"),
])
def test_wrong_types_name_the_key(tmp_path, text, key, what):
    msg = _error(tmp_path, text)
    assert msg.split(": ", 1)[1].startswith(key) and what in msg, msg


@pytest.mark.parametrize("text, key, what", [
    ("[table]\nsize = [0.05, 0.9]\n" + PEAR, "[table].size[1]", "(m) must be >= 0.1, got 0.05"),
    ("[table]\nthickness = 0.0\n" + PEAR, "[table].thickness", "must be > 0"),
    ("[table]\nfriction = -0.1\n" + PEAR, "[table].friction", "must be >= 0, got -0.1"),
    ("[cell]\nrobot_base = [0.0, 0.0, 0.8, 0.0]\n" + PEAR, "[cell].robot_base", "within 0.5 m"),
    ("[camera]\ndistance = 5.0\n" + PEAR, "[camera].distance", "(m) must be <= 2, got 5"),
    ("[camera]\ndepth_noise = 0.5\n" + PEAR, "[camera].depth_noise", "depth_noise (m) must be <= 0.01"),
    ("[camera_mount]\nheight = 0.05\n" + PEAR, "[camera_mount].height", "(m) must be >= 0.2, got 0.05"),
    ("[gripper]\nfinger_radius = -0.001\n" + PEAR, "[gripper].finger_radius", "(m) must be > 0, got -0.001"),
    ('[gripper]\nkind = "parallel-jaw"\nc = 0.005\n' + PEAR, "[gripper].c", "too small for fingers"),
    ("[gripper]\nsigma_max = 0.005\n" + PEAR, "[gripper].sigma_max", "must exceed the lower stroke limit"),
    ('[[objects]]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\nheight = 0.5\n', "[[objects]][1].height",
     "must be <= 0.07"),
    ('[[objects]]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\nmass = 0.0\n', "[[objects]][1].mass", "must be > 0"),
    ('[[objects]]\nshape = "pear"\npose = [2.0, 0.0, 0.0]\n', "[[objects]][1].pose", "is not on the table"),
    ("[disturbance]\ndisplacement = [0.1, 0.0, 0.0]\n" + PEAR, "[disturbance].displacement", "implausibly large"),
    ("[disturbance.vibration]\namplitude = 0.2\nfrequency = 5.0\n" + PEAR, "[disturbance.vibration].amplitude",
     "must be <= 0.05"),
    ("[disturbance.vibration]\nfrequency = 500.0\n" + PEAR, "[disturbance.vibration].frequency", "<= 100"),
    ("[disturbance.vibration]\namplitude = 0.001\n" + PEAR, "[disturbance.vibration]", "needs a frequency"),
    ("[job]\nclosing_speed = 0.0\n" + PEAR, "[job].closing_speed", "(m/s) must be > 0, got 0"),
    ("[job]\ntime_step = 0.1\n" + PEAR, "[job].time_step", "(s) must be <= 0.01, got 0.1"),
    ("[job]\nsolver_iterations = 0\n" + PEAR, "[job].solver_iterations", "must be >= 1, got 0"),
    ("[job]\nseed = -1\n" + PEAR, "[job].seed", "must be >= 0"),
    ("[expect]\nmax_sigma_error_mm = 0.0\n" + PEAR, "[expect].max_sigma_error_mm", "must be > 0"),
    ("[expect]\nmin_lift_ratio = 2.0\n" + PEAR, "[expect].min_lift_ratio", "must be <= 1.5, got 2"),
    ("[cell]\njoint_velocity_limits = 0.0\n" + PEAR, "[cell].joint_velocity_limits", "must be > 0"),
    ("[cell]\njoint_jerk_limits = [50, 50, 50]\n" + PEAR, "[cell].joint_jerk_limits", "7 numbers"),
    ("[cell]\njoint_acceleration_limits = 500.0\n" + PEAR, "[cell].joint_acceleration_limits", "must be <= 100"),
])
def test_out_of_range_values_name_the_key(tmp_path, text, key, what):
    msg = _error(tmp_path, text)
    assert msg.split(": ", 1)[1].startswith(key) and what in msg, msg


@pytest.mark.parametrize("text, what", [
    ("", "[[objects]] is required"),
    ('[objects]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\n', "write [[objects]]"),
    ('[[objects]]\npose = [0.55, 0.0, 0.0]\n', "[[objects]][1] needs exactly one of shape, contour or mesh"),
    ('[[objects]]\nshape = "pear"\nmesh = "duck"\npose = [0.55, 0.0, 0.0]\n', "(got shape, mesh)"),
    ('[[objects]]\nshape = "pear"\n', "[[objects]][1].pose is required"),
    ('[[objects]]\nshape = "kidney"\npose = [0.55, 0.0, 0.0]\n', "[[objects]][1].shape unknown shape 'kidney'"),
    ('[[objects]]\nmesh = "bunny"\npose = [0.55, 0.0, 0.0]\n', "[[objects]][1].mesh unknown mesh 'bunny'"),
    ('[[objects]]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\npick = false\n', "[[objects]][1].pick is false"),
    (PEAR + '[[objects]]\nshape = "square"\npose = [0.65, 0.1, 0.0]\n', "2 objects and none has pick = true"),
    (PEAR + 'pick = true\n[[objects]]\nshape = "square"\npose = [0.65, 0.1, 0.0]\npick = true\n',
     "[[objects]][1] and [[objects]][2] all have pick = true"),
    (PEAR + 'pick = true\n[[objects]]\nshape = "square"\npose = [0.58, 0.02, 0.0]\n',
     "[[objects]][2].pose: the object overlaps [[objects]][1]"),
    ("[camera]\ncenter = [0.5, 0.0]\nfx = 900.0\n" + PEAR, "[camera] mixes the default overhead camera (center)"),
    ("[camera]\nposition = [0.5, 0.0, 0.7]\nlook_at = [0.5, 0.0, 0.0]\n" + PEAR, "[camera].fx is required"),
    ("[camera]\nfx = 900.0\nlook_at = [0.5, 0.0, 0.0]\n" + PEAR, "[camera].position is required"),
    ("[camera]\nfx = 900.0\nposition = [0.5, 0.0, 0.7]\n" + PEAR, "[camera] needs exactly one of look_at"),
    ("[camera]\nfx = 900.0\nposition = [0.5, 0.0, 0.7]\nlook_at = [0.5, 0.0, 0.0]\n"
     "rotation = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]\n" + PEAR, "[camera] needs exactly one of look_at"),
    ("[camera]\nfx = 900.0\nposition = [0.5, 0.0, 0.7]\nlook_at = [0.5, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\n" + PEAR,
     "[camera].look_at: camera up vector is parallel"),
    ("[camera]\nfx = 900.0\nposition = [0.5, 0.0, 0.7]\nrotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nup = [0, 1, 0]\n"
     + PEAR, "[camera].up applies only with look_at"),
    ("[camera]\nfx = 900.0\nposition = [0.5, 0.0, 0.7]\nrotation = [[2, 0, 0], [0, 1, 0], [0, 0, 1]]\n" + PEAR,
     "[camera].rotation: rotation must be a proper rotation"),
    ("[camera]\nfx = -5.0\nposition = [0.5, 0.0, 0.7]\nlook_at = [0.5, 0.0, 0.0]\n" + PEAR,
     "[camera]: focal lengths must be positive"),
    ("[camera_mount]\nenabled = false\nheight = 1.0\n" + PEAR, "[camera_mount] has enabled = false: leave out height"),
    ("[gripper]\nc = 0.05\n" + PEAR, "[gripper].c applies only to kind = 'parallel-jaw'"),
])
def test_structure_errors_name_the_key(tmp_path, text, what):
    msg = _error(tmp_path, text)
    assert what in msg, msg


def test_missing_and_bad_contour_files_name_the_key(tmp_path):
    msg = _error(tmp_path, '[[objects]]\ncontour = "parts/nope.contour.json"\npose = [0.55, 0.0, 0.0]\n')
    assert "[[objects]][1].contour file not found: " in msg
    assert str((tmp_path / "parts" / "nope.contour.json").resolve()) in msg
    (tmp_path / "bad.contour.json").write_text('{"kind": "closed-bspline", "degree": 2, "control_points": [[0, 0]]}')
    msg = _error(tmp_path, '[[objects]]\ncontour = "bad.contour.json"\npose = [0.55, 0.0, 0.0]\n', "b.toml")
    assert "[[objects]][1].contour: bad contour file" in msg


def test_toml_syntax_error_names_the_file_and_line(tmp_path):
    msg = _error(tmp_path, "[scenario]\nname = \"x\"\n[table\nsize = [1, 1]\n")
    assert "not valid TOML" in msg and "line 3" in msg


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "absent.toml")


