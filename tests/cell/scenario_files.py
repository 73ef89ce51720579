"""Helpers of the scenario tests: a one-object scenario snippet, writing a scenario file, and the one-line
error a bad one must give."""
from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from cell.bench.scenario import ScenarioError, load_scenario

#: one pear on the table (the smallest valid [[objects]])
PEAR = '[[objects]]\nshape = "pear"\npose = [0.55, 0.0, 0.0]\n'


def write_scenario(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def scenario_error(tmp_path: Path, text: str, name: str = "s.toml") -> str:
    """The ScenarioError message of loading ``text``: one line, starting with the file."""
    p = write_scenario(tmp_path, text, name)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert "\n" not in msg, msg
    assert msg.startswith(f"{p}: "), msg
    return msg
