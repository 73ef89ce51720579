"""Regenerate the corpus of real outlines in data/corpus/ (point-finger outlines, no finger radius).

    .venv/bin/pip install -e ".[corpus]"          # scikit-image and trimesh (the generator only)
    .venv/bin/python scripts/make_corpus.py        # (re)write data/corpus/*.contour.json + MANIFEST.json
    .venv/bin/python scripts/make_corpus.py --raw /tmp/raw.npz   # also dump the raw outline points

Sources (all shipped with installed packages, nothing is downloaded):
* meshes of ``pybullet_data``: a seeded, variety-filtered subset of ``random_urdfs/NNN/NNN.obj``, the
  teddy, duck, mug, bunny, soccer ball, lego brick, jenga block, shape sorter, torus... Top view of the
  mesh in its most probable stable resting pose (``trimesh.Trimesh.compute_stable_poses``) or in its
  URDF orientation, and for a few meshes the silhouette of a horizontal slab (the part of the mesh
  between two heights above the table: what the fingers touch).
* sample images of scikit-image (``skimage.data``): horse, coins, logo, text, camera, and
  ``skimage.data.binary_blobs`` at fixed seeds.
* machined-part-like outlines built here from lines and circular arcs (slots, brackets, a deep C).

Each silhouette is rasterised at 0.15 mm per pixel (mesh) or upsampled (images), its outer contour
taken with ``cv2.findContours``, smoothed (twicing Gaussian, removes the pixel staircase), resampled
evenly by arc length and fitted with ``planner.fit.fit_outline``. Scale: the larger bbox side is drawn
per outline (seeded by its name) from 60-120 mm; the outline is centred on its bbox centre.
Deterministic: the same installed packages give the same files.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from planner.contour import Contour, polygon_signed_area  # noqa: E402
from planner.io import save_contour  # noqa: E402

log = logging.getLogger("make_corpus")

PX = 1.5e-4          # mesh raster: metres per pixel
N_POINTS = 1600      # evenly resampled points per outline handed to the fit
FIT_TOL = 2.5e-4     # fit tolerance (m) ...
MAX_CONTROL = 48     # ... with at most this many control points (else the best fit, error recorded)
MIN_CONTROL = 12
N_RANDOM_URDF = 30


@dataclass
class Raw:
    name: str
    category: str
    source: str
    method: str
    points: np.ndarray  # (k, 2) m, any orientation, any scale (normalised later)
    pixel: float        # the raster's pixel size in the same units as points


# ------------------------------------------------------------------------------------------ raster -> outline
def _mask_outline(mask: np.ndarray, clean_px: int = 2) -> np.ndarray:
    """Outer contour (k, 2) (col, -row) in pixels of the largest region of a binary mask, after a small
    morphological open + close (removes one-pixel spurs and hairline gaps that would make the pixel chain
    touch itself)."""
    m = (mask > 0).astype(np.uint8)
    m = np.pad(m, 8)
    if clean_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * clean_px + 1, 2 * clean_px + 1))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
        cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        m = cv2.drawContours(np.zeros_like(m), cs, -1, 1, thickness=cv2.FILLED)  # fill (edge-on walls)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=cv2.contourArea).reshape(-1, 2).astype(float)
    return np.c_[c[:, 0], -c[:, 1]]


def _smooth_closed(X: np.ndarray, sigma: float) -> np.ndarray:
    """Closed-chain Gaussian smoothing by twicing (as cell.pipeline.perception): removes the staircase, keeps
    curved parts (O(sigma^4) shrinkage)."""
    k = X.shape[0]
    F = np.fft.rfft(X, axis=0)
    g = np.exp(-0.5 * (2.0 * np.pi * np.fft.rfftfreq(k) * sigma) ** 2)
    return np.fft.irfft(F * (1.0 - (1.0 - g) ** 2)[:, None], n=k, axis=0)


def _resample(X: np.ndarray, k: int) -> np.ndarray:
    """k points evenly spaced by arc length along the closed polyline X."""
    Y = np.vstack([X, X[:1]])
    L = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Y, axis=0), axis=1))])
    t = np.arange(k) * L[-1] / k
    return np.c_[np.interp(t, L, Y[:, 0]), np.interp(t, L, Y[:, 1])]


def _polyline_simple(X: np.ndarray) -> bool:
    from planner.contour import Contour as _C
    # a polyline is a degree-1 curve; reuse the contour's segment test on a dense quadratic through it
    # (control points = the points: the curve stays within the polygon's local hull)
    return not _C(X).self_intersections(per_span=2)


# ------------------------------------------------------------------------------------------ meshes
def _pybullet_data() -> Path:
    import pybullet_data
    return Path(pybullet_data.getDataPath())


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _load_posed(path: Path, scale=(1, 1, 1), rpy=(0, 0, 0), pose: str = "stable"):
    """A trimesh of the file with the URDF scale, in its most probable stable pose (``pose="stable"``) or
    in the URDF orientation (``"urdf"``), lowest point at z = 0."""
    import trimesh
    m = trimesh.load(str(path), force="mesh", process=True)
    m.apply_scale(np.asarray(scale, float))
    T = np.eye(4)
    T[:3, :3] = _rpy_matrix(rpy)
    m.apply_transform(T)
    if pose == "stable":
        try:
            Ts, prob = m.compute_stable_poses()
            if len(Ts):
                m.apply_transform(Ts[int(np.argmax(prob))])
        except Exception as exc:  # non-manifold meshes: keep the URDF orientation
            log.info("%s: no stable pose (%s), URDF orientation kept", path.name, exc)
    m.apply_translation([0, 0, -m.bounds[0, 2]])
    return m


def _mesh_raw(name, category, path: Path, size: float, scale=(1, 1, 1), rpy=(0, 0, 0), pose="stable",
              slab=None, yaw=0.0) -> Raw:
    """Top-view silhouette (or a slab's silhouette, ``slab`` = (z0, z1) as fractions of the posed height)
    of a mesh, scaled so its top-view bbox side is about ``size`` (m), rasterised at PX."""
    import trimesh
    m = _load_posed(path, scale, rpy, pose)
    Rz = np.eye(4)
    Rz[:3, :3] = _rpy_matrix((0, 0, yaw))
    m.apply_transform(Rz)
    ext = np.ptp(m.vertices[:, :2], axis=0).max()
    m.apply_scale(size / ext)
    method = f"top view, {'most probable stable pose' if pose == 'stable' else 'URDF orientation'}"
    if slab is not None:
        h = m.bounds[1, 2]
        z0, z1 = slab[0] * h, slab[1] * h
        m = trimesh.intersections.slice_mesh_plane(m, [0, 0, 1], [0, 0, z0])
        m = trimesh.intersections.slice_mesh_plane(m, [0, 0, -1], [0, 0, z1])
        method += f", slab {slab[0]:.2f}-{slab[1]:.2f} of the height ({z0 * 1e3:.0f}-{z1 * 1e3:.0f} mm)"
    V = m.vertices[:, :2]
    lo = V.min(axis=0) - 4 * PX
    pix = np.round((V - lo) / PX * 16).astype(np.int32)  # cv2 fixed point: 4 fractional bits
    W, H = (np.ptp(V, axis=0) / PX).astype(int) + 10
    img = np.zeros((H, W), np.uint8)
    tris = pix[m.faces]
    for t in tris:  # one by one: cv2.fillPoly on a list cancels where triangles overlap (even-odd)
        cv2.fillConvexPoly(img, t, 1, lineType=cv2.LINE_8, shift=4)
    cv2.polylines(img, list(tris), True, 1, lineType=cv2.LINE_8, shift=4)  # edge-on (vertical) faces
    # image rows are y here: flip back so the outline is in table axes
    c = _mask_outline(img[::-1])
    return Raw(name, category, f"pybullet_data/{path.relative_to(_pybullet_data())}", method, c * PX, PX)


def _silhouette_features(path: Path) -> np.ndarray:
    """Cheap variety features of a mesh's top view (coarse raster): convexity (area / hull area),
    aspect (minor / major side of the min-area rectangle), circularity 4 pi A / L^2."""
    m = _load_posed(path, pose="stable")
    V = m.vertices[:, :2]
    px = np.ptp(V, axis=0).max() / 200
    pix = np.round((V - V.min(axis=0)) / px).astype(np.int32) + 4
    img = np.zeros((210, 210), np.uint8)
    for t in pix[m.faces]:
        cv2.fillConvexPoly(img, t, 1)
    cs, _ = cv2.findContours(img, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=cv2.contourArea)
    A = cv2.contourArea(c)
    hull = cv2.contourArea(cv2.convexHull(c))
    (_, _), (w, h), _ = cv2.minAreaRect(c)
    L = cv2.arcLength(c, True)
    return np.array([A / hull, min(w, h) / max(w, h), 4 * np.pi * A / L ** 2])


def _random_urdf_choice(k: int, pool: int = 150, seed: int = 10) -> list[int]:
    """k indices of random_urdfs: a seeded pool, then farthest-point sampling on silhouette features."""
    rng = np.random.default_rng(seed)
    cand = np.sort(rng.choice(1000, size=pool, replace=False))
    D = _pybullet_data() / "random_urdfs"
    F = np.array([_silhouette_features(D / f"{i:03d}" / f"{i:03d}.obj") for i in cand])
    Fz = (F - F.mean(axis=0)) / F.std(axis=0)
    chosen = [int(np.argmin(Fz[:, 0]))]  # start from the least convex
    d = np.linalg.norm(Fz - Fz[chosen[0]], axis=1)
    while len(chosen) < k:
        j = int(np.argmax(d))
        chosen.append(j)
        d = np.minimum(d, np.linalg.norm(Fz - Fz[j], axis=1))
    return sorted(int(cand[j]) for j in chosen)


def mesh_outlines(size_of) -> list[Raw]:
    D = _pybullet_data()
    out = []
    named = [
        # name, category, file, urdf scale, urdf rpy, pose, slab
        ("teddy", "animal", "teddy2_VHACD_CHs.obj", (1, 1, 1), (0, 0, 0), "urdf", None),
        ("teddy-slab", "animal", "teddy2_VHACD_CHs.obj", (1, 1, 1), (0, 0, 0), "urdf", (0.05, 0.3)),
        ("teddy-lying", "animal", "teddy2_VHACD_CHs.obj", (1, 1, 1), (0, 0, 0), "stable", None),
        ("duck", "animal", "duck.obj", (1, 1, 1), (np.pi / 2, 0, 0), "urdf", None),
        ("duck-slab", "animal", "duck.obj", (1, 1, 1), (np.pi / 2, 0, 0), "urdf", (0.1, 0.35)),
        ("bunny", "animal", "bunny.obj", (1, 1, 1), (0, 0, 0), "stable", None),
        ("bunny-upright", "animal", "bunny.obj", (1, 1, 1), (0, 0, 0), "urdf", None),
        ("mug", "household", "objects/mug.obj", (1, 1, 1), (0, 0, 0), "urdf", None),
        ("mug-slab", "household", "objects/mug.obj", (1, 1, 1), (0, 0, 0), "urdf", (0.1, 0.3)),
        ("soccerball", "near-circle", "soccerball.obj", (1, 1, 1), (0, 0, 0), "urdf", None),
        ("lego", "machined", "lego/lego.obj", (1, 1, 1), (np.pi / 2, 0, 0), "urdf", None),
        ("jenga", "machined", "jenga/jenga.obj", (0.15, 0.05, 0.03), (0, 0, 0), "urdf", None),
        ("shape-sorter", "machined", "toys/shape_sorter.obj", (1, 1, 1), (0, 0, 0), "urdf", None),
        ("torus", "near-circle", "torus/torus_textured.obj", (1, 1, 1), (np.pi / 2, 0, 0), "urdf", None),
        ("domino", "machined", "domino/domino.obj", (1, 1, 1), (0, 0, 1.57), "stable", None),
    ]
    for name, cat, f, sc, rpy, pose, slab in named:
        try:
            out.append(_mesh_raw(name, cat, D / f, size_of(name), sc, rpy, pose, slab))
        except Exception as exc:
            log.warning("%s: skipped (%s)", name, exc)
    for i in _random_urdf_choice(N_RANDOM_URDF):
        name = f"random-{i:03d}"
        out.append(_mesh_raw(name, "random-urdf", D / "random_urdfs" / f"{i:03d}" / f"{i:03d}.obj",
                             size_of(name), pose="stable"))
    return out


# ------------------------------------------------------------------------------------------ images
def _image_raw(name, category, source, mask: np.ndarray, method: str, up: int = 4) -> Raw:
    """Outline of the largest region of a binary mask, upsampled ``up`` x (bilinear on a blurred copy,
    thresholded at 1/2) so the outline is sub-pixel accurate."""
    f = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 0.7)
    f = cv2.resize(f, None, fx=up, fy=up, interpolation=cv2.INTER_LINEAR)
    c = _mask_outline(f > 0.5, clean_px=up)
    return Raw(name, category, source, method, c, float(up))


def image_outlines() -> list[Raw]:
    import skimage
    from skimage import data, filters, measure
    v = f"scikit-image {skimage.__version__}"
    out = [_image_raw("horse", "animal", f"{v}: skimage/data/horse.png", ~data.horse(),
                      "silhouette (the black horse)")]
    coins = data.coins()
    bw = coins > filters.threshold_otsu(coins)
    lab = measure.label(bw)
    props = sorted(measure.regionprops(lab), key=lambda r: -r.area)
    picked = 0
    for r in props:
        if picked == 3:
            break
        minr, minc, maxr, maxc = r.bbox
        if minr == 0 or minc == 0 or maxr == bw.shape[0] or maxc == bw.shape[1]:
            continue
        if r.solidity < 0.9:
            continue
        out.append(_image_raw(f"coin-{picked}", "near-circle", f"{v}: skimage/data/coins.png",
                              lab == r.label, f"Otsu threshold, region {r.label} (area {r.area} px)"))
        picked += 1
    logo = data.logo()[..., :3].astype(float)
    out.append(_image_raw("logo", "image", f"{v}: skimage/data/logo.png", logo.min(axis=2) < 200,
                          "non-white pixels (min RGB < 200), largest region"))
    cam = data.camera()
    out.append(_image_raw("cameraman", "image", f"{v}: skimage/data/camera.png",
                          cam < filters.threshold_otsu(cam), "dark pixels (Otsu), largest region (the photographer)"))
    text = data.text()
    tb = text < filters.threshold_otsu(text)
    lab = measure.label(tb)
    props = [r for r in measure.regionprops(lab) if r.area > 150 and r.solidity < 0.75
             and r.axis_major_length < 2.5 * r.axis_minor_length]
    props.sort(key=lambda r: -r.area)
    for j, r in enumerate(props[:2]):
        out.append(_image_raw(f"text-glyph-{j}", "image", f"{v}: skimage/data/text.png", lab == r.label,
                              f"dark pixels (Otsu), glyph region {r.label} (area {r.area} px)", up=8))
    for seed, frac in ((1, 0.25), (4, 0.2), (7, 0.3), (12, 0.25)):
        b = data.binary_blobs(length=256, blob_size_fraction=0.18, volume_fraction=frac, rng=seed)
        lab = measure.label(b)
        inner = [r for r in measure.regionprops(lab)
                 if r.bbox[0] > 0 and r.bbox[1] > 0 and r.bbox[2] < 256 and r.bbox[3] < 256]
        r = max(inner, key=lambda q: q.area)
        out.append(_image_raw(f"blob-{seed}", "blob", f"{v}: skimage.data.binary_blobs(length=256, "
                              f"blob_size_fraction=0.18, volume_fraction={frac}, rng={seed})", lab == r.label,
                              "largest region not touching the border"))
    return out


# ------------------------------------------------------------------------------------------ machined parts
def _arc(c, r, a0, a1, h=0.2):
    m = max(2, int(np.ceil(abs(a1 - a0) * max(r, 1e-9) / h)))
    a = np.linspace(a0, a1, m, endpoint=False)
    return np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a)]


def _rounded_polygon(corners, radii, h=0.2) -> np.ndarray:
    """Dense CCW outline of a simple polygon whose corner k is rounded by radius radii[k] (0 = sharp;
    negative-turn corners are rounded concavely)."""
    P = np.asarray(corners, float)
    if polygon_signed_area(P) < 0:
        P, radii = P[::-1], list(radii)[::-1]
    n = len(P)
    pts = []
    for k in range(n):
        a, b, c = P[k - 1], P[k], P[(k + 1) % n]
        u, w = (b - a) / np.linalg.norm(b - a), (c - b) / np.linalg.norm(c - b)
        r = radii[k]
        turn = np.arctan2(u[0] * w[1] - u[1] * w[0], u @ w)
        if r <= 0 or abs(turn) < 1e-9:
            pts.append(b[None])
        else:
            t = r * np.tan(abs(turn) / 2)  # tangent length
            p0, p1 = b - t * u, b + t * w
            nrm = np.array([-u[1], u[0]]) * np.sign(turn)  # towards the arc centre
            ctr = p0 + r * nrm
            a0 = np.arctan2(*(p0 - ctr)[::-1])
            pts.append(_arc(ctr, r, a0, a0 + turn, h))
            pts.append(p1[None])
        # the straight edge to the next corner is filled by the resampling
    Q = np.vstack(pts)
    return _densify(Q, h)


def _densify(Q, h):
    out = []
    for k in range(len(Q)):
        p, q = Q[k], Q[(k + 1) % len(Q)]
        m = max(1, int(np.ceil(np.linalg.norm(q - p) / h)))
        out.append(p + np.outer(np.arange(m) / m, q - p))
    return np.vstack(out)


def _stadium(L, R, h=0.2):
    return np.vstack([_arc((L / 2, 0), R, -np.pi / 2, np.pi / 2, h), _arc((-L / 2, 0), R, np.pi / 2, 1.5 * np.pi, h)])


def machined_outlines() -> list[Raw]:
    mm = 1e-3
    parts = [
        ("rect-rounded", "rounded rectangle 100 x 40 mm, corner radius 4 mm",
         _rounded_polygon([(0, 0), (100, 0), (100, 40), (0, 40)], [4] * 4)),
        ("plate-sharp", "rectangle 80 x 55 mm, two sharp corners, two 10 mm radii",
         _rounded_polygon([(0, 0), (80, 0), (80, 55), (0, 55)], [0, 10, 0, 10])),
        ("stadium", "slot-shaped stadium: 70 mm straight sides, 18 mm end radius",
         _stadium(70, 18)),
        ("l-bracket", "L bracket 100 x 80 mm, 22 mm arms, outer radius 6 mm, inner radius 3 mm",
         _rounded_polygon([(0, 0), (100, 0), (100, 22), (22, 22), (22, 80), (0, 80)], [6, 6, 6, 3, 6, 6])),
        ("u-bracket", "U bracket 90 x 70 mm, 14 mm slot 50 mm deep, 2 mm inner radii",
         _rounded_polygon([(0, 0), (90, 0), (90, 70), (52, 70), (52, 20), (38, 20), (38, 70), (0, 70)],
                          [5, 5, 3, 0, 2, 2, 0, 3])),
        ("t-bracket", "T bracket 100 x 75 mm, 20 mm stem, 3 mm fillets",
         _rounded_polygon([(0, 55), (0, 75), (100, 75), (100, 55), (60, 55), (60, 0), (40, 0), (40, 55)],
                          [3, 3, 3, 3, 3, 3, 3, 3])),
        ("c-clamp", "C shape: 90 mm outer disc with a 50 mm bore opened by a 20 mm mouth (deep concavity)",
         _c_shape(45, 25, 20)),
        ("hex-nut-flat", "hexagon 80 mm across corners, 2 mm corner radii",
         _rounded_polygon([(40 * np.cos(a), 40 * np.sin(a)) for a in np.arange(6) * np.pi / 3], [2] * 6)),
        ("slotted-bar", "bar 110 x 30 mm with a 10 mm wide, 18 mm deep slot in one long side",
         _rounded_polygon([(0, 0), (110, 0), (110, 30), (60, 30), (60, 12), (50, 12), (50, 30), (0, 30)],
                          [3, 3, 3, 0, 1, 1, 0, 3])),
        ("keyhole-plate", "plate 80 x 60 mm with a 24 mm mouth into a wide pocket",
         _rounded_polygon([(0, 0), (80, 0), (80, 60), (52, 60), (52, 45), (66, 45), (66, 18), (14, 18),
                           (14, 45), (28, 45), (28, 60), (0, 60)], [4, 4, 4, 0, 2, 2, 2, 2, 2, 2, 0, 4])),
    ]
    return [Raw(n, "machined", "generated (scripts/make_corpus.py: lines and circular arcs)", how, X * mm, 2e-4)
            for n, how, X in parts]


def _c_shape(R, r, mouth, h=0.2):
    """Outer circle R with a bore r, opened to the +x side by a mouth of width ``mouth`` (mm)."""
    ao = np.arcsin(mouth / 2 / R)
    ai = np.arcsin(mouth / 2 / r)
    outer = _arc((0, 0), R, ao, 2 * np.pi - ao, h)
    inner = _arc((0, 0), r, 2 * np.pi - ai, ai, h)
    return _densify(np.vstack([outer, [[R * np.cos(ao), -mouth / 2]], [[r * np.cos(ai), -mouth / 2]], inner,
                               [[r * np.cos(ai), mouth / 2]], [[R * np.cos(ao), mouth / 2]]]), h)


# ------------------------------------------------------------------------------------------ normalise + fit
def size_of(name: str) -> float:
    """Larger bbox side (m) of an outline, drawn from 60-120 mm seeded by its name."""
    return float(np.random.default_rng(zlib.crc32(name.encode())).uniform(0.06, 0.12))


def normalise(raw: Raw) -> tuple[np.ndarray, float, float]:
    """CCW points (N_POINTS, 2) in metres centred on the bbox centre with the larger side = size_of(name);
    returns (points, scale factor applied, the pixel size in metres after scaling)."""
    X = np.asarray(raw.points, float)
    if polygon_signed_area(X) < 0:
        X = X[::-1]
    ext = np.ptp(X, axis=0).max()
    s = size_of(raw.name) / ext
    X = (X - 0.5 * (X.min(axis=0) + X.max(axis=0))) * s
    px = raw.pixel * s
    if raw.category != "machined":
        X = _smooth_closed(X, 1.5)  # ~1.5 chain steps (pixels) of twicing smoothing
    X = _resample(X, N_POINTS)
    return X, s, px


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "data" / "corpus")
    ap.add_argument("--raw", type=Path, help="also write the normalised raw points to this .npz")
    ap.add_argument("--only", help="comma-separated names (debugging; the manifest is not written)")
    args = ap.parse_args(argv)
    from planner.fit import fit_outline
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("trimesh").setLevel(logging.ERROR)
    t0 = time.perf_counter()
    raws = machined_outlines() + image_outlines() + mesh_outlines(size_of)
    log.info("%d raw outlines in %.1f s", len(raws), time.perf_counter() - t0)
    if args.only:
        keep = set(args.only.split(","))
        raws = [r for r in raws if r.name in keep]
    args.out.mkdir(parents=True, exist_ok=True)
    manifest, dump = [], {}
    for raw in raws:
        X, s, px = normalise(raw)
        dump[raw.name] = X
        if not _polyline_simple(X):
            log.warning("%s: the outline touches itself, skipped", raw.name)
            continue
        t = time.perf_counter()
        res = fit_outline(X, tol=FIT_TOL, min_control=MIN_CONTROL, max_control=MAX_CONTROL)
        dt = time.perf_counter() - t
        c: Contour = res.contour
        save_contour(c, args.out / f"{raw.name}.contour.json")
        lo, hi = c.bbox
        manifest.append({"name": raw.name, "file": f"{raw.name}.contour.json", "category": raw.category,
                         "source": raw.source, "method": raw.method, "scale": s,
                         "size_m": [float(hi[0] - lo[0]), float(hi[1] - lo[1])],
                         "control_points": c.n, "fit_max_error_m": float(res.max_error),
                         "pixel_m": px})
        log.info("%-16s %-12s n=%2d err %.3f mm (%.2f s)", raw.name, raw.category, c.n, res.max_error * 1e3, dt)
    if args.raw:
        np.savez_compressed(args.raw, **dump)
    if not args.only:
        (args.out / "MANIFEST.json").write_text(json.dumps(
            {"generator": "scripts/make_corpus.py", "fit_tol_m": FIT_TOL, "max_control": MAX_CONTROL,
             "outlines": manifest}, indent=1) + "\n")
    log.info("%d outlines written to %s in %.1f s", len(manifest), args.out, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
