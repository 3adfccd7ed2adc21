"""``mirefine batch``: refine many objects through many BOP scenes, in this process or on Ray
(:mod:`mirefine.pipelines.batch`), resumable group by group.

Outputs in ``OUT_DIR``: ``results.csv`` (a BOP results CSV of all scenes and objects; an image's
``time`` is the sum over its objects), ``results.json`` (settings, a summary, every group's report,
the failed groups with their errors, the skipped pairs, memory per worker) and, while the batch
runs, ``parts/``: one file per finished group, which a rerun of the same command resumes from.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from mirefine.cli.options import (
    MODELS_HELP,
    CheckpointPaths,
    non_negative_int,
    positive_int,
)
from mirefine.cli.refine import (
    add_refine_options,
    check_checkpoint_use,
    check_loss_inputs,
    checkpoint_settings,
    config_record,
    flag_settings,
    refine_config,
    resolved,
)
from mirefine.core.errors import MirefineError

MASKS_HELP = ("object masks from elsewhere for the image terms, DIR/{scene_id:06d}/{im_id:06d}_{obj_id:06d}.png "
              "(nonzero = object)")


def _settings(args) -> dict:
    """What the batch was started with, under the flags that set it (not where it runs: a rerun
    with other --workers resumes)."""
    return {"--models": resolved(args.models), "--scenes": [resolved(s) for s in args.scenes],
            "--obj-id": list(dict.fromkeys(args.obj_id)), "--pred-root": resolved(args.pred_root),
            "--init": args.init if args.init == "pnp" else resolved(args.init),
            "--im-ids": sorted(set(args.im_ids)) if args.im_ids else None, "--group-detect": bool(args.group_detect),
            "--masks": resolved(args.masks), "--checkpoint": checkpoint_settings(args), **flag_settings(args)}


def _worker_memory(outcomes) -> dict:
    """Per worker: groups refined, resident memory after its first and last group and its peak, MB."""
    out = {}
    for o in outcomes:
        if o.get("worker") is None or o.get("rss_mb") is None:
            continue
        w = out.setdefault(str(o["worker"]), {"groups": 0, "rss_mb_first": o["rss_mb"], "rss_mb_last": None,
                                              "peak_rss_mb": 0.0, "kernels_new": None})
        w["groups"] += 1
        w["rss_mb_last"] = o["rss_mb"]
        w["peak_rss_mb"] = max(w["peak_rss_mb"], o["peak_rss_mb"])
        if o.get("kernels_new") is not None:
            w["kernels_new"] = (w["kernels_new"] or 0) + o["kernels_new"]
    return out


def cmd_batch(args) -> int:
    from mirefine.core.errors import Interrupted
    from mirefine.core.io import atomic_path, check_output_dir, check_output_path
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.group_shards import GroupShards
    from mirefine.data.results import write_results
    from mirefine.pipelines.batch import (
        BatchJob,
        plan_batch,
        run_batch,
        scene_pred_dir,
    )
    from mirefine.pipelines.batch_workers import require_ray

    config = refine_config(args)
    check_loss_inputs(args, config)
    if args.masks is not None and not Path(args.masks).is_dir():
        raise MirefineError(f"--masks {args.masks}: no such folder (expected DIR/{{scene_id:06d}}/{{im_id:06d}}_"
                            "{obj_id:06d}.png)")
    check_checkpoint_use(args)
    if args.workers == 0 and args.address is not None:
        raise MirefineError("--address joins a Ray cluster; --workers 0 runs in this process: leave one out")
    on_ray = bool(args.workers) or args.address is not None
    if on_ray:
        require_ray()                                     # before any work: say how to install it
    log = (lambda m: print(m, file=sys.stderr))
    models = BopModels(args.models)
    scenes = [BopScene(p) for p in args.scenes]
    inputs = [args.models, args.pred_root, None if args.init == "pnp" else args.init, args.masks]
    for scene in scenes:
        inputs += [*scene.input_paths(), scene_pred_dir(scene, args.pred_root)]
    out_dir = check_output_dir(args.output, "-o/--output", inputs)
    results_csv = check_output_path(out_dir / "results.csv", args.overwrite, inputs=inputs, what="results")
    results_json = check_output_path(out_dir / "results.json", args.overwrite, inputs=inputs, what="report")
    run = args.run_flags.build(args)
    plan = plan_batch(models, scenes, args.obj_id, run, pred_root=args.pred_root, im_ids=args.im_ids,
                      init_csv=None if args.init == "pnp" else args.init, loss=config.loss, log=log)
    if not plan.units:
        raise MirefineError(f"nothing to refine: none of the {len(scenes)} scene(s) has predictions or starting poses "
                            f"of obj_id {' '.join(map(str, args.obj_id))} (see the notes above)")
    settings = _settings(args)
    shards = GroupShards(out_dir / "parts", inputs=inputs)
    done = shards.open(settings, overwrite=args.overwrite)
    if done:
        log(f"resuming: {len(done)} finished group(s) kept in {shards.folder}")
    job = BatchJob(str(args.models), config, group_detect=bool(args.group_detect),
                   checkpoint=None if args.checkpoint is None else tuple(str(c) for c in (
                       args.checkpoint if isinstance(args.checkpoint, list) else [args.checkpoint])),
                   masks_root=None if args.masks is None else str(args.masks), measure_kernels=args.kernel_stats)
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=len(plan.units), initial=len(done), desc="batch", unit="group")

    said = set()

    def say(message):
        (bar.write(message, file=sys.stderr) if bar is not None else log(message))

    def on_outcome(outcome):
        where = (f"group {outcome['index']} (scene {outcome['scene_id']}, obj {outcome['obj_id']}, images "
                 f"{outcome['im_ids']})")
        if outcome["error"] is not None:
            say(f"{where} failed: {outcome['error']}")
        elif not outcome["estimates"]:
            say(f"{where}: no view had an initial pose; no estimate written")
        for note in outcome.get("notes", ()):
            if note not in said:                          # each distinct note of the workers once
                said.add(note)
                say(note)
        if bar is not None:
            bar.update(1)

    t0 = time.perf_counter()
    try:
        result = run_batch(plan, job, workers=args.workers, address=args.address,
                           cpus_per_worker=args.cpus_per_worker, shards=shards, done=done, on_outcome=on_outcome,
                           log=log)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted: {shards.count()} finished group(s) are kept in {shards.folder}; run the same "
                          "command again to resume") from None
    finally:
        if bar is not None:
            bar.close()
    carried = []
    if args.init != "pnp":                        # the input rows no group reached, unchanged
        from mirefine.data.results import read_results
        from mirefine.data.starts import carried_over

        carried = carried_over(read_results(args.init), result.estimates, [s.scene_id for s in scenes], args.obj_id)
        if args.im_ids:                           # a run on some images carries only theirs
            carried = [e for e in carried if e.im_id in set(args.im_ids)]
        if carried:
            log(f"note: {len(carried)} --init row(s) of images no group reached are written unchanged")
    write_results(results_csv, result.estimates + carried, overwrite=True)
    fresh = [o for o in result.outcomes if not o.get("resumed") and o["error"] is None]
    times = [o["seconds"] for o in fresh]
    summary = {"groups": len(plan.units), "refined": len(fresh), "resumed": len(done), "failed": len(result.failed),
               "skipped_pairs": len(plan.skipped), "estimates": len(result.estimates),
               "seconds_per_group_median": float(np.median(times)) if times else None,
               "groups_per_second": len(fresh) / result.wall_s if result.wall_s > 0 and fresh else None,
               "wall_s": time.perf_counter() - t0, "workers": args.workers, "address": args.address}
    doc = {"command": "batch", "paths": "absolute", "settings": settings, "summary": summary,
           "scenes": {str(s.scene_id): resolved(s.path) for s in scenes},
           "config": config_record(config, args.group_detect),
           "groups": [{"index": o["index"], "scene_id": o["scene_id"], "obj_id": o["obj_id"],
                       "group": plan.units[o["index"]].group, **o["report"],
                       "worker": {k: o.get(k) for k in ("worker", "seconds", "rss_mb", "kernels_new")}}
                      for o in result.outcomes
                      if o["error"] is None],
           "failed": [{k: o[k] for k in ("index", "scene_id", "obj_id", "im_ids", "error", "traceback")}
                      for o in result.failed],
           "skipped": result.skipped, "workers": _worker_memory(result.outcomes),
           "carried_over": [[e.scene_id, e.im_id, e.obj_id] for e in carried]}
    with atomic_path(results_json) as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
    shards.remove()
    if args.report:
        from mirefine.cli.report import write_run_report

        write_run_report(out_dir)
    per_group = "" if not times else f", {np.median(times):.2f} s per group (median)"
    print(f"batch: {len(plan.units)} group(s): {len(fresh)} refined, {len(done)} resumed, {len(result.failed)} failed; "
          f"{len(plan.skipped)} (scene, object) pair(s) skipped{per_group}; wall {summary['wall_s']:.1f} s. Wrote "
          f"{results_csv} ({len(result.estimates)} estimates) and {results_json}")
    if result.failed:
        print(f"batch: {len(result.failed)} group(s) failed; their errors are in {results_json} ('failed')",
              file=sys.stderr)
        return 1
    return 0


def add_batch(sub) -> None:
    p = sub.add_parser("batch", help="refine many objects through many BOP scenes (in this process or on Ray); "
                                     "resumable")
    p.add_argument("--models", required=True, type=Path, help=MODELS_HELP)
    p.add_argument("--scenes", required=True, type=Path, nargs="+", metavar="SCENE_DIR",
                   help="BOP scene folders (scene_camera.json, ...)")
    p.add_argument("--obj-id", required=True, type=int, nargs="+", metavar="ID",
                   help="the objects to refine in every scene (BOP ids: meshes MODELS/obj_XXXXXX.ply)")
    p.add_argument("--pred-root", type=Path, default=None, metavar="ROOT",
                   help="predictions of each scene in ROOT/{scene_id:06d}/ (default: SCENE/pred)")
    add_refine_options(p, masks_help=MASKS_HELP)
    p.add_argument("--group-detect", action="store_true",
                   help="also vote each group's object centre from the views' detection heatmaps (needs the network)")
    p.add_argument("--checkpoint", type=Path, nargs="+", action=CheckpointPaths, default=None,
                   help="network for --group-detect (default: the bundled one; several: their ensemble)")
    p.add_argument("--workers", type=non_negative_int, default=None, metavar="K",
                   help="K Ray actors on this machine (Ray started and stopped by the command; each gets cores/K "
                        "cores for Dr.Jit and one torch thread); 0 or not given: in this process, without Ray; with "
                        "--address: K actors on that cluster (default: one per --cpus-per-worker of its CPUs)")
    p.add_argument("--address", default=None, metavar="RAY_ADDRESS",
                   help="join an existing Ray cluster (e.g. HEAD_IP:6379, as `ray start --head` printed)")
    p.add_argument("--cpus-per-worker", type=positive_int, default=None, metavar="C",
                   help="cores each Ray actor reserves and gives Dr.Jit (default: cores/K on this machine, 1 on a "
                        "cluster)")
    p.add_argument("--kernel-stats", action="store_true",
                   help="record per group the Dr.Jit kernels it added to its worker's kernel cache (results.json; "
                        "a steady-state check for benchmarks)")
    p.add_argument("-o", "--output", required=True, type=Path, metavar="OUT_DIR",
                   help="output folder: results.csv, results.json (and parts/ while running)")
    p.set_defaults(func=cmd_batch)
