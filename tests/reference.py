"""Slow, obviously-correct references the fast paths are tested against."""
from __future__ import annotations

import numpy as np

from mirefine.core.geometry import Cameras, invert_rigid
from mirefine.models import ObjectModel


def pixel_rays(cameras: Cameras, view: int):
    """World-space origins and directions (camera z = 1) through every pixel centre of a view."""
    k = cameras.intrinsics[view]
    uv = k.pixel_centres().reshape(-1, 2)
    d_cam = np.stack([(uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy, np.ones(len(uv))], -1)
    c2w = invert_rigid(cameras.world_to_camera[view])
    return np.broadcast_to(c2w[:3, 3], d_cam.shape), d_cam @ c2w[:3, :3].T


def ray_cast(model: ObjectModel, model_to_world, cameras: Cameras, view: int, chunk: int = 2048):
    """Brute-force float64 Moeller-Trumbore over every (pixel, face) pair.

    Returns ``mask (H, W)``, ``nocs (H, W, 3)``, ``depth (H, W)`` (camera z, 0 on background).
    """
    T = np.asarray(model_to_world, dtype=np.float64)
    verts = model.vertices @ T[:3, :3].T + T[:3, 3]
    tri = verts[model.faces]                                          # (F, 3, 3)
    p0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    origins, dirs = pixel_rays(cameras, view)
    n = len(dirs)
    best_t = np.full(n, np.inf)
    best_face = np.full(n, -1)
    best_b = np.zeros((n, 2))
    for s in range(0, n, chunk):
        o, d = origins[s:s + chunk, None, :], dirs[s:s + chunk, None, :]
        pvec = np.cross(d, e2[None])
        det = (e1[None] * pvec).sum(-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tvec = o - p0[None]
            b1 = (tvec * pvec).sum(-1) * inv
            qvec = np.cross(tvec, e1[None])
            b2 = (d * qvec).sum(-1) * inv
            t = (e2[None] * qvec).sum(-1) * inv
        ok = (np.abs(det) > 1e-12) & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 1e-6)
        t = np.where(ok, t, np.inf)
        f = t.argmin(1)
        rows = np.arange(len(f))
        best_t[s:s + chunk] = t[rows, f]
        best_face[s:s + chunk] = np.where(np.isfinite(t[rows, f]), f, -1)
        best_b[s:s + chunk] = np.stack([b1[rows, f], b2[rows, f]], -1)
    k = cameras.intrinsics[view]
    hit = best_face >= 0
    nocs_v = model.nocs[model.faces[np.maximum(best_face, 0)]]        # (n, 3, 3)
    b1, b2 = best_b[:, 0:1], best_b[:, 1:2]
    nocs = (1 - b1 - b2) * nocs_v[:, 0] + b1 * nocs_v[:, 1] + b2 * nocs_v[:, 2]
    nocs[~hit] = 0
    depth = np.where(hit, best_t, 0.0)                                  # dirs have camera z = 1
    shape = (k.height, k.width)
    return hit.reshape(shape), nocs.reshape(shape + (3,)), depth.reshape(shape)


def interior(mask: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood lies entirely inside ``mask``."""
    m = np.pad(mask, 1)
    out = np.ones_like(mask)
    h, w = mask.shape
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            out &= m[dy:dy + h, dx:dx + w]
    return out
