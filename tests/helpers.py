"""Helpers several test modules share: cameras on a ring, centred poses, perturbed poses."""
from __future__ import annotations

import numpy as np

from mirefine.core.geometry import Cameras, Intrinsics, look_at, rigid


def ring_cameras(intrinsics, count, distance=350.0, seed=0):
    """``count`` cameras looking at the world origin from seeded random directions."""
    rng = np.random.default_rng(seed)
    eyes = rng.normal(size=(count, 3))
    eyes = distance * eyes / np.linalg.norm(eyes, axis=1, keepdims=True)
    w2c = np.stack([look_at(e, rng.normal(size=3) * 5.0, up=(0.0, 0.0, 1.0)) for e in eyes])
    if isinstance(intrinsics, Intrinsics):
        intrinsics = (intrinsics,) * count
    return Cameras(tuple(intrinsics), w2c)


def centred_pose(model, R=np.eye(3)):
    """Model-to-world pose putting the model's box centre at the origin, rotated by R."""
    return rigid(R, -R @ model.center)
