"""Write the notebooks in notebooks/ from the cell sources below (run from the repo root).

The notebooks are kept as code here so that their diffs stay readable; tests/test_notebooks.py
executes every code cell of every notebook.
"""
import json
from pathlib import Path

NOTEBOOKS = {
    "00_render_and_gradients.ipynb": [
        ("markdown", "# Rendering NOCS with Mitsuba 3 and differentiating through it\n\n"
                     "The renderer takes an object pose (torch, may require grad) and a set of calibrated views, "
                     "renders NOCS, mask and depth for all views in one Mitsuba launch, and returns torch tensors "
                     "whose gradients reach the pose through `dr.wrap`."),
        ("code", "import numpy as np, torch\n"
                 "from mirefine.threads import torch_threads\n"
                 "from mirefine.models import default_model\n"
                 "from mirefine.geometry import Cameras, Intrinsics, look_at, rigid\n"
                 "from mirefine.render import MitsubaRenderer\n\n"
                 "model = default_model()\n"
                 "print(model, 'box', model.bbox_size, 'mm')"),
        ("code", "# four views on a ring around the object, fx != fy like a real camera\n"
                 "K = Intrinsics(300.0, 301.2, 63.5, 64.1, 128, 128)\n"
                 "eyes = [300 * np.array([np.cos(a), np.sin(a), 0.5]) for a in np.linspace(0, 2 * np.pi, 4, endpoint=False)]\n"
                 "cameras = Cameras((K,) * 4, np.stack([look_at(e, np.zeros(3), up=(0, 0, 1)) for e in eyes]))\n"
                 "renderer = MitsubaRenderer(model, 128, 128)\n"
                 "T_true = torch.as_tensor(rigid(np.eye(3), -model.center))\n"
                 "target = renderer.render(T_true, cameras)\n"
                 "print('object pixels per view:', target.mask.sum((1, 2)).tolist())"),
        ("markdown", "Recover a translation offset by gradient descent on the masked NOCS error "
                     "(the full refiner, with rotation and the robust loss, lives in `mirefine.refine`)."),
        ("code", "offset = torch.tensor([4.0, -3.0, 5.0], dtype=torch.float64, requires_grad=True)\n"
                 "opt = torch.optim.Adam([offset], lr=0.5)\n"
                 "with torch_threads(1):\n"
                 "    for it in range(60):\n"
                 "        T = T_true.clone()\n"
                 "        T[:3, 3] = T_true[:3, 3] + offset\n"
                 "        out = renderer.render(T, cameras)\n"
                 "        both = out.mask * target.mask\n"
                 "        err = ((out.points(model) - target.points(model)).norm(dim=-1) * both).sum() / both.sum()\n"
                 "        opt.zero_grad(); err.backward(); opt.step()\n"
                 "print('remaining offset (mm):', offset.detach().numpy().round(3))\n"
                 "assert offset.detach().norm() < 1.0"),
    ],
    "01_refine.ipynb": [
        ("markdown", "# Multi-view pose refinement, step by step\n\n"
                     "Four synthetic views of the bundled object with network-like corrupted NOCS predictions; "
                     "PnP per view, the reference-frame choice, the robust multi-view refinement, and pictures "
                     "of each step (ground truth green, estimate blue)."),
        ("code", "import numpy as np, torch\n"
                 "from IPython.display import Image, display\n"
                 "from mirefine.threads import torch_threads\n"
                 "from mirefine.models import default_model\n"
                 "from mirefine.data.synthetic import CameraRig, Corruption, make_scenario\n"
                 "from mirefine.refine.refiner import MultiViewRefiner, RefineConfig\n"
                 "from mirefine.eval.metrics import add\n"
                 "from mirefine.io import nocs_to_rgb8, save_png\n"
                 "from mirefine.viz import BLUE, GREEN, draw_outlines, full_masks, zoom\n"
                 "import tempfile, pathlib\n"
                 "out = pathlib.Path(tempfile.mkdtemp(prefix='mirefine-nb-'))\n"
                 "model = default_model()"),
        ("markdown", "## 1. Data: cameras, truth, corrupted predictions\n"
                     "Noise, a smooth distortion, outlier blobs, an occluder and mask errors, seeded."),
        ("code", "scenario = make_scenario(model, CameraRig(views=4), Corruption(), seed=3)\n"
                 "tiles = [np.concatenate([nocs_to_rgb8(scenario.pred_nocs[i], scenario.pred_mask[i]),\n"
                 "                         nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i])], 0) for i in range(4)]\n"
                 "display(Image(filename=str(save_png(out / 'predictions.png', np.concatenate(tiles, 1)[::2, ::2]))))"),
        ("markdown", "## 2. PnP per view, reference frame, refinement"),
        ("code", "refiner = MultiViewRefiner(model, RefineConfig())\n"
                 "with torch_threads(1):\n"
                 "    result = refiner.refine(scenario.views())\n"
                 "print('reference view', result.reference, 'scores', np.round(result.reference_choice.scores, 1))\n"
                 "for i in range(4):\n"
                 "    gt = scenario.gt_poses[i]\n"
                 "    e0 = add(result.initial_poses[i][:3, :3], result.initial_poses[i][:3, 3], gt[:3, :3], gt[:3, 3], model.vertices)\n"
                 "    e1 = add(result.poses[i][:3, :3], result.poses[i][:3, 3], gt[:3, :3], gt[:3, 3], model.vertices)\n"
                 "    print(f'view {i}: ADD PnP {100 * e0 / model.diameter:5.1f}% -> refined {100 * e1 / model.diameter:5.1f}% of the diameter')\n"
                 "assert all(add(result.poses[i][:3, :3], result.poses[i][:3, 3], scenario.gt_poses[i][:3, :3],\n"
                 "               scenario.gt_poses[i][:3, 3], model.vertices) < 0.1 * model.diameter for i in range(4))"),
        ("markdown", "## 3. Pictures: PnP (left) and refined (right) outlines"),
        ("code", "intr = scenario.cameras.intrinsics\n"
                 "init = full_masks(model, np.stack(result.initial_poses), intr)\n"
                 "est = full_masks(model, result.poses, intr)\n"
                 "panels = []\n"
                 "for i in range(4):\n"
                 "    bg = (0.35 * nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i]) + 40).astype(np.uint8)\n"
                 "    both = scenario.gt_mask[i] | init[i] | est[i]\n"
                 "    left = zoom(draw_outlines(bg, [(scenario.gt_mask[i], GREEN), (init[i], BLUE)], 1), both, size=200)\n"
                 "    right = zoom(draw_outlines(bg, [(scenario.gt_mask[i], GREEN), (est[i], BLUE)], 1), both, size=200)\n"
                 "    panels.append(np.concatenate([left, right], 0))\n"
                 "display(Image(filename=str(save_png(out / 'overlays.png', np.concatenate(panels, 1)))))"),
        ("markdown", "## 4. Convergence\nThe paper's loss is not comparable across iterations (its scale c follows "
                     "the residuals); the median 3D residual is."),
        ("code", "print('median residual (mm) every 10 iterations:', np.round(result.residual_history[::10], 2))\n"
                 "assert result.residual_history[-1] < result.residual_history[0]"),
    ],
    "02_from_images.ipynb": [
        ("markdown", "# From RGB images to poses: four real LM-O frames\n\n"
                     "The whole pipeline on real photographs: the bundled network (trained on synthetic renders only) "
                     "detects the object and predicts its NOCS and mask in each image, the group's joint PnP starts "
                     "the pose, and the multi-view refinement finishes it. As in the paper, the ground truth gives "
                     "the group's relative camera transforms (LM-O has no camera motion of its own) and scores the "
                     "result; nothing else reads it. Needs the shared LM-O data (`$MIREFINE_LMO` or "
                     "`../shared/data/lmo` beside the repository)."),
        ("code", "import os, tempfile, pathlib\n"
                 "import numpy as np, cv2\n"
                 "from IPython.display import Image, display\n"
                 "import mirefine\n"
                 "from mirefine.threads import torch_threads\n"
                 "from mirefine.data.bop import BopModels, BopScene\n"
                 "from mirefine.data.predictions import prediction_path, read_prediction\n"
                 "from mirefine.nets.predict import BUNDLED_CHECKPOINT, predict_scene\n"
                 "from mirefine.nets.group_detect import GroupDetector\n"
                 "from mirefine.nets.train import load_network\n"
                 "from mirefine.init.pnp import PnPConfig, pnp_from_nocs\n"
                 "from mirefine.refine.scene_run import refine_scene\n"
                 "from mirefine.eval.metrics import add\n"
                 "from mirefine.io import nocs_to_rgb8, save_png\n"
                 "from mirefine.viz import BLUE, GREEN, draw_outlines, full_masks, zoom\n\n"
                 "LMO = pathlib.Path(os.environ.get('MIREFINE_LMO', pathlib.Path(mirefine.__file__).resolve().parents[2] / 'shared' / 'data' / 'lmo'))\n"
                 "models, scene = BopModels(LMO / 'models'), BopScene(LMO / 'test' / '000002')\n"
                 "OBJ, IM_IDS = 1, [110, 153, 219, 263]          # the ape; four frames spread over the sequence\n"
                 "model = models.load(OBJ)\n"
                 "out = pathlib.Path(tempfile.mkdtemp(prefix='mirefine-nb-'))   # predictions go here, never into the data\n"
                 "print(model)"),
        ("markdown", "## 1. Detect and predict in each image (no ground truth read)\n"
                     "Top: the detector's box (white) and the predicted NOCS inside the predicted mask, pasted over "
                     "the photo. Bottom: the same around the prediction, enlarged."),
        ("code", "net = load_network(BUNDLED_CHECKPOINT, obj_id=OBJ)\n"
                 "with torch_threads(1):\n"
                 "    records = predict_scene(scene, OBJ, out_dir=out / 'pred', im_ids=IM_IDS, net=net, model=model)\n"
                 "preds = {i: read_prediction(prediction_path(out / 'pred', i, OBJ)) for i in IM_IDS}\n"
                 "tiles = []\n"
                 "for r in records:\n"
                 "    rgb, p = scene.load_rgb(r['im_id']), preds[r['im_id']]\n"
                 "    tile = np.where(p.mask[..., None], nocs_to_rgb8(p.nocs, p.mask), rgb // 2)\n"
                 "    if r['box'] is not None:\n"
                 "        x0, y0, x1, y1 = (int(round(v)) for v in r['box'])\n"
                 "        cv2.rectangle(tile, (x0, y0), (x1, y1), (255, 255, 255), 2)\n"
                 "    tiles.append(np.concatenate([tile[::2, ::2], zoom(tile, p.mask, size=320)], 0))\n"
                 "    print(f\"image {r['im_id']}: box {np.round(r['box']).astype(int).tolist() if r['box'] else None}, {r['pixels']} mask pixels\")\n"
                 "display(Image(filename=str(save_png(out / 'predictions.png', np.concatenate(tiles, 1)))))"),
        ("markdown", "## 2. Each view alone: PnP on its own correspondences\n"
                     "ADD in % of the diameter (success below 10%). One view's NOCS are rarely good enough."),
        ("code", "gt = scene.gt_of(OBJ)\n"
                 "def add_pct(T, im_id):\n"
                 "    G = gt[im_id].model_to_camera\n"
                 "    return 100 * add(T[:3, :3], T[:3, 3], G[:3, :3], G[:3, 3], model.vertices) / model.diameter\n"
                 "single = {}\n"
                 "for i in IM_IDS:\n"
                 "    r = pnp_from_nocs(preds[i].nocs, preds[i].mask, model, scene.cameras[i].intrinsics, PnPConfig())\n"
                 "    single[i] = add_pct(r.pose, i) if r.ok else float('nan')\n"
                 "    print(f'image {i}: PnP ' + (f'ADD {single[i]:6.1f}%' if r.ok else f'failed ({r.reason})'))"),
        ("markdown", "## 3. The four views together: joint PnP, multi-view detection, refinement"),
        ("code", "detector = GroupDetector(net, OBJ, model.diameter, scene.load_rgb)\n"
                 "with torch_threads(1):\n"
                 "    estimates, reports = refine_scene(models, scene, OBJ, views=4, pred_dir=out / 'pred', im_ids=IM_IDS,\n"
                 "                                      group_detector=detector, log=print)\n"
                 "report = reports[0]\n"
                 "print('start:', report.start, '| reference image', report.ref_im_id, '|', report.iterations, 'iterations,',\n"
                 "      round(report.init_time_s + report.time_s, 1), 's')\n"
                 "refined = {e.im_id: add_pct(e.model_to_camera, e.im_id) for e in estimates}\n"
                 "for v in sorted(report.views, key=lambda v: v['im_id']):\n"
                 "    i = v['im_id']\n"
                 "    print(f\"image {i}: {v['status']:>13}, mask IoU {v['iou']:.2f} | PnP alone {single[i]:6.1f}% -> refined {refined[i]:5.1f}%\")\n"
                 "assert all(refined[i] < 10 for i in IM_IDS), refined"),
        ("markdown", "## 4. Pictures: ground truth (green) and the refined pose (blue)"),
        ("code", "poses = np.stack([e.model_to_camera for e in sorted(estimates, key=lambda e: e.im_id)])\n"
                 "est = full_masks(model, poses, [scene.cameras[i].intrinsics for i in IM_IDS])\n"
                 "true = full_masks(model, np.stack([gt[i].model_to_camera for i in IM_IDS]), [scene.cameras[i].intrinsics for i in IM_IDS])\n"
                 "panels = []\n"
                 "for k, i in enumerate(IM_IDS):\n"
                 "    ys, xs = np.nonzero(true[k] | est[k])\n"
                 "    y0, y1, x0, x1 = max(ys.min() - 40, 0), ys.max() + 40, max(xs.min() - 40, 0), xs.max() + 40\n"
                 "    pic = draw_outlines(scene.load_rgb(i), [(true[k], GREEN), (est[k], BLUE)], 2)[y0:y1, x0:x1]\n"
                 "    panels.append(cv2.resize(pic, (240, 240), interpolation=cv2.INTER_AREA))\n"
                 "display(Image(filename=str(save_png(out / 'overlays.png', np.concatenate(panels, 1)))))"),
    ],
}


#: Notebooks that read the shared LM-O data; the test skips them where it is missing.
NEEDS_LMO = {"02_from_images.ipynb"}


def to_notebook(cells, needs=()):
    out = []
    for kind, src in cells:
        cell = {"cell_type": kind, "metadata": {}, "source": src.splitlines(keepends=True)}
        if kind == "code":
            cell.update(outputs=[], execution_count=None)
        out.append(cell)
    metadata = {"kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"}}
    if needs:
        metadata["mirefine"] = {"needs": sorted(needs)}
    return {"cells": out, "metadata": metadata,
            "nbformat": 4, "nbformat_minor": 5}


def main():
    folder = Path(__file__).resolve().parent.parent / "notebooks"
    folder.mkdir(exist_ok=True)
    for name, cells in NOTEBOOKS.items():
        (folder / name).write_text(json.dumps(to_notebook(cells, {"lmo"} if name in NEEDS_LMO else ()), indent=1) + "\n")
        print("wrote", folder / name)


if __name__ == "__main__":
    main()
