"""Autolabeling on the real LM-O frames with a declared split (the paper's autolabel experiment):

    python -m benchmarks.autolabel_lmo --checkpoint checkpoints/lmo.pt --synth data/synth/obj* [--views 4]

Split A = the first half of the sorted frames, split B = the rest. ``mirefine autolabel`` labels
split A (predict + multi-view refinement; split A's ground truth gives only the relative camera
transforms) and fine-tunes on those labels (mixed with the synthetic crops); both networks are
then evaluated on split B only (``benchmarks.real_lmo``'s evaluation). The labels' own
accuracy on split A is scored too (evaluation only: nothing trains on that score).

``--label-split B`` swaps the halves (label B, evaluate A); ``benchmarks.autolabel_folds``
combines the two runs into figures over every frame, each scored by the network that never saw
its labels.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from benchmarks.common import NAMES, RESULTS, add_lmo_arguments, write_json
from benchmarks.real_lmo import print_table
from mirefine.core.environment import environment
from mirefine.eval.metrics import success_rate
from mirefine.eval.tables import RUNS, mean_row
from mirefine.pipelines.autolabel import AutolabelConfig


def keep_rule_table(candidates: list, scene, models, views: int) -> dict:
    """For each ``min_agreeing_views`` k: how many of the recorded candidate labels it would keep
    and how many of those are right (ADD(-S) < 10% of the diameter; evaluation only)."""
    import numpy as np

    right = []
    for c in candidates:
        o, im = c["obj_id"], c["im_id"]
        gts = {im: g for i, g in scene.gt_of(o).items() if i == im}
        right.append(bool(gts) and success_rate({im: np.asarray(c["pose"]).reshape(4, 4)}, gts, models.load(o),
                                                models.info[o].is_symmetric) == 100.0)
    return {k: {"labels": sum(c["agreeing_views"] >= k for c in candidates),
                "correct": sum(ok and c["agreeing_views"] >= k for c, ok in zip(candidates, right))}
            for k in range(1, views + 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_arguments(ap)
    ap.add_argument("--synth", type=Path, nargs="*", default=[], help="synthetic crop folders mixed into fine-tuning")
    ap.add_argument("--views", type=int, default=AutolabelConfig.views)
    ap.add_argument("--steps", type=int, default=AutolabelConfig.steps)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--pred-cache", type=Path, default=None,
                    help="the synthetic-only network's predictions, kept by benchmarks.real_lmo --pred-cache")
    ap.add_argument("--work", type=Path, default=None, help="keep the autolabel run here (default: a temporary folder)")
    ap.add_argument("--label-split", choices=("A", "B"), default="A",
                    help="the half that is autolabeled and fine-tuned on (default A, the declared split); the other "
                         "half is the one evaluated. B swaps the roles, so that two runs evaluate every frame once, "
                         "each with a network that never saw its labels (benchmarks.autolabel_folds "
                         "combines the two)")
    ap.add_argument("--runs", nargs="+", default=None, choices=RUNS,
                    help="evaluate only these columns (default all; PnP and the per-object statistics always)")
    ap.add_argument("--out", type=Path, default=RESULTS / "autolabel_lmo.json")
    args = ap.parse_args()
    if isinstance(args.checkpoint, list):
        ap.error("--checkpoint: autolabeling fine-tunes one network; give one checkpoint, not an ensemble")

    import torch

    torch.set_num_threads(1)
    from mirefine.core.errors import InputError
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.pipelines.autolabel import autolabel, declared_split, kept_run
    from mirefine.pipelines.real_frames import evaluate_real_frames

    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    labeled, held_out = declared_split(scene.im_ids, 0.5)      # split A, split B
    if args.label_split == "B":                                  # label the second half, evaluate on the first
        labeled, held_out = held_out, labeled
    other = "A" if args.label_split == "B" else "B"
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp) / "autolabel"
        doc = kept_run(work, labeled, args.label_split, other)
        if doc is not None:                             # a finished run kept with --work: evaluate it again
            print(f"re-using the autolabel run in {work}")
        else:
            try:
                doc = autolabel(models, scene, args.checkpoint, work, obj_ids=args.objects, im_ids=labeled,
                                config=AutolabelConfig(views=args.views, steps=args.steps), synth_folders=args.synth,
                                relative_poses="gt", train_threads=os.cpu_count())
            except InputError as exc:                 # e.g. no label kept: say so, score the network as it is
                print(f"autolabel produced no fine-tuned network: {exc}")
                before = evaluate_real_frames(models, scene, args.checkpoint, args.objects, args.seeds,
                                              im_ids=held_out, runs=args.runs)
                print_table(before, f"split {other} ({len(held_out)} frames): synthetic-only network {args.checkpoint}")
                write_json(args.out, {"benchmark": "autolabel_lmo", "checkpoint": str(args.checkpoint),
                                      "labeled_frames": labeled, "evaluated_frames": held_out,
                                      "autolabel_error": str(exc),
                                      "before": before, "mean_before": mean_row(before),
                                      "seconds": time.perf_counter() - t0})
                return
        labels = BopScene(work / "labels" / scene.path.name)
        label_quality = {}
        for o in args.objects:
            gts = {i: g for i, g in scene.gt_of(o).items() if i in labeled}
            poses = {i: g.model_to_camera for i, g in labels.gt_of(o).items()}
            model = models.load(o)
            label_quality[o] = {"labels": len(poses), "instances": len(gts),
                                "correct_of_all": success_rate(poses, gts, model, models.info[o].is_symmetric),
                                "correct_of_labeled": success_rate(poses, gts, model, models.info[o].is_symmetric,
                                                                   set(poses)) if poses else None}
        keep_rule = keep_rule_table(doc.get("candidates", []), scene, models, args.views)
        before = evaluate_real_frames(models, scene, args.checkpoint, args.objects, args.seeds, im_ids=held_out,
                          pred_cache=args.pred_cache, runs=args.runs)
        after = evaluate_real_frames(models, scene, work / "train" / "model.pt", args.objects, args.seeds, im_ids=held_out,
                         runs=args.runs)
    print_table(before, f"split {other} ({len(held_out)} frames): synthetic-only network {args.checkpoint}")
    print_table(after, f"split {other} ({len(held_out)} frames): fine-tuned on split {args.label_split}'s autolabels")
    print(f"\nautolabels on split {args.label_split} "
          "(ADD(-S) < 10% of the diameter vs the ground truth, evaluation only):")
    for o, q in label_quality.items():
        of_labels = "-" if q["correct_of_labeled"] is None else f"{q['correct_of_labeled']:.1f}"
        print(f"  {NAMES.get(o, o):<12} {q['labels']:>3} labels for {q['instances']:>3} instances; correct: "
              f"{q['correct_of_all']:.1f}% of all instances, {of_labels}% of the labels")
    print("\ncandidate labels (views passing --min-iou) by how many views of their group pass it:")
    for k, row in keep_rule.items():
        print(f"  >= {k} agreeing views: {row['labels']:>3} labels, {row['correct']:>3} correct")
    out = {"benchmark": "autolabel_lmo", "checkpoint": str(args.checkpoint), "label_split": args.label_split,
           "labeled_frames": labeled, "evaluated_frames": held_out, "seeds": args.seeds,
           "runs": args.runs or list(RUNS),
           "autolabel": doc, "label_quality": label_quality, "keep_rule": keep_rule, "before": before, "after": after,
           "mean_before": mean_row(before), "mean_after": mean_row(after), "seconds": time.perf_counter() - t0,
           "environment": environment()}
    print(f"wrote {write_json(args.out, out)}")


if __name__ == "__main__":
    main()
