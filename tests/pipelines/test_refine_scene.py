"""mirefine.pipelines.refine_scene: scene settings, the plan of groups (from predictions or from starting
poses), and the multi-view detection's notes."""
import pytest

from mirefine.core.errors import InputError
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


def test_scene_run_settings_are_checked():
    from mirefine.core.errors import ConfigError
    from mirefine.pipelines.refine_scene import SceneRunConfig

    assert SceneRunConfig().views == 4 and not SceneRunConfig().noisy and SceneRunConfig(rel_noise_rot=1.0).noisy
    for change, field in ((dict(views=0), "views"), (dict(strategy="nearest"), "strategy"),
                          (dict(relative_poses="imu"), "relative_poses"), (dict(rel_noise_trans=-0.1), "rel_noise_trans")):
        with pytest.raises(ConfigError, match=f"SceneRunConfig.{field} must be") as info:
            SceneRunConfig(**change)
        assert info.value.field == field


def test_the_plan_groups_the_frames_with_predictions(tiny_bop):
    from mirefine.data.bop import BopScene
    from mirefine.pipelines.refine_scene import SceneRunConfig, plan_scene

    _, scene_dir, sc = tiny_bop
    scene = BopScene(scene_dir)
    notes = []
    plan = plan_scene(scene, 1, SceneRunConfig(views=4, seed=1), log=notes.append)
    assert plan.frames == scene.im_ids and plan.source == "extrinsics"
    assert sorted(i for g in plan.groups for i in g) == scene.im_ids and [len(g) for g in plan.groups] == [4, 2]
    assert plan_scene(scene, 1, SceneRunConfig(views=4, seed=1), log=notes.append).groups == plan.groups   # seeded
    gt_plan = plan_scene(scene, 1, SceneRunConfig(views=3, relative_poses="gt"), im_ids=[0, 2, 2, 4], log=notes.append)
    assert gt_plan.source == "gt" and gt_plan.frames == [0, 2, 4]
    assert any("paper's protocol" in n for n in notes)
    with pytest.raises(InputError, match="prediction folder not found"):
        plan_scene(scene, 1, SceneRunConfig(), pred_dir=scene_dir / "nope", log=notes.append)


def test_photographs_are_read_for_the_image_terms_and_auto_falls_back_without(tiny_scene):
    from mirefine.pipelines.refine_scene import photograph

    _, scene_dir, _, _ = tiny_scene
    scene = BopScene(scene_dir)
    assert photograph(scene, 0, "nocs") is None
    assert photograph(scene, 0, "nocs+image").shape == (scene.image_size[1], scene.image_size[0], 3)
    (scene_dir / "rgb" / "000001.png").unlink()
    notes = []
    assert photograph(scene, 1, "auto", log=notes.append) is None
    assert "no rgb image for im_id 1" in notes[0] and "000001.png" in notes[0] and "nocs loss" in notes[0]
    with pytest.raises(InputError, match=r"no rgb image for im_id 1 \(looked for rgb/000001.png"):
        photograph(scene, 1, "nocs+image")
