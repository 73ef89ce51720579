"""Quaternion helpers of cell/sim, one of each (numpy and math only: importing this module is cheap).

Quaternions are (x, y, z, w), as PyBullet's. A rotation about z by an angle is
:func:`cell.core.frames.yaw_quaternion`. Matrix to quaternion has three hand-written versions, each on a
path whose recorded numbers depend on its last bits (they differ in them from each other and from scipy's
Rotation): :func:`matrix_to_quaternion` (batched Shepperd, cell.sim.kinematics' batched FK),
:func:`quaternion_of_matrix` (scalar Shepperd, its single FK and IK) and :func:`quat_from_matrix` (the
inertial frames of spawned mesh parts).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["quaternion_to_matrix", "matrix_to_quaternion", "quaternion_of_matrix", "quat_from_matrix"]


def quaternion_to_matrix(quaternion, normalise: bool = True) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w) (normalised here; zero raises ValueError).

    ``normalise=False``: the quaternion is taken as a unit one, unchecked (the factor 2 instead of 2 / |q|^2,
    as the stable-pose choice of cell.sim.parts has always computed it: its numbers are recorded so)."""
    x, y, z, w = np.asarray(quaternion, dtype=float).reshape(4)
    if not normalise:
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    n = x * x + y * y + z * z + w * w
    if not (math.isfinite(n) and n > 1e-12):
        raise ValueError(f"quaternion must be finite and non-zero, got {quaternion!r}")
    s = 2.0 / n
    return np.array([[1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
                     [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
                     [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)]])


def matrix_to_quaternion(R) -> np.ndarray:
    """Unit quaternions (..., 4) (x, y, z, w), w >= 0, of rotation matrices (..., 3, 3) (Shepperd's method:
    the branch with the largest diagonal term, accurate everywhere including 180-degree rotations)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    d21, s21 = R[..., 2, 1] - R[..., 1, 2], R[..., 2, 1] + R[..., 1, 2]
    d02, s02 = R[..., 0, 2] - R[..., 2, 0], R[..., 0, 2] + R[..., 2, 0]
    d10, s10 = R[..., 1, 0] - R[..., 0, 1], R[..., 1, 0] + R[..., 0, 1]
    # candidate (unnormalised) quaternions, each accurate when its leading term is large
    cand = np.stack([
        np.stack([1 + m00 - m11 - m22, s10, s02, d21], axis=-1),
        np.stack([s10, 1 - m00 + m11 - m22, s21, d02], axis=-1),
        np.stack([s02, s21, 1 - m00 - m11 + m22, d10], axis=-1),
        np.stack([d21, d02, d10, 1 + m00 + m11 + m22], axis=-1),
    ], axis=-2)
    k = np.argmax(np.stack([m00, m11, m22, m00 + m11 + m22], axis=-1), axis=-1)
    q = np.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def quaternion_of_matrix(R) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w >= 0, of one rotation matrix (3, 3) (scalar Shepperd, fast for one)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist() if isinstance(R, np.ndarray) else R
    tr = m00 + m11 + m22
    if tr >= m00 and tr >= m11 and tr >= m22:
        x, y, z, w = m21 - m12, m02 - m20, m10 - m01, 1 + tr
    elif m00 >= m11 and m00 >= m22:
        x, y, z, w = 1 + m00 - m11 - m22, m10 + m01, m02 + m20, m21 - m12
    elif m11 >= m22:
        x, y, z, w = m10 + m01, 1 - m00 + m11 - m22, m21 + m12, m02 - m20
    else:
        x, y, z, w = m02 + m20, m21 + m12, 1 - m00 - m11 + m22, m10 - m01
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0:
        n = -n
    return x / n, y / n, z / n, w / n


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) quaternion of a proper rotation matrix (half-angle square roots with copied signs).

    Kept beside the Shepperd versions above, from which it differs in the last bits for most matrices (as
    scipy's Rotation does): it gives the inertial-frame orientation of every spawned mesh part
    (cell.sim.objects.spawn_mesh, the settle of cell.sim.parts), so the recorded runs depend on its bits."""
    w = np.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    x = np.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2.0
    y = np.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2.0
    z = np.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2.0
    x = np.copysign(x, R[2, 1] - R[1, 2])
    y = np.copysign(y, R[0, 2] - R[2, 0])
    z = np.copysign(z, R[1, 0] - R[0, 1])
    q = np.array([x, y, z, w])
    return tuple(float(a) for a in q / np.linalg.norm(q))
