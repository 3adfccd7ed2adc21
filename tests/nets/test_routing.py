"""mirefine.nets.routing: every crop answered by exactly its own group's network, a drop-in for one
network (prediction, ensembles, fine-tuning from a member), checkpoints that cannot be routed refused
with both named."""

import numpy as np
import pytest
import torch

from mirefine.core.errors import InputError
from mirefine.nets.checkpoint import load_network, read_checkpoint_states, save_routed
from mirefine.nets.inference import run_network
from mirefine.nets.routing import member_for
from tests.helpers import save_tiny_net as save_net


@pytest.fixture(scope="module")
def groups(tmp_path_factory):
    root = tmp_path_factory.mktemp("route")
    a = save_net(root / "a.pt", 0, (1, 5))
    b = save_net(root / "b.pt", 1, (6,))
    return a, b, save_routed([a, b], root / "routed.pt")


def test_each_crop_is_answered_by_its_own_groups_network(groups):
    a, b, routed = groups
    net = load_network(routed, obj_id=6)
    assert net.config.obj_ids == (1, 5, 6) and net.routes == {1: 0, 5: 0, 6: 1} and not net.training
    x = torch.rand(4, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    ids = [6, 1, 6, 5]                         # mixed groups, out of order
    with torch.no_grad():
        m, n = net(x, ids)
        ma, na = load_network(a)(x[[1, 3]], [1, 5])
        mb, nb = load_network(b)(x[[0, 2]], [6, 6])
    assert m.shape == (4, 32, 32) and n.shape == (4, 3, 8, 32, 32)
    torch.testing.assert_close(m[[1, 3]], ma, rtol=0, atol=0)
    torch.testing.assert_close(n[[0, 2]], nb, rtol=0, atol=0)
    torch.testing.assert_close(m[[0, 2]], mb, rtol=0, atol=0)
    torch.testing.assert_close(n[[1, 3]], na, rtol=0, atol=0)
    # the two members really differ, so the check is not one network compared with itself
    with torch.no_grad():
        other = load_network(a)(x[[0]], [1])[1]
    assert float((torch.softmax(other, 2) - torch.softmax(n[[0]], 2)).abs().max()) > 0.1


def test_predictions_through_the_router_are_the_members_and_ensembles_take_it(groups):
    a, b, routed = groups
    image = np.random.default_rng(1).uniform(0, 255, (32, 32, 3)).astype(np.uint8)
    for member, obj in ((a, 5), (b, 6)):
        p1, n1 = run_network(load_network(member), image, obj)
        p2, n2 = run_network(load_network(routed), image, obj)
        np.testing.assert_array_equal(p2, p1)
        np.testing.assert_array_equal(n2, n1)
    twice = load_network([routed, routed])               # an ensemble of routers is one router's answer
    p3, n3 = run_network(twice, image, 6)
    np.testing.assert_allclose(p3, run_network(load_network(b), image, 6)[0], atol=1e-6)
    np.testing.assert_allclose(n3, run_network(load_network(b), image, 6)[1], atol=1e-5)


def test_routed_checkpoints_nest_and_record_their_sources(groups, tmp_path):
    a, b, routed = groups
    c = save_net(tmp_path / "c.pt", 2, (9, 10))
    nested = load_network(save_routed([routed, c], tmp_path / "nested.pt"))
    assert nested.routes == {1: 0, 5: 0, 6: 1, 9: 2, 10: 2}
    states, is_routed = read_checkpoint_states(tmp_path / "nested.pt")
    assert is_routed and len(states) == 3 and states[2]["source"] == str(c)
    assert read_checkpoint_states(a)[1] is False


def test_fine_tuning_starts_from_the_member_of_the_crops_objects(groups):
    _, b, routed = groups
    net = load_network(routed)
    assert member_for(net, [6]) is net.members[1]
    assert member_for(net, [5, 1]) is net.members[0]
    with pytest.raises(InputError, match=r"no single network of this routed checkpoint serves objects \[5, 6\] "
                                         r"\(its groups: .*a\.pt.*: \[1, 5\]; .*b\.pt.*: \[6\]\)"):
        member_for(net, [6, 5])
    with pytest.raises(InputError, match="routed checkpoint is for inference only"):
        net.train()


def test_a_network_built_for_more_objects_answers_only_the_ones_named(groups, tmp_path):
    """A fine-tuned copy of an 8-object network keeps all 8 embeddings: the routed checkpoint names
    the objects each member answers for, and the others go to the other members."""
    a, b, _ = groups
    wide = save_net(tmp_path / "wide.pt", 4, (1, 5, 6, 9))
    with pytest.raises(InputError, match=r"wide\.pt and .*a\.pt both serve obj_id 1"):
        save_routed([a, wide], tmp_path / "x.pt")
    routed = save_routed([a, wide], tmp_path / "named.pt", serves=[[1], [5, 6, 9]])
    net = load_network(routed)
    assert net.routes == {1: 0, 5: 1, 6: 1, 9: 1} and net.served_by(1) == [5, 6, 9]
    assert read_checkpoint_states(routed)[0][1]["serves"] == [5, 6, 9]
    x = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        m, _ = net(x, [5, 1])
        torch.testing.assert_close(m[0], load_network(wide)(x[:1], [5])[0][0], rtol=0, atol=0)
        torch.testing.assert_close(m[1], load_network(a)(x[1:], [1])[0][0], rtol=0, atol=0)
    with pytest.raises(InputError, match=r"a\.pt serves objects \[1, 5\]; it cannot answer obj_id 9"):
        save_routed([a, wide], tmp_path / "x.pt", serves=[[1, 9], [5, 6]])
    with pytest.raises(InputError, match=r"named\.pt is a routed checkpoint: its networks keep their own objects"):
        save_routed([routed, b], tmp_path / "x.pt", serves=[[1], None])
    with pytest.raises(InputError, match=r"2 checkpoints but 1 object lists"):
        save_routed([a, wide], tmp_path / "x.pt", serves=[[1]])
    assert not (tmp_path / "x.pt").exists()
    # a nested routed checkpoint keeps each member's objects
    nested = load_network(save_routed([routed, save_net(tmp_path / "t.pt", 5, (12,))], tmp_path / "nest.pt"))
    assert nested.routes == {1: 0, 5: 1, 6: 1, 9: 1, 12: 2}


def test_checkpoints_that_cannot_be_routed_are_refused_with_both_named(groups, tmp_path):
    a, b, _ = groups
    overlap = save_net(tmp_path / "overlap.pt", 3, (5, 9))
    with pytest.raises(InputError, match=r"overlap\.pt and .*a\.pt both serve obj_id 5: each object of a routed "
                                         "checkpoint must be served by exactly one network"):
        save_routed([a, overlap], tmp_path / "x.pt")
    bins = save_net(tmp_path / "bins.pt", 3, (9,), bins=4)
    with pytest.raises(InputError, match=r"bins\.pt has 4 NOCS bins, .*a\.pt 8: the networks of a routed checkpoint "
                                         "must agree on the bins"):
        save_routed([a, bins], tmp_path / "x.pt")
    with pytest.raises(InputError, match="a routed checkpoint needs at least 2 networks, got 1"):
        save_routed([a], tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()
    with pytest.raises(InputError, match=r"routed\.pt: this checkpoint serves objects \[1, 5, 6\], not obj_id 9"):
        load_network(groups[2], obj_id=9)
    with pytest.raises(InputError, match=r"serves objects \[1, 5, 6\], not obj_id 12"):
        load_network(groups[2])(torch.zeros(1, 3, 32, 32), [12])
    broken = tmp_path / "broken.pt"
    torch.save({"routed_members": "nope"}, broken)
    with pytest.raises(InputError, match=r"broken\.pt: a routed checkpoint's 'routed_members' must be a list"):
        load_network(broken)


def test_layers_the_members_share_are_stored_once(tmp_path):
    """Two members alike but for their head (as networks fine-tuned from one with frozen layers):
    the routed file is far smaller than the two files together, and each member loads with exactly
    its own weights."""
    a = save_net(tmp_path / "a.pt", 0, (1, 5))
    state = torch.load(a, map_location="cpu", weights_only=False)
    state["model"] = {k: (v + 1.0 if k.startswith("head.") else v.clone()) for k, v in state["model"].items()}
    b = tmp_path / "b.pt"
    torch.save(state, b)
    routed = save_routed([a, b], tmp_path / "routed.pt", serves=[[1], [5]])
    assert routed.stat().st_size < 0.75 * (a.stat().st_size + b.stat().st_size)
    held, _ = read_checkpoint_states(routed)
    for member, path in zip(held, (a, b)):
        own = torch.load(path, map_location="cpu", weights_only=False)["model"]
        assert member["model"].keys() == own.keys()
        assert all(torch.equal(member["model"][k], own[k]) for k in own)
    assert not torch.equal(held[0]["model"]["head.weight"], held[1]["model"]["head.weight"])
