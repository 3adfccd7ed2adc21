"""A soft rasterizer in PyTorch (Liu et al., ICCV 2019, "Soft Rasterizer"): the baseline the
paper used (SoftRas), with the Mitsuba renderer's interface and outputs.

Per view, every face is projected with the view's pinhole K (fx != fy fine) and meets the
pixels inside its 2D bounding box grown by the distance at which its coverage falls below
``eps`` (memory-aware: a dense pixel x face evaluation took seconds and gigabytes per view in
a prototype). For each (pixel, face) pair, at the pixel centre:

* coverage ``D = sigmoid(s * d^2 / sigma)``, ``d`` the distance to the triangle in pixels,
  ``s = +1`` inside and -1 outside;
* perspective-correct barycentrics (screen barycentrics clamped to the triangle, divided by
  the vertices' depths, renormalized), which interpolate NOCS and give the depth;
* depth-aware soft aggregation: ``w_j = D_j exp(zn_j / gamma) / (sum_k D_k exp(zn_k / gamma) +
  exp(eps_b / gamma))`` with ``zn = (z_far - z) / (z_far - z_near)`` (nearer is larger) and the
  background term ``eps_b``;
* silhouette ``1 - prod_j (1 - D_j)``.

Outputs (as :class:`mirefine.render.RenderOutput`): ``mask`` = the silhouette (soft, with
gradient); ``nocs`` and ``depth`` = the face-weighted averages ``sum_j w_j x_j / sum_j w_j``
(normalized without the background weight, so NOCS are not pulled towards the background colour
at soft edges; the loss multiplies by the mask anyway), 0 where no face reaches.

Per-pair coefficients live in separate tensors: slicing them out of one packed tensor made
backward about 10x slower in a prototype.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras
from mirefine.models import ObjectModel
from mirefine.render.renderer import (
    DEFAULT_SIZE,
    RenderOutput,
    _check_pose_tensor,
    check_image_size,
)


@dataclass(frozen=True)
class SoftRasConfig:
    """Settings of the soft rasterizer.

    Attributes:
        sigma: sharpness of the coverage sigmoid, in squared pixels (smaller is sharper; at
            0.05 the silhouette matches Mitsuba's mask with IoU > 0.98 and refinement was most
            accurate: median translation error 0.9 mm vs 1.5 mm at 0.3 on 6 four-view ape groups).
        gamma: sharpness of the depth aggregation (smaller: the nearest face wins).
        eps: coverage below this is cut off (sets the bounding-box growth).
        background_eps: the background term of the aggregation.
        z_near, z_far: depth range for the normalized depth; None: from the posed vertices of
            each render, treated as constants (the aggregation is invariant to a common shift
            of the depths, not to their scale: set both for exact derivatives, e.g. gradcheck).
    """

    sigma: float = 0.05
    gamma: float = 1e-3
    eps: float = 1e-3
    background_eps: float = 1e-3
    z_near: float | None = None
    z_far: float | None = None

    def __post_init__(self):
        for name in ("sigma", "gamma", "eps", "background_eps"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"SoftRasConfig.{name} must be > 0, got {v!r}")
        if self.eps >= 0.5:
            raise InputError(f"SoftRasConfig.eps must be < 0.5, got {self.eps}")

    @property
    def cutoff(self) -> float:
        """Distance (px) beyond which the coverage of a pixel outside a face is below ``eps``."""
        return math.sqrt(self.sigma * math.log((1.0 - self.eps) / self.eps))


class SoftRasRenderer:
    """Differentiable soft rasterizer with the interface of :class:`MitsubaRenderer`.

    Args:
        model: the object (decimate it first for speed).
        width, height: image size of every view.
        config: :class:`SoftRasConfig`.
        dtype: ``torch.float32`` (default) or ``torch.float64`` (gradcheck).
    """

    def __init__(self, model: ObjectModel, width: int = DEFAULT_SIZE, height: int = DEFAULT_SIZE,
                 config: SoftRasConfig = SoftRasConfig(), dtype=None):
        import torch

        if not isinstance(model, ObjectModel):
            raise InputError(f"model must be an ObjectModel, got {type(model).__name__}")
        check_image_size(width, height)
        self.model = model
        self.width, self.height = int(width), int(height)
        self.config = config
        self.dtype = torch.float32 if dtype is None else dtype
        self._vertices64 = torch.as_tensor(np.array(model.vertices), dtype=torch.float64)     # made once
        self._faces = torch.as_tensor(np.array(model.faces), dtype=torch.long)
        self._nocs = torch.as_tensor(np.array(model.nocs), dtype=self.dtype)
        self._winding = _outward_winding(model)

    def check_cameras(self, cameras: Cameras) -> None:
        if not isinstance(cameras, Cameras):
            raise InputError(f"cameras must be a mirefine.core.geometry.Cameras, got {type(cameras).__name__}")
        if cameras.width != self.width or cameras.height != self.height:
            raise InputError(f"cameras are {cameras.width}x{cameras.height} px but this renderer renders "
                             f"{self.width}x{self.height}")

    def render(self, model_to_world, cameras: Cameras) -> RenderOutput:
        """Render NOCS, soft mask and depth of the object at ``model_to_world`` in every view."""
        import torch

        self.check_cameras(cameras)
        T = _check_pose_tensor(model_to_world)
        v = self._vertices64 if T.dtype == torch.float64 else self._vertices64.to(T.dtype)
        world = (v @ T[:3, :3].transpose(0, 1) + T[:3, 3]).to(self.dtype)
        outs = [self._render_view(world, cameras.intrinsics_array()[i], cameras.world_to_camera[i])
                for i in range(len(cameras))]
        return RenderOutput(nocs=torch.stack([o[0] for o in outs]), mask=torch.stack([o[1] for o in outs]),
                            depth=torch.stack([o[2] for o in outs]))

    # ---------------------------------------------------------------------- one view
    def _render_view(self, world, intr, w2c):
        import torch

        cfg = self.config
        H, W = self.height, self.width
        dt = self.dtype
        R = torch.tensor(np.array(w2c[:3, :3]), dtype=dt)
        t = torch.tensor(np.array(w2c[:3, 3]), dtype=dt)
        cam = world @ R.transpose(0, 1) + t
        z = cam[:, 2]
        fx, fy, cx, cy = (float(x) for x in intr)
        zc = z.clamp(min=1e-6)
        u = fx * cam[:, 0] / zc + cx
        vv = fy * cam[:, 1] / zc + cy
        f = self._faces
        # faces fully in front of the camera and facing it (closed meshes: back faces are hidden;
        # OpenCV image coordinates, y down: counter-clockwise in the model = negative screen area)
        with torch.no_grad():
            su = (u[f[:, 1]] - u[f[:, 0]]) * (vv[f[:, 2]] - vv[f[:, 0]]) - (u[f[:, 2]] - u[f[:, 0]]) * (vv[f[:, 1]] - vv[f[:, 0]])
        front = (z[f] > 1e-6).all(1) & (su * self._winding > 0)
        if not bool(front.any()):
            zeros = world.new_zeros((H, W))
            return world.new_zeros((H, W, 3)), zeros + world.sum() * 0, zeros
        f = f[front]
        u0, u1, u2 = u[f[:, 0]], u[f[:, 1]], u[f[:, 2]]
        v0, v1, v2 = vv[f[:, 0]], vv[f[:, 1]], vv[f[:, 2]]
        z0, z1, z2 = z[f[:, 0]], z[f[:, 1]], z[f[:, 2]]
        # per-face bounding boxes grown by the cut-off, clipped to the image (integer pixel centres)
        grow = cfg.cutoff
        with torch.no_grad():
            # pixel centres (integers) inside the grown box
            umin = torch.ceil(torch.minimum(torch.minimum(u0, u1), u2) - grow).clamp(0, W - 1).long()
            umax = torch.floor(torch.maximum(torch.maximum(u0, u1), u2) + grow).clamp(0, W - 1).long()
            vmin = torch.ceil(torch.minimum(torch.minimum(v0, v1), v2) - grow).clamp(0, H - 1).long()
            vmax = torch.floor(torch.maximum(torch.maximum(v0, v1), v2) + grow).clamp(0, H - 1).long()
            on = (torch.maximum(torch.maximum(u0, u1), u2) + grow >= 0) & (torch.minimum(torch.minimum(u0, u1), u2) - grow <= W - 1) \
                & (torch.maximum(torch.maximum(v0, v1), v2) + grow >= 0) & (torch.minimum(torch.minimum(v0, v1), v2) - grow <= H - 1)
            bw = (umax - umin + 1).clamp(min=0) * on
            bh = (vmax - vmin + 1).clamp(min=0) * on
            counts = bw * bh
            face_of_pair = torch.repeat_interleave(torch.arange(len(f)), counts)
            start = torch.cumsum(counts, 0) - counts
            local = torch.arange(int(counts.sum())) - start[face_of_pair]
            pu = umin[face_of_pair] + local % bw[face_of_pair]
            pv = vmin[face_of_pair] + local // bw[face_of_pair]
        if face_of_pair.numel() == 0:
            zeros = world.new_zeros((H, W))
            return world.new_zeros((H, W, 3)), zeros + world.sum() * 0, zeros
        k = face_of_pair
        px, py = pu.to(dt), pv.to(dt)
        ax, ay, bx, by, qx, qy = u0[k], v0[k], u1[k], v1[k], u2[k], v2[k]
        grow = cfg.cutoff
        # screen-space barycentrics
        area = (bx - ax) * (qy - ay) - (qx - ax) * (by - ay)
        area = torch.where(area.abs() < 1e-12, torch.full_like(area, 1e-12), area)
        w1 = ((px - ax) * (qy - ay) - (qx - ax) * (py - ay)) / area
        w2 = ((bx - ax) * (py - ay) - (px - ax) * (by - ay)) / area
        w0 = 1.0 - w1 - w2
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        # squared distance to the triangle: min over the three edges (0 inside)
        d2 = torch.minimum(torch.minimum(_seg_d2(px, py, ax, ay, bx, by), _seg_d2(px, py, bx, by, qx, qy)),
                           _seg_d2(px, py, qx, qy, ax, ay))
        # drop the pairs beyond the cut-off (the box corners) before the costlier steps
        with torch.no_grad():
            keep = torch.nonzero(inside | (d2 < grow * grow)).squeeze(1)
        k, pu, pv, px, py = k[keep], pu[keep], pv[keep], px[keep], py[keep]
        d2, inside, w0, w1, w2 = d2[keep], inside[keep], w0[keep], w1[keep], w2[keep]
        sign = torch.where(inside, torch.ones_like(d2), -torch.ones_like(d2))
        D = torch.sigmoid(sign * d2 / cfg.sigma)
        # perspective-correct barycentrics of the clamped screen barycentrics
        c0, c1, c2 = w0.clamp(0, 1), w1.clamp(0, 1), w2.clamp(0, 1)
        s = (c0 + c1 + c2).clamp(min=1e-12)
        c0, c1, c2 = c0 / s, c1 / s, c2 / s
        iz0, iz1, iz2 = c0 / z0[k], c1 / z1[k], c2 / z2[k]
        izs = iz0 + iz1 + iz2
        depth = 1.0 / izs
        b0, b1, b2 = iz0 / izs, iz1 / izs, iz2 / izs
        n = self._nocs
        fk = f[k]
        nocs = b0[:, None] * n[fk[:, 0]] + b1[:, None] * n[fk[:, 1]] + b2[:, None] * n[fk[:, 2]]
        # aggregation over the pairs of each pixel
        pix = pv * W + pu
        zn_near = float(z.detach().min()) if cfg.z_near is None else cfg.z_near
        zn_far = float(z.detach().max()) if cfg.z_far is None else cfg.z_far
        span = max(zn_far - zn_near, 1e-6)
        zn = (zn_far - depth) / span
        logit = zn / cfg.gamma
        with torch.no_grad():
            top = torch.full((H * W,), cfg.background_eps / cfg.gamma, dtype=dt)
            top = top.scatter_reduce(0, pix, logit.detach(), reduce="amax", include_self=True)
        e = D * torch.exp(logit - top[pix])
        weight_sum = world.new_zeros(H * W).index_add(0, pix, e)
        nocs_sum = world.new_zeros((H * W, 3)).index_add(0, pix, e[:, None] * nocs)
        depth_sum = world.new_zeros(H * W).index_add(0, pix, e * depth)
        log_keep = world.new_zeros(H * W).index_add(0, pix, torch.log1p(-D.clamp(max=1 - 1e-7)))
        mask = 1.0 - torch.exp(log_keep)
        safe = weight_sum.clamp(min=1e-30)
        has = weight_sum > 0
        nocs_img = torch.where(has[:, None], nocs_sum / safe[:, None], torch.zeros_like(nocs_sum))
        depth_img = torch.where(has, depth_sum / safe, torch.zeros_like(depth_sum))
        return nocs_img.reshape(H, W, 3), mask.reshape(H, W), depth_img.reshape(H, W)


def _outward_winding(model: ObjectModel) -> float:
    """+1 or -1: the sign of the screen-space area (OpenCV pixels) of faces seen from outside.

    For a mesh whose faces are counter-clockwise seen from outside (normals ``(b-a) x (c-a)``
    outward), a face seen from outside appears clockwise in the y-down image, i.e. with
    negative signed area; a mesh wound the other way gets +1. Decided by the signed volume.
    """
    v = model.vertices
    f = model.faces
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    volume = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0
    return -1.0 if volume >= 0 else 1.0


def _seg_d2(px, py, ax, ay, bx, by):
    """Squared distance from points to segments a-b."""
    dx, dy = bx - ax, by - ay
    L = (dx * dx + dy * dy).clamp(min=1e-12)
    t = (((px - ax) * dx + (py - ay) * dy) / L).clamp(0, 1)
    ex, ey = ax + t * dx - px, ay + t * dy - py
    return ex * ex + ey * ey
