"""Small pose helpers shared by the simulator and the pipeline (numpy / scipy only).

Units: m, rad; quaternions (x, y, z, w); yaw about world z. Planar rigid motions are (x, y, theta):
a point p goes to R(theta) p + (x, y).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["yaw_quaternion", "pose_xyz_yaw", "planar_rot", "planar_apply", "planar_inverse", "planar_compose",
           "wrap_angle"]


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by ``yaw`` radians about world z."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def pose_xyz_yaw(position, quaternion) -> np.ndarray:
    """(x, y, z, yaw) of a frame whose z axis points up (yaw from the x axis; m, rad)."""
    R = Rotation.from_quat(quaternion).as_matrix()
    return np.array([position[0], position[1], position[2], math.atan2(R[1, 0], R[0, 0])])


def planar_rot(th: float) -> np.ndarray:
    """2x2 rotation matrix by ``th`` (rad)."""
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def wrap_angle(a):
    """Angles wrapped into [-pi, pi) (rad)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def planar_apply(T, pts) -> np.ndarray:
    """Points (k, 2) through the planar rigid motion T = (x, y, theta)."""
    return np.asarray(pts, dtype=float) @ planar_rot(T[2]).T + np.asarray(T[:2])


def planar_inverse(T) -> tuple[float, float, float]:
    """The inverse of the planar rigid motion T."""
    t = -planar_rot(-T[2]) @ np.asarray(T[:2])
    return float(t[0]), float(t[1]), -float(T[2])


def planar_compose(A, B) -> tuple[float, float, float]:
    """A after B (A o B)."""
    t = planar_rot(A[2]) @ np.asarray(B[:2]) + np.asarray(A[:2])
    return float(t[0]), float(t[1]), float(A[2] + B[2])
