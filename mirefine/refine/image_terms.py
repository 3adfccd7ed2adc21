"""The image terms: how well the object's silhouette at a pose fits the photographs.

At a render (pose ``T0``) the rendered silhouette's rim (:mod:`mirefine.refine.contour`) is read
out; then, for any pose ``T`` near ``T0``, its points are projected and two costs compare them with
the photographs (:mod:`mirefine.refine.photo`):

* **edge**: each rim point's distance to the nearest photograph edge that runs along it (the
  edge map of its normal's orientation bin, sampled bilinearly at its projection), through the
  robust ``rho(d, s)`` of the paper's loss at a scale ``s`` in pixels that shrinks during the
  descent (coarse to fine);
* **region**: along each rim point's normal, the colour model's (or the given mask's)
  probability of object and background puts a distribution on where the contour lies (object
  inside, background outside: the likelihood of a contour between two samples is the product of
  the object probabilities before it and the background probabilities after it, as in SRT3D's
  correspondence lines); the cost is the squared distance, along the normal, of the projected rim
  point from that distribution's mean, divided by its variance, so that lines with ambiguous
  colours count little. The targets are fixed at the render and refreshed with it.

Each view's cost is the mean over its rim points (so that a large and a small view count alike;
a view where the object has no rim at all costs the most, ``edge_weight + region_weight``) and the
views are summed with their weights.

With ``photometric_weight > 0`` a third cost compares the scan's colours inside the silhouette
with the photographs (:mod:`mirefine.refine.photometric`): per view ``photometric_weight`` times
the mean ``rho`` of its surface points' luminance residuals, added to the total (not to
``per_view``, which stays the contour's cost per rim point that the wrong-view checks read). The
descent uses it; costs that compare poses linearized at renders of their own leave it out
(:meth:`ImageTerms.linearize`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.refine.contour import Rim, project_rim, rim_points
from mirefine.refine.loss import rho
from mirefine.refine.photo import PhotoCrops, color_posterior, crop_photos, normal_bins
from mirefine.refine.photometric import SurfaceColours, linearize_surface, luminance_maps


@dataclass(frozen=True, eq=False)
class Linearization:
    """What a render fixes until the next one: the rim, each point's edge-map bin, its region
    target (offset along the normal, px) and that target's weight (1 / variance); with the
    photometric term, its surface points (:class:`mirefine.refine.photometric.Surface`)."""

    rim: Rim
    bins: np.ndarray
    target: np.ndarray
    target_weight: np.ndarray
    posterior: np.ndarray
    surface: object = None


@dataclass
class ImageCost:
    """One evaluation: ``total`` (torch scalar, differentiable), ``per_view`` ``(V,)`` the mean
    cost per rim point, the per-view median edge distance ``edge_px`` and region residual
    ``region_px`` (detached, px), ``near`` the fraction of each view's rim points within
    ``near_px`` of an edge of their orientation, and ``photometric`` ``(V,)`` each view's weighted
    photometric cost (zeros without the term)."""

    total: "torch.Tensor"  # noqa: F821
    per_view: np.ndarray
    edge_px: np.ndarray
    region_px: np.ndarray
    near: np.ndarray
    photometric: np.ndarray = None


def sample_bilinear(maps, view, channel, uv):
    """Bilinear samples ``(M,)`` of ``maps`` (torch ``(V, C, H, W)``) at ``uv`` (torch ``(M, 2)``
    pixel centres, may require grad) in map ``[view[m], channel[m]]``; the border repeats."""
    import torch

    V, C, H, W = maps.shape
    u = uv[:, 0].clamp(0, W - 1)
    v = uv[:, 1].clamp(0, H - 1)
    u0 = torch.floor(u.detach()).clamp(0, W - 2).long()
    v0 = torch.floor(v.detach()).clamp(0, H - 2).long()
    fu, fv = (u - u0).to(maps.dtype), (v - v0).to(maps.dtype)
    flat = maps.reshape(V * C, H * W)
    row = torch.as_tensor(view, dtype=torch.long) * C + torch.as_tensor(channel, dtype=torch.long)

    def at(dv, du):
        return flat[row, (v0 + dv) * W + (u0 + du)]

    return (at(0, 0) * (1 - fu) * (1 - fv) + at(0, 1) * fu * (1 - fv) + at(1, 0) * (1 - fu) * fv + at(1, 1) * fu * fv)


def line_targets(posterior: np.ndarray, rim: Rim, half_length: int, min_std: float = 0.5):
    """Per rim point the contour's expected offset along its normal (px, + outward) and the
    inverse of its variance, from the object probabilities ``posterior`` ``(V, H, W)`` sampled
    every pixel from ``-half_length`` to ``+half_length`` along the normal."""
    import cv2

    s = np.arange(-half_length, half_length + 1, dtype=np.float64)          # sample offsets
    mids = 0.5 * (s[:-1] + s[1:])                                            # contour hypotheses
    target = np.zeros(len(rim))
    weight = np.zeros(len(rim))
    for k in range(len(posterior)):
        idx = np.flatnonzero(rim.view == k)
        if len(idx) == 0:
            continue
        pos = rim.pixels[idx, None, :] + s[None, :, None] * rim.normals[idx, None, :]     # (m, L, 2)
        maps = cv2.remap(np.ascontiguousarray(posterior[k], np.float32), pos[..., 0].astype(np.float32),
                         pos[..., 1].astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        p = np.clip(maps.astype(np.float64), 1e-3, 1 - 1e-3)
        inside = np.cumsum(np.log(p), axis=1)[:, :-1]                        # object up to sample j
        outside = np.cumsum(np.log1p(-p)[:, ::-1], axis=1)[:, ::-1][:, 1:]  # background after it
        loglik = inside + outside
        loglik -= loglik.max(axis=1, keepdims=True)
        prob = np.exp(loglik)
        prob /= prob.sum(axis=1, keepdims=True)
        mean = prob @ mids
        var = prob @ (mids ** 2) - mean ** 2
        target[idx] = mean
        weight[idx] = 1.0 / (np.maximum(var, 0.0) + min_std ** 2)
    return target, weight


class ImageTerms:
    """The image terms of one group (module docstring) for the photographs ``photos``
    (:class:`PhotoCrops`), rendered with ``renderer`` (of ``render_model``) at the crops' size.

    Settings (fractions are of the crop's side): ``rim_points`` per view, ``edge_weight`` and
    ``region_weight``, ``line_length`` (half-length of the correspondence lines), ``band`` (the
    background band of the colour model); the photometric term's ``photometric_weight`` (0: off),
    ``photometric_points`` per view, ``photometric_scale`` (of the photograph's spread) and ``photometric_contrast``
    (:mod:`mirefine.refine.photometric`), with the colours of ``color_model`` (the full model;
    default ``render_model``). A model without colours has no photometric term."""

    def __init__(self, renderer, render_model, photos: PhotoCrops, rim_per_view: int = 200,
                 edge_weight: float = 1.0, region_weight: float = 1.0, line_length: float = 0.08,
                 band: float = 0.15, photometric_weight: float = 0.0, photometric_points: int = 300,
                 photometric_scale: float = 1.0, photometric_contrast: float = 0.03, color_model=None):
        self.renderer, self.render_model, self.photos = renderer, render_model, photos
        self.rim_per_view, self.edge_weight, self.region_weight = int(rim_per_view), edge_weight, region_weight
        size = photos.rgb.shape[1]
        self.half_length = max(3, int(round(line_length * size)))
        self.band = max(2, int(round(band * size)))
        import torch

        self._edges = torch.as_tensor(photos.edges)
        self.colours = SurfaceColours(render_model if color_model is None else color_model)
        self.photometric_weight = float(photometric_weight) if self.colours.available else 0.0
        self.photometric_points, self.photometric_scale = int(photometric_points), float(photometric_scale)
        self.photometric_contrast = float(photometric_contrast)
        if self.photometric_weight > 0 and not (np.isfinite(self.photometric_scale) and self.photometric_scale > 0):
            raise ValueError(f"ImageTerms: photometric_scale must be > 0, got {photometric_scale!r}")
        self.luma = luminance_maps(photos.rgb) if self.photometric_weight > 0 else None
        self._luma = None if self.luma is None else torch.as_tensor(self.luma)

    @classmethod
    def from_config(cls, renderer, render_model, photos: PhotoCrops, config, color_model=None) -> "ImageTerms":
        """The terms with the settings of ``config`` (:class:`mirefine.refine.config.ImageTermsConfig`)."""
        return cls(renderer, render_model, photos, rim_per_view=config.rim_points, edge_weight=config.edge_weight,
                   region_weight=config.region_weight, line_length=config.line_length, band=config.band,
                   photometric_weight=config.photometric_weight, photometric_points=config.photometric_points,
                   photometric_scale=config.photometric_scale, photometric_contrast=config.photometric_contrast,
                   color_model=color_model)

    @classmethod
    def for_views(cls, views, poses, renderer, render_model, size: int, config, color_model=None) -> "ImageTerms":
        """The terms of ``views`` (with ``rgb`` and, where they have one, ``object_mask``) cropped
        around ``render_model`` at ``poses`` (per view model-to-camera), ``size`` px crops, with the
        settings of ``config`` (:class:`mirefine.refine.config.ImageTermsConfig`); ``color_model``:
        the model whose colours the photometric term reads (default ``render_model``)."""
        masks = [getattr(v, "object_mask", None) for v in views]
        photos = crop_photos(views, poses, render_model, size, config.crop_margin,
                             masks=masks if any(m is not None for m in masks) else None)
        return cls.from_config(renderer, render_model, photos, config, color_model)

    def linearize(self, model_to_world, cameras, photometric: bool = True) -> Linearization:
        """Render at ``model_to_world`` (no gradient) and fix the rim and the region targets, and
        with the photometric term (unless ``photometric`` is False) its surface points. Costs that
        compare poses each linearized at its own render (the start contest, the judges) leave the
        photometric term out: a render may lose a view's term (too little texture in it), which
        would make that pose look cheaper."""
        import cv2
        import torch

        with torch.no_grad():
            out = self.renderer.render(torch.as_tensor(model_to_world), cameras)
        masks = out.mask.numpy() > 0.5
        points = out.points(self.render_model).numpy()
        rim = rim_points(masks, points, self.rim_per_view)
        posterior = np.empty(masks.shape, np.float32)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * self.band + 1, 2 * self.band + 1))
        for k in range(len(masks)):
            if self.photos.masks is not None:
                posterior[k] = np.clip(self.photos.masks[k], 0.05, 0.95)
                continue
            m = masks[k].astype(np.uint8)
            inside = cv2.erode(m, np.ones((3, 3), np.uint8)) > 0
            band = (cv2.dilate(m, kernel) > 0) & ~(m > 0)
            if inside.sum() < 10 or band.sum() < 10:
                posterior[k] = 0.5
                continue
            posterior[k] = color_posterior(self.photos.rgb[k], inside, band)
        target, weight = line_targets(posterior, rim, self.half_length)
        surface = None
        if self.photometric_weight > 0 and photometric:
            surface = linearize_surface(masks, points, self.colours, self.luma, self.photometric_points,
                                        self.photometric_contrast, self.photometric_scale)
        return Linearization(rim, normal_bins(rim.normals), target, weight, posterior, surface)

    def evaluate(self, model_to_world, cameras, lin: Linearization, edge_scale: float, weights=None,
                 near_px: float = 2.0) -> ImageCost:
        """The cost at ``model_to_world`` (torch, may require grad) of the rim fixed in ``lin``;
        ``edge_scale``: the edge term's robust scale in pixels; ``weights`` ``(V,)`` per view."""
        import torch

        V = len(cameras)
        w = np.ones(V) if weights is None else np.asarray(weights, dtype=np.float64)
        rim = lin.rim
        if len(rim) == 0:
            zero = torch.as_tensor(model_to_world).sum() * 0
            return ImageCost(zero, np.zeros(V), np.full(V, np.nan), np.full(V, np.nan), np.zeros(V), np.zeros(V))
        uv, _ = project_rim(rim, model_to_world, cameras)
        d = sample_bilinear(self._edges.to(uv.dtype), rim.view, lin.bins, uv)
        edge = rho(d, float(edge_scale))
        normals = torch.as_tensor(rim.normals, dtype=uv.dtype)
        moved = ((uv - torch.as_tensor(rim.pixels, dtype=uv.dtype)) * normals).sum(1)
        r = moved - torch.as_tensor(lin.target, dtype=uv.dtype)
        region = rho(r * torch.as_tensor(np.sqrt(lin.target_weight), dtype=uv.dtype), 3.0)
        per_point = self.edge_weight * edge + self.region_weight * region
        view = torch.as_tensor(rim.view)
        counts = torch.as_tensor(np.maximum(rim.counts, 1), dtype=uv.dtype)
        per_view = torch.zeros(V, dtype=uv.dtype).index_add(0, view, per_point) / counts
        unseen = torch.as_tensor(rim.counts == 0, dtype=uv.dtype)           # no rim in the view: the worst cost
        per_view = per_view + unseen * (self.edge_weight + self.region_weight)
        total = (per_view * torch.as_tensor(w, dtype=uv.dtype)).sum()
        photometric = np.zeros(V)
        if lin.surface is not None and len(lin.surface):
            per_photo = self.photometric_cost(model_to_world, cameras, lin.surface)
            total = total + (per_photo * torch.as_tensor(w, dtype=uv.dtype)).sum()
            photometric = per_photo.detach().numpy()
        dn, rn = d.detach().numpy(), r.detach().numpy()
        edge_px = np.array([np.median(dn[rim.view == k]) if (rim.view == k).any() else np.nan for k in range(V)])
        region_px = np.array([np.median(np.abs(rn[rim.view == k])) if (rim.view == k).any() else np.nan
                              for k in range(V)])
        near = np.array([np.mean(dn[rim.view == k] <= near_px) if (rim.view == k).any() else 0.0 for k in range(V)])
        return ImageCost(total, per_view.detach().numpy(), edge_px, region_px, near, photometric)

    def photometric_residuals(self, model_to_world, cameras, surface):
        """``(M,)`` torch: each surface point's photograph luminance at its projection minus the
        luminance it predicts (:mod:`mirefine.refine.photometric`)."""
        import torch

        uv, _ = project_rim(surface, model_to_world, cameras)
        seen = sample_bilinear(self._luma.to(uv.dtype), surface.view, np.zeros_like(surface.view), uv)
        return seen - torch.as_tensor(surface.reference, dtype=uv.dtype)

    def photometric_cost(self, model_to_world, cameras, surface):
        """``(V,)`` torch: per view ``photometric_weight`` times the mean ``rho`` of its residuals
        at their scales (0 in a view without the term)."""
        import torch

        e = self.photometric_residuals(model_to_world, cameras, surface)
        V = len(surface.counts)
        robust = rho(e, torch.as_tensor(surface.scale, dtype=e.dtype))
        per = torch.zeros(V, dtype=e.dtype).index_add(0, torch.as_tensor(surface.view), robust)
        return self.photometric_weight * per / torch.as_tensor(np.maximum(surface.counts, 1), dtype=e.dtype)
