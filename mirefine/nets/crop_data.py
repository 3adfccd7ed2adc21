"""The training crops in memory: every shard of some ``mirefine synth`` folders (uint8 / uint16,
compact), and the validation split by a stable per-crop key, so that a crop held out in one run is
held out in every run that holds it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.io import load_npz


@dataclass
class CropSet:
    """All crops of some shard folders, in memory (uint8 / uint16: compact)."""

    rgb: np.ndarray
    nocs: np.ndarray
    mask: np.ndarray
    obj_id: np.ndarray
    sources: list = field(default_factory=list)
    folder: np.ndarray | None = None        # index of the folder each crop came from
    split_key: np.ndarray | None = None     # per crop, in [0, 1): stable across runs (see crop_split_keys)

    def __len__(self) -> int:
        return len(self.rgb)


def crop_split_keys(folder: Path, shard: Path, count: int, obj_id: int) -> np.ndarray:
    """``(count,)`` numbers in [0, 1), one per crop of ``shard``, from what identifies the crop: the
    synth seed of its folder (``synth.json``; else the folder's name), its object, the shard's
    name and its index. A crop held out in one training run (key below ``val_fraction``) is held
    out in every run that holds it, so a later stage never validates on crops an earlier stage
    trained on."""
    import hashlib

    manifest = folder / "synth.json"
    origin = folder.name
    if manifest.is_file():
        try:
            origin = f"seed={json.loads(manifest.read_text()).get('seed')}"
        except (ValueError, OSError, AttributeError):
            pass
    keys = [hashlib.blake2b(f"{origin}|{obj_id}|{shard.name}|{i}".encode(), digest_size=8).digest() for i in range(count)]
    return np.array([int.from_bytes(k, "little") / 2.0 ** 64 for k in keys])


def load_crops(folders) -> CropSet:
    """Read every ``shard_*.npz`` of the given ``mirefine synth`` folders."""
    rgb, nocs, mask, obj, which, keys = [], [], [], [], [], []
    sources = []
    for f_index, folder in enumerate(folders):
        folder = Path(folder)
        shards = sorted(folder.glob("shard_*.npz"))
        if not shards:
            raise InputError(f"{folder}: no shard_*.npz files (make them with `mirefine synth`)")
        for s in shards:
            try:
                d = load_npz(s, "synth shard", required=("rgb", "nocs", "mask", "obj_id"))
            except InputError as exc:
                raise InputError(f"{exc}; delete it and rerun `mirefine synth` (it resumes)") from None
            rgb.append(d["rgb"])
            nocs.append(d["nocs"])
            mask.append(d["mask"])
            obj.append(np.full(len(d["rgb"]), int(d["obj_id"])))
            which.append(np.full(len(d["rgb"]), f_index))
            keys.append(crop_split_keys(folder, s, len(d["rgb"]), int(d["obj_id"])))
            sources.append(str(s))
    sizes = {a.shape[1:] for a in rgb}
    if len(sizes) != 1:
        raise InputError(f"the shards have different crop sizes {sorted(sizes)}; train on one size")
    return CropSet(np.concatenate(rgb), np.concatenate(nocs), np.concatenate(mask), np.concatenate(obj), sources,
                   np.concatenate(which), np.concatenate(keys))


def validation_split(data: CropSet, val_fraction: float):
    """``(val_idx, train_idx)``: the crops whose split key is below ``val_fraction`` validate (at
    least one when there are two or more crops; none when there is one)."""
    n = len(data)
    if n < 2:
        return np.zeros(0, dtype=np.int64), np.arange(n)
    keys = data.split_key if data.split_key is not None else np.random.default_rng(0).random(n)
    val = keys < val_fraction
    if not val.any():
        val[int(np.argmin(keys))] = True
    if val.all():
        val[int(np.argmax(keys))] = False
    return np.nonzero(val)[0], np.nonzero(~val)[0]
