"""The image descent's tie to the starts that agree with its start (``ImageTermsConfig.prior_weight``):
a robust reprojection distance between the model's projection at the pose and at each agreeing
start, so that where the photographs cannot fix a direction (a bottle's turn about its axis, a
contour blurred or shadowed) the starts do.

The tie is as strong as the starts are precise (``ImageTermsConfig.prior_precision``): agreeing
within 0.1 d says the starts are the same hypothesis, not that they are precise; starts that
scatter by ``sigma`` crop pixels about their mean projection carry ``(prior_scale / sigma)^2`` of
the information of starts as precise as the photographs' contours (a few crop pixels), the
inverse-variance weight of a Gaussian measurement. Precise starts (a strong method's) then hold
the pose where the photographs' contours are a few pixels off the model's, and starts that agree
only roughly (a shared depth bias, a weak method's) leave it to the photographs."""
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

    def __init__(self, points, targets, views, cameras, weight: float, scale: float, spread: float | None = None):
        import torch

        self.points = torch.as_tensor(np.asarray(points, np.float64))
        self.targets = torch.as_tensor(np.asarray(targets, np.float64))
        self.views = np.asarray(views, dtype=np.int64)
        self.w2c = torch.as_tensor(np.asarray(cameras.world_to_camera, np.float64)[self.views])
        self.K = torch.as_tensor(cameras.intrinsics_array()[self.views])
        self.weight, self.scale = float(weight), float(scale)
        self.spread = None if spread is None else float(spread)

    def record(self) -> dict:
        """What results.json keeps of the prior: the agreeing starts' views, their spread (crop px)
        and the weight it gave."""
        return {"views": [int(v) for v in self.views], "spread_px": self.spread, "weight": self.weight}

    @classmethod
    def agreeing(cls, pose, starts: dict, model, symmetries, cameras, weight: float, scale: float,
                 threshold: float = 0.1, points: int = 100, support: int = 1, precision: bool = False):
        """The prior of the ``starts`` (``{view: model-to-reference (4, 4)}``) within ``threshold``
        diameters (ADD(-S)) of ``pose``, each brought into ``pose``'s symmetric frame; None when
        fewer than ``support`` agree. With ``precision`` the weight is ``weight`` times
        ``min(1, (scale / sigma)^2)``, ``sigma`` the agreeing starts' :func:`projected_spread`
        (the module docstring); a lone start has no spread and keeps ``weight``."""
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
        spread = None
        if len(agree) >= 2:
            spread = projected_spread(X, [P for _, P in agree], W[[f for f, _ in agree]], K[[f for f, _ in agree]])
            if precision:
                weight = weight * min(1.0, (scale / max(spread, 1e-9)) ** 2)
        return cls(X, np.stack(targets), [f for f, _ in agree], cameras, weight, scale, spread)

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


def projected_spread(points, poses, world_to_camera, intrinsics) -> float:
    """How far apart ``poses`` (``M >= 2`` model-to-reference ``(4, 4)``) put the model: the
    root-mean-square distance (px) of each pose's projection of ``points`` ``(P, 3)`` from the
    poses' mean projection, in every one of the cameras (``(F, 4, 4)`` reference-to-camera and
    ``(F, 4)`` intrinsics ``fx, fy, cx, cy``), with the ``M / (M - 1)`` correction of a sample's
    variance: one start's standard deviation, as those cameras see it."""
    poses = np.asarray(poses, np.float64)
    M = len(poses)
    if M < 2:
        raise ValueError(f"projected_spread needs at least 2 poses, got {M}")
    W, K = np.asarray(world_to_camera, np.float64), np.asarray(intrinsics, np.float64)
    C = np.einsum("fij,mjk->fmik", W, poses)                               # (F, M, 4, 4)
    cam = np.einsum("fmij,pj->fmpi", C[..., :3, :3], points) + C[..., None, :3, 3]
    z = np.maximum(cam[..., 2], 1e-9)
    uv = np.stack([K[:, None, None, 0] * cam[..., 0] / z + K[:, None, None, 2],
                   K[:, None, None, 1] * cam[..., 1] / z + K[:, None, None, 3]], -1)
    dev = uv - uv.mean(1, keepdims=True)
    return float(np.sqrt((dev ** 2).sum(-1).mean() * M / (M - 1)))
