"""cell.sim.rotations: the quaternion helpers of cell/sim agree with each other and with scipy (to rounding)."""
import numpy as np
from scipy.spatial.transform import Rotation

from cell.core.frames import yaw_quaternion
from cell.sim.rotations import matrix_to_quaternion, quat_from_matrix, quaternion_of_matrix, quaternion_to_matrix


def _same(q, r):
    q, r = np.asarray(q), np.asarray(r)
    return min(np.abs(q - r).max(), np.abs(q + r).max())


def test_the_helpers_agree_to_rounding():
    rot = Rotation.random(500, random_state=5)
    R, Q = rot.as_matrix(), rot.as_quat()
    batched = matrix_to_quaternion(R)
    for k in range(len(R)):
        assert _same(quaternion_of_matrix(R[k]), Q[k]) < 1e-14
        assert _same(quat_from_matrix(R[k]), Q[k]) < 1e-12
        assert _same(batched[k], Q[k]) < 1e-14
        assert np.abs(quaternion_to_matrix(Q[k]) - R[k]).max() < 1e-14
        assert np.abs(quaternion_to_matrix(Q[k], normalise=False) - R[k]).max() < 1e-14
    assert np.abs(quaternion_to_matrix(2 * Q[0]) - R[0]).max() < 1e-14


def test_yaw_quaternion_is_the_rotation_about_z():
    for yaw in np.linspace(-4, 4, 17):
        assert np.abs(quaternion_to_matrix(yaw_quaternion(yaw)) - Rotation.from_euler("z", yaw).as_matrix()).max() < 1e-15
