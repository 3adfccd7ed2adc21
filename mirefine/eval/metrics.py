"""Pose error metrics (as bop_toolkit's ``pose_error.py``), vectorized with numpy.

Poses are model-to-camera ``(R (3, 3), t (3,))`` in the model's units (BOP: mm); ``points``
are ``(N, 3)`` model vertices in the same units. Every function returns a float.
"""
from __future__ import annotations

import numpy as np

from mirefine.core.rotations import rotation_angle


def _transform(points, R, t):
    return points @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(3)


def add(R_est, t_est, R_gt, t_gt, points) -> float:
    """ADD (Hinterstoisser et al. 2012): mean distance between corresponding model points under
    the two poses. Units: those of ``points``/``t``."""
    p = np.asarray(points, dtype=np.float64)
    return float(np.linalg.norm(_transform(p, R_est, t_est) - _transform(p, R_gt, t_gt), axis=1).mean())


def adi(R_est, t_est, R_gt, t_gt, points) -> float:
    """ADD-S / ADI: mean distance from each ground-truth model point to the *closest* estimated
    model point (for symmetric objects), as bop_toolkit's ``adi``: the mean runs over the
    ground-truth points. Units: those of ``points``/``t``."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    dist, _ = cKDTree(_transform(p, R_est, t_est)).query(_transform(p, R_gt, t_gt), k=1)
    return float(dist.mean())


def rotation_error_deg(R_est, R_gt) -> float:
    """Geodesic angle between the rotations, degrees in [0, 180]."""
    return float(np.degrees(rotation_angle(R_est, R_gt)))


def translation_error(t_est, t_gt) -> float:
    """Euclidean distance between the translations (units of ``t``)."""
    return float(np.linalg.norm(np.asarray(t_est, dtype=np.float64).reshape(3) - np.asarray(t_gt, dtype=np.float64).reshape(3)))


def mssd(R_est, t_est, R_gt, t_gt, points, symmetries: np.ndarray) -> float:
    """Maximum Symmetry-aware Surface Distance (BOP 2019): min over symmetries S of the max over
    model points of ``|(R_e x + t_e) - (R_g S x + t_g)|``. Units of ``points``."""
    p = np.asarray(points, dtype=np.float64)
    est = _transform(p, R_est, t_est)
    best = np.inf
    for S in symmetries:
        gt = _transform(p, np.asarray(R_gt) @ S[:3, :3], np.asarray(R_gt) @ S[:3, 3] + np.asarray(t_gt).reshape(3))
        best = min(best, float(np.linalg.norm(est - gt, axis=1).max()))
    return best


def mspd(R_est, t_est, R_gt, t_gt, points, symmetries: np.ndarray, K) -> float:
    """Maximum Symmetry-aware Projection Distance (BOP 2019): as :func:`mssd` on the 2D projections
    with the 3x3 intrinsics ``K``. Pixels."""
    K = np.asarray(K, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)

    def proj(x):
        uvw = x @ K.T
        return uvw[:, :2] / uvw[:, 2:3]

    est = proj(_transform(p, R_est, t_est))
    best = np.inf
    for S in symmetries:
        gt = proj(_transform(p, np.asarray(R_gt) @ S[:3, :3], np.asarray(R_gt) @ S[:3, 3] + np.asarray(t_gt).reshape(3)))
        best = min(best, float(np.linalg.norm(est - gt, axis=1).max()))
    return best


#: The Linemod criterion's threshold: ADD(-S) below this fraction of the diameter is a success.
ADD_THRESHOLD = 0.1


def linemod_correct(R_est, t_est, R_gt, t_gt, points, diameter: float, symmetric: bool,
                    threshold: float = ADD_THRESHOLD) -> bool:
    """The Linemod criterion: ADD (ADD-S for symmetric objects) below ``threshold`` x diameter."""
    return add_or_adi(R_est, t_est, R_gt, t_gt, points, symmetric) < threshold * diameter


def add_or_adi(R_est, t_est, R_gt, t_gt, points, symmetric: bool) -> float:
    """ADD-S (:func:`adi`) for a symmetric object, else ADD (:func:`add`): the Linemod error."""
    return adi(R_est, t_est, R_gt, t_gt, points) if symmetric else add(R_est, t_est, R_gt, t_gt, points)


def success_rate(poses: dict, gts: dict, model, symmetric: bool, only=None) -> float:
    """% of the ground-truth instances ``gts`` (im_id -> record with ``model_to_camera``) whose
    estimate in ``poses`` (im_id -> (4, 4)) passes :func:`linemod_correct` (ADD, ADD-S when
    ``symmetric``, below 10% of the diameter); a missing estimate is a failure. ``only``: restrict
    to these im_ids. 0 when no instance is left."""
    ids = [i for i in gts if only is None or i in only]
    ok = [i in poses and linemod_correct(poses[i][:3, :3], poses[i][:3, 3], gts[i].model_to_camera[:3, :3],
                                         gts[i].model_to_camera[:3, 3], model.vertices, model.diameter, symmetric)
          for i in ids]
    return 100.0 * float(np.mean(ok)) if ok else 0.0


ERROR_BIN_EDGES = (0.1, 0.2, 0.5)


def error_bins(poses: dict, gts: dict, model, symmetric: bool, edges=ERROR_BIN_EDGES) -> list:
    """% of the ground-truth instances ``gts`` (as :func:`success_rate`'s) whose ADD (ADD-S when
    ``symmetric``), as a fraction of the diameter, falls below ``edges[0]``, between each pair of
    edges, and at or above the last (a missing estimate counts there): how far the failures
    are, e.g. within a local descent's reach or where the detector found another place."""
    counts = np.zeros(len(edges) + 1)
    for i, g in gts.items():
        if i not in poses:
            counts[-1] += 1
            continue
        P, T = poses[i], g.model_to_camera
        err = add_or_adi(P[:3, :3], P[:3, 3], T[:3, :3], T[:3, 3], model.vertices, symmetric) / model.diameter
        counts[int(np.searchsorted(edges, err, side="right"))] += 1
    return (100.0 * counts / max(len(gts), 1)).tolist()
