"""mirefine.pipelines.autolabel: on a tiny generated scene an oracle network predicts, refinement
labels, labels become a BOP scene, crops and a fine-tuned network; a view labels only with its group
agreeing."""
import json

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.shards import load_shard
from mirefine.nets.checkpoint import load_network, save_model
from mirefine.nets.dpod import NetConfig, build_network
from mirefine.pipelines.autolabel import AutolabelConfig, autolabel, declared_split

FAST = AutolabelConfig(views=2, crops_per_instance=3, crop_size=64, steps=3, batch_size=2)


@pytest.fixture
def unlabeled_scene(tmp_path, default_model, rgb_scene_writer):
    """Four frames whose RGB is the object's NOCS colour on black (what the oracle reads back)."""
    return rgb_scene_writer(tmp_path / "ds", default_model, seed=5)


def test_declared_split_is_contiguous_and_checked():
    assert declared_split([5, 1, 3, 2, 4, 6]) == ([1, 2, 3], [4, 5, 6])
    assert declared_split(range(5), 1.0) == ([0, 1, 2, 3, 4], [])
    with pytest.raises(InputError, match="split fraction"):
        declared_split([1, 2], 0.0)


def test_autolabel_recovers_the_poses_writes_a_scene_and_fine_tunes(unlabeled_scene, tmp_path, default_model,
                                                                   oracle_net):
    models_dir, scene_dir, ckpt, sc = unlabeled_scene
    models, scene = BopModels(models_dir), BopScene(scene_dir)
    before = {k: v.clone() for k, v in load_network(ckpt).state_dict().items()}
    out = tmp_path / "auto"
    doc = autolabel(models, scene, ckpt, out, im_ids=[0, 1, 2, 3], config=FAST, net=oracle_net([1]),
                    log=lambda m: None)
    # labels: a new BOP scene whose poses match the truth (the oracle's NOCS are exact up to 8 bits)
    labels = BopScene(out / "labels" / scene_dir.name)
    assert doc["labels"] == 4 and sorted(labels.gt) == [0, 1, 2, 3]
    for i in range(4):
        P = labels.gt[i][0].model_to_camera
        pts = default_model.vertices
        err = np.linalg.norm((pts @ P[:3, :3].T + P[:3, 3]) - (pts @ sc.gt_poses[i][:3, :3].T + sc.gt_poses[i][:3, 3]), axis=1)
        assert err.mean() < 0.02 * default_model.diameter, f"view {i}: ADD {err.mean():.2f}"
        assert (labels.path / "rgb" / f"{i:06d}.png").is_file()
    # the source scene is untouched
    assert json.loads((scene_dir / "scene_gt.json").read_text()).keys() == {"0", "1", "2", "3"}
    # crops: RGB is the NOCS colour, so inside the mask the crop's NOCS must equal its RGB
    shard = load_shard(out / "crops" / "shard_00000.npz")
    assert len(shard["rgb"]) == 4 * FAST.crops_per_instance and shard["rgb"].shape[1:] == (64, 64, 3)
    m = shard["mask"]
    inner = m & np.roll(m, 1, 1) & np.roll(m, -1, 1) & np.roll(m, 1, 2) & np.roll(m, -1, 2)
    assert inner.sum() > 500
    diff = np.abs(shard["rgb"][inner] / 255.0 - shard["nocs"][inner])
    assert np.median(diff) < 0.03
    # fine-tuned network: loads, serves the object, and its weights moved
    tuned = load_network(out / "train" / "model.pt", obj_id=1)
    moved = max(float((tuned.state_dict()[k].float() - v.float()).abs().max()) for k, v in before.items()
                if v.is_floating_point())
    assert moved > 0
    # never over existing labels
    with pytest.raises(InputError, match="never overwrites labels"):
        autolabel(models, scene, ckpt, out, config=FAST, net=oracle_net([1]), log=lambda m: None)


def test_a_routed_checkpoint_fine_tunes_the_labeled_objects_group_and_keeps_the_others(unlabeled_scene, tmp_path,
                                                                                       oracle_net):
    from mirefine.nets.checkpoint import save_routed

    models_dir, scene_dir, ckpt, _ = unlabeled_scene
    other = save_model(build_network(NetConfig(obj_ids=(2,), bins=8, decoder_width=16, pretrained=False)),
                       tmp_path / "other.pt")
    routed = save_routed([ckpt, other], tmp_path / "routed.pt")
    start = load_network(routed)
    out = tmp_path / "auto"
    logs = []
    doc = autolabel(BopModels(models_dir), BopScene(scene_dir), routed, out, obj_ids=[1], im_ids=[0, 1, 2, 3],
                    config=FAST, net=oracle_net([1]), log=logs.append)
    assert doc["labels"] == 4 and any("fine-tuning the network of objects [1]" in m for m in logs)
    tuned = load_network(out / "train" / "model.pt")
    assert tuned.routes == {1: 0, 2: 1} and (out / "crops" / "net0" / "shard_00000.npz").is_file()
    moved = [max(float((a.float() - b.float()).abs().max()) for a, b in zip(m.state_dict().values(),
                                                                               s.state_dict().values())
                 if a.is_floating_point()) for m, s in zip(tuned.members, start.members)]
    assert moved[0] > 0 and moved[1] == 0          # object 1's network learned, object 2's is kept as it was


def test_a_view_labels_only_with_its_group_agreeing(unlabeled_scene, tmp_path, oracle_net):
    """Frame 1 shows nothing: its group partner's mask alone is matched by its refined pose, so the
    single-view rule labels it and the two-view rule does not; the other group labels both frames."""
    from dataclasses import replace

    import cv2

    models_dir, scene_dir, ckpt, _ = unlabeled_scene
    cv2.imwrite(str(scene_dir / "rgb" / "000001.png"), np.zeros((480, 640, 3), np.uint8))
    models, scene = BopModels(models_dir), BopScene(scene_dir)
    alone = autolabel(models, scene, ckpt, tmp_path / "alone", config=replace(FAST, min_agreeing_views=1),
                      net=oracle_net([1]), log=lambda m: None)
    agree = autolabel(models, scene, ckpt, tmp_path / "agree", config=FAST, net=oracle_net([1]), log=lambda m: None)
    assert FAST.min_agreeing_views == 2
    assert alone["labels"] == 3 and agree["labels"] == 2
    partner = [c for c in agree["candidates"] if c["agreeing_views"] == 1]
    assert len(partner) == 1 and not partner[0]["kept"] and partner[0]["im_id"] != 1
    assert sorted(c["im_id"] for c in agree["candidates"] if c["kept"]) == sorted(set(range(4)) - {1, partner[0]["im_id"]})
    with pytest.raises(InputError, match=r"min_agreeing_views \(--min-agreeing-views 3\) cannot exceed views \(2\)"):
        replace(FAST, min_agreeing_views=3)


def test_autolabel_bad_inputs(unlabeled_scene, tmp_path, capsys):
    models_dir, scene_dir, ckpt, _ = unlabeled_scene
    models, scene = BopModels(models_dir), BopScene(scene_dir)
    with pytest.raises(InputError, match=r"unknown obj_id 4: .* has models \[1\]"):
        autolabel(models, scene, ckpt, tmp_path / "a", obj_ids=[4], config=FAST, log=lambda m: None)
    other = save_model(build_network(NetConfig(obj_ids=(2,), bins=8, decoder_width=16, pretrained=False)),
                       tmp_path / "other.pt")
    with pytest.raises(InputError, match=r"serves objects \[2\], not obj_id 1"):
        autolabel(models, scene, other, tmp_path / "a2", obj_ids=[1], config=FAST, log=lambda m: None)
    with pytest.raises(InputError, match=r"im_ids \[99\] are not in"):
        autolabel(models, scene, ckpt, tmp_path / "b", im_ids=[0, 99], config=FAST, log=lambda m: None)
    with pytest.raises(InputError, match="synthetic crop folder"):
        autolabel(models, scene, ckpt, tmp_path / "c", config=FAST, synth_folders=[tmp_path / "nope"], log=lambda m: None)
    with pytest.raises(InputError, match="min_iou"):
        AutolabelConfig(min_iou=2.0)
    # a blank network detects nothing: a clear error instead of an empty fine-tuning
    with pytest.raises(InputError, match="kept no label"):
        autolabel(models, scene, ckpt, tmp_path / "d", config=FAST, log=lambda m: None)
    rc = main(["autolabel", "--models", str(models_dir), "--scene", str(scene_dir), "--checkpoint",
               str(tmp_path / "missing.pt"), "-o", str(tmp_path / "e"), "--quiet"])
    assert rc == 2 and "checkpoint not found" in capsys.readouterr().err
    rc = main(["autolabel", "--models", str(models_dir), "--scene", str(scene_dir), "--checkpoint", str(ckpt),
               "--split-fraction", "1.5", "-o", str(tmp_path / "f"), "--quiet"])
    assert rc == 2 and "--split-fraction" in capsys.readouterr().err


def test_a_kept_run_is_reused_only_for_the_frames_it_labeled(tmp_path):
    import json

    from mirefine.pipelines.autolabel import kept_run

    assert kept_run(tmp_path, [1, 2]) is None                     # nothing kept there
    (tmp_path / "autolabel.json").write_text(json.dumps({"im_ids": [2, 1], "labels": 3}))
    assert kept_run(tmp_path, [1, 2])["labels"] == 3
    with pytest.raises(InputError, match="scoring it on split A would score frames it trained on"):
        kept_run(tmp_path, [3, 4], split="B", other="A")
