"""The group's views cropped for rendering: per view a square crop around the predicted mask,
resampled to the render size, with the crop's intrinsics and the predicted model points.

The renderer never runs at full resolution: every view is cropped around its predicted mask
(:func:`mirefine.core.crop.crop_around_mask`), the crop's intrinsics keep ``fx != fy``, and the
predicted NOCS and mask are resampled with nearest neighbour (never blended across the outline).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mirefine.core.crop import crop_around_mask
from mirefine.core.geometry import Cameras, invert_rigid
from mirefine.refine.loss import symmetric_variants


@dataclass(frozen=True, eq=False)
class CroppedViews:
    """Views cropped for rendering.

    Attributes:
        crops: per view its :class:`mirefine.core.crop.Crop`.
        intrinsics: per view the crop's :class:`mirefine.core.geometry.Intrinsics`.
        points: torch ``(V, H, W, 3)`` predicted model points (de-normalized NOCS, 0 off the
            mask), or ``(S, V, H, W, 3)`` their symmetric variants for a symmetric object.
        mask: torch ``(V, H, W)`` predicted mask in {0, 1}.
        world_to_camera: ``(V, 4, 4)`` the views' extrinsics.
    """

    crops: list
    intrinsics: tuple
    points: object
    mask: object
    world_to_camera: np.ndarray

    def cameras(self) -> Cameras:
        """The crops' cameras in the group's world frame."""
        return Cameras(self.intrinsics, self.world_to_camera)

    def relative_cameras(self, reference: int) -> Cameras:
        """The crops' cameras in the frame of view ``reference``'s camera: ``Xi_ref->f``."""
        w2c = self.world_to_camera
        return Cameras(self.intrinsics, np.stack([w2c[f] @ invert_rigid(w2c[reference]) for f in range(len(w2c))]))


def crop_views(views: Sequence, model, size: int, margin: float, symmetries=None) -> CroppedViews:
    """:class:`CroppedViews` of ``views`` (:class:`mirefine.refine.types.View`) for ``model`` (the
    full model: its box de-normalizes the NOCS): crops of ``size`` pixels, side the mask box's
    longer side times ``1 + margin``; with ``symmetries`` ``(S, 4, 4)`` the points' symmetric
    variants, computed once per group."""
    import torch

    crops, intr, points, masks = [], [], [], []
    for v in views:
        crop = crop_around_mask(v.mask, size, margin)
        crops.append(crop)
        intr.append(crop.intrinsics(v.intrinsics))
        m = crop.sample(np.asarray(v.mask, bool), fill=False)
        n = crop.sample(np.asarray(v.nocs, np.float32), fill=0.0)
        points.append(model.from_nocs(n) * m[..., None])
        masks.append(m)
    pred_points = torch.as_tensor(np.stack(points), dtype=torch.float32)
    if symmetries is not None:
        pred_points = symmetric_variants(pred_points, symmetries)
    return CroppedViews(crops, tuple(intr), pred_points, torch.as_tensor(np.stack(masks), dtype=torch.float32),
                        np.stack([np.asarray(v.world_to_camera, np.float64) for v in views]))
