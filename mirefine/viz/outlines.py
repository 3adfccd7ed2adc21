"""Model outlines over images (the paper's Fig. 2 style): masks rendered at poses, their contours, zoomed views."""
from __future__ import annotations

import numpy as np

GREEN = (0, 200, 0)      # ground truth (RGB)


BLUE = (40, 90, 255)     # estimate (RGB)


def outline(mask: np.ndarray) -> list:
    """OpenCV contours of a boolean mask."""
    import cv2

    contours, _ = cv2.findContours(np.asarray(mask, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return contours


def zoom(image: np.ndarray, mask: np.ndarray, margin: float = 0.6, size: int = 320) -> np.ndarray:
    """The square region around ``mask`` (grown by ``margin``) resized to ``size`` px (nearest)."""
    import cv2

    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return cv2.resize(image, (size, size), interpolation=cv2.INTER_NEAREST)
    side = int(max(np.ptp(rows), np.ptp(cols)) * (1 + 2 * margin)) + 2
    cy, cx = int(rows.mean()), int(cols.mean())
    pad = np.pad(image, ((side, side), (side, side), (0, 0)), mode="edge")
    region = pad[cy + side - side // 2: cy + side + side // 2, cx + side - side // 2: cx + side + side // 2]
    return cv2.resize(region, (size, size), interpolation=cv2.INTER_NEAREST)


def draw_outlines(image_rgb: np.ndarray, masks_and_colors, thickness: int = 2) -> np.ndarray:
    """Draw each mask's outline in its RGB color on a copy of ``image_rgb`` (uint8)."""
    import cv2

    out = np.ascontiguousarray(image_rgb.copy())
    for mask, color in masks_and_colors:
        cv2.drawContours(out, outline(mask), -1, tuple(int(c) for c in color), thickness, lineType=cv2.LINE_AA)
    return out


def labelled(image_rgb: np.ndarray, lines, color=(255, 255, 255)) -> np.ndarray:
    """A copy of ``image_rgb`` with ``lines`` of text (a string or a list) in its top-left corner,
    on a dark band so that they stay readable over any image. ``color``: one RGB for every line
    or one per line."""
    import cv2

    lines = [lines] if isinstance(lines, str) else list(lines)
    colors = [color] * len(lines) if np.ndim(color) == 1 else list(color)
    out = np.ascontiguousarray(image_rgb.copy())
    font, scale, step = cv2.FONT_HERSHEY_SIMPLEX, 0.55, 20
    if lines:
        width = max(cv2.getTextSize(t, font, scale, 1)[0][0] for t in lines) + 12
        band = out[:step * len(lines) + 8, :width]
        band[:] = (0.45 * band).astype(np.uint8)                    # darken, keep the image visible
    for k, (text, c) in enumerate(zip(lines, colors)):
        cv2.putText(out, text, (6, 20 + step * k), font, scale, tuple(int(v) for v in c), 1, cv2.LINE_AA)
    return out


def full_masks(model, model_to_camera: np.ndarray, intrinsics, renderer=None) -> np.ndarray:
    """``(V, H, W)`` full-image masks of ``model`` at each view's model-to-camera pose
    (``renderer``: a full-size :class:`MitsubaRenderer` of ``model`` to reuse)."""
    import torch

    from mirefine.core.geometry import Cameras
    from mirefine.render import MitsubaRenderer

    intrinsics = tuple(intrinsics)
    r = renderer or MitsubaRenderer(model, intrinsics[0].width, intrinsics[0].height)
    out = []
    with torch.no_grad():
        for T, k in zip(model_to_camera, intrinsics):
            out.append(r.render(T, Cameras.single(k)).mask[0].numpy() > 0.5)
    return np.stack(out)


def projected_silhouette(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, model_to_camera: np.ndarray,
                         size: tuple, offset=(0.0, 0.0), scale: float = 1.0) -> np.ndarray:
    """``(h, w)`` boolean silhouette of a mesh at a pose: the union of its projected triangles
    (a closed mesh's silhouette needs no depth test), each filled by OpenCV at a quarter-pixel, in the
    crop of ``size`` ``(w, h)`` whose first pixel is the image's pixel ``offset`` ``(x0, y0)``,
    zoomed by ``scale`` (as ``cv2.resize`` maps pixel centres: ``u' = (u - x0 + 0.5) * scale - 0.5``):
    a thumbnail's outline without rendering the whole image. Triangles with a vertex behind the
    camera (z <= 1e-6) are left out."""
    import cv2

    w, h = int(size[0]), int(size[1])
    T = np.asarray(model_to_camera, np.float64)
    cam = np.asarray(vertices, np.float64) @ T[:3, :3].T + T[:3, 3]
    z = cam[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    K = np.asarray(K, np.float64)
    uv = np.stack([K[0, 0] * cam[:, 0] / zs + K[0, 2], K[1, 1] * cam[:, 1] / zs + K[1, 2]], 1)
    uv = (uv - np.asarray(offset, np.float64) + 0.5) * scale - 0.5
    tri = np.asarray(faces)[front[np.asarray(faces)].all(1)]
    mask = np.zeros((h, w), np.uint8)
    if len(tri):
        pts = np.round(uv[tri] * 4).clip(-1 << 20, 1 << 20).astype(np.int32)      # (F, 3, 2), 2 bits of fraction
        keep = ((pts[..., 0].max(1) >= 0) & (pts[..., 0].min(1) < 4 * w) &
                (pts[..., 1].max(1) >= 0) & (pts[..., 1].min(1) < 4 * h))
        for p in pts[keep]:              # one by one: fillPoly's even-odd rule would cut overlaps out
            cv2.fillConvexPoly(mask, p, 1, lineType=cv2.LINE_8, shift=2)
    return mask.astype(bool)
