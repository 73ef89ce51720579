"""Small pose helpers shared by the simulator and the pipeline (numpy / scipy only).

Units: m, rad; quaternions (x, y, z, w); yaw about world z.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["yaw_quaternion", "pose_xyz_yaw"]


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by ``yaw`` radians about world z."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def pose_xyz_yaw(position, quaternion) -> np.ndarray:
    """(x, y, z, yaw) of a frame whose z axis points up (yaw from the x axis; m, rad)."""
    R = Rotation.from_quat(quaternion).as_matrix()
    return np.array([position[0], position[1], position[2], math.atan2(R[1, 0], R[0, 0])])
