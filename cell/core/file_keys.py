"""Keys of configuration files that set fields of the pick configuration (cell.core.schema's rules, applied
with the file's key path): :class:`Key`, :func:`read_keys`, :func:`build`, and the tables scenario files and
experiment configs share (a vibration, in degrees; the gripper table is cell.core.config.GRIPPER_TABLE).

Files give angles in degrees (``direction_deg``, ``yaw_deg``, the last entry of a pose); the dataclasses hold
radians. A key's own rule checks the file's value, its conversion gives the field's value, and the field's
rule checks that, so every range is the dataclass's.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from cell.core.config import Vibration
from cell.core.schema import ConfigError, Rule, Table, key_path, number, repath, rule_of

__all__ = ["Key", "deg", "deg_last", "read_keys", "build", "VIBRATION_KEYS", "VIBRATION_TABLE"]


def deg(v: float) -> float:
    """Degrees (a file's angle) -> radians."""
    return math.radians(v)


def deg_last(v: tuple) -> tuple:
    """A pose ``(..., angle_deg)`` with its last entry in radians."""
    return (*v[:-1], math.radians(v[-1]))


@dataclass(frozen=True)
class Key:
    """A file key that sets field ``field`` of dataclass ``cls``. ``rule`` checks the file's value (None:
    the field's own rule); ``convert`` maps the checked value to the field's (then the field's rule checks it)."""

    cls: type
    field: str
    rule: Rule | None = None
    convert: Callable[[Any], Any] | None = None

    def read(self, value, path: str):
        own = rule_of(self.cls, self.field)
        v = (self.rule or own)(value, path)
        if self.convert is not None:
            v = own(self.convert(v), path)
        return v


def read_keys(data: Mapping, path: str, keys: Mapping[str, Key]) -> tuple[dict, dict]:
    """The given ``keys`` of the table ``data`` at ``path``: (field -> value, field -> the key's path)."""
    values, origins = {}, {}
    for k, key in keys.items():
        if k in data:
            origins[key.field] = key_path(path, k)
            values[key.field] = key.read(data[k], origins[key.field])
    return values, origins


def build(cls, fields: Mapping, origins: Mapping[str, str], table: str):
    """``cls(**fields)``; a ConfigError about field ``f`` is put on the file key that gave it (``origins``),
    else on ``table.f``."""
    try:
        return cls(**fields)
    except ConfigError as exc:
        head = exc.path.split(".")[0].split("[")[0]
        if not head:
            raise ConfigError(f"{table}: {exc}", table, str(exc)) from None
        raise repath(exc, head, origins.get(head, key_path(table, head))) from None


#: a vibration table (scenario ``[disturbance.vibration]``, experiment ``[grid].vibration`` entries)
VIBRATION_KEYS: dict[str, Key] = {
    "amplitude": Key(Vibration, "amplitude"),
    "frequency": Key(Vibration, "frequency"),
    "direction_deg": Key(Vibration, "direction", number(unit="deg"), deg),
    "push_force": Key(Vibration, "push_force"),
    "push_rate": Key(Vibration, "push_rate"),
    "push_duration": Key(Vibration, "push_duration"),
    "ramp": Key(Vibration, "ramp"),
}
VIBRATION_TABLE = Table(dict.fromkeys(VIBRATION_KEYS))
