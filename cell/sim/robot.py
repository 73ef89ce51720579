"""The arm and the one-parameter gripper in simulation.

* :class:`SimGripper`: the gripper part of a loaded body. ONE actuated finger joint (the driver,
  ``GripperParams.driver()``); every other moving finger joint is tied to it by a PyBullet JOINT_GEAR
  constraint (PyBullet ignores ``<mimic>``) and has its default motor disabled, so a blocked finger
  stops all of them. sigma is driven by POSITION_CONTROL at a capped speed and force. The finger
  contacts are springs (1e5 N/m, a compliant pad) with ERP 0.9 (see SimGripper: PyBullet's default rigid
  contact let the parallel-jaw bar sink up to 1.2 mm into the object; a stiffer spring launched prisms).
* :class:`Robot`: the KUKA LBR iiwa with the gripper on its flange, fixed base at ``ROBOT_BASE``.
* :class:`Kinematics`: a kinematic copy of the robot in a private DIRECT client (never stepped), for
  FK and IK without disturbing the simulation.
* :func:`load_gripper`: the gripper alone with a fixed palm (fingers-only trials).

Frames and units: metres, radians, quaternions (x, y, z, w), world frame unless stated. ``tcp`` is the
centre of the fingertip plane with the palm's axes (see :mod:`cell.sim.gripper_model`); with the tool
pointing down, tcp z is world +z and the tcp yaw is the planner's gripper angle theta (world frame).
"""
from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cell.core.config import ROBOT_BASE
from cell.core.frames import pose_xyz_yaw, yaw_quaternion
from cell.core.gripper_params import ARM_JOINTS, HOME_Q, PALM_LINK, TCP_LINK, GripperParams
from cell.sim.gripper_model import build_gripper, build_robot, cached_urdf
from cell.sim.simulator import Simulator, require_simulator

__all__ = ["SimGripper", "Robot", "Kinematics", "ContactPoint", "load_gripper", "HOME_Q", "joint_maps",
           "pose_xyz_yaw", "TCP_LINK", "PALM_LINK", "FINGER_CONTACT_STIFFNESS", "FINGER_CONTACT_ERP"]

log = logging.getLogger(__name__)

#: finger contacts (SimGripper): stiffness (N/m) and the fraction of a penetration corrected per step
FINGER_CONTACT_STIFFNESS = 1e5
FINGER_CONTACT_ERP = 0.9

#: load flags for gripper bodies: true cylinders (PyBullet otherwise turns URDF cylinders into polyhedra)
URDF_FLAGS = Simulator.URDF_USE_IMPLICIT_CYLINDER


def joint_maps(sim: Simulator, body: int) -> tuple[dict[str, int], dict[str, int]]:
    """(joint name -> joint index, link name -> link index) of a body; link index = its parent joint's
    (:meth:`Simulator.joint_maps`)."""
    return require_simulator(sim, "joint_maps").joint_maps(body)


@dataclass(frozen=True)
class ContactPoint:
    """One contact point of a finger (0-based) with another body.

    position: on the other body (world, m). normal: unit, from the other body toward the finger.
    distance: signed separation (m, negative = penetration). normal_force (N)."""

    finger: int
    body: int
    link: int
    position: tuple[float, float, float]
    normal: tuple[float, float, float]
    distance: float
    normal_force: float


class SimGripper:
    """The one-parameter gripper of a loaded body (``Robot.gripper`` or :func:`load_gripper`).

    sim, body: the simulator and the body holding the gripper links (palm, tcp, finger_k).
    params: the GripperParams the URDF was built from. sigma_init: opening set at construction
    (default sigma_max). finger_friction: lateral friction of the fingers (0 = frictionless contact;
    spinning and rolling friction are always 0). collision_margin: finger collision margin (m), None
    leaves PyBullet's default. gear_erp, gear_max_force (N): the JOINT_GEAR constraints.
    contact_stiffness (N/m), contact_erp: the finger contacts (see :meth:`set_contact_stiffness`);
    contact_stiffness None leaves PyBullet's rigid contact with the global contact ERP (0.2).

    Finger contact stiffness. PyBullet's iterative (PGS) solver does not converge within the cell's 50
    iterations when a light object (0.1 kg) is pinched between a heavy actuated finger (0.5 kg slide, 20 N)
    and a rigid one (the parallel-jaw fingers 1, 2 on fixed joints): what is left unsolved each step turns
    into penetration that the default contact ERP of 0.2 corrects only a fifth per step, so the fixed
    fingers sat 0.3-1.2 mm inside the object and the stall sigma was 0.4-1.3 mm below sigma_0 (peanut,
    pear, ellipse; 200 iterations removed it). A finger contact with ERP 0.9 cuts that residual to about
    0.1 mm and the sigma error to +0.1..+0.2 mm (table friction stops the object a hair early), as for the
    equilateral gripper (tests/cell/test_parallel_jaw.py). Its stiffness, 1e5 N/m (0.2 mm per 20 N: a
    compliant fingertip pad), was 1e7 N/m: that rigid a squeeze with friction made the solver launch
    concave prisms (compounds of convex pieces, 27-98 finger contact points at their seams) out of the
    fingers in the lift (the corpus' horse, logo and random-415 in the parallel jaw, blob-4 in the
    equilateral gripper); at 1e5 all four are held, at 1e6 only the horse.
    """

    def __init__(self, sim: Simulator, body: int, params: GripperParams, sigma_init: float | None = None,
                 finger_friction: float = 0.0, collision_margin: float | None = None,
                 gear_erp: float = 0.2, gear_max_force: float = 1000.0,
                 contact_stiffness: float | None = FINGER_CONTACT_STIFFNESS, contact_erp: float = FINGER_CONTACT_ERP):
        self.sim, self.body, self.params = sim, body, params
        self.planner = params.planner_gripper()
        joints, links = sim.joint_maps(body)
        missing = [n for n in [TCP_LINK] + [f.link for f in params.fingers()] if n not in links]
        if missing:
            raise ValueError(f"body {body} has no gripper link(s) {missing}: not built from these GripperParams")
        self.tcp_link = links[TCP_LINK]
        self.specs = params.fingers()
        self.finger_links = [links[f.link] for f in self.specs]
        drv = params.driver()
        self.driver = drv
        self.driver_joint = joints[drv.joint]
        self.moving = [f for f in self.specs if f.moving]
        self.moving_joints = [joints[f.joint] for f in self.moving]
        self.gears: list[int] = []
        for f, j in zip(self.moving, self.moving_joints):
            if f.index == drv.index:
                continue
            sim.joint_motor_control(body, j, sim.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0)
            cid = sim.create_constraint(body, self.driver_joint, body, j, sim.JOINT_GEAR, [1, 0, 0], [0, 0, 0],
                                        [0, 0, 0])
            # gear constraint: q_driver + ratio * q_follower = 0; ratio -1 means q_follower = q_driver
            sim.change_constraint(cid, gearRatio=-drv.gain / f.gain, erp=gear_erp, maxForce=gear_max_force)
            self.gears.append(cid)
        self.set_finger_friction(finger_friction)
        if collision_margin is not None:
            for link in self.finger_links:
                sim.change_dynamics(body, link, collisionMargin=float(collision_margin))
        if contact_stiffness is not None:
            self.set_contact_stiffness(contact_stiffness, contact_erp)
        self.reset_sigma(params.sigma_max if sigma_init is None else sigma_init)

    # ------------------------------------------------------------------ settings
    def set_finger_friction(self, mu: float) -> None:
        """Lateral friction of every finger (spinning and rolling friction 0). Contact friction in
        PyBullet is the product of both bodies' coefficients, so 0 gives frictionless fingers."""
        if not (math.isfinite(mu) and mu >= 0):
            raise ValueError(f"finger friction must be >= 0, got {mu!r}")
        for link in self.finger_links:
            self.sim.change_dynamics(self.body, link, lateralFriction=float(mu), spinningFriction=0.0,
                                     rollingFriction=0.0)

    def set_contact_stiffness(self, stiffness: float = FINGER_CONTACT_STIFFNESS, erp: float = FINGER_CONTACT_ERP) -> None:
        """Make every finger contact a stiff spring (``stiffness`` N/m) whose penetration the solver
        corrects by the fraction ``erp`` (0 < erp <= 1) per step at the simulator's time step dt.

        PyBullet maps contactStiffness k and contactDamping d of a link to the contact's
        ERP = k dt / (k dt + d) and CFM = 1 / (k dt + d); d is chosen here to give ``erp``. The other
        body keeps its own (rigid) contact: the combined stiffness is about k."""
        if not (math.isfinite(stiffness) and stiffness > 0):
            raise ValueError(f"finger contact stiffness must be a positive number of N/m, got {stiffness!r}")
        if not (math.isfinite(erp) and 0 < erp <= 1):
            raise ValueError(f"finger contact ERP must be in (0, 1], got {erp!r}")
        kdt = float(stiffness) * self.sim.time_step
        damping = kdt * (1.0 / erp - 1.0)
        for link in self.finger_links:
            # a call of its own: changeDynamics mixes up fields given together with collisionMargin
            self.sim.change_dynamics(self.body, link, contactStiffness=float(stiffness),
                                     contactDamping=float(damping))

    def _check_sigma(self, sigma: float) -> float:
        lo, hi = self.params.sigma_lower, self.params.sigma_max
        if not (isinstance(sigma, (int, float, np.floating)) and lo - 1e-12 <= sigma <= hi + 1e-12):
            raise ValueError(f"sigma {sigma!r} m is outside the stroke [{lo:.6g}, {hi:.6g}] m")
        return float(min(max(sigma, lo), hi))

    # ------------------------------------------------------------------ drive
    def reset_sigma(self, sigma: float) -> None:
        """Teleport every finger to opening ``sigma`` (m, zero velocity) and hold it there."""
        sigma = self._check_sigma(sigma)
        for f, j in zip(self.moving, self.moving_joints):
            self.sim.reset_joint_state(self.body, j, f.gain * sigma, 0.0)
        self.set_sigma(sigma)

    def set_sigma(self, sigma: float, speed: float = 0.01, force: float = 20.0) -> None:
        """Drive the opening toward ``sigma`` (m) at up to ``speed`` (m/s of sigma) with the driver force
        capped at ``force`` (N). Takes effect at the next steps; fingers stop where blocked.

        PyBullet's iterative solver stalls the geared fingers only if it has enough iterations:
        about 2 force dt / (finger_mass speed); a warning is logged when the simulator has fewer."""
        sigma = self._check_sigma(sigma)
        if not (speed > 0 and math.isfinite(speed)):
            raise ValueError(f"finger speed must be a positive number of m/s, got {speed!r}")
        if not (force > 0 and math.isfinite(force)):
            raise ValueError(f"finger force cap must be a positive number of N, got {force!r}")
        need = 2 * force * self.sim.time_step / (self.params.finger_mass * speed)
        if self.gears and need > self.sim.solver_iterations:
            log.warning("gripper drive %.3g N at %.3g m/s needs ~%d solver iterations to stall coupled fingers; "
                        "the simulator has %d", force, speed, math.ceil(need), self.sim.solver_iterations)
        g = self.driver.gain
        self.sim.joint_motor_control(self.body, self.driver_joint, self.sim.POSITION_CONTROL,
                                     targetPosition=g * sigma, targetVelocity=0.0, force=float(force),
                                     maxVelocity=g * float(speed))

    # ------------------------------------------------------------------ state
    def sigma(self) -> float:
        """Opening measured at the driver joint (m)."""
        q = self.sim.joint_state(self.body, self.driver_joint)[0]
        return q / self.driver.gain

    def joint_sigmas(self) -> np.ndarray:
        """Opening implied by each moving finger's joint, in finger order (m); parallel-jaw: thumb only."""
        st = self.sim.joint_states(self.body, self.moving_joints)
        return np.array([s[0] / f.gain for s, f in zip(st, self.moving)])

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the tcp frame: (position (3,), quaternion (4,))."""
        s = self.sim.link_state(self.body, self.tcp_link)
        return np.array(s[4]), np.array(s[5])

    def finger_positions(self, frame: str = "world") -> np.ndarray:
        """Fingertip centres (n, 3) on the finger axes: in the world, or in the ``"palm"`` frame (where they
        are (planner local_fingers(sigma), -finger_length)) or the ``"tcp"`` frame (z = 0)."""
        st = self.sim.link_states(self.body, self.finger_links)
        world = np.array([s[4] for s in st])
        if frame == "world":
            return world
        if frame not in ("palm", "tcp"):
            raise ValueError(f"unknown frame {frame!r} (use 'world', 'palm' or 'tcp')")
        pos, quat = self.tcp_pose()
        local = (world - pos) @ Rotation.from_quat(quat).as_matrix()
        if frame == "palm":
            local[:, 2] -= self.params.finger_length
        return local

    def contacts(self) -> list[ContactPoint]:
        """Finger contacts found in the last step, finger by finger."""
        out = []
        for k, link in enumerate(self.finger_links):
            for cp in self.sim.contact_points_of_link(self.body, link):
                if cp[2] == self.body:
                    continue
                out.append(ContactPoint(k, cp[2], cp[4], tuple(cp[6]), tuple(cp[7]), float(cp[8]), float(cp[9])))
        return out

    def finger_forces(self) -> np.ndarray:
        """Total normal contact force on each finger in the last step (N), shape (n,)."""
        f = np.zeros(len(self.finger_links))
        for c in self.contacts():
            f[c.finger] += c.normal_force
        return f

    def in_contact(self, min_force: float = 1e-6) -> np.ndarray:
        """Which fingers (n,) carry more than ``min_force`` newtons of contact force."""
        return self.finger_forces() > min_force


def load_gripper(sim: Simulator, params: GripperParams, position: Sequence[float] = (0.0, 0.0, 0.2),
                 yaw: float = 0.0, **kwargs) -> SimGripper:
    """The gripper alone with its palm fixed at ``position`` (palm frame origin, world m) and ``yaw``
    (tool pointing down). Keyword arguments go to :class:`SimGripper`."""
    require_simulator(sim, "load_gripper")
    body = sim.load_urdf(cached_urdf(build_gripper(params)), position, yaw_quaternion(yaw), fixed_base=True,
                         flags=URDF_FLAGS)
    return SimGripper(sim, body, params, **kwargs)


class Kinematics:
    """FK / IK on a kinematic copy of the robot in a private DIRECT client (never stepped).

    urdf_path: the robot URDF; base_position, base_orientation: its world base pose (as in the
    simulation); link: the frame solved for (default the tcp)."""

    def __init__(self, urdf_path, base_position=ROBOT_BASE, base_orientation=(0.0, 0.0, 0.0, 1.0),
                 link: str = TCP_LINK):
        self.sim = sim = Simulator.kinematic()
        self.body = sim.load_urdf(str(urdf_path), base_position, base_orientation, fixed_base=True)
        joints, links = sim.joint_maps(self.body)
        self.arm_joints = [joints[n] for n in ARM_JOINTS]
        self.link = links[link]
        movable = [j for j in range(sim.num_joints(self.body))
                   if sim.joint_info(self.body, j)[2] != sim.JOINT_FIXED]
        # calculateInverseKinematics / calculateJacobian use one value per movable joint, in joint order
        self._movable = movable
        self._ik_slots = [movable.index(j) for j in self.arm_joints]
        info = [sim.joint_info(self.body, j) for j in self.arm_joints]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self._base_R = Rotation.from_quat(base_orientation).as_matrix()

    def set_q(self, q) -> None:
        for j, v in zip(self.arm_joints, q):
            self.sim.reset_joint_state(self.body, j, float(v), 0.0)

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """World pose (position (3,), quaternion (4,)) of the solved link at arm joints ``q`` (7,)."""
        self.set_q(q)
        s = self.sim.link_state(self.body, self.link)
        return np.array(s[4]), np.array(s[5])

    def jacobian(self, q) -> np.ndarray:
        """(6, 7) world-frame Jacobian of the solved link's origin at arm joints ``q``: rows (linear m/rad;
        angular rad/rad)."""
        self.set_q(q)
        allq = [s[0] for s in self.sim.joint_states(self.body, self._movable)]
        zero = [0.0] * len(allq)
        lin, ang = self.sim.jacobian(self.body, self.link, [0.0, 0.0, 0.0], allq, zero, zero)
        # PyBullet gives the Jacobian of a fixed-base body in its BASE frame: rotate it into the world
        R = self._base_R
        return np.vstack([R @ np.asarray(lin)[:, self._ik_slots], R @ np.asarray(ang)[:, self._ik_slots]])

    def ik_call(self, position, quaternion, q_start, max_iterations: int = 200,
                residual: float = 1e-6) -> np.ndarray:
        """One PyBullet IK solve started from ``q_start``: arm joints (7,), not wrapped or limit-checked."""
        self.set_q(q_start)
        sol = self.sim.inverse_kinematics(self.body, self.link, list(position), list(quaternion),
                                          maxNumIterations=max_iterations, residualThreshold=residual)
        return np.array(sol)[self._ik_slots]

    def close(self) -> None:
        self.sim.close()


class Robot:
    """The iiwa with the gripper, loaded into ``sim`` with a fixed base.

    gripper: GripperParams of the hand. base_position (m), base_yaw (rad): world base pose.
    q_init: initial arm joints (rad), held by the arm motors. arm_position_gain, arm_velocity_gain:
    PyBullet POSITION_CONTROL gains of the arm; arm_force: per-joint force cap (N m), default the URDF
    effort. Remaining keyword arguments go to :class:`SimGripper` (sigma_init, finger_friction, ...).

    Attributes: ``body``, ``arm_joints`` (7 joint indices, names ``ARM_JOINTS``), ``lower``/``upper``
    (rad), ``gripper`` (SimGripper), ``kinematics`` (Kinematics, private client), ``urdf_path``.
    """

    def __init__(self, sim: Simulator, gripper: GripperParams | None = None,
                 base_position: Sequence[float] = ROBOT_BASE, base_yaw: float = 0.0,
                 q_init: Sequence[float] = HOME_Q, arm_position_gain: float = 0.3, arm_velocity_gain: float = 1.0,
                 arm_force: float | None = None, **gripper_kwargs):
        self.sim = require_simulator(sim, "Robot")
        self.params = gripper if gripper is not None else GripperParams()
        self.urdf_path = cached_urdf(build_robot(self.params))
        orn = yaw_quaternion(base_yaw)
        self.body = sim.load_urdf(self.urdf_path, base_position, orn, fixed_base=True, flags=URDF_FLAGS)
        joints, _ = sim.joint_maps(self.body)
        self.arm_joints = [joints[n] for n in ARM_JOINTS]
        self.kinematics = Kinematics(self.urdf_path, base_position, orn)
        self.lower, self.upper = self.kinematics.lower, self.kinematics.upper
        effort = [sim.joint_info(self.body, j)[10] for j in self.arm_joints]
        self.effort = np.array(effort) if arm_force is None else np.full(7, float(arm_force))
        self.kp, self.kd = float(arm_position_gain), float(arm_velocity_gain)
        self.gripper = SimGripper(sim, self.body, self.params, **gripper_kwargs)
        self.reset_q(q_init)

    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"arm joints must be 7 finite numbers (rad), got shape {q.shape}")
        if np.any(q < self.lower - 1e-9) or np.any(q > self.upper + 1e-9):
            bad = np.flatnonzero((q < self.lower - 1e-9) | (q > self.upper + 1e-9))
            raise ValueError(f"arm joint(s) {[ARM_JOINTS[i] for i in bad]} outside their limits")
        return q

    def reset_q(self, q) -> None:
        """Teleport the arm to joints ``q`` (7,) with zero velocity and hold them."""
        q = self._check_q(q)
        for j, v in zip(self.arm_joints, q):
            self.sim.reset_joint_state(self.body, j, float(v), 0.0)
        self.command(q)

    def command(self, q, dq=None) -> None:
        """POSITION_CONTROL targets for the arm: joints ``q`` (7,) with velocity feed-forward ``dq``."""
        dq = np.zeros(7) if dq is None else np.asarray(dq, dtype=float)
        self.sim.joint_motor_control_array(self.body, self.arm_joints, self.sim.POSITION_CONTROL,
                                           targetPositions=list(q), targetVelocities=list(dq),
                                           forces=list(self.effort), positionGains=[self.kp] * 7,
                                           velocityGains=[self.kd] * 7)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured arm joints (7,) (rad) and joint velocities (7,) (rad/s)."""
        st = self.sim.joint_states(self.body, self.arm_joints)
        return np.array([s[0] for s in st]), np.array([s[1] for s in st])

    def q(self) -> np.ndarray:
        """Measured arm joints (7,) (rad)."""
        return self.state()[0]

    def dq(self) -> np.ndarray:
        """Measured arm joint velocities (7,) (rad/s)."""
        return self.state()[1]

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured world pose of the tcp: (position (3,), quaternion (4,))."""
        return self.gripper.tcp_pose()

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tcp world pose at arm joints ``q`` (7,), computed by PyBullet on the kinematic copy."""
        return self.kinematics.fk(self._check_q(q))

    def close(self) -> None:
        """Release the private kinematics client (the body stays in the simulation)."""
        self.kinematics.close()
