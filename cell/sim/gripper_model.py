"""URDF models of the cell, described as data and generated with yourdfpy's dataclasses.

* :class:`GripperParams`: a one-parameter gripper of vertical cylindrical fingers hanging below a
  palm, for the planner's gripper types (``equilateral``, ``parallel-jaw``, ``two-finger``).
* :func:`build_robot`: the KUKA LBR iiwa (``pybullet_data/kuka_iiwa/model.urdf``) with the gripper
  on a fixed flange joint; :func:`build_gripper`: the gripper alone (palm as the root link).
* :func:`build_table`, :func:`build_camera_mount`: static props.
* :func:`check_robot`: tree / limit / mass / inertia / mimic / geometry checks (yourdfpy's
  ``validate()`` only checks required attributes); :func:`write_urdf` checks, then writes the XML
  with the ``<mimic>`` tags that yourdfpy's writer drops.

Frames (metres, radians):

* ``palm``: the planner's gripper frame (origin p, x/y axes) on the plane of the palm's underside,
  z up (away from the fingers). Mounted on the arm, the tool points down (-z world) when palm z is up.
* ``tcp``: the palm frame moved down by the finger length: the centre of the fingertip plane.
* ``finger_k`` (k = 1..n): link frame at the fingertip on the finger axis, axes parallel to the palm;
  in the palm frame its origin is ``(f_k(sigma), -finger_length)`` with ``f_k`` = the planner's
  ``local_fingers(sigma)[k-1]``.

Finger joints: a finger whose planner position moves with sigma sits on a prismatic joint
``finger_k_joint`` along the unit direction of ``d f_k / d sigma`` with joint value
``q_k = gain_k * sigma`` (gain = |d f_k / d sigma|: 1 for equilateral and parallel-jaw thumb, 1/2 for
the two-finger gripper); the first moving finger is the driver and the others carry
``<mimic joint="driver" multiplier="gain_k/gain_driver">``. PyBullet ignores ``<mimic>``:
:mod:`cell.sim.robot` makes JOINT_GEAR constraints from the same data. A finger that does not move with sigma
(parallel-jaw fingers 1, 2) is on a fixed joint.

Arm meshes: PyBullet resolves a relative mesh name only against the URDF file's own directory (not
against ``setAdditionalSearchPath`` when the URDF path is absolute), so the arm's meshes are written as
``kuka_iiwa/meshes/link_k.stl`` (STL for visual and collision) and every written URDF gets them beside
it: :func:`write_urdf` copies the STL files from pybullet_data (with the model's BSD licence) into
``<dir>/kuka_iiwa/meshes``; :func:`cached_urdf` links ``<cache>/kuka_iiwa`` to pybullet_data's copy.
Either file loads from any working directory.
"""
from __future__ import annotations

import hashlib
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import yourdfpy
from lxml import etree
from scipy.spatial.transform import Rotation
from yourdfpy.urdf import (
    Box,
    Collision,
    Color,
    Cylinder,
    Dynamics,
    Geometry,
    Inertial,
    Joint,
    Limit,
    Link,
    Material,
    Mimic,
    Robot,
    Visual,
)

from cell.core.gripper_params import (
    ARM_MESH_DIR,
    ARM_URDF,
    FLANGE_LINK,
    FLANGE_OFFSET,
    CameraMountParams,
    GripperParams,
    TableParams,
)

__all__ = [
    "URDFCheckError", "build_robot", "build_gripper", "build_table", "build_camera_mount", "check_robot",
    "urdf_xml", "write_urdf", "cached_urdf", "default_models",
]

_GREY = Material(name="gripper_grey", color=Color(rgba=np.array([0.35, 0.35, 0.38, 1.0])))
_STEEL = Material(name="finger_steel", color=Color(rgba=np.array([0.75, 0.75, 0.8, 1.0])))


class URDFCheckError(ValueError):
    """A URDF model that fails a structural or physical check (message lists the problems)."""


# --------------------------------------------------------------------------------------- helpers
def _tf(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 transform from URDF xyz / rpy (fixed-axis roll, pitch, yaw)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    T[:3, 3] = xyz
    return T


def _cylinder_inertial(mass: float, radius: float, length: float, origin: np.ndarray) -> Inertial:
    """Solid cylinder along its z axis."""
    ixx = mass * (3 * radius ** 2 + length ** 2) / 12
    return Inertial(origin=origin, mass=mass, inertia=np.diag([ixx, ixx, mass * radius ** 2 / 2]))


def _box_inertial(mass: float, size, origin: np.ndarray) -> Inertial:
    x, y, z = size
    return Inertial(origin=origin, mass=mass,
                    inertia=np.diag([y * y + z * z, x * x + z * z, x * x + y * y]) * mass / 12)


def _solid(name: str, geometry: Geometry, origin: np.ndarray, inertial: Inertial | None,
           material: Material) -> Link:
    return Link(name=name, inertial=inertial,
                visuals=[Visual(name=f"{name}_visual", origin=origin, geometry=geometry, material=material)],
                collisions=[Collision(name=f"{name}_collision", origin=origin, geometry=geometry)])



def _gripper_parts(p: GripperParams) -> tuple[list[Link], list[Joint]]:
    """Palm, tcp and finger links and the joints below the palm (palm link included, not its parent)."""
    t = p.palm_thickness
    if p.kind == "equilateral":
        geom = Geometry(cylinder=Cylinder(radius=p.palm_radius(), length=t))
        origin = _tf((0, 0, t / 2))
        inertial = _cylinder_inertial(p.palm_mass, p.palm_radius(), t, origin)
    else:
        centre, size = p.palm_box()
        geom = Geometry(box=Box(size=size))
        origin = _tf((centre[0], centre[1], t / 2))
        inertial = _box_inertial(p.palm_mass, size, origin)
    links = [_solid("palm", geom, origin, inertial, _GREY)]
    joints = []
    # tcp: a tiny inertial so that no link of the multibody is massless
    links.append(Link(name="tcp", inertial=Inertial(origin=_tf(), mass=1e-3, inertia=np.eye(3) * 1e-8)))
    joints.append(Joint(name="tcp_joint", type="fixed", parent="palm", child="tcp",
                        origin=_tf((0, 0, -p.finger_length))))
    L, r = p.finger_length, p.finger_radius
    drv = p.driver()
    for f in p.fingers():
        fo = _tf((0, 0, L / 2))
        links.append(_solid(f.link, Geometry(cylinder=Cylinder(radius=r, length=L)), fo,
                            _cylinder_inertial(p.finger_mass, r, L, fo), _STEEL))
        origin = _tf((f.origin[0], f.origin[1], -L))
        if not f.moving:
            joints.append(Joint(name=f.joint, type="fixed", parent="palm", child=f.link, origin=origin))
            continue
        mimic = None if f.index == drv.index else Mimic(joint=drv.joint, multiplier=f.gain / drv.gain, offset=0.0)
        joints.append(Joint(
            name=f.joint, type="prismatic", parent="palm", child=f.link, origin=origin,
            axis=np.array([f.axis[0], f.axis[1], 0.0]),
            limit=Limit(effort=p.finger_effort, velocity=p.finger_velocity,
                        lower=f.gain * p.sigma_lower, upper=f.gain * p.sigma_max),
            dynamics=Dynamics(damping=p.finger_damping, friction=0.0), mimic=mimic))
    return links, joints


def _verbatim(fname: str) -> str:
    """yourdfpy's writer passes mesh names through its filename handler: keep them relative."""
    return fname


def _pybullet_data() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


def _arm_robot() -> Robot:
    """The iiwa from pybullet_data, every mesh renamed ``kuka_iiwa/meshes/<stem>.stl``."""
    arm = yourdfpy.URDF.load(str(_pybullet_data() / ARM_URDF), load_meshes=False,
                             build_scene_graph=False, build_collision_scene_graph=False).robot
    for link in arm.links:
        for el in list(link.visuals) + list(link.collisions):
            mesh = el.geometry.mesh if el.geometry is not None else None
            if mesh is not None:
                mesh.filename = f"{ARM_MESH_DIR}/{Path(mesh.filename).stem}.stl"
    return arm


def _arm_licence() -> str:
    """The BSD licence text of pybullet_data's iiwa model (kept with every copy of it)."""
    text = (_pybullet_data() / ARM_URDF).read_text(encoding="utf-8")
    lines = [ln.strip()[4:-3].rstrip() for ln in text.splitlines()
             if ln.strip().startswith("<!--") and ln.strip().endswith("-->")]
    start = next(i for i, ln in enumerate(lines) if ln.startswith("LICENSE"))
    end = next(i for i, ln in enumerate(lines[start:], start) if "SUCH DAMAGE" in ln)
    return "\n".join(lines[start:end + 1]) + "\n"


def _mesh_files(robot: Robot) -> list[str]:
    names = {el.geometry.mesh.filename for link in robot.links for el in list(link.visuals) + list(link.collisions)
             if el.geometry is not None and el.geometry.mesh is not None}
    return sorted(n for n in names if n.startswith(ARM_MESH_DIR + "/"))


def _provide_arm_meshes(robot: Robot, directory: Path, link: bool) -> None:
    """Make the arm meshes the model names resolvable from ``directory`` (copy, or link to pybullet_data)."""
    files = _mesh_files(robot)
    if not files:
        return
    top = ARM_MESH_DIR.split("/")[0]
    if link:
        target, dst = _pybullet_data() / top, directory / top
        if not (dst.is_symlink() and Path(os.readlink(dst)) == target):   # absent, or a stale pybullet_data
            tmp = directory / f".{top}.{os.getpid()}.tmp"
            if tmp.is_symlink():
                tmp.unlink()
            os.symlink(target, tmp, target_is_directory=True)
            os.replace(tmp, dst)
        return
    for name in files:
        src, dst = _pybullet_data() / name, directory / name
        if not dst.exists() or dst.read_bytes() != src.read_bytes():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
    _atomic_write(directory / top / "LICENSE", "Meshes of pybullet_data/kuka_iiwa (copied by cell/sim/gripper_model.py).\n\n"
                  + _arm_licence())


def build_robot(params: GripperParams) -> Robot:
    """The iiwa with the gripper on a fixed ``flange_joint``: palm z = -(link-7 z), palm x = -(link-7 x), so that
    the tcp yaw is 0 at joint 7 = 0 with the tool pointing down in the usual elbow-up posture."""
    arm = _arm_robot()
    links, joints = _gripper_parts(params)
    flange = Joint(name="flange_joint", type="fixed", parent=FLANGE_LINK, child="palm",
                   origin=_tf((0, 0, FLANGE_OFFSET + params.palm_thickness), (0, math.pi, 0)))
    return Robot(name=f"iiwa_{params.name}", links=arm.links + links, joints=arm.joints + [flange] + joints,
                 materials=list(arm.materials) + [_GREY, _STEEL])


def build_gripper(params: GripperParams) -> Robot:
    """The gripper alone, the palm as root link (load it with a fixed base at the palm pose)."""
    links, joints = _gripper_parts(params)
    return Robot(name=f"gripper_{params.name}", links=links, joints=joints, materials=[_GREY, _STEEL])


# --------------------------------------------------------------------------------------- props
def build_table(params: TableParams = TableParams()) -> Robot:
    size = np.array([params.size_x, params.size_y, params.thickness])
    origin = _tf((0, 0, -params.thickness / 2))
    wood = Material(name="table_wood", color=Color(rgba=np.array([0.72, 0.6, 0.45, 1.0])))
    # mass 0: a static body in PyBullet
    link = _solid("table_top", Geometry(box=Box(size=size)), origin,
                  Inertial(origin=origin, mass=0.0, inertia=np.zeros((3, 3))), wood)
    return Robot(name="table", links=[link], materials=[wood])


def build_camera_mount(params: CameraMountParams = CameraMountParams()) -> Robot:
    black = Material(name="mount_black", color=Color(rgba=np.array([0.1, 0.1, 0.1, 1.0])))
    h, b, sp, sb = params.height, params.bar_length, params.post_section, params.bar_section
    post_o = _tf((0, 0, h / 2))
    post = _solid("post", Geometry(box=Box(size=np.array([sp, sp, h]))), post_o,
                  Inertial(origin=post_o, mass=0.0, inertia=np.zeros((3, 3))), black)
    bar_o = _tf((b / 2, 0, 0))
    bar = _solid("bar", Geometry(box=Box(size=np.array([b + sp, sb, sb]))), bar_o,
                 _box_inertial(1.0, (b + sp, sb, sb), bar_o), black)
    cam = Link(name="camera_link", inertial=Inertial(origin=_tf(), mass=1e-3, inertia=np.eye(3) * 1e-8))
    joints = [Joint(name="bar_joint", type="fixed", parent="post", child="bar", origin=_tf((0, 0, h - sb / 2))),
              Joint(name="camera_joint", type="fixed", parent="bar", child="camera_link",
                    origin=_tf((b, 0, -sb / 2)))]
    return Robot(name="camera_mount", links=[post, bar, cam], joints=joints, materials=[black])


# --------------------------------------------------------------------------------------- checks
def _check_inertial(name: str, inertial: Inertial | None, root: bool, problems: list[str]) -> None:
    if inertial is None or inertial.mass is None:
        if not root:
            problems.append(f"link {name!r} has no mass")
        return
    m = inertial.mass
    if not math.isfinite(m) or m < 0 or (m == 0 and not root):
        problems.append(f"link {name!r} has mass {m} (must be > 0; 0 only for a static root)")
        return
    if m == 0:
        return
    I = np.asarray(inertial.inertia, dtype=float)
    if I.shape != (3, 3) or not np.all(np.isfinite(I)) or not np.allclose(I, I.T, atol=1e-12):
        problems.append(f"link {name!r} has a non-symmetric or malformed inertia")
        return
    e = np.linalg.eigvalsh(I)
    if e[0] <= 0:
        problems.append(f"link {name!r} inertia is not positive definite (eigenvalues {e})")
    elif e[2] > e[0] + e[1] + 1e-12 * e[2]:
        problems.append(f"link {name!r} inertia violates the triangle inequality (eigenvalues {e})")


def _check_geometry(owner: str, geometry: Geometry | None, problems: list[str]) -> None:
    if geometry is None:
        problems.append(f"{owner} has no geometry")
        return
    if geometry.box is not None and not np.all(np.asarray(geometry.box.size) > 0):
        problems.append(f"{owner} box size {geometry.box.size} must be positive")
    if geometry.cylinder is not None and not (geometry.cylinder.radius > 0 and geometry.cylinder.length > 0):
        problems.append(f"{owner} cylinder radius/length must be positive")
    if geometry.sphere is not None and not geometry.sphere.radius > 0:
        problems.append(f"{owner} sphere radius must be positive")
    if geometry.mesh is not None and not geometry.mesh.filename:
        problems.append(f"{owner} mesh has no filename")
    if all(g is None for g in (geometry.box, geometry.cylinder, geometry.sphere, geometry.mesh)):
        problems.append(f"{owner} geometry is empty")


def check_robot(robot: Robot) -> None:
    """Raise URDFCheckError unless the model is one tree with valid limits, masses, inertias, mimics and
    geometry. Returns None when everything holds."""
    problems: list[str] = []
    links = {l.name: l for l in robot.links}
    joints = {j.name: j for j in robot.joints}
    if len(links) != len(robot.links):
        problems.append("duplicate link names")
    if len(joints) != len(robot.joints):
        problems.append("duplicate joint names")
    parent_of: dict[str, str] = {}
    for j in robot.joints:
        for role, ln in (("parent", j.parent), ("child", j.child)):
            if ln not in links:
                problems.append(f"joint {j.name!r} {role} link {ln!r} does not exist")
        if j.child in parent_of:
            problems.append(f"link {j.child!r} is the child of more than one joint")
        parent_of[j.child] = j.parent
        if j.type not in ("fixed", "revolute", "prismatic", "continuous", "floating", "planar"):
            problems.append(f"joint {j.name!r} has unknown type {j.type!r}")
        if j.type in ("revolute", "prismatic", "continuous"):
            ax = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=float)
            if ax.shape != (3,) or abs(np.linalg.norm(ax) - 1) > 1e-9:
                problems.append(f"joint {j.name!r} axis {ax} is not a unit vector")
        if j.type in ("revolute", "prismatic"):
            lim = j.limit
            if lim is None or lim.lower is None or lim.upper is None:
                problems.append(f"joint {j.name!r} has no position limits")
            elif not lim.lower < lim.upper:
                problems.append(f"joint {j.name!r} limits [{lim.lower}, {lim.upper}] are empty")
            if lim is not None and not ((lim.effort or 0) > 0 and (lim.velocity or 0) > 0):
                problems.append(f"joint {j.name!r} needs positive effort and velocity limits")
        if j.mimic is not None:
            src = joints.get(j.mimic.joint)
            if src is None:
                problems.append(f"joint {j.name!r} mimics missing joint {j.mimic.joint!r}")
            elif src is j or src.type != j.type or src.mimic is not None:
                problems.append(f"joint {j.name!r} mimic of {src.name!r} must target another non-mimic "
                                f"joint of the same type")
            if j.mimic.multiplier is None or j.mimic.offset is None or not (
                    math.isfinite(j.mimic.multiplier) and j.mimic.multiplier != 0 and math.isfinite(j.mimic.offset)):
                problems.append(f"joint {j.name!r} mimic needs a finite non-zero multiplier and a finite offset")
    roots = [n for n in links if n not in parent_of]
    if len(roots) != 1:
        problems.append(f"the model must have exactly one root link, found {roots}")
    else:
        children: dict[str, list[str]] = {}
        for c, par in parent_of.items():
            children.setdefault(par, []).append(c)
        seen, stack = set(), [roots[0]]
        while stack:
            n = stack.pop()
            if n in seen:
                continue
            seen.add(n)
            stack.extend(children.get(n, []))
        unreached = sorted(set(links) - seen)
        if unreached:
            problems.append(f"links not connected to the root {roots[0]!r} (cycle or detached): {unreached}")
    for name, link in links.items():
        _check_inertial(name, link.inertial, root=bool(roots) and name == roots[0], problems=problems)
        for el in link.visuals:
            _check_geometry(f"link {name!r} visual", el.geometry, problems)
        for el in link.collisions:
            _check_geometry(f"link {name!r} collision", el.geometry, problems)
    if problems:
        raise URDFCheckError(f"URDF {robot.name!r}: " + "; ".join(problems))


# --------------------------------------------------------------------------------------- writing
def urdf_xml(robot: Robot) -> str:
    """The URDF text of a checked model, ``<mimic>`` tags included."""
    check_robot(robot)
    tree = yourdfpy.URDF(robot=robot, build_scene_graph=False, load_meshes=False,
                         filename_handler=_verbatim).write_xml()
    mimics = {j.name: j.mimic for j in robot.joints if j.mimic is not None}
    for el in tree.getroot().iter("joint"):
        m = mimics.get(el.get("name"))
        if m is not None:
            etree.SubElement(el, "mimic", attrib={"joint": m.joint, "multiplier": repr(float(m.multiplier)),
                                                  "offset": repr(float(m.offset))})
    header = "<!-- generated by cell/sim/gripper_model.py (scripts/build_urdf.py); do not edit -->\n"
    if _mesh_files(robot):
        header += "<!-- the arm is pybullet_data/kuka_iiwa/model.urdf:\n" + _arm_licence().replace("--", "- -") + "-->\n"
    body = etree.tostring(tree.getroot(), pretty_print=True, encoding="unicode")
    return '<?xml version="1.0" encoding="utf-8"?>\n' + header + body


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def write_urdf(robot: Robot, path: str | os.PathLike) -> Path:
    """Check the model, write its URDF atomically to ``path`` and copy the arm meshes it uses beside it
    (``kuka_iiwa/meshes``); returns the path."""
    path = Path(path)
    _atomic_write(path, urdf_xml(robot))
    _provide_arm_meshes(robot, path.parent, link=False)
    return path


def cached_urdf(robot: Robot, directory: str | os.PathLike | None = None) -> Path:
    """Write the model once to ``directory`` (default: a per-user temp cache) under a name holding the
    hash of its text, and return the path. Safe with parallel workers (atomic replace)."""
    text = urdf_xml(robot)
    digest = hashlib.sha1(text.encode()).hexdigest()[:16]
    d = Path(directory) if directory is not None else Path(tempfile.gettempdir()) / f"caging_cell_urdf_{os.getuid()}"
    path = d / f"{robot.name}_{digest}.urdf"
    if not path.exists():
        _atomic_write(path, text)
    _provide_arm_meshes(robot, d, link=True)
    return path


def default_models() -> dict[str, Robot]:
    """The models committed in ``urdf/`` (file stem -> model)."""
    eq = GripperParams(kind="equilateral", sigma_max=0.12)
    pj = GripperParams(kind="parallel-jaw", sigma_max=0.15, c=0.05)
    tf = GripperParams(kind="two-finger", sigma_max=0.12)
    out: dict[str, Robot] = {}
    for p in (eq, pj, tf):
        out[f"iiwa_{p.name}"] = build_robot(p)
        out[f"gripper_{p.name}"] = build_gripper(p)
    out["table"] = build_table()
    out["camera_mount"] = build_camera_mount()
    return out
