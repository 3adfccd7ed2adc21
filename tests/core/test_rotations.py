"""mirefine.core.rotations: the 6D parameterization (round trip, orthonormality, gradcheck) and the
SciPy-backed conversions."""
import numpy as np
import pytest
import torch

from mirefine.core.rotations import (
    axis_angle_to_matrix,
    euler_xyz_to_matrix,
    matrix_to_rotation_6d,
    perturb_rotation,
    random_rotation,
    rotation_6d_to_matrix,
)
from mirefine.eval.metrics import rotation_error_deg


def test_6d_round_trip_and_orthonormality(rng):
    R = torch.as_tensor(np.stack([random_rotation(rng) for _ in range(20)]))
    back = rotation_6d_to_matrix(matrix_to_rotation_6d(R))
    torch.testing.assert_close(back, R, rtol=0, atol=1e-12)
    d6 = torch.as_tensor(rng.normal(size=(50, 6)))
    M = rotation_6d_to_matrix(d6)
    torch.testing.assert_close(M @ M.transpose(-1, -2), torch.eye(3, dtype=M.dtype).expand(50, 3, 3), rtol=0, atol=1e-12)
    assert torch.allclose(torch.linalg.det(M), torch.ones(50, dtype=M.dtype))


def test_6d_gradcheck(rng):
    d6 = torch.tensor(rng.normal(size=6), requires_grad=True)
    assert torch.autograd.gradcheck(rotation_6d_to_matrix, (d6,))


def test_angles(rng):
    assert rotation_error_deg(np.eye(3), axis_angle_to_matrix([0, 0, np.radians(40)])) == pytest.approx(40)
    assert rotation_error_deg(np.eye(3), perturb_rotation(rng, 10.0)) == pytest.approx(10.0)
    Rz = euler_xyz_to_matrix([0, 0, np.radians(30)])
    np.testing.assert_allclose(Rz, axis_angle_to_matrix([0, 0, np.radians(30)]), atol=1e-12)
