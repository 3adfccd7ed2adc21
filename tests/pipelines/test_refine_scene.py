"""predict and pipeline on a tiny generated scene with RGB images."""
import pytest

from mirefine.data.bop import BopScene
from mirefine.data.predictions import prediction_path, read_prediction
from mirefine.nets.predict import predict_scene


@pytest.fixture
def tiny_scene(tmp_path, default_model, rgb_scene_writer):
    return rgb_scene_writer(tmp_path, default_model, seed=3)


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
