"""The photometric term: the scan's own colours inside the silhouette against the photographs.

The contour terms (:mod:`mirefine.refine.image_terms`) see only where the silhouette lies. A turn
of a bottle about its axis, or a textured face sliding within its own outline, leaves the
silhouette as it is; the scan's colours (LM and LM-O meshes are coloured scans) do not.

At a render (pose ``T0``) visible surface points inside the silhouette, away from its rim, are
sampled evenly (:func:`surface_points`), each with the scan's colour there
(:meth:`mirefine.models.object_model.ObjectModel.colors_at` of the full model, as luminance). The
scan's colours carry the light of the scanning session, the photograph its own light, exposure
and white balance: per view an affine map ``a g + b`` from the scan's luminance ``g`` to the
photograph's (least squares, once reweighted; :func:`fit_gain_bias`) absorbs what is global
about that. Between renders the points and each view's map are fixed; at a pose ``T`` near
``T0`` point ``i`` of view ``k`` has the residual ``I_k(pi_k(T X_i)) - (a_k g_i + b_k)``, ``I_k``
the photograph's luminance blurred by :data:`BLUR` px, through the paper's robust ``rho`` at the
scale ``scale * s_k``, ``s_k`` the robust spread of the photograph's luminance over the view's
points (so that the term is dimensionless: about ``rho(1)`` per point where the texture is
misaligned, 0 where the scan explains the photograph). A view whose scan luminance varies too
little there (standard deviation below ``min_contrast``: no texture to align) gets no photometric
term; one whose fitted gain is not positive (the photograph does not show what
the scan shows) keeps it with the gain 0, so that a pose cannot lower its cost by losing the fit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.refine.contour import evenly_spaced
from mirefine.refine.photo import bilinear_with_gradient

#: The Gaussian blur (crop px) of the photographs' luminance: it widens the term's basin to a few
#: pixels and keeps the bilinear slopes smooth.
BLUR = 1.0
#: Rim distance (crop px) within which no surface point is sampled: near the silhouette the
#: photograph's pixels mix object and background.
RIM_MARGIN = 2


@dataclass(frozen=True, eq=False)
class Surface:
    """The surface points of one render, all views together.

    Attributes:
        view: ``(M,)`` int64, the view of each point.
        points: ``(M, 3)`` float64 model-frame points.
        reference: ``(M,)`` float64, the photograph luminance each point predicts (``a g + b``).
        scale: ``(M,)`` float64, the robust scale of each point's residual (its view's).
        counts: ``(V,)`` points per view that count (0 in a view without the term).
    """

    view: np.ndarray
    points: np.ndarray
    reference: np.ndarray
    scale: np.ndarray
    counts: np.ndarray

    def __len__(self) -> int:
        return len(self.view)


def luminance(rgb) -> np.ndarray:
    """``(..., )`` Rec. 601 luminance of ``rgb`` ``(..., 3)`` in [0, 1]."""
    rgb = np.asarray(rgb, dtype=np.float64)
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


def luminance_maps(rgb: np.ndarray, blur: float = BLUR) -> np.ndarray:
    """``(V, 1, S, S)`` float64: each crop's luminance, blurred by ``blur`` px."""
    import cv2

    out = np.empty((len(rgb), 1) + rgb.shape[1:3])
    for k in range(len(rgb)):
        gray = luminance(rgb[k]).astype(np.float32)
        out[k, 0] = cv2.GaussianBlur(gray, (0, 0), blur, borderType=cv2.BORDER_REPLICATE) if blur > 0 else gray
    return out


def surface_points(masks: np.ndarray, points: np.ndarray, max_per_view: int, margin: int = RIM_MARGIN) -> tuple:
    """``(view (M,), points (M, 3), pixels (M, 2))``: per view at most ``max_per_view`` pixels of
    ``masks`` ``(V, H, W)`` at least ``margin`` px inside the silhouette, evenly spaced in raster
    order, with their rendered model points ``points`` ``(V, H, W, 3)``."""
    import cv2

    views, pts, pix = [], [], []
    kernel = np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)
    for k in range(len(masks)):
        inner = cv2.erode(np.asarray(masks[k], np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
        rows, cols = evenly_spaced(*np.nonzero(inner), max_per_view)
        views.append(np.full(len(rows), k, dtype=np.int64))
        pts.append(points[k, rows, cols])
        pix.append(np.stack([cols, rows], axis=1).astype(np.float64))
    return (np.concatenate(views), np.concatenate(pts).reshape(-1, 3).astype(np.float64),
            np.concatenate(pix).reshape(-1, 2))


def fit_gain_bias(scan: np.ndarray, photo: np.ndarray) -> tuple[float, float]:
    """``(a, b)`` with ``photo ~ a scan + b``: least squares, then once more with Huber weights
    at 1.5 times the first fit's robust residual scale (highlights, occluders and misaligned
    pixels count less)."""
    A = np.stack([scan, np.ones_like(scan)], 1)
    w = np.ones_like(scan)
    coef = np.zeros(2)
    for _ in range(2):
        sw = np.sqrt(w)
        coef = np.linalg.lstsq(A * sw[:, None], photo * sw, rcond=None)[0]
        r = np.abs(photo - A @ coef)
        k = 1.5 * max(1.4826 * float(np.median(r)), 1e-6)
        w = np.where(r <= k, 1.0, k / np.maximum(r, 1e-12))
    return float(coef[0]), float(coef[1])


class SurfaceColours:
    """The scan's luminance at model points (``color_model``'s vertex colours,
    :meth:`mirefine.models.object_model.ObjectModel.colors_at`); ``available`` is False for a
    model without colours (or none)."""

    def __init__(self, color_model):
        self.model = color_model

    @property
    def available(self) -> bool:
        return self.model is not None and self.model.colors is not None

    def at(self, points: np.ndarray) -> np.ndarray:
        return luminance(self.model.colors_at(points))


#: The floor of a view's photograph spread ``s_k`` (luminance), against a flat photograph's noise.
MIN_SPREAD = 0.01


def linearize_surface(masks, points, colours: SurfaceColours, photo_luma: np.ndarray, max_per_view: int,
                      min_contrast: float, scale: float = 1.0) -> Surface:
    """The :class:`Surface` of a render (``masks`` ``(V, H, W)``, ``points`` ``(V, H, W, 3)``) on
    the photographs' luminance ``photo_luma`` ``(V, 1, H, W)`` (module docstring)."""
    view, X, pixels = surface_points(masks, points, max_per_view)
    V = len(masks)
    counts = np.zeros(V, dtype=np.int64)
    reference = np.zeros(len(view))
    spread = np.ones(len(view))
    keep = np.zeros(len(view), dtype=bool)
    if len(view):
        g = colours.at(X)
        seen, _ = bilinear_with_gradient(photo_luma, view, np.zeros_like(view), pixels)
        for k in range(V):
            idx = np.flatnonzero(view == k)
            if len(idx) < 10 or float(np.std(g[idx])) < min_contrast:
                continue
            a, b = fit_gain_bias(g[idx], seen[idx])
            if not (np.isfinite(a) and np.isfinite(b)):
                continue
            if a <= 0:
                a, b = 0.0, float(np.median(seen[idx]))
            reference[idx] = a * g[idx] + b
            spread[idx] = scale * max(1.4826 * float(np.median(np.abs(seen[idx] - np.median(seen[idx])))), MIN_SPREAD)
            keep[idx] = True
            counts[k] = len(idx)
    return Surface(view[keep], X[keep], reference[keep], spread[keep], counts)
