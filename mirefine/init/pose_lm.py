"""Levenberg-Marquardt on a group's reprojection errors: the joint PnP's local optimization.

The update ``X -> R(w) (X - c) + c + t`` acts on world points about the object's centre ``c``,
which decouples rotation from translation; the Jacobian is analytic (tested against central
finite differences) and re-linearized at every step. Every view is weighted alike (each point
by one over the square root of its view's point count), in rounds that re-select the inliers.
The normal equations come from :func:`mirefine.init.kernels.lm_system` (in C where the optional
extension was built; :func:`residuals_and_jacobian` is its numpy form).
"""
from __future__ import annotations

import numpy as np

from mirefine.core.rotations import axis_angle_to_matrix
from mirefine.init.correspondence_group import CorrespondenceGroup
from mirefine.init.kernels import lm_system, residuals_and_jacobian  # noqa: F401  (its numpy form, here as before)


def local_optimization(g: CorrespondenceGroup, pose: np.ndarray, thr: float, rounds: int, centre_model,
                        max_iterations: int = 20) -> np.ndarray:
    """Levenberg-Marquardt on the inliers' reprojection errors (every view weighted alike),
    re-selecting the inliers each round.

    The update ``X -> R(w) (X - c) + c + t`` acts on world points about the object's centre
    ``c``, which decouples rotation from translation; it is re-linearized at every step."""
    for _ in range(rounds):
        e = g.errors(pose[None])[0]
        chosen = g.msac(pose[None], thr)[1][0]                  # each view's best alternative
        inl = (e < thr) & np.isin(g.view, chosen)
        if inl.sum() < 6:
            break
        sub = CorrespondenceGroup(g.xyz[inl], g.uv[inl], g.view[inl], g.K, g.w2c, g.owner)
        weight = 1.0 / np.sqrt(np.maximum(sub.counts[sub.view], 1))
        damping = 1e-3
        cost, A, b = lm_system(sub.xyz, sub.uv, sub.view, sub.K, sub.w2c, pose, centre_model, weight)
        for _ in range(max_iterations):
            step = -np.linalg.solve(A + damping * np.diag(np.diag(A) + 1e-12), b)
            trial = moved(pose, step, pose[:3, :3] @ centre_model + pose[:3, 3])
            cost_t, A_t, b_t = lm_system(sub.xyz, sub.uv, sub.view, sub.K, sub.w2c, trial, centre_model, weight)
            if np.isfinite(cost_t) and cost_t < cost:
                pose, A, b, done = trial, A_t, b_t, cost - cost_t < 1e-6 * cost
                cost = cost_t
                damping = max(damping / 3, 1e-9)
                if done:
                    break
            else:
                damping *= 5
                if damping > 1e6:
                    break
    return pose


def moved(pose: np.ndarray, x: np.ndarray, c: np.ndarray) -> np.ndarray:
    U = np.eye(4)
    U[:3, :3] = axis_angle_to_matrix(x[:3])
    U[:3, 3] = c - U[:3, :3] @ c + x[3:]
    return U @ pose
