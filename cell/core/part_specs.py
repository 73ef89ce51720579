"""Part specs: the grammar of the cell's mesh objects (``SOURCE[?scale=..&density=..]``: a library name of
pybullet_data, ``duck``, ``random_urdfs/NNN``, or an .obj / .stl / .urdf file), checked by form and cheaply
(the file exists), without reading the mesh: cell.sim.parts loads it."""
from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any

__all__ = ["PartError", "LIBRARY", "MESH_SUFFIXES", "RANDOM_SCALE", "parse_spec", "part_spec", "is_part_spec",
           "check_spec", "library_names", "library_path", "pybullet_data_dir", "RANDOM_PART"]

MESH_SUFFIXES = (".obj", ".stl", ".urdf")


class PartError(ValueError):
    """A part that cannot be made (message: one line naming the file and the problem)."""


# ------------------------------------------------------------------------------------------ the library
def pybullet_data_dir() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


_S45 = math.sin(math.pi / 4)
#: name -> file in pybullet_data, scale (file units -> m; URDFs: on top of their own mesh scale), intended
#: orientation (x, y, z, w quaternion applied to the file frame before the nearest stable pose is taken;
#: None = the most probable stable pose, "flat" = the lowest-profile one) and a short description
LIBRARY: dict[str, dict[str, Any]] = {
    "teddy": {"file": "teddy2_VHACD_CHs.obj", "scale": 0.1, "orient": None,
              "about": "teddy bear in its most probable stable pose (its 15 V-HACD hulls)"},
    "mug": {"file": "objects/mug_col.obj", "scale": 0.6, "orient": (0.0, 0.0, 0.0, 1.0),
            "about": "mug standing on its base, handle at mid-height, 60 mm tall"},
    "lego": {"file": "lego/lego.urdf", "scale": 1.5, "orient": None, "about": "a lego brick (URDF box)"},
    "domino": {"file": "domino/domino.urdf", "scale": 1.5, "orient": None, "about": "a domino lying flat (URDF box)"},
}
RANDOM_PART = re.compile(r"random_urdfs/(\d{3})")
#: the random URDFs' scale on top of their own (0.015): 70-120 mm parts, laid in their flattest stable pose
RANDOM_SCALE = 0.8


def library_names() -> list[str]:
    """The library's names for messages (``duck`` is cell.sim.objects' own mesh entry)."""
    return ["duck", *LIBRARY, "random_urdfs/NNN"]


def library_path(name: str) -> tuple[Path, float, Any]:
    """(file, scale, orientation) of a library name (PartError if unknown)."""
    if name in LIBRARY:
        e = LIBRARY[name]
        return pybullet_data_dir() / e["file"], float(e["scale"]), e["orient"]
    m = RANDOM_PART.fullmatch(name)
    if m:
        path = pybullet_data_dir() / "random_urdfs" / m.group(1) / f"{m.group(1)}.urdf"
        if not path.is_file():
            raise PartError(f"unknown library part {name!r}: {path} does not exist")
        return path, RANDOM_SCALE, "flat"
    raise PartError(f"unknown part {name!r} (library: {', '.join(library_names())}; or an .obj, .stl or "
                    f".urdf file)")


# ------------------------------------------------------------------------------------------ specs
def parse_spec(spec: str) -> tuple[str, dict[str, float]]:
    """(source, params) of a part spec ``SOURCE[?key=value&...]``; keys: scale, density (PartError if bad)."""
    spec = str(spec)
    src, _, q = spec.partition("?")
    params: dict[str, float] = {}
    if q:
        for item in q.split("&"):
            k, eq, v = item.partition("=")
            if not eq or k not in ("scale", "density"):
                raise PartError(f"part spec {spec!r}: parameter {item!r} is not scale=NUMBER or density=NUMBER")
            try:
                x = float(v)
            except ValueError:
                raise PartError(f"part spec {spec!r}: {k} must be a number, got {v!r}") from None
            if not (math.isfinite(x) and x > 0):
                raise PartError(f"part spec {spec!r}: {k} must be a positive number, got {v}")
            params[k] = x
    return src, params


def part_spec(source: str | os.PathLike, scale: float | None = None, density: float | None = None) -> str:
    """The spec string of a part file or library name with an optional scale (file units -> m) and density
    (kg/m^3)."""
    src, params = parse_spec(str(source))
    if scale is not None:
        params["scale"] = float(scale)
    if density is not None:
        params["density"] = float(density)
    for k, v in params.items():
        if not (math.isfinite(v) and v > 0):
            raise PartError(f"{k} must be a positive number, got {v:g}")
    q = "&".join(f"{k}={params[k]:.12g}" for k in ("scale", "density") if k in params)
    return f"{src}?{q}" if q else src


def is_part_spec(spec) -> bool:
    """Whether ``spec`` names a part of this module (library name or a mesh / URDF file path), by its form
    only (the file need not exist)."""
    if not isinstance(spec, (str, os.PathLike)):
        return False
    src = str(spec).partition("?")[0]
    return src in LIBRARY or src == "duck" or bool(RANDOM_PART.fullmatch(src)) or src.lower().endswith(MESH_SUFFIXES)


def check_spec(spec: str) -> str:
    """Validate a part spec cheaply (parameters, the file exists and has a known suffix) and return it in
    canonical form (an absolute file path, parameters in a fixed order); PartError (one line) if not. The
    mesh itself is read by :func:`load_part`."""
    src, params = parse_spec(spec)
    if src == "duck" or src in LIBRARY or RANDOM_PART.fullmatch(src):
        if src != "duck":
            library_path(src)
        elif "scale" in params:
            raise PartError("the duck has a fixed scale (0.05); give no scale for it")
        return part_spec(src, params.get("scale"), params.get("density"))
    path = Path(src).expanduser()
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise PartError(f"{src}: not a part file (known suffixes: {', '.join(MESH_SUFFIXES)})")
    if not path.is_file():
        raise PartError(f"part file not found: {src}")
    return part_spec(str(path.resolve()), params.get("scale"), params.get("density"))


