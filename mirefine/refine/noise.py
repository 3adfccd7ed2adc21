"""Noisy relative camera poses, as in the paper's robustness experiment (its noise table).

Rotation: each axis's angle drawn from N(0, sigma_deg) (composed as ``Rz Ry Rx``); translation:
each component from N(0, sigma) with ``sigma = (1/3) * fraction * diameter`` (the paper: 5, 10,
15 % of the diameter). The noise perturbs the camera extrinsics of every view but the
reference, so the relative transforms ``Xi_ref->f`` become imprecise.

The rotation acts about the object's centre: view f then sees the object turned by ``dR`` in
place and shifted by ``dt``. (Turned about the camera instead, a 5 degree error would move an
object 600 mm away by 52 mm, five times LM-O's ADD threshold for the ape: every pose would fail
ADD, which the paper's noise table rules out.)
"""
from __future__ import annotations

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import as_translation
from mirefine.core.rotations import euler_xyz_to_matrix


def perturb_extrinsics(world_to_camera: np.ndarray, rot_sigma_deg: float, trans_fraction: float, diameter: float,
                       centre_world, rng: np.random.Generator, keep=()) -> np.ndarray:
    """Perturb ``(V, 4, 4)`` world-to-camera transforms; views in ``keep`` stay exact.

    ``T' = [I, dt] @ T @ [dR, (I - dR) c]`` with ``c`` the object's centre in the world frame.
    """
    for name, value in (("rot_sigma_deg", rot_sigma_deg), ("trans_fraction", trans_fraction)):
        if not (np.isfinite(value) and value >= 0):
            raise InputError(f"{name} must be >= 0, got {value}")
    c = as_translation(centre_world, "centre_world")
    out = np.array(world_to_camera, dtype=np.float64, copy=True)
    sigma_t = trans_fraction * diameter / 3.0
    for i in range(len(out)):
        if i in keep:
            continue
        dR = euler_xyz_to_matrix(np.radians(rng.normal(0.0, rot_sigma_deg, size=3)))
        about = np.eye(4)
        about[:3, :3] = dR
        about[:3, 3] = c - dR @ c
        shift = np.eye(4)
        shift[:3, 3] = rng.normal(0.0, sigma_t, size=3)
        out[i] = shift @ out[i] @ about
    return out
