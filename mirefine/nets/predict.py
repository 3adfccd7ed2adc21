"""From real images to the prediction files the refiner reads (``mirefine predict``).

Per image and object, without any ground truth:

1. **Detection**: the network runs on the whole image (``detect_width``, the native 640 px for
   LM-O); the connected blobs of its mask are candidate 2D boxes, largest first (the paper used
   YOLOv3; this reuses the correspondence network, so one checkpoint does both). Where the object
   model and the intrinsics are known (``mirefine predict`` always knows them), each of the
   ``candidates`` largest blobs is cropped and predicted, and the candidate whose NOCS map gives the
   most PnP-RANSAC inliers wins: a blob of clutter rarely yields correspondences that one rigid
   pose explains. Without them, the largest blob wins. The losing candidates are kept too (as
   crops in the prediction file) for the refiner's joint multi-view PnP, which can see which
   candidate agrees with the group's other views (:mod:`mirefine.init.multiview_pnp`).
2. **Crop**: a square around the box (grown by ``crop_margin``), resampled bilinearly to the
   network's input size.
3. **Prediction**: mask and binned NOCS on the crop, pasted back into image-sized maps
   (nearest neighbour), written as ``{im_id:06d}_{obj_id:06d}.npz`` (``nocs``, ``mask``); an empty
   mask where nothing was detected.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..refine.crops import Crop

#: The bundled network for the 8 LM-O objects (``scripts/train_lmo.sh`` reproduces it).
BUNDLED_CHECKPOINT = Path(__file__).resolve().parent.parent.parent / "checkpoints" / "lmo.pt"


@dataclass(frozen=True)
class PredictConfig:
    """Settings of detection and prediction.

    Attributes:
        detect_width: the image is resized to this width for detection (height in proportion,
            both rounded to multiples of 16). On the 50 real LM-O frames (every second frame, 8
            objects) the largest blob's box reached IoU >= 0.5 in 10% of the instances at 416 px,
            16% at 640 px (native) and 13% at 832 px (measured when an enlarged image was
            resampled by area averaging; it is enlarged bilinearly now, shrunk by area averaging).
        candidates: how many of the largest blobs are verified by PnP (1: the largest blob, no
            verification). Verifying 5 raised that share from 16% to 20% (the best of the 5
            would give 31%); pooling the blobs of 416 and 640 px gained nothing.
        detect_threshold: mask probability for detection.
        min_pixels: a blob smaller than this (at detection resolution) is no detection.
        crop_size: network input size for the crop.
        crop_margin: the crop's side is the box's longer side times 1 + this.
        mask_threshold: mask probability on the crop.
        input_noise: std of the Gaussian noise added to the image before the network sees it
            (images in [0, 1], seeded: predictions are deterministic; 0: none, the default). A
            network trained only on noisy path-traced crops finds clean camera images outside its
            distribution: for the earlier bundled network (stage 3) 0.03 raised the mean mask IoU
            on ground-truth crops of the real LM-O frames from 0.29 to 0.53 and PnP success from
            2.4% to 4.8%. The bundled network now (stage 5, trained with half its crops clean and
            little render grain) does best without: real PnP 7.8% at 0, 5.3% at 0.03
            (``benchmarks/domain_gap.py``).
        keep_candidates: write the other verified candidates into the prediction file too, for
            the refiner's multi-view PnP to choose from (:mod:`mirefine.data.predictions`).
        keep_heatmap: write the detection heatmap (at half the detection resolution, float16:
            150 KB for 640x480) into the prediction file, for the refiner's multi-view detection
            vote (:mod:`mirefine.nets.group_detect`).
        weak_thresholds: lower detection thresholds (each below ``detect_threshold``) whose blobs
            become further candidates for the refiner's joint multi-view PnP only (kept with the
            losing candidates; never the view's main prediction, so recall and single-view PnP
            do not change). An occluded object often leaves the heatmap between 0.15 and 0.5,
            or its blob merges with a neighbour's at 0.5. On the 50 real LM-O frames (stage-6
            network) some blob box had IoU >= 0.5 with the true box in these shares of the frames
            (ape, can, cat, driller): 64, 46, 59, 12% at 0.5 (5 blobs); adding 2 blobs at 0.3
            and 2 at 0.15 (the default): 64, 72, 61, 44%; 3 and 3: 64, 72, 65, 46%.
            DR4 random (seeds 0-2, the README's "Weak-threshold candidates"): mean 43.1 -> 44.7%
            (can 34.7 -> 45.3, glue 16.0 -> 21.3, holepuncher 74.7 -> 80.0; ape, cat, duck 3-5 lower).
        weak_candidates: at most this many blobs per weak threshold, largest first, each one
            whose box overlaps no earlier candidate's with IoU >= ``weak_overlap``.
        weak_overlap: see ``weak_candidates``.
        crop_variants: test-time augmentation of every crop: each ``(scale, dx, dy)`` is one more
            crop of the same image, its side ``scale`` times the crop's and its centre moved by
            ``(dx, dy)`` crop sides; the network runs on each, and the mask probabilities and the
            NOCS bin probabilities are resampled into the crop's pixels and averaged (the NOCS
            weighted by each variant's mask probability) before decoding (:func:`predict_crop`;
            the variants run as one batch). Empty (the default): the crop alone. Measured with the
            bundled network and 4 variants, ``((0.87, 0, 0), (1.15, 0, 0), (1, 0.07, 0.07),
            (1, -0.07, -0.07))``: on ground-truth crops of the real LM-O frames the median NOCS
            error fell for 5 of the 8 objects (ape 9.0 -> 8.6 mm, duck 7.3 -> 6.6) but rose for the
            can (24.5 -> 29.3), mean 19.5 -> 19.6 mm; DR4 random 47.9 -> 49.5% on grouping seeds
            0-2 but 49.2 -> 49.0% on seeds 3-4, single-view PnP 4.1 -> 2.8%, at about 2.5x the
            prediction time and 1.26x the refinement time (the README's "Test-time crop variants").
            So it stays off.
    """

    detect_width: int = 640
    candidates: int = 5
    detect_threshold: float = 0.5
    min_pixels: int = 20
    crop_size: int = 128
    crop_margin: float = 0.6
    mask_threshold: float = 0.5
    input_noise: float = 0.0
    keep_candidates: bool = True
    keep_heatmap: bool = True
    weak_thresholds: tuple = (0.3, 0.15)
    weak_candidates: int = 2
    weak_overlap: float = 0.7
    crop_variants: tuple = ()

    def __post_init__(self):
        for v in self.crop_variants:
            if len(v) != 3 or not all(isinstance(x, (int, float)) and np.isfinite(x) for x in v) or not v[0] > 0:
                raise InputError(f"PredictConfig.crop_variants must hold (scale > 0, dx, dy) triples of numbers, "
                                 f"got {v!r}")
        if not (np.isfinite(self.input_noise) and 0.0 <= self.input_noise <= 1.0):
            raise InputError(f"PredictConfig.input_noise must be in [0, 1], got {self.input_noise!r}")
        if not 0.0 < self.mask_threshold < 1.0 or not 0.0 < self.detect_threshold < 1.0:
            raise InputError(f"PredictConfig thresholds must be in (0, 1), got mask_threshold {self.mask_threshold!r}, "
                             f"detect_threshold {self.detect_threshold!r}")
        if int(self.candidates) != self.candidates or self.candidates < 1:
            raise InputError(f"PredictConfig.candidates must be a positive integer, got {self.candidates!r}")
        if isinstance(self.weak_candidates, bool) or int(self.weak_candidates) != self.weak_candidates \
                or self.weak_candidates < 0:
            raise InputError(f"PredictConfig.weak_candidates must be an integer >= 0, got {self.weak_candidates!r}")
        if not all(isinstance(t, (int, float)) and 0.0 < t < self.detect_threshold for t in self.weak_thresholds):
            raise InputError(f"PredictConfig.weak_thresholds must be numbers in (0, detect_threshold "
                             f"{self.detect_threshold}), got {self.weak_thresholds!r}")
        if not 0.0 < self.weak_overlap <= 1.0:
            raise InputError(f"PredictConfig.weak_overlap must be in (0, 1], got {self.weak_overlap!r}")


def run_network(net, image_uint8: np.ndarray, obj_id: int, input_noise: float = 0.0, seed: int = 0):
    """``(mask probability (H, W), NOCS (H, W, 3))`` of the network on one uint8 RGB image or crop;
    ``input_noise``: std of seeded Gaussian noise added to the image in [0, 1] (see PredictConfig)."""
    import torch

    from .dpod import decode_bins

    x = torch.as_tensor(image_uint8, dtype=torch.float32).permute(2, 0, 1)[None] / 255.0
    if input_noise > 0:
        gen = torch.Generator().manual_seed(int(seed))
        x = (x + torch.randn(x.shape, generator=gen) * input_noise).clamp(0.0, 1.0)
    with torch.no_grad():
        m, n = net(x, [obj_id])
    return torch.sigmoid(m)[0].numpy(), decode_bins(n)[0].permute(1, 2, 0).numpy()


def predict_crop(net, rgb: np.ndarray, crop: Crop, obj_id: int, cfg: PredictConfig = PredictConfig()):
    """``(mask probability (S, S), NOCS (S, S, 3))`` of the network on ``crop`` of the image ``rgb``
    (uint8), with the test-time crop variants of ``cfg.crop_variants`` averaged in (see
    :class:`PredictConfig`); without variants exactly :func:`run_network` on the crop."""
    if not cfg.crop_variants:
        return run_network(net, crop.sample_bilinear(rgb), obj_id, cfg.input_noise)
    import torch
    import torch.nn.functional as F

    from .dpod import decode_bins

    S = crop.size
    variants = []
    for scale, dx, dy in ((1.0, 0.0, 0.0),) + tuple(cfg.crop_variants):
        side = crop.side * scale
        cx = crop.x0 + 0.5 * crop.side + dx * crop.side
        cy = crop.y0 + 0.5 * crop.side + dy * crop.side
        variants.append(Crop(cx - 0.5 * side, cy - 0.5 * side, side, S))
    x = torch.stack([torch.as_tensor(var.sample_bilinear(rgb), dtype=torch.float32).permute(2, 0, 1)
                     for var in variants]) / 255.0
    if cfg.input_noise > 0:                   # each variant's noise seeded by its index (the crop's: 0, as run_network)
        noise = [torch.randn(x.shape[1:], generator=torch.Generator().manual_seed(k)) for k in range(len(variants))]
        x = (x + torch.stack(noise) * cfg.input_noise).clamp(0.0, 1.0)
    with torch.no_grad():                      # one batch: the variants side by side
        m, n = net(x, [obj_id] * len(variants))
    maps = torch.cat([torch.sigmoid(m)[:, None], torch.softmax(n, dim=2).flatten(1, 2)], 1)   # (K, 1 + 3 bins, S, S)
    # the crop's pixel centres (full-image coordinates) in each variant's normalized coordinates,
    # align_corners=False: the variant's pixel j has its centre at x0 + (j + 0.5) side / S
    u, v = (torch.as_tensor(a, dtype=torch.float32) for a in crop.sample_coordinates())
    grid = torch.stack([torch.stack([2.0 * (u - var.x0) / var.side - 1.0, 2.0 * (v - var.y0) / var.side - 1.0], -1)
                        for var in variants])                                            # (K, S, S, 2)
    res = F.grid_sample(maps, grid, mode="bilinear", align_corners=False, padding_mode="border")
    inside = (grid.abs() <= 1.0).all(-1).float()                                         # (K, S, S)
    prob_sum, weight_sum = (res[:, 0] * inside).sum(0), inside.sum(0)
    bins_sum = (res[:, 1:].reshape(len(variants), 3, -1, S, S) * (res[:, 0] * inside)[:, None, None]).sum(0)
    prob = prob_sum / weight_sum.clamp(min=1.0)          # the crop itself covers every pixel: weight >= 1
    p = bins_sum / bins_sum.sum(1, keepdim=True).clamp(min=1e-12)
    nocs = decode_bins(torch.log(p.clamp(min=1e-12)))
    return prob.numpy(), nocs.permute(1, 2, 0).numpy()


def detection_heatmap(net, rgb: np.ndarray, obj_id: int, cfg: PredictConfig = PredictConfig()) -> np.ndarray:
    """The network's mask probability over the whole image, at the detection resolution
    (``detect_width`` wide, both sides rounded to multiples of 16)."""
    import cv2

    h, w = rgb.shape[:2]
    dw = max(16, int(round(cfg.detect_width / 16)) * 16)
    dh = max(16, int(round(cfg.detect_width * h / w / 16)) * 16)
    # area averaging to shrink; bilinear to enlarge (INTER_AREA enlarges by near-nearest copying,
    # which misplaces the samples by up to 0.9 px)
    interp = cv2.INTER_AREA if dw <= w and dh <= h else cv2.INTER_LINEAR
    small = rgb if (dw, dh) == (w, h) else cv2.resize(rgb, (dw, dh), interpolation=interp)
    return run_network(net, small, obj_id, cfg.input_noise)[0]


def stored_heatmap(prob: np.ndarray) -> np.ndarray:
    """The heatmap as prediction files keep it: half the detection resolution (area average)."""
    import cv2

    h, w = prob.shape
    return cv2.resize(prob.astype(np.float32), (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA)


def _blob_boxes(prob: np.ndarray, threshold: float, min_pixels: int, width: int, height: int) -> list:
    """Boxes ``(x0, y0, x1, y1)`` in image coordinates of the blobs of ``prob > threshold`` with at
    least ``min_pixels`` pixels, largest first."""
    import cv2

    dh, dw = prob.shape
    blobs = (prob > threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(blobs, connectivity=8)
    sx, sy = width / dw, height / dh
    boxes = []
    for k in 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable"):
        if stats[k, cv2.CC_STAT_AREA] < min_pixels:
            break
        x, y, bw, bh = stats[k, :4]
        # blob columns x .. x+bw-1 span edges [x - 0.5, x + bw - 0.5] at detection resolution
        boxes.append((x * sx - 0.5, y * sy - 0.5, (x + bw) * sx - 0.5, (y + bh) * sy - 0.5))
    return boxes


def detect_candidates(net, rgb: np.ndarray, obj_id: int, cfg: PredictConfig = PredictConfig(), prob=None) -> list:
    """Up to ``cfg.candidates`` boxes ``(x0, y0, x1, y1)`` of the detection mask's blobs, largest
    first, in full-image coordinates (pixel 0's left edge is -0.5); blobs under ``min_pixels`` are
    dropped. ``prob``: the :func:`detection_heatmap` when already computed."""
    h, w = rgb.shape[:2]
    if prob is None:
        prob = detection_heatmap(net, rgb, obj_id, cfg)
    return _blob_boxes(prob, cfg.detect_threshold, cfg.min_pixels, w, h)[: cfg.candidates]


def weak_candidates(prob: np.ndarray, width: int, height: int, taken=(), cfg: PredictConfig = PredictConfig()) -> list:
    """The further boxes of ``cfg.weak_thresholds`` (see :class:`PredictConfig`): per threshold up to
    ``cfg.weak_candidates`` blobs, largest first, whose box overlaps none of ``taken`` (the boxes
    already chosen) nor an earlier weak box with IoU >= ``cfg.weak_overlap``. ``prob``: the
    :func:`detection_heatmap`; ``width, height``: the image's size."""
    chosen = [tuple(b) for b in taken]
    out = []
    for t in cfg.weak_thresholds:
        added = 0
        for box in _blob_boxes(prob, t, cfg.min_pixels, width, height):
            if added >= cfg.weak_candidates:
                break
            if all(_box_box_iou(box, c) < cfg.weak_overlap for c in chosen):
                chosen.append(box)
                out.append(box)
                added += 1
    return out


def _box_box_iou(a, b) -> float:
    """IoU of two boxes ``(x0, y0, x1, y1)``."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def detect(net, rgb: np.ndarray, obj_id: int, cfg: PredictConfig = PredictConfig()):
    """The largest blob's box ``(x0, y0, x1, y1)`` (see :func:`detect_candidates`), or None."""
    boxes = detect_candidates(net, rgb, obj_id, cfg)
    return boxes[0] if boxes else None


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
    the :func:`detection_heatmap` when already computed.
    """
    from ..init.pnp import pnp_from_nocs

    h, w = rgb.shape[:2]
    nocs = np.zeros((h, w, 3), np.float32)
    mask = np.zeros((h, w), bool)
    if prob is None:
        prob = detection_heatmap(net, rgb, obj_id, cfg)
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
            res = pnp_from_nocs(np.clip(crop_nocs, 0.0, 1.0), crop_mask, model, crop.intrinsics(intrinsics))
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


def predict_scene(scene, obj_id: int, checkpoint=None, out_dir=None, cfg: PredictConfig = PredictConfig(),
                  overwrite: bool = False, progress: bool = False, im_ids=None, net=None, model=None) -> list[dict]:
    """Write the prediction file of ``obj_id`` for every image of ``scene`` (or of ``im_ids``;
    reads ``rgb/`` and ``scene_camera.json`` only). ``net``: an already loaded network instead of
    ``checkpoint``; ``model``: the object's ``ObjectModel``, to verify the detection candidates by
    PnP (see :func:`predict_image`); ``checkpoint`` may be a list of checkpoints, whose ensemble
    predicts (:mod:`mirefine.nets.ensemble`). Returns per image the detected box (or None)."""
    from ..data.predictions import prediction_path, write_prediction
    from ..io import check_output_path
    from .train import load_network

    if isinstance(checkpoint, (list, tuple)):           # several checkpoints: their ensemble
        checkpoint = [Path(c) for c in checkpoint]
    else:
        checkpoint = Path(checkpoint) if checkpoint is not None else BUNDLED_CHECKPOINT
    if net is None and checkpoint == BUNDLED_CHECKPOINT and not checkpoint.is_file():
        raise InputError(f"the bundled checkpoint {checkpoint} is missing from this copy of mirefine: restore it "
                         "(git checkout checkpoints/lmo.pt), rebuild it with scripts/train_lmo.sh, or pass --checkpoint")
    if net is None:
        net = load_network(checkpoint, obj_id=obj_id)
    elif int(obj_id) not in net.config.obj_ids:
        raise InputError(f"the network serves objects {list(net.config.obj_ids)}, not obj_id {obj_id}")
    out_dir = Path(out_dir) if out_dir is not None else scene.path / "pred"
    if not (scene.path / "rgb").is_dir():
        raise InputError(f"{scene.path}: no rgb/ folder with the images to predict on")
    ids = scene.im_ids if im_ids is None else list(dict.fromkeys(int(i) for i in im_ids))     # each image once
    unknown = sorted(set(ids) - set(scene.im_ids))
    if unknown:
        raise InputError(f"im_ids {unknown[:10]} are not in {scene.path / 'scene_camera.json'}")
    paths = {im_id: check_output_path(prediction_path(out_dir, im_id, obj_id), overwrite, scene.input_paths(),
                                      what="prediction file") for im_id in ids}    # all before the first is written
    for im_id in ids:
        scene.image_path(im_id, "rgb")                  # a missing image stops the run before any output
    iterator = ids
    if progress:
        from tqdm import tqdm

        iterator = tqdm(ids, desc=f"predict obj {obj_id}", unit="image")
    records = []
    for im_id in iterator:
        path = paths[im_id]
        rgb = scene.load_rgb(im_id)
        prob = detection_heatmap(net, rgb, obj_id, cfg)
        nocs, mask, box, others = predict_image(net, rgb, obj_id, cfg, model=model, prob=prob,
                                                intrinsics=scene.cameras[im_id].intrinsics, return_candidates=True)
        write_prediction(path, nocs, mask, others if cfg.keep_candidates else (),
                         stored_heatmap(prob) if cfg.keep_heatmap else None)
        records.append({"im_id": im_id, "box": None if box is None else [float(b) for b in box],
                        "pixels": int(mask.sum())})
    return records


def box_iou(box, bbox_obj) -> float:
    """IoU of a detected box ``(x0, y0, x1, y1)`` (pixel edges) and a BOP ``bbox_obj`` ``(x, y, w, h)``."""
    x, y, bw, bh = bbox_obj
    return _box_box_iou(box, (x - 0.5, y - 0.5, x + bw - 0.5, y + bh - 0.5))


def detected_instances(scene, obj_id: int, records, iou_threshold: float = 0.5) -> set:
    """The im_ids whose detected box overlaps the object's ``bbox_obj`` with IoU >= ``iou_threshold``
    (needs scene_gt_info.json; for evaluation only)."""
    by_im = {r["im_id"]: r["box"] for r in records}
    return {im_id for im_id, g in scene.gt_of(obj_id).items()
            if by_im.get(im_id) is not None and g.bbox_obj is not None and box_iou(by_im[im_id], g.bbox_obj) >= iou_threshold}


def detection_recall(scene, obj_id: int, records, iou_threshold: float = 0.5) -> float:
    """Share of the object's annotated instances whose ``bbox_obj`` a detected box overlaps with
    IoU >= ``iou_threshold`` (needs scene_gt_info.json; for evaluation only)."""
    gts = scene.gt_of(obj_id)
    return len(detected_instances(scene, obj_id, records, iou_threshold)) / max(len(gts), 1)
