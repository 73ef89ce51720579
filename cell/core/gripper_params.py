"""Gripper, table and camera-mount parameters (pure data, no URDF library): the arm's joint and link names,
the home configuration, :class:`GripperParams` (planner gripper + physical finger data), :class:`TableParams`,
:class:`CameraMountParams`. The URDF models built from them live in cell.sim.gripper_model."""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from cell.core.schema import ConfigError, apply_rules, choice, number, setting
from planner.grippers import Gripper, gripper_from_dict

#: the arm, relative to ``pybullet_data.getDataPath()``
ARM_URDF = "kuka_iiwa/model.urdf"
#: directory of the arm's meshes relative to a written URDF file (and inside pybullet_data)
ARM_MESH_DIR = "kuka_iiwa/meshes"
FLANGE_LINK = "lbr_iiwa_link_7"
#: distance from the link-7 frame to the flange face along link-7 z (m), from the link_7 mesh
FLANGE_OFFSET = 0.045
ARM_JOINTS = tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
#: the tool centre point and palm links of the robot URDF
TCP_LINK = "tcp"
PALM_LINK = "palm"
#: a comfortable elbow-up configuration with the tool pointing straight down, tcp at about
#: (0.55, 0, 0.30) m, yaw 0 (see tests/cell/test_motion.py)
HOME_Q = (0.0, 0.5077, 0.0, -1.5897, 0.0, 1.0442, 0.0)

_KINDS = ("equilateral", "parallel-jaw", "two-finger")



# --------------------------------------------------------------------------------------- gripper
@dataclass(frozen=True)
class FingerSpec:
    """Where finger ``index`` (0-based) sits in the palm frame (x, y): ``origin + q * axis`` with joint
    value ``q = gain * sigma``; ``axis`` is None (and gain 0) for a finger fixed at ``origin``."""

    index: int
    origin: tuple[float, float]
    axis: tuple[float, float] | None
    gain: float

    @property
    def moving(self) -> bool:
        return self.axis is not None

    @property
    def link(self) -> str:
        return f"finger_{self.index + 1}"

    @property
    def joint(self) -> str:
        return f"finger_{self.index + 1}_joint"


@dataclass(frozen=True)
class GripperParams:
    """A one-parameter gripper of vertical cylindrical fingers below a palm (SI units).

    kind, sigma_max, c: the planner gripper (docs/formats.md); c only for ``parallel-jaw``.
    sigma_min: lower stroke limit; None gives the smallest opening at which no two fingers are
        closer than ``finger_gap`` (surface to surface). sigma_min = sigma_max is rejected.
    finger_radius, finger_length: finger cylinder (m).
    finger_mass: moving mass of each finger slide (kg): finger plus its share of the slide and drive.
        It sets how many solver iterations PyBullet needs to stall all geared fingers when one is
        blocked (about 2 force dt / (finger_mass speed)); the default 0.5 kg stalls them within 0.1 mm
        at 20 N, 1 cm/s, dt 1/240 s and 50 iterations (a 20 g finger needs ~800 iterations).
    palm_thickness (m), palm_mass (kg), palm_margin: palm overhang beyond the fingers' outer reach (m).
    finger_effort (N), finger_velocity (m/s), finger_damping (N s/m): URDF joint limits/dynamics of
        the finger slides (the drive force actually used is set at run time, see cell.robot).
    """

    kind: str = setting("equilateral", choice(*_KINDS))
    sigma_max: float = setting(0.12, number(gt=0.0, unit="m"))
    c: float | None = setting(None, number(gt=0.0, unit="m", optional=True))
    sigma_min: float | None = setting(None, number(unit="m", optional=True))
    finger_radius: float = setting(0.005, number(gt=0.0, unit="m"))
    finger_length: float = setting(0.08, number(gt=0.0, unit="m"))
    finger_mass: float = setting(0.5, number(gt=0.0, unit="kg"))
    finger_gap: float = setting(0.001, number(0.0, unit="m"))
    palm_thickness: float = setting(0.02, number(gt=0.0, unit="m"))
    palm_mass: float = setting(0.4, number(gt=0.0, unit="kg"))
    palm_margin: float = setting(0.005, number(0.0, unit="m"))
    finger_effort: float = setting(100.0, number(gt=0.0, unit="N"))
    finger_velocity: float = setting(0.5, number(gt=0.0, unit="m/s"))
    finger_damping: float = setting(0.0, number(0.0, unit="N s/m"))

    def __post_init__(self):
        apply_rules(self)
        if self.kind == "parallel-jaw":
            if self.c is None:
                raise ConfigError("c (m) is required for the parallel-jaw gripper (finger spacing)", "c")
            if self.c < 2 * self.finger_radius + self.finger_gap:
                raise ConfigError(f"c (m) = {self.c} is too small for fingers of radius {self.finger_radius} m "
                                  f"(need c >= {2 * self.finger_radius + self.finger_gap} m)", "c")
        elif self.c is not None:
            raise ConfigError(f"c applies only to the parallel-jaw gripper, not {self.kind!r}", "c")
        lo = self.min_opening()
        if self.sigma_min is not None and self.sigma_min < lo - 1e-12:
            raise ConfigError(f"sigma_min (m) = {self.sigma_min} lets the fingers overlap (smallest "
                              f"collision-free opening {lo:.6g} m)", "sigma_min")
        if self.sigma_lower >= self.sigma_max:
            raise ConfigError(f"sigma_max (m) = {self.sigma_max} must exceed the lower stroke limit "
                              f"{self.sigma_lower:.6g} m", "sigma_max")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_planner(cls, gripper: Gripper | Mapping[str, Any], **kwargs) -> GripperParams:
        """From a planner gripper or its gripper-file dict (docs/formats.md: ``{"type": ..., "sigma_max": ..., "c": ...}``);
        keyword arguments set the physical fields (finger_radius, ...)."""
        g = gripper_from_dict(gripper) if isinstance(gripper, Mapping) else gripper
        if not isinstance(g, Gripper):
            raise ValueError(f"expected a planner Gripper or gripper dict, got {type(gripper).__name__}")
        d = g.to_dict()
        if d["type"] not in _KINDS:
            raise ValueError(f"no URDF model for planner gripper type {d['type']!r}")
        return cls(kind=d["type"], sigma_max=d["sigma_max"], c=d.get("c"), **kwargs)

    def planner_gripper(self) -> Gripper:
        """The matching planner gripper (same layout, same sigma)."""
        d: dict[str, Any] = {"type": self.kind, "sigma_max": self.sigma_max}
        if self.c is not None:
            d["c"] = self.c
        return gripper_from_dict(d)

    # ------------------------------------------------------------------ derived geometry
    @property
    def name(self) -> str:
        return self.kind.replace("-", "_")

    def min_opening(self) -> float:
        """Smallest sigma at which every finger pair keeps ``finger_gap`` between surfaces (m)."""
        need = 2 * self.finger_radius + self.finger_gap
        if self.kind == "equilateral":
            return need / math.sqrt(3.0)
        if self.kind == "two-finger":
            return need
        return math.sqrt(max(need * need - self.c * self.c / 4, 0.0))

    @property
    def sigma_lower(self) -> float:
        """Lower stroke limit actually used (m)."""
        return float(self.sigma_min) if self.sigma_min is not None else self.min_opening()

    def fingers(self) -> tuple[FingerSpec, ...]:
        """Finger slides derived from the planner's ``local_fingers`` (affine in sigma, checked)."""
        g = self.planner_gripper()
        s0, s1 = self.sigma_lower, self.sigma_max
        a = g.local_fingers(0.0)
        b = g.local_fingers(1.0) - a
        mid = g.local_fingers(0.5 * (s0 + s1))
        if not np.allclose(mid, a + 0.5 * (s0 + s1) * b, atol=1e-12):
            raise ValueError(f"planner gripper {self.kind!r} is not affine in sigma: no prismatic model")
        out = []
        for k in range(g.n_fingers):
            # rounded so that equal gains give exact mimic multipliers (1.0, not 0.9999999999999999)
            gain = round(float(np.linalg.norm(b[k])), 12)
            if gain == 0.0:
                out.append(FingerSpec(k, (float(a[k, 0]), float(a[k, 1])), None, 0.0))
            else:
                u = b[k] / np.linalg.norm(b[k])
                out.append(FingerSpec(k, (float(a[k, 0]), float(a[k, 1])), (float(u[0]), float(u[1])), gain))
        return tuple(out)

    def driver(self) -> FingerSpec:
        """The actuated finger: the first one that moves with sigma."""
        return next(f for f in self.fingers() if f.moving)

    def palm_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre xy, size xyz) of the box palm of the parallel-jaw and two-finger grippers (m): the
        fingers' reach over the stroke plus radius and margin."""
        r, m = self.finger_radius, self.palm_margin
        pts = np.concatenate([self.planner_gripper().local_fingers(s) for s in (self.sigma_lower, self.sigma_max)])
        lo, hi = pts.min(0) - r - m, pts.max(0) + r + m
        return 0.5 * (lo + hi), np.array([hi[0] - lo[0], hi[1] - lo[1], self.palm_thickness])

    def palm_radius(self) -> float:
        """Radius of the disc palm of the equilateral gripper (m)."""
        return self.sigma_max + self.finger_radius + self.palm_margin



@dataclass(frozen=True)
class TableParams:
    """A static box table; its link frame is the centre of the top face (load at z = 0 for a top at z = 0).
    size_x, size_y, thickness in m."""

    size_x: float = setting(0.6, number(gt=0.0, unit="m"))
    size_y: float = setting(0.9, number(gt=0.0, unit="m"))
    thickness: float = setting(0.05, number(gt=0.0, unit="m"))

    def __post_init__(self):
        apply_rules(self)



@dataclass(frozen=True)
class CameraMountParams:
    """A static post with a horizontal bar. Frame: origin at the post's foot, z up, the bar along +x.
    ``camera_link`` sits under the bar tip at (bar_length, 0, height - bar_section), axes parallel to the
    mount frame. Lengths in m."""

    height: float = setting(1.0, number(gt=0.0, unit="m"))
    bar_length: float = setting(0.4, number(gt=0.0, unit="m"))
    post_section: float = setting(0.04, number(gt=0.0, unit="m"))
    bar_section: float = setting(0.03, number(gt=0.0, unit="m"))

    def __post_init__(self):
        apply_rules(self)
        if self.bar_section >= self.height:
            raise ConfigError("bar_section (m) must be smaller than the mount's height", "bar_section")


