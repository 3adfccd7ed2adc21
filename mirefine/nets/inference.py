"""The network on one image or crop: its mask probability and decoded NOCS, with the optional seeded
input noise and the test-time crop variants; :class:`PredictConfig` holds every setting of
detection and prediction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.core.crop import Crop
from mirefine.core.errors import InputError


@dataclass(frozen=True)
class PredictConfig:
    """Settings of detection and prediction.

    Attributes:
        detect_width: the image is resized to this width for detection (height in proportion,
            both rounded to multiples of 16; enlarged bilinearly, shrunk by area averaging).
        detect_scales: the detection runs at ``detect_width`` times each of these, and the blobs
            of all scales are pooled by rank (each scale's largest, in the scales' order, then each
            one's second largest, ...), a box dropped where it overlaps one of another scale's with
            IoU >= ``weak_overlap``. The network learnt each object at the sizes its training crops
            show it (``SynthConfig.fill`` of the crop side): an object that appears larger in the
            photograph is found at a smaller scale. ``(1.0,)``: one scale, the default.
        object_detect_scales: ``(obj_id, scales)`` pairs: these objects are detected at their own
            ``scales`` instead of ``detect_scales`` (:meth:`scales_for`). The scale an object needs
            follows from its size in the photographs against the sizes the network learnt it at,
            so it differs by object: on synthetic scenes at LM-O's pixel sizes, scale 0.7 finds
            the can and the driller (110-185 px across there) more often than scale 1 and the ape
            (48-81 px) less (``benchmarks/detect_synth.py``). Empty: every object at
            ``detect_scales``.
        candidates: how many of the largest blobs are verified by PnP (1: the largest blob, no
            verification).
        detect_threshold: mask probability for detection.
        min_pixels: a blob smaller than this (at detection resolution) is no detection.
        crop_size: network input size for the crop.
        crop_margin: the crop's side is the box's longer side times 1 + this.
        mask_threshold: mask probability on the crop.
        input_noise: std of the Gaussian noise added to the image before the network sees it
            (images in [0, 1], seeded: predictions stay deterministic; 0: none, the default). For
            a network trained only on noisy renders, which finds clean camera images outside its
            distribution; the bundled network does best without.
        keep_candidates: write the other verified candidates into the prediction file too, for
            the refiner's multi-view PnP to choose from (:mod:`mirefine.data.predictions`).
        keep_heatmap: write the detection heatmap (at half the detection resolution, float16:
            150 KB for 640x480) into the prediction file, for the refiner's multi-view detection
            vote (:mod:`mirefine.nets.group_detect`).
        weak_thresholds: lower detection thresholds (each below ``detect_threshold``) whose blobs
            become further candidates for the refiner's joint multi-view PnP only (kept with the
            losing candidates; never the view's main prediction, so recall and single-view PnP
            do not change). An occluded object often leaves the heatmap between 0.15 and 0.5,
            or its blob merges with a neighbour's at 0.5.
        weak_candidates: at most this many blobs per weak threshold, largest first, each one
            whose box overlaps no earlier candidate's with IoU >= ``weak_overlap``.
        weak_overlap: see ``weak_candidates``.
        crop_variants: test-time augmentation of every crop: each ``(scale, dx, dy)`` is one more
            crop of the same image, its side ``scale`` times the crop's and its centre moved by
            ``(dx, dy)`` crop sides; the network runs on each, and the mask probabilities and the
            NOCS bin probabilities are resampled into the crop's pixels and averaged (the NOCS
            weighted by each variant's mask probability) before decoding (:func:`predict_crop`;
            the variants run as one batch). Empty (the default): the crop alone; on the real
            frames the variants helped some objects and hurt others at 2.5x the prediction time.
    """

    detect_width: int = 640
    detect_scales: tuple = (1.0,)
    object_detect_scales: tuple = ()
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
        if not _valid_scales(self.detect_scales):
            raise InputError(f"PredictConfig.detect_scales must be a non-empty list of numbers in (0, 4], got "
                             f"{self.detect_scales!r}")
        ids = []
        for pair in self.object_detect_scales:
            if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and isinstance(pair[0], (int, np.integer))
                    and not isinstance(pair[0], bool) and _valid_scales(pair[1])):
                raise InputError(f"PredictConfig.object_detect_scales must hold (obj_id, scales) pairs, each scale in "
                                 f"(0, 4], got {pair!r}")
            ids.append(int(pair[0]))
        if len(set(ids)) != len(ids):
            raise InputError(f"PredictConfig.object_detect_scales names an object twice: {sorted(ids)}")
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

    def scales_for(self, obj_id: int) -> tuple:
        """The detection scales of ``obj_id``: its own in ``object_detect_scales``, else ``detect_scales``."""
        for o, scales in self.object_detect_scales:
            if int(o) == int(obj_id):
                return tuple(scales)
        return tuple(self.detect_scales)


def _valid_scales(scales) -> bool:
    """``scales`` is a non-empty sequence of numbers in (0, 4]."""
    return isinstance(scales, (tuple, list)) and len(scales) > 0 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and 0.0 < x <= 4.0 for x in scales)


def with_recorded(cfg: PredictConfig, recorded: dict, given=()) -> PredictConfig:
    """``cfg`` with the settings a checkpoint records (:func:`mirefine.nets.checkpoint.read_predict_settings`)
    in place of those not named in ``given`` (the fields a user set, e.g. on the command line):
    a checkpoint knows at which scales its objects are found, a user's own choice comes first."""
    from dataclasses import replace

    use = {k: v for k, v in recorded.items() if k not in set(given)}
    return replace(cfg, **use) if use else cfg


#: Settings added after prediction folders were first recorded, with the value that behaves as
#: before: at that value they are left out of a folder's record, so earlier folders still resume.
LATER_SETTINGS = {"detect_scales": (1.0,), "object_detect_scales": ()}


def recorded_settings(cfg: PredictConfig) -> dict:
    """``cfg`` as prediction folders and caches record it (see :data:`LATER_SETTINGS`)."""
    from dataclasses import asdict

    return {k: v for k, v in asdict(cfg).items()
            if not (k in LATER_SETTINGS and tuple(v) == tuple(LATER_SETTINGS[k]))}


def run_network(net, image_uint8: np.ndarray, obj_id: int, input_noise: float = 0.0, seed: int = 0):
    """``(mask probability (H, W), NOCS (H, W, 3))`` of the network on one uint8 RGB image or crop;
    ``input_noise``: std of seeded Gaussian noise added to the image in [0, 1] (see PredictConfig)."""
    import torch

    from mirefine.nets.dpod import decode_bins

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

    from mirefine.nets.dpod import decode_bins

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
