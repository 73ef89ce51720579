"""The small helpers every layer uses, one of each: :func:`to_jsonable` (the JSON converter of run reports,
run-log metadata and experiment records) and :func:`first_line` (an exception as one line of an error message)."""
from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["to_jsonable", "first_line"]


def to_jsonable(v, *, strict: bool = True, sort_keys: bool = False, deep: bool = True,
                numpy_strict: bool | None = None):
    """A JSON-ready copy of ``v``: mappings (keys as str; sorted with ``sort_keys``), lists and tuples, numpy arrays
    and scalars, enums (their value) converted recursively.

    strict: non-finite floats become None (standard JSON).
    deep: also convert paths (str) and dataclass instances, convert numpy scalars through ``.item()`` (so a numpy
        NaN follows ``strict`` too) and raise TypeError for any other type. ``deep=False`` is the run report's
        historical flavour: numpy floats become Python floats as they are (a numpy NaN stays NaN) and any other
        type is returned unchanged.
    numpy_strict: with ``deep=False``, whether a non-finite numpy float becomes None (default: as ``strict``; the run
        report keeps numpy NaN as NaN, the experiment records turn it into None).
    """
    kw = {"strict": strict, "sort_keys": sort_keys, "deep": deep, "numpy_strict": numpy_strict}
    if isinstance(v, Mapping):
        keys = sorted(v) if sort_keys else v
        return {str(k): to_jsonable(v[k], **kw) for k in keys}
    if isinstance(v, (list, tuple)):
        return [to_jsonable(x, **kw) for x in v]
    if isinstance(v, np.ndarray):
        return to_jsonable(v.tolist(), **kw)
    if isinstance(v, enum.Enum):
        return to_jsonable(v.value, **kw) if deep else v.value
    if not deep:
        if isinstance(v, np.floating):
            f = float(v)
            ns = strict if numpy_strict is None else numpy_strict
            return None if ns and not math.isfinite(f) else f
        if isinstance(v, np.integer):
            return int(v)
        if isinstance(v, np.bool_):
            return bool(v)
        if isinstance(v, float) and strict and not math.isfinite(v):
            return None
        return v
    if isinstance(v, np.generic):
        return to_jsonable(v.item(), **kw)
    if isinstance(v, Path):
        return str(v)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_jsonable(dataclasses.asdict(v), **kw)
    if isinstance(v, float) and strict and not math.isfinite(v):
        return None
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    raise TypeError(f"value of type {type(v).__name__} is not JSON-able: {v!r}")


def first_line(exc: BaseException, empty: str | None = None) -> str:
    """The first line of ``str(exc)``; for an empty message ``empty`` (None: the exception's type name)."""
    s = str(exc)
    if s:
        return s.splitlines()[0]
    return type(exc).__name__ if empty is None else empty


def report_jsonable(v):
    """:func:`to_jsonable` in the run report's flavour (``deep=False``, numpy NaN kept): PickConfig, PickResult."""
    return to_jsonable(v, deep=False, numpy_strict=False)
