"""How much synthetic data pays: the network trained on nested subsets of one rendered set
(0.5x, 1x, 2x of a unit of crops per object) with the same steps per crop, each scored on held-out
synthetic crops, on ground-truth crops of the real frames (the domain gap) and by real DR4.

    python -m benchmarks.data_scaling --objects 1 5 8 --unit 1000 --scales 0.5 1 2 --work data/scaling
        [--steps-per-crop 0.5] [--init checkpoints/lmo.pt] [--synth-args "..."] [--seeds 0 1 2]
        [--baseline checkpoints/lmo.pt] [--out benchmarks/results/data_scaling.json]

One set is rendered, ``max(scales) x unit`` crops per object (``mirefine synth``, resumable
shards; by default stage 9's look: the LM distractors with the benchvise as centre piece), and
each scale trains on its first shards, so a larger scale holds every crop of a smaller one and
the curve measures the amount of data, not a different draw. Held-out crops come from another
seed. Every step keeps its output in ``--work`` and is skipped when it is there, so an
interrupted run resumes where it stopped (training resumes from its checkpoint). The steps run
as the commands and benchmarks a user would run: ``mirefine synth``, ``mirefine train``,
``benchmarks.domain_gap`` and ``benchmarks.real_lmo --runs DR4``.
"""
from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from benchmarks.common import (
    NAMES,
    REPO,
    RESULTS,
    STAGE9_AUGMENT,
    STAGE9_LOOK,
    default_lmo,
    write_json,
)


def run(cmd: list, what: str) -> None:
    print("$ " + " ".join(map(str, cmd)), flush=True)
    done = subprocess.run([str(c) for c in cmd], cwd=REPO)
    if done.returncode:
        raise SystemExit(f"{what} failed (exit {done.returncode}): {' '.join(map(str, cmd))}")


def mirefine(*args) -> list:
    return [sys.executable, "-m", "mirefine.cli", *args]


def synth_args(args) -> list[str]:
    extra = shlex.split(args.synth_args if args.synth_args is not None else STAGE9_LOOK)
    if args.distractor_models is not None and "--distractor-models" not in extra:
        extra += ["--distractor-models", str(args.distractor_models)]
    if args.backgrounds is not None and args.backgrounds.is_file() and "--backgrounds" not in extra:
        extra += ["--backgrounds", str(args.backgrounds)]
    return extra + ["--shard-size", str(args.shard_size), "--size", str(args.size), "--quiet"]


def subset(src: Path, dst: Path, shards: int) -> Path:
    """``dst`` with links to the first ``shards`` shards of the synth folder ``src`` (and its synth.json)."""
    have = sorted(src.glob("shard_*.npz"))
    if len(have) < shards:
        raise SystemExit(f"{src} holds {len(have)} shards, {shards} needed")
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    shutil.copy(src / "synth.json", dst / "synth.json")
    for shard in have[:shards]:
        (dst / shard.name).symlink_to(shard.resolve())
    return dst


def mean_of(doc: dict, domain: str, key: str):
    vals = [r[domain][key] for r in doc["objects"].values() if domain in r and r[domain].get(key) is not None]
    return sum(vals) / len(vals) if vals else None


def evaluate(args, label: str, checkpoint: Path, val_folders: list[Path]) -> dict:
    """Domain gap and real DR4 of one network (each kept in --work and reused)."""
    ev = args.work / "eval"
    ev.mkdir(parents=True, exist_ok=True)
    gap, real = ev / f"{label}_gap.json", ev / f"{label}_real.json"
    objects = [str(o) for o in args.objects]
    if not gap.is_file():
        run([sys.executable, "-m", "benchmarks.domain_gap", "--lmo", args.lmo, "--checkpoint", checkpoint, "--objects",
             *objects, "--synth-val", *val_folders, "--synth-limit", args.val_count, "--out", gap], "domain gap")
    if not real.is_file():
        run([sys.executable, "-m", "benchmarks.real_lmo", "--lmo", args.lmo, "--checkpoint", checkpoint, "--objects",
             *objects, "--runs", "DR4", "--seeds", *map(str, args.seeds), "--pred-cache", args.work / "pred" / label,
             "--out", real], "real frames")
    g, r = json.loads(gap.read_text()), json.loads(real.read_text())
    row = {"checkpoint": str(checkpoint)}
    for domain in ("synthetic", "real"):
        for key in ("mask_iou", "nocs_err_mm", "PnP"):
            row[f"{domain}_gt_crops_{key}"] = mean_of(g, domain, key)
    for key in ("recall", "PnP", "DR4", "DR4_detected"):
        row[f"real_{key}"] = r["mean"].get(key)
    row["per_object"] = {o: {"real_DR4": r["objects"][o].get("DR4"), "real_recall": r["objects"][o].get("recall"),
                             "real_gt_crops_PnP": g["objects"][o].get("real", {}).get("PnP"),
                             "synthetic_gt_crops_PnP": g["objects"][o].get("synthetic", {}).get("PnP")}
                         for o in r["objects"]}
    return row


def main(argv=None) -> None:
    shared = REPO.parent / "shared" / "data"
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo(), help="the LM-O folder (BOP format)")
    ap.add_argument("--objects", type=int, nargs="+", default=[1, 5, 8])
    ap.add_argument("--unit", type=int, default=1000, help="1x: crops per object")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0, 2.0])
    ap.add_argument("--steps-per-crop", type=float, default=0.5, help="training steps per crop of a scale (all objects)")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--init", type=Path, default=None, help="model.pt to fine-tune (default: the ImageNet encoder)")
    ap.add_argument("--no-pretrained", action="store_true", help="random encoder init (tests)")
    ap.add_argument("--val-count", type=int, default=50, help="held-out synthetic crops per object")
    ap.add_argument("--shard-size", type=int, default=50)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--seed", type=int, default=30, help="seed of the rendered set (held-out crops: seed + 1000)")
    ap.add_argument("--synth-args", default=None, help=f"mirefine synth's look (default: {STAGE9_LOOK!r})")
    ap.add_argument("--distractor-models", type=Path, default=shared / "lm_distractors" / "models")
    ap.add_argument("--backgrounds", type=Path, default=REPO / "data" / "backgrounds.npz")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="real DR4's view-group seeds")
    ap.add_argument("--baseline", type=Path, default=None, help="also score this model.pt (e.g. checkpoints/lmo.pt)")
    ap.add_argument("--work", type=Path, required=True, help="folder for the data, runs and scores (resumable)")
    ap.add_argument("--out", type=Path, default=RESULTS / "data_scaling.json")
    args = ap.parse_args(argv)
    for s in args.scales:
        if s <= 0 or (s * args.unit) % args.shard_size:
            ap.error(f"--scales {s:g} x --unit {args.unit} must be a positive multiple of --shard-size {args.shard_size}")
    models = args.lmo / "models"
    most = int(max(args.scales) * args.unit)
    val_folders = []
    for o in args.objects:                                # 1. one rendered set, and held-out crops
        run(mirefine("synth", "--models", models, "--obj-id", o, "--count", most, "--seed", args.seed,
                     "-o", args.work / "synth" / f"obj{o}", *synth_args(args)), "rendering")
        val = args.work / "val" / f"obj{o}"
        run(mirefine("synth", "--models", models, "--obj-id", o, "--count", args.val_count, "--seed", args.seed + 1000,
                     "-o", val, *synth_args(args)), "rendering held-out crops")
        val_folders.append(val)
    rows = {}
    if args.baseline is not None:
        rows["baseline"] = {"scale": None, **evaluate(args, "baseline", args.baseline, val_folders)}
    for s in args.scales:                                 # 2. nested subsets, the same steps per crop
        label = f"x{s:g}"
        per_object = int(s * args.unit)
        folders = [subset(args.work / "synth" / f"obj{o}", args.work / "subsets" / label / f"obj{o}",
                          per_object // args.shard_size) for o in args.objects]
        steps = max(1, int(round(args.steps_per_crop * per_object * len(args.objects))))
        run_dir = args.work / "runs" / label
        done = run_dir / "train.json"
        if not (done.is_file() and json.loads(done.read_text()).get("steps") == steps):
            cmd = mirefine("train", "--data", *folders, "-o", run_dir, "--steps", steps, "--batch-size", args.batch_size,
                           "--lr", args.lr, "--checkpoint-every", max(1, min(250, steps)), "--models", models,
                           *shlex.split(STAGE9_AUGMENT), "--quiet")
            if args.init is not None:
                cmd += ["--init", args.init]
            if args.no_pretrained:
                cmd += ["--no-pretrained"]
            run(cmd, "training")
        summary = json.loads(done.read_text())
        rows[label] = {"scale": s, "crops_per_object": per_object, "steps": steps,
                       "train_seconds": summary["seconds_this_run"], "train_val_nocs_mae": summary["val_nocs_mae"],
                       **evaluate(args, label, run_dir / "model.pt", val_folders)}
    cols = [("synthetic_gt_crops_PnP", "synth PnP"), ("real_gt_crops_PnP", "real-GT PnP"),
            ("real_gt_crops_mask_iou", "real-GT IoU"), ("real_recall", "recall"), ("real_PnP", "PnP"),
            ("real_DR4", "DR4")]
    print(f"\ndata scaling on objects {[NAMES.get(o, o) for o in args.objects]} (means over them, %)")
    print(f"{'run':<10}{'crops/obj':>10}{'steps':>8}" + "".join(f"{h:>13}" for _, h in cols))
    for label, r in rows.items():
        vals = "".join(f"{'-':>13}" if r.get(k) is None else f"{r[k]:>13.2f}" for k, _ in cols)
        print(f"{label:<10}{r.get('crops_per_object') or '-':>10}{r.get('steps') or '-':>8}{vals}")
    doc = {"benchmark": "data_scaling", "objects": args.objects, "unit": args.unit, "scales": args.scales,
           "steps_per_crop": args.steps_per_crop, "batch_size": args.batch_size, "lr": args.lr,
           "init": None if args.init is None else str(args.init), "seed": args.seed, "seeds": args.seeds,
           "synth_args": synth_args(args), "rows": rows}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
