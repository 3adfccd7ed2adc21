"""The front/back set: held-out synthetic crops of the objects the real photographs turn over, each
seen as rendered and under seeded changes of the object's own look, scored for flips.

    python -m benchmarks.front_back --checkpoint checkpoints/lmo_groups.pt
        [--val data/groups/val/obj5 data/groups/val/obj8] [--limit 50] [--out ...]

On the real frames' ground-truth crops the bundled network turns the can and the driller over about
their vertical axis in a third of the crops, on held-out synthetic crops in 4-10%
(``domain_gap_flips.json``): the shapes allow it rarely, the real objects' look makes it happen.
This set isolates that failure on synthetic crops: each crop of ``--val`` (``mirefine synth``
folders made at another seed than the training crops) is scored as rendered and under the object
looks of :data:`LOOKS`, changes of the target's pixels only (:func:`mirefine.nets.augment.augment_object`,
a fixed seed per crop and look): its colour (hue, saturation, per-channel gain), its surface
(smoothed, with specular spots) and patches of other paint. Per object and look: the flips (PnP
rotation more than 120 degrees from the truth's and its symmetric twins', and the model axes they
turn about), the PnP success and the median NOCS error (:func:`mirefine.eval.domain_gap.score_crop`).
The looks are of the same families as the training's object-look augmentation (``mirefine train
--object-hue ...``), at their ranges' ends, so a network trained with it is expected to do better
here: the set says how much a network's flips depend on the object's look, and the real frames
(``benchmarks.domain_gap``) say whether the real look is among these.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, REPO, RESULTS, write_json
from mirefine.core.environment import environment

#: The object looks: TrainConfig's object-look fields (no other augmentation) per look.
LOOKS = {
    "as rendered": {},
    "colour": {"object_hue": 30.0, "object_saturation": 1.0, "object_gain": 0.3},
    "surface": {"object_blur_prob": 1.0, "object_highlights": 3},
    "paint": {"object_patches": 3},
    "all": {"object_hue": 30.0, "object_saturation": 1.0, "object_gain": 0.3, "object_blur_prob": 1.0,
            "object_highlights": 3, "object_patches": 3},
}


def looked(rgb: np.ndarray, mask: np.ndarray, look: dict, seed: int) -> np.ndarray:
    """``rgb (S, S, 3) uint8`` with the object's pixels (``mask``) changed as ``look`` says. The
    augmentation draws how many spots and patches a crop gets, none included; a draw that leaves
    the object as it was is made again with the next seeds (up to 10), so every look changes it."""
    import torch

    from mirefine.nets.augment import augment_object
    from mirefine.nets.train import TrainConfig

    if not look:
        return rgb
    x = torch.as_tensor(rgb).permute(2, 0, 1)[None].float() / 255.0
    for k in range(10):
        out = augment_object(x, torch.as_tensor(mask)[None], TrainConfig(**look), torch.Generator().manual_seed(seed + k))
        out = (out[0].permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)
        if not np.array_equal(out, rgb):
            break
    return out


def score_folder(net, models, folder: Path, limit: int, cfg) -> tuple[int, dict]:
    """``(obj_id, {look: summary})`` over the first ``limit`` crops of one synth folder with a
    visible target (:func:`mirefine.eval.domain_gap.synth_crops`)."""
    from mirefine.eval.domain_gap import score_crop, summarize, synth_crops
    from mirefine.nets.inference import run_network

    obj_id, crops = synth_crops(models, folder, limit, flag="--val")
    rows = {name: [] for name in LOOKS}
    for n, (model, info, rgb, K, mask, nocs, pose) in enumerate(crops):
        for k, (name, look) in enumerate(LOOKS.items()):
            seen = looked(rgb, mask, look, seed=1000 * n + 100 * k)
            rows[name].append(score_crop(model, info, run_network(net, seen, obj_id, cfg.input_noise), K, mask, nocs,
                                         pose, cfg))
    return obj_id, {name: summarize(r) for name, r in rows.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the bundled checkpoint")
    ap.add_argument("--lmo", type=Path, default=None, help="the LM-O folder (its models); default ../shared/data/lmo")
    ap.add_argument("--val", type=Path, nargs="+",
                    default=[REPO / "data" / "groups" / "val" / "obj5", REPO / "data" / "groups" / "val" / "obj8"],
                    help="held-out synth folders, one per object (default: the can's and the driller's)")
    ap.add_argument("--limit", type=int, default=50, help="crops per object")
    ap.add_argument("--out", type=Path, default=RESULTS / "front_back.json")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from benchmarks.common import default_lmo
    from mirefine.data.bop import BopModels
    from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT, checkpoint_label, load_network
    from mirefine.nets.inference import PredictConfig

    checkpoint = args.checkpoint or BUNDLED_CHECKPOINT
    models = BopModels((args.lmo or default_lmo()) / "models")
    net = load_network(checkpoint)
    cfg = PredictConfig()
    t0 = time.perf_counter()
    table = dict(score_folder(net, models, folder, args.limit, cfg) for folder in args.val)
    print(f"\nfront/back set: {checkpoint_label(checkpoint)}, flip % / PnP % / NOCS mm per object look")
    print(f"{'object':<12}{'crops':>6}" + "".join(f"{name:>22}" for name in LOOKS))
    for o, per in table.items():
        cells = "".join(f"{'%.1f / %.1f / %.1f' % (s['flip'], s['PnP'], s['nocs_err_mm'] or float('nan')):>22}"
                        for s in per.values())
        print(f"{NAMES.get(o, o):<12}{next(iter(per.values()))['crops']:>6}{cells}")
    mean = {name: {k: float(np.mean([per[name][k] for per in table.values()])) for k in ("flip", "PnP")}
            for name in LOOKS}
    print(f"{'mean':<12}{'':>6}" + "".join(f"{'%.1f / %.1f' % (m['flip'], m['PnP']):>22}" for m in mean.values()))
    write_json(args.out, {"benchmark": "front_back", "checkpoint": checkpoint_label(checkpoint),
                          "val": [str(v) for v in args.val], "limit": args.limit, "looks": LOOKS,
                          "objects": {str(o): per for o, per in table.items()}, "mean": mean,
                          "seconds": time.perf_counter() - t0, "environment": environment()})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
