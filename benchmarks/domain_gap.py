"""The network on ground-truth crops: real LM-O frames beside held-out synthetic crops.

    python -m benchmarks.domain_gap --checkpoint checkpoints/lmo.pt --synth-val data/synth_val/obj*

Detection is taken out of the picture: every real instance is cropped around its ground-truth
visible mask (rendered from the labels, the crop framed as ``mirefine predict`` frames a detected
box), and every synthetic crop is used as rendered. Per object and per domain it reports the
network's mask IoU, its median NOCS error (mm, on the pixels both masks share; for a symmetric
object against the nearest symmetric twin of the target), the ADD(-S) success of PnP on the crop,
and its flips: the PnP rotation more than 120 degrees from the truth's and its twins' (the
driller's front/back confusion is a half turn; per object the model axes they turn about are in
the JSON). ``--crop-variants`` (test-time crop variants) apply to the real crops, which are cut
from whole images; the synthetic crops are used as stored. The gap between the two columns is the
sim-to-real gap; the synthetic column alone says how well the network has learned its training
distribution.
Held-out synthetic crops must not be in the training data (``mirefine synth --seed 1`` beside
training crops made with seed 0 gives other images).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, add_lmo_arguments, write_json
from mirefine.core.environment import environment
from mirefine.eval.domain_gap import real_rows, summarize, synth_rows
from mirefine.nets.checkpoint import checkpoint_label


def main() -> None:
    from mirefine.cli.nets import add_predict_options

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_arguments(ap)
    ap.add_argument("--synth-val", type=Path, nargs="*", default=[], help="held-out synth folders (one per object)")
    ap.add_argument("--synth-limit", type=int, default=50, help="synthetic crops per object")
    ap.add_argument("--min-visible-px", type=int, default=400, help="real instances with fewer visible pixels are skipped")
    add_predict_options(ap)
    ap.add_argument("--out", type=Path, default=RESULTS / "domain_gap.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.nets.checkpoint import load_network
    from mirefine.synth.render_gt import render_scene_gt

    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    net = load_network(args.checkpoint)
    from mirefine.cli.predict_settings import predict_config

    cfg = predict_config(args)
    t0 = time.perf_counter()
    table = {o: {} for o in args.objects}
    for folder in args.synth_val:
        obj_id, rows = synth_rows(net, models, folder, args.synth_limit, cfg)
        if obj_id in table:
            table[obj_id]["synthetic"] = summarize(rows)
    with tempfile.TemporaryDirectory() as tmp:
        render_scene_gt(models, scene, tmp)
        for o in args.objects:
            table[o]["real"] = summarize(real_rows(net, models, scene, o, Path(tmp), args.min_visible_px, cfg))
    print(f"\nnetwork {checkpoint_label(args.checkpoint)} on ground-truth crops (real LM-O frames vs held-out synthetic crops)")
    cols = [("mask_iou", "IoU", "{:.2f}"), ("nocs_err_mm", "NOCS mm", "{:.1f}"), ("PnP", "PnP %", "{:.1f}"),
            ("flip", "flip %", "{:.1f}")]
    print(f"{'object':<13}" + "".join(f"{d + ' ' + h:>16}" for d in ("synth", "real") for _, h, _ in cols) + f"{'real n':>8}")
    fmt = lambda v, f: f"{'-':>16}" if v is None else f"{f.format(v):>16}"  # noqa: E731
    for o, r in table.items():
        line = f"{NAMES.get(o, o):<13}"
        for d in ("synthetic", "real"):
            for k, _, f in cols:
                line += fmt(r.get(d, {}).get(k), f)
        print(line + f"{r['real']['crops']:>8}")
    mean = {d: {k: float(np.mean([r[d][k] for r in table.values() if d in r and r[d][k] is not None]))
                for k, _, _ in cols if any(d in r and r[d][k] is not None for r in table.values())}
            for d in ("synthetic", "real")}
    line = f"{'mean':<13}"
    for d in ("synthetic", "real"):
        for k, _, f in cols:
            line += fmt(mean[d].get(k), f)
    print(line)
    doc = {"benchmark": "domain_gap", "checkpoint": checkpoint_label(args.checkpoint), "synth_val": [str(f) for f in args.synth_val],
           "objects": table, "mean": mean, "min_visible_px": args.min_visible_px,
           "mask_threshold": cfg.mask_threshold, "input_noise": cfg.input_noise,
           "crop_variants": [list(v) for v in cfg.crop_variants], "seconds": time.perf_counter() - t0,
           "environment": environment()}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
