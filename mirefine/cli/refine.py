"""Commands that refine: ``demo``, ``refine`` and ``pipeline`` (predict, then refine).

``refine`` and ``pipeline`` share their refinement options (:func:`add_refine_options`); each
option's default and help come from the settings dataclasses (:class:`SceneRunConfig`,
:class:`RefineConfig`).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from mirefine.cli.nets import add_predict_options
from mirefine.cli.options import (
    MODELS_HELP,
    OBJ_ID_HELP,
    SEED_HELP,
    CheckpointPaths,
    ConfigFlags,
    add_overwrite,
    add_quiet,
    default_of,
    positive_int,
)
from mirefine.cli.report import REPORT_HELP, write_run_report
from mirefine.core.errors import MirefineError
from mirefine.pipelines.refine_scene import RELATIVE_POSE_SOURCES, SceneRunConfig
from mirefine.refine.config import (
    CONSENSUS_KINDS,
    JUDGES,
    LOSSES,
    SOLVERS,
    START_LOSSES,
    ImageTermsConfig,
    RefineConfig,
)
from mirefine.refine.grouping import STRATEGIES
from mirefine.render.backends import BACKEND_NAMES, BACKENDS

MASKS_HELP = ("object masks from elsewhere for the image terms, DIR/{im_id:06d}_{obj_id:06d}.png (nonzero = object); "
              "they replace the image terms' colour model in the views that have one")


def add_refine_options(p, masks_help: str = MASKS_HELP) -> None:
    """The options of a refinement run through a scene (``refine``, ``pipeline``, ``batch``); the
    command builds its settings with ``args.run_flags.build(args)`` and ``args.refine_flags.build(args)``."""
    run, refine, image = ConfigFlags(SceneRunConfig), ConfigFlags(RefineConfig), ConfigFlags(ImageTermsConfig)
    p.set_defaults(run_flags=run, refine_flags=refine, image_flags=image)
    p.add_argument("--im-ids", type=int, nargs="+", default=None, help="only these images (default: all)")
    run.add(p, "views", "--views", type=int)
    run.add(p, "strategy", "--strategy", choices=STRATEGIES)
    run.add(p, "seed", "--seed", type=int)
    p.add_argument("--init", default="pnp",
                   help="'pnp' (default) or a BOP results CSV with initial poses (any estimator's; per image the "
                        "highest-scored row of the object)")
    run.add(p, "relative_poses", "--relative-poses", choices=RELATIVE_POSE_SOURCES,
            help="camera motion: scene extrinsics, or the object's ground truth (paper protocol)")
    run.add(p, "rel_noise_rot", "--rel-noise-rot", type=float, metavar="DEG")
    run.add(p, "rel_noise_trans", "--rel-noise-trans", type=float, metavar="FRAC")
    run.add(p, "fill_views", "--no-fill-views", invert=True,
            help="--loss image / consensus: group only the images with a starting pose (default: every image with a "
                 "camera is grouped, and those without a start get the group's pose)")
    refine.add(p, "backend", "--backend", choices=BACKEND_NAMES,
               help="renderer: " + "; ".join(f"{b.name}, {b.description}" for b in BACKENDS.values()))
    refine.add(p, "iterations", "--iters", type=int,
               help="Adam's steps (the paper: 50); with --solver gauss_newton the iteration cap")
    refine.add(p, "solver", "--solver", choices=SOLVERS,
               help="the descent's solver: 'adam', the paper's 50 first-order steps; 'gauss_newton', "
                    "Levenberg-Marquardt with reweighted least squares (a few iterations, one render each), for "
                    "every loss")
    refine.add(p, "joint_init", "--no-joint-init", invert=True,
               help="start only from the views' own PnP poses (the paper), not also from the joint multi-view PnP")
    refine.add(p, "lr_rotation", "--lr-rot", type=float,
               help="Adam's step size of the 6D rotation (about radians per step; --solver adam only)")
    refine.add(p, "lr_translation", "--lr-trans", type=float,
               help="Adam's step size of the translation, in diameters per step (--solver adam only)")
    refine.add(p, "render_size", "--crop-size", type=int)
    refine.add(p, "loss", "--loss", choices=LOSSES,
               help="what the refinement minimizes: 'nocs', the paper's loss on the network's predictions; 'image', "
                    "silhouette edges and colour regions against the photographs (no network: needs --init START.csv); "
                    "'nocs+image', both; 'auto', nocs+image where every view's photograph is readable, else nocs; "
                    "'consensus', no renders: the robust multi-view consensus of the --init poses")
    refine.add(p, "image_weight", "--image-weight", type=float, metavar="W")
    p.add_argument("--masks", type=Path, default=None, metavar="DIR", help=masks_help)
    image.add(p, "edge_weight", "--image-edge-weight", type=float)
    image.add(p, "region_weight", "--image-region-weight", type=float)
    image.add(p, "crop_margin", "--image-crop-margin", type=float)
    image.add(p, "consensus", "--image-consensus", choices=CONSENSUS_KINDS,
              help="--loss image: the contest's candidates: 'robust' (the robust consensus of the --init poses and its "
                   "other clusters) or 'mean' (the earlier means of the starts)")
    image.add(p, "prior_weight", "--image-prior-weight", type=float, metavar="W",
              help="--loss image: how strongly the descent keeps the model's projection at the starts that agree with "
                   "its start (0: the photographs alone)")
    image.add(p, "prior_precision", "--image-prior-precision",
              help="--loss image: weigh that tie by how precisely the agreeing starts agree (inverse variance of their "
                   "projections: precise starts hold the pose, roughly agreeing ones leave it to the photographs; "
                   "docs/refinement.md)")
    image.add(p, "photometric_weight", "--image-photometric", type=float, metavar="W",
              help="--loss image / nocs+image: also fit the scan's colours inside the silhouette to the photographs' "
                   "luminance (per view a gain and bias), with this weight (0: off; docs/refinement.md)")
    image.add(p, "judge", "--image-judge", choices=JUDGES,
              help="--loss image: what decides between the contest's winner and the descent's pose: 'none' (the "
                   "descent's), 'cost' (the lower image cost) or 'views' (lower in most views)")
    image.add(p, "accept", "--image-accept",
              help="nocs+image: return the start instead of the descent's pose where the photographs fit the start "
                   "better (the image cost at the contest's scale; default: the descent's pose)")
    image.add(p, "overrule", "--no-image-overrule", invert=True,
              help="nocs+image: return the start wherever the safeguard (the predictions' agreement) prefers it, even "
                   "where the photographs fit the refined pose better (default: the photographs decide there)")
    p.add_argument("--report", action="store_true", help=REPORT_HELP)
    add_overwrite(p, "the results (and drop an interrupted run's finished groups; default: resume)")
    add_quiet(p)


def _pred_dir(args, scene) -> Path:
    """The prediction folder: ``--pred``, else ``SCENE/pred`` for ``refine`` and ``pred/`` beside the
    results for ``pipeline`` (which never writes into the dataset unless told to)."""
    if args.pred is not None:
        return Path(args.pred)
    return Path(args.output).parent / "pred" if args.command == "pipeline" else scene.path / "pred"


def _refine_outputs(args, scene, pred_dir) -> tuple[Path, Path]:
    """``refine``'s results CSV and the report beside it, checked before any work: neither may
    replace an input (the scene's files and images, the predictions, ``--init``)."""
    from mirefine.core.io import check_output_path

    if Path(args.output).suffix != ".csv":
        raise MirefineError(f"--output {args.output}: expected a .csv file name (BOP results format)")
    inputs = [*scene.input_paths(), pred_dir, None if args.init == "pnp" else args.init, args.models, args.masks]
    out = check_output_path(args.output, args.overwrite, inputs=inputs, what="--output")
    return out, check_output_path(out.with_suffix(".json"), args.overwrite, inputs=inputs, what="report")


def resolved(p):
    """A path as a run's settings record it (absolute), or None."""
    return None if p is None else str(Path(p).resolve())


def flag_settings(args) -> dict:
    """The refinement flags' values (grouping, refiner, image terms) under their spellings."""
    out = {}
    for flags in (args.run_flags, args.refine_flags, args.image_flags):
        out.update({flag: value for flag, value in zip((f for f, _, _ in flags.flags.values()), flags.values(args).values())})
    return out


def checkpoint_settings(args):
    if args.checkpoint is None:
        return None
    return [resolved(c) for c in (args.checkpoint if isinstance(args.checkpoint, list) else [args.checkpoint])]


def _settings(args, pred_dir) -> dict:
    """What a run was started with, under the flags that set it: a rerun resumes only with the same."""
    path = resolved
    out = {"--models": path(args.models), "--scene": path(args.scene), "--obj-id": args.obj_id,
           "--pred": path(pred_dir), "--init": args.init if args.init == "pnp" else path(args.init),
           "--im-ids": sorted(set(args.im_ids)) if args.im_ids else None, "--group-detect": bool(args.group_detect),
           "--masks": path(args.masks),
           "--checkpoint": checkpoint_settings(args)}
    out.update(flag_settings(args))
    return out


def refine_config(args) -> RefineConfig:
    """The refiner's settings from ``refine``'s or ``pipeline``'s flags (the image terms' included);
    warns when Adam's step sizes are given to the other solver."""
    config = args.refine_flags.build(args, image=args.image_flags.build(args))
    default = RefineConfig()
    if config.solver != "adam" and (config.lr_rotation, config.lr_translation) != (default.lr_rotation,
                                                                                 default.lr_translation):
        print(f"warning: --lr-rot / --lr-trans set Adam's step sizes; --solver {config.solver} does not use them",
              file=sys.stderr)
    return config


def config_record(config: RefineConfig, group_detect: bool) -> dict:
    """The refiner's settings as results.json records them."""
    return {"backend": config.backend, "loss": config.loss, "image_weight": config.image_weight,
            "iterations": config.iterations, "solver": config.solver, "lr_rotation": config.lr_rotation,
            "lr_translation": config.lr_translation, "render_size": config.render_size,
            "joint_init": config.joint_init, "group_detect": bool(group_detect),
            **({"image": dataclasses.asdict(config.image)} if config.loss != "nocs" else {})}


def check_loss_inputs(args, config: RefineConfig) -> None:
    """The inputs the loss needs: starting poses for the image loss; ``--masks`` only with image terms."""
    if config.loss == "image" and args.init == "pnp":
        raise MirefineError("--loss image needs starting poses: pass --init START.csv, a BOP results CSV of any "
                            "estimator (the image loss refines them from the photographs; it has no network to run "
                            "PnP on)")
    if config.loss == "consensus" and args.init == "pnp":
        raise MirefineError("--loss consensus needs starting poses: pass --init START.csv, a BOP results CSV of any "
                            "estimator (it returns their robust multi-view consensus)")
    if config.loss == "consensus" and args.masks is not None:
        raise MirefineError("--masks is used only by the image terms (--loss image, nocs+image or auto); --loss "
                            "consensus renders nothing")
    if config.loss == "nocs" and args.masks is not None:
        raise MirefineError("--masks is used only by the image terms (--loss image, nocs+image or auto); this run's "
                            "loss is 'nocs'")
    if config.loss in START_LOSSES and args.group_detect:
        raise MirefineError(f"--group-detect votes on the network's predictions; --loss {config.loss} has none: leave "
                            "one out")


def check_checkpoint_use(args) -> None:
    """``refine``'s and ``batch``'s ``--checkpoint`` serves only ``--group-detect``."""
    if args.checkpoint is not None and not args.group_detect:
        raise MirefineError("--checkpoint is used only by --group-detect (the multi-view detection); add "
                            "--group-detect or leave --checkpoint out")


def cmd_refine(args) -> int:
    from mirefine.core.errors import Interrupted
    from mirefine.core.io import atomic_path
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.group_shards import GroupShards
    from mirefine.data.results import write_results
    from mirefine.data.starts import starting_poses
    from mirefine.pipelines.refine_scene import refine_scene

    models = BopModels(args.models)
    scene = BopScene(args.scene)
    pred_dir = _pred_dir(args, scene)
    out, report_path = _refine_outputs(args, scene, pred_dir)
    config = refine_config(args)
    check_loss_inputs(args, config)
    if args.masks is not None and not Path(args.masks).is_dir():
        raise MirefineError(f"--masks {args.masks}: no such folder (expected DIR/{{im_id:06d}}_{{obj_id:06d}}.png)")
    log = (lambda m: print(m, file=sys.stderr))
    init = None if args.init == "pnp" else starting_poses(args.init, models, scene, args.obj_id, what="--init", log=log)
    if args.command == "refine":                  # pipeline's --checkpoint also predicts
        check_checkpoint_use(args)
    if not args.quiet:
        print(f"loss: {config.loss}", file=sys.stderr)
    if config.image.photometric_weight > 0 and models.load(args.obj_id).colors is None:
        print(f"note: --image-photometric: {models.model_path(args.obj_id)} has no vertex colours (a PLY's red, "
              "green, blue): the photometric term is off", file=sys.stderr)
    run = args.run_flags.build(args)
    detector = None
    if args.group_detect:
        from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT, load_network
        from mirefine.nets.group_detect import GroupDetector

        diameter = models.info_of(args.obj_id).diameter
        net = load_network(args.checkpoint or BUNDLED_CHECKPOINT, obj_id=args.obj_id)
        from mirefine.cli.predict_settings import predict_config

        predict = predict_config(args) if hasattr(args, "predict_flags") else None
        detector = GroupDetector(net, args.obj_id, diameter, scene.load_rgb, predict_config=predict)
    shards = GroupShards(out.with_suffix(".parts"), inputs=[*scene.input_paths(), pred_dir, args.models])
    done = shards.open(_settings(args, pred_dir), overwrite=args.overwrite)
    if done:
        print(f"resuming: {len(done)} finished group(s) kept in {shards.folder}", file=sys.stderr)
    t0 = time.perf_counter()
    try:
        estimates, reports = refine_scene(models, scene, args.obj_id, run, config=config, pred_dir=pred_dir,
                                          init_poses=init, group_detector=detector, im_ids=args.im_ids,
                                          progress=not args.quiet, shards=shards, done=done, log=log,
                                          masks_dir=args.masks)
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted: {shards.count()} finished group(s) are kept in {shards.folder}; run the same "
                          "command again to resume") from None
    carried = []
    if init is not None:                          # the input rows no group reached, unchanged
        from mirefine.data.results import read_results
        from mirefine.data.starts import carried_over

        carried = carried_over(read_results(args.init), estimates, [scene.scene_id], [args.obj_id])
        if args.im_ids:                           # a run on some images carries only theirs
            carried = [e for e in carried if e.im_id in set(args.im_ids)]
        if carried:
            log(f"note: {len(carried)} --init row(s) of images no group reached are written unchanged: images "
                f"{[e.im_id for e in carried][:10]}{' ...' if len(carried) > 10 else ''}")
    write_results(out, estimates + carried, overwrite=args.overwrite)
    doc = {"command": args.command, "paths": "absolute", "models": resolved(args.models),
           "scene": resolved(args.scene), "scene_id": scene.scene_id, "obj_id": args.obj_id, "pred": resolved(pred_dir),
           "views": run.views, "strategy": run.strategy, "seed": run.seed, "backend": config.backend,
           "init": args.init if args.init == "pnp" else resolved(args.init),
           "rel_noise_rot_deg": run.rel_noise_rot, "rel_noise_trans_frac": run.rel_noise_trans,
           "loss": config.loss, "masks": resolved(args.masks), "resumed": len(done),
           "loss_per_group": {loss: sum(r.loss == loss for r in reports) for loss in sorted({r.loss for r in reports})},
           "config": config_record(config, args.group_detect),
           "carried_over": [e.im_id for e in carried],
           "groups": [r.to_json() for r in reports]}
    with atomic_path(report_path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
    shards.remove()
    if args.report:
        write_run_report(out)
    if config.loss == "auto":
        used = doc["loss_per_group"]
        print("loss auto: " + ", ".join(f"{loss} in {n} group{'s' * (n != 1)}" for loss, n in used.items()),
              file=sys.stderr)
    times = [r.time_s for r in reports]
    print(f"wrote {out} ({len(estimates)} estimate{'s' * (len(estimates) != 1)}, {len(reports)} "
          f"group{'s' * (len(reports) != 1)}) and {report_path}; refinement {np.median(times):.2f} s per group "
          f"(median), total {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_pipeline(args) -> int:
    from mirefine.cli.nets import cmd_predict
    from mirefine.data.bop import BopScene
    from mirefine.data.predictions import prediction_path

    if refine_config(args).loss in START_LOSSES:
        loss = refine_config(args).loss
        raise MirefineError(f"pipeline --loss {loss}: the {loss} loss runs no network; start from another estimator's poses "
                            f"with `mirefine refine --loss {loss} --init START.csv`")
    scene = BopScene(args.scene)
    pred_dir = _pred_dir(args, scene)
    _refine_outputs(args, scene, pred_dir)            # refuse a bad -o before predicting for minutes
    ids = args.im_ids if args.im_ids else scene.im_ids
    existing = [i for i in ids if prediction_path(pred_dir, i, args.obj_id).exists()]
    recorded = (pred_dir / f"predict_{args.obj_id:06d}.json").is_file()
    if existing and not recorded and not args.overwrite:
        same = ["--models", str(args.models), "--scene", str(args.scene), "--obj-id", str(args.obj_id),
                "--pred", str(pred_dir)]
        if not args.no_group_detect:                  # the pipeline's default: the multi-view detection
            ckpts = args.checkpoint if isinstance(args.checkpoint, (list, tuple)) else [args.checkpoint]
            same += ["--group-detect"] + (["--checkpoint", *map(str, ckpts)] if args.checkpoint else [])
        if args.im_ids:
            same += ["--im-ids", *map(str, args.im_ids)]
        raise MirefineError(f"{pred_dir} already holds predictions of obj_id {args.obj_id} that no pipeline or predict "
                            f"run recorded ({len(existing)} images, e.g. {prediction_path(pred_dir, existing[0], args.obj_id).name})."
                            f" To refine them: mirefine refine {' '.join(same)} -o OUT.csv (and your --views/--strategy/"
                            "--seed); to predict anew, pass --overwrite or another --pred folder")
    cmd_predict(argparse.Namespace(**{**vars(args), "output": pred_dir}))
    args.group_detect = not args.no_group_detect
    return cmd_refine(args)


def cmd_demo(args) -> int:
    from mirefine.pipelines.demo import run_demo

    run_demo(args.output, views=args.views, seed=args.seed, overwrite=args.overwrite,
             config=args.refine_flags.build(args))
    return 0


def add_demo(sub) -> None:
    from mirefine.pipelines.demo import run_demo

    p = sub.add_parser("demo", help="refine the bundled object from 4 synthetic noisy views; pictures and a table")
    p.add_argument("-o", "--output", type=Path, default=Path("mirefine-demo"), help="output folder")
    p.add_argument("--views", type=positive_int, default=default_of(run_demo, "views"), help="synthetic views of the object")
    p.add_argument("--seed", type=int, default=default_of(run_demo, "seed"), help=SEED_HELP)
    flags = ConfigFlags(RefineConfig)
    flags.add(p, "iterations", "--iters", type=int)
    p.set_defaults(refine_flags=flags)
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.set_defaults(func=cmd_demo)


def _scene_arguments(p, scene_help: str) -> None:
    """``--models``, ``--scene``, ``--obj-id`` and ``--pred``: what a run through a scene reads."""
    p.add_argument("--models", required=True, type=Path, help=MODELS_HELP)
    p.add_argument("--scene", required=True, type=Path, help=scene_help)
    p.add_argument("--obj-id", required=True, type=int, help=OBJ_ID_HELP)
    p.add_argument("--pred", type=Path, default=None,
                   help="prediction folder (default: SCENE/pred for refine, pred/ beside -o for pipeline)")


def add_refine(sub) -> None:
    p = sub.add_parser("refine", help="multi-view refinement of one object through a BOP scene")
    _scene_arguments(p, "BOP scene folder (scene_camera.json, ...)")
    add_refine_options(p)
    p.add_argument("--group-detect", action="store_true",
                   help="also vote the object's centre from the views' detection heatmaps and offer each view's "
                        "crop around it to the joint PnP (needs the network: --checkpoint)")
    p.add_argument("--checkpoint", type=Path, nargs="+", action=CheckpointPaths, default=None,
                   help="network for --group-detect's crops (default: the bundled one; several: their ensemble)")
    p.add_argument("-o", "--output", required=True, type=Path, help="results CSV (report beside it as .json)")
    p.set_defaults(func=cmd_refine)


def add_pipeline(sub) -> None:
    p = sub.add_parser("pipeline", help="predict, then refine (= mirefine predict + mirefine refine)")
    _scene_arguments(p, "BOP scene folder with rgb/ and scene_camera.json")
    p.add_argument("--checkpoint", type=Path, nargs="+", action=CheckpointPaths, default=None,
                   help="model.pt of `mirefine train` (default: bundled; several: their ensemble)")
    add_refine_options(p)
    add_predict_options(p)
    p.add_argument("--no-group-detect", action="store_true",
                   help="do not vote the object's centre across the views (multi-view detection)")
    p.add_argument("-o", "--output", required=True, type=Path, help="results CSV (report beside it as .json)")
    p.set_defaults(func=cmd_pipeline)
