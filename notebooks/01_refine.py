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
# Noise, a smooth distortion, outlier blobs, an occluder and mask errors, seeded.

# %%
scenario = make_scenario(model, CameraRig(views=4), Corruption(), seed=3)
tiles = [np.concatenate([nocs_to_rgb8(scenario.pred_nocs[i], scenario.pred_mask[i]),
                         nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i])], 0) for i in range(4)]
display(Image(filename=str(save_png(out / 'predictions.png', np.concatenate(tiles, 1)[::2, ::2]))))

# %% [markdown]
# ## 2. PnP per view, reference frame, refinement

# %%
refiner = MultiViewRefiner(model, RefineConfig())
with torch_threads(1):
    result = refiner.refine(views_from_arrays(scenario.pred_nocs, scenario.pred_mask, scenario.cameras))
print('reference view', result.reference, 'scores', np.round(result.reference_choice.scores, 1))
for i in range(4):
    gt = scenario.gt_poses[i]
    e0 = add(result.initial_poses[i][:3, :3], result.initial_poses[i][:3, 3], gt[:3, :3], gt[:3, 3], model.vertices)
    e1 = add(result.poses[i][:3, :3], result.poses[i][:3, 3], gt[:3, :3], gt[:3, 3], model.vertices)
    print(f'view {i}: ADD PnP {100 * e0 / model.diameter:5.1f}% -> refined {100 * e1 / model.diameter:5.1f}% of the diameter')
assert all(add(result.poses[i][:3, :3], result.poses[i][:3, 3], scenario.gt_poses[i][:3, :3],
               scenario.gt_poses[i][:3, 3], model.vertices) < 0.1 * model.diameter for i in range(4))

# %% [markdown]
# ## 3. Pictures: PnP (left) and refined (right) outlines

# %%
intr = scenario.cameras.intrinsics
init = full_masks(model, np.stack(result.initial_poses), intr)
est = full_masks(model, result.poses, intr)
panels = []
for i in range(4):
    bg = (0.35 * nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i]) + 40).astype(np.uint8)
    both = scenario.gt_mask[i] | init[i] | est[i]
    left = zoom(draw_outlines(bg, [(scenario.gt_mask[i], GREEN), (init[i], BLUE)], 1), both, size=200)
    right = zoom(draw_outlines(bg, [(scenario.gt_mask[i], GREEN), (est[i], BLUE)], 1), both, size=200)
    panels.append(np.concatenate([left, right], 0))
display(Image(filename=str(save_png(out / 'overlays.png', np.concatenate(panels, 1)))))

# %% [markdown]
# ## 4. Convergence
# The paper's loss is not comparable across iterations (its scale c follows the residuals); the median 3D residual is.

# %%
print('median residual (mm) every 10 iterations:', np.round(result.residual_history[::10], 2))
assert result.residual_history[-1] < result.residual_history[0]
