"""Pure-numpy kinematic model of a URDF serial chain (no PyBullet): FK, Jacobian, damped least-squares IK.

:class:`UrdfKinematics` walks the URDF from its root link to one link (default the gripper ``tcp``),
folds every fixed joint (and any locked movable joint) into constant transforms, and keeps the named
revolute / continuous joints as the variables. It is duck-type compatible with
:class:`cell.sim.robot.Kinematics` (``lower``, ``upper``, ``fk``, ``jacobian``, ``ik_call``, ``close``), so
:class:`cell.pipeline.motion.IKSolver` runs on it unchanged, but it never imports PyBullet (it is meant for
fake arms and real-hardware drivers).

Frames and units: metres, radians, quaternions (x, y, z, w); poses are in the world frame, the URDF
root link placed at ``base_position`` / ``base_orientation`` (the same base pose PyBullet's
``loadURDF`` is given). The pose of a link is its URDF link frame (PyBullet's ``worldLinkFrame``).
Checked against PyBullet (tests/cell/test_kinematics.py): FK equals its double-precision link frames to
about 1e-15 (``cell.sim.robot.Kinematics.fk`` returns getLinkState's float32-computed frame, about 1e-7 off);
the Jacobian here is in the WORLD frame, PyBullet's calculateJacobian in the fixed base's frame.

Implementation: each variable joint axis ``a`` is written as ``A Rz(q) A^T`` with a constant rotation
``A`` taking z to ``a``; ``A`` and ``A^T`` are folded into the neighbouring constant transforms, so the
chain is ``C_0 Rz(q_1) C_1 ... Rz(q_n) C_n`` and FK is n batched 4x4 products (``q`` may be (n,) or (N, n)).
"""
from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping, Sequence

import numpy as np
import yourdfpy
from yourdfpy.urdf import Robot as _URDFRobot

from cell.core.gripper_params import ARM_JOINTS, GripperParams
from cell.sim.gripper_model import build_robot, cached_urdf
from cell.sim.rotations import matrix_to_quaternion, quaternion_of_matrix, quaternion_to_matrix

__all__ = ["UrdfKinematics", "TCP_LINK", "matrix_to_quaternion", "quaternion_to_matrix"]

log = logging.getLogger(__name__)

#: the tool centre point link of the robot URDF (same name as ``cell.sim.robot.TCP_LINK``)
TCP_LINK = "tcp"

_VARIABLE_TYPES = ("revolute", "continuous")
#: cos(q + _ROT_PHASE) = [[cos q, -sin q], [sin q, cos q]]
_ROT_PHASE = np.array([[0.0, 0.5 * math.pi], [-0.5 * math.pi, 0.0]])
_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0




def _axis_frame(axis: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) whose z column is the unit ``axis`` (exactly I for +z, exactly diag(1,-1,-1) for -z)."""
    if axis[0] == 0.0 and axis[1] == 0.0:
        return np.eye(3) if axis[2] > 0 else np.diag([1.0, -1.0, -1.0])
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, axis)
    s, c = np.linalg.norm(v), float(axis[2])
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]]) / s
    ang = math.atan2(s, c)
    return np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * (K @ K)


def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


def _homogeneous(R: np.ndarray | None = None, t=None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


# --------------------------------------------------------------------------------------- URDF
def _load_robot(urdf) -> tuple[_URDFRobot, str]:
    """The yourdfpy Robot of a URDF path, a yourdfpy.URDF or a yourdfpy Robot, and a label for messages."""
    if isinstance(urdf, _URDFRobot):
        return urdf, f"robot {urdf.name!r}"
    if isinstance(urdf, yourdfpy.URDF):
        return urdf.robot, f"robot {urdf.robot.name!r}"
    if not isinstance(urdf, (str, os.PathLike)):
        raise ValueError(f"urdf must be a file path, a yourdfpy.URDF or a yourdfpy Robot, got {type(urdf).__name__}")
    if not os.path.isfile(urdf):
        raise ValueError(f"URDF file {os.fspath(urdf)!r} does not exist")
    u = yourdfpy.URDF.load(os.fspath(urdf), load_meshes=False, build_scene_graph=False,
                           build_collision_scene_graph=False, load_collision_meshes=False)
    return u.robot, f"URDF {os.fspath(urdf)!r}"


def _chain_to(robot: _URDFRobot, link: str, label: str) -> list:
    """Joints from the root link down to ``link`` (root first); ValueError on a missing link or a bad tree."""
    links = {lk.name for lk in robot.links}
    if link not in links:
        raise ValueError(f"{label} has no link {link!r} (links: {', '.join(sorted(links))})")
    parent_joint: dict[str, object] = {}
    for j in robot.joints:
        if j.child in parent_joint:
            raise ValueError(f"{label}: link {j.child!r} has more than one parent joint (not a tree)")
        if j.parent not in links or j.child not in links:
            raise ValueError(f"{label}: joint {j.name!r} connects unknown link(s) {j.parent!r} -> {j.child!r}")
        parent_joint[j.child] = j
    chain, cur, seen = [], link, {link}
    while cur in parent_joint:
        j = parent_joint[cur]
        chain.append(j)
        cur = j.parent
        if cur in seen:
            raise ValueError(f"{label}: the joints above link {link!r} form a cycle")
        seen.add(cur)
    return chain[::-1]


def _unit_axis(joint, label: str) -> np.ndarray:
    a = np.array([1.0, 0.0, 0.0]) if joint.axis is None else np.asarray(joint.axis, dtype=float).reshape(3)
    n = float(np.linalg.norm(a))
    if not (math.isfinite(n) and n > 1e-12):
        raise ValueError(f"{label}: joint {joint.name!r} has a zero or non-finite axis {joint.axis!r}")
    return a / n


def _limit(joint, field: str) -> float:
    v = getattr(joint.limit, field, None) if joint.limit is not None else None
    return math.nan if v is None else float(v)


# --------------------------------------------------------------------------------------- the model
class UrdfKinematics:
    """FK / Jacobian / IK of one link of a URDF serial chain, in pure numpy.

    urdf_path: URDF file (or a yourdfpy.URDF / yourdfpy Robot). base_position (m), base_orientation
    (quaternion x, y, z, w): world pose of the URDF root link. link: the frame solved for. joints: names
    of the variable joints, in the order of ``q``; each must be a revolute or continuous joint on the chain
    from the root to ``link``. locked: values (rad or m) at which other movable joints on that chain are
    held (a movable chain joint that is neither in ``joints`` nor in ``locked`` raises ValueError).

    Attributes: ``joint_names``, ``lower`` / ``upper`` (rad, the URDF limits; (-pi, pi) for continuous
    joints), ``velocity_limits`` (rad/s) and ``effort_limits`` (N m) (NaN where the URDF gives none),
    ``link_name``, ``root_link``, ``base_transform`` (4, 4).
    """

    def __init__(self, urdf_path, base_position: Sequence[float] = (0.0, 0.0, 0.0),
                 base_orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0), link: str = TCP_LINK,
                 joints: Sequence[str] = ARM_JOINTS, locked: Mapping[str, float] | None = None):
        robot, label = _load_robot(urdf_path)
        base_position = np.asarray(base_position, dtype=float)
        if base_position.shape != (3,) or not np.all(np.isfinite(base_position)):
            raise ValueError(f"base_position must be 3 finite numbers (m), got {base_position!r}")
        names = tuple(joints) if not isinstance(joints, str) else (joints,)
        if not names or len(set(names)) != len(names):
            raise ValueError(f"joints must be distinct joint names, got {names!r}")
        locked = dict(locked or {})
        all_joints = {j.name: j for j in robot.joints}
        unknown = [n for n in list(names) + list(locked) if n not in all_joints]
        if unknown:
            raise ValueError(f"{label} has no joint(s) {unknown}")
        if set(names) & set(locked):
            raise ValueError(f"joint(s) {sorted(set(names) & set(locked))} are both variable and locked")
        chain = _chain_to(robot, link, label)
        on_chain = {j.name for j in chain}
        off = [n for n in names if n not in on_chain]
        if off:
            root = chain[0].parent if chain else link
            raise ValueError(f"joint(s) {off} are not on the chain from root {root!r} to link {link!r}")
        for n in names:
            if all_joints[n].type not in _VARIABLE_TYPES:
                raise ValueError(f"joint {n!r} is {all_joints[n].type}: only revolute/continuous joints can be "
                                 f"variables")

        self.base_transform = _homogeneous(quaternion_to_matrix(base_orientation), base_position)
        self.joint_names = names
        self.link_name = link
        self.root_link = chain[0].parent if chain else link
        self.n = len(names)
        # constant transforms between the variable joints (chain order), with the axis frames folded in
        consts, order, C = [], [], self.base_transform.copy()
        for j in chain:
            C = C @ np.asarray(j.origin if j.origin is not None else np.eye(4), dtype=float)
            if j.name in names:
                A = _homogeneous(_axis_frame(_unit_axis(j, label)))
                consts.append(C @ A)
                order.append(names.index(j.name))
                C = A.T.copy()
            elif j.type == "fixed":
                continue
            elif j.name in locked:
                v = float(locked[j.name])
                if j.type in _VARIABLE_TYPES:
                    C = C @ _homogeneous(_rotation_about(_unit_axis(j, label), v))
                elif j.type == "prismatic":
                    C = C @ _homogeneous(t=v * _unit_axis(j, label))
                else:
                    raise ValueError(f"joint {j.name!r} is {j.type}: it cannot be locked at one value")
            else:
                raise ValueError(f"joint {j.name!r} ({j.type}) on the chain to {link!r} is movable but neither "
                                 f"in joints nor locked")
        consts.append(C)
        self._X0 = np.array(consts)                # (n + 1, 4, 4): C_{k-1} A_k, then A_n^T ... to the link
        self._C01 = self._X0[:-1, :, :2].copy()    # (n, 4, 2): the columns Rz(q_k) mixes
        self._order = np.array(order, dtype=int)   # chain position k -> index in q
        self._chain_order_is_q = bool(np.all(self._order == np.arange(self.n)))
        self._inverse_order = np.argsort(self._order)

        lo, hi, vel, eff = (np.empty(self.n) for _ in range(4))
        for i, n in enumerate(names):
            j = all_joints[n]
            if j.type == "continuous":
                lo[i], hi[i] = -math.pi, math.pi
            else:
                lo[i], hi[i] = _limit(j, "lower"), _limit(j, "upper")
                if not (math.isfinite(lo[i]) and math.isfinite(hi[i]) and lo[i] < hi[i]):
                    raise ValueError(f"{label}: revolute joint {n!r} needs finite limits lower < upper, "
                                     f"got [{lo[i]}, {hi[i]}]")
            vel[i], eff[i] = _limit(j, "velocity"), _limit(j, "effort")
        self.lower, self.upper = lo, hi
        self.velocity_limits, self.effort_limits = vel, eff
        log.debug("UrdfKinematics: %s, %d joints root %r -> %r", label, self.n, self.root_link, link)

    @classmethod
    def for_gripper(cls, params: GripperParams | None = None, base_position: Sequence[float] = (0.0, 0.0, 0.0),
                    base_yaw: float = 0.0, link: str = TCP_LINK) -> UrdfKinematics:
        """The iiwa + gripper robot (URDF built and cached by :mod:`cell.sim.gripper_model`) with its base at
        ``base_position`` (m, default the simulation's ``ROBOT_BASE``) turned by ``base_yaw`` (rad) about z."""
        path = cached_urdf(build_robot(params if params is not None else GripperParams()))
        if not math.isfinite(base_yaw):
            raise ValueError(f"base_yaw must be a finite angle (rad), got {base_yaw!r}")
        return cls(path, base_position, (0.0, 0.0, math.sin(base_yaw / 2), math.cos(base_yaw / 2)), link=link)

    # ------------------------------------------------------------------ core
    def _q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.ndim not in (1, 2) or q.shape[-1] != self.n:
            raise ValueError(f"q must have shape ({self.n},) or (N, {self.n}) (rad), got shape {q.shape}")
        if not math.isfinite(q.sum()):
            raise ValueError(f"q must be finite joint angles (rad), got {q!r}")
        return q

    def _cumulative(self, q: np.ndarray) -> np.ndarray:
        """Frames (n + 1, ..., 4, 4) (chain axis first): entry k < n is the world frame of variable joint k
        (chain order) rotated by its angle (z = the joint axis, origin on it); entry n is the link frame.
        Prefix products of [C_0 Rz(q_1), ..., C_{n-1} Rz(q_n), C_n] by a parallel (Hillis-Steele) scan:
        ceil(log2(n + 1)) batched matrix products instead of n."""
        qc = q if self._chain_order_is_q else q[..., self._order]
        W = np.cos(qc.T[..., None, None] + _ROT_PHASE)                   # (n, ..., 2, 2): [[c, -s], [s, c]]
        if qc.ndim == 1:
            X = self._X0.copy()
            X[:-1, :, :2] = self._C01 @ W                                 # C_{k-1} A_k Rz(q_k): columns 0, 1
        else:
            X = np.broadcast_to(self._X0[:, None], (self.n + 1, qc.shape[0], 4, 4)).copy()
            X[:-1, :, :, :2] = self._C01[:, None] @ W
        d, m = 1, self.n + 1
        while d < m:
            X[d:] = X[:-d] @ X[d:]
            d *= 2
        return X

    def _jacobian_from(self, F: np.ndarray) -> np.ndarray:
        z = F[:-1, ..., :3, 2]                                      # (n, ..., 3) world joint axes
        d = F[-1, ..., :3, 3] - F[:-1, ..., :3, 3]                  # link origin minus joint origins
        Jt = np.empty(z.shape[:-1] + (6,))                          # one row per joint (chain order)
        Jt[..., :3] = np.einsum("ijk,...j,...k->...i", _LEVI_CIVITA, z, d)     # z x d
        Jt[..., 3:] = z
        if not self._chain_order_is_q:
            Jt = Jt[self._inverse_order]
        return Jt.T.copy() if Jt.ndim == 2 else Jt.transpose(1, 2, 0).copy()

    # ------------------------------------------------------------------ public
    def fk_matrix(self, q) -> np.ndarray:
        """World transform(s) (4, 4) or (N, 4, 4) of the link at joints ``q`` (n,) or (N, n) (rad)."""
        return self._cumulative(self._q(q))[-1]

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the link at joints ``q`` (n,) (or (N, n)): position (3,) (m) and quaternion (4,)
        (x, y, z, w, w >= 0) (or (N, 3), (N, 4))."""
        T = self.fk_matrix(q)
        if T.ndim == 2:
            return T[:3, 3].copy(), np.array(quaternion_of_matrix(T[:3, :3]))
        return T[..., :3, 3].copy(), matrix_to_quaternion(T[..., :3, :3])

    def jacobian(self, q) -> np.ndarray:
        """World-frame Jacobian (6, n) (or (N, 6, n)) of the link origin at joints ``q``: rows linear velocity
        (m/rad) then angular velocity (rad/rad), columns in the order of ``joint_names``."""
        return self._jacobian_from(self._cumulative(self._q(q)))

    def ik_call(self, position, quaternion, q_start, max_iterations: int = 200,
                residual: float = 1e-6) -> np.ndarray:
        """One Levenberg-Marquardt (damped least-squares) solve for the link pose ``position`` (m, world) /
        ``quaternion`` (x, y, z, w) started from ``q_start`` (n,): joints (n,) (rad), not wrapped and not
        limit-checked (the contract of ``cell.sim.robot.Kinematics.ik_call``).

        The error is (target - current position, rotation vector of R_target R^T) in the world frame; the
        solve stops when both norms are <= ``residual`` (m, rad) or after ``max_iterations`` FK evaluations,
        returning the best configuration seen."""
        p_t = np.asarray(position, dtype=float)
        if p_t.shape != (3,) or not np.all(np.isfinite(p_t)):
            raise ValueError(f"IK position must be 3 finite numbers (m), got {position!r}")
        R_t = quaternion_to_matrix(quaternion)
        q = self._q(q_start).copy()
        if q.ndim != 1:
            raise ValueError(f"q_start must have shape ({self.n},), got {q.shape}")
        if not (int(max_iterations) >= 1 and residual > 0):
            raise ValueError("ik_call needs max_iterations >= 1 and residual > 0")

        def error(F):
            T = F[-1]
            e = np.empty(6)
            e[:3] = p_t - T[:3, 3]
            x, y, z, w = quaternion_of_matrix(R_t @ T[:3, :3].T)       # w >= 0: angle in [0, pi]
            v = math.sqrt(x * x + y * y + z * z)
            f = 2.0 * math.atan2(v, w) / v if v > 1e-300 else 2.0
            e[3:] = (f * x, f * y, f * z)
            return e

        F = self._cumulative(q)
        e = error(F)
        cost = float(e @ e)
        lam, eye6 = 1e-4, np.eye(6)
        for _ in range(int(max_iterations) - 1):
            if math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2) <= residual and \
                    math.sqrt(e[3] ** 2 + e[4] ** 2 + e[5] ** 2) <= residual:
                break
            J = self._jacobian_from(F)
            dq = J.T @ np.linalg.solve(J @ J.T + lam * eye6, e)
            big = float(np.max(np.abs(dq)))
            if big > 0.5:                                             # trust region: at most 0.5 rad a step
                dq *= 0.5 / big
            q_new = q + dq
            F_new = self._cumulative(q_new)
            e_new = error(F_new)
            cost_new = float(e_new @ e_new)
            if cost_new < cost:
                q, F, e, cost = q_new, F_new, e_new, cost_new
                lam = max(lam * 0.1, 1e-12)
            else:
                lam = min(lam * 10.0, 1e4)
        return q

    def close(self) -> None:
        """Nothing to release (interface compatibility with ``cell.sim.robot.Kinematics``)."""

    def __repr__(self) -> str:
        return f"UrdfKinematics({self.root_link!r} -> {self.link_name!r}, {self.n} joints)"
