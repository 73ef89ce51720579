"""The simulated cell: :class:`Cell` (built from a PickConfig), :func:`build_cell`, :func:`apply_displacement`.
"""

import logging
import math

import numpy as np

from cell.core.camera import CameraCalibration, Frame, default_overhead_camera
from cell.core.config import PARK_Q, TABLE_TOP_Z, CellLayout, Fault, ObjectSpec, Outcome, PickConfig, object_contour
from cell.core.frames import planar_rot as _rot
from cell.core.gripper_params import CameraMountParams, GripperParams, TableParams
from cell.core.interfaces import CellHardware
from cell.core.meshes import MESHES
from cell.sim.devices import (
    CONTACT_CHANNELS,
    MAX_HEIGHT,
    MAX_SPEED,
    MAX_SPIN,
    MIN_HEIGHT,
    TOUCH_DISTANCE,
    ShakeTable,
    SimArm,
    SimCamera,
    SimClock,
    SimGripperDevice,
    SimTruth,
    touching_point,
)
from cell.sim.objects import object_pose, spawn_mesh, spawn_prism
from cell.sim.robot import Robot
from cell.sim.simulator import Simulator

log = logging.getLogger(__name__)

__all__ = [
    "Cell", "build_cell", "apply_displacement",
]

_Fault = Fault

class Cell:
    """The simulated cell of one run, laid out by ``config.layout``: simulator, table, camera mount, robot
    (parked), the object to pick (``object``), further objects (``others``), the camera.

    ``hardware`` is the CellHardware the pipeline drives (camera, arm, gripper, clock; the cell is the
    phase listener; ground truth). :meth:`step` is the only way physics advances: before each step it
    applies the disturbances (table shake, pushes) when ``disturb`` is set; after it, it checks the
    object's physics bounds, watches for robot-object contact when ``watch_contacts`` is set, samples
    the telemetry when ``telemetry`` is attached and records a GIF frame when a recorder is attached."""

    def __init__(self, config: PickConfig):
        self.config = config
        self.params: GripperParams = config.params
        self.sim = Simulator(gui=config.gui, time_step=config.time_step, seed=config.seed,
                             solver_iterations=config.solver_iterations)
        self.robot = None
        try:
            self._build(config)
            # the disturbances before every physics step; telemetry, the physics watchdog, the contact watch and the
            # GIF recorder after it (in this order)
            self.sim.add_step_hook(before=self._before_step, after=self._after_step)
        except BaseException:
            self.close()
            raise

    def _build(self, config: PickConfig) -> None:
        self.rng = self.sim.rng
        vib = config.vibration
        lay: CellLayout = config.layout
        table = TableParams(size_x=lay.table_size[0], size_y=lay.table_size[1], thickness=lay.table_thickness)
        top = (*lay.table_centre, TABLE_TOP_Z)
        if vib.shaking:
            self.shaker = ShakeTable(self.sim, config.table_friction, table, top)
            self.table = self.shaker.body
        else:
            self.shaker = None
            self.table = self.sim.load_table(table, top, lateral_friction=config.table_friction)
            self.sim.change_dynamics(self.table, -1, collisionMargin=1e-4)
        self.mount = None
        if lay.camera_mount is not None:
            mx, my, myaw = lay.camera_mount
            self.mount = self.sim.load_camera_mount(
                CameraMountParams(height=lay.camera_mount_height, bar_length=lay.camera_bar_length),
                (mx, my, TABLE_TOP_Z), myaw)
        bx, by, bz, byaw = lay.robot_base
        self.robot = Robot(self.sim, self.params, base_position=(bx, by, bz), base_yaw=byaw, q_init=PARK_Q,
                           collision_margin=1e-4, finger_friction=config.finger_friction)
        self.object = _spawn_object(self.sim, config)
        self.others = [_spawn_object(self.sim, config, spec) for spec in config.extra_objects]
        centre = config.camera_center if config.camera_center is not None else lay.table_centre
        cal = lay.camera if lay.camera is not None else default_overhead_camera(TABLE_TOP_Z, centre,
                                                                                 config.camera_distance)
        self.camera = SimCamera(self, cal, config.depth_noise)
        self.arm = SimArm(self, self.robot)
        self.gripper = SimGripperDevice(self, self.robot)
        self.clock = SimClock(self)
        self.truth = SimTruth(self)
        self.hardware = CellHardware(self.camera, self.arm, self.gripper, self.clock, self, self.truth)
        self.current_phase = "settle"
        self.telemetry = None         # cell.bench.recording.TelemetryBuffer when the run is recorded
        _, links = self.sim.joint_maps(self.robot.body)
        self._gripper_links = frozenset(j for name, j in links.items() if not name.startswith("lbr_iiwa_link"))
        # disturbances: the shake direction and every push are drawn from the run's generator, in step order
        self.shake_dir = float(vib.direction) if vib.direction is not None else float(self.rng.uniform(0, 2 * np.pi))
        self.disturb = False
        self._disturb_t = 0.0
        self._envelope = 0.0
        self._push_left = 0
        self._push_vec = np.zeros(3)
        self.watch_contacts = False
        self.recorder = None          # cell.sim.render.FrameRecorder (GIF frames) when images are asked for
        self.recorder_hi = None       # a viewing camera at 640x480 on the fingers (grasp.png)
        self.max_speed_seen = 0.0

    @property
    def calibration(self) -> CameraCalibration:
        """The overhead camera's (true) calibration."""
        return self.camera.calibration

    @property
    def last_frame(self) -> Frame | None:
        """The last overhead camera frame (for the report images)."""
        return self.camera.last_frame

    # ------------------------------------------------------------------ phases (cell.core.interfaces.PhaseListener)
    def phase(self, name: str) -> None:
        """The pipeline enters a phase: switch the contact watch, the disturbances and the lift friction."""
        self.current_phase = name
        if name == "transfer":
            self.watch_contacts = True
        elif name == "descent":
            self.set_disturbances(True)
        elif name == "closing":
            self.watch_contacts = False
        elif name == "grasp-settle":
            self.set_disturbances(False)
            self.settle_disturbances()
        elif name == "lift" and self.config.lift_friction is not None:
            self.robot.gripper.set_finger_friction(self.config.lift_friction)

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        self.sim.step(int(n))

    def _before_step(self) -> None:
        if self.disturb or self._envelope > 0:
            self._apply_disturbances()

    def _after_step(self) -> None:
        if self.telemetry is not None:
            self._sample()
        self._check_physics()
        if self.watch_contacts:
            self._check_contacts()
        if self.recorder is not None:
            self.recorder.maybe_capture(self.sim.time)

    def _apply_disturbances(self) -> None:
        vib, dt = self.config.vibration, self.sim.time_step
        ramp = max(vib.ramp, dt)
        self._envelope = min(1.0, self._envelope + dt / ramp) if self.disturb else max(0.0, self._envelope - dt / ramp)
        self._disturb_t += dt
        if self.shaker is not None:
            w = 2 * np.pi * vib.frequency
            t = self._disturb_t
            a = vib.amplitude * self._envelope
            u = np.array([math.cos(self.shake_dir), math.sin(self.shake_dir)])
            self.shaker.command(a * math.sin(w * t) * u, a * w * math.cos(w * t) * u)
        if vib.pushing and self.disturb:
            if self._push_left <= 0:
                if self.rng.uniform() < vib.push_rate * dt:
                    ang = self.rng.uniform(0, 2 * np.pi)
                    self._push_vec = vib.push_force * np.array([math.cos(ang), math.sin(ang), 0.0])
                    self._push_left = max(1, int(round(vib.push_duration / dt)))
            if self._push_left > 0:
                pos, _ = self.sim.body_pose(self.object)
                self.sim.apply_force(self.object, self._push_vec.tolist(), list(pos))
                self._push_left -= 1

    def _check_physics(self) -> None:
        pos, _ = self.sim.body_pose(self.object)
        v, w = self.sim.body_velocity(self.object)
        speed, spin = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2), math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
        self.max_speed_seen = max(self.max_speed_seen, speed) if math.isfinite(speed) else math.inf
        z = pos[2] - TABLE_TOP_Z
        bad = None
        if not all(math.isfinite(a) for a in (*pos, speed, spin)):
            bad = "object state is not finite"
        elif speed > MAX_SPEED:
            bad = f"object launched at {speed:.2f} m/s (bound {MAX_SPEED} m/s)"
        elif spin > MAX_SPIN:
            bad = f"object spinning at {spin:.1f} rad/s (bound {MAX_SPIN} rad/s)"
        elif z > MAX_HEIGHT:
            bad = f"object {z:.2f} m above the table (bound {MAX_HEIGHT} m)"
        elif z < MIN_HEIGHT:
            bad = f"object below the table top (fell off or through it, z = {z:.3f} m)"
        if bad:
            raise _Fault(Outcome.PHYSICS_FAILURE, f"{bad} at t = {self.sim.time:.3f} s")

    def _sample(self) -> None:
        """Append one telemetry sample (after a physics step)."""
        robot = self.robot
        q, dq = robot.state()
        ch = dict.fromkeys(CONTACT_CHANNELS, False)
        n_f = len(robot.gripper.finger_links)
        force = np.zeros(n_f)
        fingers = robot.gripper.finger_links
        others = set(self.others)
        for cp in self.sim.contact_points(robot.body):
            b, link = cp[2], cp[3]
            if b == robot.body or not touching_point(cp):
                continue
            grip = link in self._gripper_links
            if b == self.table:
                ch["gripper-table" if grip else "arm-table"] = True
            elif self.mount is not None and b == self.mount:
                ch["gripper-mount" if grip else "arm-mount"] = True
            elif b in others:
                ch["robot-other-objects"] = True
            elif b == self.object:
                if link in fingers:
                    ch["fingers-workpiece"] = True
                    force[fingers.index(link)] += cp[9]
                else:
                    ch["arm-workpiece"] = True
        tcp = robot.tcp_pose()[0]
        self.telemetry.append(self.sim.time, self.current_phase, self.arm.q_cmd, self.arm.dq_cmd, q, dq,
                              self.gripper.sigma_cmd, robot.gripper.sigma(), force, tcp, self.object_pose(), ch)

    def _check_contacts(self) -> None:
        pts = self.sim.contact_points(self.robot.body, self.object)
        cps = [cp for cp in pts if cp[8] <= TOUCH_DISTANCE or cp[9] > 0.0]
        if cps:
            link = cps[0][3]
            fingers = self.robot.gripper.finger_links
            if link in fingers:
                who = f"finger {fingers.index(link) + 1}"
            elif link >= 0:
                who = self.sim.link_name(self.robot.body, link)
            else:
                who = "the arm's base"
            raise _Fault(Outcome.FINGER_ON_OBJECT,
                         f"{who} touched the object during the approach at t = {self.sim.time:.3f} s "
                         f"(tcp z = {self.robot.tcp_pose()[0][2] * 1e3:.1f} mm)")

    def set_disturbances(self, on: bool) -> None:
        """Start (ramp in) or stop (ramp out) the configured vibration and pushes."""
        if not self.config.vibration.active:
            return
        if on and not self.disturb and self._envelope == 0.0:
            self._disturb_t = 0.0
        self.disturb = bool(on)

    def settle_disturbances(self, max_s: float = 1.0) -> None:
        """Step until the disturbance envelope has ramped out (bounded)."""
        n = int(math.ceil(max_s / self.sim.time_step))
        for _ in range(n):
            if self._envelope <= 0.0:
                break
            self.step()

    # ------------------------------------------------------------------ queries
    def object_pose(self) -> tuple[float, float, float, float]:
        """(x, y, theta, z) of the object's link frame (table frame)."""
        return object_pose(self.sim, self.object)

    def close(self) -> None:
        try:
            if getattr(self, "robot", None) is not None:
                self.robot.close()
        finally:
            self.sim.close()


def _spawn_object(sim: Simulator, config: PickConfig, other: ObjectSpec | None = None) -> int:
    """Spawn the object to pick (or the further object ``other``) at its pose (object friction 1, so
    contact friction = the other body's)."""
    if other is None:
        spec, pose, height, mass, rgba = (config.object, config.object_pose, config.object_height,
                                          config.object_mass, (0.85, 0.35, 0.2, 1.0))
    else:
        spec, pose, height, mass, rgba = other.object, other.pose, other.height, other.mass, (0.3, 0.5, 0.8, 1.0)
    if spec in MESHES:
        body = spawn_mesh(sim, spec, pose, TABLE_TOP_Z, mass=mass, friction=1.0)
    else:
        body = spawn_prism(sim, object_contour(spec), height, pose, mass=mass, friction=1.0,
                           table_z=TABLE_TOP_Z, rgba=rgba)
    sim.change_dynamics(body, -1, spinningFriction=0.0, rollingFriction=0.0)
    return body


def build_cell(config: PickConfig, record: bool = False) -> Cell:
    """Create the cell and let the object settle on the table (0.25 s); ``record``: sample the telemetry
    (cell.bench.recording.TelemetryBuffer) from the first step."""
    cell = Cell(config)
    if record:
        _start_recording(cell)
    cell.step(int(round(0.25 / config.time_step)))
    return cell


def apply_displacement(cell: Cell, centre_xy, displacement) -> None:
    """Turn the object by dtheta about the table point ``centre_xy`` and shift it by (dx, dy) (teleport, at rest)."""
    dx, dy, dth = displacement
    if dx == 0 and dy == 0 and dth == 0:
        return
    pos, orn = cell.sim.body_pose(cell.object)
    ctr = np.asarray(centre_xy, dtype=float)
    xy = ctr + _rot(dth) @ (np.asarray(pos[:2]) - ctr) + [dx, dy]
    q = cell.sim.multiply_transforms([0, 0, 0], [0, 0, math.sin(dth / 2), math.cos(dth / 2)], [0, 0, 0], orn)[1]
    cell.sim.reset_body(cell.object, [xy[0], xy[1], pos[2]], q, zero_velocity=True)


def _start_recording(cell: Cell):
    from cell.bench.recording import TelemetryBuffer

    cell.telemetry = TelemetryBuffer(7, len(cell.robot.gripper.finger_links), CONTACT_CHANNELS)
