"""Images of a pick run for reports: overlays on camera images, a fixed viewing camera, GIF recording.

Everything here renders with ER_TINY_RENDERER (through :func:`cell.core.camera.render`) and draws with
OpenCV; nothing is rendered unless a caller asks. Table points (world x, y, z in metres) are drawn by
projecting them with a :class:`cell.core.camera.CameraCalibration`, so overlays line up with what the camera
saw. Images are RGB uint8 arrays (H, W, 3).
"""
from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from cell.core.camera import CameraCalibration, CameraError, CameraNoise, Frame
from cell.core.config import TABLE_CENTRE

if TYPE_CHECKING:  # PyBullet is imported only when a frame is rendered
    from cell.sim.simulator import Simulator

__all__ = ["render", "viewing_camera", "run_camera", "overlay_height", "RUN_VIEW_SIZE", "project_table_points", "draw_outline",
           "draw_discs", "draw_crosses", "draw_legend", "zoom", "save_png", "FrameRecorder", "save_gif"]

log = logging.getLogger(__name__)


def render(sim: Simulator, calib: CameraCalibration, noise: CameraNoise | None = None,
           rng: np.random.Generator | None = None, light_direction=(0.3, 0.2, 1.0)) -> Frame:
    """Render ``calib`` in the simulator ``sim`` with ER_TINY_RENDERER.

    With ``noise`` given, ``rng`` (a seeded numpy Generator) is required and the noise is applied to
    the metric depth image (rgb and seg stay exact)."""
    from cell.sim.simulator import require_simulator

    require_simulator(sim, "render")
    if noise is not None and not isinstance(rng, np.random.Generator):
        raise CameraError("depth noise needs a seeded numpy.random.Generator (rng)")
    t0 = time.perf_counter()
    W, H = calib.width, calib.height
    _, _, rgba, depth, seg = sim.camera_image(W, H, calib.view_matrix(), calib.projection_matrix(), light_direction)
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)
    depth = np.asarray(depth, dtype=np.float64).reshape(H, W)
    seg = np.asarray(seg, dtype=np.int32).reshape(H, W)
    depth_m = calib.depth_to_metric(depth)
    if noise is not None:
        depth_m = noise.apply(depth_m, rng)
    dt = time.perf_counter() - t0
    log.debug("rendered %dx%d in %.3f s", W, H, dt)
    return Frame(rgb=np.ascontiguousarray(rgba[..., :3]), depth_m=depth_m, seg=seg, render_s=dt)

#: RGB colours used in the report images
GREEN, BLUE, RED, YELLOW, WHITE = (40, 200, 60), (40, 110, 255), (235, 40, 40), (250, 220, 40), (255, 255, 255)


def viewing_camera(center: Sequence[float] = TABLE_CENTRE, width: int = 640, height: int = 480,
                   distance: float = 0.5, elevation_deg: float = 14.0, azimuth_deg: float = -60.0,
                   fx: float | None = None, target_z: float = 0.04) -> CameraCalibration:
    """A fixed oblique camera looking at the point (``center``, ``target_z``) from ``distance`` m away,
    ``elevation_deg`` above the horizontal and ``azimuth_deg`` from world +x (counter-clockwise). The
    low default elevation looks under the palm at the fingers."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    c = np.array([center[0], center[1], target_z])
    eye = c + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    f = fx if fx is not None else 0.9 * width
    return CameraCalibration.look_at(eye, c, (0.0, 0.0, 1.0), width=width, height=height, fx=f,
                                     near=0.05, far=3.0)


#: pixel size of the run GIF and of the final-state image
RUN_VIEW_SIZE = (640, 480)


def run_camera(center: Sequence[float] = TABLE_CENTRE, width: int = RUN_VIEW_SIZE[0], height: int = RUN_VIEW_SIZE[1],
               lift: float = 0.10, part_height: float = 0.05) -> CameraCalibration:
    """The viewing camera of a whole run (the GIF, the final state): aimed halfway up the path of the part,
    from the table to ``lift`` m above it (plus the part's ``part_height``), and far enough away that the
    part stays in the frame from the approach to the end of the lift (checked in tests/cell)."""
    top = lift + part_height
    return viewing_camera(center, width, height, distance=0.62, elevation_deg=16.0, target_z=0.5 * top)


def overlay_height(perception, table_z: float = 0.0) -> float:
    """World height (m) at which a perceived outline and the fingers planned on it are drawn: the outline's
    own height, i.e. the fingertips' height of a 3-D part's slab outline (``outline_height``), else the
    top face of a prism (``height``) — never the part's highest point when the outline lies below it."""
    h = getattr(perception, "outline_height", None)
    return float(table_z) + float(h if h is not None else perception.height)


def project_table_points(calib: CameraCalibration, xy, z) -> np.ndarray:
    """Pixel coordinates (k, 2) (u, v) of table-frame points ``xy`` (k, 2) at height(s) ``z`` (m)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    zz = np.broadcast_to(np.asarray(z, dtype=float), (xy.shape[0],))
    uv, _ = calib.project(np.c_[xy, zz])
    return uv


def _int_pts(uv: np.ndarray) -> np.ndarray:
    # 4 fractional bits: sub-pixel accurate anti-aliased drawing
    return np.round(uv * 16).astype(np.int32).reshape(-1, 1, 2)


def draw_outline(img: np.ndarray, calib: CameraCalibration, xy, z, color=GREEN, thickness: int = 1,
                 closed: bool = True) -> np.ndarray:
    """Draw the polyline of table points ``xy`` (k, 2) at height ``z`` onto ``img`` (in place; returned)."""
    uv = project_table_points(calib, xy, z)
    if np.all(np.isfinite(uv)):
        cv2.polylines(img, [_int_pts(uv)], closed, color, thickness, cv2.LINE_AA, shift=4)
    return img


def draw_discs(img: np.ndarray, calib: CameraCalibration, centres_xy, z, radius: float, color=BLUE,
               thickness: int = 1, labels: Sequence[str] | None = None) -> np.ndarray:
    """Draw circles of ``radius`` (m) in the table plane at height ``z`` around ``centres_xy`` (n, 2),
    correctly foreshortened by the projection; optional text labels beside them."""
    phi = np.linspace(0.0, 2 * np.pi, 33)[:-1]
    for k, c in enumerate(np.asarray(centres_xy, dtype=float).reshape(-1, 2)):
        ring = c + radius * np.c_[np.cos(phi), np.sin(phi)]
        draw_outline(img, calib, ring, z, color, thickness)
        if labels is not None:
            uv = project_table_points(calib, c[None] + [radius * 1.6, 0.0], z)[0]
            if np.all(np.isfinite(uv)):
                cv2.putText(img, labels[k], (int(uv[0]), int(uv[1])), cv2.FONT_HERSHEY_SIMPLEX, 0.4, color, 1,
                            cv2.LINE_AA)
    return img


def draw_crosses(img: np.ndarray, calib: CameraCalibration, xy, z, color=RED, size_px: int = 4) -> np.ndarray:
    """Draw small crosses at table points ``xy`` (k, 2) at height ``z``."""
    for u, v in project_table_points(calib, xy, z):
        if np.isfinite(u) and np.isfinite(v):
            cv2.drawMarker(img, (int(round(u)), int(round(v))), color, cv2.MARKER_CROSS, 2 * size_px, 1, cv2.LINE_AA)
    return img


def draw_legend(img: np.ndarray, lines: Sequence[tuple[str, tuple[int, int, int]]], origin=(6, 6)) -> np.ndarray:
    """Write ``(text, colour)`` lines on a dark box in the top-left corner."""
    if not lines:
        return img
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.42
    sizes = [cv2.getTextSize(t, font, scale, 1)[0] for t, _ in lines]
    w = max(s[0] for s in sizes) + 10
    h = 17 * len(lines) + 6
    x0, y0 = origin
    roi = img[y0:y0 + h, x0:x0 + w]
    roi[:] = (0.35 * roi).astype(img.dtype)
    y = y0 + 15
    for text, color in lines:
        cv2.putText(img, text, (x0 + 5, y), font, scale, color, 1, cv2.LINE_AA)
        y += 17
    return img


def zoom(img: np.ndarray, calib: CameraCalibration, xy, z, size: int = 480,
         margin: float = 0.6) -> tuple[np.ndarray, CameraCalibration]:
    """Square crop of ``img`` around the table points ``xy`` (k, 2) at height ``z`` (grown by ``margin`` x
    their extent), scaled to ``size`` pixels; returns it with the matching calibration (so overlays can be
    drawn crisply at the new scale)."""
    uv = project_table_points(calib, xy, z)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    half = 0.5 * float(np.max(hi - lo)) * (1.0 + margin) + 4
    c = 0.5 * (lo + hi)
    u0 = int(np.clip(round(c[0] - half), 0, calib.width - 2))
    v0 = int(np.clip(round(c[1] - half), 0, calib.height - 2))
    n = int(min(round(2 * half), calib.width - u0, calib.height - v0))
    crop = img[v0:v0 + n, u0:u0 + n]
    s = size / n
    out = cv2.resize(crop, (size, size), interpolation=cv2.INTER_NEAREST)
    # pixel centres: u' = s (u - u0 + 1/2) - 1/2
    cal = replace(calib, width=size, height=size, fx=calib.fx * s, fy=calib.fy * s,
                  cx=s * (calib.cx - u0 + 0.5) - 0.5, cy=s * (calib.cy - v0 + 0.5) - 0.5)
    return np.ascontiguousarray(out), cal


def save_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image as PNG (parent directories created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write image {path}")
    return path


class FrameRecorder:
    """Captures frames of a fixed camera at ``fps`` frames per SIMULATED second.

    sim: the Simulator; calib: the camera (e.g. :func:`run_camera`, 640x480).
    :meth:`maybe_capture` is called with the simulated time after each physics step and renders only
    when the next frame is due; ``max_frames`` bounds the memory and time spent."""

    def __init__(self, sim: Simulator, calib: CameraCalibration, fps: float = 10.0, max_frames: int = 600):
        if not (fps > 0 and np.isfinite(fps)):
            raise ValueError(f"recording fps must be positive, got {fps!r}")
        self.sim, self.calib, self.fps, self.max_frames = sim, calib, float(fps), int(max_frames)
        self.frames: list[np.ndarray] = []
        self._next = 0.0
        self.render_s = 0.0

    def capture(self) -> np.ndarray:
        """Render one frame now and keep it."""
        f = render(self.sim, self.calib)
        self.render_s += f.render_s
        if len(self.frames) < self.max_frames:
            self.frames.append(f.rgb)
        return f.rgb

    def maybe_capture(self, sim_time: float) -> None:
        if sim_time + 1e-9 >= self._next and len(self.frames) < self.max_frames:
            self.capture()
            self._next = sim_time + 1.0 / self.fps


def save_gif(path: str | os.PathLike, frames: Sequence[np.ndarray], fps: float = 10.0) -> Path:
    """Write RGB frames as an endlessly looping animated GIF at ``fps`` (Pillow)."""
    from PIL import Image

    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    pal = [im.convert("P", palette=Image.Palette.ADAPTIVE, colors=128) for im in imgs]
    pal[0].save(path, save_all=True, append_images=pal[1:], duration=int(round(1000.0 / fps)), loop=0,
                optimize=False)
    return path
