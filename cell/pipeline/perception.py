"""Object outline from an overhead RGB-D frame: depth segmentation -> pixel outline -> metric
points in the table frame -> closed quadratic B-spline (-> finger-radius offset).

Frames: the result is in the TABLE frame (world x, y in metres; the table surface is ``z = table_z``),
counter-clockwise in that frame (image v runs downward, so the pixel chain's orientation is not used).

Method (the simulator's segmentation mask is never used):
1. Height above the table of every pixel from the metric depth and the calibration; if the frame
   is noisy (noise level estimated on the table, or given) a median filter is applied first.
2. Object = connected components of ``height > min_height``; components smaller than
   ``min_area_px`` are ignored as specks. None -> :class:`PerceptionError`; more than one -> error
   (``multiple="error"``, default: the cell picks one object at a time, so ambiguity is an error) or
   the largest component (``multiple="largest"``, logged). A component touching the image border
   -> error naming the border(s) (the object leaves the view, its outline would be cut).
3. Outline, with the perspective side walls in mind (a camera off to the side sees the walls that
   face it; the top rim of a wall facing away is the silhouette). Two modes:
   * ``"top"`` (prisms; auto-selected when the top face, pixels within ``band`` of the top
     height, covers most of the silhouette): trace the TOP FACE region with
     ``cv2.findContours(RETR_EXTERNAL, CHAIN_APPROX_NONE)``. The top rim is never occluded, so
     this outline has no gaps even where a concave part of a far off-axis object hides its own
     bottom rim (the silhouette then jumps between the top and the bottom rim). Each rim pixel is
     probed outward along the outline normal: if the next non-top pixel is a visible side-wall
     pixel that sees the wall just below the rim (within 8 mm), that wall pixel is back-projected
     at its OWN measured height (exact on a vertical wall). Otherwise the rim lies between the rim
     pixel and the next pixel: the rim pixel is moved outward by ``max(|n_u|, |n_v|) / 2`` pixels
     (the mean gap for point-sampled pixels) and back-projected at the top height.
   * ``"silhouette"`` (other objects, e.g. the duck): trace the whole object region; pixels as
     high as their neighbourhood (flat top edges) get the half-pixel shift at the top height,
     the others are back-projected at their own height (points on the occluding contour).
   * ``"slab"`` (3-D parts, selected by giving ``outline_height`` h): the outline the fingers touch.
     Fingers standing with their tips at height h meet the part wherever it has material above h, so
     the planner's obstacle is the projection onto the table of the part's slab above h: the pixels of
     the object whose measured height exceeds h (an overhead camera sees the highest surface at each
     point, so a point has material above h exactly when its top surface is above h). Its largest
     8-connected region is traced; every boundary pixel is moved outward by the half-pixel shift and
     back-projected at its own measured height (a rim, a handle, an arm at its height; a wall where it
     crosses h). A mug's handle above h is part of the outline, a teddy's feet below h are not.
4. Points made CCW in the table frame, smoothed (twicing, removes the pixel staircase), fitted by
   ``planner.fit.fit_outline`` (the robust fit: a fold-back is repaired, never a reason to reject a fit
   within tolerance; the tolerance is tied to the pixel footprint and the depth noise and raised to 3x
   the noise the outline points show; if no fit meets it, the best simple fit is kept and its error
   logged) and, for a finger radius rho > 0, offset by ``planner.offset.offset_contour`` with a
   tolerance of at least half the fit's own error.
Objects with holes are handled by their outer boundary only.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from cell.core.camera import CameraCalibration, Frame
from planner.contour import Contour, polygon_signed_area
from planner.fit import fit_outline
from planner.offset import offset_contour

__all__ = ["Perception", "PerceptionError", "perceive", "outline_error_bound",
           "segment", "outline_points", "slab_mask", "Segmentation",
           "estimate_depth_noise"]

log = logging.getLogger(__name__)


class PerceptionError(RuntimeError):
    """The frame does not show exactly one object fully inside the view (message says which)."""


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Depth segmentation of one object. heights: (H, W) height above the table (m), filtered if
    noisy; mask: (H, W) bool object pixels (silhouette); top_mask: (H, W) bool pixels of the top
    face (within ``band`` of ``height``, largest region); height: robust top height (m above the
    table); band: height band (m) of the top face; n_components: object-sized components seen;
    noise_sigma: depth noise level used (m); filtered_sigma: noise left in ``heights`` (m, after the
    median filter when one was applied)."""

    heights: np.ndarray
    mask: np.ndarray
    top_mask: np.ndarray
    height: float
    band: float
    n_components: int
    noise_sigma: float
    filtered_sigma: float


@dataclass(frozen=True, eq=False)
class Perception:
    """Perceived object in the table frame (metres).

    contour: fitted object outline (CCW Contour, table frame). finger_contour: the outline offset by
    the finger radius (the point-finger contour the planner wants; the same object as ``contour``
    for radius 0). height: top height above the table (m). mode: "top" or "silhouette" (module doc).
    outline_px: (k, 2) int pixels (u, v) the points come from (rim pixel, or the wall pixel used).
    outline_xy: (k, 2) their back-projected, corrected table-frame points (CCW). top_edge: (k,) bool,
    point from a top rim pixel next to the table (half-pixel corrected, at the top height) rather
    than from a pixel at its own height (side wall / occluding contour). fit_residual: max distance of
    outline_xy to ``contour`` (m). noise_sigma: depth noise level used (m). timings_s: wall seconds
    per stage ("segment", "outline", "fit", "offset", "total"). fit_tol: the tolerance the fit aimed at
    (m; see :func:`perceive`). offset_error: max error (m) of the finger-radius offset's own fit (0 for
    radius 0). outline_height: in mode "slab", the height above the table (m) of the slab's bottom (the
    fingertips' height the outline is meant for); None for the "top" and "silhouette" outlines.
    outline_z: (k,) the measured height above the table (m) of each outline point's pixel (the top surface
    there: a wall's top where the slab's boundary is a wall, about ``outline_height`` where a sloped face
    crosses it; cell.pipeline.contact_walls)."""

    contour: Contour
    finger_contour: Contour
    finger_radius: float
    height: float
    mode: str
    outline_px: np.ndarray
    outline_xy: np.ndarray
    top_edge: np.ndarray
    fit_residual: float
    noise_sigma: float
    timings_s: dict = field(default_factory=dict)
    fit_tol: float = 0.0
    offset_error: float = 0.0
    outline_height: float | None = None
    outline_z: np.ndarray | None = None


def outline_error_bound(per: Perception, calib: CameraCalibration, table_z: float = 0.0) -> float:
    """A bound (m) on how far the perceived finger outline may lie from the true one: half a pixel's
    footprint at the outline's height (the boundary's quantization left after the half-pixel correction),
    plus the fit's residual and the finger-radius offset's own error."""
    z = per.outline_height if per.outline_height is not None else per.height
    return 0.5 * calib.pixel_footprint(table_z + z) + per.fit_residual + per.offset_error


def estimate_depth_noise(heights: np.ndarray, flat: np.ndarray) -> float:
    """Robust per-pixel noise std (m) of a height map over the pixels ``flat`` (e.g. the table):
    MAD of horizontal neighbour differences / sqrt(2) (insensitive to a tilt or offset)."""
    heights, flat = heights[::4], flat[::4]  # every 4th row is plenty for a noise level
    d = heights[:, 1:] - heights[:, :-1]
    ok = flat[:, 1:] & flat[:, :-1] & np.isfinite(d)
    if ok.sum() < 100:
        return 0.0
    dv = d[ok]
    mad = np.median(np.abs(dv - np.median(dv)))
    return float(1.4826 * mad / np.sqrt(2.0))


_BORDERS = ("left", "right", "top", "bottom")
# A wall pixel just outside the top rim stands in for the rim (exact on a vertical wall) only if it
# sees the wall at most this far below the top: farther down, an oblique wall is seen at another
# place along the outline.
_WALL_DROP = 8e-3
# Top-face band in noise sigmas (the median filter biases edge pixels low by about one raw sigma,
# because the window straddles the table).
_BAND_SIGMAS = 2.5


def segment(frame: Frame, calib: CameraCalibration, table_z: float = 0.0, *, min_height: float = 0.004,
            min_area_px: int = 30, multiple: str = "error", noise_sigma: float | None = None,
            median_above: float = 1e-4, pick_near=None) -> Segmentation:
    """Depth segmentation of the single object in ``frame`` (steps 1-3 of the module doc).

    min_height: pixels higher than this above the table (m) are object (raised to 6 x the noise
    level if that is larger). noise_sigma: depth noise std (m), None = estimate it on the table.
    A 5x5 median filter is applied when the noise level exceeds ``median_above`` (m). pick_near: table
    point (x, y) (m): with several objects in view, take the one whose pixel centroid, projected onto the
    table, lies nearest it (instead of ``multiple``)."""
    if multiple not in ("error", "largest"):
        raise ValueError(f"multiple must be 'error' or 'largest', got {multiple!r}")
    depth = np.asarray(frame.depth_m, dtype=float)
    if depth.shape != (calib.height, calib.width):
        raise PerceptionError(f"depth image shape {depth.shape} does not match the calibration "
                              f"{(calib.height, calib.width)}")
    Hm = calib.height_map(depth, table_z)
    Hm = np.where(np.isfinite(Hm), Hm, 0.0)
    if noise_sigma is None:
        noise_sigma = estimate_depth_noise(Hm, np.abs(Hm) < min_height)
    if noise_sigma > median_above:
        Hm = cv2.medianBlur(Hm.astype(np.float32), 5).astype(float)
        eff = noise_sigma * 0.3  # 5x5 median of Gaussian noise: about 1.25/sqrt(25) of the std
    else:
        eff = noise_sigma
    thr = max(min_height, 6.0 * eff)
    raw = (Hm > thr).astype(np.uint8)
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(raw, connectivity=8)
    comps = [k for k in range(1, n_lab) if stats[k, cv2.CC_STAT_AREA] >= min_area_px]
    if not comps:
        raise PerceptionError(f"no object visible: no region of >= {min_area_px} pixels higher than "
                              f"{thr * 1e3:.1f} mm above the table")
    if len(comps) > 1 and pick_near is not None:
        _, _, _, cents = cv2.connectedComponentsWithStats(raw, connectivity=8)
        uv = np.array([cents[k] for k in comps])
        xy = calib.pixel_to_table(uv[:, 0], uv[:, 1], table_z)
        d = np.hypot(xy[:, 0] - pick_near[0], xy[:, 1] - pick_near[1])
        comps = [comps[int(np.argmin(d))]]
        log.info("%d objects visible: picking the one %.1f mm from (%.3f, %.3f)", len(uv), d.min() * 1e3,
                 pick_near[0], pick_near[1])
    if len(comps) > 1:
        if multiple == "error":
            areas = sorted((int(stats[k, cv2.CC_STAT_AREA]) for k in comps), reverse=True)
            raise PerceptionError(f"{len(comps)} objects visible (pixel areas {areas}; regions higher than "
                                  f"{thr * 1e3:.1f} mm above the table): expected exactly one (a part whose raised "
                                  f"pieces meet only below that height looks like several)")
        log.warning("%d objects visible: using the largest", len(comps))
    best = max(comps, key=lambda k: stats[k, cv2.CC_STAT_AREA])
    x0, y0 = stats[best, cv2.CC_STAT_LEFT], stats[best, cv2.CC_STAT_TOP]
    x1 = x0 + stats[best, cv2.CC_STAT_WIDTH] - 1
    y1 = y0 + stats[best, cv2.CC_STAT_HEIGHT] - 1
    touching = [name for name, hit in zip(_BORDERS, (x0 <= 0, x1 >= calib.width - 1, y0 <= 0,
                                                      y1 >= calib.height - 1)) if hit]
    if touching:
        raise PerceptionError(f"object touches the image border ({', '.join(touching)}): it is not fully "
                              f"in the camera view")
    mask = labels == best
    h = Hm[mask]
    hi = float(np.percentile(h, 99.0))
    band = max(5e-4, _BAND_SIGMAS * noise_sigma)
    top = float(np.median(h[h >= hi - band]))
    top_raw = (mask & (Hm >= top - band)).astype(np.uint8)
    n_t, lab_t, st_t, _ = cv2.connectedComponentsWithStats(top_raw, connectivity=8)
    top_mask = lab_t == (1 + int(np.argmax(st_t[1:, cv2.CC_STAT_AREA]))) if n_t > 1 else top_raw.astype(bool)
    return Segmentation(Hm, mask, top_mask, top, band, len(comps), float(noise_sigma), float(eff))


def _trace(mask: np.ndarray) -> np.ndarray:
    """Outer boundary pixels (k, 2) as (u, v) of the largest region of a boolean mask, chain order."""
    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    chain = max(cs, key=len).reshape(-1, 2).astype(int)  # (u, v) = (column, row)
    if chain.shape[0] < 8:
        raise PerceptionError(f"object outline has only {chain.shape[0]} pixels: too small to fit")
    return chain


def slab_mask(seg: Segmentation, outline_height: float) -> np.ndarray:
    """(H, W) bool: the largest 8-connected region of the object's pixels higher than ``outline_height``
    (m above the table): the projection of the part's slab above that height (mode "slab" of the module
    doc). PerceptionError if no pixel of the object is that high."""
    raw = (seg.mask & (seg.heights > outline_height)).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(raw, connectivity=8)
    if n <= 1:
        raise PerceptionError(f"no part of the object is higher than the outline height "
                              f"{outline_height * 1e3:.1f} mm (its top is at {seg.height * 1e3:.1f} mm)")
    areas = st[1:, cv2.CC_STAT_AREA]
    best = 1 + int(np.argmax(areas))
    if n > 2:
        small = sorted((int(a) for k, a in enumerate(areas) if k + 1 != best), reverse=True)
        log.warning("the slab above %.1f mm is in %d pieces: planning on the largest (%d px; others %s px)",
                    outline_height * 1e3, n - 1, int(areas.max()), small[:5])
    return lab == best


def outline_points(seg: Segmentation, calib: CameraCalibration, table_z: float = 0.0,
                   mode: str = "auto", outline_height: float | None = None
                   ) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    """Outline points of a segmented object in the table frame (step 3 of the module doc).

    ``outline_height`` (m above the table) selects mode "slab" (``mode`` must then be "auto" or "slab").
    Returns (mode used, pixels (k, 2) int (u, v), table-frame points (k, 2) m in chain order (not yet
    oriented), top_edge (k,) bool: half-pixel-corrected rim points at the top height)."""
    if mode not in ("auto", "top", "silhouette", "slab"):
        raise ValueError(f"mode must be 'auto', 'top', 'silhouette' or 'slab', got {mode!r}")
    if outline_height is None and mode == "slab":
        raise ValueError("mode 'slab' needs an outline_height (m above the table)")
    if outline_height is not None and mode not in ("auto", "slab"):
        raise ValueError(f"an outline_height selects mode 'slab', not {mode!r}")
    Hm, band, eff = seg.heights, seg.band, seg.filtered_sigma
    if outline_height is not None:
        region = slab_mask(seg, outline_height)
        chain = _trace(region)
        n = _chain_normals(chain)
        px = chain.copy()
        top_edge = Hm[chain[:, 1], chain[:, 0]] >= seg.height - band
        uv = px.astype(float) + (0.5 * np.max(np.abs(n), axis=1))[:, None] * n
        z = table_z + Hm[px[:, 1], px[:, 0]]
        return "slab", px, calib.pixel_to_table(uv[:, 0], uv[:, 1], z), top_edge
    if mode == "auto":
        mode = "top" if seg.top_mask.sum() >= 0.5 * seg.mask.sum() else "silhouette"
    H, W = Hm.shape
    if mode == "top":
        chain = _trace(seg.top_mask)
        n = _chain_normals(chain)
        px = chain.copy()
        wall = np.zeros(len(chain), bool)
        if _WALL_DROP > 0:
            pending = np.ones(len(chain), bool)
            for step in np.arange(1.0, 3.01, 0.5):  # first non-top pixel outward along the normal
                q = np.rint(chain + step * n).astype(int)
                q[:, 0] = np.clip(q[:, 0], 0, W - 1)
                q[:, 1] = np.clip(q[:, 1], 0, H - 1)
                out = pending & ~seg.top_mask[q[:, 1], q[:, 0]]
                hit_wall = out & seg.mask[q[:, 1], q[:, 0]] & (Hm[q[:, 1], q[:, 0]] >= seg.height - _WALL_DROP)
                px[hit_wall] = q[hit_wall]
                wall |= hit_wall
                pending &= ~out
        top_edge = ~wall
    else:
        chain = _trace(seg.mask)
        n = _chain_normals(chain)
        px = chain.copy()
        h_pix = Hm[chain[:, 1], chain[:, 0]]
        local_max = cv2.dilate(np.where(seg.mask, Hm, 0.0).astype(np.float32), np.ones((5, 5), np.uint8))
        lm = local_max[chain[:, 1], chain[:, 0]].astype(float)
        top_edge = (h_pix >= lm - band - 3.0 * eff) & (h_pix >= seg.height - band)
    h_px = Hm[px[:, 1], px[:, 0]]
    shift = 0.5 * np.max(np.abs(n), axis=1)
    uv = px.astype(float) + np.where(top_edge, shift, 0.0)[:, None] * n
    z = table_z + np.where(top_edge, seg.height, h_px)
    xy = calib.pixel_to_table(uv[:, 0], uv[:, 1], z)
    return mode, px, xy, top_edge


def _chain_normals(chain: np.ndarray, half_window: int = 3) -> np.ndarray:
    """Unit outward normals (k, 2) in pixel (u, v) coordinates of a closed pixel chain."""
    c = chain.astype(float)
    t = np.roll(c, -half_window, axis=0) - np.roll(c, half_window, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    u, v = c[:, 0], c[:, 1]
    area = 0.5 * np.sum(u * np.roll(v, -1) - np.roll(u, -1) * v)  # > 0: CCW in (u, v) axes
    n = np.stack([t[:, 1], -t[:, 0]], axis=1)  # tangent turned clockwise: outward for CCW
    return n if area > 0 else -n


def _smooth_closed(X: np.ndarray, sigma: float) -> np.ndarray:
    """Closed-chain Gaussian smoothing by twicing: frequency response ``1 - (1 - g)^2`` with ``g``
    the Gaussian's, so low frequencies pass with an O(sigma^4) rather than O(sigma^2) shrinkage."""
    k = X.shape[0]
    F = np.fft.rfft(X, axis=0)
    g = np.exp(-0.5 * (2.0 * np.pi * np.fft.rfftfreq(k) * sigma) ** 2)
    return np.fft.irfft(F * (1.0 - (1.0 - g) ** 2)[:, None], n=k, axis=0)


def perceive(frame: Frame, calib: CameraCalibration, table_z: float = 0.0, finger_radius: float = 0.0, *,
             fit_tol: float | None = None, n_control: int | None = None, offset_tol: float = 1e-4,
             min_height: float = 0.004, min_area_px: int = 30, multiple: str = "error",
             noise_sigma: float | None = None, smooth_px: float = 1.5, fit_relax_steps: int = 4,
             fit_stride: int = 2, mode: str = "auto", pick_near=None, outline_height=None) -> Perception:
    """Perceive the single object in ``frame`` (see the module doc for the method).

    calib: the calibration believed true (may differ from the rendering one). table_z: table height
    (m, world). finger_radius: rho (m) of the finger discs; the result's ``finger_contour`` is the
    outline offset by it. fit_tol: max point distance of the B-spline fit (m); default half the
    pixel footprint on the top face plus half the (filtered) depth noise. smooth_px: std (in chain
    steps, about pixels) of the Gaussian smoothing of the outline points before the fit, applied by
    twicing (``2 G x - G G x``) so that it removes the pixel staircase without shrinking curved
    parts (0 = off). If no fit meets ``fit_tol`` (sharp corners), the best simple fit is kept (logged;
    ``fit_residual`` reports what was reached); ``fit_relax_steps`` is kept for compatibility and unused.
    offset_tol: the finger-radius offset's tolerance (m), raised to half the outline fit's max error.
    fit_stride: every fit_stride-th smoothed point goes to the fit (the smoothed points are
    correlated over a few pixels, and the fit's cost grows steeply with the point count).
    mode: outline mode, "auto" (default), "top" or "silhouette" (see the module doc). pick_near: table
    point (x, y) (m) choosing the object when several are in view (see :func:`segment`).
    outline_height: the slab outline (mode "slab") from this height above the table (m), or a function
    of the perceived top height (m) giving it (e.g. a fraction of the part's height); None = the top
    face or silhouette as chosen by ``mode``.
    Raises PerceptionError (no object, several objects, object at the image border, failed fit or
    offset)."""
    if not (finger_radius >= 0 and np.isfinite(finger_radius)):
        raise ValueError(f"finger_radius must be a finite length >= 0 (m), got {finger_radius}")
    t0 = time.perf_counter()
    seg = segment(frame, calib, table_z, min_height=min_height, min_area_px=min_area_px,
                  multiple=multiple, noise_sigma=noise_sigma, pick_near=pick_near)
    t1 = time.perf_counter()

    slab_h = outline_height(seg.height) if callable(outline_height) else outline_height
    if slab_h is not None:
        slab_h = float(slab_h)
        if not (np.isfinite(slab_h) and slab_h > 0):
            raise ValueError(f"outline_height must be a positive height (m), got {slab_h}")
    mode, chain, xy, top_edge = outline_points(seg, calib, table_z, mode, slab_h)
    if polygon_signed_area(xy) < 0:  # image v runs down: enforce CCW in the table frame
        xy, chain, top_edge = xy[::-1].copy(), chain[::-1].copy(), top_edge[::-1].copy()
    eff = seg.filtered_sigma
    t2 = time.perf_counter()

    pts = _smooth_closed(xy, smooth_px) if smooth_px > 0 else xy
    if fit_stride > 1 and pts.shape[0] >= 24 * fit_stride:
        pts = pts[::fit_stride]
    if fit_tol is None:
        fit_tol = 0.5 * calib.pixel_footprint(table_z + seg.height) + 0.5 * eff
    try:
        fit = fit_outline(pts, tol=fit_tol, n_control=n_control)
    except ValueError as exc:  # only an outline that cannot be a simple closed curve
        raise PerceptionError(f"B-spline fit of the {len(pts)}-point outline failed: {exc}") from None
    contour = fit.contour
    if not fit.met:
        log.warning("outline fit: %.3g m max error (tol %.3g m) with %d control points: the outline has "
                    "features (sharp corners) a quadratic B-spline cannot follow", fit.max_error, fit.tol, fit.n)
    _, dist = contour.closest(xy)
    t3 = time.perf_counter()
    if finger_radius > 0:
        try:
            off = offset_contour(contour, finger_radius, tol=offset_tol, input_error=fit.max_error,
                                 full_output=True)
        except ValueError as exc:
            raise PerceptionError(f"finger-radius offset by {finger_radius:.4g} m failed: {exc}") from None
        finger = off.contour
        offset_error = off.max_error
    else:
        finger = contour
        offset_error = 0.0
    t4 = time.perf_counter()
    timings = {"segment": t1 - t0, "outline": t2 - t1, "fit": t3 - t2, "offset": t4 - t3, "total": t4 - t0}
    log.debug("perceived object: height %.4f m, %s outline%s, %d outline pixels, n=%d, timings %s",
              seg.height, mode, "" if slab_h is None else f" above {slab_h * 1e3:.1f} mm", chain.shape[0],
              contour.n, timings)
    outline_z = seg.heights[chain[:, 1], chain[:, 0]].astype(float)
    return Perception(contour, finger, float(finger_radius), seg.height, mode, chain, xy, top_edge,
                      float(dist.max()), seg.noise_sigma, timings, fit.tol, float(offset_error), slab_h, outline_z)
