# ---
# jupyter:
#   jupytext:
#     notebook_metadata_filter: mirefine
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#   mirefine:
#     needs:
#     - lmo
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # From RGB images to poses: four real LM-O frames
#
# The whole pipeline on real photographs: the bundled network (trained on synthetic renders only) detects the object and predicts its NOCS and mask in each image, the group's joint PnP starts the pose, and the multi-view refinement finishes it. As in the paper, the ground truth gives the group's relative camera transforms (LM-O has no camera motion of its own) and scores the result; nothing else reads it. Needs the shared LM-O data (`$MIREFINE_LMO` or `../shared/data/lmo` beside the repository).

# %%
import os
import pathlib
import tempfile

import cv2
import numpy as np
from IPython.display import Image, display

import mirefine
from mirefine.core.io import nocs_to_rgb8, save_png
from mirefine.core.threads import torch_threads
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.predictions import prediction_path, read_prediction
from mirefine.eval.metrics import add
from mirefine.init.pnp import PnPConfig, pnp_from_nocs
from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT, load_network
from mirefine.nets.group_detect import GroupDetector
from mirefine.nets.predict import predict_scene
from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene
from mirefine.viz.outlines import BLUE, GREEN, draw_outlines, full_masks, zoom

LMO = pathlib.Path(os.environ.get('MIREFINE_LMO', pathlib.Path(mirefine.__file__).resolve().parents[2] / 'shared' / 'data' / 'lmo'))
models, scene = BopModels(LMO / 'models'), BopScene(LMO / 'test' / '000002')
OBJ, IM_IDS = 1, [110, 153, 219, 263]          # the ape; four frames spread over the sequence
model = models.load(OBJ)
out = pathlib.Path(tempfile.mkdtemp(prefix='mirefine-nb-'))   # predictions go here, never into the data
print(model)

# %% [markdown]
# ## 1. Detect and predict in each image (no ground truth read)
# Top: the detector's box (white) and the predicted NOCS inside the predicted mask, pasted over the photo. Bottom: the same around the prediction, enlarged.

# %%
net = load_network(BUNDLED_CHECKPOINT, obj_id=OBJ)
with torch_threads(1):
    records = predict_scene(scene, OBJ, out_dir=out / 'pred', im_ids=IM_IDS, net=net, model=model)
preds = {i: read_prediction(prediction_path(out / 'pred', i, OBJ)) for i in IM_IDS}
tiles = []
for r in records:
    rgb, p = scene.load_rgb(r['im_id']), preds[r['im_id']]
    tile = np.where(p.mask[..., None], nocs_to_rgb8(p.nocs, p.mask), rgb // 2)
    if r['box'] is not None:
        x0, y0, x1, y1 = (int(round(v)) for v in r['box'])
        cv2.rectangle(tile, (x0, y0), (x1, y1), (255, 255, 255), 2)
    tiles.append(np.concatenate([tile[::2, ::2], zoom(tile, p.mask, size=320)], 0))
    print(f"image {r['im_id']}: box {np.round(r['box']).astype(int).tolist() if r['box'] else None}, {r['pixels']} mask pixels")
display(Image(filename=str(save_png(out / 'predictions.png', np.concatenate(tiles, 1)))))

# %% [markdown]
# ## 2. Each view alone: PnP on its own correspondences
# ADD in % of the diameter (success below 10%). One view's NOCS are rarely good enough.

# %%
gt = scene.gt_of(OBJ)
def add_pct(T, im_id):
    G = gt[im_id].model_to_camera
    return 100 * add(T[:3, :3], T[:3, 3], G[:3, :3], G[:3, 3], model.vertices) / model.diameter
single = {}
for i in IM_IDS:
    r = pnp_from_nocs(preds[i].nocs, preds[i].mask, model, scene.cameras[i].intrinsics, PnPConfig())
    single[i] = add_pct(r.pose, i) if r.ok else float('nan')
    print(f'image {i}: PnP ' + (f'ADD {single[i]:6.1f}%' if r.ok else f'failed ({r.reason})'))

# %% [markdown]
# ## 3. The four views together: joint PnP, multi-view detection, refinement

# %%
detector = GroupDetector(net, OBJ, model.diameter, scene.load_rgb)
with torch_threads(1):
    estimates, reports = refine_scene(models, scene, OBJ, SceneRunConfig(views=4), pred_dir=out / 'pred', im_ids=IM_IDS,
                                      group_detector=detector, log=print)
report = reports[0]
print('start:', report.start, '| reference image', report.ref_im_id, '|', report.iterations, 'iterations,',
      round(report.init_time_s + report.time_s, 1), 's')
refined = {e.im_id: add_pct(e.model_to_camera, e.im_id) for e in estimates}
for v in sorted(report.views, key=lambda v: v['im_id']):
    i = v['im_id']
    print(f"image {i}: {v['status']:>13}, mask IoU {v['iou']:.2f} | PnP alone {single[i]:6.1f}% -> refined {refined[i]:5.1f}%")
assert all(refined[i] < 10 for i in IM_IDS), refined

# %% [markdown]
# ## 4. Pictures: ground truth (green) and the refined pose (blue)

# %%
poses = np.stack([e.model_to_camera for e in sorted(estimates, key=lambda e: e.im_id)])
est = full_masks(model, poses, [scene.cameras[i].intrinsics for i in IM_IDS])
true = full_masks(model, np.stack([gt[i].model_to_camera for i in IM_IDS]), [scene.cameras[i].intrinsics for i in IM_IDS])
panels = []
for k, i in enumerate(IM_IDS):
    ys, xs = np.nonzero(true[k] | est[k])
    y0, y1, x0, x1 = max(ys.min() - 40, 0), ys.max() + 40, max(xs.min() - 40, 0), xs.max() + 40
    pic = draw_outlines(scene.load_rgb(i), [(true[k], GREEN), (est[k], BLUE)], 2)[y0:y1, x0:x1]
    panels.append(cv2.resize(pic, (240, 240), interpolation=cv2.INTER_AREA))
display(Image(filename=str(save_png(out / 'overlays.png', np.concatenate(panels, 1)))))
