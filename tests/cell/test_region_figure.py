"""The tolerance-region figure's rows per disturbance level (cell.experiments.plots): the map swept by a row's
displacement envelope follows the envelope's rule, and each level gets its own row."""
from __future__ import annotations

import numpy as np
import pytest

from cell.experiments.plots import _disturbance_key, _row_envelope, _swept_map, plot_tolerance_region


def _disc_map(n=61, r_cells=12, h=1e-4):
    g = (np.arange(n) - n // 2) * h
    X, Y = np.meshgrid(g, g, indexing="xy")
    codes = np.where(np.hypot(X, Y) <= r_cells * h + 1e-12, 0, 3).astype(np.int8)
    return codes, g


def test_a_region_swept_by_a_disc_shrinks_by_its_radius_and_a_landing_anywhere_wins():
    codes, g = _disc_map()
    h = g[1] - g[0]
    a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    disc = np.vstack([[0.0, 0.0]] + [np.c_[f * 4 * h * np.cos(a), f * 4 * h * np.sin(a)] for f in (0.5, 1.0)])
    out = _swept_map(codes, g, disc)
    X, Y = np.meshgrid(g, g, indexing="xy")
    r = np.hypot(X, Y) / h
    assert (out[r <= 7.5] == 0).all()                  # 12 - 4 cells, a half-cell rounding margin
    assert (out[r >= 8.6] == 3).all()                  # every other cell sweeps a finger landing
    assert (_swept_map(codes, g, np.zeros((1, 2))) == codes).all()


def test_a_segment_sweeps_along_its_axis_only_and_the_grid_edge_counts_as_an_escape():
    codes = np.zeros((41, 41), np.int8)
    g = (np.arange(41) - 20) * 1e-4
    seg = np.c_[np.linspace(-5e-4, 5e-4, 11), np.zeros(11)]           # +-5 cells along x
    out = _swept_map(codes, g, seg)
    assert (out[:, 5:36] == 0).all()
    assert (out[:, :5] == 2).all() and (out[:, 36:] == 2).all()       # beyond the grid: escapes
    codes[20, 20] = 1                                                  # one other-grasp cell
    out = _swept_map(codes, g, seg)
    assert (out[20, 15:26] == 1).all() and out[20, 14] == 0 and out[19, 20] == 0


def _rec(vib, env=None, d=(0.0, 0.0, 0.0)):
    return {"strategy": "caging", "seed": 0, "observed": "grasped-predicted", "observed_class": "predicted-grasp",
            "agree": True, "plan_key": "k", "spec": {"vibration": vib},
            "disturbance": {"vibration": vib, "effective_displacement": list(d)},
            "prediction": {"envelope": env, "uncertain": False}}


def test_each_disturbance_level_gets_its_own_row_and_envelope(tmp_path):
    env = {"direction": 0.5, "shake_lo_mm": -2.0, "shake_hi_mm": 2.1, "push_mm": 0.0, "radius_mm": 2.1}
    recs = [_rec({}), _rec({"amplitude": 0.002, "frequency": 5.0}, env),
            _rec({"amplitude": 0.004, "frequency": 5.0}, dict(env, direction=1.0)),
            _rec({"amplitude": 0.004, "frequency": 5.0}, dict(env, direction=2.0, radius_mm=4.5))]
    assert len({_disturbance_key(r) for r in recs}) == 3 and _disturbance_key(recs[0]) == ""
    pts, label = _row_envelope(recs[1:2])
    assert "along 29 deg" in label
    assert np.allclose(pts[[0, -1]], [[-2e-3 * np.cos(0.5), -2e-3 * np.sin(0.5)],
                                      [2.1e-3 * np.cos(0.5), 2.1e-3 * np.sin(0.5)]])
    pts, label = _row_envelope(recs[2:])              # two axes: the any-axis disc of the larger radius
    assert "disc of 4.50 mm" in label and np.hypot(*pts.T).max() == pytest.approx(4.5e-3)
    assert _row_envelope(recs[:1]) is None
    codes, g = _disc_map()
    maps = {"k": {"grid": g, "caging": codes, "tolerance_xy": 1e-3, "tolerance": 8e-4}}
    import matplotlib.image
    one = plot_tolerance_region(recs[:1], maps, tmp_path / "one.png", "t")
    three = plot_tolerance_region(recs, maps, tmp_path / "three.png", "t")
    h1, h3 = matplotlib.image.imread(one).shape[0], matplotlib.image.imread(three).shape[0]
    assert h3 > 2.2 * h1 * 0.8                          # three rows against one
