"""mirefine.nets.dpod: the correspondence network's shapes, bin decoding round trip, packaged weights,
a tiny overfit."""
import numpy as np
import pytest
import torch

from mirefine.core.errors import InputError
from mirefine.nets.dpod import (
    NetConfig,
    build_network,
    decode_bins,
    network_loss,
    nocs_to_bins,
    predict_crops,
)


def test_bin_decoding_round_trip(rng):
    bins = 32
    nocs = torch.as_tensor(rng.uniform(0, 1, size=(2, 3, 8, 8)))
    idx = nocs_to_bins(nocs, bins)
    logits = torch.nn.functional.one_hot(idx, bins).permute(0, 1, 4, 2, 3).double() * 20.0     # (B, 3, bins, H, W)
    back = decode_bins(logits)
    assert back.shape == nocs.shape
    assert float((back - nocs).abs().max()) <= 0.5 / bins + 1e-6
    # sub-bin precision: logits peaked between two bins decode between their centres
    two = torch.zeros(1, 1, bins, 1, 1, dtype=torch.float64)
    two[0, 0, 10], two[0, 0, 11] = 5.0, 5.0
    assert float(decode_bins(two)) == pytest.approx(11.0 / bins, abs=1e-3)     # midway between centres


def test_shapes_and_frozen_stem():
    net = build_network(NetConfig(obj_ids=(1, 5), bins=16, pretrained=False))
    m, n = net(torch.rand(2, 3, 64, 64), [1, 5])
    assert m.shape == (2, 64, 64) and n.shape == (2, 3, 16, 64, 64)
    assert all(not p.requires_grad for p in net.stem.parameters())
    assert all(abs(b.momentum - 0.1) < 1e-9 for b in net.modules() if isinstance(b, torch.nn.BatchNorm2d))
    with pytest.raises(InputError, match="serves objects \\[1, 5\\], not obj_id 8"):
        net(torch.rand(1, 3, 64, 64), [8])
    with pytest.raises(InputError, match="divisible by 16"):
        net(torch.rand(1, 3, 60, 60), [1])


def test_pretrained_weights_load_from_the_package():
    net = build_network(NetConfig(obj_ids=(1,), pretrained=True))
    assert sum(p.numel() for p in net.parameters()) > 1_000_000


def test_tiny_overfit_loss_falls():
    torch.manual_seed(0)
    net = build_network(NetConfig(obj_ids=(1,), bins=8, decoder_width=16, pretrained=False))
    images = torch.rand(2, 3, 32, 32)
    gt_mask = torch.zeros(2, 32, 32, dtype=torch.bool)
    gt_mask[:, 8:24, 8:24] = True
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 32), torch.linspace(0, 1, 32), indexing="ij")
    gt_nocs = torch.stack([xx, yy, 0.5 * torch.ones_like(xx)], -1)[None].repeat(2, 1, 1, 1)
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=3e-3)
    losses = []
    for _ in range(30):
        m, n = net(images, [1, 1])
        loss, parts = network_loss(m, n, gt_mask, gt_nocs)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0], losses[::5]
    mask, nocs = predict_crops(net, (images.permute(0, 2, 3, 1).numpy() * 255).astype(np.uint8), [1, 1])
    assert mask.shape == (2, 32, 32) and nocs.shape == (2, 32, 32, 3)
