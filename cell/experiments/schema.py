"""The experiment TOML file: :class:`Experiment`, :func:`load_experiment`, :func:`parse_experiment`
(one-line errors naming the file and the key).
"""
from __future__ import annotations

import itertools
import logging
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cell.core.config import GRIPPER_TABLE, Vibration
from cell.core.file_keys import VIBRATION_KEYS, VIBRATION_TABLE, build, read_keys
from cell.core.schema import (
    ConfigError,
    Table,
    choice,
    error,
    flag,
    integer,
    item_path,
    number,
    repath,
    rules_of,
    strings,
    text,
    vector,
)
from cell.core.util import first_line
from cell.experiments.spec import STRATEGIES, ExperimentError, TrialSpec

log = logging.getLogger(__name__)

__all__ = [
    "Experiment", "load_experiment", "parse_experiment",
]

# =========================================================================================== the schema
#: PickConfig fields an experiment sets itself (not allowed in [pick])
_PICK_RESERVED = {"object", "gripper", "seed", "displacement", "vibration", "depth_noise", "finger_friction",
                  "sigma_max", "c", "images_dir", "gui"}
_TOP = Table({"name": text(), "description": text(), "grid": None, "displacement": None, "strategy": None,
              "pick": None, "run": None, "summary": None})
_GRID = Table(dict.fromkeys(("objects", "grippers", "strategies", "seeds", "finger_friction", "depth_noise",
                             "vibration", "calibration_error")))
_MODE_KEYS = {"grid": ("magnitudes", "directions", "direction_offset_deg"),
              "random": ("samples", "min_magnitude", "max_magnitude", "rotation", "sample_seed"),
              "list": ("displacements",)}
_DISPLACEMENT = Table({"mode": choice("grid", "random", "list"), "unit": choice("tolerance", "m"),
                       "magnitudes": None, "directions": None, "direction_offset_deg": number(unit="deg"),
                       "displacements": None, "samples": integer(1, 100000), "min_magnitude": None,
                       "max_magnitude": None, "rotation": flag(), "sample_seed": integer(0, 2 ** 32 - 1)})
_STRATEGY = Table({"direct_opening": number(gt=0.0, hi=0.02, unit="m"), "naive_margin": number(0.0, 0.05, unit="m")})
_RUN = Table({"workers": integer(0, 256, optional=True), "trial_timeout": number(0.0, 86400.0, unit="s")})
_SUMMARY = Table({"bins": None})
_SEED = integer(0, 2 ** 32 - 1)
_TRIPLE = vector(3, "[x, y, theta]")


@dataclass(frozen=True)
class Experiment:
    """An expanded experiment: its name, the trials (deduplicated, in run order), the displacement unit,
    the summary's bin edges, default workers and the per-trial timeout (s, None = none), and the source."""

    name: str
    description: str
    trials: tuple[TrialSpec, ...]
    unit: str
    bins: tuple[float, ...]
    workers: int | None
    trial_timeout: float | None
    source: str = ""


def _entries(v, path: str, allow_scalar: bool = True) -> list:
    """A non-empty list (``allow_scalar``: or one value, as a list of one)."""
    if isinstance(v, list):
        if not v:
            raise error(path, "must not be empty")
        return v
    if allow_scalar:
        return [v]
    raise error(path, f"must be a list, got {v!r}")


def load_experiment(path: str | os.PathLike) -> Experiment:
    """Read and validate an experiment TOML file (ExperimentError with one line naming the key)."""
    path = Path(path)
    where = f"{path}: "
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ExperimentError(f"{path}: no such file") from None
    except OSError as exc:
        raise ExperimentError(f"{path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentError(f"{path}: not valid TOML ({first_line(exc, empty='')})") from None
    return parse_experiment(data, where=where, base_dir=path.parent, source=str(path))


def parse_experiment(data: Mapping, *, where: str = "", base_dir: str | os.PathLike | None = None,
                     source: str = "") -> Experiment:
    """Validate an experiment given as the TOML's dict (see configs/quick.toml and docs/experiments.md for the
    schema; ExperimentError: one line, the file and the key)."""
    try:
        return _parse(data, base_dir, source)
    except ConfigError as exc:
        raise ExperimentError(f"{where}{exc}") from None


def _parse(data: Mapping, base_dir, source: str) -> Experiment:
    from cell.core.config import PickConfig

    top = _TOP.read(data, "")
    sections = {k: (data[k] if k in data else {}) for k in ("grid", "displacement", "strategy", "pick", "run",
                                                             "summary")}
    for k, table in (("grid", _GRID), ("displacement", _DISPLACEMENT), ("strategy", _STRATEGY), ("run", _RUN),
                     ("summary", _SUMMARY)):
        table.check_keys(sections[k], f"[{k}]")
    name = top.get("name", Path(source).stem if source else "experiment")
    if not name:
        raise error("name", "must be a non-empty string")
    desc = top.get("description", "")
    grid, disp = sections["grid"], sections["displacement"]
    pick = sections["pick"]
    if not isinstance(pick, Mapping):
        raise error("[pick]", f"must be a table, got {pick!r}")
    pick = dict(pick)
    pick_rules = rules_of(PickConfig)
    for k, v in pick.items():
        if k in _PICK_RESERVED:
            raise error(f"[pick].{k}", "is set by the experiment ([grid] or the strategies), not in [pick]")
        if k not in pick_rules:
            raise error("[pick]", f"unknown key {k!r} (a PickConfig field)")
        pick_rules[k](v, f"[pick].{k}")

    # ---- grid axes
    objects = [_path_or_name(o, base_dir, item_path("[grid].objects", i))
               for i, o in enumerate(_entries(grid.get("objects", ["pear"]), "[grid].objects"))]
    grippers = []
    for i, g in enumerate(_entries(grid.get("grippers", ["equilateral"]), "[grid].grippers")):
        key = item_path("[grid].grippers", i)
        if isinstance(g, str):
            grippers.append({"kind": g})
        elif isinstance(g, Mapping) and "kind" in g:
            GRIPPER_TABLE.check_keys(g, key)
            grippers.append(dict(g))
        else:
            raise error(key, f"must be a kind name or a table with 'kind', got {g!r}")
    strategies = list(strings(STRATEGIES)(grid.get("strategies", list(STRATEGIES)), "[grid].strategies"))
    if not strategies:
        raise error("[grid].strategies", "must not be empty")
    seeds_v = grid.get("seeds", [0])
    if isinstance(seeds_v, int) and not isinstance(seeds_v, bool):
        seeds = list(range(integer(1, 100000)(seeds_v, "[grid].seeds")))
    else:
        seeds = [_SEED(s, item_path("[grid].seeds", i)) for i, s in enumerate(_entries(seeds_v, "[grid].seeds"))]
    frictions = [pick_rules["finger_friction"](v, item_path("[grid].finger_friction", i))
                 for i, v in enumerate(_entries(grid.get("finger_friction", [0.0]), "[grid].finger_friction"))]
    noises = [pick_rules["depth_noise"](v, item_path("[grid].depth_noise", i))
              for i, v in enumerate(_entries(grid.get("depth_noise", [5e-4]), "[grid].depth_noise"))]
    vibs = []
    for i, v in enumerate(_entries(grid.get("vibration", [{}]), "[grid].vibration")):
        key = item_path("[grid].vibration", i)
        if not isinstance(v, Mapping):
            raise error(key, f"must be a table like {{amplitude = 0.001, frequency = 5.0}}, got {v!r}")
        VIBRATION_TABLE.check_keys(v, key)
        vib, origins = read_keys(v, key, VIBRATION_KEYS)
        build(Vibration, vib, origins, key)
        vibs.append(vib)
    cal_v = grid.get("calibration_error", [[0.0, 0.0, 0.0]])
    if isinstance(cal_v, list) and cal_v and not isinstance(cal_v[0], list):
        cal_v = [cal_v]
    cals = [_TRIPLE(v, item_path("[grid].calibration_error", i))
            for i, v in enumerate(_entries(cal_v, "[grid].calibration_error"))]
    for i, c in enumerate(cals):
        if math.hypot(c[0], c[1]) > 0.02 or abs(c[2]) > 0.2:
            raise error(item_path("[grid].calibration_error", i),
                        f"= {list(c)} is implausibly large (|tx, ty| <= 0.02 m, |yaw| <= 0.2 rad)")

    # ---- displacements, strategies, run, summary
    unit, displacements, nominal = _displacements(disp)
    strat = _STRATEGY.read(sections["strategy"], "[strategy]")
    direct_opening = strat.get("direct_opening", 0.0015)
    naive_margin = strat.get("naive_margin", 0.002)
    run = _RUN.read(sections["run"], "[run]")
    workers = run.get("workers")
    timeout = run.get("trial_timeout", 600.0)
    timeout = None if timeout == 0 else timeout
    summ = sections["summary"]
    if "bins" in summ:
        bins = [number(0.0)(b, item_path("[summary].bins", i))
                for i, b in enumerate(_entries(summ["bins"], "[summary].bins", False))]
        if len(bins) < 2 or any(b2 <= b1 for b1, b2 in zip(bins, bins[1:])):
            raise error("[summary].bins", "must be at least two increasing edges")
    else:
        bins = _default_bins(nominal, disp.get("mode", "grid"))

    # ---- each scene once through PickConfig: the combinations' errors on the key that gave them
    for (i, obj), (j, grip), (k, fr), (m, nz), (n, vib) in itertools.product(
            enumerate(objects), enumerate(grippers), enumerate(frictions), enumerate(noises), enumerate(vibs)):
        origins = {"object": item_path("[grid].objects", i), "gripper": item_path("[grid].grippers", j),
                   "finger_friction": item_path("[grid].finger_friction", k),
                   "depth_noise": item_path("[grid].depth_noise", m), "vibration": item_path("[grid].vibration", n)}
        try:
            TrialSpec(object=obj, gripper=grip, finger_friction=fr, depth_noise=nz, vibration=vib,
                      pick=pick).pick_config()
        except ConfigError as exc:
            head = exc.path.split(".")[0].split("[")[0]
            raise repath(exc, head, origins.get(head, f"[pick].{head}" if head else "[pick]")) from None

    trials = []
    seen = set()
    for obj, grip, fr, nz, cal, vib, seed in itertools.product(objects, grippers, frictions, noises, cals, vibs, seeds):
        for d in displacements:
            for s in strategies:
                t = TrialSpec(object=obj, gripper=grip, strategy=s, seed=seed, displacement=d, unit=unit,
                              vibration=vib, depth_noise=nz, calibration_error=cal, finger_friction=fr,
                              direct_opening=direct_opening, naive_margin=naive_margin, pick=pick)
                tid = t.id
                if tid not in seen:
                    seen.add(tid)
                    trials.append(t)
    return Experiment(name=name, description=desc, trials=tuple(trials), unit=unit, bins=tuple(bins),
                      workers=workers, trial_timeout=timeout, source=source)


def _path_or_name(o, base_dir, path: str) -> str:
    """A [grid].objects entry with a relative file path resolved against the config's folder (a part spec's
    ``?scale=...&density=...`` suffix kept); names (``pear``, ``teddy``, ``random_urdfs/004``) unchanged."""
    if not isinstance(o, str) or not o:
        raise error(path, f"must be a name or a contour, mesh or URDF file path, got {o!r}")
    src, sep, query = o.partition("?")
    if (src.endswith(".json") or "/" in src or "." in Path(src).name) and base_dir is not None \
            and not Path(src).is_absolute():
        cand = Path(base_dir) / src
        if cand.exists():
            return str(cand.resolve()) + sep + query
    return o


def _displacements(disp: Mapping):
    """(unit, displacement triples, nominal magnitudes) from the [displacement] table."""
    d = _DISPLACEMENT.read(disp, "[displacement]", only=("mode", "unit"))
    mode = d.get("mode", "grid")
    unit = d.get("unit", "tolerance" if mode != "list" else "m")
    hi = 20.0 if unit == "tolerance" else 0.05
    allowed = ("mode", "unit") + _MODE_KEYS[mode]
    for k in disp:
        if k not in allowed:
            raise error(f"[displacement].{k}", f"does not apply to mode {mode!r} (keys: {', '.join(allowed)})")
    d = _DISPLACEMENT.read(disp, "[displacement]")
    magnitude = number(0.0, hi)
    if mode == "list":
        if "displacements" not in disp:
            raise error("[displacement].displacements", "is required for mode 'list'")
        ds = [_TRIPLE(v, item_path("[displacement].displacements", i))
              for i, v in enumerate(_entries(disp["displacements"], "[displacement].displacements", False))]
        for i, x in enumerate(ds):
            if unit == "m" and (math.hypot(x[0], x[1]) > 0.05 or abs(x[2]) > math.pi):
                raise error(item_path("[displacement].displacements", i),
                            f"= {list(x)} is too large (|dx, dy| <= 0.05 m, |dtheta| <= pi)")
        return unit, ds, sorted({float(np.linalg.norm(x)) for x in ds})
    if mode == "grid":
        mags = [magnitude(v, item_path("[displacement].magnitudes", i))
                for i, v in enumerate(_entries(disp.get("magnitudes", [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]),
                                               "[displacement].magnitudes"))]
        dirs_v = disp.get("directions", 8)
        off = math.radians(d.get("direction_offset_deg", 0.0))
        if isinstance(dirs_v, int) and not isinstance(dirs_v, bool):
            n = integer(1, 360)(dirs_v, "[displacement].directions")
            dirs = [(math.cos(off + 2 * math.pi * i / n), math.sin(off + 2 * math.pi * i / n), 0.0) for i in range(n)]
        else:
            dirs = []
            for i, v in enumerate(_entries(dirs_v, "[displacement].directions", False)):
                key = item_path("[displacement].directions", i)
                u = np.array(_TRIPLE(v, key))
                nu = float(np.linalg.norm(u))
                if nu == 0:
                    raise error(key, "must not be zero")
                dirs.append(tuple(u / nu))
        ds, seen = [], set()
        for r in mags:
            for u in dirs:
                x = tuple(float(r * c) for c in u)
                key = tuple(round(c, 12) for c in x)
                if key not in seen:
                    seen.add(key)
                    ds.append(x)
        return unit, ds, sorted(set(mags))
    n = d.get("samples", 50)
    lo = magnitude(disp.get("min_magnitude", 0.0), "[displacement].min_magnitude")
    top = magnitude(disp.get("max_magnitude", 2.5 if unit == "tolerance" else 0.01), "[displacement].max_magnitude")
    if top < lo:
        raise error("[displacement].max_magnitude", "must be >= min_magnitude")
    rot = d.get("rotation", False)
    seed = d.get("sample_seed", 0)
    rng = np.random.default_rng(seed)
    r = rng.uniform(lo, top, n)
    if rot:
        u = rng.normal(size=(n, 3))
    else:
        a = rng.uniform(0.0, 2 * math.pi, n)
        u = np.c_[np.cos(a), np.sin(a), np.zeros(n)]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if unit == "m" and rot:
        raise error("[displacement].rotation", "needs unit 'tolerance' (the metric's L_c comes from the plan)")
    return unit, [tuple(float(c) for c in r[i] * u[i]) for i in range(n)], []


def _default_bins(nominal: list, mode: str) -> list:
    """Bin edges: one bin per grid magnitude (edges halfway between them), else bins of 0.25 (tolerances)."""
    if mode == "grid" and nominal:
        m = sorted(nominal)
        if len(m) == 1:
            return [0.0, m[0] + max(m[0], 1e-3)]
        mids = [(a + b) / 2 for a, b in zip(m, m[1:])]
        return [0.0] + mids + [m[-1] + (m[-1] - mids[-1])]
    return []   # filled from the data (see summarize)


