"""mirefine.data.bop: the BOP reader on the real LM-O sample, and malformed files named with their
field."""
import json
import shutil

import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels, BopScene, load_models_info, load_targets


def write(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return path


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


@pytest.mark.parametrize("name, content, message", [
    ("scene_camera.json", [], r"scene_camera.json: expected a JSON object keyed by id, got a list"),
    ("scene_gt.json", [1, 2], r"scene_gt.json: expected a JSON object keyed by id, got a list"),
    ("scene_gt_info.json", {"0": 5}, r"scene_gt_info.json, image 0: expected a list of objects"),
    ("depth_scale", "abc", r"scene_camera.json, image 0, field 'depth_scale': expected 1 number, got 'abc'"),
])
def test_malformed_scene_json_is_named(tiny_bop, tmp_path, name, content, message):
    from mirefine.data.bop import BopScene

    _, scene_dir, _ = tiny_bop
    scene = tmp_path / scene_dir.name
    shutil.copytree(scene_dir, scene, ignore=shutil.ignore_patterns("pred"))
    if name == "depth_scale":
        cams = json.loads((scene / "scene_camera.json").read_text())
        cams["0"]["depth_scale"] = content
        (scene / "scene_camera.json").write_text(json.dumps(cams))
    else:
        (scene / name).write_text(json.dumps(content))
    s = BopScene(scene, image_size=(640, 480))
    with pytest.raises(InputError, match=message):
        s.cameras, s.gt


def test_models_info_symmetries_must_be_lists(tmp_path):
    from mirefine.data.bop import load_models_info

    path = tmp_path / "models_info.json"
    path.write_text(json.dumps({"1": {"diameter": 10, "min_x": 0, "min_y": 0, "min_z": 0, "size_x": 1, "size_y": 1,
                                      "size_z": 1, "symmetries_discrete": 5}}))
    with pytest.raises(InputError, match=r"object 1, field 'symmetries_discrete': expected a list, got 5"):
        load_models_info(path)
