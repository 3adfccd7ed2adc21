"""Shared fixtures: the shared LM-O data, models, and a renderer per test module."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
LMO = Path(os.environ.get("MIREFINE_LMO", REPO.parent / "shared" / "data" / "lmo"))


@pytest.fixture(scope="session")
def lmo_dir() -> Path:
    if not (LMO / "models" / "models_info.json").is_file():
        pytest.skip(f"shared LM-O data not found at {LMO} (set MIREFINE_LMO)")
    return LMO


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
