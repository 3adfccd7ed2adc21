"""mirefine.refine.image_gauss_newton: the closed-form Jacobians of the image residuals against
automatic differentiation, the slope of the bilinear samples on a ramp, and Levenberg-Marquardt
recovering a rendered photograph's true pose from a start 4 degrees and 4 mm off."""
import numpy as np
import pytest
import torch

from mirefine.refine.config import ImageTermsConfig, RefineConfig
from mirefine.refine.image_gauss_newton import (
    bilinear_with_gradient,
    normal_equations,
    projection_jacobian,
    residual_parts,
    solve_image,
)
from mirefine.refine.image_terms import sample_bilinear
from mirefine.refine.start_prior import StartPrior
from tests.helpers import photographed_group


def test_bilinear_samples_and_slopes_match_the_torch_sampler():
    rng = np.random.default_rng(0)
    maps = rng.uniform(0, 5, (2, 3, 12, 16))
    view, channel = np.array([0, 1, 1, 0]), np.array([2, 0, 1, 1])
    uv = np.array([[3.25, 4.5], [10.75, 2.125], [0.5, 9.9], [14.2, 7.7]])
    value, grad = bilinear_with_gradient(maps, view, channel, uv)
    t = torch.tensor(uv, requires_grad=True)
    out = sample_bilinear(torch.as_tensor(maps), view, channel, t)
    np.testing.assert_allclose(value, out.detach().numpy(), atol=1e-12)
    for m in range(len(uv)):
        (g,) = torch.autograd.grad(out[m], t, retain_graph=True)
        np.testing.assert_allclose(grad[m], g[m].numpy(), atol=1e-12)


def test_the_projection_jacobian_is_the_derivative_of_the_update():
    from mirefine.refine.gauss_newton import pose_update

    rng = np.random.default_rng(1)
    X = rng.normal(0, 30, (5, 3)) + [0, 0, 400]
    w2c = np.tile(np.eye(4), (5, 1, 1))
    w2c[:, 0, 3] = rng.normal(0, 10, 5)
    K = np.tile([500.0, 480.0, 64.0, 60.0], (5, 1))
    centre, diameter = np.array([1.0, -2.0, 400.0]), 80.0
    _, J = projection_jacobian(X, w2c, K, centre, diameter)

    def uv_of(delta):
        U = pose_update(delta, torch.eye(4, dtype=torch.float64), centre, diameter)
        Y = torch.as_tensor(X) @ U[:3, :3].T + U[:3, 3]
        cam = torch.einsum("nij,nj->ni", torch.as_tensor(w2c[:, :3, :3]), Y) + torch.as_tensor(w2c[:, :3, 3])
        k = torch.as_tensor(K)
        return torch.stack([k[:, 0] * cam[:, 0] / cam[:, 2] + k[:, 2], k[:, 1] * cam[:, 1] / cam[:, 2] + k[:, 3]], 1)

    auto = torch.autograd.functional.jacobian(uv_of, torch.zeros(6, dtype=torch.float64))
    np.testing.assert_allclose(J, auto.numpy(), rtol=1e-9, atol=1e-9)


@pytest.fixture(scope="module")
def photo_group(default_model):
    """Three views of the default object whose photographs are its coloured render on a textured
    background (the ground truth), cropped around a start 4 degrees and 4 mm off."""
    return (*photographed_group(default_model, 3), default_model)


def test_the_normal_equations_match_automatic_differentiation(photo_group):
    """``J^T W J`` and ``J^T W e`` from the closed-form Jacobians against those of
    ``torch.func.jacfwd`` on the residuals, with a prior of two starts."""
    from torch.func import jacfwd

    terms, cams, T_gt, start, model = photo_group
    lin = terms.linearize(torch.as_tensor(start), cams)
    centre = start[:3, :3] @ model.center + start[:3, 3]
    weights = np.array([1.0, 0.0, 1.0])
    prior = StartPrior.agreeing(start, {0: T_gt, 2: start}, model, None, cams, 0.3, 4.0, support=2)
    H, g = normal_equations(terms, lin, start, cams, centre, model.diameter, 3.0, weights, prior)
    zero = torch.zeros(6, dtype=torch.float64)
    d, r, p = residual_parts(terms, lin, start, zero, cams, centre, model.diameter, prior)
    Jd, Jr, Jp = jacfwd(lambda x: residual_parts(terms, lin, start, x, cams, centre, model.diameter, prior))(zero)
    rim = lin.rim
    a = torch.as_tensor(weights[rim.view] / np.maximum(rim.counts, 1)[rim.view])
    wd = a * torch.exp(-0.5 * (d / 3.0) ** 2) / 9.0
    wr = a * torch.exp(-0.5 * (r / 3.0) ** 2) / 9.0
    wp = 0.3 / p.shape[1] * torch.exp(-0.5 * (p * p).sum(-1) / 16.0) / 16.0
    H_auto = Jd.T @ (wd[:, None] * Jd) + Jr.T @ (wr[:, None] * Jr) + torch.einsum("qp,qpki,qpkj->ij", wp, Jp, Jp)
    g_auto = Jd.T @ (wd * d) + Jr.T @ (wr * r) + torch.einsum("qp,qpki,qpk->i", wp, Jp, p)
    np.testing.assert_allclose(H.numpy(), H_auto.detach().numpy(), rtol=1e-6, atol=1e-9 * float(H.abs().max()))
    np.testing.assert_allclose(g.numpy(), g_auto.detach().numpy(), rtol=1e-6, atol=1e-9 * float(g.abs().max()))


def test_levenberg_marquardt_recovers_the_true_pose_in_a_few_renders(photo_group):
    from mirefine.eval.metrics import add

    terms, cams, T_gt, start, model = photo_group
    cfg = RefineConfig(solver="gauss_newton", iterations=30, image=ImageTermsConfig())
    reports = [type("R", (), {"flagged_at": []})() for _ in range(3)]
    weights, hist = solve_image(terms, start, cams, model, cfg, reports)
    T = hist["pose"]
    before = add(start[:3, :3], start[:3, 3], T_gt[:3, :3], T_gt[:3, 3], model.vertices) / model.diameter
    after = add(T[:3, :3], T[:3, 3], T_gt[:3, :3], T_gt[:3, 3], model.vertices) / model.diameter
    assert before > 0.04 and after < 0.01, (before, after, hist["iterations"])     # from 4% of the diameter to under 1%
    assert hist["converged"] and hist["iterations"] <= 15 and (weights == 1).all()
    assert len(hist["loss_history"]) == hist["iterations"]
