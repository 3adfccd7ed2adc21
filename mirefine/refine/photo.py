"""The photographs as the image terms see them: per view a square crop around the object at its
starting pose, its oriented edges as distance maps, and a colour model of object and background.

* **Crops** (:func:`crop_photos`) frame the model's projection at each view's start (with a
  margin for the start's error), resampled bilinearly to the render size; their intrinsics keep
  ``fx != fy`` as the NOCS crops do (:mod:`mirefine.core.crop`).
* **Oriented edges** (:func:`edge_distance_maps`): Canny edges of the crop, each binned by the
  direction of its image gradient (modulo 180 degrees: an object may be darker or brighter than
  what lies behind it), and per bin the distance of every pixel to the nearest edge of that bin
  or a neighbouring one. A rim point looks up the map of its normal's direction, so that the
  silhouette is pulled to edges that run along it, not across it (texture and clutter edges).
* **Colour model** (:func:`color_posterior`): joint RGB histograms of the photograph inside the
  rendered silhouette and in a band around it, turned into each pixel's probability of belonging
  to the object (the region-based statistics of RBOT / SRT3D / ICG, global per view). With an
  object mask from elsewhere (``--masks``) the mask itself is that probability.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.core.crop import Crop
from mirefine.core.geometry import project_points

#: Orientation bins of the edge maps (over 180 degrees).
EDGE_BINS = 8


@dataclass(frozen=True, eq=False)
class PhotoCrops:
    """The group's photographs cropped for the image terms.

    Attributes:
        crops: per view its :class:`mirefine.core.crop.Crop` (``None`` never: every view has one).
        intrinsics: per view the crop's intrinsics.
        rgb: ``(V, S, S, 3)`` float32 in [0, 1].
        edges: ``(V, EDGE_BINS, S, S)`` float32 distance (crop pixels) to the nearest edge of each
            orientation bin (and its neighbours), capped at ``S``.
        masks: ``(V, S, S)`` float32 object masks from elsewhere, or None.
        world_to_camera: ``(V, 4, 4)`` the views' extrinsics.
    """

    crops: list
    intrinsics: tuple
    rgb: np.ndarray
    edges: np.ndarray
    masks: np.ndarray | None
    world_to_camera: np.ndarray


def framing_crop(model, model_to_camera, intrinsics, size: int, margin: float) -> Crop:
    """The square crop around the projection of ``model``'s vertices at ``model_to_camera``, its
    side the projection box's longer side times ``1 + margin`` (at least 16 px)."""
    uv = project_points(model.vertices, model_to_camera, intrinsics)
    lo, hi = uv.min(0), uv.max(0)
    side = max(float((hi - lo).max()) * (1.0 + margin), 16.0)
    cx, cy = 0.5 * (lo + hi)
    return Crop(cx - 0.5 * side, cy - 0.5 * side, side, int(size))


def frames(model, model_to_camera, intrinsics) -> bool:
    """Whether a crop can frame ``model`` at ``model_to_camera``: every vertex in front of the
    camera and the projection's box overlapping the image, at most 4 images wide."""
    T = np.asarray(model_to_camera, dtype=np.float64)
    if not np.isfinite(T).all():
        return False
    z = model.vertices @ T[2, :3] + T[2, 3]
    if not (z > 1e-6 * max(model.diameter, 1e-9)).all():
        return False
    uv = project_points(model.vertices, T, intrinsics)
    lo, hi = uv.min(0), uv.max(0)
    w, h = intrinsics.width, intrinsics.height
    return bool(np.isfinite(uv).all() and (hi - lo).max() <= 4 * max(w, h)
                and hi[0] > 0 and hi[1] > 0 and lo[0] < w and lo[1] < h)


def edge_distance_maps(rgb: np.ndarray, bins: int = EDGE_BINS, low: float = 0.08, high: float = 0.2) -> np.ndarray:
    """``(bins, H, W)`` float32: per orientation bin the distance (px) of every pixel to the
    nearest Canny edge whose gradient direction lies in that bin or a neighbouring one.

    The edges are Canny's non-maximum suppression and hysteresis on the Sobel gradient of the gray
    image (after a 1 px Gaussian blur); ``low``, ``high``: the hysteresis thresholds as fractions
    of the gradient magnitude's 95th percentile, so that the edges adapt to the photograph's
    contrast. A floor of 1e-3 gray levels per pixel keeps a flat image free of noise edges."""
    import cv2

    gray = cv2.cvtColor(np.clip(np.asarray(rgb, np.float32), 0, 1), cv2.COLOR_RGB2GRAY)
    gray = cv2.GaussianBlur(gray, (0, 0), 1.0)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    magnitude = np.hypot(gx, gy)
    ref = max(float(np.percentile(magnitude, 95)), 1e-3)                     # gray levels per pixel
    unit = 1000.0 / ref                                                      # 1000 = the 95th percentile
    dx = np.clip(gx * unit, -32767, 32767).astype(np.int16)
    dy = np.clip(gy * unit, -32767, 32767).astype(np.int16)
    edges = cv2.Canny(dx, dy, low * 1000.0, high * 1000.0, L2gradient=True) > 0
    angle = np.mod(np.arctan2(gy, gx), np.pi)                                # gradient direction mod 180
    which = np.floor(angle / np.pi * bins).astype(np.int64) % bins
    h, w = gray.shape
    out = np.empty((bins, h, w), np.float32)
    for b in range(bins):
        near = edges & ((which == b) | (which == (b - 1) % bins) | (which == (b + 1) % bins))
        if not near.any():
            out[b] = float(max(h, w))
            continue
        out[b] = cv2.distanceTransform((~near).astype(np.uint8), cv2.DIST_L2, 5)
    return np.minimum(out, float(max(h, w)))


def normal_bins(normals, bins: int = EDGE_BINS) -> np.ndarray:
    """The orientation bin of each 2D normal ``(M, 2)`` (its direction modulo 180 degrees)."""
    n = np.asarray(normals, dtype=np.float64)
    angle = np.mod(np.arctan2(n[:, 1], n[:, 0]), np.pi)
    return np.floor(angle / np.pi * bins).astype(np.int64) % bins


def color_posterior(rgb: np.ndarray, inside: np.ndarray, band: np.ndarray, bins: int = 16,
                    prior: float = 1.0) -> np.ndarray:
    """``(H, W)`` float32 probability that each pixel of ``rgb`` shows the object: from joint RGB
    histograms (``bins`` per channel, ``prior`` counts added to every bin) of the pixels in
    ``inside`` (the object) and in ``band`` (the background around it), with equal priors."""
    q = np.clip((np.asarray(rgb, np.float32) * bins).astype(np.int64), 0, bins - 1)
    index = (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2]
    n = bins ** 3
    fg = np.bincount(index[inside].reshape(-1), minlength=n).astype(np.float64) + prior
    bg = np.bincount(index[band].reshape(-1), minlength=n).astype(np.float64) + prior
    fg /= fg.sum()
    bg /= bg.sum()
    return (fg[index] / (fg[index] + bg[index])).astype(np.float32)


def crop_photos(views, poses, model, size: int, margin: float, masks=None) -> PhotoCrops:
    """:class:`PhotoCrops` of ``views`` (each with ``rgb`` ``(H, W, 3)`` uint8 or float in [0, 1],
    ``intrinsics``, ``world_to_camera``) around ``model`` at ``poses`` (per view model-to-camera
    ``(4, 4)``); ``masks``: per view an ``(H, W)`` object mask from elsewhere, or None."""
    crops, intr, rgb, edges, crop_masks = [], [], [], [], []
    for k, (v, T) in enumerate(zip(views, poses)):
        crop = framing_crop(model, T, v.intrinsics, size, margin)
        image = np.asarray(v.rgb)
        image = image.astype(np.float32) / 255.0 if image.dtype == np.uint8 else image.astype(np.float32)
        patch = np.clip(crop.sample_bilinear(image), 0.0, 1.0)
        crops.append(crop)
        intr.append(crop.intrinsics(v.intrinsics))
        rgb.append(patch)
        edges.append(edge_distance_maps(patch))
        if masks is not None and masks[k] is not None:
            crop_masks.append(crop.sample(np.asarray(masks[k], bool), fill=False).astype(np.float32))
        elif masks is not None:
            crop_masks.append(np.full((size, size), 0.5, np.float32))        # unknown: no evidence
    return PhotoCrops(crops, tuple(intr), np.stack(rgb), np.stack(edges),
                      np.stack(crop_masks) if masks is not None else None,
                      np.stack([np.asarray(v.world_to_camera, np.float64) for v in views]))


def bilinear_with_gradient(maps: np.ndarray, view, channel, uv):
    """``(values (M,), gradients (M, 2))``: :func:`mirefine.refine.image_terms.sample_bilinear`'s (in numpy)
    samples of ``maps`` ``(V, C, H, W)`` and their derivatives in ``u`` and ``v``."""
    V, C, H, W = maps.shape
    u = np.clip(uv[:, 0], 0, W - 1)
    v = np.clip(uv[:, 1], 0, H - 1)
    u0 = np.clip(np.floor(u), 0, W - 2).astype(np.int64)
    v0 = np.clip(np.floor(v), 0, H - 2).astype(np.int64)
    fu, fv = u - u0, v - v0
    flat = maps.reshape(V * C, H * W)
    row = np.asarray(view, np.int64) * C + np.asarray(channel, np.int64)
    a, b = flat[row, v0 * W + u0], flat[row, v0 * W + u0 + 1]
    c, d = flat[row, (v0 + 1) * W + u0], flat[row, (v0 + 1) * W + u0 + 1]
    value = a * (1 - fu) * (1 - fv) + b * fu * (1 - fv) + c * (1 - fu) * fv + d * fu * fv
    inside_u = (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1)                 # clamped: no slope beyond the border
    inside_v = (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    du = ((b - a) * (1 - fv) + (d - c) * fv) * inside_u
    dv = ((c - a) * (1 - fu) + (d - b) * fu) * inside_v
    return value, np.stack([du, dv], 1)
