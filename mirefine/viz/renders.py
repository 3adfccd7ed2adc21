"""A rendering as a picture: the NOCS image beside the depth image, for a quick look at what
``mirefine render`` produced."""
from __future__ import annotations

import numpy as np

from mirefine.core.io import nocs_to_rgb8


def depth_to_rgb8(depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Depth ``(H, W)`` to an 8-bit gray RGB image: the object's nearest point white, its furthest
    dark gray, the background black (the scale is the object's own depth range)."""
    depth, mask = np.asarray(depth, dtype=np.float64), np.asarray(mask, dtype=bool)
    out = np.zeros(depth.shape, dtype=np.uint8)
    if mask.any():
        near, far = depth[mask].min(), depth[mask].max()
        shade = 1.0 - (depth - near) / max(far - near, 1e-12)          # 1 nearest, 0 furthest
        out[mask] = np.round(64 + 191 * np.clip(shade[mask], 0, 1)).astype(np.uint8)
    return np.repeat(out[..., None], 3, axis=2)


def render_sheet(nocs: np.ndarray, mask: np.ndarray, depth: np.ndarray, gap: int = 4) -> np.ndarray:
    """``NOCS | depth`` side by side, ``(H, 2W + gap, 3)`` uint8 (the gap white)."""
    mask = np.asarray(mask, dtype=bool)
    left, right = nocs_to_rgb8(nocs, mask), depth_to_rgb8(depth, mask)
    spacer = np.full((mask.shape[0], gap, 3), 255, dtype=np.uint8)
    return np.concatenate([left, spacer, right], axis=1)
