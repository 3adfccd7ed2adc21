"""The stacked 2D-3D correspondences of a group's views for the joint PnP: every used view's
predictions ("sub-views": its main prediction, its detection candidates, and each read in the
object's other symmetric frames), their reprojection errors under model-to-world poses, and the
MSAC score that counts each view with its best sub-view, every view weighted alike.
"""
from __future__ import annotations

import numpy as np

from mirefine.init.kernels import reprojection_errors, subview_scores


class CorrespondenceGroup:
    """The stacked correspondences of the used views' alternatives ("sub-views": a view's main
    prediction and its other detection candidates); ``owner`` maps a sub-view to its view."""

    def __init__(self, xyz, uv, view, K, w2c, owner):
        self.xyz, self.uv, self.view = xyz, uv, view            # (P, 3), (P, 2), (P,) sub-view per point
        self.K, self.w2c = K, w2c                               # (S, 3, 3), (S, 4, 4) per sub-view
        self.owner = owner                                      # (S,) index into the used views
        self.n_owners = int(owner.max()) + 1
        self.counts = np.bincount(view, minlength=len(K)).astype(np.float64)

    def errors(self, poses: np.ndarray) -> np.ndarray:
        """``(H, P)`` reprojection errors in pixels of model-to-world ``poses`` ``(H, 4, 4)``
        (inf behind a camera; :func:`mirefine.init.kernels.reprojection_errors`)."""
        return reprojection_errors(self.xyz, self.uv, self.view, self.K, self.w2c, np.asarray(poses, np.float64))

    def per_subview_mean(self, values: np.ndarray) -> np.ndarray:
        """``(H, S)`` mean of ``(H, P)`` values over each sub-view's points."""
        out = np.stack([np.bincount(self.view, weights=row, minlength=len(self.K)) for row in values])
        return out / np.maximum(self.counts, 1)

    def msac(self, poses: np.ndarray, thr: float):
        """MSAC cost ``(H,)`` (every view weighted alike; per view its best alternative), the
        chosen sub-view per view ``(H, V)`` and per view the inlier fraction of its best-supported
        alternative ``(H, V)``."""
        capped, inliers = subview_scores(self.xyz, self.uv, self.view, self.K, self.w2c,
                                         np.asarray(poses, np.float64), thr)
        per_sub = capped / np.maximum(self.counts, 1)
        inl_sub = inliers / np.maximum(self.counts, 1)
        per_view = np.full((len(poses), self.n_owners), np.inf)
        support = np.zeros((len(poses), self.n_owners))
        choice = np.zeros((len(poses), self.n_owners), dtype=int)
        for s in range(len(self.K)):
            o = self.owner[s]
            better = per_sub[:, s] < per_view[:, o]
            per_view[better, o] = per_sub[better, s]
            choice[better, o] = s
            support[:, o] = np.maximum(support[:, o], inl_sub[:, s])
        return per_view.mean(axis=1), choice, support
