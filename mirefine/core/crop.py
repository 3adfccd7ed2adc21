"""Square crops around the predicted mask, resampled to the render resolution.

A crop is the square ``[x0, x0 + side] x [y0, y0 + side]`` in continuous full-image coordinates
(pixel edges: the left edge of pixel 0 is -0.5), resampled to ``size x size`` pixels. Output
pixel ``u'`` samples the full image at ``u = x0 + (u' + 0.5) * side / size``; the crop's
intrinsics follow from :meth:`mirefine.core.geometry.Intrinsics.crop`, so a render with them lands
exactly on the resampled maps. Maps are resampled with nearest neighbour (NOCS and masks must
not be blended across the object's outline).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics


@dataclass(frozen=True)
class Crop:
    """A square crop: top-left edge ``(x0, y0)`` and ``side`` in full-image px, ``size`` output px."""

    x0: float
    y0: float
    side: float
    size: int

    @property
    def scale(self) -> float:
        """Full-image pixels per crop pixel."""
        return self.side / self.size

    def intrinsics(self, full: Intrinsics) -> Intrinsics:
        return full.crop(self.x0, self.y0, self.side, self.side, self.size, self.size)

    def sample_coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        """Full-image (u, v) of every output pixel centre, each ``(size, size)``."""
        c = self.x0 + (np.arange(self.size) + 0.5) * self.scale
        r = self.y0 + (np.arange(self.size) + 0.5) * self.scale
        return np.meshgrid(c, r)

    def sample(self, image: np.ndarray, fill=0) -> np.ndarray:
        """Nearest-neighbour resampling of ``image`` (H, W, ...) into the crop; outside -> ``fill``."""
        image = np.asarray(image)
        h, w = image.shape[:2]
        u, v = self.sample_coordinates()
        col = np.floor(u + 0.5).astype(np.int64)
        row = np.floor(v + 0.5).astype(np.int64)
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        out = np.full((self.size, self.size) + image.shape[2:], fill, dtype=image.dtype)
        out[inside] = image[row[inside], col[inside]]
        return out

    def paste(self, values: np.ndarray, width: int, height: int, fill=0) -> np.ndarray:
        """The inverse of :meth:`sample`: a ``(height, width, ...)`` image in which every pixel
        inside the crop takes its nearest crop pixel of ``values`` ``(size, size, ...)``; ``fill``
        elsewhere."""
        values = np.asarray(values)
        out = np.full((height, width) + values.shape[2:], fill, dtype=values.dtype)
        s = self.scale
        u0, v0 = int(np.ceil(self.x0)), int(np.ceil(self.y0))
        u1, v1 = int(np.floor(self.x0 + self.side)), int(np.floor(self.y0 + self.side))
        us, vs = np.arange(max(u0, 0), min(u1, width - 1) + 1), np.arange(max(v0, 0), min(v1, height - 1) + 1)
        if len(us) and len(vs):
            cu = np.clip(np.floor((us - self.x0) / s).astype(int), 0, self.size - 1)
            cv = np.clip(np.floor((vs - self.y0) / s).astype(int), 0, self.size - 1)
            out[np.ix_(vs, us)] = values[np.ix_(cv, cu)]
        return out

    def sample_bilinear(self, image: np.ndarray) -> np.ndarray:
        """Bilinear resampling of an image (H, W[, C]) into the crop (for RGB; the border repeats)."""
        import cv2

        s = self.scale
        A = np.array([[s, 0, self.x0 + 0.5 * s], [0, s, self.y0 + 0.5 * s]])       # crop pixel -> image coordinate
        return cv2.warpAffine(np.ascontiguousarray(image), A, (self.size, self.size),
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)


def crop_around_mask(mask: np.ndarray, size: int = 128, margin: float = 0.25, min_side: float = 16.0) -> Crop | None:
    """The square crop centred on the mask's bounding box, its side the box's longer side times
    ``1 + margin``; None for an empty mask."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise InputError(f"mask must be 2D (H, W), got shape {mask.shape}")
    if margin < 0:
        raise InputError(f"margin must be >= 0, got {margin}")
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return None
    c0, c1, r0, r1 = cols.min(), cols.max(), rows.min(), rows.max()
    side = max(float(max(c1 - c0 + 1, r1 - r0 + 1)) * (1.0 + margin), min_side)
    cx, cy = 0.5 * (c0 + c1), 0.5 * (r0 + r1)          # centre of the box (pixel-centre coords)
    return Crop(cx - 0.5 * side, cy - 0.5 * side, side, int(size))


def box_iou(a, b) -> float:
    """IoU of two boxes ``(x0, y0, x1, y1)``."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0
