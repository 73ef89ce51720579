"""Objects of the pick cell in PyBullet: extruded prisms from planner contours, and mesh parts (the duck,
the part library of pybullet_data meshes and a user's OBJ / STL / URDF files, made by :mod:`cell.sim.parts`).

Frames: the world is the table frame (metres, z up, table surface at ``z = table_z``). A prism's
body (link) frame is the contour's object frame with z = 0 on the prism's BOTTOM face, so an upright
prism at rest has pose ``(x, y, theta, z = table_z)`` and its outline in the table frame is
``R(theta) contour + (x, y)``. PyBullet keeps body poses at the centre of mass (the inertial frame);
:func:`object_pose` converts back to the link frame.

Concave prisms become a compound of convex prisms (an exact Hertel-Mehlhorn decomposition of a
dense polygon of the contour, written as an OBJ with one ``o partK`` group per piece), because a
dynamic concave GEOM_MESH has no inertia and falls through other dynamic bodies. Convex prisms are
a single convex mesh. Mass properties are the exact ones of the prism (uniform density), set
explicitly. The collision margin is set small (``collision_margin``, default 0.1 mm): measured on
this stack, ``changeDynamics(collisionMargin=...)`` does reach every convex part of a body built
with createCollisionShape(fileName=OBJ) + createMultiBody (a prism then rests 0.09 mm high and
closest-point queries read 0.1 mm short), whereas a loadURDF'd mesh keeps PyBullet's 1 mm margin;
so the shipped meshes (:func:`spawn_mesh`) are built the same way instead of from their URDFs.
"""
from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cell.core.frames import yaw_quaternion
from cell.core.meshes import DUCK, MESHES
from cell.sim.rotations import quat_from_matrix
from planner.contour import Contour, polygon_signed_area

if TYPE_CHECKING:  # the Simulator (and PyBullet) only imported when a body is spawned
    from cell.sim.simulator import Simulator

__all__ = [
    "ObjectError", "PrismMesh", "prism_mesh", "contour_polygon", "convex_decomposition", "triangulate_polygon",
    "is_convex", "convex_parts_mass_properties", "default_mesh_dir", "spawn_prism", "spawn_mesh", "object_pose",
]

log = logging.getLogger(__name__)


class ObjectError(ValueError):
    """Bad object description or a failed spawn."""


def _cross2(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


# ---------------------------------------------------------------------------------------- polygons
def contour_polygon(contour: Contour, chord_tol: float = 2e-5) -> np.ndarray:
    """Dense CCW polygon (k, 2) of a contour (m): each span is split into equal parameter steps so
    the chord deviates at most ``chord_tol`` (m) from the curve (quadratic span: deviation of a chord
    over parameter step h is |c| h^2 / 4, c the span's second coefficient)."""
    if not chord_tol > 0:
        raise ObjectError(f"chord_tol must be positive, got {chord_tol}")
    _, _, c = contour.coefficients
    cn = np.linalg.norm(c, axis=1)
    m = np.maximum(1, np.ceil(np.sqrt(cn / (4.0 * chord_tol)))).astype(int)
    s = np.concatenate([i + np.arange(mi) / mi for i, mi in enumerate(m)])
    pts = contour.eval(s)
    if polygon_signed_area(pts) < 0:
        pts = pts[::-1]
    return pts


def _turns(P: np.ndarray) -> np.ndarray:
    """Cross product of the incoming and outgoing edge at every vertex of a closed polygon."""
    return _cross2(P - np.roll(P, 1, axis=0), np.roll(P, -1, axis=0) - P)


def is_convex(P: np.ndarray, rel_tol: float = 1e-9) -> bool:
    """True if the CCW polygon P (k, 2) has no reflex vertex (collinear vertices allowed)."""
    scale = float(np.ptp(P, axis=0).max()) ** 2
    return bool(np.all(_turns(P) >= -rel_tol * scale))


def triangulate_polygon(P: np.ndarray) -> np.ndarray:
    """Ear-clipping triangulation of a simple CCW polygon (k, 2): (k-2, 3) vertex indices, CCW."""
    P = np.asarray(P, dtype=float)
    k = P.shape[0]
    if k < 3:
        raise ObjectError(f"a polygon needs at least 3 vertices, got {k}")
    scale2 = float(np.ptp(P, axis=0).max()) ** 2
    eps = 1e-12 * scale2
    nxt = list(range(1, k)) + [0]
    prv = [k - 1] + list(range(k - 1))
    alive = k

    def turn(i):
        a, b, c = P[prv[i]], P[i], P[nxt[i]]
        return (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])

    reflex = {i for i in range(k) if turn(i) < -eps}

    def is_ear(i):
        if turn(i) <= eps:
            return False
        if not reflex:
            return True
        a, b, c = P[prv[i]], P[i], P[nxt[i]]
        cand = [j for j in reflex if j not in (prv[i], i, nxt[i])]
        if not cand:
            return True
        Q = P[cand]
        # inside or on the triangle (a, b, c), CCW
        d1 = _cross2(b - a, Q - a)
        d2 = _cross2(c - b, Q - b)
        d3 = _cross2(a - c, Q - c)
        return not bool(np.any((d1 >= -eps) & (d2 >= -eps) & (d3 >= -eps)))

    tris = []
    i = 0
    misses = 0
    while alive > 3:
        if is_ear(i):
            a, c = prv[i], nxt[i]
            tris.append((a, i, c))
            nxt[a], prv[c] = c, a
            reflex.discard(i)
            alive -= 1
            for j in (a, c):
                if j in reflex and turn(j) >= -eps:
                    reflex.discard(j)
            misses = 0
            i = a
        else:
            i = nxt[i]
            misses += 1
            if misses > alive:
                # no strict ear (numerically degenerate input): clip the most convex vertex left
                j, best = i, -np.inf
                for _ in range(alive):
                    t = turn(j)
                    if t > best:
                        best, i = t, j
                    j = nxt[j]
                log.warning("ear clipping found no strict ear among %d vertices; clipping the most convex", alive)
                a, c = prv[i], nxt[i]
                tris.append((a, i, c))
                nxt[a], prv[c] = c, a
                reflex.discard(i)
                alive -= 1
                misses = 0
    tris.append((prv[i], i, nxt[i]))
    return np.array(tris, dtype=int)


def convex_decomposition(P: np.ndarray, rel_tol: float = 1e-9) -> list[np.ndarray]:
    """Hertel-Mehlhorn decomposition of a simple CCW polygon (k, 2) into convex CCW pieces:
    triangulate, then delete every diagonal whose removal keeps both neighbouring pieces convex
    (longest diagonals first). Returns a list of vertex-index arrays into P. A convex polygon comes
    back as one piece."""
    P = np.asarray(P, dtype=float)
    if is_convex(P, rel_tol):
        return [np.arange(P.shape[0])]
    eps = rel_tol * float(np.ptp(P, axis=0).max()) ** 2
    tris = triangulate_polygon(P)
    pieces: dict[int, list[int]] = {t: list(map(int, tri)) for t, tri in enumerate(tris)}
    owner: dict[tuple[int, int], int] = {}
    for t, tri in pieces.items():
        for a, b in zip(tri, tri[1:] + tri[:1]):
            owner[(a, b)] = t
    k = P.shape[0]
    diagonals = {(min(a, b), max(a, b)) for (a, b) in owner
                 if (b, a) in owner and (b - a) % k not in (1, k - 1)}
    order = sorted(diagonals, key=lambda e: -float(np.linalg.norm(P[e[0]] - P[e[1]])))

    def convex_at(prev, v, nxt_):
        return _cross2(P[v] - P[prev], P[nxt_] - P[v]) >= -eps

    for a, b in order:
        if (a, b) not in owner or (b, a) not in owner:
            continue
        A, B = owner[(a, b)], owner[(b, a)]
        if A == B:
            continue
        pa, pb = pieces[A], pieces[B]
        ia = pa.index(b)  # A contains edge a->b: rotate A to start at b and end at a
        ra = pa[ia:] + pa[:ia]
        ib = pb.index(a)  # B contains edge b->a: rotate B to start at a and end at b
        rb = pb[ib:] + pb[:ib]
        # merged: b ... a (from A), then B's inner vertices from a to b
        if not (convex_at(ra[-2], a, rb[1]) and convex_at(rb[-2], b, ra[1])):
            continue
        merged = ra + rb[1:-1]
        del owner[(a, b)], owner[(b, a)]
        del pieces[B]
        pieces[A] = merged
        for u, w in zip(merged, merged[1:] + merged[:1]):
            owner[(u, w)] = A
    return [np.array(v, dtype=int) for v in pieces.values()]


# ---------------------------------------------------------------------------------------- prism data
@dataclass(frozen=True, eq=False)
class PrismMesh:
    """Geometry and mass properties of an extruded prism in its link frame (m, kg, kg m^2).

    polygon: dense CCW outline (k, 2). pieces: convex CCW pieces (index arrays into polygon).
    triangles: cap triangulation (k-2, 3). height: extrusion (m), bottom at z = 0.
    area (m^2), centroid (2,) (m); com = (cx, cy, h/2). inertia: 3x3 inertia tensor about the
    COM for ``mass`` (kg), in link-frame axes."""

    polygon: np.ndarray
    pieces: list
    triangles: np.ndarray
    height: float
    mass: float
    area: float
    centroid: np.ndarray
    inertia: np.ndarray

    @property
    def com(self) -> np.ndarray:
        return np.array([self.centroid[0], self.centroid[1], 0.5 * self.height])

    @property
    def convex(self) -> bool:
        return len(self.pieces) == 1

    def principal(self) -> tuple[np.ndarray, float]:
        """Principal moments (3,) and the rotation angle phi (rad) about z of the principal axes."""
        I = self.inertia
        phi = 0.5 * np.arctan2(2.0 * I[0, 1], I[0, 0] - I[1, 1])
        c, s = np.cos(phi), np.sin(phi)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        D = Rz.T @ I @ Rz
        return np.array([D[0, 0], D[1, 1], D[2, 2]]), float(phi)


def _polygon_moments(P: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Area, centroid and the central second moments [[Sxx, Sxy], [Sxy, Syy]] (Sxx = int x^2 dA)."""
    x, y = P[:, 0], P[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    A = cr.sum() / 2.0
    cx = ((x + xn) * cr).sum() / (6.0 * A)
    cy = ((y + yn) * cr).sum() / (6.0 * A)
    Sxx = ((x * x + x * xn + xn * xn) * cr).sum() / 12.0 - A * cx * cx
    Syy = ((y * y + y * yn + yn * yn) * cr).sum() / 12.0 - A * cy * cy
    Sxy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cr).sum() / 24.0 - A * cx * cy
    return float(A), np.array([cx, cy]), np.array([[Sxx, Sxy], [Sxy, Syy]])


def prism_mesh(contour: Contour, height: float, mass: float = 0.1, chord_tol: float = 2e-5) -> PrismMesh:
    """Dense polygon, convex decomposition and exact uniform-density mass properties of the prism
    obtained by extruding ``contour`` (object frame, m) by ``height`` (m)."""
    if not (height > 0 and np.isfinite(height)):
        raise ObjectError(f"prism height must be positive, got {height}")
    if not (mass > 0 and np.isfinite(mass)):
        raise ObjectError(f"mass must be positive, got {mass}")
    if not isinstance(contour, Contour):
        raise ObjectError(f"contour must be a planner.contour.Contour, got {type(contour).__name__}")
    P = contour_polygon(contour, chord_tol)
    A, c, S = _polygon_moments(P)
    pieces = convex_decomposition(P)
    tris = triangulate_polygon(P)
    rho = mass / A
    h = float(height)
    Ixx = rho * S[1, 1] + mass * h * h / 12.0
    Iyy = rho * S[0, 0] + mass * h * h / 12.0
    Izz = rho * (S[0, 0] + S[1, 1])
    Ixy = -rho * S[0, 1]
    I = np.array([[Ixx, Ixy, 0.0], [Ixy, Iyy, 0.0], [0.0, 0.0, Izz]])
    return PrismMesh(P, pieces, tris, h, float(mass), A, c, I)


def _fmt(v) -> str:
    return " ".join(f"{float(a):.9g}" for a in v)


def _prism_obj_part(lines: list, P: np.ndarray, h: float, base: int, tris: np.ndarray | None) -> int:
    """Append vertices and faces of the prism over polygon P to OBJ lines; return the vertex count."""
    k = P.shape[0]
    for q in P:
        lines.append(f"v {_fmt((q[0], q[1], 0.0))}")
    for q in P:
        lines.append(f"v {_fmt((q[0], q[1], h))}")
    if tris is None:  # convex piece: fan
        tris = np.array([(0, j, j + 1) for j in range(1, k - 1)], dtype=int)
    for a, b, c in tris:  # top (CCW seen from +z) and bottom (reversed)
        lines.append(f"f {base + k + a + 1} {base + k + b + 1} {base + k + c + 1}")
        lines.append(f"f {base + c + 1} {base + b + 1} {base + a + 1}")
    for j in range(k):
        i0, i1 = j, (j + 1) % k
        lines.append(f"f {base + i0 + 1} {base + i1 + 1} {base + k + i1 + 1}")
        lines.append(f"f {base + i0 + 1} {base + k + i1 + 1} {base + k + i0 + 1}")
    return 2 * k


def _write_objs(mesh: PrismMesh, mesh_dir: Path) -> tuple[Path, Path]:
    """Write (collision OBJ with one ``o partK`` per convex piece, visual OBJ of the whole prism);
    the file names hash the content, so PyBullet's per-filename mesh cache never serves stale data."""
    col = ["# convex decomposition of an extruded prism; one group per convex piece"]
    base = 0
    for kpart, idx in enumerate(mesh.pieces):
        col.append(f"o part{kpart}")
        base += _prism_obj_part(col, mesh.polygon[idx], mesh.height, base, None)
    vis = ["# extruded prism (visual)", "o prism"]
    _prism_obj_part(vis, mesh.polygon, mesh.height, 0, mesh.triangles)
    col_txt = "\n".join(col) + "\n"
    vis_txt = "\n".join(vis) + "\n"
    key = hashlib.sha1((col_txt + vis_txt).encode()).hexdigest()[:16]
    mesh_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, txt in ((f"prism_{key}_col.obj", col_txt), (f"prism_{key}_vis.obj", vis_txt)):
        path = mesh_dir / name
        if not path.exists():
            tmp = path.with_suffix(f".tmp{os.getpid()}")
            tmp.write_text(txt)
            os.replace(tmp, path)
        paths.append(path)
    return paths[0], paths[1]


def default_mesh_dir() -> Path:
    """Cache directory for generated OBJ files ($CELL_MESH_DIR or <tmp>/cell_meshes)."""
    return Path(os.environ.get("CELL_MESH_DIR", Path(tempfile.gettempdir()) / "cell_meshes"))


def spawn_prism(sim: Simulator, contour: Contour, height: float, pose_xy_theta=(0.0, 0.0, 0.0),
                mass: float = 0.1, friction: float = 0.5, table_z: float = 0.0, *, drop: float = 0.0,
                rgba=(0.85, 0.35, 0.2, 1.0), collision_margin: float = 1e-4, chord_tol: float = 2e-5,
                mesh_dir: str | os.PathLike | None = None) -> int:
    """Spawn the prism ``contour`` (object frame, m) extruded by ``height`` (m) as a dynamic body.

    pose_xy_theta: (x, y, theta) of the object frame on the table (m, m, rad); the bottom face is put
    at ``table_z + drop``. mass (kg), friction: lateral friction coefficient. Returns the body id.
    Convex contours give one convex mesh, concave ones a compound of convex prisms (see module doc).
    ``sim``: the :class:`~cell.sim.simulator.Simulator`."""
    from cell.sim.simulator import require_simulator

    require_simulator(sim, "spawn_prism")

    pose = np.asarray(pose_xy_theta, dtype=float)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ObjectError(f"pose_xy_theta must be finite (x, y, theta), got {pose_xy_theta!r}")
    if not (friction >= 0 and np.isfinite(friction)):
        raise ObjectError(f"friction must be >= 0, got {friction}")
    mesh = prism_mesh(contour, height, mass, chord_tol)
    col_path, vis_path = _write_objs(mesh, Path(mesh_dir) if mesh_dir is not None else default_mesh_dir())
    cs = sim.collision_shape(sim.GEOM_MESH, fileName=str(col_path))
    vs = sim.visual_shape(sim.GEOM_MESH, fileName=str(vis_path), rgbaColor=list(rgba))
    if cs < 0 or vs < 0:
        raise ObjectError(f"PyBullet could not load the prism meshes {col_path.name}, {vis_path.name}")
    moments, phi = mesh.principal()
    body = sim.multi_body(
        baseMass=mesh.mass, baseCollisionShapeIndex=cs, baseVisualShapeIndex=vs,
        basePosition=[pose[0], pose[1], table_z + drop], baseOrientation=yaw_quaternion(pose[2]),
        baseInertialFramePosition=mesh.com.tolist(), baseInertialFrameOrientation=yaw_quaternion(phi))
    if body < 0:
        raise ObjectError("PyBullet createMultiBody failed for the prism")
    sim.change_dynamics(body, -1, lateralFriction=float(friction), spinningFriction=0.0, rollingFriction=0.0,
                        restitution=0.0, localInertiaDiagonal=moments.tolist(),
                        collisionMargin=float(collision_margin))
    log.debug("spawned prism body %d: %d convex piece(s), %d polygon vertices, area %.4g m^2",
              body, len(mesh.pieces), mesh.polygon.shape[0], mesh.area)
    return int(body)


# ---------------------------------------------------------------------------------------- meshes

def obj_parts(path: str) -> list[np.ndarray]:
    """Vertex arrays of the ``o``/``g`` groups of an OBJ file (one array per group with vertices)."""
    parts: list[list[list[float]]] = [[]]
    with open(path) as fh:
        for line in fh:
            if line.startswith(("o ", "g ")) and parts[-1]:
                parts.append([])
            elif line.startswith("v "):
                parts[-1].append([float(t) for t in line.split()[1:4]])
    return [np.array(q) for q in parts if len(q) >= 4]


def convex_parts_mass_properties(parts: list[np.ndarray], mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass (3,) and inertia tensor about it (3, 3) of the union of the convex hulls of
    ``parts`` (vertex arrays, m), uniform density, total ``mass`` (kg); overlaps count twice."""
    from scipy.spatial import ConvexHull

    vol, first, second = 0.0, np.zeros(3), np.zeros((3, 3))
    for V in parts:
        hull = ConvexHull(V)
        o = V[hull.vertices].mean(axis=0)
        for simplex, eq in zip(hull.simplices, hull.equations):
            a, b, c = V[simplex]
            if np.dot(np.cross(b - a, c - a), eq[:3]) < 0:
                b, c = c, b
            tv = np.dot(a - o, np.cross(b - o, c - o)) / 6.0  # > 0 for outward-facing triangles
            P = np.stack([o, a, b, c])
            ssum = P.sum(axis=0)
            vol += tv
            first += tv * ssum / 4.0
            second += tv / 20.0 * (P.T @ P + np.outer(ssum, ssum))
    if not vol > 0:
        raise ObjectError("mesh parts enclose no volume")
    rho = mass / vol
    com = first / vol
    C = rho * second - mass * np.outer(com, com)  # central second moment  int x x^T dm
    return com, np.trace(C) * np.eye(3) - C




def spawn_mesh(sim: Simulator, name: str = "duck", pose_xy_theta=(0.0, 0.0, 0.0), table_z: float = 0.0,
               mass: float = 0.1, friction: float = 0.5, *, drop: float = 0.0,
               collision_margin: float = 1e-4, rgba=None, mesh_dir: str | os.PathLike | None = None) -> int:
    """Spawn a mesh object (a part spec of :data:`MESHES`) resting on the table; returns the body id.

    ``name``: ``duck`` or any part spec of :mod:`cell.sim.parts` (a library name such as ``teddy``, ``mug``,
    ``random_urdfs/000``, or an ``.obj`` / ``.stl`` / ``.urdf`` file, ``?scale=...&density=...``).
    pose_xy_theta: (x, y, theta) (m, m, rad). mass (kg; a spec's density replaces it: density x volume).

    A part of cell.sim.parts: the link frame is its rest frame (z up, z = 0 at its lowest point, the origin over
    its centre of mass) yawed by theta, its origin at (x, y, table_z + drop); collision and visual shape are
    its convex pieces; mass properties from its mesh (cell.sim.parts.Part.mass_properties).
    The duck: the link frame is the mesh frame turned upright and yawed by theta about z, its origin over
    (x, y), its lowest collision vertex at ``table_z + drop`` (m); the collision shape is the compound of the
    mesh's V-HACD parts, mass properties from those parts. ``sim``: the Simulator."""
    from cell.sim.parts import PartError, load_part, parse_spec
    from cell.sim.simulator import require_simulator

    require_simulator(sim, "spawn_mesh")

    if name not in MESHES:
        raise ObjectError(f"unknown mesh {name!r} (known: {', '.join(MESHES)}; or an .obj, .stl or .urdf file)")
    if not (mass > 0 and np.isfinite(mass)):
        raise ObjectError(f"mass must be positive, got {mass}")
    pose = np.asarray(pose_xy_theta, dtype=float)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ObjectError(f"pose_xy_theta must be finite (x, y, theta), got {pose_xy_theta!r}")
    try:
        src, params = parse_spec(name)
    except PartError as exc:
        raise ObjectError(str(exc)) from None
    if src == "duck":
        return _spawn_duck(sim, pose, table_z, mass, friction, drop, collision_margin, rgba, params.get("density"))
    try:
        part = load_part(name, mesh_dir=mesh_dir)
        m, com, I = part.mass_properties(mass)
    except PartError as exc:
        raise ObjectError(str(exc)) from None
    moments, axes = principal_axes_near(I)
    cs = sim.collision_shape(sim.GEOM_MESH, fileName=str(part.collision_obj))
    vs = sim.visual_shape(sim.GEOM_MESH, fileName=str(part.collision_obj),
                          rgbaColor=list(rgba) if rgba is not None else [0.85, 0.35, 0.2, 1.0])
    if cs < 0 or vs < 0:
        raise ObjectError(f"PyBullet could not load the convex pieces of {name!r} ({part.collision_obj})")
    body = sim.multi_body(
        baseMass=float(m), baseCollisionShapeIndex=cs, baseVisualShapeIndex=vs,
        basePosition=[pose[0], pose[1], table_z + drop], baseOrientation=yaw_quaternion(pose[2]),
        baseInertialFramePosition=com.tolist(), baseInertialFrameOrientation=quat_from_matrix(axes))
    if body < 0:
        raise ObjectError(f"PyBullet createMultiBody failed for {name!r}")
    sim.change_dynamics(body, -1, lateralFriction=float(friction), restitution=0.0,
                        localInertiaDiagonal=moments.tolist(), collisionMargin=float(collision_margin))
    log.debug("spawned part %s as body %d: %d convex pieces, %.4g kg", name, body, len(part.pieces), m)
    return int(body)


def principal_axes_near(I: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal moments (3,) and axes (3, 3) (columns, a proper rotation) of the inertia tensor I, the
    axes ordered and signed to lie nearest to the frame's own x, y, z (so that the body's inertial frame,
    which PyBullet reports as its orientation, is about as upright as the part)."""
    moments, axes = np.linalg.eigh(I)
    order, free = [None] * 3, [0, 1, 2]
    for ax in (2, 0, 1):                       # z first: the axis nearest the vertical
        j = max(free, key=lambda k: abs(axes[ax, k]))
        order[ax] = j
        free.remove(j)
    axes, moments = axes[:, order], moments[order]
    axes = axes * np.where(np.diag(axes) < 0, -1.0, 1.0)[None, :]
    if np.linalg.det(axes) < 0:
        axes[:, 0] = -axes[:, 0]
    return moments, axes


def _spawn_duck(sim: Simulator, pose, table_z, mass, friction, drop, collision_margin, rgba, density=None) -> int:
    """The duck of pybullet_data in its own mesh frame (see :func:`spawn_mesh`)."""
    import pybullet_data
    from scipy.spatial import ConvexHull

    spec = DUCK
    data = pybullet_data.getDataPath()
    col_path = os.path.join(data, spec["collision_obj"])
    vis_path = os.path.join(data, spec["visual_obj"])
    scale = float(spec["scale"])
    parts = [V * scale for V in obj_parts(col_path)]
    if density is not None:
        mass = float(density) * float(sum(ConvexHull(V).volume for V in parts))
    com, I = convex_parts_mass_properties(parts, mass)
    q = sim.multiply_transforms([0, 0, 0], yaw_quaternion(pose[2]), [0, 0, 0], spec["upright"])[1]
    # principal axes nearest the upright frame's (mesh y is up), so the reported body orientation is upright
    U = np.array(sim.matrix_from_quaternion(spec["upright"])).reshape(3, 3)
    moments, axes_up = principal_axes_near(U @ I @ U.T)
    axes = U.T @ axes_up
    Rm = np.array(sim.matrix_from_quaternion(q)).reshape(3, 3)
    zmin = float((np.vstack(parts) @ Rm.T)[:, 2].min())
    cs = sim.collision_shape(sim.GEOM_MESH, fileName=col_path, meshScale=[scale] * 3)
    vkw = {} if rgba is None else {"rgbaColor": list(rgba)}
    vs = sim.visual_shape(sim.GEOM_MESH, fileName=vis_path, meshScale=[scale] * 3, **vkw)
    if cs < 0 or vs < 0:
        raise ObjectError("PyBullet could not load the meshes of 'duck'")
    body = sim.multi_body(
        baseMass=float(mass), baseCollisionShapeIndex=cs, baseVisualShapeIndex=vs,
        basePosition=[pose[0], pose[1], table_z + drop - zmin], baseOrientation=q,
        baseInertialFramePosition=com.tolist(), baseInertialFrameOrientation=quat_from_matrix(axes))
    if body < 0:
        raise ObjectError("PyBullet createMultiBody failed for 'duck'")
    sim.change_dynamics(body, -1, lateralFriction=float(friction), localInertiaDiagonal=moments.tolist(),
                        collisionMargin=float(collision_margin))
    return int(body)


def object_pose(sim: Simulator, body: int) -> tuple[float, float, float, float]:
    """Pose (x, y, theta, z) of a body's LINK frame in the table frame (m, m, rad, m): position of the
    link origin and the yaw of its x axis (for a prism: the object frame, z of its bottom face).
    ``sim``: the Simulator."""
    from cell.sim.simulator import require_simulator

    require_simulator(sim, "object_pose")
    pos, orn = sim.body_pose(body)
    info = sim.dynamics_info(body, -1)
    lpos, lorn = info[3], info[4]
    ipos, iorn = sim.invert_transform(lpos, lorn)
    link_pos, link_orn = sim.multiply_transforms(pos, orn, ipos, iorn)
    R = np.array(sim.matrix_from_quaternion(link_orn)).reshape(3, 3)
    theta = float(np.arctan2(R[1, 0], R[0, 0]))
    return float(link_pos[0]), float(link_pos[1]), theta, float(link_pos[2])
