"""Splitting a sequence of frames into groups of N views, as the paper's evaluation does.

"Close" means a small angle between the cameras' viewing directions expressed in the object's
frame (the optical axis ``R_m2c^T e_z`` of each frame). Groups never overlap; each starts from
an anchor drawn (seeded) from the frames not yet grouped:

* ``closest``: the anchor and the N-1 remaining frames nearest to it;
* ``furthest``: greedily the remaining frame whose smallest angle to the group is largest;
* ``random``: N-1 remaining frames at random.

When fewer than N frames remain, they form a smaller last group.
"""
from __future__ import annotations

import numpy as np

from mirefine.core.errors import InputError

STRATEGIES = ("closest", "random", "furthest")


def viewing_directions(model_to_camera: np.ndarray) -> np.ndarray:
    """``(F, 3)`` unit optical axes of the frames in the object frame."""
    T = np.asarray(model_to_camera, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"model_to_camera must have shape (F, 4, 4), got {T.shape}")
    return T[:, 2, :3]                      # row 3 of R = R^T e_z


def group_views(model_to_camera: np.ndarray, size: int, strategy: str = "random", seed: int = 0) -> list[list[int]]:
    """Indices of frames grouped by ``strategy`` (see the module docstring)."""
    if strategy not in STRATEGIES:
        raise InputError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    if isinstance(size, bool) or int(size) != size or size < 1:
        raise InputError(f"group size must be a positive integer, got {size!r}")
    dirs = viewing_directions(model_to_camera)
    angle = np.degrees(np.arccos(np.clip(dirs @ dirs.T, -1.0, 1.0)))
    rng = np.random.default_rng(seed)
    remaining = list(range(len(dirs)))
    groups = []
    while remaining:
        anchor = remaining[int(rng.integers(len(remaining)))]
        group = [anchor]
        rest = [i for i in remaining if i != anchor]
        while len(group) < size and rest:
            if strategy == "closest":
                pick = min(rest, key=lambda i: angle[anchor, i])
            elif strategy == "furthest":
                pick = max(rest, key=lambda i: min(angle[g, i] for g in group))
            else:
                pick = rest[int(rng.integers(len(rest)))]
            group.append(pick)
            rest.remove(pick)
        groups.append(group)
        remaining = rest
    return groups
