"""BOP reader on the real LM-O sample, prediction files, and malformed input."""
import json

import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels, BopScene, load_models_info, load_targets
from mirefine.data.predictions import prediction_path, read_prediction, write_prediction


def test_lmo_scene(lmo_dir):
    scene = BopScene(lmo_dir / "test" / "000002")
    assert scene.scene_id == 2 and len(scene.im_ids) == 50 and scene.image_size == (640, 480)
    cam = scene.cameras[3]
    assert cam.intrinsics.fx == pytest.approx(572.4114) and cam.intrinsics.fy == pytest.approx(573.57043)
    assert cam.world_to_camera is None and not scene.has_extrinsics
    gt = scene.gt[3]
    assert 6 <= len(gt) <= 8 and gt[0].obj_id == 1
    np.testing.assert_allclose(gt[0].model_to_camera[:3, 3], [161.68945982, -113.74032768, 1112.83112737])
    assert gt[0].px_count_visib == 225 and gt[0].bbox_visib == (401, 164, 20, 33)
    assert scene.obj_ids() == [1, 5, 6, 8, 9, 10, 11, 12]
    assert len(scene.gt_of(8)) > 40
    rgb = scene.load_rgb(3)
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    assert not scene.has_depth()


def test_lmo_models_and_symmetries(lmo_dir):
    models = BopModels(lmo_dir / "models")
    assert sorted(models.info) == [1, 5, 6, 8, 9, 10, 11, 12]
    assert models.info[10].is_symmetric and models.info[11].is_symmetric and not models.info[1].is_symmetric
    assert models.info[10].symmetries_discrete.shape == (1, 4, 4)
    m = models.load(1, face_count=500)
    assert len(m.faces) <= 500 and m.diameter == models.info[1].diameter
    assert models.load(1, face_count=500) is m                      # cached
    with pytest.raises(InputError, match=r"unknown obj_id 2: .* has models \[1, 5, 6"):
        models.load(2)
    targets = load_targets(lmo_dir / "test_targets_bop19.json")
    assert len(targets) == 368 and targets[0] == {"scene_id": 2, "im_id": 3, "obj_id": 1, "inst_count": 1}


def write(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return path


def test_malformed_files_name_file_and_field(tmp_path):
    p = write(tmp_path / "models_info.json", "{\"1\": {")
    with pytest.raises(InputError, match="models_info.json: malformed JSON at line 1"):
        load_models_info(p)
    write(p, {"1": {"diameter": 10, "min_x": 0, "min_y": 0, "min_z": 0, "size_x": 1, "size_y": 1}})
    with pytest.raises(InputError, match="models_info.json, object 1: missing field 'size_z'"):
        load_models_info(p)
    write(p, {"1": {"diameter": -1, "min_x": 0, "min_y": 0, "min_z": 0, "size_x": 1, "size_y": 1, "size_z": 1}})
    with pytest.raises(InputError, match="field 'diameter': must be > 0"):
        load_models_info(p)
    scene = tmp_path / "000001"
    write(scene / "scene_camera.json", {"0": {"cam_K": [1, 0, 0, 0, 1, 0, 0, 0]}})
    with pytest.raises(InputError, match=r"scene_camera.json, image 0, field 'cam_K': expected 9 numbers, got 8"):
        BopScene(scene, image_size=(64, 48)).cameras
    write(scene / "scene_gt.json", {"0": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "obj_id": 1}]})
    with pytest.raises(InputError, match=r"scene_gt.json, image 0, instance 0: missing field 'cam_t_m2c'"):
        BopScene(scene, image_size=(64, 48)).gt
    write(scene / "scene_gt.json", {"0": [{"cam_R_m2c": [2, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 1], "obj_id": 1}]})
    with pytest.raises(InputError, match="image 0, instance 0, cam_R_m2c is not orthonormal"):
        BopScene(scene, image_size=(64, 48)).gt
    with pytest.raises(InputError, match="scene folder not found"):
        BopScene(tmp_path / "missing")
    with pytest.raises(InputError, match="cannot tell the image size"):
        BopScene(scene).image_size


def test_mismatched_image_size_is_named(lmo_dir):
    scene = BopScene(lmo_dir / "test" / "000002", image_size=(320, 240))
    with pytest.raises(InputError, match=r"image is 640x480 but the scene's images are 320x240"):
        scene.load_rgb(3)


def test_prediction_files_round_trip_and_validate(tmp_path):
    nocs = np.random.default_rng(0).uniform(0, 1, size=(48, 64, 3)).astype(np.float32)
    mask = np.zeros((48, 64), bool)
    mask[10:20, 10:30] = True
    path = prediction_path(tmp_path, 7, 3)
    assert path.name == "000007_000003.npz"
    write_prediction(path, nocs, mask)
    pred = read_prediction(path, image_size=(64, 48))
    np.testing.assert_array_equal(pred.mask, mask)
    with pytest.raises(InputError, match="prediction is 64x48 but the image is 640x480"):
        read_prediction(path, image_size=(640, 480))
    bad = tmp_path / "bad.npz"
    np.savez(bad, nocs=nocs)
    with pytest.raises(InputError, match="bad.npz: missing array 'mask'"):
        read_prediction(bad)
    np.savez(bad, nocs=nocs * 3, mask=mask)
    with pytest.raises(InputError, match=r"field 'nocs' must lie in \[0, 1\]"):
        read_prediction(bad)
    np.savez(bad, nocs=nocs, mask=mask[:10])
    with pytest.raises(InputError, match="field 'mask' has shape"):
        read_prediction(bad)
    with pytest.raises(InputError, match="prediction file not found"):
        read_prediction(tmp_path / "none.npz")


def test_prediction_files_keep_the_other_detection_candidates(tmp_path):
    from mirefine.core.crop import Crop

    rng = np.random.default_rng(1)
    nocs = np.zeros((48, 64, 3), np.float32)
    mask = np.zeros((48, 64), bool)
    crop = Crop(30.5, 4.0, 16.0, 8)                    # 8x8 crop pixels over a 16 px square
    c_mask = np.zeros((8, 8), bool)
    c_mask[2:6, 1:7] = True
    c_nocs = rng.uniform(0, 1, (8, 8, 3)).astype(np.float32)
    path = write_prediction(tmp_path / "c.npz", nocs, mask, [(crop, c_mask, c_nocs)])
    pred = read_prediction(path, image_size=(64, 48))
    assert len(pred.candidate_crops) == 1 and pred.candidate_crops[0][0] == crop
    (full_nocs, full_mask), = pred.candidates()
    assert full_mask.shape == (48, 64) and full_mask.sum() == c_mask.sum() * 4       # 2x2 image px per crop px
    # pasting is the inverse of the crop's nearest-neighbour sampling (float16 storage: 1e-3)
    np.testing.assert_array_equal(crop.sample(full_mask, fill=False), c_mask)
    np.testing.assert_allclose(crop.sample(full_nocs)[c_mask], c_nocs[c_mask], atol=1e-3)
    assert not full_nocs[~full_mask].any()
    bad = tmp_path / "bad.npz"
    np.savez(bad, nocs=nocs, mask=mask, cand_crop=np.zeros((1, 3)), cand_mask=c_mask[None])
    with pytest.raises(InputError, match=r"bad.npz: candidate arrays come together; missing \['cand_nocs'\]"):
        read_prediction(bad)
    np.savez(bad, nocs=nocs, mask=mask, cand_crop=np.zeros((1, 3)), cand_mask=c_mask[None], cand_nocs=c_nocs[None])
    with pytest.raises(InputError, match="cand_crop' needs finite x0, y0 and a side > 0"):
        read_prediction(bad)


def test_prediction_files_keep_the_detection_heatmap(tmp_path):
    nocs = np.zeros((48, 64, 3), np.float32)
    mask = np.zeros((48, 64), bool)
    heat = np.random.default_rng(2).uniform(0, 1, (24, 32)).astype(np.float32)
    pred = read_prediction(write_prediction(tmp_path / "h.npz", nocs, mask, detect_prob=heat))
    assert pred.detect_prob.dtype == np.float32 and pred.detect_prob.shape == (24, 32)
    np.testing.assert_allclose(pred.detect_prob, heat, atol=1e-3)                 # float16 storage
    assert read_prediction(write_prediction(tmp_path / "n.npz", nocs, mask)).detect_prob is None
    bad = tmp_path / "bad.npz"
    np.savez(bad, nocs=nocs, mask=mask, detect_prob=np.full((24, 32), 1.5, np.float16))
    with pytest.raises(InputError, match=r"bad.npz: field 'detect_prob' must hold probabilities in \[0, 1\]"):
        read_prediction(bad)
    with pytest.raises(InputError, match=r"field 'detect_prob' must be a 2D map \(h, w\), got shape \(4,\)"):
        write_prediction(tmp_path / "b2.npz", nocs, mask, detect_prob=np.zeros(4))
