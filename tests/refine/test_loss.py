"""mirefine.refine.loss: the robust multi-view NOCS loss against a hand-computed value, no NaN without
overlap, symmetric variants, gradcheck."""
import math

import numpy as np
import pytest
import torch

from mirefine.refine.loss import multiview_nocs_loss, rho


def test_rho_shape():
    e = torch.tensor([0.0, 1.0, 2.0, 100.0])
    np.testing.assert_allclose(rho(e, 2.0).numpy(), [0.0, 1 - math.exp(-0.125), 1 - math.exp(-0.5), 1.0], atol=1e-7)


def test_loss_equals_a_hand_computed_value():
    # one view, 2x2 pixels: residuals 1, 2, 3 on the overlap; pixel (1,1) not predicted
    rendered = torch.zeros(1, 2, 2, 3, dtype=torch.float64)
    pred = rendered.clone()
    pred[0, 0, 0, 0] = 1.0
    pred[0, 0, 1, 1] = 2.0
    pred[0, 1, 0, 2] = 3.0
    pred_mask = torch.tensor([[[1.0, 1.0], [1.0, 0.0]]], dtype=torch.float64)
    rmask = torch.ones(1, 2, 2, dtype=torch.float64)
    terms = multiview_nocs_loss(rendered, rmask, pred, pred_mask)
    c = 2 * 2.0                                    # 2 * median(1, 2, 3)
    expected = sum(1 - math.exp(-0.5 * (e / c) ** 2) for e in (1.0, 2.0, 3.0))
    assert terms.scale == pytest.approx(c, rel=1e-9)
    assert float(terms.total) == pytest.approx(expected, rel=1e-12)
    assert float(terms.iou[0]) == 0.75 and float(terms.overlap[0]) == 3


def test_no_overlap_gives_zero_loss_not_nan():
    z = torch.zeros(1, 4, 4, 3, requires_grad=True)
    terms = multiview_nocs_loss(z, torch.zeros(1, 4, 4), z.detach(), torch.ones(1, 4, 4))
    assert float(terms.total.detach()) == 0.0 and math.isnan(terms.scale)
    terms.total.backward()
    assert torch.isfinite(z.grad).all()


def test_symmetric_variant_is_chosen_per_view():
    rng = np.random.default_rng(0)
    pts = torch.as_tensor(rng.normal(size=(2, 8, 8, 3)) * 10)
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])                      # 180 deg about z
    syms = np.stack([np.eye(4), flip])
    pred = pts.clone()
    pred[1] = torch.as_tensor(np.einsum("ij,hwj->hwi", flip[:3, :3], pts[1].numpy()))   # view 1 flipped
    ones = torch.ones(2, 8, 8, dtype=torch.float64)
    terms = multiview_nocs_loss(pts, ones, pred, ones, symmetries=syms)
    assert terms.symmetry.tolist() == [0, 1]
    assert float(terms.residuals.abs().max()) < 1e-5


def test_gradcheck_of_the_loss():
    rng = np.random.default_rng(1)
    rendered = torch.tensor(rng.normal(size=(2, 3, 3, 3)), requires_grad=True)
    pred = torch.as_tensor(rng.normal(size=(2, 3, 3, 3)))
    mask = torch.ones(2, 3, 3, dtype=torch.float64)
    torch.autograd.gradcheck(lambda r: multiview_nocs_loss(r, mask, pred, mask, scale=1.5).total, (rendered,))
