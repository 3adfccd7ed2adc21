"""Several networks, each trained for its own group of objects, used as one network for all of them.

A network trained for 3 objects detects and ranks them better than one trained for all 8 on the
same crops (docs/networks.md, "Networks for groups of objects"), so one checkpoint may hold a
network per group of objects. A routed checkpoint (:func:`mirefine.nets.checkpoint.save_routed`,
``mirefine route``) is one file holding each member's ``model.pt`` content;
:func:`~mirefine.nets.checkpoint.load_network` reads it as a :func:`build_router` module that
answers ``forward(images, obj_ids)`` like a single network by sending every crop to the member
that answers for its object. Each object is answered by exactly one member. A member may have
been built for more objects than it answers: a network fine-tuned from the 8-object ``lmo.pt`` on
3 objects' crops keeps all 8 embeddings, and the routed checkpoint names the 3 it answers.

Detection, cropping, decoding, the multi-view detection and ensembles take it unchanged, and every
object's predictions are its own member's (bit for bit when a batch holds one group's crops, as in
prediction). It is for inference; fine-tuning starts from the member that answers for the crops'
objects (:func:`member_for`).
"""

from __future__ import annotations

from mirefine.core.errors import InputError


def check_routes(configs, names, serves=None) -> dict[int, int]:
    """``{obj_id: member index}``: member ``i`` (network settings ``configs[i]``) answers the objects
    ``serves[i]`` (None or a None entry: every object it serves). Raises when a member is given an
    object it was not built for, two members answer one object, or their bins differ."""
    serves = [None] * len(configs) if serves is None else list(serves)
    if len(serves) != len(configs):
        raise InputError(f"{len(configs)} networks but {len(serves)} object lists: give one list per network")
    routes, owner = {}, {}
    for i, (cfg, name, objs) in enumerate(zip(configs, names, serves)):
        if cfg.bins != configs[0].bins:
            raise InputError(f"{name} has {cfg.bins} NOCS bins, {names[0]} {configs[0].bins}: the networks of a "
                             "routed checkpoint must agree on the bins")
        objs = [int(o) for o in (cfg.obj_ids if objs is None else objs)]
        if not objs:
            raise InputError(f"{name}: its list of objects to serve is empty")
        foreign = sorted(set(objs) - {int(o) for o in cfg.obj_ids})
        if foreign:
            raise InputError(f"{name} serves objects {list(cfg.obj_ids)}; it cannot answer obj_id {foreign[0]}")
        for o in objs:
            if o in routes:
                raise InputError(f"{name} and {owner[o]} both serve obj_id {o}: each object of a routed "
                                 "checkpoint must be served by exactly one network (name each network's objects)")
            routes[o], owner[o] = i, name
    return routes


def build_router(nets, names=None, serves=None):
    """One ``torch.nn.Module`` answering for the objects ``serves[i]`` with ``nets[i]`` (networks of
    :func:`build_network` in eval mode with the same bins; ``serves`` None: each network for all
    its objects; no object answered by two); ``names`` label the members in error messages."""
    import dataclasses

    import torch
    import torch.nn as nn

    nets = list(nets)
    names = [f"network {i}" for i in range(len(nets))] if names is None else [str(n) for n in names]
    if len(nets) < 2:
        raise InputError(f"a routed checkpoint needs at least 2 networks, got {len(nets)}")
    routes = check_routes([n.config for n in nets], names, serves)
    config = dataclasses.replace(nets[0].config, obj_ids=tuple(routes))

    class RoutedNetwork(nn.Module):
        def __init__(self):
            super().__init__()
            self.members = nn.ModuleList(nets)
            self.config = config
            self.routes = dict(routes)
            self.member_names = names

        def train(self, mode: bool = True):
            if mode:
                raise InputError("a routed checkpoint is for inference only; fine-tune the network of one group "
                                 "(member_for) instead")
            return super().train(False)

        def forward(self, images, obj_ids):
            ids = [int(o) for o in obj_ids]
            unknown = sorted({o for o in ids if o not in self.routes})
            if unknown:
                raise InputError(f"this routed network serves objects {sorted(self.routes)}, not obj_id {unknown[0]}")
            if len(ids) != images.shape[0]:
                raise InputError(f"{images.shape[0]} crops but {len(ids)} obj_ids")
            used = sorted({self.routes[o] for o in ids})
            if len(used) == 1:                        # one group (the usual case): its network, as it is
                return self.members[used[0]](images, ids)
            mask, nocs = None, None
            for m in used:
                rows = [i for i, o in enumerate(ids) if self.routes[o] == m]
                part_mask, part_nocs = self.members[m](images[rows], [ids[i] for i in rows])
                if mask is None:
                    mask = part_mask.new_empty((len(ids), *part_mask.shape[1:]))
                    nocs = part_nocs.new_empty((len(ids), *part_nocs.shape[1:]))
                index = torch.tensor(rows, dtype=torch.long, device=part_mask.device)
                mask[index], nocs[index] = part_mask, part_nocs
            return mask, nocs

        def served_by(self, member: int) -> list[int]:
            """The objects member ``member`` answers."""
            return [o for o, m in self.routes.items() if m == member]

    return RoutedNetwork().eval()


def is_routed(net) -> bool:
    """Whether ``net`` is a :func:`build_router` module (a routed checkpoint, loaded)."""
    return hasattr(net, "routes") and hasattr(net, "members")


def member_for(router, obj_ids):
    """The member network of ``router`` that answers every one of ``obj_ids`` (for fine-tuning)."""
    wanted = sorted({int(o) for o in obj_ids})
    owners = {router.routes[o] for o in wanted if o in router.routes}
    if len(owners) == 1 and all(o in router.routes for o in wanted):
        return router.members[owners.pop()]
    groups = "; ".join(f"{n}: {router.served_by(i)}" for i, n in enumerate(router.member_names))
    raise InputError(f"no single network of this routed checkpoint serves objects {wanted} (its groups: {groups}); "
                     "fine-tune from one network's model.pt, or train on one group's objects")
