"""Training: on tiny synth shards, checkpoints, resume, the saved network, bad input."""
import json

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels
from mirefine.nets.augment import augment
from mirefine.nets.checkpoint import load_network
from mirefine.nets.crop_data import load_crops
from mirefine.nets.dpod import predict_crops
from mirefine.nets.train import TrainConfig, train
from mirefine.synth.training_crops import SynthConfig, synthesize


@pytest.fixture(scope="module")
def tiny_data(lmo_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    models = BopModels(lmo_dir / "models")
    cfg = SynthConfig(size=32, spp=2, shard_size=3, clutter=0)
    for obj in (1, 9):
        synthesize(models, obj, 3, root / f"obj{obj}", cfg, log=lambda m: None)
    return [root / "obj1", root / "obj9"]


def test_train_checkpoints_resumes_and_saves(tiny_data, tmp_path):
    out = tmp_path / "run"
    cfg = TrainConfig(steps=4, batch_size=2, checkpoint_every=2, pretrained=False, decoder_width=16, bins=8)
    s = train(tiny_data, out, cfg, log=lambda m: None)
    assert s["obj_ids"] == [1, 9] and s["crops"] == 6 and s["train"] + s["val"] == 6
    assert (out / "checkpoint.pt").is_file() and (out / "loss.png").stat().st_size > 0
    logs = []
    s2 = train(tiny_data, out, TrainConfig(**{**cfg.__dict__, "steps": 6}), log=logs.append)
    assert any("resuming from step 4" in m for m in logs) and s2["steps"] == 6
    # a checkpoint from before a setting existed resumes (the setting at its default)
    import torch

    state = torch.load(out / "checkpoint.pt", weights_only=False)
    del state["config"]["blur_sigma"]
    torch.save(state, out / "checkpoint.pt")
    logs = []
    train(tiny_data, out, TrainConfig(**{**cfg.__dict__, "steps": 7}), log=logs.append)
    assert any("resuming from step 6" in m for m in logs)
    with pytest.raises(InputError, match="made with other settings"):
        train(tiny_data, out, TrainConfig(**{**cfg.__dict__, "lr": 0.5}), log=lambda m: None)
    net = load_network(out / "model.pt", obj_id=9)
    data = load_crops(tiny_data)
    mask, nocs = predict_crops(net, data.rgb[:2], [1, 1])
    assert mask.shape == (2, 32, 32) and np.isfinite(nocs).all()
    with pytest.raises(InputError, match=r"serves objects \[1, 9\], not obj_id 5"):
        load_network(out / "model.pt", obj_id=5)
    assert json.loads((out / "train.json").read_text())["steps"] == 7


def test_augmentation_cuts_the_mask_under_cutouts():
    import torch

    gen = torch.Generator().manual_seed(0)
    x = torch.rand(4, 3, 32, 32)
    m = torch.ones(4, 32, 32, dtype=torch.bool)
    n = torch.rand(4, 32, 32, 3)
    cfg = TrainConfig(cutouts=2, cutout_size=0.5)
    xa, ma, na = augment(x, m, n, cfg, gen)
    assert xa.shape == x.shape and 0 <= float(xa.min()) and float(xa.max()) <= 1
    assert ma.sum() < m.sum() and torch.equal(na, n)
    assert torch.equal(m, torch.ones(4, 32, 32, dtype=torch.bool))       # inputs untouched


def test_blur_removes_pixel_speckle_and_its_settings_are_checked():
    """Full blur must smooth per-pixel speckle (the synthetic crops' tell-tale, see domain_gap)."""
    import torch

    gen = torch.Generator().manual_seed(0)
    speckle = torch.rand(8, 3, 32, 32)
    m = torch.ones(8, 32, 32, dtype=torch.bool)
    n = torch.rand(8, 32, 32, 3)
    quiet = dict(brightness=0.0, contrast=0.0, saturation=0.0, noise_std=0.0, cutouts=0)
    sharp, _, _ = augment(speckle, m, n, TrainConfig(blur_prob=0.0, **quiet), gen)
    soft, _, _ = augment(speckle, m, n, TrainConfig(blur_prob=1.0, blur_sigma=(2.0, 2.0), **quiet), gen)

    def roughness(x):
        return float((x[..., 1:] - x[..., :-1]).abs().mean())

    assert roughness(soft) < 0.2 * roughness(sharp)
    assert abs(float(soft.mean()) - float(speckle.mean())) < 0.02           # blur keeps the mean
    with pytest.raises(InputError, match=r"blur_sigma \(--blur-sigma\) must be \(low, high\)"):
        TrainConfig(blur_sigma=(2.0, 1.0))
    with pytest.raises(InputError, match=r"blur_prob \(--blur-prob\) must be in \[0, 1\]"):
        TrainConfig(blur_prob=1.5)
    with pytest.raises(InputError, match=r"noise_std \(--noise-std\) must be in \[0, 1\]"):
        TrainConfig(noise_std=-0.1)


def test_noise_prob_leaves_clean_crops_clean_and_gamma_keeps_the_range():
    import torch

    gen = torch.Generator().manual_seed(0)
    flat = torch.full((64, 3, 16, 16), 0.5)
    m = torch.ones(64, 16, 16, dtype=torch.bool)
    n = torch.rand(64, 16, 16, 3)
    quiet = dict(brightness=0.0, contrast=0.0, saturation=0.0, blur_prob=0.0, cutouts=0, noise_std=0.05)
    out, _, _ = augment(flat, m, n, TrainConfig(noise_prob=0.5, **quiet), gen)
    rough = (out[..., 1:] - out[..., :-1]).abs().mean((1, 2, 3))
    clean = rough < 1e-6                                                    # constant crops stay constant
    assert 16 < int(clean.sum()) < 48 and float(rough[~clean].min()) > 0.02
    none, _, _ = augment(flat, m, n, TrainConfig(noise_prob=0.0, **quiet), gen)
    assert float((none[..., 1:] - none[..., :-1]).abs().max()) < 1e-6
    ramp = torch.linspace(0, 1, 16).expand(64, 3, 16, 16).contiguous()
    curved, _, _ = augment(ramp, m, n, TrainConfig(gamma=1.0, **dict(quiet, noise_std=0.0)), gen)
    assert 0 <= float(curved.min()) and float(curved.max()) <= 1
    mids = curved[..., 8].mean((1, 2)) / ramp[..., 8].mean((1, 2))            # mid-tones move both ways
    assert float(mids.min()) < 0.8 and float(mids.max()) > 1.2
    with pytest.raises(InputError, match=r"noise_prob \(--noise-prob\) must be in \[0, 1\]"):
        TrainConfig(noise_prob=2.0)
    with pytest.raises(InputError, match=r"gamma \(--gamma\) must be in \[0, 2\]"):
        TrainConfig(gamma=-1.0)


def test_train_cli_bad_input(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["train", "--data", str(tmp_path / "empty"), "-o", str(tmp_path / "run"), "--quiet"]) == 2
    assert "no shard_*.npz files" in capsys.readouterr().err
    with pytest.raises(InputError, match="checkpoint not found"):
        load_network(tmp_path / "none.pt")


def test_fine_tuning_from_a_checkpoint_with_folder_weights(tiny_data, tmp_path):
    cfg = TrainConfig(steps=2, batch_size=2, checkpoint_every=2, pretrained=False, decoder_width=16, bins=8)
    base = train(tiny_data, tmp_path / "base", cfg, log=lambda m: None)
    logs = []
    # fine-tune on obj 9 only, drawing every batch from the second folder (weight 0 for the first)
    s = train(tiny_data, tmp_path / "tuned", TrainConfig(**{**cfg.__dict__, "bins": 4}), log=logs.append,
              init_checkpoint=tmp_path / "base" / "model.pt", folder_weights=[0.0, 1.0])
    assert any("fine-tuning" in m for m in logs) and s["obj_ids"] == base["obj_ids"] == [1, 9]
    tuned = load_network(tmp_path / "tuned" / "model.pt", obj_id=1)
    assert tuned.config.bins == 8                       # the checkpoint's network settings are kept
    with pytest.raises(InputError, match=r"folder_weights \(--weights\) must be 2 non-negative numbers"):
        train(tiny_data, tmp_path / "x", cfg, folder_weights=[1.0], log=lambda m: None)
    with pytest.raises(InputError, match=r"serves objects \[1\]; the crops also hold \[9\]"):
        one = train(tiny_data[:1], tmp_path / "one", cfg, log=lambda m: None)
        assert one["obj_ids"] == [1]
        train(tiny_data, tmp_path / "y", cfg, init_checkpoint=tmp_path / "one" / "model.pt", log=lambda m: None)


def test_train_json_holds_no_nan_without_validation_crops(lmo_dir, tmp_path):
    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"train.json holds {c}"))

    synthesize(BopModels(lmo_dir / "models"), 1, 1, tmp_path / "one", SynthConfig(size=32, spp=2, shard_size=1, clutter=0),
               log=lambda m: None)
    logs = []
    s = train([tmp_path / "one"], tmp_path / "run", TrainConfig(steps=1, batch_size=1, pretrained=False,
                                                                decoder_width=16, bins=8), log=logs.append)
    assert s["val"] == 0 and s["val_nocs_mae"] is None
    assert strict((tmp_path / "run" / "train.json").read_text())["val_nocs_mae"] is None
    assert any("no validation error (0 crop(s) held out" in m for m in logs)


def _weights(path):
    import torch

    return torch.load(path, map_location="cpu", weights_only=False)["model"]


def test_training_is_reproducible_and_a_resumed_run_equals_an_uninterrupted_one(tiny_data, tmp_path):
    """The new layers' initial weights follow the seed, and a resumed run continues the batch and
    augmentation streams where the checkpoint left them."""
    import torch

    cfg = TrainConfig(steps=4, batch_size=2, checkpoint_every=2, pretrained=False, decoder_width=16, bins=8, seed=3)
    train(tiny_data, tmp_path / "a", cfg, log=lambda m: None)
    train(tiny_data, tmp_path / "b", cfg, log=lambda m: None)
    a, b = _weights(tmp_path / "a" / "checkpoint.pt"), _weights(tmp_path / "b" / "checkpoint.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)                       # same command, same network
    import mirefine.nets.train as train_module

    real_loss, calls = train_module.network_loss, []

    def crash_at_step_3(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt("interrupted")
        return real_loss(*args, **kwargs)

    train_module.network_loss = crash_at_step_3
    try:
        with pytest.raises(KeyboardInterrupt):
            train(tiny_data, tmp_path / "c", cfg, log=lambda m: None)    # interrupted after step 2's checkpoint ...
    finally:
        train_module.network_loss = real_loss
    state = torch.load(tmp_path / "c" / "checkpoint.pt", weights_only=False)
    assert state["step"] == 2 and "rng" in state
    train(tiny_data, tmp_path / "c", cfg, log=lambda m: None)            # ... and resumed to step 4
    c = _weights(tmp_path / "c" / "checkpoint.pt")
    assert all(torch.allclose(a[k].float(), c[k].float(), atol=1e-6) for k in a), \
        max(float((a[k].float() - c[k].float()).abs().max()) for k in a)


def test_frozen_layers_keep_their_batchnorm_statistics():
    import torch

    from mirefine.nets.dpod import NetConfig, build_network

    net = build_network(NetConfig(obj_ids=(1,), bins=8, decoder_width=16, pretrained=False)).train()
    frozen = [m for m in list(net.stem.modules()) + list(net.blocks[0].modules()) if isinstance(m, torch.nn.BatchNorm2d)]
    free = [m for m in net.blocks[1].modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert frozen and free and not any(m.training for m in frozen) and all(m.training for m in free)
    before = [m.running_mean.clone() for m in frozen]
    free_before = free[0].running_mean.clone()
    net(torch.rand(2, 3, 32, 32) * 3, [1, 1])
    assert all(torch.equal(b, m.running_mean) for b, m in zip(before, frozen))
    assert not torch.equal(free_before, free[0].running_mean)           # the trained layers do learn statistics
    net.eval()
    assert not any(m.training for m in free)


def test_a_crop_validates_in_every_run_that_holds_it(tiny_data):
    """The split key is the crop's own (synth seed, object, shard, index), not its position in one
    run's data: a later stage with another folder mix never validates on crops it trained on."""
    from mirefine.nets.crop_data import validation_split

    both, one = load_crops(tiny_data), load_crops(tiny_data[1:])          # obj 1 + obj 9, obj 9 alone
    np.testing.assert_array_equal(both.split_key[both.folder == 1], one.split_key)
    assert len(set(both.split_key.tolist())) == len(both)                # every crop its own key
    t = float(np.sort(one.split_key)[1])                                 # obj 9: one crop below, two above
    val_one = set(validation_split(one, t)[0].tolist())
    val_both, train_both = validation_split(both, t)
    offset = int((both.folder == 0).sum())
    assert {i - offset for i in val_both if i >= offset} == val_one and len(val_one) == 1
    assert set(val_both.tolist()).isdisjoint(train_both.tolist()) and len(val_both) + len(train_both) == len(both)
