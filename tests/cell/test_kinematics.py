"""cell.sim.kinematics.UrdfKinematics: FK / Jacobian against PyBullet (double-precision link frames) and yourdfpy,
finite differences, IK through cell.pipeline.motion.IKSolver checked by PyBullet FK, import without PyBullet,
bad input."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yourdfpy
from scipy.spatial.transform import Rotation
from yourdfpy.urdf import Inertial, Joint, Limit, Link, Robot

from cell.core.gripper_params import ARM_JOINTS, HOME_Q, GripperParams
from cell.pipeline.motion import IKSolver, tcp_down_quaternion
from cell.sim import robot as cell_robot
from cell.sim.gripper_model import build_robot, cached_urdf
from cell.sim.kinematics import TCP_LINK, UrdfKinematics, matrix_to_quaternion, quaternion_to_matrix

ROOT = Path(__file__).resolve().parents[2]

# (gripper, base position (m), base yaw (rad))
CASES = {
    "equilateral-origin": (GripperParams(), (0.0, 0.0, 0.0), 0.0),
    "parallel-jaw-moved": (GripperParams(kind="parallel-jaw", sigma_max=0.15, c=0.05), (0.12, -0.3, 0.05), 0.7),
    "equilateral-turned": (GripperParams(), (-0.05, 0.2, 0.1), -2.4),
}


def _yaw_quat(yaw):
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


@pytest.fixture(scope="module", params=list(CASES))
def pair(request):
    """(ours, PyBullet's cell.sim.robot.Kinematics, base yaw) on the same robot URDF and base pose."""
    params, base, yaw = CASES[request.param]
    ours = UrdfKinematics.for_gripper(params, base_position=base, base_yaw=yaw)
    pb = cell_robot.Kinematics(cached_urdf(build_robot(params)), base, _yaw_quat(yaw))
    yield ours, pb, yaw
    pb.close()


def _pb_link_frame(pb, q, link=None):
    """PyBullet's link frame in double precision: getLinkState's [4]/[5] are float32-rounded, so compose the
    (double) centre-of-mass frame [0]/[1] with the inverse of the link's local inertial frame [2]/[3]."""
    pb.set_q(q)
    s = pb.sim.link_state(pb.body, pb.link if link is None else link)
    R_com, R_loc = Rotation.from_quat(s[1]), Rotation.from_quat(s[3])
    R = R_com * R_loc.inv()
    return np.asarray(s[0]) - R.apply(s[2]), R.as_quat()


def _quat_close(a, b):
    return min(np.max(np.abs(a - b)), np.max(np.abs(a + b)))


def _samples(kin, n=50, seed=0):
    return np.random.default_rng(seed).uniform(kin.lower, kin.upper, size=(n, kin.lower.size))


# --------------------------------------------------------------------------------------- FK
def test_fk_matches_pybullet(pair):
    ours, pb, _ = pair
    Q = _samples(ours)
    for q in Q:
        pos, quat = ours.fk(q)
        pos_pb, quat_pb = _pb_link_frame(pb, q)
        assert np.max(np.abs(pos - pos_pb)) < 1e-9
        assert _quat_close(quat, quat_pb) < 1e-9
        assert abs(np.linalg.norm(quat) - 1.0) < 1e-12 and quat[3] >= 0
        # cell.sim.robot.Kinematics.fk returns getLinkState's [4]/[5], computed in float32: equal to that precision
        pos_k, quat_k = pb.fk(q)
        assert np.max(np.abs(pos - pos_k)) < 1e-6 and _quat_close(quat, quat_k) < 1e-6
    # batched FK (N, 7) equals the one-by-one results
    P, QU = ours.fk(Q)
    assert P.shape == (len(Q), 3) and QU.shape == (len(Q), 4)
    for q, pos, quat in zip(Q, P, QU):
        a, b = ours.fk(q)
        np.testing.assert_allclose(pos, a, atol=1e-14)
        np.testing.assert_allclose(quat, b, atol=1e-14)


def test_limits_and_names_match_the_urdf(pair):
    ours, pb, _ = pair
    info = [pb.sim.joint_info(pb.body, j) for j in pb.arm_joints]
    assert ours.joint_names == ARM_JOINTS == tuple(i[1].decode() for i in info)
    np.testing.assert_array_equal(ours.lower, pb.lower)
    np.testing.assert_array_equal(ours.upper, pb.upper)
    np.testing.assert_array_equal(ours.effort_limits, [i[10] for i in info])
    np.testing.assert_array_equal(ours.velocity_limits, [i[11] for i in info])
    assert ours.link_name == TCP_LINK == cell_robot.TCP_LINK and ours.root_link == "lbr_iiwa_link_0"


def test_locked_finger_joint_frame_matches_pybullet():
    """A frame behind a movable joint that is not a variable (finger_1 on its prismatic joint) needs it locked;
    PyBullet's kinematic copy leaves it at 0."""
    params = GripperParams()
    with pytest.raises(ValueError, match="finger_1_joint.*neither in joints nor locked"):
        UrdfKinematics(cached_urdf(build_robot(params)), link="finger_1")
    locked = UrdfKinematics(cached_urdf(build_robot(params)), (0.1, 0.0, 0.2), _yaw_quat(0.3), link="finger_1",
                            locked={"finger_1_joint": 0.0})
    pb = cell_robot.Kinematics(cached_urdf(build_robot(params)), (0.1, 0.0, 0.2), _yaw_quat(0.3), link="finger_1")
    try:
        for q in _samples(locked, 10, seed=3):
            pos, quat = locked.fk(q)
            pos_pb, quat_pb = _pb_link_frame(pb, q)
            assert np.max(np.abs(pos - pos_pb)) < 1e-9 and _quat_close(quat, quat_pb) < 1e-9
    finally:
        pb.close()


# --------------------------------------------------------------------------------------- Jacobian
def _fd_jacobian(kin, q, h=1e-6):
    J = np.empty((6, q.size))
    for k in range(q.size):
        dq = np.zeros(q.size)
        dq[k] = h
        (pa, qa), (pb_, qb) = kin.fk(q + dq), kin.fk(q - dq)
        J[:3, k] = (pa - pb_) / (2 * h)
        J[3:, k] = (Rotation.from_quat(qa) * Rotation.from_quat(qb).inv()).as_rotvec() / (2 * h)
    return J


def test_jacobian_matches_pybullet_and_finite_differences(pair):
    ours, pb, yaw = pair
    Q = _samples(ours, 20, seed=1)
    for q in Q:
        J = ours.jacobian(q)
        assert J.shape == (6, 7)
        np.testing.assert_allclose(J, _fd_jacobian(ours, q), atol=1e-6)
        # cell.sim.robot.Kinematics rotates PyBullet's base-frame calculateJacobian into the world frame
        np.testing.assert_allclose(J, pb.jacobian(q), atol=1e-9)
    JJ = ours.jacobian(Q)
    assert JJ.shape == (len(Q), 6, 7)
    for q, J in zip(Q, JJ):
        np.testing.assert_allclose(J, ours.jacobian(q), atol=1e-14)


# --------------------------------------------------------------------------------------- IK
def _table_poses(n=20, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.45, 0.65, n), rng.uniform(-0.1, 0.1, n), rng.uniform(0.01, 0.15, n),
                            rng.uniform(-math.pi, math.pi, n)])


def test_ik_solver_reaches_table_poses_checked_by_pybullet_fk():
    params = GripperParams()
    ours = UrdfKinematics.for_gripper(params)
    pb = cell_robot.Kinematics(cached_urdf(build_robot(params)))
    try:
        ik = IKSolver(ours, seed=0)
        for x, y, z, yaw in _table_poses():
            q = ik.tcp_pose_to_joints(x, y, z, yaw, q_seed=HOME_Q)
            assert np.all(q >= ours.lower) and np.all(q <= ours.upper)
            pos, quat = pb.fk(q)                                  # verified by PyBullet, not by our own FK
            assert np.linalg.norm(pos - [x, y, z]) < 5e-4
            ang = (Rotation.from_quat(quat) * Rotation.from_quat(tcp_down_quaternion(yaw)).inv()).magnitude()
            assert ang < math.radians(0.5)
            assert pos[2] < 0.16 and Rotation.from_quat(quat).as_matrix()[2, 2] > math.cos(math.radians(0.5))
            np.testing.assert_array_equal(q, ik.tcp_pose_to_joints(x, y, z, yaw, q_seed=HOME_Q))   # deterministic
    finally:
        pb.close()


def test_ik_call_converges_to_the_residual_from_home():
    kin = UrdfKinematics.for_gripper()
    for x, y, z, yaw in _table_poses(10, seed=5):
        target = tcp_down_quaternion(yaw)
        q = kin.ik_call((x, y, z), target, HOME_Q, max_iterations=200, residual=1e-6)
        pos, quat = kin.fk(q)
        assert np.linalg.norm(pos - [x, y, z]) <= 1e-6
        assert (Rotation.from_quat(quat) * Rotation.from_quat(target).inv()).magnitude() <= 1e-6 + 1e-9
    # one iteration is one FK evaluation: no step is taken, the start comes back unchanged
    np.testing.assert_array_equal(kin.ik_call((0.55, 0.0, 0.1), tcp_down_quaternion(0.0), HOME_Q,
                                              max_iterations=1), HOME_Q)


# --------------------------------------------------------------------------------------- no PyBullet
def test_import_and_use_without_pybullet():
    code = """
import importlib.abc, json, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "pybullet" or name.startswith("pybullet."):
            raise ImportError("pybullet is blocked in this test")
sys.meta_path.insert(0, Block())
import numpy as np
from cell.sim.kinematics import UrdfKinematics
from cell.core.gripper_params import HOME_Q
k = UrdfKinematics.for_gripper(base_position=(0.1, 0.0, 0.0), base_yaw=0.2)
pos, quat = k.fk(HOME_Q)
J = k.jacobian(HOME_Q)
q = k.ik_call(pos + [0.0, 0.02, -0.05], quat, HOME_Q)
assert "pybullet" not in sys.modules
print(json.dumps({"pos": pos.tolist(), "quat": quat.tolist(), "J": J.tolist(), "q": q.tolist()}))
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    here = UrdfKinematics.for_gripper(base_position=(0.1, 0.0, 0.0), base_yaw=0.2)
    pos, quat = here.fk(HOME_Q)
    np.testing.assert_allclose(got["pos"], pos, atol=1e-15)
    np.testing.assert_allclose(got["quat"], quat, atol=1e-15)
    np.testing.assert_allclose(got["J"], here.jacobian(HOME_Q), atol=1e-15)
    assert np.linalg.norm(here.fk(got["q"])[0] - (pos + [0.0, 0.02, -0.05])) <= 1e-6


# --------------------------------------------------------------------------------------- a general chain
def _synthetic():
    """A chain with a -z axis, a skew axis on a continuous joint, a locked prismatic joint, fixed joints with
    rotations, and a branch off the chain."""
    def tf(xyz, rpy):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
        T[:3, 3] = xyz
        return T

    lim = Limit(effort=5.0, velocity=2.0, lower=-2.0, upper=2.5)
    names = ["base", "l1", "l2", "l3", "l4", "l5", "ee", "side"]
    links = [Link(name=n, inertial=Inertial(origin=np.eye(4), mass=1.0, inertia=np.eye(3) * 1e-3)) for n in names]
    joints = [
        Joint(name="j1", type="revolute", parent="base", child="l1", origin=tf((0.1, 0, 0.2), (0.3, -0.2, 0.5)),
              axis=np.array([0.0, 0.0, -1.0]), limit=lim),
        Joint(name="f1", type="fixed", parent="l1", child="l2", origin=tf((0, 0.05, 0.1), (math.pi / 2, 0, 0.1))),
        Joint(name="j2", type="continuous", parent="l2", child="l3", origin=tf((0.2, 0, 0), (0, 0, 0)),
              axis=np.ones(3) / math.sqrt(3)),
        Joint(name="p1", type="prismatic", parent="l3", child="l4", origin=tf((0, 0, 0.05), (0.2, 0, 0)),
              axis=np.array([0.0, 1.0, 0.0]), limit=Limit(effort=1.0, velocity=0.1, lower=0.0, upper=0.1)),
        Joint(name="j3", type="revolute", parent="l4", child="l5", origin=tf((0, 0, 0.15), (0, 0.4, 0)),
              axis=np.array([1.0, 0.0, 0.0]), limit=Limit(effort=None, velocity=None, lower=-1.0, upper=1.0)),
        Joint(name="f2", type="fixed", parent="l5", child="ee", origin=tf((0.05, 0.02, 0.1), (0.1, 0.2, 0.3))),
        Joint(name="s1", type="revolute", parent="l1", child="side", origin=np.eye(4),
              axis=np.array([0.0, 1.0, 0.0]), limit=lim),
    ]
    return Robot(name="synthetic", links=links, joints=joints)


def test_general_chain_matches_yourdfpy_and_finite_differences():
    robot = _synthetic()
    base_p, base_q = np.array([0.3, -0.1, 0.4]), Rotation.from_euler("xyz", (0.2, -0.4, 1.0)).as_quat()
    order = ("j3", "j1", "j2")                                   # not the chain order
    kin = UrdfKinematics(robot, base_p, base_q, link="ee", joints=order, locked={"p1": 0.03})
    np.testing.assert_array_equal(kin.lower, [-1.0, -2.0, -math.pi])
    np.testing.assert_array_equal(kin.upper, [1.0, 2.5, math.pi])
    assert np.isnan(kin.velocity_limits[0]) and np.isnan(kin.effort_limits[0]) and kin.velocity_limits[1] == 2.0
    u = yourdfpy.URDF(robot=robot, load_meshes=False)
    B = np.eye(4)
    B[:3, :3], B[:3, 3] = quaternion_to_matrix(base_q), base_p
    for q in _samples(kin, 20, seed=2):
        u.update_cfg({"j1": q[1], "j2": q[2], "j3": q[0], "p1": 0.03, "s1": 0.7})
        T = B @ u.get_transform("ee", "base")
        np.testing.assert_allclose(kin.fk_matrix(q), T, atol=1e-12)
        np.testing.assert_allclose(kin.jacobian(q), _fd_jacobian(kin, q), atol=1e-6)
    # IK on the 3-joint chain: reach the position and orientation of a known configuration
    q_true = np.array([0.4, -0.7, 1.1])
    pos, quat = kin.fk(q_true)
    q = kin.ik_call(pos, quat, q_true + 0.2)
    np.testing.assert_allclose(kin.fk(q)[0], pos, atol=1e-6)


def test_quaternion_conversions_round_trip_including_half_turns():
    rng = np.random.default_rng(4)
    rots = list(Rotation.random(50, random_state=rng).as_quat())
    rots += [(1.0, 0, 0, 0), (0, 1.0, 0, 0), (0, 0, 1.0, 0), (0.6, 0.8, 0, 1e-9)]   # rotations by pi (or nearly)
    for qt in rots:
        qt = np.asarray(qt) / np.linalg.norm(qt)
        R = quaternion_to_matrix(qt)
        np.testing.assert_allclose(R, Rotation.from_quat(qt).as_matrix(), atol=1e-14)
        assert _quat_close(matrix_to_quaternion(R), qt) < 1e-12


# --------------------------------------------------------------------------------------- bad input
def test_bad_input_raises_clear_value_errors():
    path = cached_urdf(build_robot(GripperParams()))
    kin = UrdfKinematics(path)
    with pytest.raises(ValueError, match="no link 'nope'"):
        UrdfKinematics(path, link="nope")
    with pytest.raises(ValueError, match=r"no joint\(s\) \['lbr_iiwa_joint_9'\]"):
        UrdfKinematics(path, joints=ARM_JOINTS[:6] + ("lbr_iiwa_joint_9",))
    with pytest.raises(ValueError, match="not on the chain"):
        UrdfKinematics(path, link="lbr_iiwa_link_5")          # joints 6, 7 are below link 5
    with pytest.raises(ValueError, match="only revolute/continuous"):
        UrdfKinematics(path, link="finger_1", joints=ARM_JOINTS + ("finger_1_joint",))
    with pytest.raises(ValueError, match="does not exist"):
        UrdfKinematics("/nonexistent/robot.urdf")
    with pytest.raises(ValueError, match="quaternion must be finite and non-zero"):
        UrdfKinematics(path, base_orientation=(0, 0, 0, 0))
    with pytest.raises(ValueError, match="base_position must be 3"):
        UrdfKinematics(path, base_position=(0, 0))
    with pytest.raises(ValueError, match=r"q must have shape \(7,\) or \(N, 7\).*got shape \(6,\)"):
        kin.fk(np.zeros(6))
    with pytest.raises(ValueError, match=r"got shape \(2, 3, 7\)"):
        kin.jacobian(np.zeros((2, 3, 7)))
    with pytest.raises(ValueError, match="finite joint angles"):
        kin.fk([0, 0, math.nan, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="IK position must be 3"):
        kin.ik_call((0.5, 0.0), (0, 0, 0, 1), HOME_Q)
    with pytest.raises(ValueError, match=r"q_start must have shape \(7,\)"):
        kin.ik_call((0.5, 0.0, 0.1), (0, 0, 0, 1), np.zeros((2, 7)))
    robot = _synthetic()
    with pytest.raises(ValueError, match="'p1'.*neither in joints nor locked"):
        UrdfKinematics(robot, link="ee", joints=("j1", "j2", "j3"))
    robot.joints.append(Joint(name="dup", type="fixed", parent="base", child="l2", origin=np.eye(4)))
    with pytest.raises(ValueError, match="link 'l2' has more than one parent joint"):
        UrdfKinematics(robot, link="ee", joints=("j1", "j2", "j3"), locked={"p1": 0.0})


def test_satisfies_the_kinematic_model_interface():
    from cell.core.interfaces import KinematicModel

    kin = UrdfKinematics.for_gripper()
    assert isinstance(kin, KinematicModel)
    kin.close()
