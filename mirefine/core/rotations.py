"""Rotations: the refiner's differentiable 6D parameterization in torch, and numpy conversions
through SciPy's ``Rotation`` (``scipy.spatial.transform``).

The refiner optimizes rotations in the continuous 6D representation of Zhou et al. (CVPR 2019,
"On the Continuity of Rotation Representations in Neural Networks"): the first two columns of
the rotation matrix, re-orthonormalized by Gram-Schmidt. It has no singularities, unlike Euler
angles, and no double cover, unlike quaternions. Everything else (rotation vectors, Euler angles,
quaternions, random rotations) is SciPy's, which is tested far more widely than a hand-written
Rodrigues formula would be.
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


def axis_angle_to_matrix_torch(w):
    """Rodrigues' rotation of the torch 3-vector ``w`` (differentiable, also at 0): the
    Gauss-Newton solver's rotation update, whose derivative at 0 is the skew matrix."""
    import torch

    theta2 = (w * w).sum()
    theta = torch.sqrt(theta2 + 1e-30)
    zero = torch.zeros((), dtype=w.dtype)
    K = torch.stack([torch.stack([zero, -w[2], w[1]]), torch.stack([w[2], zero, -w[0]]),
                     torch.stack([-w[1], w[0], zero])])
    small = theta2 < 1e-12
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / (theta2 + 1e-30))
    return torch.eye(3, dtype=w.dtype) + a * K + b * (K @ K)


def matrix_to_rotation_6d(R):
    """``(..., 3, 3)`` -> ``(..., 6)``: the first two columns (inverse of :func:`rotation_6d_to_matrix`)."""
    import torch

    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def axis_angle_to_matrix(rotvec) -> np.ndarray:
    """A rotation vector (axis * angle in radians) as a 3x3 matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64).reshape(3)).as_matrix()


def euler_xyz_to_matrix(angles) -> np.ndarray:
    """Rotation ``Rz(c) @ Ry(b) @ Rx(a)`` for angles ``(a, b, c)`` in radians about the fixed x, y, z axes."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", np.asarray(angles, dtype=np.float64).reshape(3)).as_matrix()


def rotation_angle(R_a, R_b) -> float:
    """Geodesic angle between two rotations, radians in [0, pi]: ``atan2(sin, cos)`` of the relative
    rotation ``R_a R_b^T``, accurate at every angle (``arccos`` of the trace alone loses half the
    digits near 0: a rotation compared with itself gives about 1e-8 rad instead of 0)."""
    dR = np.asarray(R_a, dtype=np.float64) @ np.asarray(R_b, dtype=np.float64).T
    sin = 0.5 * np.linalg.norm([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
    return float(np.arctan2(sin, 0.5 * (np.trace(dR) - 1.0)))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly from SO(3): a normalized Gaussian quaternion ``(w, x, y, z)``."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = rng.normal(size=4)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def perturb_rotation(rng: np.random.Generator, angle_deg: float) -> np.ndarray:
    """A rotation by exactly ``angle_deg`` degrees about a uniformly random axis."""
    if not np.isfinite(angle_deg):
        raise InputError(f"angle_deg must be finite, got {angle_deg}")
    return axis_angle_to_matrix(random_direction(rng) * np.radians(angle_deg))


def random_direction(rng: np.random.Generator) -> np.ndarray:
    """A unit vector drawn uniformly from the sphere."""
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)
