"""mirefine.nets.predict: detection, cropping and pasting are exact on an oracle, PnP verification
beats larger clutter, prediction files image-sized."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.data.bop import BopScene
from mirefine.data.predictions import prediction_path, read_prediction
from mirefine.eval.detection import detection_box_iou, detection_recall
from mirefine.nets.detect import detect
from mirefine.nets.predict import predict_image, predict_scene


@pytest.fixture
def tiny_scene(tmp_path, default_model, rgb_scene_writer):
    return rgb_scene_writer(tmp_path, default_model, seed=3)


def test_detect_crop_and_paste_back_are_exact_on_an_oracle(oracle_net):
    OracleNet = oracle_net
    img = np.zeros((240, 320, 3), np.uint8)
    img[60:121, 150:231] = (200, 120, 60)                                     # the "object"
    box = detect(OracleNet(), img, 1)
    assert box is not None
    assert abs(box[0] - 149.5) <= 1.5 and abs(box[2] - 230.5) <= 1.5 and abs(box[1] - 59.5) <= 1.5 and abs(box[3] - 120.5) <= 1.5
    nocs, mask, _ = predict_image(OracleNet(), img, 1)
    truth = img.mean(-1) > 0.2 * 255
    assert (mask & truth).sum() / (mask | truth).sum() > 0.97
    assert np.allclose(nocs[mask].mean(0), np.array([200, 120, 60]) / 255, atol=0.04)
    nothing = predict_image(OracleNet(), np.zeros_like(img), 1)
    assert nothing[2] is None and not nothing[1].any()


def test_pnp_verification_picks_the_object_over_larger_clutter(tiny_scene, default_model, oracle_net, monkeypatch):
    """A larger blob of clutter (random colours: NOCS no rigid pose explains) wins by size alone;
    verified by PnP inliers, the true object's blob wins. The verification counts RANSAC's inliers
    over all correspondences (``search_points=0``), as when the candidate choice was measured."""
    import mirefine.init.pnp as pnp
    from mirefine.nets.detect import detect_candidates
    from mirefine.nets.inference import PredictConfig

    seen = []
    solve = pnp.pnp_from_nocs
    monkeypatch.setattr(pnp, "pnp_from_nocs", lambda *a, **k: seen.append(a[4]) or solve(*a, **k))

    _, scene_dir, _, sc = tiny_scene
    scene = BopScene(scene_dir)
    img = scene.load_rgb(0).copy()
    rows, cols = np.nonzero(sc.gt_mask[0])
    truth = (cols.min() - 0.5, rows.min() - 0.5, cols.max() + 0.5, rows.max() + 0.5)
    side = int(1.3 * max(np.ptp(cols), np.ptp(rows))) + 1
    x0 = 5 if cols.min() > side + 10 else 634 - side                  # clutter beside the object
    assert x0 + side < cols.min() or x0 > cols.max(), "no room for the clutter in this fixture"
    y0 = max(0, min(479 - side, int(rows.mean()) - side // 2))
    img[y0:y0 + side, x0:x0 + side] = np.random.default_rng(0).integers(80, 256, (side, side, 3))
    cfg = PredictConfig(input_noise=0.0)
    boxes = detect_candidates(oracle_net(), img, 1, cfg)
    assert len(boxes) >= 2 and detection_box_iou(boxes[0], (x0, y0, side, side)) > 0.9      # clutter is largest
    _, _, unverified = predict_image(oracle_net(), img, 1, cfg)
    assert detection_box_iou(unverified, (x0, y0, side, side)) > 0.9
    nocs, mask, box = predict_image(oracle_net(), img, 1, cfg, model=default_model,
                                    intrinsics=scene.cameras[0].intrinsics)
    assert detection_box_iou(box, (truth[0] + 0.5, truth[1] + 0.5, truth[2] - truth[0], truth[3] - truth[1])) > 0.9
    assert (mask & sc.gt_mask[0]).sum() / (mask | sc.gt_mask[0]).sum() > 0.95
    assert len(seen) == len(boxes) and all(c.search_points == 0 for c in seen)
    # the losing candidate (the clutter) comes back as a crop for the multi-view PnP to weigh
    *same, others = predict_image(oracle_net(), img, 1, cfg, model=default_model,
                                  intrinsics=scene.cameras[0].intrinsics, return_candidates=True)
    assert np.array_equal(same[1], mask) and same[2] == box and len(others) == len(boxes) - 1
    crop, crop_mask, crop_nocs = others[0]
    clutter = crop.paste(crop_mask, 640, 480, fill=False)
    assert clutter[y0:y0 + side, x0:x0 + side].mean() > 0.8 and not (clutter & sc.gt_mask[0]).any()
    assert crop_nocs.shape == crop_mask.shape + (3,) and 0 <= crop_nocs.min() and crop_nocs.max() <= 1
    with pytest.raises(InputError, match="candidates must be a positive integer"):
        PredictConfig(candidates=0)


def test_predict_scene_writes_image_sized_files(tiny_scene, tmp_path):
    models_dir, scene_dir, ckpt, sc = tiny_scene
    out = tmp_path / "pred_out"
    records = predict_scene(BopScene(scene_dir), 1, ckpt, out)
    assert [r["im_id"] for r in records] == [0, 1, 2, 3]
    for i in range(4):
        p = read_prediction(prediction_path(out, i, 1), (640, 480))
        assert p.nocs.shape == (480, 640, 3) and p.mask.dtype == bool
    assert 0.0 <= detection_recall(BopScene(scene_dir), 1, records) <= 1.0
    stamps = [prediction_path(out, i, 1).stat().st_mtime_ns for i in range(4)]
    again = predict_scene(BopScene(scene_dir), 1, ckpt, out)           # the same settings: the files are kept
    assert [r["im_id"] for r in again] == [0, 1, 2, 3] and [r["box"] for r in again] == [r["box"] for r in records]
    assert [prediction_path(out, i, 1).stat().st_mtime_ns for i in range(4)] == stamps
    (out / "predict_000001.json").unlink()                              # files no run recorded: refused
    with pytest.raises(InputError, match="already exists"):
        predict_scene(BopScene(scene_dir), 1, ckpt, out)
    with pytest.raises(InputError, match=r"serves objects \[1\], not obj_id 5"):
        predict_scene(BopScene(scene_dir), 5, ckpt, tmp_path / "x")
    twice = predict_scene(BopScene(scene_dir), 1, ckpt, tmp_path / "some", im_ids=[2, 0, 2])   # each image once
    assert [r["im_id"] for r in twice] == [2, 0] and len(list((tmp_path / "some").glob("*.npz"))) == 2


def test_weak_candidates_reach_the_prediction_file_as_candidates_only(tiny_scene, oracle_net, default_model):
    """A dim copy of the object (below detect_threshold, above a weak threshold) is not detected and
    does not become the main prediction, but its crop comes back among the candidates."""
    from mirefine.nets.inference import PredictConfig

    class DimAwareOracle(oracle_net):
        def __call__(self, x, obj_ids):
            import torch

            logits, nocs = super().__call__(x, obj_ids)
            lum = x.mean(1)
            dim = (lum > 0.2 / 8) & (lum <= 0.2)                        # the object at 1/8 brightness
            # faint on the whole image (probability 0.35), clear on a crop of it (the network's input size)
            seen = torch.logit(torch.tensor(0.35)) if x.shape[-1] != 128 else torch.tensor(10.0)
            return torch.where(dim, seen, logits), nocs

    _, scene_dir, _, sc = tiny_scene
    scene = BopScene(scene_dir)
    img = (scene.load_rgb(0) // 8).astype(np.uint8)                    # the whole object dim
    cfg = PredictConfig(input_noise=0.0)
    nocs, mask, box, others = predict_image(DimAwareOracle(), img, 1, cfg, model=default_model,
                                            intrinsics=scene.cameras[0].intrinsics, return_candidates=True)
    assert box is None and not mask.any()                               # no detection at 0.5
    assert len(others) == 1
    crop, crop_mask, _ = others[0]
    pasted = crop.paste(crop_mask, 640, 480, fill=False)
    assert (pasted & sc.gt_mask[0]).sum() / sc.gt_mask[0].sum() > 0.9
    _, _, _, none = predict_image(DimAwareOracle(), img, 1, PredictConfig(input_noise=0.0, weak_thresholds=()),
                                  model=default_model, intrinsics=scene.cameras[0].intrinsics, return_candidates=True)
    assert none == []
