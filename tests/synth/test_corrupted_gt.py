"""mirefine.synth.corrupted_gt: network-like predictions of a real scene from its ground truth,
seeded, one per annotated instance."""
import numpy as np

from mirefine.data.bop import BopModels, BopScene
from mirefine.data.predictions import read_prediction
from mirefine.synth.corrupted_gt import corrupted_gt_predictions
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
from mirefine.synth.tiny_bop import write_bop_dataset


def test_predictions_are_the_truth_with_errors_and_seeded(tmp_path, default_model):
    sc = make_scenario(default_model, CameraRig(views=2), Corruption.none(), seed=12)
    models_dir, scene_dir = write_bop_dataset(tmp_path / "ds", default_model, sc)
    models, scene = BopModels(models_dir), BopScene(scene_dir)
    first = corrupted_gt_predictions(models, scene, tmp_path / "gt", tmp_path / "a", seed=3)
    again = corrupted_gt_predictions(models, scene, tmp_path / "gt2", tmp_path / "b", seed=3)
    assert [p.name for p in first] == ["000000_000001.npz", "000001_000001.npz"]
    for p, q in zip(first, again):
        np.testing.assert_array_equal(read_prediction(p).nocs, read_prediction(q).nocs)
    pred = read_prediction(first[0])
    truth = sc.gt_mask[0]
    both = pred.mask & truth
    assert both.sum() > 0.8 * truth.sum()
    err = np.linalg.norm(default_model.from_nocs(pred.nocs[both]) - default_model.from_nocs(sc.gt_nocs[0][both]), axis=1)
    assert 1.0 < np.median(err) < 15.0                           # a few mm off, as a network
