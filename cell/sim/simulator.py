"""A small simulator facade: one PyBullet client per instance, deterministic settings, no global state.

Every PyBullet call in ``cell/`` is made here, on ``sim.client`` (tests/cell/test_layers.py checks that no
other module calls PyBullet); several simulators can live in one process (and run in parallel workers) without sharing anything.

World frame (metres): z up, the table top at z = 0 (``TABLE_TOP_Z``) centred at ``TABLE_CENTRE``;
the robot base at ``ROBOT_BASE`` (on a pedestal at table height, not modelled), beside the table on
its -x side; the camera mount behind the table on its +x side, its bar reaching over the table.
With the default gripper the tool-down workspace of the tcp (every yaw) is about x in [0.40, 0.70],
|y| <= 0.3, z in [0.01, 0.25] (see tests/cell/test_motion.py).
"""
from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Sequence

import numpy as np
import pybullet_data

from cell.core.config import CAMERA_MOUNT_BASE, ROBOT_BASE, TABLE_CENTRE, TABLE_TOP_Z
from cell.core.frames import yaw_quaternion
from cell.sim.bullet import import_pybullet

p = import_pybullet()   # PyBullet with its build banner silenced: see cell.sim.bullet

__all__ = ["Simulator", "SimulatorError", "require_simulator", "TABLE_TOP_Z", "TABLE_CENTRE", "ROBOT_BASE", "CAMERA_MOUNT_BASE",
           "yaw_quaternion"]

log = logging.getLogger(__name__)

# the layout constants are defined (pure data) in cell.config; CAMERA_MOUNT_BASE is the foot of the
# camera-mount post: with yaw pi its bar points along -x, over the table centre


def require_simulator(sim: object, where: str) -> Simulator:
    """``sim`` if it is a :class:`Simulator`; else a one-line TypeError naming ``where`` (the cell's functions take
    the facade, never a raw PyBullet client id)."""
    if not isinstance(sim, Simulator):
        hint = " (a raw PyBullet client id? pass the Simulator)" if isinstance(sim, int) else ""
        raise TypeError(f"{where} needs a cell.sim.simulator.Simulator, got {type(sim).__name__}{hint}")
    return sim


class SimulatorError(RuntimeError):
    """A simulator that cannot be created or used (bad settings, closed client, missing file)."""


class Simulator:
    """One PyBullet physics client with deterministic settings.

    The PyBullet constants the cell uses are class attributes (``Simulator.GEOM_MESH``, ...).

    gui: open the GUI instead of DIRECT (only one GUI per process).
    time_step: fixed physics step (s). seed: seeds ``self.rng`` (numpy Generator), the only source of
    randomness other modules should draw from. solver_iterations: constraint solver iterations.
    gravity: (m/s^2, world frame).
    """

    GEOM_BOX = p.GEOM_BOX
    GEOM_MESH = p.GEOM_MESH
    GEOM_PLANE = p.GEOM_PLANE
    JOINT_FIXED = p.JOINT_FIXED
    JOINT_GEAR = p.JOINT_GEAR
    JOINT_PRISMATIC = p.JOINT_PRISMATIC
    POSITION_CONTROL = p.POSITION_CONTROL
    VELOCITY_CONTROL = p.VELOCITY_CONTROL
    URDF_USE_IMPLICIT_CYLINDER = p.URDF_USE_IMPLICIT_CYLINDER

    def __init__(self, gui: bool = False, time_step: float = 1.0 / 240.0, seed: int = 0,
                 solver_iterations: int = 50, gravity: Sequence[float] = (0.0, 0.0, -9.81)):
        if not (isinstance(time_step, (int, float)) and math.isfinite(time_step) and 0 < time_step <= 0.1):
            raise SimulatorError(f"time_step must be in (0, 0.1] s, got {time_step!r}")
        if not (isinstance(solver_iterations, int) and solver_iterations > 0):
            raise SimulatorError(f"solver_iterations must be a positive int, got {solver_iterations!r}")
        if len(gravity) != 3:
            raise SimulatorError(f"gravity must be a 3-vector, got {gravity!r}")
        self.time_step = float(time_step)
        self.solver_iterations = solver_iterations
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        if self.client < 0:
            raise SimulatorError("could not connect to PyBullet (is another GUI already open?)")
        self._closed = False
        self._before: list[Callable[[], None]] = []
        self._after: list[Callable[[], None]] = []
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=self.time_step, numSolverIterations=solver_iterations,
                                    numSubSteps=0, deterministicOverlappingPairs=1, physicsClientId=c)
        p.setGravity(*map(float, gravity), physicsClientId=c)
        self.steps = 0
        log.debug("simulator client %d: dt=%g s, %d solver iterations, seed %s", c, self.time_step,
                  solver_iterations, seed)

    @classmethod
    def kinematic(cls) -> Simulator:
        """A private DIRECT client for kinematics only (never stepped): no physics settings, only the
        pybullet_data search path (cell.sim.robot.Kinematics)."""
        self = cls.__new__(cls)
        self.time_step, self.solver_iterations, self.seed, self.steps = 1.0 / 240.0, 0, 0, 0
        self.rng = np.random.default_rng(0)
        self.client = p.connect(p.DIRECT)
        if self.client < 0:
            raise SimulatorError("could not connect to PyBullet")
        self._closed = False
        self._before, self._after = [], []
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        return self

    # ------------------------------------------------------------------ time
    @property
    def time(self) -> float:
        """Simulated time since creation (s): steps * time_step."""
        return self.steps * self.time_step

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` fixed steps; each step runs the ``before`` hooks, one PyBullet step, then
        the ``after`` hooks (in the order they were added; a hook that raises stops the stepping)."""
        self._check_open()
        for _ in range(int(n)):
            for hook in self._before:
                hook()
            p.stepSimulation(physicsClientId=self.client)
            self.steps += 1
            for hook in self._after:
                hook()

    def add_step_hook(self, before: Callable[[], None] | None = None, after: Callable[[], None] | None = None) -> None:
        """Hang ``before`` / ``after`` (no-argument callables) on every physics step (disturbances, the physics
        watchdog, the telemetry recorder, ...)."""
        if before is not None:
            self._before.append(before)
        if after is not None:
            self._after.append(after)

    # ------------------------------------------------------------------ bodies (the PyBullet calls of the cell)
    def body_pose(self, body: int) -> tuple[tuple, tuple]:
        """(position, quaternion (x, y, z, w)) of ``body``'s base (inertial) frame."""
        return p.getBasePositionAndOrientation(body, physicsClientId=self.client)

    def body_velocity(self, body: int) -> tuple[tuple, tuple]:
        """(linear, angular) velocity of ``body``'s base."""
        return p.getBaseVelocity(body, physicsClientId=self.client)

    def reset_body(self, body: int, position, orientation, zero_velocity: bool = False) -> None:
        """Teleport ``body``'s base; ``zero_velocity`` also stops it."""
        p.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=self.client)
        if zero_velocity:
            p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def apply_force(self, body: int, force, position) -> None:
        """A force (N, world frame) on ``body``'s base at ``position`` (world) for the next step."""
        p.applyExternalForce(body, -1, force, position, p.WORLD_FRAME, physicsClientId=self.client)

    def contact_points(self, body_a: int, body_b: int | None = None) -> tuple:
        """PyBullet's contact points of ``body_a`` (with ``body_b`` only, if given)."""
        if body_b is None:
            return p.getContactPoints(bodyA=body_a, physicsClientId=self.client)
        return p.getContactPoints(bodyA=body_a, bodyB=body_b, physicsClientId=self.client)

    def link_name(self, body: int, link: int) -> str:
        """The name of ``body``'s ``link`` (its joint's child link)."""
        return p.getJointInfo(body, link, physicsClientId=self.client)[12].decode()

    def change_dynamics(self, body: int, link: int = -1, **kwargs) -> None:
        """``p.changeDynamics`` on this client (keyword arguments as PyBullet's)."""
        p.changeDynamics(body, link, physicsClientId=self.client, **kwargs)

    def dynamics_info(self, body: int, link: int = -1) -> tuple:
        """``p.getDynamicsInfo``: mass, friction, inertia, inertial frame position and orientation, ..."""
        return p.getDynamicsInfo(body, link, physicsClientId=self.client)

    @staticmethod
    def multiply_transforms(position_a, orientation_a, position_b, orientation_b) -> tuple[tuple, tuple]:
        """PyBullet's pose composition (kept rather than scipy: the same last bits as the recorded runs)."""
        return p.multiplyTransforms(position_a, orientation_a, position_b, orientation_b)

    def contact_points_of_link(self, body_a: int, link_a: int) -> tuple:
        """PyBullet's contact points of ``body_a``'s link ``link_a`` (with anything)."""
        return p.getContactPoints(bodyA=body_a, linkIndexA=link_a, physicsClientId=self.client)

    # ------------------------------------------------------------------ joints and links
    def num_joints(self, body: int) -> int:
        """``p.getNumJoints``."""
        return p.getNumJoints(body, physicsClientId=self.client)

    def joint_info(self, body: int, joint: int) -> tuple:
        """``p.getJointInfo``: index, name, type, ..., lower [8], upper [9], effort [10], ..., link name [12]."""
        return p.getJointInfo(body, joint, physicsClientId=self.client)

    def joint_maps(self, body: int) -> tuple[dict[str, int], dict[str, int]]:
        """(joint name -> joint index, link name -> link index) of ``body``; link index = its parent joint's."""
        joints, links = {}, {}
        for j in range(self.num_joints(body)):
            info = self.joint_info(body, j)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
        return joints, links

    def joint_state(self, body: int, joint: int) -> tuple:
        """``p.getJointState``: (position, velocity, reaction forces, applied torque)."""
        return p.getJointState(body, joint, physicsClientId=self.client)

    def joint_states(self, body: int, joints: Sequence[int]) -> tuple:
        """``p.getJointStates`` of several joints."""
        return p.getJointStates(body, joints, physicsClientId=self.client)

    def reset_joint_state(self, body: int, joint: int, position: float, velocity: float = 0.0) -> None:
        """``p.resetJointState``: teleport one joint."""
        p.resetJointState(body, joint, position, velocity, physicsClientId=self.client)

    def joint_motor_control(self, body: int, joint: int, mode: int, **kwargs) -> None:
        """``p.setJointMotorControl2`` (mode: ``POSITION_CONTROL`` / ``VELOCITY_CONTROL``; keywords as PyBullet's)."""
        p.setJointMotorControl2(body, joint, mode, physicsClientId=self.client, **kwargs)

    def joint_motor_control_array(self, body: int, joints: Sequence[int], mode: int, **kwargs) -> None:
        """``p.setJointMotorControlArray`` (keywords as PyBullet's)."""
        p.setJointMotorControlArray(body, joints, mode, physicsClientId=self.client, **kwargs)

    def link_state(self, body: int, link: int) -> tuple:
        """``p.getLinkState`` with forward kinematics: [4], [5] = the link frame's world position, quaternion."""
        return p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=self.client)

    def link_states(self, body: int, links: Sequence[int]) -> tuple:
        """``p.getLinkStates`` with forward kinematics."""
        return p.getLinkStates(body, links, computeForwardKinematics=True, physicsClientId=self.client)

    def create_constraint(self, parent: int, parent_link: int, child: int, child_link: int, joint_type: int,
                          axis, parent_frame_position, child_frame_position) -> int:
        """``p.createConstraint`` (e.g. ``JOINT_GEAR``); returns the constraint id."""
        return p.createConstraint(parent, parent_link, child, child_link, joint_type, axis, parent_frame_position,
                                  child_frame_position, physicsClientId=self.client)

    def change_constraint(self, constraint: int, **kwargs) -> None:
        """``p.changeConstraint`` (keywords as PyBullet's: gearRatio, erp, maxForce, ...)."""
        p.changeConstraint(constraint, physicsClientId=self.client, **kwargs)

    def jacobian(self, body: int, link: int, local_position, q, dq, ddq) -> tuple:
        """``p.calculateJacobian``: (linear, angular) in the base frame of a fixed-base body."""
        return p.calculateJacobian(body, link, local_position, q, dq, ddq, physicsClientId=self.client)

    def inverse_kinematics(self, body: int, link: int, position, orientation, **kwargs) -> tuple:
        """``p.calculateInverseKinematics`` (keywords as PyBullet's: maxNumIterations, residualThreshold)."""
        return p.calculateInverseKinematics(body, link, position, orientation, physicsClientId=self.client, **kwargs)

    # ------------------------------------------------------------------ shapes and bodies
    def collision_shape(self, geometry: int, **kwargs) -> int:
        """``p.createCollisionShape`` (geometry ``GEOM_MESH`` / ``GEOM_BOX`` / ``GEOM_PLANE``; keywords as PyBullet's)."""
        return p.createCollisionShape(geometry, physicsClientId=self.client, **kwargs)

    def visual_shape(self, geometry: int, **kwargs) -> int:
        """``p.createVisualShape`` (keywords as PyBullet's)."""
        return p.createVisualShape(geometry, physicsClientId=self.client, **kwargs)

    def multi_body(self, *args, **kwargs) -> int:
        """``p.createMultiBody`` (positional and keyword arguments as PyBullet's); returns the body id."""
        return p.createMultiBody(*args, physicsClientId=self.client, **kwargs)

    @staticmethod
    def invert_transform(position, orientation) -> tuple[tuple, tuple]:
        """PyBullet's pose inverse."""
        return p.invertTransform(position, orientation)

    @staticmethod
    def matrix_from_quaternion(orientation) -> tuple:
        """PyBullet's rotation matrix (9 floats, row-major) of a quaternion (x, y, z, w)."""
        return p.getMatrixFromQuaternion(orientation)

    @staticmethod
    def vhacd(source: str, out: str, log_file: str, **kwargs) -> None:
        """PyBullet's V-HACD convex decomposition of the OBJ ``source`` into ``out`` (keywords as PyBullet's)."""
        p.vhacd(source, out, log_file, **kwargs)

    def camera_image(self, width: int, height: int, view_matrix, projection_matrix, light_direction) -> tuple:
        """``p.getCameraImage`` with ER_TINY_RENDERER, no shadow: (w, h, rgba, depth, seg)."""
        return p.getCameraImage(width, height, viewMatrix=view_matrix, projectionMatrix=projection_matrix,
                                renderer=p.ER_TINY_RENDERER, lightDirection=list(light_direction), shadow=0,
                                physicsClientId=self.client)

    # ------------------------------------------------------------------ loading
    def load_urdf(self, path: str | os.PathLike, position: Sequence[float] = (0.0, 0.0, 0.0),
                  orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0), fixed_base: bool = False,
                  flags: int = 0) -> int:
        """Load a URDF file (absolute, or relative to pybullet_data) at a world pose; returns the body id.
        orientation is a quaternion (x, y, z, w)."""
        self._check_open()
        path = os.fspath(path)
        if os.path.isabs(path) and not os.path.exists(path):
            raise SimulatorError(f"URDF file not found: {path}")
        try:
            return p.loadURDF(path, basePosition=list(position), baseOrientation=list(orientation),
                              useFixedBase=bool(fixed_base), flags=flags, physicsClientId=self.client)
        except p.error as exc:
            raise SimulatorError(f"PyBullet could not load {path}: {exc}") from None

    def load_table(self, params=None, position: Sequence[float] = (*TABLE_CENTRE, TABLE_TOP_Z),
                   lateral_friction: float = 0.5) -> int:
        """A static box table (cell.core.gripper_params.TableParams) with its top face centre at ``position``."""
        from cell.core.gripper_params import TableParams
        from cell.sim.gripper_model import build_table, cached_urdf

        body = self.load_urdf(cached_urdf(build_table(params or TableParams())), position, fixed_base=True)
        self.change_dynamics(body, -1, lateralFriction=float(lateral_friction))
        return body

    def load_camera_mount(self, params=None, position: Sequence[float] = CAMERA_MOUNT_BASE,
                          yaw: float = math.pi) -> int:
        """A static camera post and bar (cell.core.gripper_params.CameraMountParams), foot at ``position``."""
        from cell.core.gripper_params import CameraMountParams
        from cell.sim.gripper_model import build_camera_mount, cached_urdf

        path = cached_urdf(build_camera_mount(params or CameraMountParams()))
        return self.load_urdf(path, position, yaw_quaternion(yaw), fixed_base=True)

    # ------------------------------------------------------------------ lifetime
    def _check_open(self) -> None:
        if self._closed:
            raise SimulatorError("the simulator is closed")

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:  # pragma: no cover - already gone
                pass

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort at interpreter teardown
        try:
            self.close()
        except Exception:
            pass
