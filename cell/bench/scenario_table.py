"""One table of a scenario file read with strict, one-line validation errors (:class:`ScenarioTable`: typed
fields, known keys, the file and key named in every ScenarioError); the schema itself is
cell.bench.scenario_schema's."""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from cell.bench.scenario_types import ScenarioError
from cell.core.camera import CameraError
from cell.core.config import ConfigError
from cell.core.util import first_line

__all__ = ["MISSING", "ScenarioTable"]

#: sentinel default: "the key is required" / "the key was not given"
MISSING = object()


class ScenarioTable:
    """One table of the file with its label (``[camera]``, ``[[objects]][2]``) for error messages."""

    def __init__(self, where: str, label: str, data: Any, known: Sequence[str]):
        self.where, self.label = where, label
        if not isinstance(data, Mapping):
            raise ScenarioError(f"{where}{label} must be a table, got {data!r}")
        for k in data:
            if k not in known:
                raise ScenarioError(f"{where}{label} unknown key {k!r} (known: {', '.join(known)})")
        self.data = data

    def __contains__(self, k) -> bool:
        return k in self.data

    def given(self, keys: Iterable[str]) -> list[str]:
        return [k for k in keys if k in self.data]

    def error(self, key: str | None, msg: str) -> ScenarioError:
        if key is None:
            return ScenarioError(f"{self.where}{self.label} {msg}")
        return ScenarioError(f"{self.where}{self.label}.{key} {msg}")

    def cause(self, key: str | None, exc: BaseException) -> ScenarioError:
        """A ScenarioError for ``key`` carrying a library error's first line."""
        tag = self.label if key is None else f"{self.label}.{key}"
        msg = first_line(exc)
        if self.label == "[gripper]":
            msg = msg.removeprefix("gripper: ")          # make_gripper_params' own prefix
        return ScenarioError(f"{self.where}{tag}: {msg}")

    def number(self, key: str, default=MISSING):
        v = self.data.get(key, MISSING)
        if v is MISSING:
            if default is MISSING:
                raise self.error(key, "is required")
            return default
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(key, f"must be a finite number, got {v!r}")
        return float(v)

    def integer(self, key: str, default=MISSING, lo: int | None = None):
        v = self.data.get(key, MISSING)
        if v is MISSING:
            if default is MISSING:
                raise self.error(key, "is required")
            return default
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"must be an integer, got {v!r}")
        if lo is not None and v < lo:
            raise self.error(key, f"must be >= {lo}, got {v}")
        return int(v)

    def vec(self, key: str, n: int, what: str, default=MISSING):
        v = self.data.get(key, MISSING)
        if v is MISSING:
            if default is MISSING:
                raise self.error(key, f"is required ({n} numbers {what})")
            return default
        if (not isinstance(v, list) or len(v) != n
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in v)):
            raise self.error(key, f"must be {n} numbers {what}, got {v!r}")
        return tuple(float(x) for x in v)

    def string(self, key: str, default=MISSING, choices: Sequence[str] | None = None):
        v = self.data.get(key, MISSING)
        if v is MISSING:
            if default is MISSING:
                raise self.error(key, "is required")
            return default
        if not isinstance(v, str):
            raise self.error(key, f"must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(key, f"must be one of {', '.join(repr(c) for c in choices)}, got {v!r}")
        return v

    def boolean(self, key: str, default=MISSING):
        v = self.data.get(key, MISSING)
        if v is MISSING:
            if default is MISSING:
                raise self.error(key, "is required")
            return default
        if not isinstance(v, bool):
            raise self.error(key, f"must be true or false, got {v!r}")
        return v

    def strings(self, key: str, default=MISSING, choices: Sequence[str] | None = None,
                scalar: bool = True) -> tuple[str, ...]:
        """A string or a list of strings (``scalar``: a single string is a one-element list)."""
        v = self.data.get(key, MISSING)
        if v is MISSING:
            if default is MISSING:
                raise self.error(key, "is required")
            return default
        items = [v] if (scalar and isinstance(v, str)) else v
        if not isinstance(items, list) or not all(isinstance(x, str) for x in items):
            raise self.error(key, f"must be {'a string or ' if scalar else ''}a list of strings, got {v!r}")
        if choices is not None:
            for i, x in enumerate(items):
                if x not in choices:
                    raise self.error(f"{key}[{i + 1}]", f"must be one of {', '.join(choices)}, got {x!r}")
        return tuple(items)

    def probe(self, key: str, build, **kwargs):
        """Run a library constructor on one field (its own range check); ConfigError -> ScenarioError."""
        try:
            return build(**kwargs)
        except (ConfigError, CameraError, ValueError) as exc:
            raise self.cause(key, exc) from None
