"""mirefine.eval.domain_gap: with an oracle network every ground-truth crop scores a near-perfect mask,
a small NOCS error, a PnP success and no flip; a symmetric object's NOCS error is against the
nearest twin; a half turn is a flip about its axis, and no flip where it is a symmetry."""
from __future__ import annotations

import numpy as np

from mirefine.eval.domain_gap import FLIP_DEG, flip_of, nocs_twins, real_rows, summarize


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
    assert s["flip"] == 0.0 and s["flip_axes"] == {"x": 0, "y": 0, "z": 0}
    blind = summarize([(0.0, None, False, None)] * 3)
    assert blind == {"crops": 3, "mask_iou": 0.0, "nocs_err_mm": None, "PnP": 0.0, "flip": 0.0,
                     "flip_axes": {"x": 0, "y": 0, "z": 0}}
    assert np.isfinite(blind["mask_iou"])


def test_nocs_error_of_a_symmetric_object_is_against_the_nearest_twin(lmo_dir):
    from mirefine.data.bop import BopModels

    info = BopModels(lmo_dir / "models").info
    assert len(nocs_twins(info[1])) == 1
    twins = nocs_twins(info[11])                          # the glue: identity and the half turn's inverse
    assert len(twins) == 2 and np.allclose(twins[0], np.eye(4))
    np.testing.assert_allclose(twins[1] @ info[11].symmetries_discrete[0], np.eye(4), atol=1e-9)


def test_a_half_turn_is_a_flip_about_its_axis_unless_it_is_a_symmetry(lmo_dir):
    from scipy.spatial.transform import Rotation

    from mirefine.data.bop import BopModels

    info = BopModels(lmo_dir / "models").info
    R_gt = Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_matrix()
    for axis, name in ((np.array([0.0, 1.0, 0.0]), "y"), (np.array([0.0, 0.0, 1.0]), "z"), (np.array([1.0, 0, 0]), "x")):
        turned = R_gt @ Rotation.from_rotvec(np.pi * axis).as_matrix()         # a half turn in the model frame
        angle, found = flip_of(turned, R_gt, nocs_twins(info[8]))               # the driller: no symmetry
        assert angle > 179.0 and found == name
        small = R_gt @ Rotation.from_rotvec(np.radians(10.0) * axis).as_matrix()
        assert abs(flip_of(small, R_gt, nocs_twins(info[8]))[0] - 10.0) < 1e-6
    S = info[11].symmetries_discrete[0][:3, :3]                                  # the glue's own half turn
    assert flip_of(R_gt @ S, R_gt, nocs_twins(info[11]))[0] < 1e-6 < FLIP_DEG
    S90 = Rotation.from_rotvec([0.0, 0.0, np.pi / 2]).as_matrix()               # a quarter-turn symmetry: not its own
    twins = np.stack([np.eye(4), np.linalg.inv(np.block([[S90, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))])
    assert flip_of(R_gt @ S90, R_gt, twins)[0] < 1e-6                          # inverse: the twin must be inverted back
    rows = [(0.5, 3.0, False, (175.0, "y")), (0.5, 3.0, True, (3.0, "x")), (0.5, None, False, None), (0.5, 3.0, False, (130.0, "z"))]
    s = summarize(rows)
    assert s["flip"] == 50.0 and s["flip_axes"] == {"x": 0, "y": 1, "z": 1}
