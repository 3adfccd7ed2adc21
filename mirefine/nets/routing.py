"""Several networks, each trained for its own group of objects, used as one network for all of them.

A network trained for 3 objects detects and ranks them better than one trained for all 8 on the
same crops (docs/networks.md, "How much data pays"), so one checkpoint may hold a network per
group of objects. A routed checkpoint (:func:`mirefine.nets.checkpoint.save_routed`, ``mirefine
route``) is one file holding each member's ``model.pt`` content; :func:`~mirefine.nets.checkpoint.load_network` reads it
as a :func:`build_router` module that answers ``forward(images, obj_ids)`` like a single network by
sending every crop to the member that serves its object. Detection, cropping, decoding, the
multi-view detection and ensembles therefore take it unchanged, and every object's predictions
are its own member's (bit for bit when a batch holds one group's crops, as in prediction). Each object is served by exactly one member. It is for inference;
fine-tuning starts from the member that serves the crops' objects (:func:`member_for`).
"""

from __future__ import annotations

from mirefine.core.errors import InputError


def check_routes(configs, names) -> dict[int, int]:
    """``{obj_id: member index}`` of member configs; raises when two serve one object or bins differ."""
    routes, owner = {}, {}
    for i, (cfg, name) in enumerate(zip(configs, names)):
        if cfg.bins != configs[0].bins:
            raise InputError(f"{name} has {cfg.bins} NOCS bins, {names[0]} {configs[0].bins}: the networks of a "
                             "routed checkpoint must agree on the bins")
        for o in cfg.obj_ids:
            if int(o) in routes:
                raise InputError(f"{name} and {owner[int(o)]} both serve obj_id {int(o)}: each object of a routed "
                                 "checkpoint must be served by exactly one network")
            routes[int(o)], owner[int(o)] = i, name
    return routes


def build_router(nets, names=None):
    """One ``torch.nn.Module`` serving the union of ``nets``' objects (networks of
    :func:`build_network` in eval mode, one object per network at most, the same bins); ``names``
    label the members in error messages."""
    import dataclasses

    import torch
    import torch.nn as nn

    nets = list(nets)
    names = [f"network {i}" for i in range(len(nets))] if names is None else [str(n) for n in names]
    if len(nets) < 2:
        raise InputError(f"a routed checkpoint needs at least 2 networks, got {len(nets)}")
    routes = check_routes([n.config for n in nets], names)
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

        def member_for(self, obj_ids):
            return member_for(self, obj_ids)

    return RoutedNetwork().eval()


def member_for(router, obj_ids):
    """The member network of ``router`` that serves every one of ``obj_ids`` (for fine-tuning)."""
    wanted = sorted({int(o) for o in obj_ids})
    owners = {router.routes[o] for o in wanted if o in router.routes}
    if len(owners) == 1 and all(o in router.routes for o in wanted):
        return router.members[owners.pop()]
    groups = "; ".join(f"{n}: {list(m.config.obj_ids)}" for n, m in zip(router.member_names, router.members))
    raise InputError(f"no single network of this routed checkpoint serves objects {wanted} (its groups: {groups}); "
                     "fine-tune from one network's model.pt, or train on one group's objects")
