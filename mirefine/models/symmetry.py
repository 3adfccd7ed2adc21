"""The symmetries of an object model (models_info.json's ``symmetries_discrete`` /
``symmetries_continuous``) as model-frame transforms, as bop_toolkit computes them: for ADD-S, MSSD
and MSPD, the loss's symmetric variants and the joint PnP's symmetric frames."""
from __future__ import annotations

import numpy as np

from mirefine.core.rotations import axis_angle_to_matrix


def symmetry_transformations(symmetries_discrete=(), symmetries_continuous=(), diameter: float = 1.0,
                             max_sym_disc_step: float = 0.01) -> np.ndarray:
    """``(S, 4, 4)`` model-frame transforms the object is (approximately) invariant to, identity first.

    As bop_toolkit's ``get_symmetry_transformations``: discrete symmetries as given; each
    continuous symmetry (axis, offset) discretized into ``ceil(pi / max_sym_disc_step)`` steps
    (so a point at the diameter's distance moves at most ``max_sym_disc_step * diameter`` between
    steps); every discrete one composed with every continuous one. Unlike bop_toolkit, the
    continuous set includes the zero rotation, so the identity is always a candidate.
    """
    disc = [np.eye(4)] + [np.asarray(s, dtype=np.float64).reshape(4, 4) for s in symmetries_discrete]
    cont = []
    for axis, offset in symmetries_continuous:
        axis = np.asarray(axis, dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        offset = np.asarray(offset, dtype=np.float64).reshape(3)
        steps = int(np.ceil(np.pi / max_sym_disc_step))
        for i in range(steps):
            R = axis_angle_to_matrix(axis * (i * 2.0 * np.pi / steps))
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = -R @ offset + offset
            cont.append(T)
    if not cont:
        return np.stack(disc)
    return np.stack([c @ d for d in disc for c in cont])


def symmetries_for(info, steps: int) -> np.ndarray | None:
    """Symmetry transforms of a models_info entry for the loss (continuous ones in ``steps``)."""
    if not info.is_symmetric:
        return None
    return symmetry_transformations(info.symmetries_discrete, info.symmetries_continuous, info.diameter,
                                    max_sym_disc_step=np.pi / max(steps, 1))
