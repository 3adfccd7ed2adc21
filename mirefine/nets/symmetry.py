"""Symmetry-aware NOCS targets for training the correspondence network.

A symmetric object (models_info.json ``symmetries_discrete`` / ``symmetries_continuous``) looks
the same at pose ``T`` and at ``T S`` for each of its symmetries ``S``; a pixel that shows model
point ``x`` at ``T`` shows ``S^-1 x`` at ``T S``. The image cannot tell which NOCS the target is,
so a plain loss teaches the network to hedge between the twins (on the real LM-O crops of the
eggbox and the glue, the bundled network's pixels split between the two frames within one crop).
As in symmetry-aware losses of DPOD-like methods, the NOCS loss of a crop is the smallest of its
losses against every symmetric twin of its target: the network may pick one frame per crop, and
PnP and the refiner's ADD-S-style evaluation accept any.

In NOCS space (``n = (x - bbox_min) / bbox_size`` per axis) each twin is an affine map of the
target, ``n' = A n + b``; :func:`nocs_symmetry_maps` returns them as ``(K, 3, 4)`` ``[A | b]``,
identity first.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError

MAX_MAPS = 24   # continuous symmetries are discretized so that an object has at most this many twins


def nocs_symmetry_maps(info, max_maps: int = MAX_MAPS) -> np.ndarray:
    """``(K, 3, 4)`` float32 NOCS-space maps ``[A | b]`` of a models_info entry's symmetries
    (identity first; ``K = 1`` for an asymmetric object). Continuous symmetries are sampled in
    as many steps as keep ``K <= max_maps``."""
    from mirefine.models.symmetry import symmetry_transformations

    if int(max_maps) != max_maps or max_maps < 1:
        raise InputError(f"max_maps must be a positive integer, got {max_maps!r}")
    eye = np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1)[None].astype(np.float32)
    if not info.is_symmetric:
        return eye
    n_disc = 1 + len(info.symmetries_discrete)
    if len(info.symmetries_continuous):
        steps = max(1, int(max_maps) // (n_disc * len(info.symmetries_continuous)))
        transforms = symmetry_transformations(info.symmetries_discrete, info.symmetries_continuous, info.diameter,
                                              max_sym_disc_step=np.pi / steps)
    else:
        transforms = symmetry_transformations(info.symmetries_discrete)
    transforms = transforms[:int(max_maps)]
    lo = np.asarray(info.bbox_min, dtype=np.float64).reshape(3)
    size = np.asarray(info.bbox_size, dtype=np.float64).reshape(3)
    maps = []
    for S in transforms:
        Si = np.linalg.inv(S)
        A = (Si[:3, :3] * size[None, :]) / size[:, None]            # D^-1 R D
        b = (Si[:3, :3] @ lo + Si[:3, 3] - lo) / size                # D^-1 (R lo + t - lo)
        maps.append(np.concatenate([A, b[:, None]], axis=1))
    return np.stack(maps).astype(np.float32)


def twin_targets(nocs, maps):
    """Torch NOCS targets ``(B, S, S, 3)`` through each crop's maps ``(B, K, 3, 4)``: the twins
    ``A n + b`` as ``(B, K, S, S, 3)``, clipped to [0, 1]."""
    return (nocs[:, None] @ maps[..., :3].transpose(-1, -2)[:, :, None] + maps[:, :, None, None, :, 3]).clamp(0.0, 1.0)


def models_folder_of(folder) -> Path | None:
    """The models folder a ``mirefine synth`` folder was rendered from (its synth.json
    ``models``, tried relative to the working directory and to the folder), or None."""
    meta = Path(folder) / "synth.json"
    if not meta.is_file():
        return None
    try:
        models = json.loads(meta.read_text()).get("models")
    except (OSError, ValueError) as exc:
        raise InputError(f"{meta}: unreadable ({exc})") from None
    if not models:
        return None
    for base in (Path.cwd(), Path(folder)):
        p = (base / models) if not Path(models).is_absolute() else Path(models)
        if (p / "models_info.json").is_file():
            return p
    return None


def symmetry_maps_for(obj_ids, folders, models_dir=None) -> dict[int, np.ndarray]:
    """``{obj_id: (K, 3, 4)}`` for the training objects, from ``models_dir``'s models_info.json
    or, without it, from the models folder each synth folder records.

    Raises InputError naming what is missing when an object's models_info entry is not found.
    """
    from mirefine.data.bop import BopModels

    dirs = [Path(models_dir)] if models_dir is not None else [d for d in map(models_folder_of, folders) if d]
    info = {}
    for d in dirs:
        for k, v in BopModels(d).info.items():
            info.setdefault(k, v)
    missing = sorted(int(o) for o in obj_ids if int(o) not in info)
    if missing:
        where = f"--models {models_dir}" if models_dir is not None else "the synth folders' synth.json 'models' entries"
        raise InputError(f"symmetry-aware training needs models_info.json entries for objects {missing}; none in {where} "
                         "(pass --models DIR, or --no-symmetry-aware to train on the plain targets)")
    return {int(o): nocs_symmetry_maps(info[int(o)]) for o in obj_ids}
