# ---
# jupyter:
#   jupytext:
#     notebook_metadata_filter: mirefine
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Rendering NOCS with Mitsuba 3 and differentiating through it
#
# The renderer takes an object pose (torch, may require grad) and a set of calibrated views, renders NOCS, mask and depth for all views in one Mitsuba launch, and returns torch tensors whose gradients reach the pose through `dr.wrap`.

# %%
import numpy as np
import torch

from mirefine.core.geometry import Cameras, Intrinsics, look_at, rigid
from mirefine.core.threads import torch_threads
from mirefine.models import default_model
from mirefine.render import MitsubaRenderer

model = default_model()
print(model, 'box', model.bbox_size, 'mm')

# %%
# four views on a ring around the object, fx != fy like a real camera
K = Intrinsics(300.0, 301.2, 63.5, 64.1, 128, 128)
eyes = [300 * np.array([np.cos(a), np.sin(a), 0.5]) for a in np.linspace(0, 2 * np.pi, 4, endpoint=False)]
cameras = Cameras((K,) * 4, np.stack([look_at(e, np.zeros(3), up=(0, 0, 1)) for e in eyes]))
renderer = MitsubaRenderer(model, 128, 128)
T_true = torch.as_tensor(rigid(np.eye(3), -model.center))
target = renderer.render(T_true, cameras)
print('object pixels per view:', target.mask.sum((1, 2)).tolist())

# %% [markdown]
# Recover a translation offset by gradient descent on the masked NOCS error (the full refiner, with rotation and the robust loss, lives in `mirefine.refine`).

# %%
offset = torch.tensor([4.0, -3.0, 5.0], dtype=torch.float64, requires_grad=True)
opt = torch.optim.Adam([offset], lr=0.5)
with torch_threads(1):
    for it in range(60):
        T = T_true.clone()
        T[:3, 3] = T_true[:3, 3] + offset
        out = renderer.render(T, cameras)
        both = out.mask * target.mask
        err = ((out.points(model) - target.points(model)).norm(dim=-1) * both).sum() / both.sum()
        opt.zero_grad(); err.backward(); opt.step()
print('remaining offset (mm):', offset.detach().numpy().round(3))
assert offset.detach().norm() < 1.0
