"""URDF generation: own structural checks, committed files current, loading from a clean cwd, mimic
tags, layout cross-checked with yourdfpy FK and the planner, props."""
import importlib.util
import math
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
import pytest
import yourdfpy
from yourdfpy.urdf import Inertial, Joint, Limit, Link, Mimic, Robot

from cell.core.gripper_params import ARM_JOINTS, CameraMountParams, GripperParams, TableParams
from cell.sim import gripper_model as gm
from cell.sim.gripper_model import (
    URDFCheckError,
    build_camera_mount,
    build_gripper,
    build_robot,
    build_table,
    check_robot,
)
from cell.sim.simulator import Simulator
from planner.grippers import EquilateralGripper, ParallelJawGripper, gripper_from_dict

ROOT = Path(__file__).resolve().parents[2]
URDF_DIR = ROOT / "urdf"


def _link(name, mass=1.0, inertia=None):
    return Link(name=name, inertial=Inertial(origin=np.eye(4), mass=mass,
                                             inertia=np.eye(3) * 1e-3 if inertia is None else inertia))


def _joint(name, parent, child, kind="fixed", **kw):
    return Joint(name=name, type=kind, parent=parent, child=child, origin=np.eye(4), **kw)


def _good():
    lim = Limit(effort=1.0, velocity=1.0, lower=0.0, upper=0.1)
    return Robot(name="t", links=[_link("a", 0.0), _link("b"), _link("c")],
                 joints=[_joint("ab", "a", "b", "prismatic", axis=np.array([1.0, 0, 0]), limit=lim),
                         _joint("ac", "a", "c", "prismatic", axis=np.array([0, 1.0, 0]), limit=lim,
                                mimic=Mimic(joint="ab", multiplier=1.0, offset=0.0))])


def test_check_accepts_a_good_tree_and_rejects_broken_ones():
    check_robot(_good())
    cases = {
        "does not exist": lambda r: setattr(r.joints[0], "parent", "nowhere"),
        "exactly one root": lambda r: r.links.append(_link("orphan")),
        "mass": lambda r: setattr(r.links[1].inertial, "mass", -1.0),
        "positive definite": lambda r: setattr(r.links[1].inertial, "inertia", np.diag([1e-3, 1e-3, -1e-3])),
        "triangle": lambda r: setattr(r.links[1].inertial, "inertia", np.diag([1e-3, 1e-3, 5e-3])),
        "limits": lambda r: setattr(r.joints[0].limit, "upper", -1.0),
        "unit vector": lambda r: setattr(r.joints[0], "axis", np.array([1.0, 1.0, 0])),
        "mimics missing": lambda r: setattr(r.joints[1].mimic, "joint", "nope"),
        "more than one joint": lambda r: r.joints.append(_joint("bc2", "b", "c")),
    }
    for fragment, breaker in cases.items():
        r = _good()
        breaker(r)
        with pytest.raises(URDFCheckError, match=fragment) as exc:
            check_robot(r)
        assert "\n" not in str(exc.value)
    # a cycle with a single root still leaves links unreachable
    r = _good()
    r.links.append(_link("d"))
    r.links.append(_link("e"))
    r.joints += [_joint("de", "d", "e"), _joint("ed", "e", "d")]
    with pytest.raises(URDFCheckError, match="not connected"):
        check_robot(r)


@pytest.mark.parametrize("kind,kw", [("equilateral", {}), ("parallel-jaw", {"c": 0.05}), ("two-finger", {})])
def test_generated_models_pass_the_checks(kind, kw):
    params = GripperParams(kind=kind, sigma_max=0.12, **kw)
    for model in (build_robot(params), build_gripper(params)):
        check_robot(model)
    names = {j.name for j in build_robot(params).joints}
    assert set(ARM_JOINTS) <= names and {"flange_joint", "tcp_joint", "finger_1_joint", "finger_2_joint"} <= names


def test_committed_urdf_files_are_current():
    spec = importlib.util.spec_from_file_location("build_urdf", ROOT / "scripts" / "build_urdf.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--check", "--out", str(URDF_DIR)]) == 0
    for stem, model in gm.default_models().items():
        assert (URDF_DIR / f"{stem}.urdf").read_text() == gm.urdf_xml(model)


def test_committed_robot_loads_from_a_clean_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with Simulator() as sim:
        body = sim.load_urdf(URDF_DIR / "iiwa_equilateral.urdf", fixed_base=True)
        names = [sim.joint_info(body, j)[1].decode() for j in range(sim.num_joints(body))]
        assert names[:7] == list(ARM_JOINTS)
        for j in range(7):   # every arm link got its real mesh, the copy beside the URDF
            shapes = p.getCollisionShapeData(body, j, physicsClientId=sim.client)
            assert shapes and shapes[0][2] == p.GEOM_MESH
            assert shapes[0][4].decode().startswith(str(URDF_DIR / "kuka_iiwa" / "meshes"))
    text = (URDF_DIR / "iiwa_equilateral.urdf").read_text()
    assert 'filename="kuka_iiwa/meshes/link_0.stl"' in text and str(ROOT) not in text
    # the vendored meshes are pybullet_data's, byte for byte
    src = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "meshes" / "link_3.stl"
    assert (URDF_DIR / "kuka_iiwa" / "meshes" / "link_3.stl").read_bytes() == src.read_bytes()


def test_cached_urdf_loads_from_a_clean_cwd(tmp_path, monkeypatch):
    """A model written to a fresh cache directory (meshes linked to pybullet_data) loads anywhere."""
    path = gm.cached_urdf(build_robot(GripperParams(kind="two-finger", sigma_max=0.1)), tmp_path / "cache")
    assert gm.cached_urdf(build_robot(GripperParams(kind="two-finger", sigma_max=0.1)), tmp_path / "cache") == path
    monkeypatch.chdir(tmp_path)
    with Simulator() as sim:
        body = sim.load_urdf(path, fixed_base=True)
        assert p.getCollisionShapeData(body, 6, physicsClientId=sim.client)[0][2] == p.GEOM_MESH


def test_mimic_tags_survive_and_drive_the_followers_in_yourdfpy():
    """yourdfpy's writer drops <mimic>; ours keeps it, and yourdfpy FK of the written file puts the
    fingers where the planner says (an independent check of the layout)."""
    text = (URDF_DIR / "gripper_equilateral.urdf").read_text()
    assert text.count("<mimic ") == 2
    u = yourdfpy.URDF.load(str(URDF_DIR / "gripper_equilateral.urdf"), load_meshes=False)
    mimics = {j.name: j.mimic for j in u.robot.joints if j.mimic is not None}
    assert set(mimics) == {"finger_2_joint", "finger_3_joint"}
    assert all(m.joint == "finger_1_joint" and m.multiplier == 1.0 for m in mimics.values())
    planner = EquilateralGripper(0.12)
    for s in (0.12, 0.07, 0.02):
        u.update_cfg({"finger_1_joint": s})
        tips = np.array([u.get_transform(f"finger_{k}", "palm")[:3, 3] for k in (1, 2, 3)])
        np.testing.assert_allclose(tips[:, :2], planner.local_fingers(s), atol=1e-12)
        np.testing.assert_allclose(tips[:, 2], -0.08, atol=1e-12)
        np.testing.assert_allclose(u.get_transform("tcp", "palm")[:3, 3], [0, 0, -0.08], atol=1e-12)


def test_parallel_jaw_layout_and_joints():
    params = GripperParams(kind="parallel-jaw", sigma_max=0.15, c=0.05)
    specs = params.fingers()
    assert [f.moving for f in specs] == [False, False, True]
    assert specs[0].origin == (-0.025, 0.0) and specs[1].origin == (0.025, 0.0)
    assert specs[2].axis == (0.0, 1.0) and specs[2].gain == 1.0
    u = yourdfpy.URDF(robot=build_gripper(params), load_meshes=False)
    planner = ParallelJawGripper(0.05, 0.15)
    for s in (0.15, 0.06):
        u.update_cfg({"finger_3_joint": s})
        tips = np.array([u.get_transform(f"finger_{k}", "palm")[:3, 3] for k in (1, 2, 3)])
        np.testing.assert_allclose(tips[:, :2], planner.local_fingers(s), atol=1e-12)
    joints = {j.name: j for j in build_gripper(params).joints}
    assert joints["finger_1_joint"].type == "fixed" and joints["finger_3_joint"].limit.upper == 0.15


def test_two_finger_joint_values_are_half_sigma():
    params = GripperParams(kind="two-finger", sigma_max=0.12)
    joints = {j.name: j for j in build_gripper(params).joints}
    assert joints["finger_1_joint"].limit.upper == pytest.approx(0.06)
    assert params.driver().gain == 0.5


def test_flange_mount_points_the_tool_down_with_zero_yaw():
    """At joint angles giving link-7 z = world -z, the palm z is world +z and fingers hang below."""
    u = yourdfpy.URDF(robot=build_robot(GripperParams()), load_meshes=False)
    T7 = u.get_transform("lbr_iiwa_link_7", "lbr_iiwa_link_0")
    Tp = u.get_transform("palm", "lbr_iiwa_link_0")
    np.testing.assert_allclose(Tp[:3, 2], -T7[:3, 2], atol=1e-12)
    np.testing.assert_allclose(Tp[:3, 0], -T7[:3, 0], atol=1e-12)
    d = Tp[:3, 3] - T7[:3, 3]
    assert np.dot(d, T7[:3, 2]) == pytest.approx(gm.FLANGE_OFFSET + GripperParams().palm_thickness)
    Tt = u.get_transform("tcp", "lbr_iiwa_link_0")
    np.testing.assert_allclose(Tt[:3, 3] - Tp[:3, 3], -0.08 * Tp[:3, 2], atol=1e-12)


def test_params_from_planner_and_bad_params():
    g = gripper_from_dict({"type": "parallel-jaw", "c": 0.06, "sigma_max": 0.14})
    params = GripperParams.from_planner(g, finger_radius=0.004)
    assert (params.kind, params.c, params.sigma_max, params.finger_radius) == ("parallel-jaw", 0.06, 0.14, 0.004)
    assert params.planner_gripper().to_dict() == g.to_dict()
    assert GripperParams.from_planner({"type": "equilateral", "sigma_max": 0.1}).sigma_max == 0.1
    eq = GripperParams()
    assert eq.sigma_lower == pytest.approx((2 * 0.005 + 0.001) / math.sqrt(3))
    bad = [     # (fields, message, the key the error names)
        (dict(kind="triangle"), "kind must be one of 'equilateral'", "kind"),
        (dict(finger_radius=-0.01), r"finger_radius \(m\) must be > 0", "finger_radius"),
        (dict(kind="parallel-jaw"), "c ", "c"),
        (dict(kind="parallel-jaw", c=0.008), "too small", "c"),
        (dict(c=0.05), "only to the parallel-jaw", "c"),
        (dict(sigma_min=0.001), "overlap", "sigma_min"),
        (dict(sigma_min=0.13), "must exceed", "sigma_max"),
        (dict(sigma_max=float("nan")), "sigma_max", "sigma_max"),
    ]
    for kw, msg, key in bad:
        with pytest.raises(ValueError, match=msg) as exc:
            GripperParams(**kw)
        assert "\n" not in str(exc.value) and exc.value.path == key and str(exc.value).startswith(key)


def test_table_and_camera_mount(tmp_path):
    check_robot(build_table())
    check_robot(build_camera_mount())
    with Simulator() as sim:
        table = sim.load_table()
        lo, hi = p.getAABB(table, -1, physicsClientId=sim.client)
        assert hi[2] == pytest.approx(0.0, abs=1e-6)            # top face at z = 0
        assert hi[0] - lo[0] == pytest.approx(TableParams().size_x, abs=1e-6)
        mount = sim.load_camera_mount()
        links = {sim.joint_info(mount, j)[12].decode(): j for j in range(sim.num_joints(mount))}
        cam = sim.link_state(mount, links["camera_link"])[4]
        prm = CameraMountParams()
        # the default mount stands behind the table and reaches back over the table centre
        np.testing.assert_allclose(cam, [0.95 - prm.bar_length, 0.0, prm.height - prm.bar_section], atol=1e-9)
    with pytest.raises(ValueError, match="size_x"):
        TableParams(size_x=0.0)
