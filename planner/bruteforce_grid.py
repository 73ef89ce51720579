"""The grid of the brute-force reference and its error model (see :mod:`planner.bruteforce`): the 4-D grid
spec (x, y, theta over one symmetry period, sigma layers; m, m, rad, m in the object frame) with its
default sizing, the gripper kinematics that sizing and the error bound rest on (finger distances from the
palm centre, opening rates, the reach, the symmetry check), and the grid error as a function of sigma.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .bruteforce_geometry import Turning, dense_polygon, diameter

__all__ = ["GridSpec", "gripper_rates", "check_symmetry", "error_function"]


# ---------------------------------------------------------------------------------------------- grid spec
@dataclass(frozen=True)
class GridSpec:
    """The 4-D grid of the sweep. Cell centres (object frame):

    * ``x = x_min + a * xy_step`` (a < nx), ``y = y_min + b * xy_step`` (b < ny)  [m]
    * ``theta = theta_min + i * theta_step`` with ``theta_step = theta_period / theta_steps``  [rad]; i runs
      over ``theta_steps`` values (the whole period, periodic) or, for a window, over ``theta_count`` values
      (not periodic: the window's end faces count as box boundary)
    * ``sigma = sigma_min + j * sigma_step`` (j < sigma_layers)  [m]

    ``raster_factor``: inside-test raster pixels per xy step (raster pixel = xy_step / raster_factor).
    """

    x_min: float
    y_min: float
    nx: int
    ny: int
    xy_step: float
    theta_period: float
    theta_steps: int
    sigma_min: float
    sigma_step: float
    sigma_layers: int
    raster_factor: int = 16
    theta_min: float = 0.0
    theta_count: int | None = None

    def __post_init__(self) -> None:
        for name in ("xy_step", "theta_period", "sigma_min", "sigma_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"GridSpec.{name} must be a positive number, got {v!r}")
        for name, lo in (("nx", 3), ("ny", 3), ("theta_steps", 3), ("sigma_layers", 2), ("raster_factor", 1)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= lo):
                raise ValueError(f"GridSpec.{name} must be an integer >= {lo}, got {v!r}")
        if self.theta_period > 2 * math.pi + 1e-9:
            raise ValueError(f"GridSpec.theta_period must be at most 2 pi, got {self.theta_period!r}")
        if self.theta_count is not None:
            if not (isinstance(self.theta_count, (int, np.integer)) and 3 <= self.theta_count < self.theta_steps):
                raise ValueError(f"GridSpec.theta_count must be an integer in [3, theta_steps), "
                                 f"got {self.theta_count!r}")
        elif self.theta_min != 0.0:
            raise ValueError("a periodic GridSpec (theta_count None) must start at theta_min = 0")

    @property
    def periodic(self) -> bool:
        """True when theta covers the whole symmetry period with a glued seam."""
        return self.theta_count is None

    @property
    def n_theta(self) -> int:
        return self.theta_steps if self.theta_count is None else int(self.theta_count)

    @property
    def theta_step(self) -> float:
        return self.theta_period / self.theta_steps

    @property
    def sigma_top(self) -> float:
        return self.sigma_min + (self.sigma_layers - 1) * self.sigma_step

    @property
    def xs(self) -> np.ndarray:
        return self.x_min + self.xy_step * np.arange(self.nx)

    @property
    def ys(self) -> np.ndarray:
        return self.y_min + self.xy_step * np.arange(self.ny)

    @property
    def thetas(self) -> np.ndarray:
        return self.theta_min + self.theta_step * np.arange(self.n_theta)

    @property
    def sigmas(self) -> np.ndarray:
        return self.sigma_min + self.sigma_step * np.arange(self.sigma_layers)

    @property
    def n_cells(self) -> int:
        return self.nx * self.ny * self.n_theta * self.sigma_layers

    def refined(self, factor: int = 2) -> GridSpec:
        """The same box and sigma range with every step divided by ``factor`` (periodic grids only)."""
        f = int(factor)
        if f < 1 or f != factor:
            raise ValueError(f"refinement factor must be a positive integer, got {factor!r}")
        if not self.periodic:
            raise ValueError("only a periodic GridSpec can be refined as a whole")
        return GridSpec(
            x_min=self.x_min, y_min=self.y_min, nx=(self.nx - 1) * f + 1, ny=(self.ny - 1) * f + 1,
            xy_step=self.xy_step / f, theta_period=self.theta_period, theta_steps=self.theta_steps * f,
            sigma_min=self.sigma_min, sigma_step=self.sigma_step / f,
            sigma_layers=(self.sigma_layers - 1) * f + 1, raster_factor=self.raster_factor)

    @classmethod
    def auto(cls, contour, gripper, xy_step: float | None = None, theta_steps: int | None = None,
             sigma_step: float | None = None, sigma_top: float | None = None, *,
             margin: float | None = None, sigma_bottom: float | None = None,
             raster_factor: int = 16) -> GridSpec:
        """A grid for ``contour`` and ``gripper`` (lengths in m). Defaults, with L the larger side of the
        contour's bounding box (about 0.1 m for the test shapes):

        * ``xy_step = L / 64``; ``sigma_step = L / 64`` (sub-step interpolation resolves sigma within a step).
        * ``theta_steps``: one rotation step moves the farthest finger from the palm centre by at most one xy
          step anywhere a cage can live (its distance at ``min(sigma_top, default_sigma_top)``, at least L/2).
        * ``sigma_top``: :meth:`default_sigma_top` (the physical caging bound plus a few steps, at most
          ``gripper.sigma_max``); ``sigma_bottom = 0.1 L``: a gripper that small cannot surround any part of
          the ~10 cm test shapes, so that layer is all "outside".
        * ``margin = 0.15 L`` around the bounding box. A cage needs the object between the fingers, which keeps
          the palm centre near the object; a cage that nevertheless reaches the box edge is flagged
          (:attr:`CageEvent.boundary_death`) and logged.
        """
        pts = dense_polygon(contour)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        L = float(max(hi - lo))
        if not L > 0:
            raise ValueError("contour is degenerate: zero extent")
        xy_step = L / 64 if xy_step is None else float(xy_step)
        sigma_step = L / 64 if sigma_step is None else float(sigma_step)
        if not (xy_step > 0 and sigma_step > 0):
            raise ValueError(f"steps must be positive, got xy_step={xy_step!r}, sigma_step={sigma_step!r}")
        period = float(gripper.symmetry_period)
        if sigma_top is None:
            sigma_top = cls.default_sigma_top(contour, gripper, xy_step, sigma_step, pts=pts)
        sigma_top = float(sigma_top)
        if sigma_top > gripper.sigma_max * (1 + 1e-9):
            raise ValueError(f"sigma_top {sigma_top!r} exceeds the gripper's sigma_max {gripper.sigma_max!r}")
        sigma_bottom = 0.1 * L if sigma_bottom is None else float(sigma_bottom)
        if theta_steps is None:
            # one rotation step moves the farthest finger by at most one xy step wherever a cage can live (the
            # finger distance grows with sigma: at a wide opening it is far more than L/2). Above the physical
            # caging bound nothing is caged, so an explicit sigma_top beyond it does not refine theta further
            # (the error model still uses the finger distance at each opening there).
            cage_top = min(sigma_top, cls.default_sigma_top(contour, gripper, xy_step, sigma_step, pts=pts),
                           _reach_top(gripper, diameter(pts), sigma_bottom, sigma_top, xy_step, sigma_step))
            R = max(L / 2, _finger_radius(gripper, np.linspace(min(sigma_bottom, cage_top), cage_top, 5)))
            # above the reach only fingers that do not open can be in contact together (the parallel jaw's
            # bar): their distance from the palm is what a theta step must resolve there
            R = max(R, _fixed_finger_radius(gripper, sigma_top))
            theta_steps = max(12, int(math.ceil(period * R / xy_step)))
        theta_steps = int(theta_steps)
        if not 0 < sigma_bottom < sigma_top:
            raise ValueError(f"need 0 < sigma_bottom < sigma_top, got {sigma_bottom!r} and {sigma_top!r}")
        margin = 0.15 * L if margin is None else float(margin)
        if margin < 0:
            raise ValueError(f"margin must be non-negative, got {margin!r}")
        layers = int(math.floor((sigma_top - sigma_bottom) / sigma_step + 1e-9)) + 1
        nx = int(math.ceil((hi[0] - lo[0] + 2 * margin) / xy_step)) + 1
        ny = int(math.ceil((hi[1] - lo[1] + 2 * margin) / xy_step)) + 1
        cx, cy = (lo + hi) / 2
        return cls(x_min=float(cx - (nx - 1) * xy_step / 2), y_min=float(cy - (ny - 1) * xy_step / 2),
                   nx=nx, ny=ny, xy_step=xy_step, theta_period=period, theta_steps=theta_steps,
                   sigma_min=sigma_bottom, sigma_step=sigma_step, sigma_layers=layers,
                   raster_factor=int(raster_factor))


    @staticmethod
    def default_sigma_top(contour, gripper, xy_step: float, sigma_step: float, *, pts=None) -> float:
        """Top of the default sweep (m): ``gripper.caging_bound(D)`` (D the contour's diameter, from the dense
        polygon) plus ``2 err + 2 sigma_step`` (err: the coarse grid error there, so that a cage dying right
        at the bound, e.g. a disc's, is still seen to die), at most ``gripper.sigma_max``. Above the bound every
        pair of fingers that opens is farther apart than the object is wide, so no cage exists there (nothing
        to sweep). Grippers without a finite bound sweep to sigma_max."""
        top = float(gripper.sigma_max)
        bound_fn = getattr(gripper, "caging_bound", None)
        if bound_fn is None:
            return top
        if pts is None:
            pts = dense_polygon(contour)
        bound = float(bound_fn(diameter(pts)))
        if not (math.isfinite(bound) and bound > 0):
            return top
        sg = np.array([bound, min(top, 2 * bound)])
        gain, _, _ = gripper_rates(gripper, sg)
        R = _finger_radius(gripper, sg)
        theta_step = float(gripper.symmetry_period) / max(12, math.ceil(gripper.symmetry_period * R / xy_step))
        err = gain * (xy_step / math.sqrt(2) + R * theta_step / 2) + sigma_step
        return min(top, bound + 2 * err + 2 * sigma_step)


# ---------------------------------------------------------------------------------------------- kinematics
def _reach_top(gripper, D: float, lo: float, hi: float, xy_step: float, sigma_step: float) -> float:
    """The opening (m) above which every finger that moves with sigma is farther than ``D`` (the object's
    diameter) from every other finger, plus a margin of a few steps; ``hi`` when there is none below it.
    Above it a moving finger never touches the object together with another finger, so no grasp or puncture
    involves a moving finger there (a cage of the fixed fingers alone, the parallel jaw's bar around a neck,
    does not care how far the thumb is). Equilateral: D / sqrt 3; two-finger: D; parallel jaw:
    sqrt(D^2 - c^2 / 4). Found on 257 openings (to a sigma step), independently of the gripper's own bound."""
    sg = np.linspace(float(lo), float(hi), 257)
    loc = np.asarray(gripper.fingers(np.zeros((sg.size, 3)), sg)).reshape(sg.size, -1, 2)
    moving = np.max(np.linalg.norm(loc - loc[:1], axis=-1), axis=0) > 1e-12
    if not moving.any() or loc.shape[1] < 2:
        return float(hi)
    d = np.linalg.norm(loc[:, :, None, :] - loc[:, None, :, :], axis=-1)  # (n, K, K)
    K = loc.shape[1]
    pair = moving[:, None] & ~np.eye(K, dtype=bool)
    near = np.any(np.where(pair[None], d, np.inf) <= D, axis=(1, 2))  # some moving finger within D of another
    if not near.any():
        return float(lo)
    j = int(np.nonzero(near)[0][-1])
    if j >= sg.size - 1:
        return float(hi)
    return min(float(hi), float(sg[j + 1]) + 2 * xy_step + 3 * sigma_step)


def _fixed_finger_radius(gripper, sigma: float) -> float:
    """Largest distance (m) from the palm centre of a finger that does not move with sigma (0 if none)."""
    a = np.asarray(gripper.fingers(np.zeros(3), 0.5 * float(sigma)))
    b = np.asarray(gripper.fingers(np.zeros(3), float(sigma)))
    fixed = np.linalg.norm(a - b, axis=-1) <= 1e-12
    return float(np.max(np.linalg.norm(b[fixed], axis=-1))) if fixed.any() else 0.0


def _finger_radius(gripper, sigmas) -> float:
    """Largest finger distance (m) from the palm centre over the openings ``sigmas``."""
    return float(max(np.max(np.linalg.norm(np.asarray(gripper.fingers(np.zeros(3), float(sg))), axis=-1))
                     for sg in np.atleast_1d(sigmas)))


def check_symmetry(gripper, period: float, sigmas) -> None:
    """Raise if rotating by ``period`` does not map the finger set onto itself."""
    for sg in sigmas:
        f0 = np.asarray(gripper.fingers(np.zeros(3), sg))
        f1 = np.asarray(gripper.fingers(np.array([0.0, 0.0, period]), sg))
        d = np.linalg.norm(f0[:, None, :] - f1[None, :, :], axis=-1)
        tol = 1e-9 * max(1.0, float(np.abs(f0).max()))
        if np.max(np.min(d, axis=1)) > tol or np.max(np.min(d, axis=0)) > tol:
            raise ValueError(f"gripper finger set is not invariant under a rotation by its symmetry period "
                             f"{period!r} (sigma={sg!r}): cannot glue the theta seam")


def gripper_rates(gripper, sigmas: np.ndarray):
    """(gain G, radius coefficients (r0, r1) with R(sigma) <= r0 + r1 sigma, fastest opening rate).

    G = 1 / (slowest opening rate of a finger that moves with sigma), doubled when some finger does not move
    with sigma (the parallel jaw's bar): opening cannot undo a fixed finger's displacement; the palm has to
    move back by as much, which displaces the opening fingers by as much again (star, parallel jaw: the grid
    death at a three-finger puncture with both jaw fingers in contact is 1.1 mm late on a 2x death grid whose
    undoubled error is 0.94 mm)."""
    sg = np.linspace(float(sigmas[0]), float(sigmas[-1]), 33)
    loc = np.stack([np.asarray(gripper.fingers(np.zeros(3), s)) for s in sg])  # (n, K, 2)
    rate = np.linalg.norm(np.diff(loc, axis=0), axis=-1) / np.diff(sg)[:, None]
    rmin = np.min(np.where(rate > 1e-9, rate, np.inf))
    gain = float(1.0 / rmin) if np.isfinite(rmin) else 1.0
    if np.any(np.max(rate, axis=0) <= 1e-9) and np.isfinite(rmin):
        gain *= 2.0
    rad = np.max(np.linalg.norm(loc, axis=-1), axis=1)
    r1, r0 = np.polyfit(sg, rad, 1)
    r0 = float(r0 + np.max(rad - (r0 + r1 * sg)))  # upper envelope
    return gain, (r0, float(r1)), float(rate.max())


# ---------------------------------------------------------------------------------------------- error model
def error_function(spec: GridSpec, gain: float, radius, rate_max: float, hr: float, turning: Turning):
    """sigma -> grid error (m), see the docstring of :mod:`planner.bruteforce`.

    Sub-step term. A finger that becomes free between two layers moves by at most ``ell = rate_max *
    sigma_step`` over that step; its signed distance is interpolated linearly, and the error of that is the
    largest deviation ``delta`` of the distance along the finger's path from its chord. Near a smooth arc of
    curvature k (a pass at grazing incidence, the worst) that is the sagitta ``k ell^2 / 8``; past a sharp
    corner of turning alpha it is at most ``(ell / 4)(sin phi1 + sin phi2) <= ell alpha / 4`` (the distance
    is piecewise linear with a kink at the corner, phi1 + phi2 = alpha); both are at most ``ell Theta / 4``
    with Theta the total turning of the outline over an arc of length ell (:class:`Turning`, the arc the
    path's nearest points can cover). The distance is 1-Lipschitz in the finger position, so also ``delta
    <= ell / 2``. Opening along the contact normal turns a distance error into ``gain`` times as much sigma,
    and whatever the geometry the interpolated sigma and the true one both lie inside the step, so the term
    is ``min(sigma_step, gain * min(ell / 2, ell Theta / 4))``. The largest curvature (about 1e8 1/m at an
    offset's pinned corners, i.e. a sagitta of metres) is NOT a bound: the step across a sharp corner bounds
    its own sagitta.
    """
    ell = rate_max * spec.sigma_step
    delta = min(ell / 2, ell * turning(ell) / 4)
    interp = min(spec.sigma_step, gain * delta)

    def err(sigma: float) -> float:
        R = radius[0] + radius[1] * sigma
        move = spec.xy_step / math.sqrt(2) + R * spec.theta_step / 2 + hr / math.sqrt(2)
        return gain * move + interp

    return err
