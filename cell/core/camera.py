"""Overhead RGB-D camera described as data (the rendering in PyBullet: cell.sim.render.render).

Frames and conventions
----------------------
* World = table frame: metres, z up; the table surface is the plane ``z = table_z``.
* Camera frame (OpenCV convention): x along image u (columns, to the right), y along image v (rows,
  DOWNWARD), z along the optical axis (forward, into the scene). ``rotation`` is the camera-to-world
  rotation whose columns are these three axes in world coordinates; ``position`` is the optical centre.
* Pixels: ``(u, v)`` = (column, row) with the CENTRE of pixel ``[row, col]`` at ``(u, v) = (col, row)``;
  ``u = fx X/Z + cx``, ``v = fy Y/Z + cy`` for a camera-frame point (X, Y, Z).
* PyBullet wants OpenGL matrices (camera looks along -z, y up), flattened COLUMN-MAJOR; the
  conversion lives in :meth:`CameraCalibration.view_matrix` / :meth:`projection_matrix` only.
* The depth buffer is nonlinear; :meth:`CameraCalibration.depth_to_metric` turns it into the
  camera-frame Z (m along the optical axis, not the ray length).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "CameraCalibration", "CameraNoise", "Frame", "CameraError",
    "default_overhead_camera", "look_at_rotation",
]

log = logging.getLogger(__name__)


class CameraError(ValueError):
    """An invalid camera description or render request."""


def _as_matrix(rotation) -> np.ndarray:
    R = np.asarray(rotation, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise CameraError(f"rotation must be a finite 3x3 matrix, got shape {R.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise CameraError("rotation must be a proper rotation matrix (orthonormal, det +1)")
    return R


def look_at_rotation(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Camera-to-world rotation (OpenCV axes) of a camera at ``eye`` looking at ``target``.

    ``up`` is the world direction that should appear UP in the image (towards -v); it must not be
    parallel to the viewing direction."""
    eye = np.asarray(eye, dtype=float)
    target = np.asarray(target, dtype=float)
    z = target - eye
    nz = np.linalg.norm(z)
    if not nz > 0:
        raise CameraError("look-at target coincides with the eye position")
    z /= nz
    up = np.asarray(up, dtype=float)
    x = np.cross(z, up)  # image right = forward x up (right-handed, v down)
    nx = np.linalg.norm(x)
    if nx < 1e-9 * max(np.linalg.norm(up), 1e-300):
        raise CameraError("camera up vector is parallel to the viewing direction")
    x /= nx
    y = np.cross(z, x)  # image down
    return np.stack([x, y, z], axis=1)


@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole RGB-D camera: intrinsics (pixels), clipping planes (m) and extrinsics (world frame).

    width, height: image size (pixels). fx, fy: focal lengths (pixels). cx, cy: principal point
    (pixels, pixel-centre convention of the module docstring). near, far: clipping distances (m).
    position: optical centre in the world/table frame (m). rotation: camera-to-world rotation,
    columns = camera x (image right), y (image down), z (optical axis) in world coordinates.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    near: float
    far: float
    position: tuple[float, float, float]
    rotation: tuple[tuple[float, float, float], ...]

    def __post_init__(self) -> None:
        if int(self.width) != self.width or int(self.height) != self.height or self.width < 2 or self.height < 2:
            raise CameraError(f"image size must be integers >= 2, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for name in ("fx", "fy", "cx", "cy", "near", "far"):
            val = float(getattr(self, name))
            if not np.isfinite(val):
                raise CameraError(f"{name} must be finite, got {val}")
            object.__setattr__(self, name, val)
        if not (self.fx > 0 and self.fy > 0):
            raise CameraError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (0 < self.near < self.far):
            raise CameraError(f"need 0 < near < far, got near={self.near}, far={self.far}")
        t = np.asarray(self.position, dtype=float)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise CameraError(f"position must be a finite 3-vector, got {self.position!r}")
        R = _as_matrix(self.rotation)
        # re-orthonormalise so that round-off in user input does not accumulate
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
        object.__setattr__(self, "position", tuple(float(a) for a in t))
        object.__setattr__(self, "rotation", tuple(tuple(float(a) for a in row) for row in R))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def look_at(cls, eye, target, up=(0.0, 1.0, 0.0), *, width: int = 640, height: int = 480,
                fx: float, fy: float | None = None, cx: float | None = None, cy: float | None = None,
                near: float = 0.1, far: float = 2.0) -> CameraCalibration:
        """A camera at ``eye`` (m) looking at ``target`` (m), ``up`` = world direction shown up in the
        image. The principal point defaults to the image centre ``((W-1)/2, (H-1)/2)``."""
        fy = fx if fy is None else fy
        cx = (width - 1) / 2.0 if cx is None else cx
        cy = (height - 1) / 2.0 if cy is None else cy
        return cls(width, height, fx, fy, cx, cy, near, far, tuple(np.asarray(eye, float)),
                   look_at_rotation(eye, target, up))

    # ------------------------------------------------------------------ basic quantities
    @property
    def R(self) -> np.ndarray:
        """Camera-to-world rotation (3, 3), OpenCV camera axes."""
        return np.array(self.rotation)

    @property
    def t(self) -> np.ndarray:
        """Optical centre in the world frame (3,), metres."""
        return np.array(self.position)

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix (3, 3) in pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def view_matrix(self) -> tuple[float, ...]:
        """PyBullet view matrix: world-to-OpenGL-eye transform, 16 floats COLUMN-MAJOR."""
        R_gl = self.R @ np.diag([1.0, -1.0, -1.0])  # OpenGL eye axes: x right, y up, z backward
        V = np.eye(4)
        V[:3, :3] = R_gl.T
        V[:3, 3] = -R_gl.T @ self.t
        return tuple(V.flatten(order="F"))

    def projection_matrix(self) -> tuple[float, ...]:
        """PyBullet (OpenGL) projection matrix from the intrinsics, 16 floats COLUMN-MAJOR.

        Matched to ER_TINY_RENDERER's sampling, measured on this stack: it shades image column ``k``
        at NDC ``x = 2k/W - 1`` and row ``r`` (row 0 at the top) at NDC ``y = 1 - 2(r+1)/H``, so this
        matrix puts the centre of pixel ``[r, k]`` exactly at ``(u, v) = (k, r)`` of the pinhole model."""
        W, H, n, f = self.width, self.height, self.near, self.far
        P = np.zeros((4, 4))
        P[0, 0] = 2.0 * self.fx / W
        P[0, 2] = 1.0 - 2.0 * self.cx / W
        P[1, 1] = 2.0 * self.fy / H
        P[1, 2] = 2.0 * (self.cy + 1.0) / H - 1.0
        P[2, 2] = -(f + n) / (f - n)
        P[2, 3] = -2.0 * f * n / (f - n)
        P[3, 2] = -1.0
        return tuple(P.flatten(order="F"))

    # ------------------------------------------------------------------ geometry
    def world_to_camera(self, points) -> np.ndarray:
        """World points (..., 3) in the camera frame (..., 3), metres."""
        p = np.asarray(points, dtype=float)
        return (p - self.t) @ self.R

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (..., 2) as (u, v) and camera-frame depth Z (...) of world points (..., 3)."""
        pc = self.world_to_camera(points)
        Z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * pc[..., 0] / Z + self.cx
            v = self.fy * pc[..., 1] / Z + self.cy
        return np.stack([u, v], axis=-1), Z

    def rays(self, u, v) -> np.ndarray:
        """World directions (..., 3) of the rays through pixels (u, v), scaled so the camera-frame
        z component is 1 (so ``position + Z * ray`` is the point at optical depth Z)."""
        u = np.asarray(u, dtype=float)
        v = np.asarray(v, dtype=float)
        d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones(np.broadcast(u, v).shape)], axis=-1)
        return d @ self.R.T

    def pixel_to_table(self, u, v, z_plane=0.0) -> np.ndarray:
        """Back-project pixels (u, v) onto the horizontal plane ``z = z_plane`` (m, broadcastable,
        e.g. one height per pixel). Returns world (x, y) of shape (..., 2). Rays parallel to the
        plane or meeting it behind the camera raise CameraError."""
        d = self.rays(u, v)
        dz = d[..., 2]
        if np.any(np.abs(dz) < 1e-12):
            raise CameraError("a pixel ray is parallel to the back-projection plane")
        lam = (np.asarray(z_plane, dtype=float) - self.t[2]) / dz
        if np.any(lam <= 0):
            raise CameraError("the back-projection plane lies behind the camera for some pixels")
        p = self.t[:2] + lam[..., None] * d[..., :2]
        return p

    def depth_to_metric(self, depth_buffer) -> np.ndarray:
        """Camera-frame depth Z (m, along the optical axis) from PyBullet's nonlinear depth buffer
        values in [0, 1]: ``Z = far near / (far - (far - near) d)``."""
        d = np.asarray(depth_buffer, dtype=float)
        return self.far * self.near / (self.far - (self.far - self.near) * d)

    def backproject(self, depth_m) -> np.ndarray:
        """World points (H, W, 3) of a metric depth image (H, W) (camera-frame Z in metres)."""
        depth_m = np.asarray(depth_m, dtype=float)
        if depth_m.shape != (self.height, self.width):
            raise CameraError(f"depth image has shape {depth_m.shape}, expected {(self.height, self.width)}")
        v, u = np.mgrid[0:self.height, 0:self.width]
        return self.t + depth_m[..., None] * self.rays(u, v)

    def height_map(self, depth_m, z_ref: float = 0.0) -> np.ndarray:
        """World height above ``z_ref`` (m) of every pixel of a metric depth image (H, W)."""
        depth_m = np.asarray(depth_m, dtype=float)
        if depth_m.shape != (self.height, self.width):
            raise CameraError(f"depth image has shape {depth_m.shape}, expected {(self.height, self.width)}")
        u = np.arange(self.width, dtype=float)[None, :]
        v = np.arange(self.height, dtype=float)[:, None]
        # world z of the ray direction (camera z normalised to 1) is linear in u, v: avoid the full (H, W, 3)
        R = self.R
        dz = R[2, 0] * (u - self.cx) / self.fx + R[2, 1] * (v - self.cy) / self.fy + R[2, 2]
        return self.t[2] + depth_m * dz - z_ref

    def pixel_footprint(self, z_plane: float = 0.0) -> float:
        """Approximate size (m) of one pixel on the plane ``z = z_plane`` at the image centre."""
        d = self.rays(self.cx, self.cy)
        Z = (z_plane - self.t[2]) / d[2]
        return float(abs(Z) / np.sqrt(self.fx * self.fy))

    # ------------------------------------------------------------------ calibration error
    def perturbed(self, rng: np.random.Generator, position_sigma: float = 0.0, rotation_sigma: float = 0.0,
                  focal_sigma: float = 0.0, principal_sigma: float = 0.0) -> CameraCalibration:
        """A calibration with seeded Gaussian errors: position (m, per axis), rotation (rad, a random
        rotation vector with this per-axis sigma, applied in the camera frame), focal length
        (relative, e.g. 0.002 = 0.2 %) and principal point (pixels, per axis). Use it to back-project
        frames rendered with the true calibration."""
        if not isinstance(rng, np.random.Generator):
            raise CameraError("perturbed() needs a numpy.random.Generator")
        dt = rng.normal(0.0, position_sigma, 3) if position_sigma > 0 else np.zeros(3)
        w = rng.normal(0.0, rotation_sigma, 3) if rotation_sigma > 0 else np.zeros(3)
        df = rng.normal(0.0, focal_sigma, 2) if focal_sigma > 0 else np.zeros(2)
        dc = rng.normal(0.0, principal_sigma, 2) if principal_sigma > 0 else np.zeros(2)
        return replace(self, fx=self.fx * (1 + df[0]), fy=self.fy * (1 + df[1]),
                       cx=self.cx + dc[0], cy=self.cy + dc[1],
                       position=tuple(self.t + dt), rotation=tuple(map(tuple, self.R @ _rotvec(w))))


def _rotvec(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    th = float(np.linalg.norm(w))
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def default_overhead_camera(table_z: float = 0.0, center=(0.0, 0.0), distance: float = 0.7,
                            width: int = 640, height: int = 480, fx: float = 1000.0) -> CameraCalibration:
    """Camera ``distance`` m above the table point ``center`` looking straight down.

    Image u runs along world +x and image v along world -y, so the image shows the table as seen
    from above with x to the right and y up. With the defaults (0.7 m, fx = fy = 1000 px) the view
    covers about 0.45 m x 0.34 m of the table at 0.7 mm per pixel."""
    c = np.asarray(center, dtype=float)
    if c.shape != (2,):
        raise CameraError(f"center must be (x, y), got {center!r}")
    if not distance > 0:
        raise CameraError(f"distance must be positive, got {distance}")
    R = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # columns: u->+x, v->-y, axis->-z
    return CameraCalibration(width, height, fx, fx, (width - 1) / 2.0, (height - 1) / 2.0,
                             near=max(0.05, 0.2 * distance), far=distance + 1.0,
                             position=(c[0], c[1], table_z + distance), rotation=R)


@dataclass(frozen=True)
class CameraNoise:
    """Seeded sensor noise applied to the metric depth image.

    depth_sigma: std of independent Gaussian noise per pixel (m). depth_quantum: quantisation step
    of the reported depth (m, 0 = none). Applied in that order."""

    depth_sigma: float = 5e-4
    depth_quantum: float = 0.0

    def __post_init__(self) -> None:
        if not (self.depth_sigma >= 0 and np.isfinite(self.depth_sigma)):
            raise CameraError(f"depth_sigma must be >= 0, got {self.depth_sigma}")
        if not (self.depth_quantum >= 0 and np.isfinite(self.depth_quantum)):
            raise CameraError(f"depth_quantum must be >= 0, got {self.depth_quantum}")

    def apply(self, depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = depth_m
        if self.depth_sigma > 0:
            out = out + rng.normal(0.0, self.depth_sigma, size=out.shape)
        if self.depth_quantum > 0:
            out = np.round(out / self.depth_quantum) * self.depth_quantum
        return out


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera image. rgb (H, W, 3) uint8; depth_m (H, W) float64 camera-frame Z in metres
    (far plane where nothing was hit); seg (H, W) int32 PyBullet body unique id per pixel, -1 for
    background (ground truth: for tests only, never for perception); render_s: wall seconds."""

    rgb: np.ndarray
    depth_m: np.ndarray
    seg: np.ndarray
    render_s: float = 0.0
