"""The experiment TOML file: :class:`Experiment`, :func:`load_experiment`, :func:`parse_experiment`
(one-line errors naming the file and the key).
"""
from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cell.core.util import first_line
from cell.experiments.spec import STRATEGIES, ExperimentError, TrialSpec

log = logging.getLogger(__name__)

__all__ = [
    "Experiment", "load_experiment", "parse_experiment",
]

# =========================================================================================== experiments
_TOP_KEYS = {"name", "description", "grid", "displacement", "strategy", "pick", "run", "summary"}
_GRID_KEYS = {"objects", "grippers", "strategies", "seeds", "finger_friction", "depth_noise", "vibration",
              "calibration_error"}
_DISP_KEYS = {"mode", "unit", "magnitudes", "directions", "direction_offset_deg", "displacements", "samples",
              "min_magnitude", "max_magnitude", "rotation", "sample_seed"}
_STRATEGY_KEYS = {"direct_opening", "naive_margin"}
_RUN_KEYS = {"workers", "trial_timeout"}
_SUMMARY_KEYS = {"bins"}
#: the vibration keys, as in scenario files (direction_deg in degrees; the trial spec holds ``direction`` in rad)
_VIBRATION_KEYS = {"amplitude", "frequency", "direction_deg", "push_force", "push_rate", "push_duration", "ramp"}
#: PickConfig fields an experiment sets itself (not allowed in [pick])
_PICK_RESERVED = {"object", "gripper", "seed", "displacement", "vibration", "depth_noise", "finger_friction",
                  "sigma_max", "c", "images_dir", "gui"}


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


def _err(where: str, msg: str) -> ExperimentError:
    return ExperimentError(f"{where}{msg}")


def _check_keys(table: Mapping, known: set, name: str, where: str) -> None:
    if not isinstance(table, Mapping):
        raise _err(where, f"[{name}] must be a table")
    for k in table:
        if k not in known:
            raise _err(where, f"unknown key {name}.{k} (known: {', '.join(sorted(known))})")


def _num(v, key: str, where: str, lo=None, hi=None, strict_lo=False, integer=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise _err(where, f"{key} must be {'an integer' if integer else 'a number'}, got {v!r}")
    if not math.isfinite(v):
        raise _err(where, f"{key} must be finite, got {v!r}")
    if lo is not None and (v < lo or (strict_lo and v == lo)):
        raise _err(where, f"{key} must be {'>' if strict_lo else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise _err(where, f"{key} must be <= {hi:g}, got {v:g}")
    return int(v) if integer else float(v)


def _list(v, key: str, where: str, allow_scalar=True) -> list:
    if isinstance(v, list):
        if not v:
            raise _err(where, f"{key} must not be empty")
        return v
    if allow_scalar:
        return [v]
    raise _err(where, f"{key} must be a list, got {v!r}")


def _triple(v, key: str, where: str) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise _err(where, f"{key} must be 3 numbers [x, y, theta], got {v!r}")
    return tuple(_num(x, f"{key}[{i}]", where) for i, x in enumerate(v))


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
    """Validate an experiment given as the TOML's dict (see configs/quick.toml for the schema)."""
    from cell.core.config import ConfigError, PickConfig

    _check_keys(data, _TOP_KEYS, "experiment", where)
    for k in _TOP_KEYS - {"name", "description"}:
        if k in data and not isinstance(data[k], Mapping):
            raise _err(where, f"[{k}] must be a table")
    name = data.get("name", Path(source).stem if source else "experiment")
    if not isinstance(name, str) or not name:
        raise _err(where, f"name must be a non-empty string, got {name!r}")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise _err(where, "description must be a string")
    grid = data.get("grid", {})
    _check_keys(grid, _GRID_KEYS, "grid", where)
    disp = data.get("displacement", {})
    _check_keys(disp, _DISP_KEYS, "displacement", where)
    strat = data.get("strategy", {})
    _check_keys(strat, _STRATEGY_KEYS, "strategy", where)
    run = data.get("run", {})
    _check_keys(run, _RUN_KEYS, "run", where)
    summ = data.get("summary", {})
    _check_keys(summ, _SUMMARY_KEYS, "summary", where)
    pick = dict(data.get("pick", {}))
    pick_fields = {f.name for f in dataclasses.fields(PickConfig)}
    for k in pick:
        if k in _PICK_RESERVED:
            raise _err(where, f"pick.{k} is set by the experiment ([grid] or the strategies), not in [pick]")
        if k not in pick_fields:
            raise _err(where, f"unknown key pick.{k} (a cell.pick.PickConfig field)")

    # ---- grid axes
    objects = [str(_path_or_name(o, base_dir, where))
               for o in _list(grid.get("objects", ["pear"]), "grid.objects", where)]
    grippers = []
    for i, g in enumerate(_list(grid.get("grippers", ["equilateral"]), "grid.grippers", where)):
        if isinstance(g, str):
            grippers.append({"kind": g})
        elif isinstance(g, Mapping) and "kind" in g:
            grippers.append(dict(g))
        else:
            raise _err(where, f"grid.grippers[{i}] must be a kind name or a table with 'kind', got {g!r}")
    strategies = _list(grid.get("strategies", list(STRATEGIES)), "grid.strategies", where)
    for i, s in enumerate(strategies):
        if s not in STRATEGIES:
            raise _err(where, f"grid.strategies[{i}] must be one of {', '.join(STRATEGIES)}, got {s!r}")
    seeds_v = grid.get("seeds", [0])
    if isinstance(seeds_v, int) and not isinstance(seeds_v, bool):
        seeds = list(range(_num(seeds_v, "grid.seeds", where, 1, 100000, integer=True)))
    else:
        seeds = [_num(s, f"grid.seeds[{i}]", where, 0, 2 ** 32 - 1, integer=True)
                 for i, s in enumerate(_list(seeds_v, "grid.seeds", where))]
    frictions = [_num(v, f"grid.finger_friction[{i}]", where, 0.0, 5.0)
                 for i, v in enumerate(_list(grid.get("finger_friction", [0.0]), "grid.finger_friction", where))]
    noises = [_num(v, f"grid.depth_noise[{i}]", where, 0.0, 0.01)
              for i, v in enumerate(_list(grid.get("depth_noise", [5e-4]), "grid.depth_noise", where))]
    vibs = []
    for i, v in enumerate(_list(grid.get("vibration", [{}]), "grid.vibration", where)):
        key = f"grid.vibration[{i}]"
        if not isinstance(v, Mapping):
            raise _err(where, f"{key} must be a table like {{amplitude = 0.001, frequency = 5.0}}, got {v!r}")
        for k in v:
            if k not in _VIBRATION_KEYS:
                raise _err(where, f"unknown key {key}.{k} (known: {', '.join(sorted(_VIBRATION_KEYS))})")
        vib = {k: _num(x, f"{key}.{k}", where) for k, x in v.items()}
        if "direction_deg" in vib:
            vib = {("direction" if k == "direction_deg" else k): (math.radians(x) if k == "direction_deg" else x)
                   for k, x in vib.items()}
        vibs.append(vib)
    cal_v = grid.get("calibration_error", [[0.0, 0.0, 0.0]])
    if isinstance(cal_v, list) and cal_v and not isinstance(cal_v[0], list):
        cal_v = [cal_v]
    cals = [_triple(v, f"grid.calibration_error[{i}]", where)
            for i, v in enumerate(_list(cal_v, "grid.calibration_error", where))]
    for i, c in enumerate(cals):
        if math.hypot(c[0], c[1]) > 0.02 or abs(c[2]) > 0.2:
            raise _err(where, f"grid.calibration_error[{i}] = {list(c)} is implausibly large (|tx, ty| <= 0.02 m, "
                              "|yaw| <= 0.2 rad)")

    # ---- displacements
    unit, displacements, nominal = _displacements(disp, where)
    direct_opening = _num(strat.get("direct_opening", 0.0015), "strategy.direct_opening", where, 0.0, 0.02,
                          strict_lo=True)
    naive_margin = _num(strat.get("naive_margin", 0.002), "strategy.naive_margin", where, 0.0, 0.05)
    workers = run.get("workers")
    if workers is not None:
        workers = _num(workers, "run.workers", where, 0, 256, integer=True)
    timeout = run.get("trial_timeout", 600.0)
    timeout = None if timeout == 0 else _num(timeout, "run.trial_timeout", where, 0.0, 86400.0, strict_lo=True)
    if "bins" in summ:
        bins = [_num(b, f"summary.bins[{i}]", where, 0.0)
                for i, b in enumerate(_list(summ["bins"], "summary.bins", where, False))]
        if len(bins) < 2 or any(b2 <= b1 for b1, b2 in zip(bins, bins[1:])):
            raise _err(where, "summary.bins must be at least two increasing edges")
    else:
        bins = _default_bins(nominal, disp.get("mode", "grid"))

    # ---- validate each scene once through PickConfig (its messages name the field)
    for obj, grip, fr, nz, vib in itertools.product(objects, grippers, frictions, noises, vibs):
        try:
            TrialSpec(object=obj, gripper=grip, finger_friction=fr, depth_noise=nz, vibration=vib,
                      pick=pick).pick_config()
        except ConfigError as exc:
            raise _err(where, f"{_which(exc)}{first_line(exc, empty='')}") from None
        except TypeError as exc:
            raise _err(where, f"pick: {first_line(exc, empty='')}") from None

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


def _which(exc) -> str:
    """The config key a PickConfig error message is about (its messages start with the field's name)."""
    msg = str(exc)
    if msg.startswith(("vibration", "push")):
        return "grid.vibration: "
    if msg.startswith(("gripper", "unknown gripper", "c (finger spacing)")):
        return "grid.grippers: "
    if msg.startswith(("unknown object", "contour file", "bad contour", "object must")):
        return "grid.objects: "
    return "pick: "


def _path_or_name(o, base_dir, where) -> str:
    """A grid.objects entry with a relative file path resolved against the config's folder (a part spec's
    ``?scale=...&density=...`` suffix kept); names (``pear``, ``teddy``, ``random_urdfs/004``) unchanged."""
    if not isinstance(o, str) or not o:
        raise _err(where, f"grid.objects entries must be names or contour file paths, got {o!r}")
    src, sep, query = o.partition("?")
    if (src.endswith(".json") or "/" in src or "." in Path(src).name) and base_dir is not None \
            and not Path(src).is_absolute():
        cand = Path(base_dir) / src
        if cand.exists():
            return str(cand.resolve()) + sep + query
    return o


def _displacements(disp: Mapping, where: str):
    """(unit, displacement triples, nominal magnitudes) from the [displacement] table."""
    mode = disp.get("mode", "grid")
    if mode not in ("grid", "random", "list"):
        raise _err(where, f"displacement.mode must be 'grid', 'random' or 'list', got {mode!r}")
    unit = disp.get("unit", "tolerance" if mode != "list" else "m")
    if unit not in ("tolerance", "m"):
        raise _err(where, f"displacement.unit must be 'tolerance' or 'm', got {unit!r}")
    hi = 20.0 if unit == "tolerance" else 0.05
    allowed = {"grid": {"mode", "unit", "magnitudes", "directions", "direction_offset_deg"},
               "random": {"mode", "unit", "samples", "min_magnitude", "max_magnitude", "rotation", "sample_seed"},
               "list": {"mode", "unit", "displacements"}}[mode]
    for k in disp:
        if k not in allowed:
            raise _err(where, f"displacement.{k} does not apply to mode {mode!r} (keys: {', '.join(sorted(allowed))})")
    if mode == "list":
        if "displacements" not in disp:
            raise _err(where, "displacement.displacements is required for mode 'list'")
        ds = [_triple(v, f"displacement.displacements[{i}]", where)
              for i, v in enumerate(_list(disp["displacements"], "displacement.displacements", where, False))]
        for i, d in enumerate(ds):
            if unit == "m" and (math.hypot(d[0], d[1]) > 0.05 or abs(d[2]) > math.pi):
                raise _err(where, f"displacement.displacements[{i}] = {list(d)} is too large (|dx, dy| <= 0.05 m, "
                                  "|dtheta| <= pi)")
        return unit, ds, sorted({float(np.linalg.norm(d)) for d in ds})
    if mode == "grid":
        mags = [_num(v, f"displacement.magnitudes[{i}]", where, 0.0, hi)
                for i, v in enumerate(_list(disp.get("magnitudes", [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]),
                                            "displacement.magnitudes", where))]
        dirs_v = disp.get("directions", 8)
        off = math.radians(_num(disp.get("direction_offset_deg", 0.0), "displacement.direction_offset_deg", where))
        if isinstance(dirs_v, int) and not isinstance(dirs_v, bool):
            n = _num(dirs_v, "displacement.directions", where, 1, 360, integer=True)
            dirs = [(math.cos(off + 2 * math.pi * i / n), math.sin(off + 2 * math.pi * i / n), 0.0) for i in range(n)]
        else:
            dirs = []
            for i, v in enumerate(_list(dirs_v, "displacement.directions", where, False)):
                u = np.array(_triple(v, f"displacement.directions[{i}]", where))
                nu = float(np.linalg.norm(u))
                if nu == 0:
                    raise _err(where, f"displacement.directions[{i}] must not be zero")
                dirs.append(tuple(u / nu))
        ds, seen = [], set()
        for r in mags:
            for u in dirs:
                d = tuple(float(r * x) for x in u)
                key = tuple(round(x, 12) for x in d)
                if key not in seen:
                    seen.add(key)
                    ds.append(d)
        return unit, ds, sorted(set(mags))
    n = _num(disp.get("samples", 50), "displacement.samples", where, 1, 100000, integer=True)
    lo = _num(disp.get("min_magnitude", 0.0), "displacement.min_magnitude", where, 0.0, hi)
    top = _num(disp.get("max_magnitude", 2.5 if unit == "tolerance" else 0.01), "displacement.max_magnitude", where,
               0.0, hi)
    if top < lo:
        raise _err(where, "displacement.max_magnitude must be >= min_magnitude")
    rot = disp.get("rotation", False)
    if not isinstance(rot, bool):
        raise _err(where, f"displacement.rotation must be true or false, got {rot!r}")
    seed = _num(disp.get("sample_seed", 0), "displacement.sample_seed", where, 0, 2 ** 32 - 1, integer=True)
    rng = np.random.default_rng(seed)
    r = rng.uniform(lo, top, n)
    if rot:
        u = rng.normal(size=(n, 3))
    else:
        a = rng.uniform(0.0, 2 * math.pi, n)
        u = np.c_[np.cos(a), np.sin(a), np.zeros(n)]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if unit == "m" and rot:
        raise _err(where, "displacement.rotation needs unit 'tolerance' (the metric's L_c comes from the plan)")
    return unit, [tuple(float(x) for x in r[i] * u[i]) for i in range(n)], []


def _default_bins(nominal: list, mode: str) -> list:
    """Bin edges: one bin per grid magnitude (edges halfway between them), else bins of 0.25 (tolerances)."""
    if mode == "grid" and nominal:
        m = sorted(nominal)
        if len(m) == 1:
            return [0.0, m[0] + max(m[0], 1e-3)]
        mids = [(a + b) / 2 for a, b in zip(m, m[1:])]
        return [0.0] + mids + [m[-1] + (m[-1] - mids[-1])]
    return []   # filled from the data (see summarize)


