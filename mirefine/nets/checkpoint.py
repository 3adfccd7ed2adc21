"""Network checkpoints: ``model.pt`` (half-precision weights and the network's settings, a few MB)
written by :func:`save_model` and read by :func:`load_network`, which also builds an ensemble from
several; the bundled network for the 8 LM-O objects is :data:`BUNDLED_CHECKPOINT`. Loading a network
does not import the trainer.
"""
from __future__ import annotations

import pickle
import zipfile
from dataclasses import asdict
from pathlib import Path

from mirefine.core.errors import InputError
from mirefine.core.io import atomic_path
from mirefine.nets.dpod import NetConfig, build_network

#: The bundled network for the 8 LM-O objects (``scripts/train_lmo.sh`` reproduces it).
BUNDLED_CHECKPOINT = Path(__file__).resolve().parent.parent.parent / "checkpoints" / "lmo.pt"


def save_model(net, path) -> Path:
    """Half-precision weights and the network's config (what ``load_model`` needs)."""
    import torch

    state = {k: (v.half() if v.is_floating_point() else v) for k, v in net.state_dict().items()}
    with atomic_path(path) as tmp:
        torch.save({"model": state, "net_config": asdict(net.config)}, tmp)
    return Path(path)


def load_network(path, obj_id: int | None = None):
    """A network from ``model.pt``; with ``obj_id``, checks the network serves that object.
    ``path`` may also be a list of checkpoints: then their ensemble (:mod:`mirefine.nets.ensemble`;
    a list of one is that one network)."""
    import torch

    if isinstance(path, (list, tuple)):
        if not path:
            raise InputError("no checkpoint given: the list of checkpoints is empty")
        if len(path) == 1:
            return load_network(path[0], obj_id)
        from mirefine.nets.ensemble import build_ensemble

        return build_ensemble([load_network(p, obj_id) for p in path], names=[str(p) for p in path])
    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
        cfg = NetConfig(**{**state["net_config"], "obj_ids": tuple(state["net_config"]["obj_ids"]), "pretrained": False})
    except (KeyError, TypeError, RuntimeError, EOFError, ValueError, AttributeError, pickle.UnpicklingError,
            zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: not a mirefine network checkpoint ({type(exc).__name__}: {exc})") from None
    if obj_id is not None and int(obj_id) not in cfg.obj_ids:
        raise InputError(f"{path}: this checkpoint serves objects {list(cfg.obj_ids)}, not obj_id {obj_id}")
    net = build_network(cfg)
    try:
        weights = state["model"]
        net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in weights.items()})
    except (KeyError, TypeError, AttributeError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[:3]
        raise InputError(f"{path}: its weights do not fit the network its settings describe ({type(exc).__name__}: "
                         f"{' '.join(first)})") from None
    bad = [k for k, v in net.state_dict().items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise InputError(f"{path}: the checkpoint's weights hold NaN or inf ({len(bad)} tensors, e.g. {bad[0]!r})")
    net.eval()
    return net


def checkpoint_label(checkpoint):
    """``checkpoint`` (a path, or a list of paths for an ensemble) as results record it: a string, or a list of them."""
    return [str(c) for c in checkpoint] if isinstance(checkpoint, (list, tuple)) else str(checkpoint)
