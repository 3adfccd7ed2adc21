"""render-gt, cameras-from-gt, eval and overlay on the real LM-O sample and generated scenes."""
import json
import shutil

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.results import PoseEstimate, write_results


@pytest.fixture(scope="module")
def lmo_small(lmo_dir, tmp_path_factory):
    """Three LM-O images (scene folder copied without images, rgb linked) for fast tests."""
    root = tmp_path_factory.mktemp("lmo")
    src = lmo_dir / "test" / "000002"
    dst = root / "test" / "000002"
    dst.mkdir(parents=True)
    keep = ["3", "8", "17"]
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        data = json.loads((src / name).read_text())
        (dst / name).write_text(json.dumps({k: data[k] for k in keep}))
    (dst / "rgb").symlink_to(src / "rgb")
    shutil.copy(lmo_dir / "camera.json", root / "camera.json")
    return root, dst


def test_eval_ground_truth_is_perfect_and_shifted_is_not(lmo_dir, lmo_small, tmp_path, capsys):
    _, scene_dir = lmo_small
    scene = BopScene(scene_dir)
    exact, shifted = [], []
    for im_id, recs in scene.gt.items():
        for g in recs:
            T = g.model_to_camera
            exact.append(PoseEstimate(2, im_id, g.obj_id, 1.0, T[:3, :3], T[:3, 3], 0.1))
            shifted.append(PoseEstimate(2, im_id, g.obj_id, 1.0, T[:3, :3], T[:3, 3] + [0, 0, 30.0], 0.1))
    a, b = write_results(tmp_path / "exact.csv", exact), write_results(tmp_path / "shifted.csv", shifted)
    summary, errors, plot = tmp_path / "s.json", tmp_path / "e.csv", tmp_path / "p.png"
    assert main(["eval", "--models", str(lmo_dir / "models_eval"), "--scene", str(scene_dir), "--results", str(a), str(b),
                 "--errors", str(errors), "-o", str(summary), "--plot", str(plot)]) == 0
    text = capsys.readouterr().out
    assert "no depth images" in text and "AR_MSSD" in text
    doc = json.loads(summary.read_text())
    ex, sh = doc["results"][str(a)]["mean"], doc["results"][str(b)]["mean"]
    assert ex["add_pct"] == 100.0 and ex["ar_mssd"] == 1.0 and ex["ar_mspd"] == 1.0 and ex["ar"] is None
    assert sh["add_pct"] < 60 and sh["ar_mssd"] < 0.7
    rows = (tmp_path / "e_exact.csv").read_text().splitlines()
    assert rows[0] == "scene_id,im_id,obj_id,add,adi,mssd,mspd,re_deg,te_mm" and len(rows) > 10
    assert plot.stat().st_size > 0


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


def test_missing_estimates_count_as_wrong_and_bad_targets_are_named(lmo_dir, lmo_small, tmp_path):
    from mirefine.eval.scores import compute_errors, summarize

    _, scene_dir = lmo_small
    scene, models = BopScene(scene_dir), BopModels(lmo_dir / "models_eval")
    g = scene.gt[3][0]
    one = [PoseEstimate(2, 3, g.obj_id, 1.0, g.model_to_camera[:3, :3], g.model_to_camera[:3, 3])]
    targets = [{"scene_id": 2, "im_id": i, "obj_id": g.obj_id, "inst_count": 1} for i in (3, 8, 17)]
    ev = summarize(compute_errors(models, scene, one, targets), models)
    assert ev.per_object[g.obj_id]["add_pct"] == pytest.approx(100 / 3)
    with pytest.raises(InputError, match="unknown obj_id 2"):
        compute_errors(models, scene, one, [{"scene_id": 2, "im_id": 3, "obj_id": 2, "inst_count": 1}])
    with pytest.raises(InputError, match=r"target image 47 \(obj_id 1\) is not in .*scene_gt.json, which has images "
                                         r"\[3, 8, 17\]: are the targets for another copy"):
        compute_errors(models, scene, one, [{"scene_id": 2, "im_id": 47, "obj_id": 1, "inst_count": 1}])


def test_mean_recalls_pool_every_target_as_bop_does():
    """bop_toolkit's AR is the recall over all targets at once: 41 wrong targets of one object and
    50 right ones of another give 50 / 91, not the mean of the objects' recalls (0.5)."""
    from types import SimpleNamespace

    from mirefine.eval.scores import ErrorRow, summarize

    info = {1: SimpleNamespace(diameter=100.0, is_symmetric=False), 5: SimpleNamespace(diameter=200.0, is_symmetric=False)}
    wrong = [ErrorRow(2, i, 1) for i in range(41)]                                   # no estimate: inf errors
    right = [ErrorRow(2, i, 5, add=0.0, adi=0.0, mssd=0.0, mspd=0.0, re_deg=0.0, te_mm=0.0, has_estimate=True)
             for i in range(50)]
    ev = summarize(wrong + right, SimpleNamespace(info=info), has_vsd=False)
    assert ev.per_object[1]["ar_mssd"] == 0.0 and ev.per_object[5]["ar_mssd"] == 1.0
    assert ev.mean["ar_mssd"] == pytest.approx(50 / 91) and ev.mean["ar_mspd"] == pytest.approx(50 / 91)
    assert ev.mean["add_pct"] == pytest.approx(50.0)                                 # the papers' mean over objects
    # MSSD thresholds scale with each target's own diameter: 15 mm passes 7 of 10 at 100 mm, 9 of 10 at 200 mm
    mid = [ErrorRow(2, 0, 1, mssd=15.0, has_estimate=True), ErrorRow(2, 0, 5, mssd=15.0, has_estimate=True)]
    ev = summarize(mid, SimpleNamespace(info=info), has_vsd=False)
    assert ev.mean["ar_mssd"] == pytest.approx(np.mean([ev.per_object[1]["ar_mssd"], ev.per_object[5]["ar_mssd"]]))
    assert ev.per_object[1]["ar_mssd"] == pytest.approx(0.7) and ev.per_object[5]["ar_mssd"] == pytest.approx(0.9)


def test_targets_below_the_visibility_minimum_are_left_out(lmo_dir, tmp_path, capsys):
    """BOP 2019 leaves out targets less than 10% visible: LM-O image 119's eggbox is 2.5% visible."""
    from mirefine.eval.scores import compute_errors

    scene_dir = lmo_dir / "test" / "000002"
    scene, models = BopScene(scene_dir), BopModels(lmo_dir / "models_eval")
    assert scene.gt_of(10)[119].visib_fract < 0.1 <= scene.gt_of(10)[124].visib_fract
    g = scene.gt_of(10)[124]
    est = [PoseEstimate(2, 124, 10, 1.0, g.model_to_camera[:3, :3], g.model_to_camera[:3, 3])]
    targets = [{"scene_id": 2, "im_id": i, "obj_id": 10, "inst_count": 1} for i in (119, 124)]
    assert [(r.im_id, r.has_estimate) for r in compute_errors(models, scene, est, targets)] == [(124, True)]
    kept = compute_errors(models, scene, est, targets, visib_gt_min=0.0)
    assert [(r.im_id, r.has_estimate) for r in kept] == [(119, False), (124, True)]
    res, tfile = write_results(tmp_path / "r.csv", est), tmp_path / "targets.json"
    tfile.write_text(json.dumps(targets))
    base = ["eval", "--models", str(lmo_dir / "models_eval"), "--scene", str(scene_dir), "--results", str(res),
            "--targets", str(tfile)]
    assert main(base) == 0
    out = capsys.readouterr().out
    assert "1 target(s) less than 0.1 visible" in out and "im 119 obj 10" in out and "1 targets" in out
    assert main(base + ["--visib-gt-min", "0"]) == 0
    assert "2 targets" in capsys.readouterr().out
    assert main(base + ["--visib-gt-min", "1.5"]) == 2
    assert "--visib-gt-min must be in [0, 1]" in capsys.readouterr().err
