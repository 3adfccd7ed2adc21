"""mirefine.synth.tiny_bop: a scenario written as a BOP dataset reads back with the same cameras,
ground truth and predictions."""
import numpy as np

from mirefine.data.bop import BopModels, BopScene
from mirefine.data.predictions import prediction_path, read_prediction
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
from mirefine.synth.tiny_bop import write_bop_dataset


def test_a_tiny_dataset_reads_back(tmp_path, default_model):
    sc = make_scenario(default_model, CameraRig(views=3), Corruption(), seed=9)
    models_dir, scene_dir = write_bop_dataset(tmp_path, default_model, sc, obj_id=4, scene_id=7)
    models, scene = BopModels(models_dir), BopScene(scene_dir)
    assert scene.scene_id == 7 and scene.im_ids == [0, 1, 2] and scene.has_extrinsics
    assert models.info_of(4).diameter == default_model.diameter
    for i in range(3):
        np.testing.assert_allclose(scene.cameras[i].world_to_camera, sc.cameras.world_to_camera[i], atol=1e-9)
        np.testing.assert_allclose(scene.gt_of(4)[i].model_to_camera, sc.gt_poses[i], atol=1e-9)
        pred = read_prediction(prediction_path(scene_dir / "pred", i, 4), scene.image_size)
        np.testing.assert_array_equal(pred.mask, sc.pred_mask[i])
    without = write_bop_dataset(tmp_path / "b", default_model, sc, extrinsics=False)[1]
    assert not BopScene(without).has_extrinsics
