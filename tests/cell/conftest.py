"""Fixtures shared by the cell tests."""
from __future__ import annotations

import pybullet as p
import pytest


@pytest.fixture
def client(tmp_path, monkeypatch):
    """A headless PyBullet client with a 1.2 m square table whose top is at z = 0, and a private mesh cache."""
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path / "meshes"))
    c = p.connect(p.DIRECT)
    he = [0.6, 0.6, 0.02]
    cs = p.createCollisionShape(p.GEOM_BOX, halfExtents=he, physicsClientId=c)
    vs = p.createVisualShape(p.GEOM_BOX, halfExtents=he, rgbaColor=[0.55, 0.55, 0.55, 1], physicsClientId=c)
    p.createMultiBody(0, cs, vs, basePosition=[0, 0, -0.02], physicsClientId=c)
    yield c
    p.disconnect(c)
