"""mirefine.eval.metrics: ADD, ADD-S, MSSD, MSPD and the rotation error on hand-computed cases and
against slow references."""
import numpy as np
import pytest

from mirefine.core.rotations import axis_angle_to_matrix, random_rotation
from mirefine.eval.metrics import (
    add,
    adi,
    mspd,
    mssd,
    rotation_error_deg,
    translation_error,
)
from mirefine.models.symmetry import symmetry_transformations


@pytest.fixture
def pts(rng):
    return rng.normal(size=(300, 3)) * 30


def test_identity_and_pure_translation(pts):
    I, z = np.eye(3), np.zeros(3)
    assert add(I, z, I, z, pts) == 0 and adi(I, z, I, z, pts) == 0
    t = np.array([3.0, -4.0, 12.0])
    assert add(I, t, I, z, pts) == pytest.approx(13.0)
    assert translation_error(t, z) == pytest.approx(13.0)
    assert mssd(I, t, I, z, pts, symmetry_transformations()) == pytest.approx(13.0)


def test_against_slow_references(pts, rng):
    R1, R2 = random_rotation(rng), random_rotation(rng)
    t1, t2 = rng.normal(size=3) * 10, rng.normal(size=3) * 10
    a, b = pts @ R1.T + t1, pts @ R2.T + t2
    assert add(R1, t1, R2, t2, pts) == pytest.approx(np.mean([np.linalg.norm(x - y) for x, y in zip(a, b)]))
    slow_adi = np.mean([min(np.linalg.norm(x - y) for x in a) for y in b])      # over the ground-truth points
    assert adi(R1, t1, R2, t2, pts) == pytest.approx(slow_adi)
    reversed_adi = np.mean([min(np.linalg.norm(x - y) for y in b) for x in a])  # over the estimate's: not BOP's
    assert abs(reversed_adi - slow_adi) > 1e-3 * slow_adi                       # so the check tells them apart
    angle = np.degrees(np.arccos((np.trace(R1 @ R2.T) - 1) / 2))
    assert rotation_error_deg(R1, R2) == pytest.approx(angle)
    K = np.array([[500, 0, 320], [0, 510, 240], [0, 0, 1.0]])
    off = np.array([0, 0, 500.0])
    pa, pb = (a + off) @ K.T, (b + off) @ K.T
    slow_mspd = max(np.linalg.norm(x[:2] / x[2] - y[:2] / y[2]) for x, y in zip(pa, pb))
    assert mspd(R1, t1 + off, R2, t2 + off, pts, symmetry_transformations(), K) == pytest.approx(slow_mspd)


def test_rotation_error_of_a_known_angle():
    R = axis_angle_to_matrix([0, 0, np.radians(30)])
    assert rotation_error_deg(R, np.eye(3)) == pytest.approx(30.0)


def test_error_bins_place_each_instance_by_its_add_and_count_missing_ones_as_far():
    """Four instances shifted by 5%, 15%, 30% and 80% of the diameter, one missing: a pure
    translation's ADD is its length, so each falls in its own bin and the missing one in the last."""
    from types import SimpleNamespace

    from mirefine.eval.metrics import error_bins

    verts = np.random.default_rng(0).uniform(-50, 50, (200, 3))
    model = SimpleNamespace(vertices=verts, diameter=100.0)
    gts, poses = {}, {}
    for i, frac in enumerate([0.05, 0.15, 0.30, 0.80, None]):
        gts[i] = SimpleNamespace(model_to_camera=np.eye(4))
        if frac is not None:
            poses[i] = np.eye(4)
            poses[i][:3, 3] = [frac * model.diameter, 0.0, 0.0]
    assert error_bins(poses, gts, model, symmetric=False) == pytest.approx([20.0, 20.0, 20.0, 40.0])
    assert error_bins({}, gts, model, symmetric=True) == pytest.approx([0.0, 0.0, 0.0, 100.0])
