"""mirefine.models.symmetry: the symmetries of models_info.json as transforms (the LM-O eggbox),
continuous ones discretized."""
import numpy as np
import pytest

from mirefine.core.rotations import axis_angle_to_matrix, random_rotation
from mirefine.eval.metrics import add, adi, linemod_correct, mssd
from mirefine.models import load_model
from mirefine.models.symmetry import symmetry_transformations


@pytest.fixture
def pts(rng):
    return rng.normal(size=(300, 3)) * 30


def test_eggbox_symmetry_from_models_info(lmo_dir):
    from mirefine.data.bop import BopModels

    models = BopModels(lmo_dir / "models")
    info = models.info[10]
    model = load_model(lmo_dir / "models" / "obj_000010.ply", bbox_min=info.bbox_min, bbox_size=info.bbox_size,
                       diameter=info.diameter)
    syms = symmetry_transformations(info.symmetries_discrete)
    assert len(syms) == 2
    S = syms[1]
    R_gt, t_gt = random_rotation(np.random.default_rng(0)), np.array([10.0, -20.0, 800.0])
    R_est, t_est = R_gt @ S[:3, :3], R_gt @ S[:3, 3] + t_gt           # turned by the symmetry
    assert mssd(R_est, t_est, R_gt, t_gt, model.vertices, syms) == pytest.approx(0.0, abs=1e-9)
    assert adi(R_est, t_est, R_gt, t_gt, model.vertices) < 0.02 * info.diameter
    assert add(R_est, t_est, R_gt, t_gt, model.vertices) > 0.3 * info.diameter          # ADD is not symmetric
    assert linemod_correct(R_est, t_est, R_gt, t_gt, model.vertices, info.diameter, symmetric=True)
    assert not linemod_correct(R_est, t_est, R_gt, t_gt, model.vertices, info.diameter, symmetric=False)


def test_continuous_symmetry_discretization():
    syms = symmetry_transformations((), [(np.array([0, 0, 1.0]), np.zeros(3))], 100.0, max_sym_disc_step=0.1)
    assert len(syms) == int(np.ceil(np.pi / 0.1))
    np.testing.assert_allclose(syms[0], np.eye(4))
    R = axis_angle_to_matrix([0, 0, 0.7])
    pts = np.random.default_rng(1).normal(size=(50, 3))
    cyl = np.c_[np.cos(np.linspace(0, 2 * np.pi, 200)), np.sin(np.linspace(0, 2 * np.pi, 200)), np.zeros(200)]
    # a ring is invariant to rotations about z: MSSD small for any turn about z
    assert mssd(R, np.zeros(3), np.eye(3), np.zeros(3), cyl, syms) < 0.1
    assert pts.shape == (50, 3)
