"""Detection with the correspondence network itself (the paper used YOLOv3; one checkpoint does
both here): the network runs on the whole image, and the connected blobs of its mask probability
are candidate 2D boxes, largest first, plus the fainter blobs of lower thresholds as further
candidates for the joint PnP.
"""
from __future__ import annotations

import numpy as np

from mirefine.core.crop import box_iou
from mirefine.nets.inference import PredictConfig, run_network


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
            if all(box_iou(box, c) < cfg.weak_overlap for c in chosen):
                chosen.append(box)
                out.append(box)
                added += 1
    return out


def detect(net, rgb: np.ndarray, obj_id: int, cfg: PredictConfig = PredictConfig()):
    """The largest blob's box ``(x0, y0, x1, y1)`` (see :func:`detect_candidates`), or None."""
    boxes = detect_candidates(net, rgb, obj_id, cfg)
    return boxes[0] if boxes else None
