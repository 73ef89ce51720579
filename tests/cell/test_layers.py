"""The package layering of cell/: cell.core (pure data) and cell.pipeline (the hardware-independent stages)
import neither PyBullet nor the URDF library (yourdfpy, lxml) — checked in a fresh interpreter, like the fake
cell's test in test_pipeline_fake.py; no module imports another module's private name; no import circle
between cell's modules at import time (module-level imports); only the Simulator facade calls PyBullet, and
nothing outside it handles a raw PyBullet client id (the cell's functions take the Simulator)."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CELL = ROOT / "cell"
HEAVY = ("pybullet", "pybullet_data", "pybullet_utils", "yourdfpy", "lxml")


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_core_and_pipeline_import_no_simulator_and_no_urdf_library():
    code = textwrap.dedent("""
        import importlib, json, pkgutil, sys
        import cell.core, cell.pipeline
        for pkg in (cell.core, cell.pipeline):
            for m in pkgutil.iter_modules(pkg.__path__):
                importlib.import_module(f"{pkg.__name__}.{m.name}")
        print(json.dumps({"loaded": sorted(m for m in sys.modules if m.startswith("cell.")),
                          "heavy": [m for m in %r if m in sys.modules]}))
    """ % (HEAVY,))
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["heavy"] == []
    assert {"cell.core.config", "cell.core.gripper_params", "cell.pipeline.run", "cell.pipeline.perception"} <= set(
        res["loaded"])
    assert not [m for m in res["loaded"] if m.startswith(("cell.sim", "cell.bench", "cell.experiments"))]


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            mod = node.module if node.level == 0 else "planner" if "planner" in path.parts else "cell"
            yield node, mod, [a.name for a in node.names]


def test_no_private_name_imported_across_modules():
    bad = []
    for f in list(CELL.rglob("*.py")) + list((ROOT / "planner").rglob("*.py")):
        for node, mod, names in _imports(f):
            if mod.split(".")[0] in ("cell", "planner"):
                bad += [f"{f.relative_to(ROOT)}:{node.lineno}: {mod}.{n}" for n in names if n.startswith("_")]
    assert not bad, bad


def test_no_import_circle_between_cell_modules():
    """Module-level imports only (function-level imports are deliberate late bindings)."""
    graph: dict[str, set[str]] = {}
    mods = {_module(f): f for f in CELL.rglob("*.py") if "share" not in f.parts}
    for m, f in mods.items():
        deps = set()
        for node in ast.parse(f.read_text()).body:
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.startswith("cell"):
                deps.add(node.module)
                deps |= {f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in mods}
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name.startswith("cell")}
        graph[m] = {d for d in deps if d in mods and d != m}
    # a package's __init__ re-exporting its own modules is not a circle through the package
    state: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        for d in graph.get(m, ()):
            if m.startswith(d + "."):      # a module importing its own package's __init__
                continue
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles


def test_core_and_pipeline_have_no_late_simulator_import_either():
    """Not even inside a function: cell.core and cell.pipeline never import the simulator layer or its libraries
    (TYPE_CHECKING-only imports are allowed; pybullet_data, the wheel's data folder, only gives a path)."""
    bad = []
    for pkg in ("core", "pipeline"):
        for f in (CELL / pkg).rglob("*.py"):
            tree = ast.parse(f.read_text())
            guarded = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                       and getattr(node.test, "id", "") == "TYPE_CHECKING" for n in ast.walk(node)}
            for node in ast.walk(tree):
                if id(node) in guarded:
                    continue
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                for n in names:
                    heavy = n.split(".")[0] in set(HEAVY) - {"pybullet_data"}
                    if heavy or n.startswith(("cell.sim", "cell.bench", "cell.experiments")):
                        bad.append(f"{f.relative_to(ROOT)}:{node.lineno}: {n}")
    assert not bad, bad


FACADE = {"cell/sim/simulator.py", "cell/sim/bullet.py"}


def _pybullet_names(tree: ast.AST) -> set[str]:
    """Names a module binds to the pybullet module: ``import pybullet [as x]``, ``x = import_pybullet()``."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.asname or a.name for a in node.names if a.name == "pybullet"}
        elif isinstance(node, ast.Assign) and isinstance(node.value, ast.Call):
            f = node.value.func
            if (f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)) == "import_pybullet":
                names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
    return names


def test_only_the_simulator_facade_calls_pybullet():
    """No module of cell/ but cell/sim/simulator.py (and the import helper cell/sim/bullet.py) calls a PyBullet
    function, imports from pybullet, or passes ``physicsClientId``: the Simulator owns every PyBullet call."""
    bad = []
    for path in sorted(CELL.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel in FACADE:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names = _pybullet_names(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module == "pybullet":
                bad.append(f"{rel}:{node.lineno} from pybullet import")
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id in names:
                bad.append(f"{rel}:{node.lineno} {f.value.id}.{f.attr}()")
            if any(k.arg == "physicsClientId" for k in node.keywords):
                bad.append(f"{rel}:{node.lineno} physicsClientId=")
    assert bad == [], bad


def test_the_pybullet_scan_sees_a_direct_call():
    tree = ast.parse("import pybullet as pb\nfrom cell.sim.bullet import import_pybullet\nq = import_pybullet()\n"
                     "pb.stepSimulation()\nq.getNumJoints(0, physicsClientId=1)\n")
    assert _pybullet_names(tree) == {"pb", "q"}


CLIENT_PARAMETERS = {"client", "client_id", "cid", "physicsClientId", "physics_client_id", "sim_or_client"}


def _raw_client_uses(tree: ast.AST) -> list[tuple[int, str]]:
    """Where a module handles a raw PyBullet client id: a parameter named like one, a ``.client`` attribute
    (the facade's id), or the retired wrappers ``as_simulator`` / ``Simulator.attach``."""
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            a = node.args
            bad += [(node.lineno, f"parameter {x.arg}") for x in a.posonlyargs + a.args + a.kwonlyargs
                    if x.arg in CLIENT_PARAMETERS]
        elif isinstance(node, ast.Attribute) and node.attr in ("client", "attach", "as_simulator"):
            bad.append((node.lineno, f".{node.attr}"))
        elif isinstance(node, ast.Name) and node.id == "as_simulator":
            bad.append((node.lineno, "as_simulator"))
        elif isinstance(node, ast.alias) and node.name == "as_simulator":
            bad.append((getattr(node, "lineno", 0), "import as_simulator"))
    return bad


def test_no_raw_client_id_outside_the_facade():
    """The cell's functions (and the scripts calling them) take a Simulator, never a PyBullet client id: outside
    the facade nothing names a client parameter or reads ``sim.client``, and the raw-id wrappers stay retired."""
    bad = []
    for path in sorted(list(CELL.rglob("*.py")) + list((ROOT / "scripts").rglob("*.py"))):
        rel = path.relative_to(ROOT).as_posix()
        if rel in FACADE:
            continue
        bad += [f"{rel}:{line} {what}" for line, what in _raw_client_uses(ast.parse(path.read_text(encoding="utf-8")))]
    assert bad == [], bad
    from cell.sim import simulator

    assert not hasattr(simulator, "as_simulator") and not hasattr(simulator.Simulator, "attach")


def test_the_raw_client_scan_sees_each_form():
    tree = ast.parse("from cell.sim.simulator import as_simulator\ndef f(sim, client): return g(sim.client)\n"
                     "def h(*, physicsClientId=0): return Simulator.attach(0)\nk = lambda cid: as_simulator(cid)\n")
    assert sorted(w for _, w in _raw_client_uses(tree)) == sorted(
        ["import as_simulator", "parameter client", ".client", "parameter physicsClientId", ".attach", "parameter cid",
         "as_simulator"])


def test_a_raw_client_id_is_refused_at_the_entry_points():
    """A PyBullet client id where a Simulator belongs fails at once with a one-line TypeError naming the function."""
    from cell.core.camera import default_overhead_camera
    from cell.core.gripper_params import GripperParams
    from cell.sim.objects import object_pose, spawn_mesh, spawn_prism
    from cell.sim.render import render
    from cell.sim.robot import Robot, joint_maps, load_gripper
    from planner.shapes import pear

    calls = {"spawn_prism": lambda: spawn_prism(0, pear(), 0.03), "spawn_mesh": lambda: spawn_mesh(0, "duck"),
             "object_pose": lambda: object_pose(0, 0), "render": lambda: render(0, default_overhead_camera(0.0)),
             "joint_maps": lambda: joint_maps(0, 0), "load_gripper": lambda: load_gripper(0, GripperParams()),
             "Robot": lambda: Robot(0)}
    for name, call in calls.items():
        with pytest.raises(TypeError, match=rf"^{name} needs a cell\.sim\.simulator\.Simulator, got int "
                                            r"\(a raw PyBullet client id\? pass the Simulator\)$"):
            call()
