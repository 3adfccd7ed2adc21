"""Training-crop shards, the format ``mirefine synth`` writes, autolabeling cuts and ``mirefine
train`` reads: ``shard_XXXXX.npz`` files of N crops of one object,

* ``rgb`` uint8 ``(N, S, S, 3)``;
* ``nocs`` uint16 ``(N, S, S, 3)``: NOCS x 65535 (:data:`NOCS_SCALE`), 0 off the mask;
* ``mask`` bool ``(N, S, S)``: the target's visible pixels;
* ``pose`` ``(N, 4, 4)`` model-to-camera (mm) and ``K`` ``(N, 3, 3)`` the crop's camera matrix;
* ``obj_id`` int64 scalar.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mirefine.core.io import atomic_path

NOCS_SCALE = 65535.0


def write_shard(path, rgb, nocs, mask, pose, K, obj_id: int) -> Path:
    """Write one shard atomically; ``nocs`` in [0, 1] (float) or already scaled (uint16)."""
    nocs = np.asarray(nocs)
    if nocs.dtype != np.uint16:
        nocs = np.round(nocs * NOCS_SCALE).astype(np.uint16)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, rgb=np.asarray(rgb, np.uint8), nocs=nocs, mask=np.asarray(mask, bool),
                                pose=np.asarray(pose), K=np.asarray(K), obj_id=np.int64(obj_id))
    return Path(path)


def load_shard(path) -> dict:
    """A shard as arrays, NOCS back in [0, 1] float32."""
    with np.load(path) as d:
        out = {k: d[k] for k in d.files}
    out["nocs"] = out["nocs"].astype(np.float32) / NOCS_SCALE
    return out


def shard_is_complete(path, expected: int) -> bool:
    """Whether ``path`` is a readable shard of ``expected`` crops (an interrupted write leaves none)."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        with np.load(path) as d:
            return len(d["rgb"]) == expected and len(d["mask"]) == expected
    except Exception:
        return False
