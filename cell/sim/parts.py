"""A user's own part in the cell: OBJ, STL or URDF files and a library of the meshes shipped in
pybullet_data, made into a dynamic rigid body that rests on the table.

Part specs (the strings ``PickConfig.object``, ``ObjectSpec.object`` and the scenario keys carry):

* a library name: ``duck``, ``teddy``, ``mug``, ``lego``, ``domino`` or ``random_urdfs/NNN``
  (NNN = 000..999), the meshes of ``pybullet_data`` at a scale that fits the gripper (:data:`LIBRARY`);
* a file path ending in ``.obj``, ``.stl`` or ``.urdf``.

Either may carry parameters after a ``?``: ``part.stl?scale=0.001&density=1200``. ``scale``: the file's
units times scale = metres (default 1 for files, the library's own scale for library names; a URDF's own
``<mesh scale>`` applies first, then this factor). ``density`` (kg/m^3): the part's mass is density x its
volume instead of the configured mass. :func:`part_spec` builds such a string, :func:`parse_spec` reads it.

What :func:`load_part` makes of a file (every step logged; the result is cached on disk):

1. The mesh in metres. A mesh that is not watertight is repaired (vertices merged, holes filled,
   normals fixed) and the repair logged; if it stays open, its volume and mass properties are taken from
   its convex decomposition (logged as the stated repair). A part that encloses no volume, or is smaller
   than 5 mm or larger than 0.5 m after the scale, is an error (:class:`PartError`, one line).
2. The collision shape: convex pieces. A mesh made of convex bodies (the V-HACD hulls shipped with
   pybullet_data, the random URDFs' blocks) keeps them; its other bodies get an approximate convex
   decomposition by CoACD (``coacd``, seeded: deterministic, offline; concavity threshold
   :data:`COACD_PARAMS`), or by PyBullet's V-HACD (``p.vhacd``) where coacd is not installed. The pieces are written
   as one OBJ with one
   ``o partK`` group per piece (a dynamic concave GEOM_MESH would have no inertia and pass through other
   bodies); the same OBJ is the part's visual shape, so the overhead camera sees what the fingers touch.
3. Mass properties (volume, centre of mass, inertia per unit density) from the watertight mesh
   (trimesh), or from the convex pieces (overlaps count twice) when the mesh is open or made of several
   overlapping bodies.
4. The resting pose: trimesh's ``compute_stable_poses`` on the convex hull (the most probable pose, or the
   library's intended orientation's nearest stable pose), then settled in a private PyBullet simulation
   (a table plane, 1 s). A part that is still moving after that (it rolls) is an error; one that settles
   more than 2 degrees away from the computed pose rests in the settled pose (logged).

The rest frame (the part's link frame in the cell): z up, z = 0 at the part's lowest point, the origin
over the centre of mass, x and y axes of the stable pose. A part at pose (x, y, theta) on the table has
its rest frame turned by theta about z with the origin at (x, y, table top).

Cache: ``<mesh dir>/part_<key>.obj`` (the convex pieces in the rest frame, metres) and
``part_<key>.json`` (everything else), key = SHA-256 of the file contents (a URDF's meshes included),
the scale, the decomposer and its parameters and :data:`CACHE_VERSION`; the mesh dir is
:func:`cell.sim.objects.default_mesh_dir` (``$CELL_MESH_DIR`` or ``<tmp>/cell_meshes``).

Reading and decomposing the meshes is :mod:`cell.sim.part_mesh`, the resting pose and the settle
:mod:`cell.sim.part_pose`; this module is the path from a spec to a cached part, and its slab outline.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cell.core.part_specs import (
    LIBRARY,
    MESH_SUFFIXES,
    RANDOM_PART,
    PartError,
    check_spec,
    is_part_spec,
    library_names,
    library_path,
    parse_spec,
    part_spec,
)
from cell.sim.part_mesh import (
    COACD_PARAMS,
    VHACD_PARAMS,
    decompose,
    decomposer,
    is_convex_mesh,
    load_trimesh,
    pieces_mass_properties,
    unit_inertia,
    urdf_meshes,
    write_pieces_obj,
)
from cell.sim.part_pose import frame_pieces, settle, stable_rotation
from planner.contour import polygon_signed_area

__all__ = ["PartError", "Part", "LIBRARY", "MESH_SUFFIXES", "load_part", "parse_spec", "part_spec",
           "is_part_spec", "check_spec", "library_names", "library_path", "COACD_PARAMS", "VHACD_PARAMS", "CACHE_VERSION",
           "slab_mask", "slab_outline_points", "slab_contour"]

log = logging.getLogger(__name__)

#: bump when the cached content's meaning changes
CACHE_VERSION = "parts-1"
#: file suffixes accepted as parts
#: size bounds (m) of a part after its scale
MIN_SIZE, MAX_SIZE = 0.005, 0.5


# ------------------------------------------------------------------------------------------ the part
@dataclass(frozen=True, eq=False)
class Part:
    """A part ready to spawn (SI units, rest frame: see the module doc).

    spec: its canonical spec. source: the file read. scale: file units -> m. pieces: convex pieces, each
    an (k, 3) vertex array in the rest frame (m). collision_obj: the cached OBJ of the pieces (one
    ``o partK`` group each; also the visual shape). volume (m^3), com (3,) rest frame (m, x = y = 0),
    inertia_unit: (3, 3) inertia tensor about the COM per unit density (m^5). height: the resting part's
    height (m). size: (3,) extents in the rest frame (m). watertight: the mesh enclosed a volume (else
    the mass properties come from the pieces). method: 'convex bodies', 'coacd' or 'vhacd' (+ the convex
    bodies kept). repairs: what was
    repaired (logged). rest_rotation: (3, 3) rotation file frame -> rest frame. stable_probability: the
    chosen stable pose's probability (trimesh). settle_tilt_deg: how far the simulator settled it from
    the computed pose. density: the spec's density (kg/m^3) or None. cache_hit: loaded from the cache.
    import_s: wall seconds of this load (decomposition and settling included on a miss)."""

    spec: str
    source: str
    scale: float
    pieces: list
    collision_obj: Path
    volume: float
    com: np.ndarray
    inertia_unit: np.ndarray
    height: float
    size: np.ndarray
    watertight: bool
    method: str
    repairs: tuple = ()
    rest_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    stable_probability: float = 1.0
    settle_tilt_deg: float = 0.0
    density: float | None = None
    cache_hit: bool = False
    import_s: float = 0.0
    key: str = ""

    def mass_properties(self, mass: float | None = None) -> tuple[float, np.ndarray, np.ndarray]:
        """(mass kg, centre of mass (3,) m, inertia (3, 3) kg m^2 about it) in the rest frame: the spec's
        density x volume if it has one, else ``mass`` (kg)."""
        if self.density is not None:
            m = self.density * self.volume
        elif mass is not None:
            m = float(mass)
        else:
            raise PartError(f"{self.spec}: give a mass or a density")
        if not (m > 0 and math.isfinite(m)):
            raise PartError(f"{self.spec}: mass must be positive, got {m}")
        return m, self.com.copy(), self.inertia_unit * (m / self.volume)


def _content_key(path: Path, extra_files: list[Path], scale: float, orient) -> str:
    h = hashlib.sha256()
    h.update(CACHE_VERSION.encode())
    for f in [path, *extra_files]:
        h.update(f.read_bytes())
    h.update(json.dumps({"scale": scale, "orient": orient, "decomposer": decomposer(),
                         "coacd": COACD_PARAMS, "vhacd": VHACD_PARAMS}, sort_keys=True).encode())
    return h.hexdigest()[:24]


# ------------------------------------------------------------------------------------------ loading
def load_part(spec: str, mesh_dir: str | os.PathLike | None = None) -> Part:
    """The part of ``spec`` (module doc): from the cache when its key is there, else imported,
    decomposed, posed, settled and cached. PartError (one line) when the part cannot be made."""
    from cell.sim.objects import default_mesh_dir

    t0 = time.perf_counter()
    src, params = parse_spec(spec)
    if src == "duck":
        raise PartError("the duck is cell.sim.objects' own mesh entry (spawn_mesh), not a file part")
    if src in LIBRARY or RANDOM_PART.fullmatch(src):
        path, lib_scale, orient = library_path(src)
        name = src
    else:
        path, lib_scale, orient = Path(src).expanduser(), 1.0, None
        name = str(path)
        if path.suffix.lower() not in MESH_SUFFIXES:
            raise PartError(f"{src}: not a part file (known suffixes: {', '.join(MESH_SUFFIXES)})")
        if not path.is_file():
            raise PartError(f"part file not found: {src}")
    scale = float(params.get("scale", lib_scale))
    density = params.get("density")
    canon = part_spec(src, params.get("scale"), density)
    is_urdf = path.suffix.lower() == ".urdf"
    if is_urdf:
        meshes, extra = urdf_meshes(path)
    else:
        meshes, extra = None, []
    key = _content_key(path, extra, scale, orient)
    cache = Path(mesh_dir) if mesh_dir is not None else default_mesh_dir()
    obj_path, meta_path = cache / f"part_{key}.obj", cache / f"part_{key}.json"
    if obj_path.is_file() and meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
            from cell.sim.objects import obj_parts

            pieces = obj_parts(str(obj_path))
            part = Part(canon, str(path), scale, pieces, obj_path, float(meta["volume"]), np.array(meta["com"]),
                        np.array(meta["inertia_unit"]), float(meta["height"]), np.array(meta["size"]),
                        bool(meta["watertight"]), meta["method"], tuple(meta["repairs"]),
                        np.array(meta["rest_rotation"]), float(meta["stable_probability"]),
                        float(meta["settle_tilt_deg"]), density, True, time.perf_counter() - t0, key)
            log.debug("part %s: from the cache %s", name, obj_path.name)
            return part
        except (OSError, KeyError, ValueError, TypeError) as exc:
            log.warning("part %s: cache entry %s unreadable (%s): importing again", name, meta_path.name, exc)

    import trimesh

    if is_urdf:
        mesh = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
    else:
        mesh = load_trimesh(path)
    mesh.apply_scale(scale)
    ext = float(np.max(mesh.extents))
    if not (MIN_SIZE <= ext <= MAX_SIZE):
        raise PartError(f"{name}: the part is {ext:.4g} m across after scale {scale:g} (allowed "
                        f"{MIN_SIZE:g}..{MAX_SIZE:g} m): the file's units x scale must be metres (e.g. scale 0.001 "
                        f"for a file in millimetres)")
    thin = float(np.min(mesh.extents))
    if thin < 1e-4:
        raise PartError(f"{name}: the part is flat ({thin * 1e3:.3g} mm thick after scale {scale:g}): it encloses no "
                        f"volume and cannot be a solid part")
    repairs: list[str] = []
    if not mesh.is_watertight:
        mesh.merge_vertices()
        trimesh.repair.fix_normals(mesh)
        trimesh.repair.fill_holes(mesh)
        if mesh.is_watertight:
            repairs.append("holes filled, normals fixed (the mesh was not watertight)")
            log.warning("part %s: the mesh was not watertight; repaired (holes filled, normals fixed)", name)
    watertight = bool(mesh.is_watertight and mesh.volume > 0)
    # convex pieces: the mesh's own convex bodies, else V-HACD
    bodies = mesh.split(only_watertight=False) if len(mesh.faces) < 200000 else [mesh]
    cache.mkdir(parents=True, exist_ok=True)
    convex = [is_convex_mesh(b) for b in bodies]
    if bodies and all(convex):
        pieces = [np.asarray(b.vertices, dtype=float) for b in bodies]
        method = "convex bodies"
    else:
        # convex bodies are kept, the others decomposed (each watertight one alone, the rest together)
        keep = [np.asarray(b.vertices, dtype=float) for b, c in zip(bodies, convex) if c]
        todo = [b for b, c in zip(bodies, convex) if not c and b.is_watertight]
        rest = [b for b, c in zip(bodies, convex) if not c and not b.is_watertight]
        if rest:
            todo.append(trimesh.util.concatenate(rest) if len(rest) > 1 else rest[0])
        if not watertight and not keep:
            todo = [mesh]
        pieces = list(keep)
        with tempfile.TemporaryDirectory(dir=cache) as wd:
            for b in todo:
                try:
                    pieces += decompose(b, Path(wd))
                except PartError as exc:
                    raise PartError(f"{name}: convex decomposition failed: {exc}") from None
        method = decomposer() + (f" + {len(keep)} convex bodies" if keep else "")
    if watertight and len(bodies) == 1:
        vol = float(mesh.volume)
        com = np.asarray(mesh.center_mass, dtype=float)
        I = unit_inertia(mesh)
    else:
        if not watertight:
            repairs.append("not watertight: volume and mass properties from its convex decomposition")
            log.warning("part %s: the mesh is not watertight (not repairable); its volume and mass properties "
                        "come from its %d convex pieces", name, len(pieces))
        vol, com, I = pieces_mass_properties(pieces)
    if not (vol > 1e-9):
        raise PartError(f"{name}: the part encloses no volume ({vol:.3g} m^3): it cannot be a solid part")
    hull = trimesh.Trimesh(np.vstack(pieces)).convex_hull
    R, prob = stable_rotation(hull, com, orient, name)
    posed, com_r = frame_pieces(pieces, R, com)
    I_r = R @ I @ R.T
    write_pieces_obj(posed, obj_path)
    Rs, speed, spin = settle(obj_path, com_r, I_r * (0.1 / vol))
    tilt = math.degrees(math.acos(float(np.clip(Rs[2, 2], -1.0, 1.0))))
    if speed > 5e-3 or spin > 0.1:
        obj_path.unlink(missing_ok=True)
        raise PartError(f"{name}: the part does not come to rest on the table (still moving at {speed * 1e3:.1f} mm/s, "
                        f"{spin:.2f} rad/s after 1 s: it rolls)")
    if tilt > 2.0:
        # rest in the settled pose: strip its yaw so the rest frame keeps the stable pose's heading
        yaw = math.atan2(Rs[1, 0], Rs[0, 0])
        c, s = math.cos(-yaw), math.sin(-yaw)
        Rt = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ Rs
        repairs.append(f"settled {tilt:.1f} deg away from the computed stable pose: rests in the settled pose")
        log.warning("part %s: settled %.1f deg away from the computed stable pose; it rests in the settled pose",
                    name, tilt)
        R = Rt @ R
        posed, com_r = frame_pieces(pieces, R, com)
        I_r = R @ I @ R.T
        write_pieces_obj(posed, obj_path)
    allv = np.vstack(posed)
    size = np.ptp(allv, axis=0)
    meta = {"spec": canon, "source": str(path), "scale": scale, "volume": vol, "com": com_r.tolist(),
            "inertia_unit": I_r.tolist(), "height": float(size[2]), "size": size.tolist(), "watertight": watertight,
            "method": method, "repairs": repairs, "rest_rotation": R.tolist(), "stable_probability": prob,
            "settle_tilt_deg": tilt, "n_pieces": len(posed), "key": key, "version": CACHE_VERSION,
            "import_s": time.perf_counter() - t0}
    tmp = meta_path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(meta, indent=1) + "\n")
    os.replace(tmp, meta_path)
    log.info("part %s: %d convex piece(s) (%s), volume %.4g m^3, %.1f x %.1f x %.1f mm, imported in %.2f s",
             name, len(posed), method, vol, *(size * 1e3), meta["import_s"])
    return Part(canon, str(path), scale, posed, obj_path, vol, com_r, I_r, float(size[2]), size, watertight, method,
                tuple(repairs), R, prob, tilt, density, False, time.perf_counter() - t0, key)


# ------------------------------------------------------------------------------------------ slab outline
def _clip_above(V: np.ndarray, z0: float) -> np.ndarray:
    """Vertices (k, 3) of the convex hull of V cut by the half-space z >= z0 (empty (0, 3) if none):
    the points of V above z0 and the hull edges' crossings of the plane (all vertex pairs: the convex
    hull of the result is the cut hull)."""
    above = V[V[:, 2] >= z0]
    below = V[V[:, 2] < z0]
    if len(above) == 0:
        return np.zeros((0, 3))
    if len(below) == 0:
        return above
    A, B = above[:, None, :], below[None, :, :]
    t = (A[..., 2] - z0) / (A[..., 2] - B[..., 2])
    X = A + t[..., None] * (B - A)
    return np.vstack([above, X.reshape(-1, 3)])


def slab_mask(part: Part, outline_height: float, pixel: float = 1.5e-4) -> tuple[np.ndarray, np.ndarray]:
    """Raster (H, W) uint8 of the projection onto the table of the part's slab above ``outline_height``
    (m above its lowest point, rest frame) at ``pixel`` m per pixel, and the table (x, y) of pixel (0, 0)'s
    centre; rows run along +y, columns along +x. PartError if nothing of the part is that high."""
    import cv2
    from scipy.spatial import ConvexHull, QhullError

    polys = []
    for V in part.pieces:
        C = _clip_above(np.asarray(V, dtype=float), outline_height)
        if len(C) < 3:
            continue
        try:
            hull = ConvexHull(C[:, :2])
        except (QhullError, ValueError):
            continue
        polys.append(C[hull.vertices, :2])
    if not polys:
        raise PartError(f"{part.spec}: no part of it is higher than {outline_height * 1e3:.1f} mm "
                        f"(it is {part.height * 1e3:.1f} mm tall)")
    allp = np.vstack(polys)
    lo = allp.min(axis=0) - 6 * pixel
    W, H = (np.ptp(allp, axis=0) / pixel).astype(int) + 13
    img = np.zeros((H, W), np.uint8)
    for P in polys:
        q = np.round((P - lo) / pixel * 16).astype(np.int32)      # cv2 fixed point, 4 fractional bits
        cv2.fillConvexPoly(img, q, 1, lineType=cv2.LINE_8, shift=4)
    return img, lo


def slab_outline_points(part: Part, outline_height: float, pixel: float = 1.5e-4) -> np.ndarray:
    """Outline (k, 2) (m, rest frame, CCW) of the slab silhouette above ``outline_height`` (see
    :func:`slab_mask`): the outer boundary of its largest region (holes, e.g. inside a mug's handle, are
    filled: the planner treats the outline's inside as solid)."""
    import cv2

    img, lo = slab_mask(part, outline_height, pixel)
    cs, _ = cv2.findContours(img, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=cv2.contourArea).reshape(-1, 2).astype(float)
    X = lo + c * pixel
    if polygon_signed_area(X) < 0:
        X = X[::-1]
    return X


def slab_contour(part: Part, outline_height: float, pixel: float = 1.5e-4, tol: float = 2.5e-4):
    """The point-finger contour (planner.contour.Contour, rest frame, m) of the slab silhouette above
    ``outline_height`` (m above the part's lowest point): the outline a cell's planner sees for this part
    (without perspective or depth noise), fitted by planner.fit.fit_outline after a light smoothing."""
    from planner.fit import fit_outline

    X = slab_outline_points(part, outline_height, pixel)
    k = X.shape[0]
    F = np.fft.rfft(X, axis=0)
    g = np.exp(-0.5 * (2.0 * np.pi * np.fft.rfftfreq(k) * 1.5) ** 2)
    Xs = np.fft.irfft(F * (1.0 - (1.0 - g) ** 2)[:, None], n=k, axis=0)
    step = max(1, k // 1200)
    try:
        return fit_outline(Xs[::step], tol=tol).contour
    except ValueError as exc:
        raise PartError(f"{part.spec}: the slab outline above {outline_height * 1e3:.1f} mm cannot be fitted: "
                        f"{str(exc).splitlines()[0]}") from None
