"""Rotation parameterizations, in torch (differentiable) and numpy.

The refiner optimizes rotations in the continuous 6D representation of Zhou et al. (CVPR 2019,
"On the Continuity of Rotation Representations in Neural Networks"): the first two columns of
the rotation matrix, re-orthonormalized by Gram-Schmidt. It has no singularities, unlike Euler
angles, and no double cover, unlike quaternions.
"""
from __future__ import annotations

import numpy as np

from mirefine.core.errors import InputError


def rotation_6d_to_matrix(d6):
    """``(..., 6)`` -> ``(..., 3, 3)``: Gram-Schmidt on the two 3-vectors, which become the first
    two *columns* of the rotation (Zhou et al. 2019, Sec. 4.2)."""
    import torch

    a1, a2 = d6[..., 0:3], d6[..., 3:6]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rotation_6d(R):
    """``(..., 3, 3)`` -> ``(..., 6)``: the first two columns (inverse of :func:`rotation_6d_to_matrix`)."""
    import torch

    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def axis_angle_to_matrix(rotvec) -> np.ndarray:
    """Rodrigues' formula: a rotation vector (axis * angle in radians) to a 3x3 matrix (numpy)."""
    rotvec = np.asarray(rotvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-12:
        return np.eye(3)
    k = rotvec / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def euler_xyz_to_matrix(angles) -> np.ndarray:
    """Rotation ``Rz(c) @ Ry(b) @ Rx(a)`` for angles ``(a, b, c)`` in radians about x, y, z."""
    a, b, c = np.asarray(angles, dtype=np.float64).reshape(3)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def rotation_angle_deg(R_a, R_b) -> float:
    """Geodesic angle between two rotations, in degrees (0..180)."""
    R = np.asarray(R_a, dtype=np.float64).T @ np.asarray(R_b, dtype=np.float64)
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly from SO(3) (a normalized Gaussian quaternion)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def perturb_rotation(rng: np.random.Generator, angle_deg: float) -> np.ndarray:
    """A rotation by exactly ``angle_deg`` degrees about a uniformly random axis."""
    if not np.isfinite(angle_deg):
        raise InputError(f"angle_deg must be finite, got {angle_deg}")
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return axis_angle_to_matrix(axis * np.radians(angle_deg))


def random_direction(rng: np.random.Generator) -> np.ndarray:
    """A unit vector drawn uniformly from the sphere."""
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)
