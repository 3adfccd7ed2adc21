"""mirefine.refine.image_terms: bilinear sampling and its gradient, the correspondence lines'
contour targets, and the cost's behaviour at and near the true pose."""
import numpy as np
import pytest
import torch

from mirefine.refine.contour import Rim
from mirefine.refine.image_terms import line_targets, sample_bilinear
from tests.helpers import photographed_group


def test_sample_bilinear_is_exact_on_a_linear_ramp_with_its_slope_as_gradient():
    H, W = 12, 16
    v, u = np.mgrid[:H, :W].astype(np.float64)
    maps = torch.as_tensor(np.stack([[2.0 * u + 3.0 * v], [-u + 0.5 * v]]))          # (V=2, C=1, H, W)
    uv = torch.tensor([[3.25, 4.5], [10.75, 2.125], [0.5, 9.9]], dtype=torch.float64, requires_grad=True)
    out = sample_bilinear(maps, np.array([0, 1, 0]), np.array([0, 0, 0]), uv)
    expected = torch.stack([2 * uv[0, 0] + 3 * uv[0, 1], -uv[1, 0] + 0.5 * uv[1, 1], 2 * uv[2, 0] + 3 * uv[2, 1]])
    assert torch.allclose(out, expected.detach())
    out.sum().backward()
    assert torch.allclose(uv.grad, torch.tensor([[2.0, 3.0], [-1.0, 0.5], [2.0, 3.0]], dtype=torch.float64))


@pytest.mark.parametrize("offset", [-3.0, 0.0, 2.5])
def test_line_targets_find_the_contour_of_a_clean_posterior(offset):
    """Object probability 0.95 left of ``x = 20 + offset``, 0.05 right; rim points at x = 20 with
    normals +x: the expected contour lies at ``offset`` (to the half-pixel of the line's sampling),
    with a confident (large) weight."""
    H, W = 40, 48
    u = np.arange(W)[None, :].repeat(H, 0)
    post = np.where(u + 0.5 <= 20 + offset, 0.95, 0.05).astype(np.float32)[None]
    rim = Rim(np.zeros(5, np.int64), np.zeros((5, 3)), np.stack([np.full(5, 20.0), np.arange(10, 35, 5.0)], 1),
              np.tile([1.0, 0.0], (5, 1)), np.array([5]))
    target, weight = line_targets(post, rim, half_length=8)
    assert np.allclose(target, offset, atol=0.6)
    assert weight.min() > 1.0
    ambiguous, w_amb = line_targets(np.full((1, H, W), 0.5, np.float32), rim, half_length=8)
    assert w_amb.max() < 0.1 * weight.min()                 # no evidence: the line counts little


@pytest.fixture(scope="module")
def photo_group(default_model):
    """Two views of the default object whose photographs are its coloured render on a textured
    background (the ground truth), and their crops around a start 4 degrees and 4 mm off."""
    return photographed_group(default_model, 2)


def test_the_cost_is_lower_at_the_truth_than_at_the_start(photo_group):
    terms, cams, T_gt, start = photo_group
    costs = {}
    for name, T in (("truth", T_gt), ("start", start)):
        Tt = torch.as_tensor(T)
        costs[name] = terms.evaluate(Tt, cams, terms.linearize(Tt, cams), 2.0)
    assert costs["truth"].total < 0.5 * costs["start"].total
    assert np.all(costs["truth"].edge_px < 1.0)                         # the rim sits on the photograph's edges
    assert np.all(costs["truth"].near > 0.8)


def test_the_gradient_points_from_the_start_towards_the_truth(photo_group):
    """A small step against the gradient (with the rim fixed at the start) lowers the cost, and the
    directional derivative towards the truth is negative."""
    terms, cams, T_gt, start = photo_group
    lin = terms.linearize(torch.as_tensor(start), cams)
    s = torch.zeros((), dtype=torch.float64, requires_grad=True)
    T = torch.as_tensor(start) + s * torch.as_tensor(T_gt - start)      # the straight line to the truth
    cost = terms.evaluate(T, cams, lin, 4.0)
    (derivative,) = torch.autograd.grad(cost.total, s)
    assert derivative < 0
    nearer = terms.evaluate(torch.as_tensor(start + 0.3 * (T_gt - start)), cams, lin, 4.0)
    assert float(nearer.total) < float(cost.total.detach())
