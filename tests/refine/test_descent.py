"""mirefine.refine.descent: the pose update is the identity at the start and turns about the centre."""
import numpy as np
import torch

from mirefine.refine.descent import compose_update


def test_compose_update_is_identity_at_start_and_rotates_about_the_centre():
    T = np.eye(4)
    T[:3, 3] = [10, 20, 500]
    d6 = torch.tensor([1.0, 0, 0, 0, 1.0, 0], dtype=torch.float64)
    out = compose_update(d6, torch.zeros(3, dtype=torch.float64), T, centre=np.array([10, 20, 500.0]), diameter=100.0)
    np.testing.assert_allclose(out.numpy(), T)
    d6 = torch.tensor([0.0, 1, 0, -1, 0, 0], dtype=torch.float64)        # 90 deg about z
    out = compose_update(d6, torch.zeros(3, dtype=torch.float64), T, centre=np.array([10, 20, 500.0]), diameter=100.0)
    np.testing.assert_allclose(out.numpy()[:3, 3], [10, 20, 500], atol=1e-12)   # the centre stays put
