"""The simulated devices behind cell.core.interfaces: :class:`SimCamera`, :class:`SimArm`,
:class:`SimGripperDevice`, :class:`SimClock`, :class:`SimTruth`, and the shake table.
"""

import logging
from typing import TYPE_CHECKING

import numpy as np

from cell.core.camera import CameraCalibration, CameraNoise, Frame
from cell.core.config import TABLE_CENTRE, TABLE_TOP_Z, Fault
from cell.core.gripper_params import GripperParams, TableParams
from cell.core.interfaces import FingerContact, JointState
from cell.pipeline.motion import JointLimits, JointTrajectory, TrajectoryError
from cell.sim.render import render
from cell.sim.robot import Robot
from cell.sim.simulator import Simulator

if TYPE_CHECKING:
    from cell.sim.cell import Cell

log = logging.getLogger(__name__)

__all__ = [
    "SimCamera", "SimArm", "SimGripperDevice", "SimClock", "SimTruth", "CONTACT_CHANNELS",
]

_Fault = Fault

#: PyBullet's contact manifolds also hold points that are still apart (up to the contact processing
#: threshold): a point counts as touching when its separation is at most this (m) or it carries force
TOUCH_DISTANCE = 5e-5

# physics sanity bounds for the object (else: physics-failure)
MAX_SPEED = 2.0          # m/s
MAX_SPIN = 60.0          # rad/s
MAX_HEIGHT = 0.6         # m above the table
MIN_HEIGHT = -0.05       # m (fell through the table)

#: the robot contact channels of the recorded telemetry (cell.bench.recording.RunLog ``contacts``)
CONTACT_CHANNELS = ("arm-table", "gripper-table", "arm-mount", "gripper-mount", "robot-other-objects",
                    "arm-workpiece", "fingers-workpiece")


def touching_point(cp) -> bool:
    return cp[8] <= TOUCH_DISTANCE or cp[9] > 0.0


# =========================================================================================== the devices
class SimCamera:
    """The overhead RGB-D camera (cell.core.interfaces.Camera): renders the cell with seeded depth noise."""

    def __init__(self, cell: "Cell", calibration: CameraCalibration, depth_noise: float):
        self._cell = cell
        self._calibration = calibration
        self._noise = CameraNoise(depth_sigma=depth_noise) if depth_noise > 0 else None
        self.last_frame: Frame | None = None

    @property
    def calibration(self) -> CameraCalibration:
        return self._calibration

    def capture(self) -> Frame:
        c = self._cell
        frame = render(c.sim, self._calibration, noise=self._noise, rng=c.rng if self._noise else None)
        self.last_frame = frame
        return frame


class SimArm:
    """The iiwa (cell.core.interfaces.Arm): position control along a trajectory, one sample per physics step."""

    def __init__(self, cell: "Cell", robot: Robot):
        self._cell = cell
        self.robot = robot
        self.q_cmd = np.asarray(robot.q(), dtype=float)
        self.dq_cmd = np.zeros(7)

    @property
    def joint_names(self) -> tuple[str, ...]:
        from cell.core.gripper_params import ARM_JOINTS

        return tuple(ARM_JOINTS)

    @property
    def lower(self) -> np.ndarray:
        return self.robot.lower

    @property
    def upper(self) -> np.ndarray:
        return self.robot.upper

    @property
    def kinematics(self):
        return self.robot.kinematics

    @property
    def limits(self) -> JointLimits:
        lay = self._cell.config.layout
        return JointLimits(self.robot.lower, self.robot.upper, lay.joint_velocity_limits,
                           lay.joint_acceleration_limits, lay.joint_jerk_limits)

    def hold(self, q) -> None:
        """Command the arm to hold joints ``q`` (7,)."""
        self.command(q, None)

    def command(self, q, dq=None) -> None:
        self.q_cmd = np.array(q, dtype=float)
        self.dq_cmd = np.zeros(7) if dq is None else np.array(dq, dtype=float)
        self.robot.command(self.q_cmd, self.dq_cmd)

    def joint_state(self) -> JointState:
        q, dq = self.robot.state()
        return JointState(q, dq, self.q_cmd.copy(), self._cell.sim.time)

    def execute(self, trajectory: JointTrajectory, settle_s: float = 0.0) -> None:
        cell = self._cell
        if abs(trajectory.dt - cell.sim.time_step) > 1e-12:
            raise TrajectoryError(f"trajectory dt {trajectory.dt} s differs from the control period "
                                  f"{cell.sim.time_step} s")
        for i in range(1, len(trajectory)):
            self.command(trajectory.positions[i], trajectory.velocities[i])
            cell.step()
        self.command(trajectory.positions[-1])
        cell.step(int(round(settle_s / cell.sim.time_step)))

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.tcp_pose()


class SimGripperDevice:
    """The coupled one-parameter gripper (cell.core.interfaces.Gripper) on the simulated arm; ``contacts()``
    reports touching finger contacts with the workpiece only."""

    def __init__(self, cell: "Cell", robot: Robot):
        self._cell = cell
        self.sim_gripper = robot.gripper
        self.sigma_cmd = float(self.sim_gripper.sigma())

    @property
    def params(self) -> GripperParams:
        return self.sim_gripper.params

    @property
    def sigma_lower(self) -> float:
        return float(self.sim_gripper.params.sigma_lower)

    @property
    def max_force(self) -> float:
        return float(self.params.finger_effort)

    @property
    def max_speed(self) -> float:
        return float(self.params.finger_velocity)

    def sigma(self) -> float:
        return float(self.sim_gripper.sigma())

    def move(self, sigma: float, speed: float, force: float) -> None:
        self.sim_gripper.set_sigma(sigma, speed=speed, force=force)
        self.sigma_cmd = float(sigma)

    def finger_positions(self) -> np.ndarray:
        return self.sim_gripper.finger_positions("world")

    def contacts(self) -> list[FingerContact]:
        body = self._cell.object
        return [FingerContact(c.finger, c.normal_force, tuple(c.position)) for c in self.sim_gripper.contacts()
                if c.body == body and (c.distance <= TOUCH_DISTANCE or c.normal_force > 0.0)]


class SimClock:
    """Simulated time (cell.core.interfaces.Clock): one tick = one physics step of the cell."""

    def __init__(self, cell: "Cell"):
        self._cell = cell

    @property
    def period(self) -> float:
        return self._cell.sim.time_step

    def tick(self) -> None:
        self._cell.step()

    def wait(self, seconds: float) -> None:
        self._cell.step(int(round(seconds / self._cell.sim.time_step)))

    def now(self) -> float:
        return self._cell.sim.time


class SimTruth:
    """The simulator's ground truth of the workpiece (cell.core.interfaces.ObjectTruth)."""

    def __init__(self, cell: "Cell"):
        self._cell = cell

    def object_pose(self) -> tuple[float, float, float, float]:
        return self._cell.object_pose()

    def object_state(self) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = self._cell.sim.body_pose(self._cell.object)
        return np.array(pos), np.array(orn)


# =========================================================================================== the cell
class ShakeTable:
    """A table on a two-axis prismatic stage (x then y) driven by position control: shaking it moves the
    object by real contact friction. Same box and top height as Simulator.load_table."""

    def __init__(self, sim: Simulator, friction: float, params: TableParams = TableParams(),
                 centre=(*TABLE_CENTRE, TABLE_TOP_Z), mass: float = 30.0):
        he = [params.size_x / 2, params.size_y / 2, params.thickness / 2]
        off = [0.0, 0.0, -params.thickness / 2]
        col = sim.collision_shape(sim.GEOM_BOX, halfExtents=he, collisionFramePosition=off)
        vis = sim.visual_shape(sim.GEOM_BOX, halfExtents=he, visualFramePosition=off,
                               rgbaColor=[0.72, 0.6, 0.45, 1.0])
        self.body = sim.multi_body(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1, basePosition=list(centre),
            linkMasses=[1.0, mass], linkCollisionShapeIndices=[-1, col], linkVisualShapeIndices=[-1, vis],
            linkPositions=[[0, 0, 0], [0, 0, 0]], linkOrientations=[[0, 0, 0, 1]] * 2,
            linkInertialFramePositions=[[0, 0, 0], off], linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
            linkParentIndices=[0, 1], linkJointTypes=[sim.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[1, 0, 0], [0, 1, 0]], useMaximalCoordinates=False)
        self.sim = sim
        # two calls: with collisionMargin in the same call PyBullet 3.2.7 applies a LINK's friction to the base
        sim.change_dynamics(self.body, 1, collisionMargin=1e-4)
        sim.change_dynamics(self.body, 1, lateralFriction=float(friction))
        self.command((0.0, 0.0), (0.0, 0.0))

    def command(self, xy, vxy) -> None:
        for j in (0, 1):
            self.sim.joint_motor_control(self.body, j, self.sim.POSITION_CONTROL, targetPosition=float(xy[j]),
                                         targetVelocity=float(vxy[j]), force=5000.0, positionGain=0.5,
                                         velocityGain=1.0)

    def offset(self) -> np.ndarray:
        st = self.sim.joint_states(self.body, [0, 1])
        return np.array([st[0][0], st[1][0]])


