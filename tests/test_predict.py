"""predict and pipeline on a tiny generated scene with RGB images."""
import json

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.core.errors import InputError
from mirefine.data.bop import BopScene
from mirefine.data.predictions import prediction_path, read_prediction
from mirefine.eval.detection import detection_box_iou, detection_recall
from mirefine.nets.detect import detect
from mirefine.nets.predict import predict_image, predict_scene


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


def test_input_noise_is_seeded_and_checked(oracle_net):
    from mirefine.nets.inference import PredictConfig, run_network

    img = np.full((32, 32, 3), 128, np.uint8)
    a = run_network(oracle_net(), img, 1, input_noise=0.03)[1]
    b = run_network(oracle_net(), img, 1, input_noise=0.03)[1]
    clean = run_network(oracle_net(), img, 1)[1]
    assert np.array_equal(a, b)                                               # deterministic
    assert not np.array_equal(a, clean) and np.array_equal(clean, run_network(oracle_net(), img, 1)[1])
    with pytest.raises(InputError, match=r"input_noise must be in \[0, 1\]"):
        PredictConfig(input_noise=-1.0)
    with pytest.raises(InputError, match=r"thresholds must be in \(0, 1\)"):
        PredictConfig(mask_threshold=1.5)


@pytest.fixture
def tiny_scene(tmp_path, default_model, rgb_scene_writer):
    return rgb_scene_writer(tmp_path, default_model, seed=3)


def test_pnp_verification_picks_the_object_over_larger_clutter(tiny_scene, default_model, oracle_net):
    """A larger blob of clutter (random colours: NOCS no rigid pose explains) wins by size alone;
    verified by PnP inliers, the true object's blob wins."""
    from mirefine.nets.detect import detect_candidates
    from mirefine.nets.inference import PredictConfig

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
    with pytest.raises(InputError, match="already exists"):
        predict_scene(BopScene(scene_dir), 1, ckpt, out)
    with pytest.raises(InputError, match=r"serves objects \[1\], not obj_id 5"):
        predict_scene(BopScene(scene_dir), 5, ckpt, tmp_path / "x")
    twice = predict_scene(BopScene(scene_dir), 1, ckpt, tmp_path / "some", im_ids=[2, 0, 2])   # each image once
    assert [r["im_id"] for r in twice] == [2, 0] and len(list((tmp_path / "some").glob("*.npz"))) == 2


def test_predict_cli_with_an_ensemble_of_checkpoints(tiny_scene, tmp_path, capsys):
    """``--checkpoint A B`` predicts with both networks' averaged probabilities: one network twice
    predicts as that network; networks for other objects are refused with both files named."""
    import shutil

    models_dir, scene_dir, ckpt, _ = tiny_scene
    twin = tmp_path / "twin.pt"
    shutil.copy(ckpt, twin)
    base = ["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--quiet"]
    assert main(base + ["--checkpoint", str(ckpt), "-o", str(tmp_path / "one")]) == 0
    assert main(base + ["--checkpoint", str(ckpt), str(twin), "-o", str(tmp_path / "two")]) == 0
    for i in range(4):
        a = read_prediction(prediction_path(tmp_path / "one", i, 1))
        b = read_prediction(prediction_path(tmp_path / "two", i, 1))
        assert (a.mask != b.mask).mean() < 1e-3
        both = a.mask & b.mask
        assert np.allclose(a.nocs[both], b.nocs[both], atol=1e-4)
    import torch

    state = torch.load(ckpt, weights_only=False)
    state["net_config"]["obj_ids"] = [1, 5]
    state["model"]["embed.weight"] = torch.cat([state["model"]["embed.weight"]] * 2)
    torch.save(state, tmp_path / "other.pt")
    assert main(base + ["--checkpoint", str(ckpt), str(tmp_path / "other.pt"), "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "other.pt serves objects [1, 5]" in err and "an ensemble's networks must agree" in err


def test_pipeline_cli_end_to_end_and_errors(tiny_scene, tmp_path, capsys, monkeypatch):
    models_dir, scene_dir, ckpt, _ = tiny_scene
    out = tmp_path / "res.csv"
    rc = main(["pipeline", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--checkpoint",
               str(ckpt), "--pred", str(tmp_path / "p"), "--views", "2", "-o", str(out), "--quiet"])
    report = json.loads(out.with_suffix(".json").read_text())
    assert rc == 0 and out.is_file() and report["groups"] and report["config"]["group_detect"]
    assert all("group_detect" in g for g in report["groups"])
    heat = read_prediction(prediction_path(tmp_path / "p", 0, 1)).detect_prob       # kept for the vote
    assert heat is not None and heat.shape == (240, 320) and 0 <= heat.min() and heat.max() <= 1
    # run again: the predictions are there; say how to refine them again instead of a bare "exists"
    again = ["pipeline", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--checkpoint",
             str(ckpt), "--pred", str(tmp_path / "p"), "--views", "2", "-o", str(tmp_path / "res2.csv"), "--quiet"]
    assert main(again) == 2
    err = capsys.readouterr().err
    assert "already holds predictions of obj_id 1 (4 images" in err and f"--pred {tmp_path / 'p'} --group-detect --checkpoint {ckpt}" in err
    assert not (tmp_path / "res2.csv").exists()
    assert main(again + ["--im-ids", "0", "1", "--overwrite"]) == 0            # anew, for two images only
    assert sorted(json.loads((tmp_path / "res2.json").read_text())["groups"][0]["im_ids"]) == [0, 1]
    # the bundled checkpoint is the default; where it is missing (e.g. a copy without it), a clear message
    import mirefine.nets.predict as predict_module

    assert main(["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "-o",
                 str(tmp_path / "q"), "--quiet"]) == 0
    assert len(list((tmp_path / "q").glob("*_000001.npz"))) == 4
    monkeypatch.setattr(predict_module, "BUNDLED_CHECKPOINT", tmp_path / "gone" / "lmo.pt")
    assert main(["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "-o",
                 str(tmp_path / "q2"), "--quiet"]) == 2
    assert "bundled checkpoint" in capsys.readouterr().err
    import shutil

    shutil.rmtree(scene_dir / "rgb")
    assert main(["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--checkpoint",
                 str(ckpt), "-o", str(tmp_path / "r"), "--quiet"]) == 2
    assert "no rgb/ folder" in capsys.readouterr().err
    assert main(["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "7", "--checkpoint",
                 str(ckpt), "--quiet"]) == 2
    assert "unknown obj_id 7" in capsys.readouterr().err


def test_box_iou_against_bop_boxes():
    # BOP bbox (x, y, w, h) covers pixels x..x+w-1, i.e. edges [x - 0.5, x + w - 0.5]
    assert detection_box_iou((9.5, 19.5, 39.5, 59.5), (10, 20, 30, 40)) == 1.0
    assert abs(detection_box_iou((9.5, 19.5, 24.5, 59.5), (10, 20, 30, 40)) - 0.5) < 1e-12
    assert abs(detection_box_iou((24.5, 19.5, 54.5, 59.5), (10, 20, 30, 40)) - 1 / 3) < 1e-12
    assert detection_box_iou((100, 100, 110, 110), (10, 20, 30, 40)) == 0.0


def test_refine_with_group_detection_notes_files_without_heatmaps(tiny_scene, tmp_path, oracle_net):
    """Prediction files made without the heatmap still refine with a group detector: the vote is
    skipped (said once in the log), the re-crop still runs."""
    from mirefine.data.bop import BopModels
    from mirefine.nets.group_detect import GroupDetector
    from mirefine.nets.inference import PredictConfig
    from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene
    from mirefine.refine.config import RefineConfig

    models_dir, scene_dir, ckpt, _ = tiny_scene
    scene, models = BopScene(scene_dir), BopModels(models_dir)
    out = tmp_path / "no_heat"
    predict_scene(scene, 1, ckpt, out, cfg=PredictConfig(keep_heatmap=False))
    assert read_prediction(prediction_path(out, 0, 1)).detect_prob is None
    msgs = []
    est, reports = refine_scene(models, scene, 1, SceneRunConfig(views=2), pred_dir=out, config=RefineConfig(iterations=2),
                                group_detector=GroupDetector(oracle_net(), 1, models.info[1].diameter, scene.load_rgb),
                                log=msgs.append)
    assert sum("hold no detection heatmap" in m for m in msgs) == 1
    assert len(reports) == 2 and all(r.group_detect is None for r in reports)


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


def test_crop_variants_off_is_the_plain_crop_and_on_keeps_an_exact_network_exact(tiny_scene, oracle_net):
    """No variants: exactly :func:`run_network` on the bilinear crop. Variants (scaled and shifted
    crops of the same image) resampled into the crop's pixels: an oracle whose output is a function
    of each pixel's colour gives the same mask and NOCS (up to the bilinear resampling at edges)."""
    from mirefine.core.crop import crop_around_mask
    from mirefine.nets.inference import PredictConfig, predict_crop, run_network

    _, scene_dir, _, sc = tiny_scene
    img = BopScene(scene_dir).load_rgb(0)
    crop = crop_around_mask(sc.gt_mask[0], size=128, margin=0.6)
    plain = predict_crop(oracle_net(), img, crop, 1)
    ref = run_network(oracle_net(), crop.sample_bilinear(img), 1)
    assert np.array_equal(plain[0], ref[0]) and np.array_equal(plain[1], ref[1])
    # the crop itself as its only "variant": resampled onto its own pixel centres, unchanged
    same = predict_crop(oracle_net(), img, crop, 1, PredictConfig(crop_variants=((1.0, 0.0, 0.0),)))
    assert np.allclose(same[0], ref[0], atol=1e-5) and np.abs(same[1] - ref[1])[ref[0] > 0.5].max() < 1e-4
    cfg = PredictConfig(crop_variants=((0.85, 0.0, 0.0), (1.2, 0.0, 0.0), (1.0, 0.08, -0.05)))
    prob, nocs = predict_crop(oracle_net(), img, crop, 1, cfg)
    assert prob.shape == (128, 128) and nocs.shape == (128, 128, 3) and np.isfinite(nocs).all()
    m0, m1 = ref[0] > 0.5, prob > 0.5
    assert (m0 & m1).sum() / (m0 | m1).sum() > 0.97
    both = m0 & m1
    assert np.median(np.abs(nocs[both] - ref[1][both])) < 1.0 / 64            # a quarter of the oracle's 16 bins


def test_crop_variants_average_out_noise_of_the_network(tiny_scene, oracle_net):
    """A network whose NOCS bins are noisy per pixel of its input: averaging 8 variants' bin
    probabilities in the crop's frame brings the NOCS closer to the noiseless oracle's."""
    import torch

    from mirefine.core.crop import crop_around_mask
    from mirefine.nets.inference import PredictConfig, predict_crop, run_network

    class NoisyOracle(oracle_net):
        calls = 0

        def __call__(self, x, obj_ids):
            logits, nocs = super().__call__(x, obj_ids)
            gen = torch.Generator().manual_seed(NoisyOracle.calls)
            NoisyOracle.calls += 1
            return logits, nocs / 20 * 2 + torch.randn(nocs.shape, generator=gen) * 2.0

    _, scene_dir, _, sc = tiny_scene
    img = BopScene(scene_dir).load_rgb(0)
    crop = crop_around_mask(sc.gt_mask[0], size=128, margin=0.6)
    clean_prob, clean = run_network(oracle_net(), crop.sample_bilinear(img), 1)
    inside = clean_prob > 0.5
    single = predict_crop(NoisyOracle(), img, crop, 1)[1]
    cfg = PredictConfig(crop_variants=tuple((s, dx, 0.0) for s in (0.9, 1.0, 1.1) for dx in (-0.03, 0.03))
                        + ((1.0, 0.0, 0.03), (1.0, 0.0, -0.03)))
    averaged = predict_crop(NoisyOracle(), img, crop, 1, cfg)[1]
    err_single = np.abs(single[inside] - clean[inside]).mean()
    err_averaged = np.abs(averaged[inside] - clean[inside]).mean()
    assert err_averaged < 0.6 * err_single, (err_single, err_averaged)


def test_crop_variants_are_checked():
    from mirefine.nets.inference import PredictConfig

    with pytest.raises(InputError, match=r"crop_variants must hold \(scale > 0, dx, dy\) triples"):
        PredictConfig(crop_variants=((0.0, 0.0, 0.0),))
    with pytest.raises(InputError, match=r"crop_variants must hold"):
        PredictConfig(crop_variants=((1.0, 0.0),))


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
