"""Parts from files (cell.sim.parts): OBJ / STL / URDF import, the pybullet_data library, mass from the mesh, the
convex-piece cache, the stable resting pose, bad parts, and run_cell.py's part options and output checks."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from cell.core.config import ConfigError, PickConfig
from cell.core.meshes import MESHES
from cell.sim import parts
from cell.sim.objects import object_pose, spawn_mesh
from cell.sim.parts import PartError, check_spec, load_part, part_spec
from cell.sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[2]
BRACKET = ROOT / "data" / "meshes" / "bracket.stl"
BRACKET_URDF = ROOT / "data" / "meshes" / "bracket.urdf"
RUN_CELL = ROOT / "scripts" / "run_cell.py"
BRACKET_VOLUME = 84270e-9          # m^3: the extruded tapered L (area x 22 mm), trimesh on the STL


@pytest.fixture
def mesh_dir(tmp_path, monkeypatch):
    d = tmp_path / "meshes"
    monkeypatch.setenv("CELL_MESH_DIR", str(d))
    return d


@pytest.fixture
def sim():
    """A Simulator (dt 1/240 s, 50 solver iterations, g = -9.81) with a plane at z = 0 (friction 0.4)."""
    with Simulator() as s:
        plane = s.multi_body(0, s.collision_shape(s.GEOM_PLANE))
        s.change_dynamics(plane, -1, lateralFriction=0.4, collisionMargin=1e-4)
        yield s


def _box_stl(path: Path, size_mm=(20.0, 30.0, 10.0), open_face: bool = False) -> Path:
    import trimesh

    m = trimesh.creation.box(extents=size_mm)
    if open_face:
        keep = np.ones(len(m.faces), bool)
        keep[np.argsort(m.triangles_center[:, 2])[-2:]] = False     # the top face's two triangles
        m = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    m.export(str(path))
    return path


# ------------------------------------------------------------------------------------------ specs
def test_specs_and_the_library():
    assert "teddy" in MESHES and "random_urdfs/123" in MESHES and "duck" in MESHES and "x.STL" in MESHES
    assert "pear" not in MESHES and "random_urdfs/12" not in MESHES and "teapot" not in MESHES
    assert part_spec("a.stl", 0.001, 1200) == "a.stl?scale=0.001&density=1200"
    assert parts.parse_spec("a.stl?density=5&scale=2") == ("a.stl", {"density": 5.0, "scale": 2.0})
    for bad in ("a.stl?scale=-1", "a.stl?scale=x", "a.stl?units=mm"):
        with pytest.raises(PartError):
            parts.parse_spec(bad)
    with pytest.raises(PartError, match="not found"):
        check_spec("/nonexistent/part.stl")
    with pytest.raises(PartError, match="unknown part"):
        parts.library_path("kettle")
    # a config takes a part spec, rejects a missing file at once (one line)
    with pytest.raises(ConfigError, match="part file not found"):
        PickConfig(object="missing_part.obj")
    assert PickConfig(object=f"{BRACKET}?scale=0.001").is_mesh_part


# ------------------------------------------------------------------------------------------ mass, cache
def test_mass_is_density_times_volume(tmp_path, mesh_dir):
    stl = _box_stl(tmp_path / "box_mm.stl")
    part = load_part(part_spec(stl, scale=0.001, density=1000.0))
    assert part.watertight and part.method == "convex bodies" and len(part.pieces) == 1
    assert part.volume == pytest.approx(20e-3 * 30e-3 * 10e-3, rel=1e-9)
    m, com, I = part.mass_properties(mass=0.5)          # the density wins over a given mass
    assert m == pytest.approx(1000.0 * 6e-6, rel=1e-9)
    # box inertia m (b^2 + c^2) / 12 about its centre, in the rest frame (it lies on its 20 x 30 face)
    a, b, c = 0.020, 0.030, 0.010
    dims = np.sort(np.diag(I))
    want = np.sort([m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12])
    np.testing.assert_allclose(dims, want, rtol=1e-6)
    assert part.height == pytest.approx(0.010, abs=1e-9)              # resting flat: the stable pose
    np.testing.assert_allclose(com, [0.0, 0.0, 0.005], atol=1e-9)      # rest frame: COM over the origin
    # without a density the configured mass is used
    plain = load_part(part_spec(stl, scale=0.001))
    assert plain.mass_properties(0.2)[0] == pytest.approx(0.2)


def test_concave_part_is_decomposed_and_cached(mesh_dir):
    spec = part_spec(BRACKET, scale=0.001)
    first = load_part(spec)
    assert not first.cache_hit and first.watertight
    assert first.method in ("coacd", "vhacd") and len(first.pieces) >= 2       # concave: not one hull
    assert first.volume == pytest.approx(BRACKET_VOLUME, rel=1e-3)            # mass properties from the mesh
    from scipy.spatial import ConvexHull
    hull_sum = sum(ConvexHull(V).volume for V in first.pieces)
    assert hull_sum < 1.06 * BRACKET_VOLUME          # the pieces follow the L (its one hull is ~18 % larger)
    np.testing.assert_allclose(first.size, [0.0801, 0.0661, 0.022], atol=1.5e-3)
    obj, meta = mesh_dir / f"part_{first.key}.obj", mesh_dir / f"part_{first.key}.json"
    assert obj.is_file() and meta.is_file()
    assert obj.read_text().count("\no part") == len(first.pieces)          # one group per convex piece
    stamp = (obj.stat().st_mtime_ns, meta.stat().st_mtime_ns)
    again = load_part(spec)
    assert again.cache_hit and again.key == first.key
    assert (obj.stat().st_mtime_ns, meta.stat().st_mtime_ns) == stamp      # read, not rewritten
    assert len(again.pieces) == len(first.pieces)
    np.testing.assert_allclose(np.vstack(again.pieces), np.vstack(first.pieces), atol=1e-8)
    # another scale is another part (another cache key)
    assert load_part(part_spec(BRACKET, scale=0.0009)).key != first.key


def test_urdf_part_matches_its_mesh(mesh_dir):
    u = load_part(str(BRACKET_URDF))           # the URDF's own mesh scale turns millimetres into metres
    s = load_part(part_spec(BRACKET, scale=0.001))
    assert u.volume == pytest.approx(s.volume, rel=1e-9)
    np.testing.assert_allclose(u.size, s.size, atol=1e-6)


# ------------------------------------------------------------------------------------------ resting
@pytest.mark.parametrize("spec", [f"{BRACKET}?scale=0.001", "random_urdfs/001", "mug"])
def test_part_rests_in_its_stable_pose(sim, mesh_dir, spec):
    load_part(spec)
    body = spawn_mesh(sim, spec, (0.1, -0.05, 0.7), table_z=0.0, mass=0.1, friction=1.0)
    sim.step(360)
    v, w = sim.body_velocity(body)
    assert np.linalg.norm(v) < 2e-3 and np.linalg.norm(w) < 2e-2
    x, y, th, z = object_pose(sim, body)
    assert math.hypot(x - 0.1, y + 0.05) < 1e-3 and abs(th - 0.7) < math.radians(1.0)
    pos, orn = sim.body_pose(body)
    info = sim.dynamics_info(body, -1)
    _, lorn = p.multiplyTransforms(pos, orn, *p.invertTransform(info[3], info[4]))
    R = np.array(p.getMatrixFromQuaternion(lorn)).reshape(3, 3)
    assert math.degrees(math.acos(min(1.0, R[2, 2]))) < 1.0      # still in the computed stable pose
    assert abs(z) < 5e-4                                           # its lowest point on the table
    # the inertial frame PyBullet reports as the body's orientation is near the rest frame (tilt reports)
    Ri = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
    assert Ri[2, 2] > math.cos(math.radians(30))


# ------------------------------------------------------------------------------------------ bad parts
def test_bad_parts_are_one_line_errors_or_stated_repairs(tmp_path, mesh_dir, caplog):
    with pytest.raises(PartError, match=r"across after scale 1 .*scale 0\.001 for a file in millimetres"):
        load_part(str(BRACKET))                                     # millimetres without a scale: 80 m
    flat = tmp_path / "sheet.stl"
    import trimesh
    trimesh.Trimesh([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0]], [[0, 1, 2]]).export(str(flat))
    with pytest.raises(PartError, match="flat"):
        load_part(str(flat))
    open_box = _box_stl(tmp_path / "open_box.stl", open_face=True)
    with caplog.at_level("WARNING", logger="cell.sim.parts"):
        part = load_part(part_spec(open_box, scale=0.001))
    assert part.repairs and "not watertight" in part.repairs[0]
    assert any("not watertight" in r.getMessage() for r in caplog.records)
    assert part.volume == pytest.approx(6e-6, rel=0.02)


# ------------------------------------------------------------------------------------------ run_cell.py
def _run_cell(*args, env_dir: Path, timeout=240):
    env = dict(os.environ, CELL_MESH_DIR=str(env_dir), PYTHONDONTWRITEBYTECODE="1")
    return subprocess.run([sys.executable, str(RUN_CELL), *args], capture_output=True, text=True, timeout=timeout,
                          env=env, cwd=str(ROOT))


def _clear_outcome(r):
    assert "Traceback" not in r.stderr + r.stdout
    assert r.returncode in (0, 1, 2) and r.stdout.startswith("outcome: ")
    if r.returncode == 2:
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("error: ")
    else:
        assert r.stderr == ""


def test_run_cell_teddy_reports_its_outline_height(tmp_path):
    out = tmp_path / "teddy.json"
    r = _run_cell("--object", "teddy", "--json", str(out), env_dir=tmp_path / "m")
    _clear_outcome(r)
    d = json.loads(out.read_text())
    per = d["perception"]
    assert per["mode"] == "slab"
    assert per["outline_height"] == pytest.approx(round(0.3 * per["height"], 4), abs=1e-12)   # 30 %, 0.1 mm steps
    assert d["motion"]["z_grasp"] == pytest.approx(per["outline_height"])


@pytest.mark.parametrize("kind", ["obj", "urdf"])
def test_run_cell_user_files_end_with_a_clear_outcome(tmp_path, kind):
    if kind == "obj":
        import trimesh
        m = trimesh.load(str(BRACKET))
        m.apply_scale(0.001)
        path = tmp_path / "bracket_m.obj"
        m.export(str(path))                              # an OBJ in metres: the default scale 1
        args = ["--object", str(path), "--object-density", "1000"]
    else:
        args = ["--object", str(BRACKET_URDF)]
    r = _run_cell(*args, "--pose", "0.55", "0.0", "40", "--json", str(tmp_path / "r.json"), env_dir=tmp_path / "m")
    _clear_outcome(r)
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["config"]["object_pose"][2] == pytest.approx(math.radians(40))      # --pose takes degrees


_BAD_RUNS = [
    (["--record", "{tmp}/missing/run.npz"], "does not exist"),
    (["--images", str(RUN_CELL)], "is a file, not a folder"),
    (["--images", str(RUN_CELL / "sub")], "is a file, not a folder"),
    (["--object", "{tmp}/nope.stl"], "part file not found"),
    (["--object", str(BRACKET)], "scale 0.001 for a file in millimetres"),
    (["--object", "pear", "--object-scale", "2"], "apply to mesh parts"),
    (["--object", "teddy", "--object-scale", "-1"], "positive"),
]


@pytest.mark.parametrize("args,msg", _BAD_RUNS, ids=[f"{a[0]}-{i}" for i, (a, _) in enumerate(_BAD_RUNS)])
def test_run_cell_bad_input_ends_at_once(tmp_path, args, msg):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = _run_cell(*args, env_dir=tmp_path / "m", timeout=60)
    assert r.returncode == 2, (args, r.stdout, r.stderr)
    assert r.stdout == "" and r.stderr.count("\n") == 1 and r.stderr.startswith("error: "), (args, r.stderr)
    assert msg in r.stderr, (args, r.stderr)


def test_run_cell_says_the_target_advice_once():
    import importlib.util

    spec = importlib.util.spec_from_file_location("run_cell_script", RUN_CELL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    adv = "inside the cage: reduce the margin or the finger radius"
    reason = f"no usable caging target: grasp 0: no target of grasp 0 {adv}; grasp 2: no target of grasp 2 {adv}"
    out = mod._reason(reason)
    assert "reduce the margin" not in out and out.count("--finger-radius") == 1
    assert "--finger-radius" in {a for act in mod._parser()._actions for a in act.option_strings}
    h = mod._parser().format_help()
    assert "THETA_DEG" in h and "DTHETA_DEG" in h and "metres" in h


# ------------------------------------------------------------------------------------------ scenarios
def test_scenario_objects_from_files(mesh_dir):
    from cell.bench.scenario import ScenarioError, parse_scenario

    base = ROOT / "data" / "meshes"
    s = parse_scenario({"objects": [{"urdf": "bracket.urdf", "density": 1200.0, "pose": [0.55, 0.0, 30.0]}]},
                       base_dir=base)
    assert s.config.object == f"{BRACKET_URDF}?density=1200" and s.config.is_mesh_part
    assert s.config.object_pose[2] == pytest.approx(math.radians(30.0))
    s = parse_scenario({"objects": [{"mesh": "bracket.stl", "scale": 0.001, "pose": [0.55, 0.0, 0.0]}]},
                       base_dir=base)
    assert s.config.object == f"{BRACKET}?scale=0.001" and s.object_names == ("bracket",)
    assert parse_scenario({"objects": [{"mesh": "teddy", "pose": [0.55, 0.0, 0.0]}]}).config.object == "teddy"
    bad = [({"shape": "pear", "scale": 2.0}, "[[objects]][1].scale applies only to a mesh or urdf part"),
           ({"mesh": "nope.stl"}, "[[objects]][1].mesh file not found"),
           ({"mesh": "bracket.stl"}, "[[objects]][1].mesh: "),                 # millimetres without scale
           ({"mesh": "bracket.urdf"}, "give it as urdf"),
           ({"urdf": "bracket.stl"}, "must be a .urdf file"),
           ({"mesh": "bracket.stl", "scale": -1.0}, "[[objects]][1].scale must be > 0")]
    for entry, msg in bad:
        with pytest.raises(ScenarioError, match=None) as ei:
            parse_scenario({"objects": [{**entry, "pose": [0.55, 0.0, 0.0]}]}, base_dir=base)
        assert msg in str(ei.value) and "\n" not in str(ei.value), (entry, str(ei.value))
