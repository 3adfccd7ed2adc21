"""mirefine.init.pose_lm: the analytic Jacobian of the reprojection residuals against central finite
differences."""
import numpy as np

from mirefine.init.correspondence_group import CorrespondenceGroup
from mirefine.init.pose_lm import moved, residuals_and_jacobian


def test_jacobian_matches_finite_differences(default_model):
    rng = np.random.default_rng(0)
    xyz = default_model.vertices[rng.choice(len(default_model.vertices), 40, replace=False)]
    K = np.array([[600.0, 0, 320], [0, 580.0, 240], [0, 0, 1]])
    w2c = np.stack([np.eye(4), np.eye(4)])
    w2c[1, :3, :3] = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    w2c[1, :3, 3] = [-600, 0, 600]
    pose = np.eye(4)
    pose[:3, 3] = [10, -20, 600]
    view = np.repeat([0, 1], 20)
    g = CorrespondenceGroup(xyz, rng.uniform(100, 500, (40, 2)), view, np.stack([K, K]), w2c, np.array([0, 1]))
    weight = rng.uniform(0.5, 2.0, 40)
    r0, J = residuals_and_jacobian(g, pose, default_model.center, weight)
    c = pose[:3, :3] @ default_model.center + pose[:3, 3]
    eps = 1e-6
    for k in range(6):
        dx = np.zeros(6)
        dx[k] = eps
        rp, _ = residuals_and_jacobian(g, moved(pose, dx, c), default_model.center, weight)
        rm, _ = residuals_and_jacobian(g, moved(pose, -dx, c), default_model.center, weight)
        np.testing.assert_allclose((rp - rm) / (2 * eps), J[:, k], rtol=1e-4, atol=1e-4)
