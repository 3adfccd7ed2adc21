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
# # Multi-view pose refinement, step by step
#
# Four synthetic views of the bundled object with network-like corrupted NOCS predictions; PnP per view, the reference-frame choice, the robust multi-view refinement, and pictures of each step (ground truth green, estimate blue).

# %%
import pathlib
import tempfile

import numpy as np
from IPython.display import Image, display

from mirefine.core.io import nocs_to_rgb8, save_png
from mirefine.core.threads import torch_threads
from mirefine.eval.metrics import add
from mirefine.models import default_model
from mirefine.refine.config import RefineConfig
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import views_from_arrays
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
from mirefine.viz.outlines import BLUE, GREEN, draw_outlines, full_masks, zoom

out = pathlib.Path(tempfile.mkdtemp(prefix='mirefine-nb-'))
model = default_model()

# %% [markdown]
# ## 1. Data: cameras, truth, corrupted predictions
# Per-pixel NOCS noise of 8 mm (as the demo), a smooth distortion, outlier blobs, an occluder and mask
# errors, seeded: each view's PnP and the start of the refinement both have work left for the refinement.

# %%
scenario = make_scenario(model, CameraRig(views=4), Corruption(noise=8.0), seed=6)
tiles = [np.concatenate([nocs_to_rgb8(scenario.pred_nocs[i], scenario.pred_mask[i]),
                         nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i])], 0) for i in range(4)]
display(Image(filename=str(save_png(out / 'predictions.png', np.concatenate(tiles, 1)[::2, ::2]))))

# %% [markdown]
# ## 2. PnP per view, the start, the refinement
# The start is the start contest's winner: each view's own PnP pose or the group's joint PnP.

# %%
refiner = MultiViewRefiner(model, RefineConfig())
with torch_threads(1):
    result = refiner.refine(views_from_arrays(scenario.pred_nocs, scenario.pred_mask, scenario.cameras))
print('start:', result.reference_choice.source, '| reference view', result.reference)


def add_pct(P, i):
    gt = scenario.gt_poses[i]
    return 100 * add(P[:3, :3], P[:3, 3], gt[:3, :3], gt[:3, 3], model.vertices) / model.diameter


for i in range(4):
    print(f'view {i}: ADD (% of the diameter) PnP {add_pct(result.initial_poses[i], i):5.1f}, '
          f'start {add_pct(result.start_poses[i], i):5.1f}, refined {add_pct(result.poses[i], i):5.1f}')
assert all(add_pct(result.poses[i], i) < 10 for i in range(4))
assert all(add_pct(result.poses[i], i) < add_pct(result.start_poses[i], i) for i in range(4))

# %% [markdown]
# ## 3. Pictures: one column per view; PnP (top), start (middle) and refined (bottom) outlines
# Ground truth green, estimate blue.

# %%
intr = scenario.cameras.intrinsics
stages = [full_masks(model, np.stack(P), intr) for P in (result.initial_poses, result.start_poses, result.poses)]
columns = []
for i in range(4):
    bg = (0.35 * nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i]) + 40).astype(np.uint8)
    both = scenario.gt_mask[i] | stages[1][i] | stages[2][i]
    columns.append(np.concatenate([zoom(draw_outlines(bg, [(scenario.gt_mask[i], GREEN), (m[i], BLUE)], 1), both, size=200)
                                   for m in stages], 0))
display(Image(filename=str(save_png(out / 'overlays.png', np.concatenate(columns, 1)))))

# %% [markdown]
# ## 4. Convergence
# The paper's loss is not comparable across iterations (its scale c follows the residuals); the median 3D
# residual and the reference view's ADD are.

# %%
print('median residual (mm) every 10 iterations:', np.round(result.residual_history[::10], 2))
print('ADD of the reference view (%) every 10 iterations:',
      np.round([add_pct(P, result.reference) for P in result.pose_history[::10]], 2))
assert result.residual_history[-1] < result.residual_history[0]
