"""Detection with the correspondence network itself (the paper used YOLOv3; one checkpoint does
both here): the network runs on the whole image, and the connected blobs of its mask probability
are candidate 2D boxes, largest first, plus the fainter blobs of lower thresholds as further
candidates for the joint PnP. With several ``detect_scales`` the network sees the image at each,
and the blobs of all scales are pooled (:class:`~mirefine.nets.inference.PredictConfig`).
"""
from __future__ import annotations

import numpy as np

from mirefine.core.crop import box_iou
from mirefine.nets.inference import PredictConfig, run_network


def detection_heatmap(net, rgb: np.ndarray, obj_id: int, cfg: PredictConfig = PredictConfig(),
                      scale: float = 1.0) -> np.ndarray:
    """The network's mask probability over the whole image, at the detection resolution
    (``detect_width`` times ``scale`` wide, both sides rounded to multiples of 16)."""
    import cv2

    h, w = rgb.shape[:2]
    width = cfg.detect_width * scale
    dw = max(16, int(round(width / 16)) * 16)
    dh = max(16, int(round(width * h / w / 16)) * 16)
    # area averaging to shrink; bilinear to enlarge (INTER_AREA enlarges by near-nearest copying,
    # which misplaces the samples by up to 0.9 px)
    interp = cv2.INTER_AREA if dw <= w and dh <= h else cv2.INTER_LINEAR
    small = rgb if (dw, dh) == (w, h) else cv2.resize(rgb, (dw, dh), interpolation=interp)
    return run_network(net, small, obj_id, cfg.input_noise)[0]


def detection_heatmaps(net, rgb: np.ndarray, obj_id: int, cfg: PredictConfig = PredictConfig()) -> list:
    """:func:`detection_heatmap` at each of ``obj_id``'s detection scales (``cfg.scales_for``), in
    their order."""
    return [detection_heatmap(net, rgb, obj_id, cfg, s) for s in cfg.scales_for(obj_id)]


def _maps(prob) -> list:
    """The per-scale heatmaps of ``prob``: a list of them, or one map."""
    return [prob] if isinstance(prob, np.ndarray) else list(prob)


def fused_heatmap(prob) -> np.ndarray:
    """One map of several scales' heatmaps (or the one map itself): their pixelwise maximum at the
    first's resolution (the others resized bilinearly), for the multi-view detection vote."""
    import cv2

    maps = _maps(prob)
    h, w = maps[0].shape
    out = maps[0]
    for m in maps[1:]:
        out = np.maximum(out, cv2.resize(m.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR))
    return out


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


def _pooled_boxes(prob, threshold: float, min_pixels: int, width: int, height: int, overlap: float) -> list:
    """:func:`_blob_boxes` of every scale's map of ``prob``, interleaved by rank: each scale's largest
    blob (in the order of the scales), then each one's second largest, and so on, so that the
    larger, often merged blobs of a smaller scale do not push the first scale's out of the verified
    few; a box that overlaps a kept one of another scale with IoU >= ``overlap`` is left out (one
    map: its boxes)."""
    maps = _maps(prob)
    if len(maps) == 1:
        return _blob_boxes(maps[0], threshold, min_pixels, width, height)
    per_scale = [_blob_boxes(m, threshold, min_pixels, width, height) for m in maps]
    pool = [(k, boxes[r]) for r in range(max(map(len, per_scale))) for k, boxes in enumerate(per_scale)
            if r < len(boxes)]
    kept = []
    for k, b in pool:
        if all(j == k or box_iou(b, c) < overlap for j, c in kept):
            kept.append((k, b))
    return [b for _, b in kept]


def detect_candidates(net, rgb: np.ndarray, obj_id: int, cfg: PredictConfig = PredictConfig(), prob=None) -> list:
    """Up to ``cfg.candidates`` boxes ``(x0, y0, x1, y1)`` of the detection mask's blobs, largest
    first, in full-image coordinates (pixel 0's left edge is -0.5); blobs under ``min_pixels`` are
    dropped; with several ``cfg.detect_scales`` the blobs of all scales, interleaved (see
    :func:`_pooled_boxes`). ``prob``: the :func:`detection_heatmaps` (or one scale's map) when
    already computed."""
    h, w = rgb.shape[:2]
    if prob is None:
        prob = detection_heatmaps(net, rgb, obj_id, cfg)
    return _pooled_boxes(prob, cfg.detect_threshold, cfg.min_pixels, w, h, cfg.weak_overlap)[: cfg.candidates]


def weak_candidates(prob: np.ndarray, width: int, height: int, taken=(), cfg: PredictConfig = PredictConfig()) -> list:
    """The further boxes of ``cfg.weak_thresholds`` (see :class:`PredictConfig`): per threshold up to
    ``cfg.weak_candidates`` blobs, largest first, whose box overlaps none of ``taken`` (the boxes
    already chosen) nor an earlier weak box with IoU >= ``cfg.weak_overlap``. ``prob``: the
    :func:`detection_heatmaps` (or one scale's map); ``width, height``: the image's size."""
    chosen = [tuple(b) for b in taken]
    out = []
    for t in cfg.weak_thresholds:
        added = 0
        for box in _pooled_boxes(prob, t, cfg.min_pixels, width, height, cfg.weak_overlap):
            if added >= cfg.weak_candidates:
                break
            if all(box_iou(box, c) < cfg.weak_overlap for c in chosen):
                chosen.append(box)
                out.append(box)
                added += 1
    return out


def detect(net, rgb: np.ndarray, obj_id: int, cfg: PredictConfig = PredictConfig()):
    """The largest blob's box ``(x0, y0, x1, y1)`` (see :func:`detect_candidates`), or None."""
    boxes = detect_candidates(net, rgb, obj_id, cfg)
    return boxes[0] if boxes else None
