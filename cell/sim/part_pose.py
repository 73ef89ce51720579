"""Posing a part (cell.sim.parts) on the table: the stable resting pose of its convex hull, the settle in a
private simulator, and the convex pieces moved into the rest frame.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cell.core.part_specs import PartError
from cell.sim.rotations import quaternion_to_matrix

__all__ = ["stable_rotation", "settle", "frame_pieces"]


def stable_rotation(hull, com: np.ndarray, orient, name: str) -> tuple[np.ndarray, float]:
    """Rotation (3, 3) of the chosen stable pose and its probability: the most probable pose, or with an
    intended orientation the stable pose whose down direction is nearest to the orientation's."""
    import trimesh

    try:
        Ts, probs = trimesh.poses.compute_stable_poses(hull, center_mass=com, sigma=0.0, n_samples=1)
    except Exception as exc:
        raise PartError(f"{name}: no stable resting pose found ({str(exc).splitlines()[0] if str(exc) else exc})") \
            from None
    if len(Ts) == 0:
        raise PartError(f"{name}: the part has no stable resting pose on a table")
    Rs = [np.asarray(T)[:3, :3] for T in Ts]
    if orient is None:
        k = int(np.argmax(probs))
    elif orient == "flat":                 # the lowest-profile stable pose (ties: the more probable)
        hz = [float(np.ptp(hull.vertices @ R.T, axis=0)[2]) for R in Rs]
        k = int(min(range(len(Rs)), key=lambda i: (round(hz[i], 4), -probs[i])))
    else:
        R0 = quaternion_to_matrix(orient, normalise=False)
        down = R0.T @ np.array([0.0, 0.0, -1.0])     # file-frame direction meant to point down
        k = int(np.argmax([(R.T @ np.array([0.0, 0.0, -1.0])) @ down for R in Rs]))
        # keep the intended yaw: the stable pose's rotation composed so that it is nearest to R0
        Rk = Rs[k]
        M = R0 @ Rk.T
        yaw = math.atan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])
        c, s = math.cos(yaw), math.sin(yaw)
        Rs[k] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ Rk
    return Rs[k], float(probs[k])


def settle(collision_obj: Path, com: np.ndarray, inertia: np.ndarray, seconds: float = 1.0) -> tuple[np.ndarray, float, float]:
    """Drop the part (rest frame, 0.5 mm above a plane) in a private PyBullet client and let it settle.
    ``inertia``: the inertia tensor about the COM (kg m^2) for a mass of 0.1 kg. Returns (R, speed, spin):
    the settled rotation of the rest frame (3, 3) and the final linear (m/s) and angular (rad/s) speeds."""
    from cell.sim.objects import principal_axes_near
    from cell.sim.rotations import quat_from_matrix
    from cell.sim.simulator import Simulator  # imported on first use: it imports PyBullet

    # the Simulator's settings are the settle's: dt 1/240 s, 50 solver iterations, no substeps, g = -9.81
    with Simulator(time_step=1 / 240, solver_iterations=50, gravity=(0, 0, -9.81)) as sim:
        plane = sim.multi_body(0, sim.collision_shape(sim.GEOM_PLANE))
        sim.change_dynamics(plane, -1, lateralFriction=0.4, collisionMargin=1e-4)
        cs = sim.collision_shape(sim.GEOM_MESH, fileName=str(collision_obj))
        moments, axes = principal_axes_near(inertia)
        body = sim.multi_body(0.1, cs, -1, [0, 0, 5e-4], [0, 0, 0, 1], baseInertialFramePosition=com.tolist(),
                              baseInertialFrameOrientation=quat_from_matrix(axes))
        sim.change_dynamics(body, -1, lateralFriction=1.0, spinningFriction=0.0, rollingFriction=0.0, restitution=0.0,
                            localInertiaDiagonal=moments.tolist(), collisionMargin=1e-4)
        sim.step(int(round(seconds * 240)))
        pos, orn = sim.body_pose(body)
        info = sim.dynamics_info(body, -1)
        _, lorn = sim.multiply_transforms(pos, orn, *sim.invert_transform(info[3], info[4]))
        v, w = sim.body_velocity(body)
        R = np.array(sim.matrix_from_quaternion(lorn)).reshape(3, 3)
        return R, float(np.linalg.norm(v)), float(np.linalg.norm(w))


def frame_pieces(pieces, R: np.ndarray, com: np.ndarray):
    """Pieces rotated by R, shifted so the lowest point is at z = 0 and the COM over the origin; the
    rotated-shifted COM."""
    rot = [V @ R.T for V in pieces]
    c = R @ com
    zmin = min(float(V[:, 2].min()) for V in rot)
    shift = np.array([-c[0], -c[1], -zmin])
    return [V + shift for V in rot], c + shift
