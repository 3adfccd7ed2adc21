"""mirefine.nets.detect: weak candidates add faint blobs once and never the main prediction; the
heatmap and the boxes stay where their pixels are when the image is resized."""
import numpy as np
import pytest

from mirefine.core.errors import InputError


def test_weak_candidates_add_faint_blobs_once_and_never_the_main_prediction():
    """Blobs below detect_threshold become extra boxes, largest first per threshold; a faint halo
    around a strong blob (the same box, grown) and a blob already taken are not repeated."""
    from mirefine.nets.detect import detect_candidates, weak_candidates
    from mirefine.nets.inference import PredictConfig

    prob = np.zeros((48, 64), np.float32)
    prob[10:20, 10:20] = 0.9                       # strong: a detection at 0.5
    prob[10:21, 10:21] = np.maximum(prob[10:21, 10:21], 0.35)  # its halo at 0.3: box IoU 100/121
    prob[30:40, 40:52] = 0.35                      # faint: only at 0.3 and below
    prob[5:9, 50:56] = 0.2                         # fainter: only at 0.15
    prob[40:44, 5:9] = 0.2                         # fainter and smaller
    cfg = PredictConfig(min_pixels=4)
    strong = detect_candidates(None, np.zeros((48, 64, 3), np.uint8), 1, cfg, prob=prob)
    assert strong == [(9.5, 9.5, 19.5, 19.5)]
    weak = weak_candidates(prob, 64, 48, strong, cfg)
    assert weak == [(39.5, 29.5, 51.5, 39.5), (49.5, 4.5, 55.5, 8.5), (4.5, 39.5, 8.5, 43.5)]
    assert weak_candidates(prob, 64, 48, strong, PredictConfig(min_pixels=4, weak_candidates=1)) == weak[:2]
    assert weak_candidates(prob, 128, 96, [], PredictConfig(min_pixels=4, weak_thresholds=(0.3,)))[0] == \
        (2 * 10 - 0.5, 2 * 10 - 0.5, 2 * 21 - 0.5, 2 * 21 - 0.5)           # image coordinates, halo box
    assert weak_candidates(prob, 64, 48, strong, PredictConfig(weak_thresholds=())) == []
    with pytest.raises(InputError, match=r"weak_thresholds must be numbers in \(0, detect_threshold 0.5\)"):
        PredictConfig(weak_thresholds=(0.6,))
    with pytest.raises(InputError, match="weak_candidates must be an integer >= 0"):
        PredictConfig(weak_candidates=-1)
    with pytest.raises(InputError, match=r"weak_overlap must be in \(0, 1\]"):
        PredictConfig(weak_overlap=0.0)


def test_detection_heatmap_samples_the_image_where_its_pixels_are_when_enlarged(oracle_net):
    """Detection wider than the image: the image is enlarged bilinearly, so each heatmap pixel sees
    the image at its own centre (a network whose mask probability is the luminance, on a steep
    ramp, reads the ramp's value there: to 0.001 at twice the width, to 0.003 at 2.5x, where the
    uint8 image rounds; area averaging misplaced the samples by a quarter pixel at twice the width,
    0.004 on this ramp, and by up to 0.9 px at other ratios)."""
    import torch

    from mirefine.nets.detect import detection_heatmap
    from mirefine.nets.inference import PredictConfig

    class LuminanceNet(oracle_net):
        def __call__(self, x, obj_ids):
            logits, nocs = super().__call__(x, obj_ids)
            return torch.logit(x.mean(1).clamp(1e-4, 1 - 1e-4)), nocs

    u = np.arange(320, dtype=float)
    ramp = np.clip(4.0 * u, 0, 252)                                          # 4 levels per pixel, then flat
    img = np.repeat(np.repeat(ramp[None, :, None], 240, 0), 3, 2).astype(np.uint8)
    for width, tol in ((640, 0.001), (800, 0.003)):
        prob = detection_heatmap(LuminanceNet(), img, 1, PredictConfig(detect_width=width))
        scale = 320 / prob.shape[1]
        at = (np.arange(prob.shape[1]) + 0.5) * scale - 0.5                   # image coordinate of each column
        inside = (at > 2) & (at < 60)
        assert np.abs(prob[120, inside] - 4.0 * at[inside] / 255).max() < tol, width


def test_detection_boxes_stay_centred_when_the_image_is_enlarged_or_shrunk(oracle_net):
    """Detection at another width than the image's: the box of a bright rectangle keeps its centre
    when the image is enlarged (bilinear; within 0.3 px) or shrunk (area averaging; within the
    1 px that the coarser detection grid allows)."""
    from mirefine.nets.detect import detect
    from mirefine.nets.inference import PredictConfig

    img = np.zeros((240, 320, 3), np.uint8)
    img[61:122, 101:190] = (200, 120, 60)                                     # centre (145, 91)
    for width, tol in ((160, 1.0), (320, 0.3), (640, 0.3), (800, 0.3)):
        box = detect(oracle_net(), img, 1, PredictConfig(detect_width=width))
        assert box is not None
        centre = (0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]))
        assert abs(centre[0] - 145.0) <= tol and abs(centre[1] - 91.0) <= tol, (width, centre)
