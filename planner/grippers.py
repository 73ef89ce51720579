"""One-parameter grippers: finger positions from the pose (x, y, theta) and the opening sigma.

A gripper pose is ``(x, y, theta)`` in the object frame (metres, radians) plus the opening
``sigma > 0`` (metres). Fingers are numbered 1..3 in files and reports and 0..2 in code.
Finger layouts (docs/formats.md, "Gripper file"):

* ``equilateral``: f_k = p + sigma (cos(theta + 2 pi (k-1)/3), sin(...)); sigma is the circumradius.
* ``parallel-jaw``: f_1 = p + R(-c/2, 0), f_2 = p + R(c/2, 0), thumb f_3 = p + R(0, sigma).
* ``two-finger``: f_1 = p - R(sigma/2, 0), f_2 = p + R(sigma/2, 0).

A new one-parameter gripper is one subclass of :class:`Gripper` that implements
:meth:`Gripper.local_fingers` (finger positions in the gripper frame as a function of sigma) and
declares which finger pairs have a distance strictly increasing in sigma; everything else
(inverse maps, the third finger from two, Jacobians) has a generic default. The planner only talks
to this interface and never switches on the gripper type.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = [
    "Gripper",
    "GripperError",
    "EquilateralGripper",
    "ParallelJawGripper",
    "TwoFingerGripper",
    "ScaledTriangleGripper",
    "gripper_from_dict",
    "rotation",
]


class GripperError(ValueError):
    """A gripper description that is invalid (unknown type, missing or bad fields)."""


def rotation(theta) -> np.ndarray:
    """Rotation matrices R(theta), shape ``theta.shape + (2, 2)``."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    R = np.empty(theta.shape + (2, 2))
    R[..., 0, 0] = c
    R[..., 0, 1] = -s
    R[..., 1, 0] = s
    R[..., 1, 1] = c
    return R


def _rotate(theta, v) -> np.ndarray:
    """R(theta) v for angles (...) and vectors (..., k, 2) broadcast together: (..., k, 2).

    The arithmetic of ``np.einsum("...ab,...kb->...ka", rotation(theta), v)``, bit for bit (einsum sums
    from +0: ``(R_a0 v_0 + R_a1 v_1) + 0.0`` gives the same floats, signed zeros included), without its
    per-call cost."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    vx, vy = v[..., 0], v[..., 1]
    x = c * vx - s * vy
    out = np.empty(x.shape + (2,))
    out[..., 0] = x + 0.0
    out[..., 1] = (s * vx + c * vy) + 0.0
    return out


def _perp(v: np.ndarray) -> np.ndarray:
    """v turned by +90 degrees."""
    out = np.empty(v.shape)
    out[..., 0] = -v[..., 1]
    out[..., 1] = v[..., 0]
    return out


class Gripper(ABC):
    """A one-parameter gripper with ``n_fingers`` point fingers (see module docstring)."""

    type_name: str = "abstract"
    n_fingers: int = 3

    def __init__(self, sigma_max: float):
        if not (isinstance(sigma_max, (int, float)) and math.isfinite(sigma_max) and sigma_max > 0):
            raise GripperError(f"sigma_max must be a positive number of metres, got {sigma_max!r}")
        self.sigma_max = float(sigma_max)

    # ----------------------------------------------------------------- geometry to implement
    @abstractmethod
    def local_fingers(self, sigma) -> np.ndarray:
        """Finger positions in the gripper frame, shape ``sigma.shape + (n_fingers, 2)`` (m)."""

    @property
    @abstractmethod
    def contact_pairs(self) -> tuple[tuple[int, int], ...]:
        """Finger pairs (0-based) whose distance is strictly increasing in sigma: the contact
        C-spaces X_ij the planner searches."""

    def local_fingers_dsigma(self, sigma) -> np.ndarray:
        """d(local finger position)/d sigma, same shape as :meth:`local_fingers` (central differences
        by default; subclasses give it in closed form)."""
        sigma = np.asarray(sigma, dtype=float)
        h = 1e-6 * max(self.sigma_max, 1e-3)
        return (self.local_fingers(sigma + h) - self.local_fingers(sigma - h)) / (2 * h)

    @property
    def symmetry_period(self) -> float:
        """Smallest theta shift that maps the set of finger positions onto itself for every sigma
        (2 pi / 3 for the equilateral gripper, pi for the two-finger gripper, 2 pi otherwise)."""
        return 2 * math.pi

    def symmetry_permutation(self) -> tuple[int, ...]:
        """``perm`` with: finger k at (theta + symmetry_period) is finger perm[k] at theta."""
        return tuple(range(self.n_fingers))

    @property
    def fixed_pair(self) -> tuple[int, int, float] | None:
        """(i, j, c) when fingers i and j stay a constant distance c apart (parallel jaw), else None."""
        return None

    def linear_third_finger(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray] | None:
        """2x2 matrices (A, B) with f_k = A f_i + B f_j when the third finger is a linear function of
        the pair (similar-triangle grippers); None otherwise."""
        return None

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.type_name, "sigma_max": self.sigma_max}

    # ----------------------------------------------------------------- generic machinery
    def third_index(self, i: int, j: int) -> int | None:
        rest = [k for k in range(self.n_fingers) if k not in (i, j)]
        return rest[0] if rest else None

    def fingers(self, pose, sigma) -> np.ndarray:
        """World (object-frame) finger positions for poses (..., 3) and openings (...): (..., n, 2)."""
        pose = np.asarray(pose, dtype=float)
        sigma = np.asarray(sigma, dtype=float)
        L = self.local_fingers(sigma)
        return pose[..., None, :2] + _rotate(pose[..., 2], L)

    def finger_jacobian(self, pose, sigma) -> np.ndarray:
        """d f_k / d(x, y, theta, sigma), shape (..., n, 2, 4)."""
        pose = np.asarray(pose, dtype=float)
        sigma = np.asarray(sigma, dtype=float)
        theta = pose[..., 2]
        L = self.local_fingers(sigma)
        Ls = self.local_fingers_dsigma(sigma)
        rel = _rotate(theta, L)
        J = np.zeros(rel.shape + (4,))
        J[..., 0, 0] = 1.0
        J[..., 1, 1] = 1.0
        J[..., 0, 2] = -rel[..., 1]    # d f / d theta = rel turned by +90 degrees
        J[..., 1, 2] = rel[..., 0]
        J[..., :, 3] = _rotate(theta, Ls)
        return J

    def pair_distance(self, i: int, j: int, sigma) -> np.ndarray:
        """|f_i - f_j| as a function of sigma (m)."""
        L = self.local_fingers(np.asarray(sigma, dtype=float))
        return np.linalg.norm(L[..., i, :] - L[..., j, :], axis=-1)

    def pair_sigma(self, i: int, j: int, d) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Opening from a pair distance d (m): (sigma, dsigma/dd, d2sigma/dd2, valid).

        ``valid`` is False where no opening sigma in (0, inf) gives that distance (contact-space points
        that correspond to no gripper configuration). Default: bisection on the monotone distance."""
        d = np.asarray(d, dtype=float)
        lo = np.full(d.shape, 1e-12)
        d_lo = self.pair_distance(i, j, lo)
        hi = np.full(d.shape, max(self.sigma_max, 1e-3))
        # grow the bracket (distance increases with sigma)
        for _ in range(60):
            need = self.pair_distance(i, j, hi) < d
            if not np.any(need):
                break
            hi = np.where(need, hi * 2, hi)
        valid = d > d_lo
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            below = self.pair_distance(i, j, mid) < d
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        sig = 0.5 * (lo + hi)
        h = 1e-6 * max(self.sigma_max, 1e-3)
        dd1 = (self.pair_distance(i, j, sig + h) - self.pair_distance(i, j, sig - h)) / (2 * h)
        h2 = 1e-3 * max(self.sigma_max, 1e-3)
        dd2 = (self.pair_distance(i, j, sig + h2) - 2 * self.pair_distance(i, j, sig)
               + self.pair_distance(i, j, sig - h2)) / (h2 * h2)
        ds = 1.0 / dd1
        d2s = -dd2 * ds ** 3
        return sig, ds, d2s, valid

    def pose_from_pair(self, i: int, j: int, fi, fj) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unique configuration with finger i at fi and finger j at fj (arrays (..., 2)):
        returns (pose (..., 3), sigma (...), valid (...))."""
        fi = np.asarray(fi, dtype=float)
        fj = np.asarray(fj, dtype=float)
        v = fj - fi
        vx, vy = v[..., 0], v[..., 1]
        d = np.sqrt(vx * vx + vy * vy)                  # np.linalg.norm(v, axis=-1), the same floats
        sigma, _, _, valid = self.pair_sigma(i, j, d)
        sig_eval = np.where(valid, sigma, max(self.sigma_max, 1e-3) * 0.5)
        li, lj = self._pair_local(sig_eval, i, j)
        theta = np.arctan2(vy, vx) - np.arctan2(lj[..., 1] - li[..., 1], lj[..., 0] - li[..., 0])
        theta = np.mod(theta, 2 * np.pi)
        # p = f_i - R(theta) l_i (the floats of _rotate: the rotated vector plus +0.0)
        c, s = np.cos(theta), np.sin(theta)
        lx, ly = li[..., 0], li[..., 1]
        pose = np.empty(np.broadcast_shapes(theta.shape, fi.shape[:-1]) + (3,))
        pose[..., 0] = fi[..., 0] - ((c * lx - s * ly) + 0.0)
        pose[..., 1] = fi[..., 1] - ((s * lx + c * ly) + 0.0)
        pose[..., 2] = theta
        return pose, sigma, valid

    def _pair_local(self, sigma: np.ndarray, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Local positions of fingers i and j at openings sigma (...): two (..., 2) arrays, the rows i and j of
        :meth:`local_fingers` (subclasses may compute just those two, with the same floats)."""
        L = self.local_fingers(sigma)
        return L[..., i, :], L[..., j, :]

    def third_finger(self, i: int, j: int, fi, fj) -> tuple[np.ndarray, np.ndarray]:
        """Position of the remaining finger given fingers i, j (arrays (..., 2)): (fk, valid)."""
        k = self.third_index(i, j)
        if k is None:
            raise ValueError("a two-finger gripper has no third finger")
        lin = self.linear_third_finger(i, j)
        if lin is not None:
            A, B = lin
            fi = np.asarray(fi, dtype=float)
            fj = np.asarray(fj, dtype=float)
            fk = fi @ A.T + fj @ B.T
            return fk, np.linalg.norm(fj - fi, axis=-1) > 0
        pose, sigma, valid = self.pose_from_pair(i, j, fi, fj)
        sig_eval = np.where(valid, sigma, max(self.sigma_max, 1e-3) * 0.5)
        return self.fingers(pose, sig_eval)[..., k, :], valid

    def canonical_relabel(self, pose) -> tuple[np.ndarray, dict[int, int]]:
        """The representative of a configuration with theta in [0, symmetry_period) and the finger
        relabelling {old label: new label} that goes with it (identity for asymmetric grippers)."""
        pose = np.array(pose, dtype=float)
        period = self.symmetry_period
        mapping = {k: k for k in range(self.n_fingers)}
        # Python floats: the same IEEE operations as numpy's scalars (float % is numpy's remainder), cheaper
        theta = float(pose[2]) % (2 * math.pi)
        if period < 2 * math.pi - 1e-12:
            shifts = math.floor(theta / period + 1e-12)
            if shifts:
                perm = self.symmetry_permutation()
            for _ in range(shifts):
                # fingers(theta)[k] == fingers(theta - period)[perm[k]]: label k becomes perm[k]
                mapping = {k: perm[v] for k, v in mapping.items()}
            theta = (theta - shifts * period) % period
        pose[2] = theta
        return pose, mapping

    def canonical_relabel_batch(self, poses) -> tuple[np.ndarray, list[dict[int, int]]]:
        """:meth:`canonical_relabel` of m configurations (poses (m, 3)) at once: the same floats (the same
        elementwise operations) and, per row, the same relabelling {old label: new label}."""
        poses = np.array(poses, dtype=float).reshape(-1, 3)
        period = self.symmetry_period
        theta = poses[:, 2] % (2 * np.pi)
        shifts = np.zeros(len(poses), dtype=int)
        if period < 2 * np.pi - 1e-12:
            shifts = np.floor(theta / period + 1e-12).astype(int)
            theta = (theta - shifts * period) % period
        if not np.all(np.isfinite(theta)):     # canonical_relabel raises for these
            rows = [self.canonical_relabel(p) for p in poses]
            return np.array([r[0] for r in rows]).reshape(-1, 3), [r[1] for r in rows]
        poses[:, 2] = theta
        perm = self.symmetry_permutation()
        maps: dict[int, dict[int, int]] = {}
        for sh in set(shifts.tolist()):
            mapping = {k: k for k in range(self.n_fingers)}
            for _ in range(sh):
                mapping = {k: perm[v] for k, v in mapping.items()}
            maps[sh] = mapping
        return poses, [maps[sh] for sh in shifts.tolist()]

    def canonical_pose(self, pose, contacts: Mapping[int, float] | None = None):
        """Map a configuration to the representative with theta in [0, symmetry_period) and relabel
        the contacts {finger: s} accordingly. Returns (pose, contacts)."""
        pose, mapping = self.canonical_relabel(pose)
        if contacts is None:
            return pose, None
        return pose, {mapping[k]: v for k, v in contacts.items()}

    def caging_bound(self, diameter: float) -> float:
        """The opening (m) above which every pair of fingers whose distance grows with sigma is farther apart
        than ``diameter`` (m, the object's): such a pair cannot touch the object together, so at most one
        finger of it touches, and no cage (hence no puncture or escape) exists above this opening.
        Equilateral: D / sqrt(3); two-finger: D. A gripper with a fixed pair (the parallel jaw's two fingers
        c apart) has no such bound when c < D: the two fingers alone, a rigid bar, can be trapped around a
        neck of the object narrower than c under a wider head, whatever the opening; so the bound is inf
        then, and sqrt(D^2 - c^2 / 4) (the thumb out of reach of both fingers) when c >= D."""
        fixed = self.fixed_pair
        if fixed is not None and fixed[2] < diameter:
            return float("inf")
        bound = 0.0
        for i, j in self.contact_pairs:
            sig, _, _, valid = self.pair_sigma(i, j, np.array([float(diameter)]))
            if bool(valid[0]):
                bound = max(bound, float(sig[0]))
        return bound

    @property
    def copies(self) -> int:
        """How many relabelled copies of each physical configuration the C-space holds."""
        return int(round(2 * math.pi / self.symmetry_period))

    def __repr__(self) -> str:  # pragma: no cover - cosmetic
        fields = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items() if k != "type")
        return f"{type(self).__name__}({fields})"


class ScaledTriangleGripper(Gripper):
    """Three fingers at ``p + sigma R(theta) v_k`` for fixed unit-free vectors v_k (a triangle of
    fixed shape scaled by sigma about the palm centre p). The third finger is then a linear function
    of any two, which makes equation (1) a quartic for quadratic B-splines."""

    def __init__(self, sigma_max: float, vertices):
        super().__init__(sigma_max)
        V = np.asarray(vertices, dtype=float)
        if V.shape != (3, 2):
            raise GripperError("a scaled-triangle gripper needs three 2D vertices")
        a, b = V[1] - V[0], V[2] - V[0]
        if abs(a[0] * b[1] - a[1] * b[0]) < 1e-9:
            raise GripperError("the finger triangle is degenerate")
        self.vertices = V

    def local_fingers(self, sigma) -> np.ndarray:
        sigma = np.asarray(sigma, dtype=float)
        return sigma[..., None, None] * self.vertices

    def local_fingers_dsigma(self, sigma) -> np.ndarray:
        sigma = np.asarray(sigma, dtype=float)
        return np.broadcast_to(self.vertices, sigma.shape + (3, 2)).copy()

    @property
    def contact_pairs(self):
        return ((0, 1), (1, 2), (2, 0))

    def pair_sigma(self, i, j, d):
        d = np.asarray(d, dtype=float)
        e = float(np.linalg.norm(self.vertices[j] - self.vertices[i]))
        return d / e, np.full(d.shape, 1.0 / e), np.zeros(d.shape), d > 0

    def _pair_local(self, sigma, i, j):
        sigma = np.asarray(sigma, dtype=float)[..., None]
        return sigma * self.vertices[i], sigma * self.vertices[j]

    def linear_third_finger(self, i, j):
        k = self.third_index(i, j)
        V = self.vertices
        a, b = V[j] - V[i], V[k] - V[i]
        # similarity M with M a = b: complex ratio b / a
        za, zb = complex(*a), complex(*b)
        m = zb / za
        M = np.array([[m.real, -m.imag], [m.imag, m.real]])
        I = np.eye(2)
        return I - M, M  # f_k = f_i + M (f_j - f_i)


class EquilateralGripper(ScaledTriangleGripper):
    """Fingers at the vertices of an equilateral triangle of circumradius sigma (conventions)."""

    type_name = "equilateral"

    def __init__(self, sigma_max: float):
        ang = 2 * np.pi * np.arange(3) / 3
        super().__init__(sigma_max, np.c_[np.cos(ang), np.sin(ang)])

    @property
    def symmetry_period(self) -> float:
        return 2 * math.pi / 3

    def symmetry_permutation(self):
        # at theta + 2pi/3 finger k sits where finger k+1 sat at theta
        return (1, 2, 0)


class ParallelJawGripper(Gripper):
    """Two fingers a fixed distance c apart and a thumb on their perpendicular bisector at
    distance sigma from the palm centre (Section 6 of the paper)."""

    type_name = "parallel-jaw"

    def __init__(self, c: float, sigma_max: float):
        super().__init__(sigma_max)
        if not (isinstance(c, (int, float)) and math.isfinite(c) and c > 0):
            raise GripperError(f"parallel-jaw field 'c' must be a positive number of metres, got {c!r}")
        self.c = float(c)

    def local_fingers(self, sigma):
        sigma = np.asarray(sigma, dtype=float)
        out = np.zeros(sigma.shape + (3, 2))
        out[..., 0, 0] = -self.c / 2
        out[..., 1, 0] = self.c / 2
        out[..., 2, 1] = sigma
        return out

    def local_fingers_dsigma(self, sigma):
        sigma = np.asarray(sigma, dtype=float)
        out = np.zeros(sigma.shape + (3, 2))
        out[..., 2, 1] = 1.0
        return out

    @property
    def contact_pairs(self):
        return ((1, 2), (2, 0))

    @property
    def fixed_pair(self):
        return (0, 1, self.c)

    def pair_sigma(self, i, j, d):
        d = np.asarray(d, dtype=float)
        if {i, j} not in ({1, 2}, {2, 0}):
            raise ValueError("fingers 1 and 2 of the parallel-jaw gripper are a constant distance apart")
        h2 = d * d - self.c * self.c / 4
        valid = h2 > 0
        sig = np.sqrt(np.where(valid, h2, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            ds = np.where(valid, d / np.where(valid, sig, 1.0), np.inf)
            d2s = np.where(valid, -(self.c * self.c / 4) / np.where(valid, sig, 1.0) ** 3, np.nan)
        return sig, ds, d2s, valid

    def to_dict(self):
        return {"type": self.type_name, "c": self.c, "sigma_max": self.sigma_max}


class TwoFingerGripper(Gripper):
    """Two fingers sigma apart, centred on p (the Rimon-Blake gripper)."""

    type_name = "two-finger"
    n_fingers = 2

    def local_fingers(self, sigma):
        sigma = np.asarray(sigma, dtype=float)
        out = np.zeros(sigma.shape + (2, 2))
        out[..., 0, 0] = -sigma / 2
        out[..., 1, 0] = sigma / 2
        return out

    def local_fingers_dsigma(self, sigma):
        sigma = np.asarray(sigma, dtype=float)
        out = np.zeros(sigma.shape + (2, 2))
        out[..., 0, 0] = -0.5
        out[..., 1, 0] = 0.5
        return out

    @property
    def contact_pairs(self):
        return ((0, 1),)

    @property
    def symmetry_period(self) -> float:
        return math.pi

    def symmetry_permutation(self):
        return (1, 0)

    def pair_sigma(self, i, j, d):
        d = np.asarray(d, dtype=float)
        return d, np.ones(d.shape), np.zeros(d.shape), d > 0

    def _pair_local(self, sigma, i, j):
        sigma = np.asarray(sigma, dtype=float)
        half = -sigma / 2, sigma / 2            # local_fingers' x of fingers 0 and 1 (y = 0)
        zero = np.zeros(sigma.shape)
        return np.stack([half[i], zero], axis=-1), np.stack([half[j], zero], axis=-1)


_TYPES = {
    "equilateral": (EquilateralGripper, ("sigma_max",)),
    "parallel-jaw": (ParallelJawGripper, ("c", "sigma_max")),
    "two-finger": (TwoFingerGripper, ("sigma_max",)),
}


def gripper_from_dict(data: Mapping[str, Any]) -> Gripper:
    """Build a gripper from a conventions gripper description, e.g. ``{"type": "equilateral",
    "sigma_max": 0.12}``. Raises GripperError naming the problem."""
    if not isinstance(data, Mapping):
        raise GripperError("gripper description must be a JSON object")
    kind = data.get("type")
    if kind is None:
        raise GripperError("gripper description has no 'type' field")
    if kind not in _TYPES:
        raise GripperError(f"unknown gripper type {kind!r} (known: {', '.join(sorted(_TYPES))})")
    cls, fields = _TYPES[kind]
    missing = [f for f in fields if f not in data]
    if missing:
        raise GripperError(f"gripper type {kind!r} needs field(s) {', '.join(missing)}")
    extra = sorted(set(data) - set(fields) - {"type"})
    if extra:
        raise GripperError(f"gripper type {kind!r} has unknown field(s) {', '.join(extra)}")
    args = {}
    for f in fields:
        v = data[f]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise GripperError(f"gripper field {f!r} must be a number (metres), got {v!r}")
        args[f] = float(v)
    return cls(**args)
