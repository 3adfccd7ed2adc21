"""Levenberg-Marquardt on a group's reprojection errors: the joint PnP's local optimization.

The update ``X -> R(w) (X - c) + c + t`` acts on world points about the object's centre ``c``,
which decouples rotation from translation; the Jacobian is analytic (tested against central
finite differences) and re-linearized at every step. Every view is weighted alike (each point
by one over the square root of its view's point count), in rounds that re-select the inliers.
"""
from __future__ import annotations

import numpy as np

from mirefine.core.rotations import axis_angle_to_matrix
from mirefine.init.correspondence_group import CorrespondenceGroup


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
        r, J = residuals_and_jacobian(sub, pose, centre_model, weight)
        cost = float(r @ r)
        for _ in range(max_iterations):
            A = J.T @ J
            step = -np.linalg.solve(A + damping * np.diag(np.diag(A) + 1e-12), J.T @ r)
            trial = moved(pose, step, pose[:3, :3] @ centre_model + pose[:3, 3])
            r_t, J_t = residuals_and_jacobian(sub, trial, centre_model, weight)
            cost_t = float(r_t @ r_t)
            if np.isfinite(cost_t) and cost_t < cost:
                pose, r, J, done = trial, r_t, J_t, cost - cost_t < 1e-6 * cost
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


def residuals_and_jacobian(g: CorrespondenceGroup, pose: np.ndarray, centre_model, weight: np.ndarray):
    """Weighted reprojection residuals ``(2P,)`` (u then v) of model-to-world ``pose`` and their
    Jacobian ``(2P, 6)`` with respect to the update ``(w, t)`` of :func:`moved` at zero.

    Per sub-view the points share one camera, so the products are matrix products over its
    points. The world point moves by ``w x (Xw - c) + t``; in the camera frame that is
    ``r_k x (R (Xw - c))`` for ``w = e_k`` (``r_k`` the camera rotation's k-th column) and ``R``
    for ``t``; then through the projection."""
    c = pose[:3, :3] @ centre_model + pose[:3, 3]
    P = len(g.xyz)
    cam = np.empty((P, 3))
    dC = np.empty((P, 6, 3))
    grouped = bool(np.all(g.view[1:] >= g.view[:-1]))                # stacked per sub-view (the usual)
    order = np.arange(P) if grouped else np.argsort(g.view, kind="stable")
    view, xyz = g.view[order], g.xyz[order]
    bounds = np.searchsorted(view, np.arange(len(g.K) + 1))
    for k in range(len(g.K)):
        a, b = bounds[k], bounds[k + 1]
        if a == b:
            continue
        R = g.w2c[k, :3, :3]
        world = xyz[a:b] @ pose[:3, :3].T + pose[:3, 3]
        cam[a:b] = world @ R.T + g.w2c[k, :3, 3]
        arm = (world - c) @ R.T                                             # R (Xw - c)
        a0, a1, a2 = arm[:, 0], arm[:, 1], arm[:, 2]
        for j in range(3):                                                  # r_j x arm (np.cross is slow here)
            r = R[:, j]
            dC[a:b, j, 0] = r[1] * a2 - r[2] * a1
            dC[a:b, j, 1] = r[2] * a0 - r[0] * a2
            dC[a:b, j, 2] = r[0] * a1 - r[1] * a0
        dC[a:b, 3:] = R.T
    z = np.maximum(cam[:, 2], 1e-6)
    K = g.K[view]
    fx, fy = K[:, 0, 0], K[:, 1, 1]
    w = weight[order]
    ru = (fx * cam[:, 0] / z + K[:, 0, 2] - g.uv[order, 0]) * w
    rv = (fy * cam[:, 1] / z + K[:, 1, 2] - g.uv[order, 1]) * w
    Ju = ((fx / z)[:, None] * dC[:, :, 0] - (fx * cam[:, 0] / z ** 2)[:, None] * dC[:, :, 2]) * w[:, None]
    Jv = ((fy / z)[:, None] * dC[:, :, 1] - (fy * cam[:, 1] / z ** 2)[:, None] * dC[:, :, 2]) * w[:, None]
    if not grouped:                                                      # back to the points' order
        back = np.empty(P, dtype=int)
        back[order] = np.arange(P)
        ru, rv, Ju, Jv = ru[back], rv[back], Ju[back], Jv[back]
    return np.concatenate([ru, rv]), np.concatenate([Ju, Jv])
