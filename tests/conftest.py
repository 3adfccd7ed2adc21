"""Shared fixtures: the shared LM-O data, models, and a renderer per test module."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from mirefine.data.bop import BopModels
from mirefine.synth.config import SynthConfig
from mirefine.synth.training_crops import synthesize

REPO = Path(__file__).resolve().parent.parent
LMO = Path(os.environ.get("MIREFINE_LMO", REPO.parent / "shared" / "data" / "lmo"))


@pytest.fixture(scope="session")
def lmo_dir() -> Path:
    if not (LMO / "models" / "models_info.json").is_file():
        pytest.skip(f"shared LM-O data not found at {LMO} (set MIREFINE_LMO)")
    return LMO


@pytest.fixture(scope="session")
def distractors_dir() -> Path:
    """The shared LM distractor objects' models folder (scanned objects that are never targets)."""
    path = LMO.parent / "lm_distractors" / "models"
    if not (path / "models_info.json").is_file():
        pytest.skip(f"shared LM distractor models not found at {path}")
    return path


@pytest.fixture(scope="session")
def lmo_models_info(lmo_dir) -> dict:
    return json.loads((lmo_dir / "models" / "models_info.json").read_text())


@pytest.fixture(scope="session")
def default_model():
    from mirefine.models import default_model as load

    return load()


@pytest.fixture(scope="session")
def mi():
    from mirefine.render import use_variant

    return use_variant()


@pytest.fixture
def rng():
    return np.random.default_rng(0)


class OracleNet:
    """A stand-in network that 'sees' a bright object on black: mask = bright pixels, NOCS = colour.
    Lets the tests check detection, cropping and pasting exactly, independent of training."""

    def __call__(self, x, obj_ids):
        import torch

        bright = x.mean(1) > 0.2                                              # (B, H, W)
        logits = torch.where(bright, 10.0, -10.0)
        bins = 16
        idx = torch.clamp((x * bins).long(), 0, bins - 1)                     # (B, 3, H, W)
        nocs_logits = torch.nn.functional.one_hot(idx, bins).permute(0, 1, 4, 2, 3).float() * 20
        return logits, nocs_logits

    def __init__(self, obj_ids=(1,)):
        from mirefine.nets.dpod import NetConfig

        self.config = NetConfig(obj_ids=tuple(obj_ids), bins=16, decoder_width=16, pretrained=False)


@pytest.fixture(scope="session")
def oracle_net():
    """The :class:`OracleNet` class."""
    return OracleNet


def write_rgb_scene(root, model, seed: int):
    """A 4-view generated BOP scene whose RGB images are the object's NOCS colours on black, and a
    tiny untrained checkpoint for obj 1: ``(models_dir, scene_dir, checkpoint, scenario)``."""
    import cv2

    from mirefine.core.io import nocs_to_rgb8
    from mirefine.nets.checkpoint import save_model
    from mirefine.nets.dpod import NetConfig, build_network
    from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
    from mirefine.synth.tiny_bop import write_bop_dataset

    sc = make_scenario(model, CameraRig(views=4), Corruption.none(), seed=seed)
    models_dir, scene_dir = write_bop_dataset(root, model, sc, obj_id=1, scene_id=1)
    (scene_dir / "rgb").mkdir()
    for i in range(4):
        cv2.imwrite(str(scene_dir / "rgb" / f"{i:06d}.png"), nocs_to_rgb8(sc.gt_nocs[i], sc.gt_mask[i])[..., ::-1])
    ckpt = save_model(build_network(NetConfig(obj_ids=(1,), bins=8, decoder_width=16, pretrained=False)),
                      Path(root) / "model.pt")
    return models_dir, scene_dir, ckpt, sc


@pytest.fixture(scope="session")
def rgb_scene_writer():
    """:func:`write_rgb_scene`."""
    return write_rgb_scene


@pytest.fixture(scope="module")
def tiny_bop(tmp_path_factory, default_model):
    """A generated 6-view BOP scene (scene 3, obj 1) with corrupted predictions in SCENE/pred:
    ``(models_dir, scene_dir, scenario)``. Shared by a module's tests: copy it before changing it."""
    from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
    from mirefine.synth.tiny_bop import write_bop_dataset

    sc = make_scenario(default_model, CameraRig(views=6), Corruption(), seed=21)
    root = tmp_path_factory.mktemp("bop")
    models_dir, scene_dir = write_bop_dataset(root, default_model, sc, obj_id=1, scene_id=3)
    return models_dir, scene_dir, sc


@pytest.fixture(scope="module")
def lmo_small(lmo_dir, tmp_path_factory):
    """Three LM-O images (scene folder copied without images, rgb linked) for fast tests."""
    root = tmp_path_factory.mktemp("lmo")
    src = lmo_dir / "test" / "000002"
    dst = root / "test" / "000002"
    dst.mkdir(parents=True)
    keep = ["3", "8", "17"]
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        data = json.loads((src / name).read_text())
        (dst / name).write_text(json.dumps({k: data[k] for k in keep}))
    (dst / "rgb").symlink_to(src / "rgb")
    shutil.copy(lmo_dir / "camera.json", root / "camera.json")
    return root, dst


@pytest.fixture
def bank(tmp_path):
    import cv2

    from mirefine.synth.backgrounds import build_bank, collect_images

    rng = np.random.default_rng(0)
    folder = tmp_path / "photos" / "nested"
    folder.mkdir(parents=True)
    for k in range(2):
        img = cv2.resize(rng.integers(0, 255, (20, 30, 3), dtype=np.uint8), (300, 200), interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(folder / f"p{k}.jpg"), img)
    (folder / "tiny.png").write_bytes(cv2.imencode(".png", np.zeros((10, 10, 3), np.uint8))[1].tobytes())
    images = collect_images([tmp_path / "photos"])
    assert [p.name for p in images] == ["p0.jpg", "p1.jpg", "tiny.png"]
    skipped = []
    n = build_bank(images, tmp_path / "bank.npz", size=64, per_image=3, log=skipped.append)
    assert n == 6 and "tiny.png" in skipped[0] and "6 patches" in skipped[-1]
    return tmp_path / "bank.npz"


@pytest.fixture(scope="module")
def tiny_data(lmo_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    models = BopModels(lmo_dir / "models")
    cfg = SynthConfig(size=32, spp=2, shard_size=3, clutter=0)
    for obj in (1, 9):
        synthesize(models, obj, 3, root / f"obj{obj}", cfg, log=lambda m: None)
    return [root / "obj1", root / "obj9"]
