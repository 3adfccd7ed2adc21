"""mirefine.eval.domain_gap: with an oracle network every ground-truth crop scores a near-perfect mask,
a small NOCS error and a PnP success; a symmetric object's NOCS error is against the nearest twin."""
from __future__ import annotations

import numpy as np

from mirefine.eval.domain_gap import nocs_twins, real_rows, summarize


def test_ground_truth_crops_score_perfectly_with_an_oracle(tmp_path, default_model, rgb_scene_writer, oracle_net):
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.nets.inference import PredictConfig
    from mirefine.synth.render_gt import render_scene_gt

    models_dir, scene_dir, _, _ = rgb_scene_writer(tmp_path, default_model, seed=3)
    models, scene = BopModels(models_dir), BopScene(scene_dir)
    render_scene_gt(models, scene, tmp_path / "gt")
    rows = real_rows(oracle_net([1]), models, scene, 1, tmp_path / "gt", 100, PredictConfig(input_noise=0.0))
    assert len(rows) == 4
    s = summarize(rows)
    assert s["mask_iou"] > 0.9, s
    assert s["nocs_err_mm"] < 0.03 * default_model.diameter, s
    assert s["PnP"] == 100.0, s
    # a network that sees nothing scores zero, not NaN
    blind = summarize([(0.0, None, False)] * 3)
    assert blind == {"crops": 3, "mask_iou": 0.0, "nocs_err_mm": None, "PnP": 0.0}
    assert np.isfinite(blind["mask_iou"])


def test_nocs_error_of_a_symmetric_object_is_against_the_nearest_twin(lmo_dir):
    from mirefine.data.bop import BopModels

    info = BopModels(lmo_dir / "models").info
    assert len(nocs_twins(info[1])) == 1
    twins = nocs_twins(info[11])                          # the glue: identity and the half turn's inverse
    assert len(twins) == 2 and np.allclose(twins[0], np.eye(4))
    np.testing.assert_allclose(twins[1] @ info[11].symmetries_discrete[0], np.eye(4), atol=1e-9)
