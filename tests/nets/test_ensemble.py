"""mirefine.nets.ensemble: probabilities averaged exactly, a drop-in for one network, checkpoints that
cannot be combined refused with both named, inference only."""

import numpy as np
import pytest
import torch

from mirefine.core.errors import InputError
from mirefine.nets.checkpoint import load_network
from mirefine.nets.dpod import decode_bins
from mirefine.nets.inference import run_network
from tests.helpers import save_tiny_net as save_net


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    root = tmp_path_factory.mktemp("ens")
    return [save_net(root / f"n{s}.pt", s) for s in range(3)]


def test_ensemble_averages_the_members_probabilities(ckpts):
    ens = load_network(ckpts, obj_id=5)
    members = [load_network(c) for c in ckpts]
    x = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        m, n = ens(x, [1, 5])
        outs = [net(x, [1, 5]) for net in members]
    want_mask = torch.stack([torch.sigmoid(a) for a, _ in outs]).mean(0)
    want_bins = torch.stack([torch.softmax(b, dim=2) for _, b in outs]).mean(0)
    assert m.shape == outs[0][0].shape and n.shape == outs[0][1].shape
    assert torch.allclose(torch.sigmoid(m), want_mask, atol=1e-6)
    assert torch.allclose(torch.softmax(n, dim=2), want_bins, atol=1e-6)
    # the members really differ, so the check above is not one network's output compared with itself
    assert float((torch.softmax(outs[0][1], 2) - torch.softmax(outs[1][1], 2)).abs().max()) > 0.1
    assert not ens.training and ens.config.obj_ids == (1, 5)


def test_an_ensemble_of_one_network_twice_predicts_as_that_network(ckpts):
    one = load_network(ckpts[0])
    twice = load_network([ckpts[0], ckpts[0]])
    image = (np.random.default_rng(1).uniform(0, 255, (32, 32, 3))).astype(np.uint8)
    p1, n1 = run_network(one, image, 1)
    p2, n2 = run_network(twice, image, 1)
    np.testing.assert_allclose(p2, p1, atol=1e-6)
    np.testing.assert_allclose(n2, n1, atol=1e-5)
    assert not hasattr(load_network([ckpts[0]]), "members")     # a list of one is that network, no wrapper
    assert len(twice.members) == 2


def test_decoding_the_averaged_bins_lies_between_two_confident_members():
    bins = 16
    a = torch.full((1, 1, bins, 1, 1), -20.0)
    b = a.clone()
    a[0, 0, 4] = b[0, 0, 6] = 20.0
    mean = torch.log((torch.softmax(a, 2) + torch.softmax(b, 2)) / 2)
    v = float(decode_bins(mean))
    assert float(decode_bins(a)) < v < float(decode_bins(b))


def test_checkpoints_that_cannot_be_combined_are_refused_with_both_named(ckpts, tmp_path):
    other_objects = save_net(tmp_path / "objs.pt", 0, obj_ids=(1, 6))
    with pytest.raises(InputError, match=r"objs\.pt serves objects \[1, 6\] with 8 bins, .*n0\.pt objects \[1, 5\] "
                                         r"with 8 bins: an ensemble's networks must agree on both"):
        load_network([ckpts[0], other_objects])
    other_bins = save_net(tmp_path / "bins.pt", 0, bins=4)
    with pytest.raises(InputError, match=r"bins\.pt serves objects \[1, 5\] with 4 bins"):
        load_network([ckpts[0], other_bins])
    with pytest.raises(InputError, match=r"n1\.pt: this checkpoint serves objects \[1, 5\], not obj_id 9"):
        load_network(ckpts[1:], obj_id=9)
    with pytest.raises(InputError, match="checkpoint not found: .*missing.pt"):
        load_network([ckpts[0], tmp_path / "missing.pt"])
    with pytest.raises(InputError, match="the list of checkpoints is empty"):
        load_network([])


def test_an_ensemble_is_for_inference_only(ckpts):
    ens = load_network(ckpts[:2])
    with pytest.raises(InputError, match=r"inference only; fine-tune one of its checkpoints \(.*n0\.pt, .*n1\.pt\)"):
        ens.train()
    assert ens.eval() is ens and not ens.training
