"""Reading and decomposing the meshes of a part (cell.sim.parts): trimesh loading, a one-link URDF's collision
geometry, the convex decomposition (CoACD, or PyBullet's V-HACD through the Simulator), the pieces' OBJ file and
their mass properties. Nothing here poses, caches or spawns a part (cell.sim.part_pose, cell.sim.parts).
"""
from __future__ import annotations

import contextlib
import logging
import os
import re
from pathlib import Path

import numpy as np

from cell.core.part_specs import PartError

__all__ = ["COACD_PARAMS", "VHACD_PARAMS", "quiet_fds", "load_trimesh", "urdf_meshes", "is_convex_mesh", "decomposer",
           "coacd_pieces", "vhacd_pieces", "decompose", "hull_faces", "write_pieces_obj", "pieces_mass_properties",
           "unit_inertia"]

#: CoACD parameters of the decomposition (part of the cache key): concavity threshold (relative), seed
COACD_PARAMS = {"threshold": 0.05, "seed": 0, "max_ch_vertex": 64}
#: V-HACD parameters of the fallback decomposition when coacd is not installed (part of the cache key)
VHACD_PARAMS = {"resolution": 100000, "concavity": 0.0025, "maxNumVerticesPerCH": 64, "minVolumePerCH": 1e-4}

@contextlib.contextmanager
def quiet_fds():
    """Silence file descriptors 1 and 2 (V-HACD prints its progress there)."""
    import sys

    saved = []
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        devnull = os.open(os.devnull, os.O_WRONLY)
        for fd in (1, 2):
            saved.append((fd, os.dup(fd)))
            os.dup2(devnull, fd)
        os.close(devnull)
    except (OSError, ValueError):
        pass
    try:
        yield
    finally:
        for fd, s in saved:
            os.dup2(s, fd)
            os.close(s)


def load_trimesh(path: Path):
    import trimesh

    logging.getLogger("trimesh").setLevel(logging.ERROR)
    try:
        m = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise PartError(f"{path}: cannot read the mesh ({msg})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise PartError(f"{path}: the file holds no triangles")
    return m


def urdf_meshes(path: Path) -> tuple[list, list[Path]]:
    """The collision geometry of a one-link URDF as trimeshes in the link frame (URDF mesh scales and
    origins applied), and the mesh files it read (for the cache key)."""
    import trimesh
    import yourdfpy

    try:
        with quiet_fds():
            u = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=False)
    except Exception as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise PartError(f"{path}: not a readable URDF ({msg})") from None
    links = [lk for lk in u.robot.links if lk.collisions or lk.visuals]
    if len(links) != 1 or u.robot.joints and any(j.type != "fixed" for j in u.robot.joints):
        raise PartError(f"{path}: a part URDF must have exactly one link with geometry and no moving joints "
                        f"(found {len(links)} link(s) with geometry)")
    link = links[0]
    geoms = link.collisions or link.visuals
    out, files = [], []
    for g in geoms:
        T = np.eye(4) if g.origin is None else np.asarray(g.origin, dtype=float)
        geo = g.geometry
        if geo.mesh is not None:
            fn = geo.mesh.filename
            fn = re.sub(r"^(package|file)://", "", fn)
            mp = (path.parent / fn) if not os.path.isabs(fn) else Path(fn)
            if not mp.is_file():
                raise PartError(f"{path}: mesh file {fn} not found (looked at {mp})")
            m = load_trimesh(mp)
            sc = geo.mesh.scale
            if sc is not None:
                m.apply_scale(np.broadcast_to(np.asarray(sc, dtype=float), (3,)))
            files.append(mp)
        elif geo.box is not None:
            m = trimesh.creation.box(extents=np.asarray(geo.box.size, dtype=float))
        elif geo.cylinder is not None:
            m = trimesh.creation.cylinder(radius=float(geo.cylinder.radius), height=float(geo.cylinder.length),
                                          sections=48)
        elif geo.sphere is not None:
            m = trimesh.creation.icosphere(subdivisions=3, radius=float(geo.sphere.radius))
        else:
            raise PartError(f"{path}: unsupported geometry in link {link.name!r}")
        m.apply_transform(T)
        out.append(m)
    return out, files


def is_convex_mesh(m, tol: float = 0.01) -> bool:
    try:
        return bool(m.is_watertight and m.volume > 0 and m.volume >= (1 - tol) * m.convex_hull.volume)
    except Exception:
        return False


def decomposer() -> str:
    """'coacd' when the coacd package is installed (preferred: tight, seeded), else PyBullet's 'vhacd'."""
    try:
        import coacd  # noqa: F401
    except ImportError:
        return "vhacd"
    return "coacd"


def coacd_pieces(m) -> list[np.ndarray]:
    """Convex pieces (vertex arrays, the mesh's frame) of a trimesh by CoACD (deterministic for its seed)."""
    import coacd

    coacd.set_log_level("error")
    with quiet_fds():
        out = coacd.run_coacd(coacd.Mesh(np.asarray(m.vertices, dtype=float), np.asarray(m.faces, dtype=int)),
                              **COACD_PARAMS)
    pieces = [np.asarray(v, dtype=float) for v, _ in out if len(v) >= 4]
    if not pieces:
        raise PartError("CoACD found no convex piece")
    return pieces


def decompose(m, workdir: Path) -> list[np.ndarray]:
    return coacd_pieces(m) if decomposer() == "coacd" else vhacd_pieces(m, workdir)


def vhacd_pieces(m, workdir: Path) -> list[np.ndarray]:
    """Convex pieces (vertex arrays, the mesh's frame) of a trimesh by PyBullet's V-HACD."""
    from cell.sim.simulator import Simulator  # imported on first use: it imports PyBullet

    src = workdir / "vhacd_in.obj"
    out = workdir / "vhacd_out.obj"
    m.export(str(src))
    with quiet_fds():
        Simulator.vhacd(str(src), str(out), str(workdir / "vhacd.log"), **VHACD_PARAMS)
    if not out.is_file():
        raise PartError("V-HACD wrote no decomposition")
    from cell.sim.objects import obj_parts

    pieces = [V for V in obj_parts(str(out)) if len(V) >= 4]
    if not pieces:
        raise PartError("V-HACD found no convex piece")
    return pieces


def hull_faces(V: np.ndarray) -> np.ndarray:
    """Outward-oriented triangles of the convex hull of the points V (k, 3)."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(V)
    F = []
    for simplex, eq in zip(hull.simplices, hull.equations):
        a, b, cc = V[simplex]
        if np.dot(np.cross(b - a, cc - a), eq[:3]) < 0:
            simplex = simplex[[0, 2, 1]]
        F.append(simplex)
    return np.array(F, dtype=int), hull.vertices


def write_pieces_obj(pieces: list[np.ndarray], path: Path) -> None:
    lines = ["# convex pieces of a part (rest frame, metres); one group per piece"]
    base = 0
    for k, V in enumerate(pieces):
        F, used = hull_faces(V)
        idx = {int(i): j for j, i in enumerate(used)}
        lines.append(f"o part{k}")
        for i in used:
            lines.append("v " + " ".join(f"{float(a):.9g}" for a in V[i]))
        for f in F:
            lines.append("f " + " ".join(str(base + idx[int(i)] + 1) for i in f))
        base += len(used)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def pieces_mass_properties(pieces: list[np.ndarray]) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume, com, inertia per unit density) of the union of convex pieces (overlaps count twice)."""
    from scipy.spatial import ConvexHull

    from cell.sim.objects import convex_parts_mass_properties

    vol = float(sum(ConvexHull(V).volume for V in pieces))
    com, I = convex_parts_mass_properties(pieces, vol)          # mass = volume: density 1
    return vol, com, I


def unit_inertia(mesh) -> np.ndarray:
    """Inertia tensor about the centre of mass per unit density (m^5) of a watertight trimesh."""
    return np.asarray(mesh.moment_inertia, dtype=float) / float(getattr(mesh, "density", 1.0) or 1.0)
