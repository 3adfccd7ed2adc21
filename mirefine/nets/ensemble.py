"""Several trained networks used as one: their mask and NOCS-bin probabilities averaged per pixel.

Two fine-tunings of one network on different synthetic data make different mistakes on real
images (the same mean success, different objects won and lost). An ensemble averages their probabilities before the NOCS bins are decoded, as the
test-time crop variants average one network's views of a crop. It answers ``forward(images,
obj_ids)`` with logits like a single network, ``logit(mean sigmoid)`` for the mask and
``log(mean softmax)`` for the bins, so detection, cropping, decoding and the multi-view
detection take it unchanged. It is for inference: it cannot be trained or fine-tuned.
"""

from __future__ import annotations

from mirefine.core.errors import InputError


def build_ensemble(nets, names=None):
    """One ``torch.nn.Module`` averaging ``nets`` (each a network of :func:`build_network` in eval
    mode, all for the same objects and bin count); ``names`` label them in error messages."""
    import torch
    import torch.nn as nn

    nets = list(nets)
    names = [f"network {i}" for i in range(len(nets))] if names is None else [str(n) for n in names]
    if len(nets) < 2:
        raise InputError(f"an ensemble needs at least 2 networks, got {len(nets)}")
    first = nets[0].config
    for name, net in zip(names[1:], nets[1:]):
        if tuple(net.config.obj_ids) != tuple(first.obj_ids) or net.config.bins != first.bins:
            raise InputError(f"{name} serves objects {list(net.config.obj_ids)} with {net.config.bins} bins, "
                             f"{names[0]} objects {list(first.obj_ids)} with {first.bins} bins: an ensemble's "
                             "networks must agree on both")

    class NetworkEnsemble(nn.Module):
        def __init__(self):
            super().__init__()
            self.members = nn.ModuleList(nets)
            self.config = first
            self.member_names = names

        def train(self, mode: bool = True):
            if mode:
                raise InputError("a network ensemble is for inference only; fine-tune one of its checkpoints "
                                 f"({', '.join(self.member_names)}) instead")
            return super().train(False)

        def forward(self, images, obj_ids):
            mask_p, bins_p = None, None
            for net in self.members:
                m, n = net(images, obj_ids)
                mp, bp = torch.sigmoid(m), torch.softmax(n, dim=2)
                mask_p = mp if mask_p is None else mask_p + mp
                bins_p = bp if bins_p is None else bins_p + bp
            k = len(self.members)
            mask_p = (mask_p / k).clamp(1e-7, 1.0 - 1e-7)
            return torch.logit(mask_p), torch.log((bins_p / k).clamp(min=1e-12))

    return NetworkEnsemble().eval()
