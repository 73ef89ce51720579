"""The one declarative schema of everything the cell reads: the pick configuration's dataclasses
(:class:`cell.core.config.PickConfig`, ``CellLayout``, ``Vibration``, ``ObjectSpec``,
:class:`cell.core.gripper_params.GripperParams`), scenario files (cell.bench.scenario_schema) and experiment
configs (cell.experiments.schema).

A :class:`Rule` declares one value's type, range and unit once: a dataclass field carries it in its
metadata (:func:`setting`) and the dataclass's ``__post_init__`` applies every rule (:func:`apply_rules`);
a file reader applies the same rule object to the file's key (:func:`rule_of`), so a range is written in one
place and every reader says the same thing about it. A :class:`Table` declares a table's keys (unknown keys
are refused, with the known ones listed).

Errors are :class:`ConfigError`: ONE line, ``<key path> <problem>``, where the key path is written the same
way everywhere: ``closing_speed``, ``layout.table_size[1]``, ``[job].closing_speed``,
``[[objects]][2].pose``, ``[grid].vibration[1].amplitude``: TOML sections in brackets, keys joined by dots,
list entries and arrays of tables numbered from 1. A unit, where the rule has one, follows the path in
parentheses (``closing_speed (m/s) must be > 0, got 0``). A file reader prefixes the file
(``scenarios/x.toml: [job].seed must be >= 0, got -1``).

Hand-written rather than pydantic: the rules must check numpy scalars and arrays passed from Python as well
as TOML values, keep the frozen dataclasses (``dataclasses.replace``, ``asdict``, hashing of trial specs)
exactly as they are, and word errors in the cell's units; this module is the whole of it.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "ConfigError", "Rule", "Table", "number", "integer", "vector", "text", "choice", "flag", "strings", "any_value",
    "setting", "rule_of", "rules_of", "apply_rules", "key_path", "item_path", "nest", "repath", "error", "MISSING",
]

#: sentinel: "no value given" / "required"
MISSING: Any = object()


class ConfigError(ValueError):
    """An invalid configuration value: one line naming the key (``path``) and the ``problem``."""

    def __init__(self, message: str, path: str = "", problem: str | None = None):
        super().__init__(message)
        self.path = path
        self.problem = message if problem is None else problem


def error(path: str, problem: str, unit: str = "") -> ConfigError:
    """The ConfigError ``<path> (<unit>) <problem>``."""
    label = f"{path} ({unit})" if unit and path else path
    return ConfigError(f"{label} {problem}" if label else problem, path, problem)


def _error(path: str, unit: str, problem: str) -> ConfigError:
    return error(path, problem, unit)


def key_path(parent: str, key: str) -> str:
    """The path of ``key`` in the table at ``parent`` (``[job]`` + ``seed`` -> ``[job].seed``)."""
    return f"{parent}.{key}" if parent else key


def item_path(parent: str, i: int) -> str:
    """The path of the 0-based entry ``i`` of the list at ``parent``, numbered from 1 (``x[1]`` = the first)."""
    return f"{parent}[{i + 1}]"


def _moved(exc: ConfigError, new_path: str) -> ConfigError:
    msg = str(exc)
    if exc.path and msg.startswith(exc.path):
        return ConfigError(new_path + msg[len(exc.path):], new_path, exc.problem)
    return ConfigError(f"{new_path}: {msg}" if new_path else msg, new_path, exc.problem)


def nest(exc: ConfigError, prefix: str) -> ConfigError:
    """``exc`` of a nested table, its path under ``prefix`` (``amplitude`` -> ``vibration.amplitude``)."""
    return _moved(exc, key_path(prefix, exc.path) if exc.path else prefix)


def repath(exc: ConfigError, old: str, new: str) -> ConfigError:
    """``exc`` with the leading path ``old`` (a dataclass field name, say) replaced by ``new`` (the file's key);
    an error about another path is put under ``new`` as a whole."""
    path = exc.path
    if path == old or path.startswith((old + ".", old + "[")):
        return _moved(exc, new + path[len(old):])
    return _moved(exc, new) if not path else ConfigError(f"{new}: {exc}", new, str(exc))


def _is_number(v) -> bool:
    return (not isinstance(v, (bool, np.bool_)) and isinstance(v, (int, float, np.integer, np.floating))
            and math.isfinite(v))


@dataclass(frozen=True)
class Rule:
    """One value's declaration. ``kind``: number | integer | vector | text | flag | strings | any.

    lo / hi: inclusive bounds; gt: exclusive lower bound (numbers, integers, vector entries through ``item``).
    unit: printed after the key in errors (m, m/s, N, ...). optional: None is a valid value. n, what: a
    vector's length and its description (``[x, y, theta_deg]``); item: the rule of each entry. choices: the
    allowed strings (text, strings). scalar: a single string counts as a one-entry list (strings). check:
    ``f(value) -> problem or None`` after the type and range (e.g. a plausibility bound); convert:
    ``f(value) -> stored value`` for a value given another way (e.g. a scalar for a vector of 7)."""

    kind: str
    lo: float | None = None
    hi: float | None = None
    gt: float | None = None
    unit: str = ""
    optional: bool = False
    n: int | None = None
    what: str = ""
    item: Rule | None = None
    choices: tuple[str, ...] | None = None
    scalar: bool = True
    check: Callable[[Any], str | None] | None = None
    convert: Callable[[Any], Any] | None = None

    def __call__(self, v, path: str = ""):
        """The checked value (floats as float, vectors as tuples of float); ConfigError naming ``path``."""
        if v is None and self.optional:
            return None
        if self.convert is not None:
            try:
                v = self.convert(v)
            except ConfigError as exc:
                raise (nest(exc, path) if path else exc) from None
        v = getattr(self, "_" + self.kind)(v, path)
        if self.check is not None:
            problem = self.check(v)
            if problem:
                raise _error(path, self.unit, problem)
        return v

    # ------------------------------------------------------------------ kinds
    def _range(self, v, path: str):
        if self.gt is not None and v <= self.gt:
            raise _error(path, self.unit, f"must be > {self.gt:g}, got {v:g}")
        if self.lo is not None and v < self.lo:
            raise _error(path, self.unit, f"must be >= {self.lo:g}, got {v:g}")
        if self.hi is not None and v > self.hi:
            raise _error(path, self.unit, f"must be <= {self.hi:g}, got {v:g}")

    def _number(self, v, path: str) -> float:
        if not _is_number(v):
            raise _error(path, self.unit, f"must be a finite number, got {v!r}")
        v = float(v)
        self._range(v, path)
        return v

    def _integer(self, v, path: str) -> int:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise _error(path, self.unit, f"must be an integer, got {v!r}")
        v = int(v)
        self._range(v, path)
        return v

    def _vector(self, v, path: str) -> tuple:
        what = f" {self.what}" if self.what else ""
        if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, (Sequence, np.ndarray)):
            raise _error(path, self.unit, f"must be {self.n} numbers{what}, got {v!r}")
        vals = list(v)
        if self.n is not None and len(vals) != self.n:
            raise _error(path, self.unit, f"must be {self.n} numbers{what}, got {len(vals)}: {v!r}")
        item = self.item or _ANY_NUMBER
        if item.kind == "number" and not all(_is_number(x) for x in vals):
            raise _error(path, self.unit, f"must be {self.n} numbers{what}, got {v!r}")
        return tuple(item(x, item_path(path, i)) for i, x in enumerate(vals))

    def _text(self, v, path: str) -> str:
        if not isinstance(v, str):
            raise _error(path, self.unit, f"must be a string, got {v!r}")
        if self.choices is not None and v not in self.choices:
            raise _error(path, self.unit, f"must be one of {', '.join(repr(c) for c in self.choices)}, got {v!r}")
        return v

    def _flag(self, v, path: str) -> bool:
        if not isinstance(v, (bool, np.bool_)):
            raise _error(path, self.unit, f"must be true or false, got {v!r}")
        return bool(v)

    def _strings(self, v, path: str) -> tuple[str, ...]:
        items = [v] if (self.scalar and isinstance(v, str)) else v
        if not isinstance(items, (list, tuple)) or not all(isinstance(x, str) for x in items):
            raise _error(path, self.unit, f"must be {'a string or ' if self.scalar else ''}a list of strings, "
                                          f"got {v!r}")
        if self.choices is not None:
            for i, x in enumerate(items):
                if x not in self.choices:
                    raise _error(item_path(path, i), "", f"must be one of {', '.join(self.choices)}, got {x!r}")
        return tuple(items)

    def _any(self, v, path: str):
        return v


_ANY_NUMBER = Rule("number")


# ---------------------------------------------------------------------------------------------- constructors
def number(lo: float | None = None, hi: float | None = None, *, gt: float | None = None, unit: str = "",
           optional: bool = False, check=None) -> Rule:
    """A finite number (bool refused), within [lo, hi] (and > gt)."""
    return Rule("number", lo=lo, hi=hi, gt=gt, unit=unit, optional=optional, check=check)


def integer(lo: int | None = None, hi: int | None = None, *, optional: bool = False) -> Rule:
    """An integer (bool refused) within [lo, hi]."""
    return Rule("integer", lo=lo, hi=hi, optional=optional)


def vector(n: int | None, what: str = "", *, item: Rule | None = None, unit: str = "", optional: bool = False,
           check=None, convert=None) -> Rule:
    """``n`` numbers (a list, tuple or array; a string is refused), each checked by ``item``."""
    return Rule("vector", n=n, what=what, item=item, unit=unit, optional=optional, check=check, convert=convert)


def text(*, optional: bool = False, check=None) -> Rule:
    """A string."""
    return Rule("text", optional=optional, check=check)


def choice(*options: str, optional: bool = False) -> Rule:
    """One of the strings ``options``."""
    return Rule("text", choices=tuple(options), optional=optional)


def flag(*, optional: bool = False) -> Rule:
    """true or false."""
    return Rule("flag", optional=optional)


def strings(choices: Sequence[str] | None = None, *, scalar: bool = True) -> Rule:
    """A list of strings (``scalar``: or one string), each one of ``choices`` if given."""
    return Rule("strings", choices=None if choices is None else tuple(choices), scalar=scalar)


def any_value(*, optional: bool = True) -> Rule:
    """Any value: the owning dataclass checks it itself (nested configs, objects of library types)."""
    return Rule("any", optional=optional)


# ---------------------------------------------------------------------------------------------- dataclasses
def setting(default=MISSING, rule: Rule | None = None, *, factory=MISSING):
    """A dataclass field declared with its :class:`Rule` (applied by :func:`apply_rules`)."""
    meta = {"rule": rule} if rule is not None else {}
    if factory is not MISSING:
        return dataclasses.field(default_factory=factory, metadata=meta)
    if default is MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def rules_of(cls) -> dict[str, Rule]:
    """The declared rules of a dataclass's fields, by field name."""
    return {f.name: f.metadata["rule"] for f in dataclasses.fields(cls) if "rule" in f.metadata}


def rule_of(cls, name: str) -> Rule:
    """The declared rule of field ``name`` of dataclass ``cls``."""
    return rules_of(cls)[name]


def apply_rules(obj, prefix: str = "") -> None:
    """Check every declared field of the frozen dataclass instance ``obj`` and store the checked values
    (ConfigError with the field's path, ``prefix.name`` under a parent)."""
    for f in dataclasses.fields(obj):
        rule = f.metadata.get("rule")
        if rule is not None:
            object.__setattr__(obj, f.name, rule(getattr(obj, f.name), key_path(prefix, f.name)))


# ---------------------------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class Table:
    """A table's declared keys: key -> Rule (None: the key is read by the owner's own code)."""

    keys: Mapping[str, Rule | None]

    def known(self) -> tuple[str, ...]:
        return tuple(self.keys)

    def check_keys(self, data, path: str) -> Mapping:
        """``data`` if it is a table of known keys, else ConfigError naming the first unknown key."""
        if not isinstance(data, Mapping):
            raise _error(path, "", f"must be a table, got {data!r}")
        for k in data:
            if k not in self.keys:
                raise _error(path, "", f"unknown key {k!r} (known: {', '.join(self.keys)})")
        return data

    def read(self, data, path: str, only: Sequence[str] | None = None) -> dict:
        """The given keys (of ``only``, default all declared with a rule) of ``data``, each checked by its rule."""
        self.check_keys(data, path)
        out = {}
        for k in (only if only is not None else self.keys):
            rule = self.keys[k]
            if k in data and rule is not None:
                out[k] = rule(data[k], key_path(path, k))
        return out
