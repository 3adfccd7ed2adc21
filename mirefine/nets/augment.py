"""On-the-fly, seeded augmentation of training crops: colour (saturation, contrast, brightness,
per-channel gain, an optional gamma curve), Gaussian blur, sensor noise, and cut-outs (random
rectangles of random colour that also remove the covered pixels from the target mask: the network
learns to leave occluders out).

Optionally also the **look of the object itself** (:func:`augment_object`), on the target's mask
pixels only: its hue, saturation and per-channel colour, a smoothing of its surface, specular
highlights and patches of other paint. The scanned models' vertex colours are not the real
objects' (the LM-O driller's scan is a grey teal where the real one is a saturated green, its
speckle is not on the real surface), so a network that learns the scans' exact colours meets
objects it has not seen in the photographs. The scans are watertight (no geometric holes); their
holes are in colour (dark or washed-out regions of the scan), which the paint patches cover.
"""
from __future__ import annotations

import numpy as np


def augment(images, masks, nocs, cfg, gen):
    """Augment a batch in place of copies: ``images (B,3,S,S)`` in [0,1], ``masks (B,S,S)``,
    ``nocs (B,S,S,3)``; returns the three."""
    import torch
    import torch.nn.functional as F

    B, _, S, _ = images.shape
    x = images.clone()
    m = masks.clone()

    def u(lo, hi, *shape):
        return lo + (hi - lo) * torch.rand(*shape, generator=gen)

    gray = x.mean(1, keepdim=True)
    x = gray + (x - gray) * u(1 - cfg.saturation, 1 + cfg.saturation, B, 1, 1, 1)
    mean = x.mean((1, 2, 3), keepdim=True)
    x = mean + (x - mean) * u(1 - cfg.contrast, 1 + cfg.contrast, B, 1, 1, 1)
    x = x * u(1 - cfg.brightness, 1 + cfg.brightness, B, 1, 1, 1) * u(0.9, 1.1, B, 3, 1, 1)
    if cfg.gamma > 0:
        g = torch.exp(u(-1.0, 1.0, B, 1, 1, 1) * float(np.log1p(cfg.gamma)))
        x = x.clamp(0, 1) ** g
    blur = torch.rand(B, generator=gen) < cfg.blur_prob
    if blur.any():
        r, k = _gaussian(float(u(cfg.blur_sigma[0], cfg.blur_sigma[1], 1)), x.dtype)
        xb = F.conv2d(F.pad(x[blur], (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1).repeat(3, 1, 1, 1), groups=3)
        xb = F.conv2d(F.pad(xb, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1).repeat(3, 1, 1, 1), groups=3)
        x[blur] = xb
    noise = torch.randn(x.shape, generator=gen) * cfg.noise_std
    if cfg.noise_prob < 1.0:                 # drawn only then: the default keeps earlier runs' random stream
        noise = noise * (torch.rand(B, generator=gen) < cfg.noise_prob).to(x.dtype).view(B, 1, 1, 1)
    x = x + noise
    if object_look_enabled(cfg):
        x = augment_object(x.clamp(0, 1), masks, cfg, gen)
    for b in range(B):
        for _ in range(int(torch.randint(0, cfg.cutouts + 1, (1,), generator=gen))):
            w = int(u(0.1, cfg.cutout_size, 1) * S)
            h = int(u(0.1, cfg.cutout_size, 1) * S)
            x0 = int(torch.randint(0, max(1, S - w), (1,), generator=gen))
            y0 = int(torch.randint(0, max(1, S - h), (1,), generator=gen))
            x[b, :, y0:y0 + h, x0:x0 + w] = torch.rand(3, 1, 1, generator=gen)
            m[b, y0:y0 + h, x0:x0 + w] = False
    return x.clamp(0, 1), m, nocs


def _gaussian(sigma: float, dtype):
    """``(radius, kernel)``: a normalised 1-D Gaussian of ``sigma`` px over ``[-3 sigma, 3 sigma]``."""
    import torch

    r = max(1, int(np.ceil(3 * sigma)))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=dtype) / sigma) ** 2)
    return r, k / k.sum()


def object_look_enabled(cfg) -> bool:
    """Whether any of the object-look settings of ``cfg`` is on (off: no random draws, so the
    augmentation's stream is that of runs made before they existed)."""
    return bool(cfg.object_hue or cfg.object_saturation or cfg.object_gain or cfg.object_blur_prob
                or cfg.object_highlights or cfg.object_patches)


def _hue_rotation(angle_rad):
    """``(B, 3, 3)`` rotations of RGB about the grey axis by ``angle_rad (B,)``: a hue change that
    keeps each pixel's grey level (its mean of R, G, B)."""
    import torch

    c, s = torch.cos(angle_rad), torch.sin(angle_rad)
    k = 1.0 / 3.0
    r = (1.0 / 3.0) ** 0.5
    eye = torch.eye(3, dtype=angle_rad.dtype)
    ones = torch.full((3, 3), k, dtype=angle_rad.dtype)
    cross = torch.tensor([[0.0, -r, r], [r, 0.0, -r], [-r, r, 0.0]], dtype=angle_rad.dtype)
    return c[:, None, None] * (eye - ones) + ones + s[:, None, None] * cross


def augment_object(x, masks, cfg, gen):
    """The object-look part of :func:`augment`: changes ``x (B,3,S,S)`` (in [0,1]) on the pixels of
    ``masks (B,S,S)`` only (the rest of the crop, the mask and the NOCS stay). Per crop, in order:
    a hue rotation up to ``object_hue`` degrees, the saturation scaled log-uniformly within
    ``[1 / (1 + object_saturation), 1 + object_saturation]``, per-channel gains within
    ``1 +- object_gain``; in a share ``object_blur_prob`` a Gaussian smoothing (sigma 1-2.5 px) of
    the object's pixels from the object's own pixels; up to ``object_highlights`` white specular
    spots; up to ``object_patches`` elliptic patches of a flat random colour (paint loss, stickers,
    badly scanned regions); spots and patches are sized by the object's extent in the crop."""
    import torch
    import torch.nn.functional as F

    B, _, S, _ = x.shape
    on = masks[:, None].to(x.dtype)                                         # (B, 1, S, S)

    def u(lo, hi, *shape):
        return lo + (hi - lo) * torch.rand(*shape, generator=gen)

    y = x
    if cfg.object_hue:
        R = _hue_rotation(torch.deg2rad(u(-cfg.object_hue, cfg.object_hue, B)))
        y = torch.einsum("bij,bjhw->bihw", R, y)
    if cfg.object_saturation:
        gray = y.mean(1, keepdim=True)
        a = float(np.log1p(cfg.object_saturation))
        y = gray + (y - gray) * torch.exp(u(-a, a, B, 1, 1, 1))
    if cfg.object_gain:
        y = y * u(1 - cfg.object_gain, 1 + cfg.object_gain, B, 3, 1, 1)
    y = y.clamp(0, 1)
    if cfg.object_blur_prob:
        smooth = torch.rand(B, generator=gen) < cfg.object_blur_prob
        if smooth.any():
            r, k = _gaussian(float(u(1.0, 2.5, 1)), x.dtype)
            k2 = k[:, None] * k[None, :]
            ys, ms = y[smooth] * on[smooth], on[smooth]
            num = F.conv2d(F.pad(ys, (r, r, r, r)), k2.expand(3, 1, -1, -1), groups=3)
            den = F.conv2d(F.pad(ms, (r, r, r, r)), k2.view(1, 1, *k2.shape))
            y[smooth] = num / den.clamp(min=1e-6)          # the object's own pixels only: no background bleeds in
    if not (cfg.object_highlights or cfg.object_patches):
        return x * (1 - on) + y.clamp(0, 1) * on
    yy, xx = torch.meshgrid(torch.arange(S, dtype=x.dtype), torch.arange(S, dtype=x.dtype), indexing="ij")
    for b in range(B):
        pix = torch.nonzero(masks[b])
        if len(pix) == 0:
            continue
        extent = float(len(pix)) ** 0.5                # the object's size in pixels: spots and patches scale with it

        def centre():                                  # a random pixel of the object
            i = int(torch.randint(0, len(pix), (1,), generator=gen))
            return pix[i, 0].to(x.dtype), pix[i, 1].to(x.dtype)

        for _ in range(int(torch.randint(0, cfg.object_highlights + 1, (1,), generator=gen))):
            cy, cx = centre()
            rad = float(u(0.04, 0.12, 1)) * extent
            spot = torch.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * rad ** 2))
            y[b] = y[b] + float(u(0.3, 1.0, 1)) * spot
        for _ in range(int(torch.randint(0, cfg.object_patches + 1, (1,), generator=gen))):
            cy, cx = centre()
            ry, rx = (u(0.08, 0.3, 2) * extent).tolist()
            th = float(u(0.0, float(np.pi), 1))
            dy, dx = yy - cy, xx - cx
            a = (dx * np.cos(th) + dy * np.sin(th)) / rx
            c = (-dx * np.sin(th) + dy * np.cos(th)) / ry
            inside = ((a ** 2 + c ** 2) <= 1.0).to(x.dtype)
            alpha = float(u(0.5, 1.0, 1))
            colour = torch.rand(3, 1, 1, generator=gen) * float(u(0.1, 1.0, 1))     # dark to bright
            y[b] = y[b] * (1 - alpha * inside) + alpha * inside * colour
    return x * (1 - on) + y.clamp(0, 1) * on
