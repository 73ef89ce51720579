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

import math

import numpy as np
from numpy.linalg import _umath_linalg

from .contour import Contour
from .grippers import Gripper

__all__ = ["contact_multipliers", "contact_multipliers_batch", "contact_multipliers_rows", "constraint_gradients"]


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
    return _multipliers(G, contour.size if length_scale is None else float(length_scale))


def contact_multipliers_rows(contour: Contour, gripper: Gripper, poses, sigmas, fingers, contacts
                             ) -> list[tuple[np.ndarray, float]]:
    """:func:`contact_multipliers` of each of m configurations (poses (m, 3), sigmas (m,), contacts (m, k)
    curve parameters) with the same touching ``fingers``: the finger Jacobians and contact normals of all rows
    in one evaluation (elementwise: each row's are the single call's), then each row's own least-squares
    solve, so every row's answer is the single call's. Returns [(mu, residual)] per row."""
    poses = np.asarray(poses, float).reshape(-1, 3)
    sigmas = np.asarray(sigmas, float).reshape(-1)
    if poses.shape[0] == 0:
        return []
    m = poses.shape[0]
    J = gripper.finger_jacobian(poses, sigmas)  # (m, n, 2, 4)
    nrm = contour.normal(np.asarray(contacts, dtype=float).reshape(m, -1))  # (m, k, 2) outward
    k = len(fingers)
    # every step is the single call's operation stacked over the rows (numpy's matmul and lstsq gufuncs run the
    # same kernel per row): n_a @ J_f, G @ W, the least-squares solve, A mu - e and its norm
    G = np.matmul(nrm[:, :k, None, :], J[:, list(fingers)])[:, :, 0, :]  # (m, k, 4) rows grad d_a
    W = np.diag([1.0, 1.0, 1.0 / contour.size, 1.0])
    A = np.swapaxes(np.matmul(G, W), -1, -2)  # (m, 4, k)
    e = W @ np.array([0.0, 0.0, 0.0, 1.0])
    mu = _lstsq_rows(A, e)
    r = np.matmul(A, mu[:, :, None])[:, :, 0] - e  # (m, 4)
    en = np.linalg.norm(e)
    return [(mu[q].copy(), float(math.sqrt(r[q].dot(r[q])) / en)) for q in range(m)]


def _lstsq_rows(A: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``np.linalg.lstsq(A[r], e, rcond=None)[0]`` of each row r of A (m, 4, k), by numpy's own stacked lstsq
    gufunc (the LAPACK driver np.linalg.lstsq calls, once per row). Returns (m, k)."""
    m, n4, k = A.shape
    rcond = np.finfo(np.float64).eps * max(n4, k)
    b = np.broadcast_to(e[:, None], (m, n4, 1))
    with np.errstate(call=_raise_lstsq, invalid="call", over="ignore", divide="ignore", under="ignore"):
        x, _, _, _ = _umath_linalg.lstsq(A, b, rcond, signature="ddd->ddid")
    return x[:, :, 0]


def _raise_lstsq(err, flag):
    raise np.linalg.LinAlgError("SVD did not converge in Linear Least Squares")


def _multipliers(G: np.ndarray, L: float) -> tuple[np.ndarray, float]:
    """mu with grad sigma = sum mu_a G_a (G (k, 4) rows grad d_a) in the metric that weights theta by L (m),
    least squares, and its relative residual."""
    W = np.diag([1.0, 1.0, 1.0 / L, 1.0])  # metric scaling of theta -> metres
    A = (G @ W).T  # (4, m)
    e = W @ np.array([0.0, 0.0, 0.0, 1.0])
    mu, *_ = np.linalg.lstsq(A, e, rcond=None)
    res = float(np.linalg.norm(A @ mu - e) / np.linalg.norm(e))
    return mu, res


def contact_multipliers_batch(contour: Contour, gripper: Gripper, poses, sigmas, fingers, contacts,
                              length_scale: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`contact_multipliers` for m configurations at once with the same touching ``fingers`` (k,):
    poses (m, 3), sigmas (m,), contacts (m, k) curve parameters. Returns mu (m, k) and the relative
    residuals (m,); the least-squares solve is a batched pseudo-inverse (same answer as the single call
    for full-rank systems)."""
    poses = np.asarray(poses, float).reshape(-1, 3)
    sigmas = np.asarray(sigmas, float).reshape(-1)
    contacts = np.asarray(contacts, float).reshape(poses.shape[0], len(fingers))
    m, k = contacts.shape
    if m == 0:
        return np.zeros((0, k)), np.zeros(0)
    J = gripper.finger_jacobian(poses, sigmas)  # (m, n, 2, 4)
    nrm = contour.normal(contacts.ravel()).reshape(m, k, 2)
    G = np.einsum("mkc,mkcq->mkq", nrm, J[:, list(fingers)])  # (m, k, 4)
    L = contour.size if length_scale is None else float(length_scale)
    w = np.array([1.0, 1.0, 1.0 / L, 1.0])
    A = np.transpose(G * w, (0, 2, 1))  # (m, 4, k)
    e = w * np.array([0.0, 0.0, 0.0, 1.0])
    mu = np.einsum("mkq,q->mk", np.linalg.pinv(A), e)
    res = np.linalg.norm(np.einsum("mqk,mk->mq", A, mu) - e, axis=1) / np.linalg.norm(e)
    return mu, res
