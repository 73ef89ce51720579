"""The scenario shown in the README's "commission your own cell" section loads and meets its expectations."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_readme_scenario_runs_as_documented(tmp_path):
    from cell.bench.scenario import load_scenario, run_scenario

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```toml\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no TOML scenario block"
    f = tmp_path / "readme.toml"
    f.write_text(blocks[0], encoding="utf-8")
    sc = load_scenario(f)
    assert sc.name == "my-part-on-cell-2"
    assert sc.config.layout.joint_acceleration_limits == (5.0,) * 7
    res = run_scenario(sc)
    assert res.passed, res.failures
