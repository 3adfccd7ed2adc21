"""mirefine.refine.scoring: the loss at a pose, the agreement that decides the start and the
safeguard, and the paper's reference-frame score."""
import numpy as np
import pytest

from mirefine.refine import MultiViewRefiner, RefineConfig, views_from_arrays
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario


@pytest.fixture(scope="module")
def setup(default_model):
    sc = make_scenario(default_model, CameraRig(views=3), Corruption.none(), seed=6)
    refiner = MultiViewRefiner(default_model, RefineConfig())
    cropped = refiner.crop(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))
    return sc, refiner.scorer(), cropped


def test_the_truth_explains_the_predictions_and_a_wrong_pose_does_not(default_model, setup):
    sc, scorer, c = setup
    truth = np.eye(4)                                      # world = model frame
    far = np.eye(4)
    far[:3, 3] = [0.3 * default_model.diameter, 0, 0]
    per_view = scorer.view_agreement(truth, c.cameras(), c.points, c.mask)
    assert per_view.shape == (3,) and per_view.min() > 0.95
    assert scorer.agreement(truth, c.cameras(), c.points, c.mask, np.ones(3)) > 0.95
    assert scorer.agreement(far, c.cameras(), c.points, c.mask, np.ones(3)) < 0.3
    assert scorer.agreement(truth, c.cameras(), c.points, c.mask, np.array([1.0, 0.0, 0.0])) == \
        pytest.approx(per_view[0], abs=1e-6)              # a weight 0 view does not count


def test_the_paper_score_ranks_the_truth_first(default_model, setup):
    sc, scorer, c = setup
    shifted = np.eye(4)
    shifted[:3, 3] = [0.05 * default_model.diameter, 0, 0]
    gone = np.eye(4)
    gone[:3, 3] = [0, 0, -5000.0]                          # behind every camera: no frame overlaps
    scores, losses, ious = scorer.paper_scores([np.eye(4), shifted, gone], c, 0.15 * default_model.diameter)
    assert scores[0] < scores[1] and np.isinf(scores[2])
    assert losses.shape == ious.shape == (3, 3) and ious[0].min() > 0.95 and np.all(ious[2] == 0)


def test_the_loss_at_the_truth_is_small_and_has_a_gradient(default_model, setup):
    import torch

    sc, scorer, c = setup
    T = torch.eye(4, dtype=torch.float64, requires_grad=True)
    terms, out = scorer.evaluate(T, c.cameras(), c.points, c.mask)
    terms.total.backward()
    assert torch.isfinite(T.grad).all() and terms.iou.min() > 0.95
    assert float(terms.residuals[terms.residuals > 0].median()) < 0.01 * default_model.diameter
