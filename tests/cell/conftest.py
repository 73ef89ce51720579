"""Fixtures shared by the cell tests."""
from __future__ import annotations

import pytest

from cell.sim.simulator import Simulator


@pytest.fixture
def sim(tmp_path, monkeypatch):
    """A headless Simulator with a 1.2 m square table whose top is at z = 0, and a private mesh cache."""
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path / "meshes"))
    with Simulator() as s:
        he = [0.6, 0.6, 0.02]
        cs = s.collision_shape(s.GEOM_BOX, halfExtents=he)
        vs = s.visual_shape(s.GEOM_BOX, halfExtents=he, rgbaColor=[0.55, 0.55, 0.55, 1])
        s.multi_body(0, cs, vs, basePosition=[0, 0, -0.02])
        yield s
