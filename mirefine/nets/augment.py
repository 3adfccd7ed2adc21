"""On-the-fly, seeded augmentation of training crops: colour (saturation, contrast, brightness,
per-channel gain, an optional gamma curve), Gaussian blur, sensor noise, and cut-outs (random
rectangles of random colour that also remove the covered pixels from the target mask: the network
learns to leave occluders out).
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
        sigma = float(u(cfg.blur_sigma[0], cfg.blur_sigma[1], 1))
        r = max(1, int(np.ceil(3 * sigma)))
        k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=x.dtype) / sigma) ** 2)
        k = k / k.sum()
        xb = F.conv2d(F.pad(x[blur], (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1).repeat(3, 1, 1, 1), groups=3)
        xb = F.conv2d(F.pad(xb, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1).repeat(3, 1, 1, 1), groups=3)
        x[blur] = xb
    noise = torch.randn(x.shape, generator=gen) * cfg.noise_std
    if cfg.noise_prob < 1.0:                 # drawn only then: the default keeps earlier runs' random stream
        noise = noise * (torch.rand(B, generator=gen) < cfg.noise_prob).to(x.dtype).view(B, 1, 1, 1)
    x = x + noise
    for b in range(B):
        for _ in range(int(torch.randint(0, cfg.cutouts + 1, (1,), generator=gen))):
            w = int(u(0.1, cfg.cutout_size, 1) * S)
            h = int(u(0.1, cfg.cutout_size, 1) * S)
            x0 = int(torch.randint(0, max(1, S - w), (1,), generator=gen))
            y0 = int(torch.randint(0, max(1, S - h), (1,), generator=gen))
            x[b, :, y0:y0 + h, x0:x0 + w] = torch.rand(3, 1, 1, generator=gen)
            m[b, y0:y0 + h, x0:x0 + w] = False
    return x.clamp(0, 1), m, nocs
