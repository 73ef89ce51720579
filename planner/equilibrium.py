"""Frictionless equilibrium test: the KKT multipliers of sigma at a contact configuration.

At a critical point of sigma on the stratum where fingers ``a`` touch the object,
``grad sigma = sum_a mu_a grad d_a`` in C-space coordinates q = (x, y, theta, sigma), where
``d_a`` is the signed distance of finger a from the object (positive outside) and
``grad d_a = n_a^T J_a`` (n_a the outward unit normal at the contact, J_a = d f_a / d q).
The multipliers are the frictionless contact force magnitudes up to a common positive scale: the
configuration is an equilibrium grasp exactly when every mu_a > 0; a negative mu_a marks a false
critical point (finger a would have to pull), mu_a = 0 a degenerate one. The three-finger moment
condition of the paper is the theta row of this system.
"""
from __future__ import annotations

import numpy as np

from .contour import Contour
from .grippers import Gripper

__all__ = ["contact_multipliers", "constraint_gradients"]


def constraint_gradients(contour: Contour, gripper: Gripper, pose, sigma, fingers, contacts) -> np.ndarray:
    """Rows grad d_a (len(fingers), 4) in q = (x, y, theta, sigma) at the given contact parameters."""
    J = gripper.finger_jacobian(np.asarray(pose, float), np.asarray(sigma, float))  # (n, 2, 4)
    n = contour.normal(np.asarray(contacts, dtype=float))  # (m, 2) outward
    return np.stack([n[a] @ J[f] for a, f in enumerate(fingers)])


def contact_multipliers(contour: Contour, gripper: Gripper, pose, sigma, fingers, contacts,
                        length_scale: float | None = None) -> tuple[np.ndarray, float]:
    """Multipliers mu (len(fingers),) with grad sigma = sum mu_a grad d_a, and the relative residual
    of that least-squares solve (0 at an exact critical point). ``length_scale`` (m) weights theta
    (default: the contour size) so the residual is dimensionless."""
    G = constraint_gradients(contour, gripper, pose, sigma, fingers, contacts)  # (m, 4)
    L = contour.size if length_scale is None else float(length_scale)
    W = np.diag([1.0, 1.0, 1.0 / L, 1.0])  # metric scaling of theta -> metres
    A = (G @ W).T  # (4, m)
    e = W @ np.array([0.0, 0.0, 0.0, 1.0])
    mu, *_ = np.linalg.lstsq(A, e, rcond=None)
    res = float(np.linalg.norm(A @ mu - e) / np.linalg.norm(e))
    return mu, res
