"""mirefine.nets.train: training on tiny shards checkpoints, resumes and saves; fine-tuning;
reproducible; frozen statistics; no NaN in train.json."""
import json

import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels
from mirefine.nets.checkpoint import load_network
from mirefine.nets.crop_data import load_crops
from mirefine.nets.dpod import predict_crops
from mirefine.nets.train import TrainConfig, train
from mirefine.synth.config import SynthConfig
from mirefine.synth.training_crops import synthesize


def _weights(path):
    import torch

    return torch.load(path, map_location="cpu", weights_only=False)["model"]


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


def test_fine_tuning_from_a_routed_checkpoint_starts_from_its_group_network(tiny_data, tmp_path):
    from dataclasses import asdict

    import torch

    from mirefine.nets.checkpoint import save_routed
    from mirefine.nets.dpod import NetConfig, build_network

    cfg = TrainConfig(steps=2, batch_size=2, checkpoint_every=2, pretrained=False, decoder_width=16, bins=8)
    train(tiny_data, tmp_path / "base", cfg, log=lambda m: None)          # objects 1 and 9
    torch.manual_seed(0)
    other_cfg = NetConfig(obj_ids=(5,), bins=8, decoder_width=16, pretrained=False)
    torch.save({"model": build_network(other_cfg).state_dict(), "net_config": asdict(other_cfg)}, tmp_path / "o.pt")
    routed = save_routed([tmp_path / "o.pt", tmp_path / "base" / "model.pt"], tmp_path / "routed.pt")
    logs = []
    s = train(tiny_data, tmp_path / "tuned", cfg, init_checkpoint=routed, log=logs.append)
    assert s["obj_ids"] == [1, 9] and any("fine-tuning" in m for m in logs)
    assert load_network(tmp_path / "tuned" / "model.pt").config.obj_ids == (1, 9)
    # objects 1 and 9 in two groups: no one network to start from, and both groups named
    torch.manual_seed(1)
    nine = NetConfig(obj_ids=(9,), bins=8, decoder_width=16, pretrained=False)
    one = NetConfig(obj_ids=(1,), bins=8, decoder_width=16, pretrained=False)
    for name, c in (("nine.pt", nine), ("one.pt", one)):
        torch.save({"model": build_network(c).state_dict(), "net_config": asdict(c)}, tmp_path / name)
    split = save_routed([tmp_path / "one.pt", tmp_path / "nine.pt"], tmp_path / "split.pt")
    with pytest.raises(InputError, match=r"no single network of this routed checkpoint serves objects \[1, 9\]"):
        train(tiny_data, tmp_path / "z", cfg, init_checkpoint=split, log=lambda m: None)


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


def test_time_limit_stops_the_run_writes_the_model_and_ends_the_learning_rate(tiny_data, tmp_path, monkeypatch):
    """With a time limit the run stops after the step at which it runs out, writes the checkpoint
    and the model there, and its learning rate has followed the time to near the cosine's floor (5%)."""
    import torch

    import mirefine.nets.train as train_module

    now = [0.0]

    def fake_clock():                 # each call advances 1 s: the limit of 3.5 s ends a run early
        now[0] += 1.0
        return now[0]

    monkeypatch.setattr(train_module.time, "perf_counter", fake_clock)
    cfg = TrainConfig(steps=1000, batch_size=2, checkpoint_every=500, pretrained=False, decoder_width=16, bins=8, lr=1e-3)
    logs = []
    s = train(tiny_data, tmp_path / "run", cfg, log=logs.append, time_limit_s=3.5)
    assert s["stopped_by_time_limit"] and 1 <= s["steps_done"] < 10 and s["steps"] == 1000
    assert any("time limit of 0.0583 min reached at step" in m for m in logs)
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert state["step"] == s["steps_done"] and (tmp_path / "run" / "model.pt").is_file()
    # the cosine followed the clock: near its floor (5% of lr) at the end, not at step ~5 of 1000 (~lr)
    assert state["optimizer"]["param_groups"][0]["lr"] < 0.1 * 1e-3
    with pytest.raises(InputError, match="--time-limit"):
        train(tiny_data, tmp_path / "bad", cfg, log=lambda m: None, time_limit_s=0.0)
