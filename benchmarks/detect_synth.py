"""Whole-image detection on synthetic scenes made like LM-O's photographs: the validation set on
which detection settings are chosen (the real frames only report them).

    python -m benchmarks.detect_synth --checkpoint checkpoints/lmo_groups.pt [--objects ...]
        [--scenes 40] [--views 2] [--size 384] [--spp 16] [--scales 1 0.7 1,0.7] [--cache DIR]

Scenes: the training crops' scenes at stage 9's look (:data:`benchmarks.common.STAGE9_LOOK`: seven
other LM-O objects packed around the target, the LM distractors with the benchvise touching it,
photographed or marker-board tables), each layout seen by ``--views`` cameras under their own
lighting, seed 2008 (the training crops use 8, their held-out crops 1008). Unlike the training crops,
the target appears at the pixel size it has in LM-O's photographs: its diameter spans
``diameter * 572 / z`` pixels for a distance ``z`` of 850-1150 mm (LM-O's focal length and working
distances), in a ``--size`` square image; the camera aims up to one diameter off the target.

Per object and detection setting (``--scales``: the sets of ``PredictConfig.detect_scales``, the
detection width being the image's): **recall** (the winning box, as ``mirefine predict`` chooses it
with PnP verification, overlaps the target's whole projected box with IoU >= 0.5, as
:func:`mirefine.eval.detection.detection_recall` scores the real frames), **any** (one of the
verified candidates or the weak ones does), the mean IoU, and the seconds per image. Views where
fewer than 200 of the target's pixels are visible are left out.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, default_lmo, write_json
from mirefine.core.environment import environment

#: LM-O's focal length (px, 640 x 480 images) and its working distances (mm).
LMO_FOCAL = 572.0
LMO_DISTANCE = (850.0, 1150.0)


def scene_config(diameter: float, size: int, spp: int):
    """Stage 9's look (``STAGE9_LOOK``) with the target at LM-O's pixel size in a ``size`` image."""
    from mirefine.synth.config import SynthConfig

    lo, hi = LMO_DISTANCE
    fill = (diameter * LMO_FOCAL / hi / size, diameter * LMO_FOCAL / lo / size)
    return SynthConfig(size=size, spp=spp, clutter=7, distractors=2, smooth_shading=4, auto_exposure=(0.7, 1.0),
                       table_uv_scale=15.0, marker_board=0.5, clutter_spread=0.3, centre_piece=2,
                       distance=LMO_DISTANCE, elevation_deg=(20.0, 70.0), fill=fill, look_jitter=1.0)


def load_scenes(models, obj_id: int, args) -> list:
    """``args.scenes`` layouts of ``obj_id`` seen by ``args.views`` cameras, from ``args.cache`` or
    rendered and kept there: per view ``(rgb, K, model_to_camera, visible pixels)``."""
    from mirefine.core.io import atomic_path
    from mirefine.synth.multiview_scenes import multiview_scenes

    name = f"obj_{obj_id:06d}_{args.scenes}x{args.views}_{args.size}_spp{args.spp}.npz"
    path = None if args.cache is None else args.cache / name
    if path is not None and path.is_file():
        z = np.load(path)
        return list(zip(z["rgb"], z["K"], z["pose"], z["visible"]))
    cfg = scene_config(models.info_of(obj_id).diameter, args.size, args.spp)
    groups = multiview_scenes(models, obj_id, args.scenes, args.views, cfg, seed=2008, backgrounds=args.backgrounds,
                              distractor_models=args.distractors)
    views = [(g.rgb[v], g.intrinsics[v].matrix, g.model_to_camera(v), g.visible[v])
             for g in groups for v in range(len(g.rgb))]
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                fields = ("rgb", "K", "pose", "visible")
                np.savez_compressed(fh, **{k: np.stack([v[i] for v in views]) for i, k in enumerate(fields)})
    return views


def projected_box(model, K: np.ndarray, pose: np.ndarray) -> tuple:
    """The box ``(x0, y0, x1, y1)`` (pixel edges) of the model's projected vertices (BOP's ``bbox_obj``)."""
    p = (model.vertices @ pose[:3, :3].T + pose[:3, 3]) @ K.T
    uv = p[:, :2] / p[:, 2:3]
    return float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max())


def parse_scales(text: str) -> tuple:
    try:
        scales = tuple(float(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--scales: {text!r} is not a comma-separated list of numbers") from None
    if not scales or not all(0 < s <= 4 for s in scales):
        raise argparse.ArgumentTypeError(f"--scales: {text!r}: each scale must be in (0, 4]")
    return scales


def score_object(net, models, obj_id: int, views: list, scales: tuple) -> dict:
    from mirefine.core.crop import box_iou
    from mirefine.core.geometry import Intrinsics
    from mirefine.nets.detect import (
        detect_candidates,
        detection_heatmaps,
        weak_candidates,
    )
    from mirefine.nets.inference import PredictConfig
    from mirefine.nets.predict import predict_image

    model = models.load(obj_id)
    hits, anys, ious, n, t0 = 0, 0, [], 0, time.perf_counter()
    for rgb, K, pose, visible in views:
        if visible < 200:
            continue
        n += 1
        size = rgb.shape[1]
        cfg = PredictConfig(detect_width=size, detect_scales=scales)
        intr = Intrinsics.from_matrix(K, size, rgb.shape[0])
        prob = detection_heatmaps(net, rgb, obj_id, cfg)
        _, _, box = predict_image(net, rgb, obj_id, cfg, model=model, intrinsics=intr, prob=prob)
        truth = projected_box(model, K, pose)
        iou = 0.0 if box is None else box_iou(box, truth)
        ious.append(iou)
        hits += iou >= 0.5
        strong = detect_candidates(net, rgb, obj_id, cfg, prob)
        boxes = strong + weak_candidates(prob, size, rgb.shape[0], strong, cfg)
        anys += iou >= 0.5 or any(box_iou(b, truth) >= 0.5 for b in boxes)
    dt = time.perf_counter() - t0
    return {"obj_id": obj_id, "name": NAMES.get(obj_id, str(obj_id)), "scales": list(scales), "views": n,
            "recall": 100.0 * hits / max(n, 1), "any": 100.0 * anys / max(n, 1),
            "mean_iou": float(np.mean(ious)) if ious else float("nan"), "s_per_image": dt / max(n, 1)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the bundled checkpoint")
    ap.add_argument("--lmo", type=Path, default=None,
                    help="the LM-O folder (default: $MIREFINE_LMO or ../shared/data/lmo)")
    ap.add_argument("--distractors", type=Path, default=None,
                    help="the LM distractor models (default: lm_distractors/models beside the LM-O folder)")
    ap.add_argument("--backgrounds", default="data/backgrounds.npz",
                    help="the background bank (scripts/get_backgrounds.sh makes it), or 'none' for procedural "
                         "tables only")
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--size", type=int, default=384)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--scales", type=parse_scales, nargs="+", default=[(1.0,)],
                    help="detection settings to compare: each a comma-separated PredictConfig.detect_scales")
    ap.add_argument("--cache", type=Path, default=None,
                    help="keep and reuse the rendered scenes here (one file per object, named by the scene count, "
                         "views, size and spp: clear it after changing the scenes' look)")
    ap.add_argument("--render-only", action="store_true", help="render (and cache) the scenes, score nothing")
    ap.add_argument("--out", type=Path, default=RESULTS / "detect_synth.json")
    args = ap.parse_args(argv)
    if args.backgrounds.lower() == "none":
        args.backgrounds = None
    elif not Path(args.backgrounds).is_file():
        ap.error(f"--backgrounds {args.backgrounds}: no such file (make it with bash scripts/get_backgrounds.sh "
                 f"{args.backgrounds}, or pass --backgrounds none)")

    import torch

    from mirefine.data.bop import BopModels
    from mirefine.nets.checkpoint import (
        BUNDLED_CHECKPOINT,
        checkpoint_label,
        load_network,
    )

    torch.set_num_threads(1)
    lmo = args.lmo or default_lmo()
    args.distractors = args.distractors or lmo.parent / "lm_distractors" / "models"
    models = BopModels(lmo / "models")
    checkpoint = args.checkpoint or BUNDLED_CHECKPOINT
    t0 = time.perf_counter()
    views = {}
    for o in args.objects:
        t = time.perf_counter()
        views[o] = load_scenes(models, o, args)
        print(f"obj {o}: {len(views[o])} views ({time.perf_counter() - t:.0f} s)", flush=True)
    if args.render_only:
        return
    net = load_network(checkpoint)
    print(f"\n{'object':<14}{'scales':>12}{'views':>7}{'recall':>9}{'any':>9}{'IoU':>7}{'s/img':>7}")
    rows = []
    for s in args.scales:
        for o in args.objects:
            r = score_object(net, models, o, views[o], s)
            rows.append(r)
            print(f"{r['name']:<14}{','.join(f'{x:g}' for x in r['scales']):>12}{r['views']:>7}{r['recall']:>9.1f}"
                  f"{r['any']:>9.1f}{r['mean_iou']:>7.2f}{r['s_per_image']:>7.2f}", flush=True)
    summary = {}
    for s in args.scales:
        sel = [r for r in rows if r["scales"] == list(s)]
        key = ",".join(f"{x:g}" for x in s)
        summary[key] = {k: float(np.mean([r[k] for r in sel])) for k in ("recall", "any", "mean_iou", "s_per_image")}
        print(f"{'mean':<14}{key:>12}{'':>7}{summary[key]['recall']:>9.1f}{summary[key]['any']:>9.1f}"
              f"{summary[key]['mean_iou']:>7.2f}{summary[key]['s_per_image']:>7.2f}")
    write_json(args.out, {"benchmark": "detect_synth", "checkpoint": checkpoint_label(checkpoint),
                          "objects": args.objects, "scenes": args.scenes, "views": args.views, "size": args.size,
                          "spp": args.spp, "summary": summary, "rows": rows,
                          "wall_s": time.perf_counter() - t0, "environment": environment()})


if __name__ == "__main__":
    main()
