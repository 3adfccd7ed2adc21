"""mirefine.nets.symmetry: the twins' NOCS maps, the min-over-twins loss, and where the maps come from."""
import json
import shutil

import numpy as np
import pytest
import torch

from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels, ModelInfo
from mirefine.nets.dpod import network_loss, nocs_to_bins
from mirefine.nets.symmetry import (
    MAX_MAPS,
    nocs_symmetry_maps,
    symmetry_maps_for,
    twin_targets,
)


def _half_turn_info(centre=(5.0, -3.0, 0.0)):
    """A box symmetric under a half turn about the z axis through ``centre``."""
    c = np.asarray(centre)
    S = np.diag([-1.0, -1.0, 1.0, 1.0])
    S[:3, 3] = c - S[:3, :3] @ c
    return ModelInfo(1, 100.0, c - [30.0, 20.0, 10.0], np.array([60.0, 40.0, 20.0]), S[None])


def _logits_for(nocs, bins, sharp=20.0):
    """NOCS logits ``(B, 3, bins, S, S)`` peaked on the bins of ``nocs (B, S, S, 3)``."""
    idx = nocs_to_bins(nocs.permute(0, 3, 1, 2), bins)                         # (B, 3, S, S)
    return torch.nn.functional.one_hot(idx, bins).permute(0, 1, 4, 2, 3).float() * sharp


def test_half_turn_map_is_the_mirrored_box_and_matches_the_model_frame():
    info = _half_turn_info()
    maps = nocs_symmetry_maps(info)
    assert maps.shape == (2, 3, 4)
    np.testing.assert_allclose(maps[0], np.concatenate([np.eye(3), np.zeros((3, 1))], 1), atol=1e-7)
    n = np.random.default_rng(0).random((50, 3))
    twin = n @ maps[1, :, :3].T + maps[1, :, 3]
    np.testing.assert_allclose(twin, np.c_[1 - n[:, 0], 1 - n[:, 1], n[:, 2]], atol=1e-6)
    # against the model frame: a pixel showing x shows S^-1 x in the twin pose
    x = info.bbox_min + n * info.bbox_size
    Si = np.linalg.inv(info.symmetries_discrete[0])
    np.testing.assert_allclose(twin, (x @ Si[:3, :3].T + Si[:3, 3] - info.bbox_min) / info.bbox_size, atol=1e-6)


def test_asymmetric_and_continuous_objects(lmo_dir):
    info = BopModels(lmo_dir / "models").info
    assert nocs_symmetry_maps(info[1]).shape == (1, 3, 4)                       # the ape: identity only
    assert nocs_symmetry_maps(info[11]).shape == (2, 3, 4)                      # the glue: one half turn
    cyl = ModelInfo(2, 50.0, np.array([-10.0, -10, 0]), np.array([20.0, 20, 40]), np.zeros((0, 4, 4)),
                    ((np.array([0.0, 0, 1]), np.zeros(3)),))
    maps = nocs_symmetry_maps(cyl)
    assert 2 <= len(maps) <= MAX_MAPS
    # every map keeps the axis coordinate and the distance from the axis (square cross-section here)
    n = np.random.default_rng(1).random((20, 3))
    for m in maps:
        t = n @ m[:, :3].T + m[:, 3]
        np.testing.assert_allclose(t[:, 2], n[:, 2], atol=1e-6)
        np.testing.assert_allclose(np.hypot(t[:, 0] - 0.5, t[:, 1] - 0.5), np.hypot(n[:, 0] - 0.5, n[:, 1] - 0.5), atol=1e-5)
    with pytest.raises(InputError, match="max_maps must be a positive integer"):
        nocs_symmetry_maps(cyl, max_maps=0)


def test_loss_takes_each_crops_nearest_twin():
    torch.manual_seed(0)
    B, S, bins = 3, 8, 16
    maps = torch.as_tensor(nocs_symmetry_maps(_half_turn_info()))[None].repeat(B, 1, 1, 1)
    nocs = torch.rand(B, S, S, 3) * 0.8 + 0.1
    mask = torch.ones(B, S, S, dtype=torch.bool)
    mlog = torch.full((B, S, S), 5.0)
    twin = twin_targets(nocs, maps)[:, 1]
    # crop 0 predicts the target, crops 1-2 its twin: with the maps all are right
    pred = torch.cat([_logits_for(nocs[:1], bins), _logits_for(twin[1:], bins)])
    plain, _ = network_loss(mlog, pred, mask, nocs)
    aware, parts = network_loss(mlog, pred, mask, nocs, nocs_maps=maps)
    right, _ = network_loss(mlog, _logits_for(nocs, bins), mask, nocs)
    assert aware.item() == pytest.approx(right.item(), rel=1e-4)                 # as low as all-correct
    assert plain.item() > aware.item() + 5.0
    # identity-only maps are the plain loss
    eye = maps[:, :1]
    np.testing.assert_allclose(network_loss(mlog, pred, mask, nocs, nocs_maps=eye)[0].item(), plain.item(), rtol=1e-6)
    # the gradient reaches the logits
    pred = pred.clone().requires_grad_(True)
    network_loss(mlog, pred, mask, nocs, nocs_maps=maps)[0].backward()
    assert torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0


def test_maps_come_from_the_synth_folders_or_models(lmo_dir, tmp_path):
    folder = tmp_path / "obj11"
    folder.mkdir()
    (folder / "synth.json").write_text(json.dumps({"obj_id": 11, "models": str(lmo_dir / "models")}))
    maps = symmetry_maps_for([1, 11], [folder])
    assert maps[1].shape == (1, 3, 4) and maps[11].shape == (2, 3, 4)
    assert symmetry_maps_for([11], [], models_dir=lmo_dir / "models")[11].shape == (2, 3, 4)
    (folder / "synth.json").write_text(json.dumps({"obj_id": 11, "models": str(tmp_path / "gone")}))
    with pytest.raises(InputError, match=r"needs models_info.json entries for objects \[1, 11\].*--no-symmetry-aware"):
        symmetry_maps_for([1, 11], [folder])
    with pytest.raises(InputError, match="models folder not found"):
        symmetry_maps_for([11], [folder], models_dir=tmp_path / "gone")


def test_training_a_symmetric_object(lmo_dir, tmp_path):
    from mirefine.nets.train import TrainConfig, train
    from mirefine.synth.config import SynthConfig
    from mirefine.synth.training_crops import synthesize

    models = BopModels(lmo_dir / "models")
    synthesize(models, 11, 2, tmp_path / "obj11", SynthConfig(size=32, spp=2, shard_size=2, clutter=0), log=lambda m: None)
    cfg = TrainConfig(steps=2, batch_size=2, checkpoint_every=2, pretrained=False, decoder_width=16, bins=8)
    logs = []
    s = train([tmp_path / "obj11"], tmp_path / "run", cfg, log=logs.append)
    assert any("symmetry-aware NOCS loss for objects 11 (2 twins)" in m for m in logs)
    assert np.isfinite(s["final_loss"]) and s["config"]["symmetry_aware"] is True
    # without the models the run stops before training, naming the way out
    moved = tmp_path / "moved"
    shutil.copytree(tmp_path / "obj11", moved)
    meta = json.loads((moved / "synth.json").read_text())
    (moved / "synth.json").write_text(json.dumps({**meta, "models": "nowhere"}))
    with pytest.raises(InputError, match="--no-symmetry-aware"):
        train([moved], tmp_path / "run2", cfg, log=lambda m: None)
    plain = train([moved], tmp_path / "run3", TrainConfig(**{**cfg.__dict__, "symmetry_aware": False}), log=logs.append)
    assert np.isfinite(plain["final_loss"])
