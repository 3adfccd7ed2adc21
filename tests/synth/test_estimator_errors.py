"""mirefine.synth.estimator_errors: the single-view estimator error model: a bias shared by the
views of an object, per-view errors larger in depth than sideways, every magnitude scaled."""
import numpy as np
import pytest

from mirefine.core.errors import ConfigError
from mirefine.core.geometry import invert_rigid, look_at
from mirefine.synth.estimator_errors import EstimatorErrors

CENTRE = np.array([1.0, -2.0, 3.0])
DIAMETER = 100.0


def _views(count=40, seed=0):
    rng = np.random.default_rng(seed)
    eyes = rng.normal(size=(count, 3))
    eyes = 600.0 * eyes / np.linalg.norm(eyes, axis=1, keepdims=True)
    return {k: look_at(e, CENTRE, up=(0.0, 0.0, 1.0)) for k, e in enumerate(eyes)}       # world = model frame


def test_the_bias_alone_is_the_same_in_every_view():
    gt = _views()
    est = EstimatorErrors(rotation_deg=0, lateral=0, depth=0).estimates(gt, CENTRE, DIAMETER, np.random.default_rng(1))
    in_model = [invert_rigid(gt[k]) @ est[k] for k in gt]             # the model-frame error of each view
    for B in in_model[1:]:
        np.testing.assert_allclose(B, in_model[0], atol=1e-9)
    assert not np.allclose(in_model[0], np.eye(4))


def test_per_view_errors_are_larger_in_depth_than_sideways():
    gt = _views(400)
    est = EstimatorErrors(bias_rotation_deg=0, bias_translation=0, rotation_deg=0).estimates(
        gt, CENTRE, DIAMETER, np.random.default_rng(2))
    shifts = np.stack([(est[k][:3, :3] @ CENTRE + est[k][:3, 3]) - (gt[k][:3, :3] @ CENTRE + gt[k][:3, 3]) for k in gt])
    std = shifts.std(axis=0) / DIAMETER                              # camera x, y, z
    np.testing.assert_allclose(std, [0.03, 0.03, 0.2], rtol=0.15)


def test_scale_multiplies_every_magnitude_and_zero_is_the_truth():
    gt = _views(5)
    exact = EstimatorErrors(scale=0.0).estimates(gt, CENTRE, DIAMETER, np.random.default_rng(3))
    for k in gt:
        np.testing.assert_allclose(exact[k], gt[k], atol=1e-12)
    one = EstimatorErrors().estimates(gt, CENTRE, DIAMETER, np.random.default_rng(3))
    two = EstimatorErrors(scale=2.0).estimates(gt, CENTRE, DIAMETER, np.random.default_rng(3))
    d1 = np.linalg.norm(one[0][:3, 3] - gt[0][:3, 3])
    d2 = np.linalg.norm(two[0][:3, 3] - gt[0][:3, 3])
    assert 1.5 < d2 / d1 < 2.5


def test_a_bad_magnitude_names_the_field():
    with pytest.raises(ConfigError, match="EstimatorErrors.depth must be a finite number >= 0, got -1"):
        EstimatorErrors(depth=-1)


def test_peer_errors_draw_each_kind_at_its_rate_and_put_symmetric_starts_in_random_frames():
    from mirefine.core.geometry import pose_change
    from mirefine.synth.estimator_errors import PeerErrors

    centre, diameter = np.array([1.0, 2.0, 3.0]), 100.0
    flip = np.eye(4)
    flip[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    flip[:3, 3] = 2 * np.array([centre[0], centre[1], 0.0])
    syms = np.stack([np.eye(4), flip])
    gt = {k: np.eye(4) for k in range(4000)}
    for k, T in gt.items():
        T[:3, 3] = [0.0, 0.0, 800.0 + k % 7]
    peers = PeerErrors(right=0.6, flip=0.1, wrong=0.2, right_scale=0.0)
    est, kinds = peers.estimates(gt, centre, diameter, np.random.default_rng(0), symmetries=syms)
    counts = {k: sum(v == k for v in kinds.values()) / len(gt) for k in ("right", "flip", "wrong", "missing")}
    assert counts == pytest.approx({"right": 0.6, "flip": 0.1, "wrong": 0.2, "missing": 0.1}, abs=0.03)
    assert set(est) == {k for k, v in kinds.items() if v != "missing"}
    right = [k for k, v in kinds.items() if v == "right"]
    in_other_frame = [np.allclose(est[k], gt[k] @ flip) for k in right]
    assert all(np.allclose(est[k], gt[k]) or np.allclose(est[k], gt[k] @ flip) for k in right)   # scale 0: exact
    assert 0.4 < np.mean(in_other_frame) < 0.6
    wrong = [pose_change(est[k], gt[k], diameter / 2, centre) for k, v in kinds.items() if v == "wrong"]
    assert min(wrong) > 0.3 * diameter
    with pytest.raises(ConfigError, match="right \\+ flip \\+ wrong must be at most 1"):
        PeerErrors(right=0.8, flip=0.2, wrong=0.1)
