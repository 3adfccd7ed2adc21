"""The rendered silhouette's contour as points on the object, whose projections move with the pose:
how the image terms get gradients at the silhouette.

A render's mask is piecewise constant in the pose (its gradient is zero; see
:mod:`mirefine.render.integrator`). The contour formulation gives the silhouette a gradient
anyway: take the rendered mask's boundary pixels (the rim), read at each the model point the
pixel's ray hit (the de-normalized NOCS, which the render returns), and the rim's outward normal in
the image. Projecting those model points with the pose (:func:`project_rim`, in torch) moves them
with the pose; to first order the silhouette moves with them along its normal, which is all that
a contour term measures. Between two renders the rim's model points stay fixed and only their
projection is recomputed, so a descent may take several cheap steps per render.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Rim:
    """The rim points of one render, all views together.

    Attributes:
        view: ``(M,)`` int64, the view of each point.
        points: ``(M, 3)`` float64 model-frame points (the surface the rim pixel's ray hit).
        pixels: ``(M, 2)`` float64 ``(u, v)`` pixel centres of the rim in the render (crop) images.
        normals: ``(M, 2)`` float64 unit outward normals of the silhouette at those pixels.
        counts: ``(V,)`` points per view.
    """

    view: np.ndarray
    points: np.ndarray
    pixels: np.ndarray
    normals: np.ndarray
    counts: np.ndarray

    def __len__(self) -> int:
        return len(self.view)


def boundary(mask: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: the pixels of ``mask`` with a 4-neighbour outside it (the image border
    does not count as outside: a silhouette cut by the crop is no contour)."""
    m = np.asarray(mask, dtype=bool)
    pad = np.pad(m, 1, mode="edge")
    outside = ~pad[:-2, 1:-1] | ~pad[2:, 1:-1] | ~pad[1:-1, :-2] | ~pad[1:-1, 2:]
    return m & outside


def outward_normals(mask: np.ndarray, sigma: float = 1.5) -> np.ndarray:
    """``(H, W, 2)`` unit outward normals of a mask's outline: minus the gradient of the mask
    blurred with a Gaussian of ``sigma`` px (0 where the blurred mask is flat)."""
    import cv2

    soft = cv2.GaussianBlur(np.asarray(mask, np.float32), (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    gx = cv2.Sobel(soft, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(soft, cv2.CV_32F, 0, 1, ksize=3)
    n = -np.stack([gx, gy], axis=-1)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(norm > 1e-6, n / np.maximum(norm, 1e-12), 0.0)


def evenly_spaced(rows: np.ndarray, cols: np.ndarray, at_most: int) -> tuple:
    """At most ``at_most`` of the pixels ``(rows, cols)``, evenly spaced in their order."""
    if len(rows) <= at_most:
        return rows, cols
    keep = np.linspace(0, len(rows) - 1, at_most).round().astype(np.int64)
    return rows[keep], cols[keep]


def rim_points(masks, points, max_per_view: int = 200) -> Rim:
    """The rim of a render: ``masks`` ``(V, H, W)`` and ``points`` ``(V, H, W, 3)`` (the rendered
    model points, e.g. ``RenderOutput.points(model)``; numpy or detached torch). Per view at most
    ``max_per_view`` points, evenly spaced in raster order of the boundary pixels."""
    masks = _numpy(masks) > 0.5
    points = _numpy(points).astype(np.float64)
    views, pts, pix, nrm, counts = [], [], [], [], []
    for k in range(len(masks)):
        edge = boundary(masks[k])
        normals = outward_normals(masks[k])
        rows, cols = evenly_spaced(*np.nonzero(edge & (np.linalg.norm(normals, axis=-1) > 0)), max_per_view)
        views.append(np.full(len(rows), k, dtype=np.int64))
        pts.append(points[k, rows, cols])
        pix.append(np.stack([cols, rows], axis=1).astype(np.float64))
        nrm.append(normals[rows, cols].astype(np.float64))
        counts.append(len(rows))
    return Rim(np.concatenate(views), np.concatenate(pts).reshape(-1, 3), np.concatenate(pix).reshape(-1, 2),
               np.concatenate(nrm).reshape(-1, 2), np.array(counts, dtype=np.int64))


def project_rim(rim: Rim, model_to_world, cameras):
    """``(M, 2)`` torch pixel positions of the rim's model points at ``model_to_world`` (torch
    ``(4, 4)``, may require grad) in ``cameras`` (:class:`mirefine.core.geometry.Cameras`: the
    render's views), differentiable in the pose; and ``(M,)`` their camera depths."""
    import torch

    T = torch.as_tensor(model_to_world)
    dtype = T.dtype if T.is_floating_point() else torch.float64
    w2c = torch.as_tensor(np.array(cameras.world_to_camera), dtype=dtype)[torch.as_tensor(rim.view)]
    K = torch.as_tensor(cameras.intrinsics_array(), dtype=dtype)[torch.as_tensor(rim.view)]   # fx fy cx cy
    X = torch.as_tensor(rim.points, dtype=dtype)
    world = X @ T[:3, :3].T.to(dtype) + T[:3, 3].to(dtype)
    cam = torch.einsum("mij,mj->mi", w2c[:, :3, :3], world) + w2c[:, :3, 3]
    z = cam[:, 2].clamp(min=1e-6)
    uv = torch.stack([K[:, 0] * cam[:, 0] / z + K[:, 2], K[:, 1] * cam[:, 1] / z + K[:, 3]], dim=1)
    return uv, cam[:, 2]


def _numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return np.asarray(x)
