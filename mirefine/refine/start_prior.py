"""The image descent's tie to the starts that agree with its start (``ImageTermsConfig.prior_weight``):
a robust reprojection distance between the model's projection at the pose and at each agreeing
start, so that where the photographs cannot fix a direction (a bottle's turn about its axis, a
contour blurred or shadowed) the starts do."""
from __future__ import annotations

import numpy as np


class StartPrior:
    """The image descent's tie to the starts that agree with its start
    (``ImageTermsConfig.prior_weight``): per such view, the mean robust distance (``rho`` at
    ``scale`` crop pixels) between the model's projection at the pose and at that view's start,
    summed over the views and times ``weight``.

    Args:
        points: ``(P, 3)`` model points.
        targets: ``(M, P, 2)`` their projections at the agreeing starts, in crop pixels.
        views: ``(M,)`` the view (index into the cameras) of each target.
        cameras: the descent's :class:`mirefine.core.geometry.Cameras` (crop intrinsics, reference
            frame to view).
    """

    def __init__(self, points, targets, views, cameras, weight: float, scale: float):
        import torch

        self.points = torch.as_tensor(np.asarray(points, np.float64))
        self.targets = torch.as_tensor(np.asarray(targets, np.float64))
        self.views = np.asarray(views, dtype=np.int64)
        self.w2c = torch.as_tensor(np.asarray(cameras.world_to_camera, np.float64)[self.views])
        self.K = torch.as_tensor(cameras.intrinsics_array()[self.views])
        self.weight, self.scale = float(weight), float(scale)

    @classmethod
    def agreeing(cls, pose, starts: dict, model, symmetries, cameras, weight: float, scale: float,
                 threshold: float = 0.1, points: int = 100, support: int = 1):
        """The prior of the ``starts`` (``{view: model-to-reference (4, 4)}``) within ``threshold``
        diameters (ADD(-S)) of ``pose``, each brought into ``pose``'s symmetric frame; None when
        fewer than ``support`` agree."""
        from mirefine.init.consensus import distance_points, pose_distances

        keys = sorted(starts)
        X = distance_points(model.vertices, points)
        d, which = pose_distances(np.stack([starts[k] for k in keys] + [np.asarray(pose, np.float64)]), X, symmetries)
        syms = np.eye(4)[None] if symmetries is None else np.asarray(symmetries)
        agree = [(k, starts[k] @ syms[which[j, -1]]) for j, k in enumerate(keys)
                 if d[j, -1] <= threshold * model.diameter]
        if not agree or len(agree) < support:
            return None
        W = np.asarray(cameras.world_to_camera, np.float64)
        K = cameras.intrinsics_array()
        targets = []
        for f, P in agree:
            cam = X @ (W[f] @ P)[:3, :3].T + (W[f] @ P)[:3, 3]
            targets.append(np.stack([K[f, 0] * cam[:, 0] / cam[:, 2] + K[f, 2],
                                     K[f, 1] * cam[:, 1] / cam[:, 2] + K[f, 3]], 1))
        return cls(X, np.stack(targets), [f for f, _ in agree], cameras, weight, scale)

    def cost(self, model_to_world):
        """The prior at ``model_to_world`` (torch ``(4, 4)``, may require grad)."""
        import torch

        from mirefine.refine.loss import rho

        M = self.w2c @ model_to_world                                    # (M, 4, 4)
        cam = torch.einsum("mij,pj->mpi", M[:, :3, :3], self.points) + M[:, None, :3, 3]
        z = cam[..., 2].clamp(min=1e-6)
        uv = torch.stack([self.K[:, None, 0] * cam[..., 0] / z + self.K[:, None, 2],
                          self.K[:, None, 1] * cam[..., 1] / z + self.K[:, None, 3]], -1)
        return self.weight * rho((uv - self.targets).norm(dim=-1), self.scale).mean(1).sum()
