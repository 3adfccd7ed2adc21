"""mirefine.eval.scores: missing estimates count as wrong, bad targets are named, and the mean recalls
pool every target as BOP does."""

import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.results import PoseEstimate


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




def test_leaving_out_the_unused_adds_changes_no_score(lmo_dir, lmo_small):
    """``every_adi=False`` skips the ADD-S of non-symmetric objects (NaN), keeps the symmetric
    ones', and every score of :func:`summarize` stays the same."""
    from mirefine.eval.scores import compute_errors, summarize

    _, scene_dir = lmo_small
    scene, models = BopScene(scene_dir), BopModels(lmo_dir / "models")
    rng = np.random.default_rng(0)
    estimates = []
    for im_id in (3, 8, 17):
        for g in scene.gt[im_id]:
            t = g.model_to_camera[:3, 3] + rng.normal(0, 8.0, 3)            # some right, some wrong
            estimates.append(PoseEstimate(2, im_id, g.obj_id, 1.0, g.model_to_camera[:3, :3], t))
    full = compute_errors(models, scene, estimates)
    lean = compute_errors(models, scene, estimates, every_adi=False)
    symmetric = {o for o, i in models.info.items() if i.is_symmetric}
    assert any(r.obj_id in symmetric for r in lean) and any(r.obj_id not in symmetric for r in lean)
    for a, b in zip(full, lean):
        assert (a.add, a.mssd, a.mspd) == (b.add, b.mssd, b.mspd)
        assert (b.adi == a.adi) if a.obj_id in symmetric else np.isnan(b.adi)
    one, two = summarize(full, models), summarize(lean, models)
    assert one.per_object == two.per_object and one.mean == two.mean
