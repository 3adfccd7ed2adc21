"""From real images to the prediction files the refiner reads (``mirefine predict``).

Per image and object, without any ground truth:

1. **Detection** (:mod:`mirefine.nets.detect`): the candidate boxes of the network's whole-image
   mask. Where the object model and the intrinsics are known (``mirefine predict`` always knows
   them), each of the ``candidates`` largest blobs is cropped and predicted, and the candidate whose
   NOCS map gives the most PnP-RANSAC inliers wins: a blob of clutter rarely yields correspondences
   that one rigid pose explains. Without them, the largest blob wins. The losing candidates are kept
   too (as crops in the prediction file) for the refiner's joint multi-view PnP, which can see which
   candidate agrees with the group's other views (:mod:`mirefine.init.multiview_pnp`).
2. **Crop**: a square around the box (grown by ``crop_margin``), resampled bilinearly to the
   network's input size.
3. **Prediction** (:mod:`mirefine.nets.inference`): mask and binned NOCS on the crop, pasted back
   into image-sized maps (nearest neighbour), written as ``{im_id:06d}_{obj_id:06d}.npz``
   (:mod:`mirefine.data.predictions`); an empty mask where nothing was detected.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mirefine.core.crop import Crop
from mirefine.core.errors import InputError
from mirefine.init.pnp import PnPConfig
from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT
from mirefine.nets.detect import (
    detect_candidates,
    detection_heatmaps,
    fused_heatmap,
    stored_heatmap,
    weak_candidates,
)
from mirefine.nets.inference import PredictConfig, predict_crop



#: The PnP that verifies the candidate boxes counts RANSAC's inliers over all of a crop's
#: correspondences at 3 px (``search_points=0``): the detection's candidate choice was made and
#: measured with it, and the refinement's coarse-to-fine search (its default) counts its inliers
#: differently.
VERIFY_PNP = PnPConfig(search_points=0)

def _predict_box(net, rgb: np.ndarray, box, obj_id: int, cfg: PredictConfig):
    """``(crop, mask, nocs)`` of the network on the square crop around ``box``."""
    x0, y0, x1, y1 = box
    side = max(x1 - x0, y1 - y0) * (1 + cfg.crop_margin)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    crop = Crop(cx - side / 2, cy - side / 2, side, cfg.crop_size)
    prob, crop_nocs = predict_crop(net, rgb, crop, obj_id, cfg)
    return crop, prob > cfg.mask_threshold, crop_nocs


def predict_image(net, rgb: np.ndarray, obj_id: int, cfg: PredictConfig = PredictConfig(), model=None,
                  intrinsics=None, return_candidates: bool = False, prob=None):
    """Image-sized ``(nocs (H,W,3) float32, mask (H,W) bool, box or None)`` for one object.

    ``model`` (an ``ObjectModel``) and ``intrinsics`` (the image's): verify the candidate boxes by
    the PnP-RANSAC inliers of their crops' predictions (see the module docstring); without them the
    largest blob is taken. ``return_candidates``: also return the other verified candidates as
    ``(Crop, mask, nocs)`` crops (a 4th item; for the multi-view PnP to choose from), followed by
    the crops of the :func:`weak_candidates` boxes (never the main prediction). ``prob``:
    the :func:`detection_heatmaps` (or one scale's map) when already computed.
    """
    from mirefine.init.pnp import pnp_from_nocs

    h, w = rgb.shape[:2]
    nocs = np.zeros((h, w, 3), np.float32)
    mask = np.zeros((h, w), bool)
    if prob is None:
        prob = detection_heatmaps(net, rgb, obj_id, cfg)
    boxes = detect_candidates(net, rgb, obj_id, cfg, prob)
    if not boxes:
        return (nocs, mask, None, _weak_crops(net, rgb, obj_id, cfg, prob, boxes)) if return_candidates \
            else (nocs, mask, None)
    verify = model is not None and intrinsics is not None and len(boxes) > 1
    tried = []
    for box in boxes if verify else boxes[:1]:
        crop, crop_mask, crop_nocs = _predict_box(net, rgb, box, obj_id, cfg)
        inliers = 0
        if verify:
            res = pnp_from_nocs(np.clip(crop_nocs, 0.0, 1.0), crop_mask, model, crop.intrinsics(intrinsics),
                                VERIFY_PNP)
            inliers = res.inliers if res.ok else 0
        tried.append((inliers, box, crop, crop_mask, crop_nocs))
    best = max(range(len(tried)), key=lambda k: (tried[k][0], -k))   # ties keep the larger blob
    _, box, crop, crop_mask, crop_nocs = tried[best]
    # paste back: every image pixel inside the crop takes its nearest crop pixel
    mask = crop.paste(crop_mask, w, h, fill=False)
    nocs = crop.paste(crop_nocs.astype(np.float32), w, h, fill=0.0)
    nocs[~mask] = 0.0
    out = (np.clip(nocs, 0.0, 1.0), mask, box)
    if not return_candidates:
        return out
    others = [(c, m, np.clip(n, 0.0, 1.0)) for k, (_, _, c, m, n) in enumerate(tried) if k != best and m.any()]
    return out + (others + _weak_crops(net, rgb, obj_id, cfg, prob, boxes),)


def _weak_crops(net, rgb, obj_id: int, cfg: PredictConfig, prob, boxes) -> list:
    """The network's ``(Crop, mask, nocs)`` on each :func:`weak_candidates` box (empty masks left out)."""
    h, w = rgb.shape[:2]
    out = []
    for box in weak_candidates(prob, w, h, boxes, cfg):
        crop, crop_mask, crop_nocs = _predict_box(net, rgb, box, obj_id, cfg)
        if crop_mask.any():
            out.append((crop, crop_mask, np.clip(crop_nocs, 0.0, 1.0)))
    return out


def prediction_settings(checkpoint, cfg: PredictConfig) -> dict:
    """What a folder of predictions records (``predict_OBJ.json``) to be resumed: the checkpoint(s)
    by absolute path and size, and the predict settings."""
    from mirefine.nets.checkpoint import checkpoint_label
    from mirefine.nets.inference import recorded_settings

    several = isinstance(checkpoint, (list, tuple))
    files = [Path(c) for c in checkpoint] if several else [Path(checkpoint)]
    return {"checkpoint": checkpoint_label([f.resolve() for f in files] if several else files[0].resolve()),
            "checkpoint_bytes": [f.stat().st_size for f in files] if several else files[0].stat().st_size,
            "predict_config": recorded_settings(cfg)}


def predict_scene(scene, obj_id: int, checkpoint=None, out_dir=None, cfg: PredictConfig = PredictConfig(),
                  overwrite: bool = False, progress: bool = False, im_ids=None, net=None, model=None) -> list[dict]:
    """Write the prediction file of ``obj_id`` for every image of ``scene`` (or of ``im_ids``;
    reads ``rgb/`` and ``scene_camera.json`` only). ``net``: an already loaded network instead of
    ``checkpoint``; ``model``: the object's ``ObjectModel``, to verify the detection candidates by
    PnP (see :func:`predict_image`); ``checkpoint`` may be a list of checkpoints, whose ensemble
    predicts (:mod:`mirefine.nets.ensemble`). Returns per image the detected box (or None).

    Each file is written as its image is done. With a checkpoint (not ``net``) the folder records
    the run's settings (:func:`prediction_settings`, ``predict_OBJ.json``), and a rerun with the
    same settings keeps the files already written and predicts the rest (an interrupted run
    resumes); other settings are refused, naming the first that differs, unless ``overwrite``."""
    import json

    from mirefine.core.io import atomic_path, check_output_path, read_json
    from mirefine.data.group_shards import check_same_settings, json_form
    from mirefine.data.predictions import (
        prediction_path,
        read_prediction,
        write_prediction,
    )
    from mirefine.nets.checkpoint import load_network

    if isinstance(checkpoint, (list, tuple)):           # several checkpoints: their ensemble
        checkpoint = [Path(c) for c in checkpoint]
    else:
        checkpoint = Path(checkpoint) if checkpoint is not None else BUNDLED_CHECKPOINT
    if net is None and checkpoint == BUNDLED_CHECKPOINT and not checkpoint.is_file():
        raise InputError(f"the bundled checkpoint {checkpoint} is missing from this copy of mirefine: restore it "
                         f"(git checkout checkpoints/{checkpoint.name}), rebuild it with scripts/train_groups.sh, or pass "
                         "--checkpoint")
    settings = None
    if net is None:
        net = load_network(checkpoint, obj_id=obj_id)
        settings = json_form(prediction_settings(checkpoint, cfg))
    elif int(obj_id) not in net.config.obj_ids:
        raise InputError(f"the network serves objects {list(net.config.obj_ids)}, not obj_id {obj_id}")
    out_dir = Path(out_dir) if out_dir is not None else scene.path / "pred"
    if not (scene.path / "rgb").is_dir():
        raise InputError(f"{scene.path}: no rgb/ folder with the images to predict on")
    ids = scene.im_ids if im_ids is None else list(dict.fromkeys(int(i) for i in im_ids))     # each image once
    unknown = sorted(set(ids) - set(scene.im_ids))
    if unknown:
        raise InputError(f"im_ids {unknown[:10]} are not in {scene.path / 'scene_camera.json'}")
    record = out_dir / f"predict_{obj_id:06d}.json"
    resume = False
    if settings is not None and record.is_file() and not overwrite:
        check_same_settings(record, read_json(record, "predictions record").get("settings", {}), settings)
        resume = True
    kept = {im_id for im_id in ids if resume and prediction_path(out_dir, im_id, obj_id).is_file()}
    paths = {im_id: check_output_path(prediction_path(out_dir, im_id, obj_id), overwrite, scene.input_paths(),
                                      what="prediction file") for im_id in ids if im_id not in kept}   # all first
    for im_id in ids:
        scene.image_path(im_id, "rgb")                  # a missing image stops the run before any output
    if settings is not None and paths:
        with atomic_path(record) as tmp:
            tmp.write_text(json.dumps({"obj_id": int(obj_id), "settings": settings}, indent=1) + "\n")
    iterator = ids
    if progress:
        from tqdm import tqdm

        iterator = tqdm(ids, desc=f"predict obj {obj_id}", unit="image", initial=0)
    records = []
    for im_id in iterator:
        if im_id in kept:
            pred = read_prediction(prediction_path(out_dir, im_id, obj_id))
            records.append({"im_id": im_id, "box": None if pred.box is None else list(pred.box),
                            "pixels": int(pred.mask.sum()), "kept": True})
            continue
        rgb = scene.load_rgb(im_id)
        prob = detection_heatmaps(net, rgb, obj_id, cfg)
        nocs, mask, box, others = predict_image(net, rgb, obj_id, cfg, model=model, prob=prob,
                                                intrinsics=scene.cameras[im_id].intrinsics, return_candidates=True)
        write_prediction(paths[im_id], nocs, mask, others if cfg.keep_candidates else (),
                         stored_heatmap(fused_heatmap(prob)) if cfg.keep_heatmap else None, box=() if box is None else box)
        records.append({"im_id": im_id, "box": None if box is None else [float(b) for b in box],
                        "pixels": int(mask.sum())})
    return records
