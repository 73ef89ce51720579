"""The outline the fingers touch: perception's slab outline (the part above the fingertip height, from the
depth image), the per-part choice of that height, and scripts/mesh_to_contour.py (the same outline from the
mesh, for offline planning). Parts whose top silhouette and slab silhouette differ: the mug (its handle
spans 5-50 mm of its 60 mm) and the teddy (lying: limbs low, belly high)."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cell.core.camera import default_overhead_camera
from cell.core.config import PickConfig
from cell.pipeline.perception import perceive
from cell.sim.objects import spawn_mesh
from cell.sim.parts import load_part, slab_contour, slab_mask
from cell.sim.render import render
from planner.contour import Contour
from planner.io import load_contour

ROOT = Path(__file__).resolve().parents[2]
CAM = default_overhead_camera(0.0)
POSE = (0.02, -0.01, 0.5)


def _to_table(xy, pose=POSE) -> np.ndarray:
    x, y, th = pose
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    return np.asarray(xy, dtype=float) @ R.T + [x, y]


def _world(c: Contour, pose=POSE) -> Contour:
    return Contour(_to_table(c.control_points, pose))


def _hausdorff(a: Contour, b: Contour) -> float:
    _, pa = a.sample(48)
    _, pb = b.sample(48)
    return float(max(b.closest(pa)[1].max(), a.closest(pb)[1].max()))


def _slab_area(part, h) -> float:
    img, _ = slab_mask(part, h)
    return float(img.sum()) * 1.5e-4 ** 2


def test_mug_slab_outline_holds_the_handle_a_higher_slab_does_not(sim):
    part = load_part("mug")
    spawn_mesh(sim, "mug", POSE)
    frame = render(sim, CAM)
    low, high = 0.3 * part.height, part.height - 0.004           # fingertips low / above the handle's top
    per_low = perceive(frame, CAM, outline_height=low)
    per_high = perceive(frame, CAM, outline_height=high)
    assert per_low.mode == per_high.mode == "slab"
    assert per_low.outline_height == pytest.approx(low) and per_high.outline_height == pytest.approx(high)
    # the handle: the low slab's outline point farthest from the mug's axis (rest frame), 3 mm inside
    geo_low = slab_contour(part, low)
    _, pts = geo_low.sample(64)
    r = np.linalg.norm(pts - pts.mean(axis=0), axis=1)
    tip = pts[int(np.argmax(r))]
    axis = np.asarray(slab_contour(part, high).centroid)
    handle = tip + 0.003 * (axis - tip) / np.linalg.norm(axis - tip)
    q = _to_table(handle[None])
    assert per_low.contour.contains(q)[0]                 # the fingers low meet the handle: it is planned on
    assert not per_high.contour.contains(q)[0]            # a slab above the handle has none
    assert np.linalg.norm(tip - axis) > 0.035             # the handle sticks out (~45 mm vs a 25 mm body radius)
    # the perceived slab outlines are the mesh's slab silhouettes (no noise: within 1.5 mm)
    assert _hausdorff(per_low.contour, _world(geo_low)) < 1.5e-3
    assert _hausdorff(per_high.contour, _world(slab_contour(part, high))) < 1.5e-3
    # the outline without a slab height (the top face, as for a prism) misses the handle the fingers would hit
    per_top = perceive(frame, CAM)
    assert per_top.outline_height is None and not per_top.contour.contains(q)[0], per_top.mode


def test_teddy_slab_outline_follows_the_height(sim):
    part = load_part("teddy")
    spawn_mesh(sim, "teddy", POSE)
    frame = render(sim, CAM)
    areas = []
    for h in (0.008, 0.03, 0.04):
        per = perceive(frame, CAM, outline_height=h)
        geo = slab_contour(part, h)
        assert per.contour.area == pytest.approx(geo.area, rel=0.05), h
        assert _hausdorff(per.contour, _world(geo)) < 2e-3, h
        areas.append(per.contour.area)
    assert areas[0] > 1.25 * areas[1] > 1.25 * areas[2]     # limbs and head drop out as the slab rises


def test_outline_height_is_chosen_per_part():
    mug, prism = PickConfig(object="mug"), PickConfig(object="pear")
    assert mug.outline_height_for(0.060) == pytest.approx(0.018)       # 30 % of the part's height
    assert mug.outline_height_for(0.012) == pytest.approx(0.005)       # at least the lowest fingertip height
    assert mug.outline_height_for(0.007) == pytest.approx(0.003)       # a slab at least 4 mm thick
    assert prism.outline_height_for(0.03) is None                      # a prism: its top face, tips at 5 mm
    assert PickConfig(object="pear", outline_height=0.012).outline_height_for(0.03) == 0.012
    assert mug.margin == pytest.approx(1e-4) and PickConfig(object="duck").margin == pytest.approx(2e-3)


def _script(*args, tmp_path):
    env = dict(os.environ, CELL_MESH_DIR=str(tmp_path / "meshes"))
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "mesh_to_contour.py"), *args],
                          capture_output=True, text=True, timeout=120, env=env, cwd=str(ROOT))


def test_mesh_to_contour_writes_the_planners_outline(tmp_path, monkeypatch):
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path / "meshes"))
    out_low, out_high = tmp_path / "mug.contour.json", tmp_path / "mug-top.contour.json"
    r = _script("mug", str(out_low), tmp_path=tmp_path)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert "60.0 mm tall" in r.stdout and "slab above 18.0 mm" in r.stdout      # 30 % of its height
    r = _script("mug", str(out_high), "--outline-height", "0.057", tmp_path=tmp_path)
    assert r.returncode == 0, r.stderr
    part = load_part("mug")
    low, high = load_contour(out_low), load_contour(out_high)
    assert low.area == pytest.approx(_slab_area(part, 0.3 * part.height), rel=0.03)
    span = [float(np.ptp(c.sample(32)[1], axis=0).max()) for c in (low, high)]
    assert span[0] > 0.065 and span[1] < 0.055                          # the handle (73 mm) is in the low one only


@pytest.mark.parametrize("args,msg", [
    ((str(ROOT / "data" / "meshes" / "bracket.stl"), "{tmp}/b.json"), "scale 0.001"),
    (("random_urdfs/001", "{tmp}/missing/m.json"), "does not exist"),
    (("random_urdfs/001", "{tmp}/m.json", "--outline-height", "0.2"), "no part of it is higher"),
])
def test_mesh_to_contour_bad_input_is_one_line(tmp_path, args, msg):
    r = _script(*[a.replace("{tmp}", str(tmp_path)) for a in args], tmp_path=tmp_path)
    assert r.returncode == 2 and r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
    assert msg in r.stderr
