"""3-D parts in the evaluation and the grip: the closing and lift forces a part gets by default, its tilt
measured from its resting pose, and its grasp judged by its full rigid motion (a tilted part carries the
outline at the fingers' height sideways, which its planar pose does not show)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cell.core.config import FORCE_LIMIT, PART_CLOSING_FORCE, ConfigError, PickConfig
from cell.pipeline.evaluate import back_mapping, tilt_since
from cell.pipeline.plan import PerceptionState


def test_a_prism_closes_and_lifts_with_the_force_limit_and_a_part_closes_gently():
    prism = PickConfig(object="pear")
    assert prism.closing_force == prism.lift_grip_force == FORCE_LIMIT
    part = PickConfig(object="teddy")
    assert part.closing_force == PART_CLOSING_FORCE < FORCE_LIMIT == part.lift_grip_force
    assert PickConfig(object="teddy", force_limit=30.0).lift_grip_force == 30.0    # never below the closing
    assert PickConfig(object="pear", force_limit=8.0).lift_grip_force == 8.0
    assert PickConfig(object="pear", lift_force=40.0).lift_grip_force == 40.0
    with pytest.raises(ConfigError, match="lift_force"):
        PickConfig(lift_force=-1.0)


def _state(pos, quat, mode="slab"):
    per = SimpleNamespace(mode=mode)
    return PerceptionState(per, None, (pos[0], pos[1], 0.0), 0.0, (tuple(pos), tuple(quat)))


def test_tilt_is_measured_from_the_resting_pose_and_a_yaw_is_no_tilt():
    rest = Rotation.from_euler("x", 70, degrees=True)          # a part resting on its side
    st = _state((0.5, 0.0, 0.02), rest.as_quat())
    turned = Rotation.from_euler("z", 40, degrees=True) * rest  # turned about the table's z only
    assert tilt_since(st, turned.as_quat()) == pytest.approx(0.0, abs=1e-9)
    tipped = Rotation.from_euler("y", 12, degrees=True) * rest
    assert tilt_since(st, tipped.as_quat()) == pytest.approx(12.0, abs=1e-9)
    # without a resting pose: from upright (the old measure, 70 deg for the resting part itself)
    bare = PerceptionState(SimpleNamespace(mode="slab"), None, None, 0.0)
    assert tilt_since(bare, rest.as_quat()) == pytest.approx(70.0, abs=1e-9)


def test_a_tilted_part_carries_its_points_back_by_its_full_rigid_motion():
    p0, q0 = np.array([0.55, 0.0, 0.03]), Rotation.from_euler("z", 20, degrees=True)
    st = _state(p0, q0.as_quat())
    # the part then tips 10 deg about the x axis through its centre of mass and shifts 4 mm along y
    R = Rotation.from_euler("x", 10, degrees=True)
    p1, q1 = p0 + [0.0, 0.004, 0.0], R * q0
    hw = SimpleNamespace(truth=SimpleNamespace(object_state=lambda: (p1, q1.as_quat())))
    back = back_mapping(hw, st)
    # a point on the part 20 mm beside and 15 mm below its centre of mass, where it is now
    local = np.array([0.0, 0.02, -0.015])
    now = p1 + R.apply(local)
    np.testing.assert_allclose(back(now[None])[0], (p0 + local)[:2], atol=1e-12)
    # the planar pose alone would misplace it by the tilt's sideways shift (about 2.6 mm here)
    planar = now[:2] - (p1 - p0)[:2]
    assert np.linalg.norm(planar - (p0 + local)[:2]) > 2e-3
    # a prism (top-face perception) keeps the planar motion
    assert back_mapping(hw, _state(p0, q0.as_quat(), mode="top")) is None
    assert back_mapping(SimpleNamespace(truth=None), st) is None
