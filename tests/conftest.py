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
