"""The learned part's commands (mirefine.cli.nets): ``synth``, ``train`` and ``predict`` errors, an
ensemble of checkpoints, a routed checkpoint (``route``), the prediction options."""
from __future__ import annotations

import json

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.core.errors import InputError
from mirefine.data.predictions import prediction_path, read_prediction
from mirefine.nets.checkpoint import load_network


@pytest.fixture
def tiny_scene(tmp_path, default_model, rgb_scene_writer):
    return rgb_scene_writer(tmp_path, default_model, seed=3)


def test_predict_arguments_parse_crop_variants_and_name_a_bad_one():
    import argparse

    from mirefine.cli.nets import add_predict_options

    ap = argparse.ArgumentParser()
    add_predict_options(ap)

    def predict_config_from(args):
        return args.predict_flags.build(args)

    assert predict_config_from(ap.parse_args([])).crop_variants == ()
    cfg = predict_config_from(ap.parse_args(["--crop-variants", "0.87,0,0", "1,0.07,-0.07"]))
    assert cfg.crop_variants == ((0.87, 0.0, 0.0), (1.0, 0.07, -0.07))
    with pytest.raises(InputError, match=r"--crop-variants takes SCALE,DX,DY triples of numbers"):
        predict_config_from(ap.parse_args(["--crop-variants", "0.87,a,0"]))
    with pytest.raises(InputError, match=r"crop_variants must hold \(scale > 0, dx, dy\) triples"):
        predict_config_from(ap.parse_args(["--crop-variants", "0.87,0"]))
    assert predict_config_from(ap.parse_args([])).detect_scales == (1.0,)
    assert predict_config_from(ap.parse_args(["--detect-scales", "1", "0.7"])).detect_scales == (1.0, 0.7)
    with pytest.raises(InputError, match=r"detect_scales must be a non-empty list of numbers in \(0, 4\]"):
        predict_config_from(ap.parse_args(["--detect-scales", "0"]))
    cfg = predict_config_from(ap.parse_args(["--object-detect-scales", "5=0.7", "8=1,0.7"]))
    assert cfg.object_detect_scales == ((5, (0.7,)), (8, (1.0, 0.7)))
    assert cfg.scales_for(8) == (1.0, 0.7) and cfg.scales_for(1) == (1.0,)
    with pytest.raises(InputError, match=r"--object-detect-scales takes OBJ=SCALE\[,SCALE...\] words .* got '8:0.7'"):
        predict_config_from(ap.parse_args(["--object-detect-scales", "8:0.7"]))
    with pytest.raises(InputError, match=r"object_detect_scales names an object twice: \[8, 8\]"):
        predict_config_from(ap.parse_args(["--object-detect-scales", "8=0.7", "8=0.5"]))


def test_predict_cli_with_an_ensemble_of_checkpoints(tiny_scene, tmp_path, capsys):
    """``--checkpoint A B`` predicts with both networks' averaged probabilities: one network twice
    predicts as that network; networks for other objects are refused with both files named."""
    import shutil

    models_dir, scene_dir, ckpt, _ = tiny_scene
    twin = tmp_path / "twin.pt"
    shutil.copy(ckpt, twin)
    base = ["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--quiet"]
    assert main(base + ["--checkpoint", str(ckpt), "-o", str(tmp_path / "one")]) == 0
    assert main(base + ["--checkpoint", str(ckpt), str(twin), "-o", str(tmp_path / "two")]) == 0
    for i in range(4):
        a = read_prediction(prediction_path(tmp_path / "one", i, 1))
        b = read_prediction(prediction_path(tmp_path / "two", i, 1))
        assert (a.mask != b.mask).mean() < 1e-3
        both = a.mask & b.mask
        assert np.allclose(a.nocs[both], b.nocs[both], atol=1e-4)
    import torch

    state = torch.load(ckpt, weights_only=False)
    state["net_config"]["obj_ids"] = [1, 5]
    state["model"]["embed.weight"] = torch.cat([state["model"]["embed.weight"]] * 2)
    torch.save(state, tmp_path / "other.pt")
    assert main(base + ["--checkpoint", str(ckpt), str(tmp_path / "other.pt"), "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "other.pt serves objects [1, 5]" in err and "an ensemble's networks must agree" in err


def test_route_cli_combines_group_networks_and_predicts_as_each(tiny_scene, tmp_path, capsys):
    """``mirefine route A B -o R`` writes one checkpoint whose predictions for each object are its
    group network's; an existing output and an object served twice are refused, the inputs untouched."""
    import torch

    models_dir, scene_dir, ckpt, _ = tiny_scene
    state = torch.load(ckpt, weights_only=False)
    state["net_config"]["obj_ids"] = [5]
    torch.save(state, tmp_path / "five.pt")
    routed = tmp_path / "routed.pt"
    assert main(["route", str(ckpt), str(tmp_path / "five.pt"), "-o", str(routed)]) == 0
    assert "2 networks for the object groups [1], [5]" in capsys.readouterr().out
    assert load_network(routed).routes == {1: 0, 5: 1}
    base = ["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--quiet"]
    assert main(base + ["--checkpoint", str(ckpt), "-o", str(tmp_path / "one")]) == 0
    assert main(base + ["--checkpoint", str(routed), "-o", str(tmp_path / "routed")]) == 0
    for i in range(4):
        a = read_prediction(prediction_path(tmp_path / "one", i, 1))
        b = read_prediction(prediction_path(tmp_path / "routed", i, 1))
        np.testing.assert_array_equal(a.mask, b.mask)
        np.testing.assert_array_equal(a.nocs, b.nocs)
    before = routed.read_bytes()
    assert main(["route", str(ckpt), str(tmp_path / "five.pt"), "-o", str(routed)]) == 2
    assert "already exists" in capsys.readouterr().err and routed.read_bytes() == before
    assert main(["route", str(ckpt), str(ckpt), "-o", str(tmp_path / "twice.pt")]) == 2
    assert "both serve obj_id 1" in capsys.readouterr().err and not (tmp_path / "twice.pt").exists()
    assert main(["route", str(ckpt), str(tmp_path / "five.pt"), "-o", str(ckpt)]) == 2
    assert str(ckpt) in capsys.readouterr().err
    # a network built for more objects than it should answer: --serves names them, one list per checkpoint
    state["net_config"]["obj_ids"] = [1, 5]
    state["model"]["embed.weight"] = torch.cat([state["model"]["embed.weight"]] * 2)
    torch.save(state, tmp_path / "wide.pt")
    named = tmp_path / "named.pt"
    assert main(["route", str(ckpt), str(tmp_path / "wide.pt"), "--serves", "all", "5", "-o", str(named)]) == 0
    assert "the object groups [1], [5]" in capsys.readouterr().out
    assert main(["route", str(ckpt), str(tmp_path / "wide.pt"), "--serves", "1", "-o", str(tmp_path / "y.pt")]) == 2
    assert "--serves gives 1 object lists for 2 checkpoints" in capsys.readouterr().err
    assert main(["route", str(ckpt), str(tmp_path / "wide.pt"), "--serves", "1", "a,b", "-o", str(tmp_path / "y.pt")]) == 2
    assert "--serves 'a,b': expected comma-separated object ids" in capsys.readouterr().err


def test_synth_cli_errors(lmo_dir, tmp_path, capsys):
    assert main(["synth", "--models", str(lmo_dir / "models"), "--obj-id", "3", "--count", "2", "-o",
                 str(tmp_path / "s"), "--quiet"]) == 2
    assert "unknown obj_id 3" in capsys.readouterr().err


def test_synth_cli_with_scanned_distractors(lmo_dir, distractors_dir, tmp_path, capsys):
    out = tmp_path / "s"
    base = ["synth", "--models", str(lmo_dir / "models"), "--obj-id", "1", "--count", "1", "--size", "16", "--spp", "1",
            "--shard-size", "1", "--clutter", "0", "--distractor-faces", "100", "-o", str(out), "--quiet"]
    assert main(base + ["--distractor-models", str(distractors_dir), "--centre-piece", "2",
                        "--real-distractors", "2"]) == 0
    manifest = json.loads((out / "synth.json").read_text())
    assert manifest["distractor_models"] == {"path": str(distractors_dir), "obj_ids": [2, 4, 7, 13, 14, 15]}
    assert manifest["config"]["centre_piece"] == 2 and manifest["config"]["real_distractors"] == 2
    assert main(base[:-3] + ["--centre-piece", "3", "--distractor-models", str(distractors_dir), "-o",
                             str(tmp_path / "t"), "--quiet"]) == 2
    assert "centre piece obj_id 3 is not in the distractor models folder" in capsys.readouterr().err


def test_synth_cli_hard_negatives(lmo_dir, tmp_path, capsys):
    """``--negatives 1 --negative-objects 1``: a folder of hard negatives (empty masks), its settings
    in synth.json; a stand-in that is not among the clutter is refused, naming it."""
    from mirefine.data.shards import load_shard

    out = tmp_path / "neg"
    base = ["synth", "--models", str(lmo_dir / "models"), "--obj-id", "8", "--count", "2", "--size", "16", "--spp", "1",
            "--shard-size", "2", "--clutter", "2", "--quiet"]
    assert main(base + ["--negatives", "1", "--negative-objects", "1", "-o", str(out)]) == 0
    manifest = json.loads((out / "synth.json").read_text())
    assert manifest["config"]["negatives"] == 1.0 and manifest["config"]["negative_objects"] == [1]
    assert not load_shard(out / "shard_00000.npz")["mask"].any()
    assert main(base + ["--negatives", "0.5", "--negative-objects", "9", "-o", str(tmp_path / "bad")]) == 2
    assert "--negative-objects [9]: not among this scene's clutter models" in capsys.readouterr().err


def test_train_cli_object_look_flags_reach_the_config(monkeypatch, tmp_path):
    import mirefine.nets.train as train_module

    seen = {}
    monkeypatch.setattr(train_module, "train", lambda folders, out, config, **kw: seen.setdefault("cfg", config) and {})
    main(["train", "--data", str(tmp_path), "-o", str(tmp_path / "run"), "--object-hue", "25", "--object-saturation",
          "1", "--object-gain", "0.25", "--object-blur-prob", "0.5", "--object-highlights", "2", "--object-patches", "3",
          "--quiet"])
    cfg = seen["cfg"]
    assert (cfg.object_hue, cfg.object_saturation, cfg.object_gain, cfg.object_blur_prob, cfg.object_highlights,
            cfg.object_patches) == (25.0, 1.0, 0.25, 0.5, 2, 3)


def test_train_cli_bad_input(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["train", "--data", str(tmp_path / "empty"), "-o", str(tmp_path / "run"), "--quiet"]) == 2
    assert "no shard_*.npz files" in capsys.readouterr().err
    with pytest.raises(InputError, match="checkpoint not found"):
        load_network(tmp_path / "none.pt")


def test_a_checkpoint_records_its_detection_scales_and_predict_uses_them_unless_a_flag_says_otherwise(
        tiny_scene, tmp_path, capsys):
    """``mirefine checkpoint-settings`` writes a copy recording the detection scales (the input
    untouched, the weights the same); ``predict`` with it at its defaults runs at those scales and
    says so, a flag given on the command line wins, and what a run took is what its folder records."""
    import torch

    from mirefine.nets.checkpoint import read_checkpoint_states, read_predict_settings

    models_dir, scene_dir, ckpt, _ = tiny_scene
    before = ckpt.read_bytes()
    assert main(["checkpoint-settings", str(ckpt)]) == 0
    assert "no prediction settings recorded" in capsys.readouterr().out
    scaled = tmp_path / "scaled.pt"
    assert main(["checkpoint-settings", str(ckpt), "--object-detect-scales", "1=0.7", "-o", str(scaled)]) == 0
    assert "object_detect_scales 1=0.7" in capsys.readouterr().out and ckpt.read_bytes() == before
    assert read_predict_settings(scaled) == {"object_detect_scales": ((1, (0.7,)),)}
    (a,), _ = read_checkpoint_states(ckpt)
    (b,), _ = read_checkpoint_states(scaled)
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    base = ["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--quiet",
            "--checkpoint", str(scaled)]
    assert main(base + ["-o", str(tmp_path / "rec")]) == 0
    assert "detection scales recorded in the checkpoint: --object-detect-scales 1=0.7" in capsys.readouterr().err
    record = json.loads((tmp_path / "rec" / "predict_000001.json").read_text())
    assert record["settings"]["predict_config"]["object_detect_scales"] == [[1, [0.7]]]
    assert main(base + ["--object-detect-scales", "1=1", "-o", str(tmp_path / "own")]) == 0
    assert "recorded in the checkpoint" not in capsys.readouterr().err
    record = json.loads((tmp_path / "own" / "predict_000001.json").read_text())
    assert record["settings"]["predict_config"]["object_detect_scales"] == [[1, [1.0]]]
    # the errors: no copy over its own input, nothing to record, bad scales named
    assert main(["checkpoint-settings", str(ckpt), "--detect-scales", "0.7", "-o", str(ckpt)]) == 2
    assert str(ckpt) in capsys.readouterr().err and ckpt.read_bytes() == before
    assert main(["checkpoint-settings", str(ckpt), "-o", str(tmp_path / "none.pt")]) == 2
    assert "nothing to record" in capsys.readouterr().err and not (tmp_path / "none.pt").exists()
    assert main(["checkpoint-settings", str(ckpt), "--detect-scales", "9", "-o", str(tmp_path / "bad.pt")]) == 2
    assert "detect_scales must be a non-empty list of numbers in (0, 4], got (9.0,)" in capsys.readouterr().err
    assert main(["checkpoint-settings", str(ckpt), "--detect-scales", "0.7"]) == 2
    assert "need -o/--output" in capsys.readouterr().err
    assert main(["checkpoint-settings", str(scaled), "--clear", "-o", str(tmp_path / "clear.pt")]) == 0
    assert read_predict_settings(tmp_path / "clear.pt") == {}
