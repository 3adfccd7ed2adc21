"""SHARD_DOC"""
from __future__ import annotations

import numpy as np

NOCS_SCALE = 65535.0


def load_shard(path) -> dict:
    """A shard as arrays, NOCS back in [0, 1] float32."""
    with np.load(path) as d:
        out = {k: d[k] for k in d.files}
    out["nocs"] = out["nocs"].astype(np.float32) / NOCS_SCALE
    return out
