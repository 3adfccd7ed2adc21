"""Network checkpoints: ``model.pt`` (half-precision weights and the network's settings, a few MB)
written by :func:`save_model` and read by :func:`load_network`, which also builds an ensemble from
several; a routed checkpoint (:func:`save_routed`) holds one network per group of objects
(:mod:`mirefine.nets.routing`). The bundled network for the 8 LM-O objects is
:data:`BUNDLED_CHECKPOINT` (a routed checkpoint). Loading a network does not import the trainer.

A checkpoint may also record the prediction settings it is meant to be run with
(:data:`RECORDABLE_SETTINGS`: the detection scales, which depend on the sizes the network was
trained at against the sizes a dataset shows): :func:`record_predict_settings` writes them,
:func:`read_predict_settings` reads them, and :func:`mirefine.nets.inference.with_recorded`
applies them to the settings a command line left at their defaults.
"""
from __future__ import annotations

import pickle
import zipfile
from dataclasses import asdict
from pathlib import Path

from mirefine.core.errors import InputError
from mirefine.core.io import atomic_path
from mirefine.nets.dpod import NetConfig, build_network

#: The key of a routed checkpoint's list of member states (a plain ``model.pt`` has ``model``).
MEMBERS_KEY = "routed_members"

#: The key of a checkpoint's recorded prediction settings (both kinds of checkpoint).
PREDICT_SETTINGS_KEY = "predict_settings"

#: The :class:`mirefine.nets.inference.PredictConfig` fields a checkpoint may record.
RECORDABLE_SETTINGS = ("detect_scales", "object_detect_scales")

#: The bundled networks for the 8 LM-O objects, one per group of objects in a routed checkpoint
#: (``scripts/train_groups.sh`` reproduces it from ``lmo.pt``, which ``scripts/train_lmo.sh`` makes).
BUNDLED_CHECKPOINT = Path(__file__).resolve().parent.parent.parent / "checkpoints" / "lmo_groups.pt"


def save_model(net, path) -> Path:
    """Half-precision weights and the network's config (what ``load_model`` needs)."""
    import torch

    state = {k: (v.half() if v.is_floating_point() else v) for k, v in net.state_dict().items()}
    with atomic_path(path) as tmp:
        torch.save({"model": state, "net_config": asdict(net.config)}, tmp)
    return Path(path)


def save_routed(checkpoints, path, serves=None) -> Path:
    """Write the ``model.pt`` files ``checkpoints`` (2 or more) as one routed checkpoint at ``path``
    (:mod:`mirefine.nets.routing`): ``checkpoints[i]`` answers for the objects ``serves[i]`` (None,
    or a None entry: every object it serves); no object may be answered by two. A routed
    checkpoint among the inputs contributes its members as they are (its entry in ``serves`` None)."""
    import torch

    from mirefine.nets.routing import check_routes

    checkpoints = list(checkpoints)
    serves = [None] * len(checkpoints) if serves is None else list(serves)
    if len(serves) != len(checkpoints):
        raise InputError(f"{len(checkpoints)} checkpoints but {len(serves)} object lists: give one list per checkpoint")
    states, names, answers = [], [], []
    for c, objs in zip(checkpoints, serves):
        held, routed = read_checkpoint_states(c)
        if routed and objs is not None:
            raise InputError(f"{c} is a routed checkpoint: its networks keep their own objects (give no list for it)")
        for i, state in enumerate(held):
            states.append(state)
            names.append(str(state.get("source") or f"{c} (member {i})") if routed else str(c))
            answers.append(state.get("serves") if routed else (None if objs is None else [int(o) for o in objs]))
    if len(states) < 2:
        raise InputError(f"a routed checkpoint needs at least 2 networks, got {len(states)} from "
                         f"{list(map(str, checkpoints))}")
    configs = [_network_from_state(s, n).config for s, n in zip(states, names)]      # each one loads
    routes = check_routes(configs, names, answers)
    models = _shared_equal_tensors([s["model"] for s in states])
    with atomic_path(path) as tmp:
        torch.save({MEMBERS_KEY: [{"model": m, "net_config": s["net_config"], "source": n,
                                   "serves": [o for o, m in routes.items() if m == i]}
                                  for i, (m, s, n) in enumerate(zip(models, states, names))]}, tmp)
    return Path(path)


def _shared_equal_tensors(models: list) -> list:
    """Copies of the state dicts ``models`` in which a tensor equal (same dtype, shape and values) to
    an earlier member's under the same name is that earlier tensor itself, so ``torch.save`` writes
    its storage once: members fine-tuned from one network with frozen layers share those layers."""
    import torch

    first, out = {}, []
    for model in models:
        model = dict(model)
        for k, v in model.items():
            seen = first.setdefault(k, v)
            if seen is not v and isinstance(v, torch.Tensor) and isinstance(seen, torch.Tensor) \
                    and seen.dtype == v.dtype and seen.shape == v.shape and torch.equal(seen, v):
                model[k] = seen
        out.append(model)
    return out


def load_network(path, obj_id: int | None = None):
    """A network from ``model.pt``; with ``obj_id``, checks the network serves that object.
    ``path`` may also be a list of checkpoints: then their ensemble (:mod:`mirefine.nets.ensemble`;
    a list of one is that one network). A routed checkpoint (:mod:`mirefine.nets.routing`) gives
    the network that sends each object's crops to the member trained for its group."""
    if isinstance(path, (list, tuple)):
        if not path:
            raise InputError("no checkpoint given: the list of checkpoints is empty")
        if len(path) == 1:
            return load_network(path[0], obj_id)
        from mirefine.nets.ensemble import build_ensemble

        return build_ensemble([load_network(p, obj_id) for p in path], names=[str(p) for p in path])
    states, routed = read_checkpoint_states(path)
    path = Path(path)
    if not routed:
        net = _network_from_state(states[0], str(path))
    else:
        from mirefine.nets.routing import build_router

        names = [f"{path} ({s.get('source') or f'member {i}'})" for i, s in enumerate(states)]
        net = build_router([_network_from_state(s, n) for s, n in zip(states, names)], names=names,
                           serves=[s.get("serves") for s in states])
    if obj_id is not None and int(obj_id) not in net.config.obj_ids:
        raise InputError(f"{path}: this checkpoint serves objects {list(net.config.obj_ids)}, not obj_id {obj_id}")
    return net


def read_checkpoint_states(path) -> tuple[list[dict], bool]:
    """``(states, routed)``: the network states (``{"model", "net_config"}``) a checkpoint file
    holds, one for a ``model.pt``, one per member for a routed checkpoint (:mod:`mirefine.nets.routing`)."""
    path = Path(path)
    return _states_of(_loaded(path), path)


def _loaded(path: Path, mmap: bool = False):
    """The object the checkpoint file ``path`` holds (``mmap``: its tensors mapped, not read),
    with one clear error where it is missing or no torch file."""
    import torch

    if not path.is_file():
        raise InputError(f"checkpoint not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=False, mmap=mmap)
    except (RuntimeError, EOFError, ValueError, AttributeError, pickle.UnpicklingError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: not a mirefine network checkpoint ({type(exc).__name__}: {exc})") from None


def _states_of(state, path: Path) -> tuple[list[dict], bool]:
    """:func:`read_checkpoint_states` of the loaded ``state`` of ``path``."""
    if isinstance(state, dict) and MEMBERS_KEY in state:
        members = state[MEMBERS_KEY]
        if not isinstance(members, list) or not all(isinstance(m, dict) for m in members):
            raise InputError(f"{path}: a routed checkpoint's {MEMBERS_KEY!r} must be a list of network states")
        return members, True
    if not isinstance(state, dict):
        raise InputError(f"{path}: not a mirefine network checkpoint (it holds a {type(state).__name__})")
    return [state], False


def _network_from_state(state: dict, name: str):
    """The eval-mode network of one state (``model`` weights + ``net_config``); ``name`` labels errors."""
    import torch

    try:
        cfg = NetConfig(**{**state["net_config"], "obj_ids": tuple(state["net_config"]["obj_ids"]), "pretrained": False})
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"{name}: not a mirefine network checkpoint ({type(exc).__name__}: {exc})") from None
    net = build_network(cfg)
    try:
        weights = state["model"]
        net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in weights.items()})
    except (KeyError, TypeError, AttributeError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[:3]
        raise InputError(f"{name}: its weights do not fit the network its settings describe ({type(exc).__name__}: "
                         f"{' '.join(first)})") from None
    bad = [k for k, v in net.state_dict().items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise InputError(f"{name}: the checkpoint's weights hold NaN or inf ({len(bad)} tensors, e.g. {bad[0]!r})")
    net.eval()
    return net


def checkpoint_label(checkpoint):
    """``checkpoint`` (a path, or a list of paths for an ensemble) as results record it: a string, or a list of them."""
    return [str(c) for c in checkpoint] if isinstance(checkpoint, (list, tuple)) else str(checkpoint)


def read_predict_settings(path) -> dict:
    """The prediction settings recorded in the checkpoint ``path`` (``{}`` where it records none;
    a list of checkpoints, an ensemble: the settings all of them record alike, else ``{}``), as
    :class:`mirefine.nets.inference.PredictConfig` holds them (tuples)."""
    if isinstance(path, (list, tuple)):
        found = [read_predict_settings(p) for p in path]
        return found[0] if found and all(f == found[0] for f in found) else {}
    path = Path(path)
    state = _loaded(path, mmap=True)                      # the settings only: the weights stay on disk
    recorded = state.get(PREDICT_SETTINGS_KEY) if isinstance(state, dict) else None
    if recorded is None:
        return {}
    return _checked_settings(recorded, f"{path}: {PREDICT_SETTINGS_KEY!r}")


def _checked_settings(settings, where: str) -> dict:
    """``settings`` as PredictConfig tuples, every name recordable and every value valid."""
    from mirefine.nets.inference import PredictConfig

    if not isinstance(settings, dict):
        raise InputError(f"{where} must be a mapping of settings, got {type(settings).__name__}")
    unknown = sorted(set(settings) - set(RECORDABLE_SETTINGS))
    if unknown:
        raise InputError(f"{where}: {unknown} cannot be recorded in a checkpoint (only {list(RECORDABLE_SETTINGS)})")
    out = {}
    for name, value in settings.items():
        if name == "object_detect_scales":
            out[name] = tuple((int(o), tuple(float(x) for x in sc)) for o, sc in value)
        else:
            out[name] = tuple(float(x) for x in value)
    try:
        PredictConfig(**out)                                   # the same checks as any run's settings
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    return out


def record_predict_settings(path, out, settings: dict) -> Path:
    """A copy of the checkpoint ``path`` at ``out`` (never ``path`` itself) that records
    ``settings`` (names of :data:`RECORDABLE_SETTINGS`; an empty mapping removes the record);
    the networks' weights are written as they are."""
    import torch

    path, out = Path(path), Path(out)
    if out.resolve() == path.resolve():
        raise InputError(f"-o {out}: the copy may not replace the checkpoint it is made from")
    checked = _checked_settings(dict(settings), "the settings to record")
    state = _loaded(path)
    _states_of(state, path)                                    # a checkpoint at all, with a clear error
    state = dict(state)
    state.pop(PREDICT_SETTINGS_KEY, None)
    if checked:
        state[PREDICT_SETTINGS_KEY] = {k: (list(map(list, [(o, list(sc)) for o, sc in v]))
                                           if k == "object_detect_scales" else list(v)) for k, v in checked.items()}
    with atomic_path(out) as tmp:
        torch.save(state, tmp)
    return out
