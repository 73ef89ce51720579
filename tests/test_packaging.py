"""Packaging: the wheel holds every package, the entry points and the shipped files (data/, configs/, scenarios/
under cell/share/); each entry point's --help works from another working directory, both from the wheel's
files (as an installed user runs them) and from the checkout; cell.core.resources finds the shipped files in both
layouts; scripts/ are thin wrappers without sys.path edits.

The wheel is built once per module (``pip wheel --no-deps``, about 15 s) from a copy of the checkout, so that
no build/ or egg-info lands in the shared working tree.
"""
from __future__ import annotations

import configparser
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: entry point -> (module, function, the script it replaces)
ENTRY_POINTS = {
    "planner": ("planner.cli", "main", None),
    "cell-pick": ("cell.cli.run_cell", "console_main", "run_cell.py"),
    "cell-experiment": ("cell.cli.tolerance_experiment", "main", "tolerance_experiment.py"),
    "cell-compare": ("cell.cli.compare_runs", "main", "compare_runs.py"),
    "cell-replay": ("cell.cli.replay_run", "main", "replay_run.py"),
    "cell-plot-run": ("cell.cli.plot_run", "main", "plot_run.py"),
    "cell-build-urdf": ("cell.cli.build_urdf", "main", "build_urdf.py"),
    "cell-export-rerun": ("cell.cli.export_rerun", "main", "export_rerun.py"),
    "cell-mesh-to-contour": ("cell.cli.mesh_to_contour", "main", "mesh_to_contour.py"),
}
#: the module each entry point runs as with ``python -m``
CLI_MODULES = {ep: mod
                for ep, (mod, _, _) in ENTRY_POINTS.items()}
SHIPPED = ("data", "configs", "scenarios")
_SKIP = ("__pycache__", ".pytest_cache", ".git", ".venv", "out", "build", "*.egg-info", "*.pyc", "dist")


def _shipped_files() -> list[str]:
    """Every file of data/, configs/, scenarios/ in the checkout (paths relative to the root)."""
    return sorted(str(p.relative_to(ROOT)) for f in SHIPPED for p in (ROOT / f).rglob("*")
                  if p.is_file() and "__pycache__" not in p.parts)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*_SKIP), symlinks=True)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q", "-w", str(tmp / "dist")],
                       capture_output=True, text=True, timeout=300, cwd=tmp)
    assert r.returncode == 0, r.stdout + r.stderr
    (whl,) = (tmp / "dist").glob("caging_pick_cell-*.whl")
    return whl


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """The wheel's files unpacked as site-packages would hold them (put first on PYTHONPATH: they shadow the
    checkout's editable install)."""
    site = tmp_path_factory.mktemp("site")
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    return site


def _run_installed(site: Path, code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=cwd, env=env)


# ------------------------------------------------------------------------------------------------- the wheel
def test_wheel_has_the_entry_points(wheel):
    with zipfile.ZipFile(wheel) as z:
        (ep_file,) = [n for n in z.namelist() if n.endswith(".dist-info/entry_points.txt")]
        cp = configparser.ConfigParser()
        cp.optionxform = str
        cp.read_string(z.read(ep_file).decode())
    assert dict(cp["console_scripts"]) == {ep: f"{mod}:{fn}" for ep, (mod, fn, _) in ENTRY_POINTS.items()}


def test_wheel_has_every_package_and_module(wheel):
    """The package list in pyproject.toml is explicit (for the data packages): every package and module of the
    checkout must be in it, and nothing else at the top level."""
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    expected = {str(p.relative_to(ROOT)) for pkg in ("cell", "planner") for p in (ROOT / pkg).rglob("*.py")
                if "__pycache__" not in p.parts and (p.parent / "__init__.py").is_file()}
    assert expected <= names, sorted(expected - names)
    assert {"cell/cli/__init__.py", "cell/core/resources.py", "planner/cli.py"} <= names
    assert {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")} == {"cell", "planner"}


def test_wheel_ships_the_data_files(wheel):
    shipped = _shipped_files()
    assert len(shipped) > 50 and "data/contours/pear.contour.json" in shipped
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for rel in ("data/contours/pear.contour.json", "data/grippers/equilateral.gripper.json", "configs/quick.toml",
                    "scenarios/pear_centred.toml"):
            assert z.read(f"cell/share/{rel}") == (ROOT / rel).read_bytes()
    missing = [rel for rel in shipped if f"cell/share/{rel}" not in names]
    assert not missing, missing
    for must in ("data/corpus/MANIFEST.json", "data/meshes/bracket.stl", "configs/quick.toml",
                 "scenarios/user_mesh_bracket.toml", "scenarios/parts/pear_x2.contour.json"):
        assert f"cell/share/{must}" in names


# ------------------------------------------------------------------------------------ --help, another folder
def test_entry_points_help_from_the_installed_wheel(installed, tmp_path):
    """Each console script as pip's wrapper runs it (import the function, sys.argv[0] the command's name), from
    the wheel's files, in an empty working directory: exit 0, the usage names the command, stderr quiet."""
    for ep, (mod, fn, _) in ENTRY_POINTS.items():
        code = (f"import sys\nfrom {mod} import {fn}\nimport {mod} as m\n"
                f"assert m.__file__.startswith({str(installed)!r}), m.__file__\n"
                f"sys.argv = [{ep!r}, '--help']\nsys.exit({fn}())")
        r = _run_installed(installed, code, tmp_path)
        assert r.returncode == 0, (ep, r.stdout, r.stderr)
        assert r.stdout.startswith(f"usage: {ep} "), (ep, r.stdout[:200])
        assert r.stderr == "", (ep, r.stderr)
    assert list(tmp_path.iterdir()) == []          # --help writes nothing


@pytest.mark.parametrize("ep", sorted(ENTRY_POINTS))
def test_entry_point_help_from_the_checkout_in_another_folder(ep, tmp_path, monkeypatch, capsys):
    """The module's main (what ``python -m`` and scripts/ run) from another working directory."""
    import importlib

    monkeypatch.chdir(tmp_path)
    mod = importlib.import_module(CLI_MODULES[ep])
    with pytest.raises(SystemExit) as exc:
        mod.main(["--help"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("usage: ")


def test_python_m_runs_each_command(tmp_path):
    """``python -m cell.cli.<module> --help`` (and ``python -m planner``) from another folder: exit 0."""
    for ep, mod in CLI_MODULES.items():
        m = "planner" if ep == "planner" else mod
        r = subprocess.run([sys.executable, "-m", m, "--help"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert r.returncode == 0 and r.stdout.startswith("usage: "), (m, r.stdout[:200], r.stderr)


def test_planner_usage_names_the_entry_point():
    from planner.cli import build_parser

    assert build_parser().format_usage().startswith("usage: planner ")


# -------------------------------------------------------------------------------------------------- scripts
def test_scripts_are_thin_wrappers():
    for ep, (_mod, _fn, script) in ENTRY_POINTS.items():
        if script is None:
            continue
        text = (ROOT / "scripts" / script).read_text()
        code = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith(("#", '"""'))]
        assert len(code) == 3, (script, code)
        assert code[0].startswith(f"from {CLI_MODULES[ep]} import ") and code[1] == 'if __name__ == "__main__":'
    for p in (ROOT / "scripts").glob("*.py"):
        assert "sys.path" not in p.read_text(), f"{p.name} edits sys.path"


# ------------------------------------------------------------------------------------------- cell.core.resources
def test_resources_in_the_checkout(tmp_path, monkeypatch):
    from cell.core import resources

    assert resources.checkout_root() == ROOT and resources.root() == ROOT
    assert resources.path("data/contours/pear.contour.json") == ROOT / "data" / "contours" / "pear.contour.json"
    with pytest.raises(resources.ResourceError):
        resources.path("data/no_such.json")
    monkeypatch.chdir(tmp_path)
    assert resources.resolve("configs/quick.toml") == str(ROOT / "configs" / "quick.toml")
    assert resources.resolve("scenarios/pear_centred.toml") == str(ROOT / "scenarios" / "pear_centred.toml")
    for arg in ("pear", "teddy", "random_urdfs/000", "configs/nope.toml", "/abs/configs/quick.toml", ""):
        assert resources.resolve(arg) == arg
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "quick.toml").write_text("")
    assert resources.resolve("configs/quick.toml") == "configs/quick.toml"     # a file here wins


def test_resources_of_the_installed_wheel(installed, tmp_path):
    """From the wheel's files (no checkout): the shipped files are found under cell/share from any folder, a
    config and a scenario load by their repository paths (the scenario's ../data/meshes part too), and
    ``python -m cell.core.resources --copy`` copies them out."""
    share = installed / "cell" / "share"
    code = f"""
from pathlib import Path
from cell.core import resources
assert resources.checkout_root() is None
assert resources.root() == Path({str(share)!r}), resources.root()
assert resources.resolve("configs/quick.toml") == {str(share / "configs" / "quick.toml")!r}
from planner.io import load_contour, load_gripper
load_contour(resources.path("data/contours/pear.contour.json"))
load_gripper(resources.path("data/grippers/equilateral.gripper.json"))
from cell.experiments import load_experiment
assert load_experiment(resources.resolve("configs/quick.toml")).name == "quick"
from cell.bench.scenario import load_scenario
s = load_scenario(resources.resolve("scenarios/user_mesh_bracket.toml"))
assert {str(share / "data" / "meshes" / "bracket.stl")!r} in s.config.object, s.config.object
print("ok")
"""
    r = _run_installed(installed, code, tmp_path)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout + r.stderr
    run_m = "import sys, runpy; sys.argv = ['x', *{!r}]; runpy.run_module('cell.core.resources', run_name='__main__')"
    r = _run_installed(installed, run_m.format(["data/contours/pear.contour.json"]), tmp_path)
    assert r.returncode == 0 and r.stdout == f"{share / 'data' / 'contours' / 'pear.contour.json'}\n", r.stdout + r.stderr
    r = _run_installed(installed, run_m.format(["--copy", "files"]), tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "files" / "configs" / "quick.toml").read_bytes() == (ROOT / "configs" / "quick.toml").read_bytes()
    assert (tmp_path / "files" / "data" / "meshes" / "bracket.stl").is_file()
