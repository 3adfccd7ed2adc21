"""Commands of the learned part: ``synth``, ``backgrounds``, ``train``, ``predict``, ``autolabel``."""
from __future__ import annotations

import os
from pathlib import Path

from mirefine.cli.options import (
    MODELS_HELP,
    OBJ_ID_HELP,
    SCENE_HELP,
    SEED_HELP,
    CheckpointPaths,
    ConfigFlags,
    add_overwrite,
    add_quiet,
    default_of,
    non_negative,
    positive_int,
)
from mirefine.cli.predict_settings import object_detect_scales, predict_config
from mirefine.core.errors import Interrupted, MirefineError


def cmd_synth(args) -> int:
    from mirefine.data.bop import BopModels
    from mirefine.synth.training_crops import synthesize

    config = args.synth_flags.build(args)
    try:
        synthesize(BopModels(args.models), args.obj_id, args.count, args.output, config, seed=args.seed,
                   progress=not args.quiet, backgrounds=args.backgrounds, distractor_models=args.distractor_models)
    except KeyboardInterrupt:
        shards = len(list(Path(args.output).glob("shard_*.npz")))
        raise Interrupted(f"interrupted: {shards} finished shard(s) are in {args.output}; run the same command "
                          "again to make the rest") from None
    return 0


def cmd_backgrounds(args) -> int:
    from mirefine.core.io import check_output_path
    from mirefine.synth.backgrounds import build_bank, collect_images

    check_output_path(args.output, args.overwrite, inputs=args.images, what="--output")
    if Path(args.output).suffix != ".npz":
        raise MirefineError(f"--output {args.output}: expected a file name ending in .npz (the background bank)")
    images = collect_images(args.images)
    build_bank(images, args.output, size=args.size, per_image=args.per_image, seed=args.seed,
               log=print if args.verbose else (lambda m: None))
    print(f"wrote {args.output} from {len(images)} image file(s)")
    return 0


def object_list(text: str) -> list[int]:
    """``"1,5,8"`` -> ``[1, 5, 8]`` (``--serves``)."""
    try:
        ids = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        ids = []
    if not ids:
        raise MirefineError(f"--serves {text!r}: expected comma-separated object ids such as 1,5,8, or 'all'")
    return ids


def cmd_route(args) -> int:
    from mirefine.core.io import check_output_path
    from mirefine.nets.checkpoint import load_network, save_routed

    check_output_path(args.output, args.overwrite, inputs=args.checkpoints, what="--output")
    serves = None
    if args.serves is not None:
        if len(args.serves) != len(args.checkpoints):
            raise MirefineError(f"--serves gives {len(args.serves)} object lists for {len(args.checkpoints)} "
                                "checkpoints: give one per checkpoint, in the same order "
                                "('all': every object it serves)")
        serves = [None if v == "all" else object_list(v) for v in args.serves]
    save_routed(args.checkpoints, args.output, serves=serves)
    net = load_network(args.output)                   # what a user will load: read back and checked
    groups = ", ".join(f"{net.served_by(i)}" for i in range(len(net.members)))
    print(f"wrote {args.output}: {len(net.members)} networks for the object groups {groups}")
    return 0


def cmd_train(args) -> int:
    from mirefine.nets.train import train

    config = args.train_flags.build(args)
    try:
        train(args.data, args.output, config, resume=not args.no_resume, progress=not args.quiet,
              init_checkpoint=args.init, folder_weights=args.weights, models_dir=args.models,
              time_limit_s=None if args.time_limit is None else 60.0 * args.time_limit)
    except KeyboardInterrupt:
        ckpt = Path(args.output) / "checkpoint.pt"
        kept = (f"{ckpt} holds the last checkpoint (one every --checkpoint-every steps); run the same command again "
                "to continue from it") if ckpt.is_file() else "no checkpoint was written yet"
        raise Interrupted(f"interrupted: {kept}") from None
    return 0


def crop_variants(values) -> tuple:
    """``--crop-variants`` as ``PredictConfig.crop_variants``: ``SCALE,DX,DY`` words as triples."""
    from mirefine.core.errors import InputError

    try:
        return tuple(tuple(float(x) for x in v.split(",")) for v in values)
    except ValueError:
        raise InputError(f"--crop-variants takes SCALE,DX,DY triples of numbers, got {values}") from None


def add_predict_options(p) -> None:
    """The prediction settings a run may change (``PredictConfig``); the command builds them with
    ``args.predict_flags.build(args)``."""
    from mirefine.nets.inference import PredictConfig

    flags = ConfigFlags(PredictConfig)
    p.set_defaults(predict_flags=flags)
    flags.add(p, "mask_threshold", "--mask-threshold", type=float)
    flags.add(p, "input_noise", "--input-noise", type=float)
    flags.add(p, "detect_scales", "--detect-scales", type=float, nargs="+", metavar="SCALE", convert=tuple,
              help="detect at the detection width times each SCALE and pool the blobs of all scales (an object "
                   "larger in the photograph than in the training crops is found at a smaller scale)")
    flags.add(p, "object_detect_scales", "--object-detect-scales", nargs="+", metavar="OBJ=SCALE[,SCALE]",
              convert=object_detect_scales,
              help="detect these objects at their own scales instead of --detect-scales (e.g. 5=0.7 8=0.7: the can "
                   "and the driller, larger in LM-O's photographs than in the training crops)")
    flags.add(p, "crop_variants", "--crop-variants", nargs="*", metavar="SCALE,DX,DY", convert=crop_variants,
              help="test-time crop variants: each SCALE,DX,DY one more crop, its side SCALE times the crop's and "
                   "its centre moved by (DX, DY) crop sides, averaged in")


def cmd_predict(args) -> int:
    from mirefine.core.io import check_output_dir
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.nets.predict import predict_scene

    models = BopModels(args.models)
    models.info_of(args.obj_id)
    scene = BopScene(args.scene)
    if args.output is not None:
        check_output_dir(args.output, inputs=[*scene.input_paths(), models.path], what="-o/--output")
    out = args.output or scene.path / "pred"
    try:
        records = predict_scene(scene, args.obj_id, args.checkpoint, out, cfg=predict_config(args),
                                overwrite=args.overwrite, progress=not args.quiet, model=models.load(args.obj_id),
                                im_ids=args.im_ids)
    except KeyboardInterrupt:
        done = len(list(Path(out).glob(f"*_{args.obj_id:06d}.npz")))
        raise Interrupted(f"interrupted: {done} prediction file(s) of obj_id {args.obj_id} are in {out}; run the same "
                          "command again to predict the rest") from None
    found = sum(r["box"] is not None for r in records)
    kept = sum(bool(r.get("kept")) for r in records)
    print(f"predicted obj {args.obj_id} in {len(records)} image{'s' * (len(records) != 1)} ({found} detected"
          + (f"; {kept} kept from an earlier run" if kept else "") + f") -> {out}")
    return 0


def cmd_autolabel(args) -> int:
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT
    from mirefine.pipelines.autolabel import autolabel, declared_split

    models = BopModels(args.models)
    scene = BopScene(args.scene)
    checkpoint = args.checkpoint or BUNDLED_CHECKPOINT
    if args.split_fraction > 1:
        raise MirefineError(f"--split-fraction must be in (0, 1], got {args.split_fraction}")
    ids = args.im_ids if args.im_ids else declared_split(scene.im_ids, args.split_fraction)[0]
    config = args.autolabel_flags.build(args)
    run = args.run_flags.build(args)
    doc = autolabel(models, scene, checkpoint, args.output, obj_ids=args.obj_id, im_ids=ids, config=config,
                    synth_folders=args.synth or (), relative_poses=run.relative_poses, progress=not args.quiet,
                    train_threads=args.threads or os.cpu_count())
    print(f"labels: {args.output / 'labels'}; fine-tuned network: {doc['model']}")
    return 0


def add_synth(sub) -> None:
    from mirefine.synth.config import FLAGS, SynthConfig
    from mirefine.synth.training_crops import synthesize

    p = sub.add_parser("synth", help="path-traced synthetic training crops with ground truth (resumable shards)")
    flags = ConfigFlags(SynthConfig)
    p.set_defaults(synth_flags=flags)
    p.add_argument("--models", required=True, type=Path, help=MODELS_HELP)
    p.add_argument("--obj-id", required=True, type=int, help=OBJ_ID_HELP)
    p.add_argument("--count", required=True, type=positive_int, help="number of crops (whole shards)")
    p.add_argument("-o", "--output", required=True, type=Path, help="output folder (shard_XXXXX.npz, synth.json)")
    for name in ("size", "spp", "shard_size"):
        flags.add(p, name, FLAGS[name], type=int)
    flags.add(p, "clutter", FLAGS["clutter"], type=int, help="other models of the dataset placed around the target")
    flags.add(p, "distractors", FLAGS["distractors"], type=int, help="photo-textured boxes placed around the target")
    p.add_argument("--backgrounds", type=Path, default=None,
                   help="background bank (.npz from `mirefine backgrounds`) texturing the table and boxes")
    flags.add(p, "smooth_shading", FLAGS["smooth_shading"], type=int)
    flags.add(p, "auto_exposure", FLAGS["auto_exposure"], type=float, nargs=2, metavar=("LOW", "HIGH"))
    for name in ("table_uv_scale", "marker_board", "clutter_spread", "on_top"):
        flags.add(p, name, FLAGS[name], type=float)
    p.add_argument("--distractor-models", type=Path, default=None,
                   help="BOP models folder of scanned objects that stand in the scenes but are never targets "
                        "(their pixels are background), e.g. ../shared/data/lm_distractors/models")
    flags.add(p, "real_distractors", FLAGS["real_distractors"], type=positive_int,
              help="how many of the --distractor-models objects stand in each layout, a random subset (none: all of them)")
    flags.add(p, "distractor_faces", FLAGS["distractor_faces"], type=positive_int)
    flags.add(p, "centre_piece", FLAGS["centre_piece"], type=int,
              help="obj_id of the --distractor-models folder that stands touching the target in every layout "
                   "(LM-O: 2, the benchvise in the middle of every frame)")
    flags.add(p, "negatives", FLAGS["negatives"], type=float,
              help="share of layouts that are hard negatives: the target put away, one of --negative-objects in its "
                   "place, the crops' mask empty (0: none)")
    flags.add(p, "negative_objects", FLAGS["negative_objects"], type=int, nargs="+", metavar="OBJ_ID",
              help="obj_ids of the clutter models that stand in for the target in a negative layout (default: any)")
    p.add_argument("--seed", type=int, default=default_of(synthesize, "seed"), help=SEED_HELP)
    add_quiet(p)
    p.set_defaults(func=cmd_synth)


def add_backgrounds(sub) -> None:
    from mirefine.synth.backgrounds import build_bank

    p = sub.add_parser("backgrounds", help="cut photographs into a background bank (.npz) for `mirefine synth`")
    p.add_argument("--images", required=True, type=Path, nargs="+", help="folders searched for jpg/png/webp images")
    p.add_argument("-o", "--output", required=True, type=Path, help="output .npz")
    p.add_argument("--size", type=positive_int, default=default_of(build_bank, "size"), help="patch side in pixels")
    p.add_argument("--per-image", type=positive_int, default=default_of(build_bank, "per_image"),
                   help="random patches cut from each image")
    p.add_argument("--seed", type=int, default=default_of(build_bank, "seed"), help=SEED_HELP)
    add_overwrite(p, "the output .npz")
    p.add_argument("--verbose", action="store_true", help="name every skipped image")
    p.set_defaults(func=cmd_backgrounds)


def add_train(sub) -> None:
    from mirefine.nets.train import FLAGS, TrainConfig

    p = sub.add_parser("train", help="train the correspondence network on `mirefine synth` shards")
    flags = ConfigFlags(TrainConfig)
    p.set_defaults(train_flags=flags)
    p.add_argument("--data", required=True, type=Path, nargs="+", help="synth folders (one per object or more)")
    p.add_argument("-o", "--output", required=True, type=Path, help="run folder (checkpoint.pt, model.pt, loss.png)")
    for name in ("steps", "batch_size"):
        flags.add(p, name, FLAGS[name], type=int)
    flags.add(p, "lr", FLAGS["lr"], type=float)
    flags.add(p, "checkpoint_every", FLAGS["checkpoint_every"], type=int)
    flags.add(p, "seed", FLAGS["seed"], type=int)
    flags.add(p, "blur_prob", FLAGS["blur_prob"], type=float)
    flags.add(p, "blur_sigma", FLAGS["blur_sigma"], type=float, nargs=2, metavar=("LOW", "HIGH"))
    for name in ("noise_std", "noise_prob", "gamma", "brightness", "contrast"):
        flags.add(p, name, FLAGS[name], type=float)
    for name in ("object_hue", "object_saturation", "object_gain", "object_blur_prob"):
        flags.add(p, name, FLAGS[name], type=float)
    for name in ("object_highlights", "object_patches"):
        flags.add(p, name, FLAGS[name], type=int)
    flags.add(p, "pretrained", "--no-pretrained", invert=True, help="random encoder init instead of ImageNet")
    p.add_argument("--models", type=Path, default=None,
                   help="BOP models folder whose models_info.json gives the symmetries (default: the one synth.json records)")
    flags.add(p, "symmetry_aware", "--no-symmetry-aware", invert=True,
              help="plain NOCS targets for symmetric objects too (default: the loss takes each crop's nearest symmetric twin)")
    p.add_argument("--init", type=Path, default=None, help="model.pt to fine-tune (keeps its network settings)")
    p.add_argument("--time-limit", type=float, default=None, metavar="MIN",
                   help="stop after this many minutes of training, writing the model (the learning rate's cosine "
                        "follows whichever of --steps and the time runs out first)")
    p.add_argument("--weights", type=non_negative, nargs="+", default=None,
                   help="sampling weight per --data folder (default: every crop equally likely)")
    p.add_argument("--no-resume", action="store_true", help="ignore an existing checkpoint")
    add_quiet(p)
    p.set_defaults(func=cmd_train)


def add_route(sub) -> None:
    p = sub.add_parser("route", help="combine networks trained for groups of objects into one checkpoint that "
                       "sends each object to its group's network")
    p.add_argument("checkpoints", type=Path, nargs="+",
                   help="model.pt files of `mirefine train` (2 or more; each object served by exactly one)")
    p.add_argument("--serves", nargs="+", default=None, metavar="IDS",
                   help="per checkpoint, in order, the comma-separated object ids it answers for, or 'all' "
                        "(default: every object each one serves; a network fine-tuned on some objects' crops "
                        "keeps all its objects, so name them)")
    p.add_argument("-o", "--output", required=True, type=Path, help="the routed checkpoint (.pt) to write")
    add_overwrite(p, "the output checkpoint")
    p.set_defaults(func=cmd_route)


def add_autolabel(sub) -> None:
    from mirefine.pipelines.autolabel import FLAGS, AutolabelConfig
    from mirefine.pipelines.refine_scene import RELATIVE_POSE_SOURCES, SceneRunConfig
    from mirefine.refine.grouping import STRATEGIES

    p = sub.add_parser("autolabel", help="label real frames by predict + multi-view refinement; fine-tune the network")
    flags, run = ConfigFlags(AutolabelConfig), ConfigFlags(SceneRunConfig)
    p.set_defaults(autolabel_flags=flags, run_flags=run)
    p.add_argument("--models", required=True, type=Path, help=MODELS_HELP)
    p.add_argument("--scene", required=True, type=Path, help="BOP scene folder with rgb/ and scene_camera.json")
    p.add_argument("--checkpoint", type=Path, default=None, help="model.pt to start from (default: bundled)")
    p.add_argument("-o", "--output", required=True, type=Path, help="new folder (labels/, crops/, train/model.pt)")
    p.add_argument("--obj-id", type=int, nargs="+", default=None, help="objects to label (default: the network's)")
    p.add_argument("--im-ids", type=int, nargs="+", default=None, help="frames to label (default: see --split-fraction)")
    p.add_argument("--split-fraction", type=non_negative, default=1.0,
                   help="label the first F of the sorted frames (the declared split A; default 1 = all)")
    p.add_argument("--synth", type=Path, nargs="+", default=None, help="synthetic crop folders mixed into fine-tuning")
    flags.add(p, "views", FLAGS["views"], type=int)
    flags.add(p, "strategy", FLAGS["strategy"], choices=STRATEGIES)
    flags.add(p, "min_iou", FLAGS["min_iou"], type=float)
    flags.add(p, "min_agreeing_views", FLAGS["min_agreeing_views"], type=int)
    flags.add(p, "steps", FLAGS["steps"], type=int)
    flags.add(p, "crops_per_instance", FLAGS["crops_per_instance"], type=int)
    run.add(p, "relative_poses", "--relative-poses", choices=RELATIVE_POSE_SOURCES)
    flags.add(p, "seed", FLAGS["seed"], type=int)
    add_quiet(p)
    p.set_defaults(func=cmd_autolabel)


def add_predict(sub) -> None:
    p = sub.add_parser("predict", help="detect and predict NOCS + mask in a scene's RGB images (no ground truth)")
    p.add_argument("--models", required=True, type=Path, help=MODELS_HELP)
    p.add_argument("--scene", required=True, type=Path, help=SCENE_HELP)
    p.add_argument("--obj-id", required=True, type=int, help=OBJ_ID_HELP)
    p.add_argument("--checkpoint", type=Path, nargs="+", action=CheckpointPaths, default=None,
                   help="model.pt of `mirefine train` (default: bundled; several: their ensemble)")
    p.add_argument("--im-ids", type=int, nargs="+", default=None, help="only these images (default: all)")
    add_overwrite(p, "prediction files of an earlier run (default: kept and reused)")
    add_quiet(p)
    p.add_argument("-o", "--output", type=Path, default=None, help="prediction folder (default SCENE/pred)")
    add_predict_options(p)
    p.set_defaults(func=cmd_predict)
