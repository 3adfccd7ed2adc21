"""mirefine.render.softras: agreement with Mitsuba, float64 gradcheck, soft-mask gradients, bad input."""
import numpy as np
import pytest
import torch

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras, Intrinsics, look_at, rigid
from mirefine.models import model_from_arrays
from mirefine.render import MitsubaRenderer
from mirefine.render.softras import SoftRasConfig, SoftRasRenderer
from tests.helpers import centred_pose, ring_cameras
from tests.reference import interior


def tetrahedron():
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) * 20.0 - 5.0
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return model_from_arrays(v, f, units="mm", name="tetra")


def test_small_sigma_agrees_with_mitsuba(default_model):
    cams = ring_cameras(Intrinsics(300.0, 311.0, 62.1, 66.4, 128, 128), 3, distance=300.0, seed=11)
    pose = centred_pose(default_model)
    hard = MitsubaRenderer(default_model).render(pose, cams)
    soft = SoftRasRenderer(default_model, config=SoftRasConfig(sigma=0.05, gamma=1e-3)).render(pose, cams)
    a, b = hard.mask.numpy() > 0.5, soft.mask.numpy() > 0.5
    assert (a & b).sum() / (a | b).sum() > 0.98
    for v in range(3):
        inner = interior(a[v]) & interior(b[v])
        err = np.abs(hard.nocs[v].numpy()[inner] - soft.nocs[v].numpy()[inner]).max(-1)
        # soft aggregation blurs self-occlusion edges inside the mask; elsewhere NOCS agree
        assert np.median(err) < 1e-3 and np.quantile(err, 0.95) < 2e-2, (v, np.median(err), np.quantile(err, 0.95))
        dz = np.abs(hard.depth[v].numpy()[inner] - soft.depth[v].numpy()[inner])
        assert np.median(dz) < 0.05


def test_float64_gradcheck_on_a_tiny_mesh():
    model = tetrahedron()
    cams = Cameras((Intrinsics(60.0, 64.0, 11.3, 10.7, 24, 22),), look_at([40.0, -30.0, 50.0], [0, 0, 0], up=(0, 0, 1))[None])
    # a fixed depth range: from the vertices it would be a (detached) function of the pose
    r = SoftRasRenderer(model, 24, 22, SoftRasConfig(sigma=1.0, gamma=0.1, z_near=40.0, z_far=120.0), dtype=torch.float64)
    rng = np.random.default_rng(0)
    w_nocs = torch.as_tensor(rng.normal(size=(1, 22, 24, 3)))
    w_mask = torch.as_tensor(rng.normal(size=(1, 22, 24)))

    def f(xi):
        T = torch.eye(4, dtype=torch.float64)
        T = T.clone()
        T[:3, 3] = xi[3:]
        a = xi[:3]
        K = torch.zeros(3, 3, dtype=torch.float64)
        K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -a[2], a[1], a[2], -a[0], -a[1], a[0]
        T[:3, :3] = torch.linalg.matrix_exp(K)
        out = r.render(T, cams)
        return (out.nocs * w_nocs).sum() + (out.mask * w_mask).sum() + 1e-2 * out.depth.sum()

    xi = torch.tensor([0.05, -0.03, 0.02, 0.3, -0.2, 0.1], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (xi,), eps=1e-6, atol=1e-4, rtol=1e-3)


def test_soft_mask_has_gradients_outside_mitsubas_interior(default_model):
    cams = ring_cameras(Intrinsics(300.0, 311.0, 62.1, 66.4, 128, 128), 1, distance=300.0, seed=2)
    T = torch.tensor(centred_pose(default_model), requires_grad=True)
    SoftRasRenderer(default_model).render(T, cams).mask.sum().backward()
    assert torch.isfinite(T.grad).all() and T.grad.abs().sum() > 0


def test_empty_views_and_bad_input(default_model):
    r = SoftRasRenderer(default_model, 32, 32)
    cams = Cameras.single(Intrinsics(50.0, 50.0, 16.0, 16.0, 32, 32))
    T = torch.tensor(rigid(np.eye(3), [0.0, 0.0, -300.0]), requires_grad=True)
    out = r.render(T, cams)
    assert out.mask.sum() == 0 and torch.isfinite(out.nocs).all()
    with pytest.raises(InputError, match="cameras are 32x32 px but this renderer renders 64x64"):
        SoftRasRenderer(default_model, 64, 64).render(np.eye(4), cams)
    with pytest.raises(InputError, match="SoftRasConfig.sigma must be > 0"):
        SoftRasConfig(sigma=0.0)
