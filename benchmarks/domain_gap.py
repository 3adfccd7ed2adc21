"""The network on ground-truth crops: real LM-O frames beside held-out synthetic crops.

    python benchmarks/domain_gap.py --checkpoint checkpoints/lmo.pt --synth-val data/synth_val/obj*

Detection is taken out of the picture: every real instance is cropped around its ground-truth
visible mask (rendered from the labels, the crop framed as ``mirefine predict`` frames a detected
box), and every synthetic crop is used as rendered. Per object and per domain it reports the
network's mask IoU, its median NOCS error (mm, on the pixels both masks share; for a symmetric
object against the nearest symmetric twin of the target) and the ADD(-S)
success of PnP on the crop (``--crop-variants``, test-time crop variants, apply to the real crops,
which are cut from whole images; the synthetic crops are used as stored). The gap between the two columns is the sim-to-real gap; the
synthetic column alone says how well the network has learned its training distribution.
Held-out synthetic crops must not be in the training data (``mirefine synth --seed 1`` beside
training crops made with seed 0 gives other images).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from benchmarks.common import (  # noqa: E402
    NAMES,
    add_lmo_arguments,
    add_predict_arguments,
    checkpoint_label,
    environment,
    predict_config_from,
    write_json,
)


def nocs_twins(info) -> np.ndarray:
    """``(S, 4, 4)`` inverses of the object's symmetry transforms, identity first: a network may
    predict, at a pixel showing model point x, any ``S^-1 x`` (see :mod:`mirefine.nets.symmetry`)."""
    from mirefine.models.symmetry import symmetry_transformations

    return np.linalg.inv(symmetry_transformations(info.symmetries_discrete, info.symmetries_continuous, info.diameter))


def score_crop(model, info, predicted, K, gt_mask, gt_nocs, gt_pose, cfg):
    """``(mask IoU, median NOCS error mm or None, PnP success bool)`` of the network's
    ``predicted`` ``(mask probability, NOCS)`` on one crop; ``info``: the object's models_info
    entry. For a symmetric object the NOCS error is against the nearest of the target's symmetric
    twins (the crop's median, minimised over the twins)."""
    from mirefine.eval.metrics import linemod_correct
    from mirefine.init.pnp import pnp_from_nocs

    prob, nocs = predicted
    mask = prob > cfg.mask_threshold
    union = (mask | gt_mask).sum()
    iou = float((mask & gt_mask).sum() / union) if union else 0.0
    both = mask & gt_mask
    err = None
    if both.any():
        pred, truth = model.from_nocs(nocs[both]), model.from_nocs(gt_nocs[both])
        err = min(float(np.median(np.linalg.norm(pred - (truth @ S[:3, :3].T + S[:3, 3]), axis=1))) for S in nocs_twins(info))
    res = pnp_from_nocs(np.clip(nocs, 0.0, 1.0), mask, model, K)
    ok = bool(res.ok and linemod_correct(res.pose[:3, :3], res.pose[:3, 3], gt_pose[:3, :3], gt_pose[:3, 3],
                                         model.vertices, model.diameter, info.is_symmetric))
    return iou, err, ok


def summarize(rows: list) -> dict:
    errs = [e for _, e, _ in rows if e is not None]
    return {"crops": len(rows), "mask_iou": float(np.mean([r[0] for r in rows])) if rows else None,
            "nocs_err_mm": float(np.median(errs)) if errs else None,
            "PnP": 100.0 * float(np.mean([r[2] for r in rows])) if rows else None}


def real_rows(net, models, scene, obj_id: int, gt_dir: Path, min_visible_px: int, cfg) -> list:
    from mirefine.core.crop import crop_around_mask
    from mirefine.nets.inference import predict_crop

    model, info = models.load(obj_id), models.info[obj_id]
    rows = []
    for im_id, g in sorted(scene.gt_of(obj_id).items()):
        truth = np.load(gt_dir / f"{im_id:06d}_{obj_id:06d}.npz")
        if truth["mask"].sum() < min_visible_px:
            continue
        crop = crop_around_mask(truth["mask"], size=cfg.crop_size, margin=cfg.crop_margin)
        rgb = scene.load_rgb(im_id)
        rows.append(score_crop(model, info, predict_crop(net, rgb, crop, obj_id, cfg),
                               crop.intrinsics(scene.cameras[im_id].intrinsics), crop.sample(truth["mask"]),
                               crop.sample(truth["nocs"]), g.model_to_camera, cfg))
    return rows


def synth_rows(net, models, folder: Path, limit: int, cfg) -> tuple[int, list]:
    from mirefine.core.errors import InputError
    from mirefine.core.geometry import Intrinsics
    from mirefine.data.shards import NOCS_SCALE, load_shard
    from mirefine.nets.inference import run_network

    shards = sorted(Path(folder).glob("shard_*.npz"))
    if not shards:
        raise InputError(f"--synth-val {folder}: no shard_*.npz files (make them with `mirefine synth`)")
    rows, obj_id, loaded = [], None, {}
    for path in shards:
        sh = load_shard(path)
        ids = np.unique(sh["obj_id"])
        if len(ids) != 1:
            raise InputError(f"--synth-val {path}: holds crops of objects {ids.tolist()}; expected one object per folder")
        obj_id = int(ids[0])
        if obj_id not in loaded:
            loaded[obj_id] = models.load(obj_id)
        model, info = loaded[obj_id], models.info[obj_id]
        for i in range(len(sh["rgb"])):
            if len(rows) >= limit:
                return obj_id, rows
            K = sh["K"][i]
            size = sh["rgb"].shape[1]
            nocs = sh["nocs"][i].astype(np.float32) / (NOCS_SCALE if sh["nocs"].dtype != np.float32 else 1.0)
            rows.append(score_crop(model, info, run_network(net, sh["rgb"][i], obj_id, cfg.input_noise),
                                   Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], size, size),
                                   sh["mask"][i].astype(bool), nocs, sh["pose"][i], cfg))
    return obj_id, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_arguments(ap)
    ap.add_argument("--synth-val", type=Path, nargs="*", default=[], help="held-out synth folders (one per object)")
    ap.add_argument("--synth-limit", type=int, default=50, help="synthetic crops per object")
    ap.add_argument("--min-visible-px", type=int, default=400, help="real instances with fewer visible pixels are skipped")
    add_predict_arguments(ap)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "domain_gap.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.nets.checkpoint import load_network
    from mirefine.synth.render_gt import render_scene_gt

    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    net = load_network(args.checkpoint)
    cfg = predict_config_from(args)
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
    cols = [("mask_iou", "IoU", "{:.2f}"), ("nocs_err_mm", "NOCS mm", "{:.1f}"), ("PnP", "PnP %", "{:.1f}")]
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
