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


def test_detection_scales_pool_blobs_by_rank_and_drop_a_scale_s_repeats():
    """Two scales' maps of a 128 x 96 image: each scale's largest blob (in image pixels; the first
    scale's first), then each one's second; a blob that one scale repeats from another (box IoU >=
    weak_overlap) once; one map, or a list of one, gives what a single scale always gave."""
    from mirefine.nets.detect import (
        _blob_boxes,
        detect_candidates,
        fused_heatmap,
        weak_candidates,
    )
    from mirefine.nets.inference import PredictConfig

    full = np.zeros((48, 64), np.float32)              # scale 1: detection at half the image's width
    full[4:10, 4:10] = 0.9                             # 12 x 12 image px
    full[30:38, 40:50] = 0.9                           # 16 x 20 image px
    half = np.zeros((24, 32), np.float32)              # scale 0.5
    half[2:5, 2:5] = 0.9                               # the first blob again (12 x 12 image px)
    half[14:20, 2:8] = 0.9                             # 24 x 24 image px: the largest, yet second
    img = np.zeros((96, 128, 3), np.uint8)
    cfg = PredictConfig(min_pixels=4, detect_scales=(1.0, 0.5))
    boxes = detect_candidates(None, img, 1, cfg, prob=[full, half])
    assert boxes == [(79.5, 59.5, 99.5, 75.5), (7.5, 55.5, 31.5, 79.5), (7.5, 7.5, 19.5, 19.5)]
    assert detect_candidates(None, img, 1, cfg, prob=[full]) == detect_candidates(None, img, 1, cfg, prob=full) \
        == _blob_boxes(full, 0.5, 4, 128, 96)
    # faint copies: two boxes at 0.3 (the per-threshold limit), the third at 0.15
    assert weak_candidates([full * 0.4, half * 0.4], 128, 96, [], cfg) == boxes
    fused = fused_heatmap([full, half])
    assert fused.shape == full.shape and np.array_equal(fused >= full, np.ones_like(full, bool))
    assert fused[32, 8] > 0.5 and fused[16, 32] == 0.0               # the half map's blob, resampled
    assert fused_heatmap(full) is full


def test_a_smaller_detection_scale_finds_an_object_larger_than_the_network_learnt(oracle_net):
    """A network that marks an object only while it covers at most 40 x 40 of its input pixels (as a
    network trained on crops that show the object at most so large): a 60 x 60 object is missed at
    scale 1 and found, at its place, with scales (1, 0.5)."""
    import torch

    from mirefine.nets.detect import detect_candidates
    from mirefine.nets.inference import PredictConfig

    class SmallObjectsNet(oracle_net):
        def __call__(self, x, obj_ids):
            logits, nocs = super().__call__(x, obj_ids)
            bright = x.mean(1) > 0.2
            small = bright.flatten(1).sum(1) <= 40 * 40
            return torch.where(small[:, None, None], logits, torch.full_like(logits, -20.0)), nocs

    img = np.zeros((240, 320, 3), np.uint8)
    img[100:160, 200:260] = (200, 120, 60)
    assert detect_candidates(SmallObjectsNet(), img, 1, PredictConfig(detect_width=320)) == []
    boxes = detect_candidates(SmallObjectsNet(), img, 1, PredictConfig(detect_width=320, detect_scales=(1.0, 0.5)))
    assert len(boxes) == 1
    assert np.allclose(boxes[0], (199.5, 99.5, 259.5, 159.5), atol=1.0)
    # the scale set for this object alone: object 1 found, object 2 still at scale 1
    per_object = PredictConfig(detect_width=320, object_detect_scales=((1, (0.5,)),))
    assert np.allclose(detect_candidates(SmallObjectsNet(), img, 1, per_object)[0], boxes[0], atol=1.0)
    assert detect_candidates(SmallObjectsNet(), img, 2, per_object) == []


def test_detection_scales_are_checked_and_recorded_only_when_set():
    """Bad scales are refused by name; the default is left out of a predictions folder's record, so
    folders written before the setting existed still resume."""
    from mirefine.nets.inference import PredictConfig, recorded_settings

    for bad in ((), (0.0,), (-1.0,), (5.0,), ("a",), (True,)):
        with pytest.raises(InputError, match=r"detect_scales must be a non-empty list of numbers in \(0, 4\]"):
            PredictConfig(detect_scales=bad)
    for bad in (((8, ()),), ((8.0, (0.7,)),), ((8, (0.0,)),), ((8,),), ((8, (0.7,)), (8, (1.0,)))):
        with pytest.raises(InputError, match=r"object_detect_scales (must hold \(obj_id, scales\) pairs|names an object twice)"):
            PredictConfig(object_detect_scales=bad)
    assert "detect_scales" not in recorded_settings(PredictConfig())
    assert "object_detect_scales" not in recorded_settings(PredictConfig())
    assert recorded_settings(PredictConfig(object_detect_scales=((8, (0.7,)),)))["object_detect_scales"] == ((8, (0.7,)),)
    assert recorded_settings(PredictConfig(detect_scales=(1.0, 0.7)))["detect_scales"] == (1.0, 0.7)
