"""mirefine.eval.vsd: VSD on a generated scene with depth, the distance image, and the error of the
truth, a miss and a depth offset."""
from __future__ import annotations

import numpy as np
import pytest

from mirefine.data.bop import BopModels, BopScene
from mirefine.data.results import PoseEstimate


def test_eval_vsd_on_a_generated_scene_with_depth(default_model, tmp_path):
    """VSD needs depth: render the truth's depth as the scene's depth image."""
    import cv2
    import torch

    from mirefine.core.geometry import Cameras
    from mirefine.eval.scores import compute_errors, summarize
    from mirefine.render import MitsubaRenderer
    from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
    from mirefine.synth.tiny_bop import write_bop_dataset

    sc = make_scenario(default_model, CameraRig(views=2), Corruption.none(), seed=1)
    models_dir, scene_dir = write_bop_dataset(tmp_path, default_model, sc, obj_id=1, scene_id=1)
    (scene_dir / "depth").mkdir()
    r = MitsubaRenderer(default_model, 640, 480)
    for i in range(2):
        with torch.no_grad():
            d = r.render(sc.gt_poses[i], Cameras.single(sc.cameras.intrinsics[i])).depth[0].numpy()
        cv2.imwrite(str(scene_dir / "depth" / f"{i:06d}.png"), np.round(d).astype(np.uint16))
    models, scene = BopModels(models_dir), BopScene(scene_dir)
    exact = [PoseEstimate(1, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3]) for i in range(2)]
    ev = summarize(compute_errors(models, scene, exact), models)
    assert ev.has_vsd and ev.mean["ar_vsd"] == pytest.approx(1.0, abs=0.02) and ev.mean["ar"] > 0.98
    far = [PoseEstimate(1, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3] + [25, 0, 0]) for i in range(2)]
    ev = summarize(compute_errors(models, scene, far), models)
    assert ev.mean["ar_vsd"] < 0.3


def test_depth_to_distance_is_the_ray_length():
    from mirefine.eval.vsd import depth_to_distance

    K = np.array([[100.0, 0, 1.0], [0, 100.0, 1.0], [0, 0, 1]])
    depth = np.full((3, 3), 500.0)
    d = depth_to_distance(depth, K)
    assert d[1, 1] == pytest.approx(500.0)                               # the principal point: depth itself
    assert d[0, 0] == pytest.approx(500.0 * np.sqrt(1 + 2 * 0.01 ** 2))


def test_vsd_is_zero_for_the_truth_and_one_for_a_pose_that_misses():
    from mirefine.eval.vsd import VSD_TAUS, vsd_errors

    K = np.array([[100.0, 0, 4.0], [0, 100.0, 4.0], [0, 0, 1]])
    truth = np.zeros((9, 9))
    truth[2:7, 2:7] = 400.0
    scene = truth.copy()
    assert np.allclose(vsd_errors(truth, truth, scene, K, diameter=100.0), 0.0)
    elsewhere = np.zeros((9, 9))
    elsewhere[0:2, 0:2] = 400.0
    assert np.allclose(vsd_errors(elsewhere, truth, scene, K, diameter=100.0), 1.0)
    deeper = np.where(truth > 0, 430.0, 0.0)                             # 30 mm behind: a 0.3 diameter error
    e = vsd_errors(deeper, truth, scene, K, diameter=100.0, delta=50.0)
    assert len(e) == len(VSD_TAUS) and np.all(e[np.array(VSD_TAUS) <= 0.25] == 1.0) and np.all(e[np.array(VSD_TAUS) > 0.31] == 0.0)
