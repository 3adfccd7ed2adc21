"""Command-line interface: ``mirefine <command> ...`` (``mirefine --help`` lists them)."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from mirefine.core.errors import MirefineError


# ----------------------------------------------------------------------------- parsing
def _numbers(count: int, what: str):
    def parse(text: str) -> np.ndarray:
        parts = text.replace(",", " ").split()
        try:
            values = np.array([float(p) for p in parts], dtype=np.float64)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {count} numbers ({what}), got {text!r}") from None
        if len(values) != count:
            raise argparse.ArgumentTypeError(f"expected {count} numbers ({what}), got {len(values)}: {text!r}")
        if not np.all(np.isfinite(values)):
            raise argparse.ArgumentTypeError(f"expected finite numbers ({what}), got {text!r}")
        return values
    return parse


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be > 0, got {text!r}")
    return w, h


class CheckpointPaths(argparse.Action):
    """``--checkpoint P [P ...]``: one path stays a ``Path``; several become a list, whose networks
    predict as one ensemble (:mod:`mirefine.nets.ensemble`)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values[0] if len(values) == 1 else list(values))


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


# ---------------------------------------------------------------------------- commands
def cmd_render(args) -> int:
    from mirefine.core.geometry import Cameras, Intrinsics, rigid
    from mirefine.core.io import check_output_path, save_npz
    from mirefine.models import load_model
    from mirefine.render import MitsubaRenderer

    model_folder = Path(args.model).parent            # a BOP models folder is an input folder; a lone mesh's is not
    inputs = [args.model] + ([model_folder] if (model_folder / "models_info.json").is_file() else [])
    out = check_output_path(args.output, args.overwrite, inputs=inputs, what="--output")
    if out.suffix != ".npz":
        raise MirefineError(f"--output {out}: expected a file name ending in .npz")
    width, height = args.size
    fx, fy, cx, cy = args.K
    try:
        intr = Intrinsics(fx, fy, cx, cy, width, height)
    except MirefineError as exc:
        raise MirefineError(f"--K {' '.join(f'{v:g}' for v in args.K)} / --size {width}x{height}: {exc}") from None
    pose = rigid(args.R, args.t, "--R/--t")
    model = load_model(args.model, units=args.units, face_count=args.faces)
    renderer = MitsubaRenderer(model, width, height, variant=args.variant)
    t0 = time.perf_counter()
    result = renderer.render(pose, Cameras.single(intr))
    elapsed = time.perf_counter() - t0
    mask = result.mask[0].numpy() > 0.5
    save_npz(out, nocs=result.nocs[0].numpy().astype(np.float32), mask=mask,
             depth=result.depth[0].numpy().astype(np.float32))
    visible = int(mask.sum())
    print(f"wrote {out}: {width}x{height}, {visible} object pixels, model {model.name} "
          f"({len(model.faces)} faces, {model.units}), {1e3 * elapsed:.0f} ms")
    if visible == 0:
        print("note: the object is not visible in this view (behind the camera or outside the image)")
    return 0


def cmd_demo(args) -> int:
    from mirefine.pipelines.demo import run_demo
    from mirefine.refine.config import RefineConfig

    run_demo(args.output, views=args.views, seed=args.seed, overwrite=args.overwrite,
             config=RefineConfig(iterations=args.iters))
    return 0


def _refine_outputs(args, scene) -> tuple[Path, Path]:
    """``refine``'s results CSV and the report beside it, checked before any work: neither may
    replace an input (the scene's files and images, the predictions, ``--init``)."""
    from mirefine.core.io import check_output_path

    inputs = [*scene.input_paths(), args.pred if args.pred is not None else scene.path / "pred",
              None if args.init == "pnp" else args.init, args.models]
    out = check_output_path(args.output, args.overwrite, inputs=inputs, what="--output")
    if out.suffix != ".csv":
        raise MirefineError(f"--output {out}: expected a .csv file name (BOP results format)")
    return out, check_output_path(out.with_suffix(".json"), args.overwrite, inputs=inputs, what="report")


def _check_init_poses(path, init: dict, models, scene, obj_id: int) -> None:
    """Refuse starting poses that put the object's box centre behind the camera, nearer than its
    diameter or far outside the image (a pose from another dataset's units or a placeholder row)."""
    from mirefine.core.geometry import project_points, transform_points

    info = models.info_of(obj_id)
    centre = (info.bbox_min + info.bbox_size / 2)[None]
    for im_id, T in sorted(init.items()):
        if im_id not in scene.cameras:
            continue
        k = scene.cameras[im_id].intrinsics
        c = transform_points(T, centre)[0]
        u, v = project_points(centre, T, k)[0]             # NaN behind the camera
        inside = -k.width <= u <= 2 * k.width and -k.height <= v <= 2 * k.height
        if not (c[2] >= info.diameter and inside):
            raise MirefineError(f"--init {path}: the pose of obj_id {obj_id} in image {im_id} puts the object's centre "
                                f"at {np.round(c, 1).tolist()} mm in the camera frame; expected it at least one diameter "
                                f"({info.diameter:.0f} mm) in front of the camera and projecting near the image "
                                "(translations in mm, as BOP results are)")


def cmd_refine(args) -> int:
    from mirefine.core.io import atomic_path
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.results import read_results, write_results
    from mirefine.pipelines.refine_scene import refine_scene
    from mirefine.refine.config import RefineConfig

    models = BopModels(args.models)
    scene = BopScene(args.scene)
    out, report_path = _refine_outputs(args, scene)
    init = None
    if args.init != "pnp":
        if not Path(args.init).is_file():
            raise MirefineError(f"--init {args.init}: expected 'pnp' or an existing BOP results CSV; no such file")
        init = {e.im_id: e.model_to_camera for e in read_results(args.init) if e.obj_id == args.obj_id
                and e.scene_id == scene.scene_id}
        if not init:
            raise MirefineError(f"--init {args.init}: no pose of obj_id {args.obj_id} in scene {scene.scene_id}")
        _check_init_poses(args.init, init, models, scene, args.obj_id)
    if args.command == "refine" and args.checkpoint is not None and not args.group_detect:
        raise MirefineError("--checkpoint is used only by --group-detect (the multi-view detection); add "
                            "--group-detect or leave --checkpoint out")
    try:
        config = RefineConfig(iterations=args.iters, lr_rotation=args.lr_rot, lr_translation=args.lr_trans,
                              render_size=args.crop_size, backend=args.backend, joint_init=not args.no_joint_init)
    except MirefineError as exc:                 # name the flag, not the RefineConfig field
        text = str(exc)
        for field_name, flag in (("RefineConfig.lr_rotation", "--lr-rot"), ("RefineConfig.lr_translation", "--lr-trans"),
                                 ("render_size", "--crop-size"), ("iterations", "--iters")):
            text = text.replace(field_name, flag)
        raise MirefineError(text) from None
    detector = None
    if args.group_detect:
        from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT, load_network
        from mirefine.nets.group_detect import GroupDetector

        diameter = models.info_of(args.obj_id).diameter
        net = load_network(args.checkpoint or BUNDLED_CHECKPOINT, obj_id=args.obj_id)
        detector = GroupDetector(net, args.obj_id, diameter, scene.load_rgb)
    t0 = time.perf_counter()
    estimates, reports = refine_scene(models, scene, args.obj_id, views=args.views, strategy=args.strategy,
                                      seed=args.seed, config=config, pred_dir=args.pred, init_poses=init,
                                      relative_poses=args.relative_poses, rel_noise_rot=args.rel_noise_rot,
                                      rel_noise_trans=args.rel_noise_trans, group_detector=detector, im_ids=args.im_ids,
                                      progress=not args.quiet, log=lambda m: print(m, file=sys.stderr))
    write_results(out, estimates, overwrite=args.overwrite)
    doc = {"models": str(args.models), "scene": str(args.scene), "obj_id": args.obj_id, "views": args.views,
           "strategy": args.strategy, "seed": args.seed, "backend": args.backend, "init": args.init,
           "rel_noise_rot_deg": args.rel_noise_rot, "rel_noise_trans_frac": args.rel_noise_trans,
           "config": {"backend": config.backend, "iterations": config.iterations, "lr_rotation": config.lr_rotation,
                      "lr_translation": config.lr_translation, "render_size": config.render_size,
                      "joint_init": config.joint_init, "group_detect": bool(args.group_detect)},
           "groups": [r.to_json() for r in reports]}
    with atomic_path(report_path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
    times = [r.time_s for r in reports]
    print(f"wrote {out} ({len(estimates)} estimates, {len(reports)} groups) and {report_path}; "
          f"refinement {np.median(times):.2f} s per group (median), total {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_eval(args) -> int:
    from mirefine.core.io import atomic_path, check_output_path
    from mirefine.data.bop import BopModels, BopScene, load_targets
    from mirefine.data.results import read_results
    from mirefine.eval.scores import (
        compute_errors,
        split_by_visibility,
        summarize,
        targets_for,
        write_errors,
    )

    if not 0.0 <= args.visib_gt_min <= 1.0:
        raise MirefineError(f"--visib-gt-min must be in [0, 1] (BOP 2019: 0.1), got {args.visib_gt_min}")
    models = BopModels(args.models)
    scene = BopScene(args.scene)
    targets = load_targets(args.targets) if args.targets else None
    inputs = [*args.results, args.targets, *scene.input_paths(), models.path]
    for path, what in ((args.output, "--output"), (args.plot, "--plot")):
        if path:
            check_output_path(path, args.overwrite, inputs=inputs, what=what)
    error_paths = {}
    if args.errors:
        error_paths = {p: Path(args.errors) if len(args.results) == 1 else
                       Path(args.errors).with_name(f"{Path(args.errors).stem}_{Path(p).stem}.csv") for p in args.results}
        if len(set(error_paths.values())) < len(error_paths):
            raise MirefineError(f"--errors {args.errors}: results files with the same name would share one errors "
                                f"file ({', '.join(str(p) for p in args.results)}); give them different names")
        for p in error_paths.values():              # all checked before the first is written
            check_output_path(p, args.overwrite, inputs=inputs, what="--errors")
    evaluations = {}
    for path in args.results:
        estimates = read_results(path)
        if not estimates:
            raise MirefineError(f"{path}: no estimate in the results file (only its header)")
        kept, dropped = split_by_visibility(scene, targets_for(scene, estimates, targets), args.visib_gt_min)
        rows = compute_errors(models, scene, estimates, pairs=kept)
        if dropped:                 # per results file: without --targets its objects choose its targets
            print(f"note: {path}: {len(dropped)} target(s) less than {args.visib_gt_min:g} visible (scene_gt_info's "
                  f"visib_fract) are left out, as BOP does (--visib-gt-min 0 keeps them): "
                  + ", ".join(f"im {i} obj {o}" for i, o in dropped[:5]) + (" ..." if len(dropped) > 5 else ""))
        if not rows:
            raise MirefineError(f"nothing to evaluate: no target of scene {scene.scene_id} is left "
                                f"({'--targets ' + str(args.targets) if args.targets else scene.path / 'scene_gt.json'}"
                                + (f"; {len(dropped)} left out by --visib-gt-min {args.visib_gt_min:g}" if dropped else "")
                                + ")")
        if not any(r.has_estimate for r in rows):
            print(f"note: {path} holds no estimate for any target of scene {scene.scene_id} "
                  f"(its rows are for scene(s) {sorted({e.scene_id for e in estimates}) or 'none'}); every target fails")
        evaluations[path] = summarize(rows, models, has_vsd=scene.has_depth())
        if args.errors:
            print(f"wrote {write_errors(error_paths[path], rows, args.overwrite)}")
    names = [Path(p).stem for p in args.results]
    if len(set(names)) < len(names):                # same file names in different folders: tell the columns apart
        names = [str(p) for p in args.results]
    objs = sorted({o for ev in evaluations.values() for o in ev.per_object})
    any_ev = next(iter(evaluations.values()))
    print(f"scene {scene.scene_id}: {len(any_ev.rows)} targets; success = ADD (ADD-S for symmetric objects) "
          "< 10% of the diameter, in %")
    col = max(12, max(len(n) for n in names) + 1)
    print(f"{'object':<10}" + "".join(f"{n:>{col}}" for n in names))
    for o in objs:
        metric = any_ev.per_object.get(o, {}).get("metric", "ADD")
        print(f"{o:>3} {metric:<6}" + "".join(
            f"{evaluations[p].per_object[o]['add_pct']:>{col}.1f}" if o in evaluations[p].per_object else f"{'-':>{col}}"
            for p in args.results))
    print(f"{'mean':<10}" + "".join(f"{evaluations[p].mean['add_pct']:>{col}.1f}" for p in args.results))
    for key, label in (("ar_mssd", "AR_MSSD"), ("ar_mspd", "AR_MSPD"), ("ar_vsd", "AR_VSD"), ("ar", "AR")):
        print(f"{label:<10}" + "".join(f"{evaluations[p].mean[key]:>{col}.3f}" if evaluations[p].mean.get(key) is not None
                                       else f"{'n/a':>{col}}" for p in args.results))
    if not any_ev.has_vsd:
        print(f"note: {scene.path} has no depth images, so VSD and AR (= mean of VSD, MSSD, MSPD recalls) cannot be "
              "computed; AR_MSSD and AR_MSPD are reported")
    if args.output:
        doc = {"scene": str(args.scene), "models": str(args.models),
               "results": {str(p): {"per_object": {str(k): v for k, v in ev.per_object.items()}, "mean": ev.mean,
                                    "has_vsd": ev.has_vsd} for p, ev in evaluations.items()}}
        with atomic_path(args.output) as tmp:
            tmp.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.output}")
    if args.plot:
        from mirefine.viz.plots import plot_bars

        plot_bars(args.plot, {n: {str(o): ev.per_object[o]["add_pct"] for o in ev.per_object}
                              for n, ev in zip(names, evaluations.values())},
                  "ADD(-S) success (%)", f"scene {scene.scene_id}")
        print(f"wrote {args.plot}")
    return 0


def cmd_render_gt(args) -> int:
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.synth.render_gt import render_scene_gt

    models = BopModels(args.models)
    scene = BopScene(args.scene)
    records = render_scene_gt(models, scene, args.output, face_count=args.faces, overwrite=args.overwrite,
                              progress=not args.quiet)
    gaps = [(r["px_visible"] - r["px_count_visib_bop"]) / max(r["px_count_visib_bop"], 1)
            for r in records if r["px_count_visib_bop"]]
    print(f"wrote {len(records)} files to {args.output}")
    if gaps:
        gaps = np.array(gaps)
        print(f"visible pixels vs scene_gt_info px_count_visib: median {100 * np.median(gaps):+.1f}%, "
              f"90th percentile {100 * np.quantile(gaps, 0.9):+.1f}% (clutter without a model is not rendered, so it "
              "occludes nothing here)")
    return 0


def cmd_cameras_from_gt(args) -> int:
    from mirefine.data.bop import BopScene
    from mirefine.data.cameras_from_gt import cameras_from_gt

    report = cameras_from_gt(BopScene(args.scene), args.obj_id, args.output, args.overwrite)
    print(f"wrote {args.output}: camera motion from obj {args.obj_id}'s ground truth ({report['images']} images)")
    if report["images_without_obj"]:
        print(f"  images without obj {args.obj_id} left out: {report['images_without_obj']}")
    if report["source_predictions"]:
        print(f"  predictions are not linked (a predict there would write into the source's): refine the new scene "
              f"with --pred {report['source_predictions']}")
    print("  other objects' ground truth vs that motion (world position / rotation spread over the images):")
    for o, r in report["others"].items():
        print(f"    obj {o:>2}: position median {r['position_dev_mm_median']:7.1f} mm, max {r['position_dev_mm_max']:7.1f} mm; "
              f"rotation median {r['rotation_dev_deg_median']:5.1f} deg, max {r['rotation_dev_deg_max']:5.1f} deg")
    return 0


def cmd_overlay(args) -> int:
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.results import read_results
    from mirefine.eval.overlay import overlay_results

    written = overlay_results(BopModels(args.models), BopScene(args.scene), read_results(args.results), args.output,
                              obj_ids=args.obj_id, overwrite=args.overwrite)
    print(f"wrote {len(written)} overlays to {args.output} (green: ground truth, blue: estimate)")
    return 0


def cmd_synth(args) -> int:
    from mirefine.data.bop import BopModels
    from mirefine.synth.training_crops import SynthConfig, synthesize

    config = SynthConfig(size=args.size, spp=args.spp, shard_size=args.shard_size, clutter=args.clutter,
                         distractors=args.distractors, smooth_shading=args.smooth_shading,
                         auto_exposure=None if args.auto_exposure is None else tuple(args.auto_exposure),
                         table_uv_scale=args.table_uv_scale, marker_board=args.marker_board,
                         clutter_spread=args.clutter_spread, on_top=args.on_top)
    synthesize(BopModels(args.models), args.obj_id, args.count, args.output, config, seed=args.seed,
               progress=not args.quiet, backgrounds=args.backgrounds)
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


def cmd_train(args) -> int:
    from mirefine.nets.train import TrainConfig, train

    config = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                         checkpoint_every=args.checkpoint_every, pretrained=not args.no_pretrained,
                         blur_prob=args.blur_prob, blur_sigma=tuple(args.blur_sigma), noise_std=args.noise_std,
                         noise_prob=args.noise_prob, gamma=args.gamma, brightness=args.brightness,
                         contrast=args.contrast, symmetry_aware=not args.no_symmetry_aware)
    train(args.data, args.output, config, resume=not args.no_resume, progress=not args.quiet,
          init_checkpoint=args.init, folder_weights=args.weights, models_dir=args.models)
    return 0


def cmd_predict(args) -> int:
    from mirefine.core.io import check_output_dir
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.nets.predict import predict_scene

    models = BopModels(args.models)
    models.info_of(args.obj_id)
    scene = BopScene(args.scene)
    if args.output is not None:
        check_output_dir(args.output, inputs=[*scene.input_paths(), models.path], what="-o/--output")
    records = predict_scene(scene, args.obj_id, args.checkpoint, args.output, overwrite=args.overwrite,
                            progress=not args.quiet, model=models.load(args.obj_id), im_ids=args.im_ids)
    found = sum(r["box"] is not None for r in records)
    print(f"predicted obj {args.obj_id} in {len(records)} images ({found} detected) -> "
          f"{args.output or scene.path / 'pred'}")
    return 0


def cmd_pipeline(args) -> int:
    from mirefine.data.bop import BopScene
    from mirefine.data.predictions import prediction_path

    scene = BopScene(args.scene)
    _refine_outputs(args, scene)                     # refuse a bad -o before predicting for minutes
    pred_dir = args.pred if args.pred is not None else scene.path / "pred"
    ids = args.im_ids if args.im_ids else scene.im_ids
    existing = [i for i in ids if prediction_path(pred_dir, i, args.obj_id).exists()]
    if existing and not args.overwrite:
        same = ["--models", str(args.models), "--scene", str(args.scene), "--obj-id", str(args.obj_id)]
        if args.pred is not None:
            same += ["--pred", str(args.pred)]
        if not args.no_group_detect:                  # the pipeline's default: the multi-view detection
            ckpts = args.checkpoint if isinstance(args.checkpoint, (list, tuple)) else [args.checkpoint]
            same += ["--group-detect"] + (["--checkpoint", *map(str, ckpts)] if args.checkpoint else [])
        if args.im_ids:
            same += ["--im-ids", *map(str, args.im_ids)]
        raise MirefineError(f"{pred_dir} already holds predictions of obj_id {args.obj_id} ({len(existing)} images, "
                            f"e.g. {prediction_path(pred_dir, existing[0], args.obj_id).name}). To refine them again: "
                            f"mirefine refine {' '.join(same)} -o OUT.csv (and your --views/--strategy/--seed); "
                            "to predict anew, pass --overwrite or another --pred folder")
    pred_args = argparse.Namespace(models=args.models, scene=args.scene, obj_id=args.obj_id, checkpoint=args.checkpoint,
                                   output=args.pred, overwrite=args.overwrite, quiet=args.quiet, im_ids=args.im_ids)
    cmd_predict(pred_args)
    args.group_detect = not args.no_group_detect
    return cmd_refine(args)


def cmd_autolabel(args) -> int:
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT
    from mirefine.pipelines.autolabel import AutolabelConfig, autolabel, declared_split

    models = BopModels(args.models)
    scene = BopScene(args.scene)
    checkpoint = args.checkpoint or BUNDLED_CHECKPOINT
    if args.split_fraction > 1:
        raise MirefineError(f"--split-fraction must be in (0, 1], got {args.split_fraction}")
    ids = args.im_ids if args.im_ids else declared_split(scene.im_ids, args.split_fraction)[0]
    config = AutolabelConfig(views=args.views, strategy=args.strategy, seed=args.seed, min_iou=args.min_iou,
                             min_agreeing_views=args.min_agreeing_views, steps=args.steps,
                             crops_per_instance=args.crops_per_instance)
    doc = autolabel(models, scene, checkpoint, args.output, obj_ids=args.obj_id, im_ids=ids, config=config,
                    synth_folders=args.synth or (), relative_poses=args.relative_poses, progress=not args.quiet,
                    train_threads=args.threads or os.cpu_count())
    print(f"labels: {args.output / 'labels'}; fine-tuned network: {doc['model']}")
    return 0


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not np.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


# ------------------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mirefine", description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=_positive_int, default=None,
                        help="torch threads (default 1 beside Dr.Jit's rendering; every core for `train`)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("render", help="render NOCS, mask and depth of a mesh at a pose to .npz")
    p.add_argument("model", type=Path, help="mesh file (PLY, OBJ, ...)")
    p.add_argument("--units", default="mm", choices=["mm", "cm", "m"], help="units of the mesh and of --t")
    p.add_argument("--K", required=True, type=_numbers(4, "fx fy cx cy in pixels"), help='"fx fy cx cy"')
    p.add_argument("--size", required=True, type=_size, help="image size WIDTHxHEIGHT")
    p.add_argument("--R", required=True, type=_numbers(9, "rotation, row-major"),
                   help='model-to-camera rotation "r11 r12 ... r33" (row-major, BOP cam_R_m2c)')
    p.add_argument("--t", required=True, type=_numbers(3, "translation"),
                   help='model-to-camera translation "tx ty tz" in --units (BOP cam_t_m2c)')
    p.add_argument("--faces", type=_positive_int, default=None, help="decimate the mesh to about N faces first")
    p.add_argument("-o", "--output", required=True, type=Path, help="output .npz (nocs, mask, depth)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default llvm_ad_rgb)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("demo", help="refine the bundled object from 4 synthetic noisy views; pictures and a table")
    p.add_argument("-o", "--output", type=Path, default=Path("mirefine-demo"), help="output folder")
    p.add_argument("--views", type=_positive_int, default=4)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--iters", type=_positive_int, default=50)
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("refine", help="multi-view refinement of one object through a BOP scene")
    p.add_argument("--models", required=True, type=Path, help="BOP models folder (obj_XXXXXX.ply, models_info.json)")
    p.add_argument("--scene", required=True, type=Path, help="BOP scene folder (scene_camera.json, ...)")
    p.add_argument("--obj-id", required=True, type=int)
    p.add_argument("--pred", type=Path, default=None, help="prediction folder (default SCENE/pred)")
    p.add_argument("--im-ids", type=int, nargs="+", default=None, help="only these images (default: all)")
    p.add_argument("--views", type=_positive_int, default=4, help="views per group")
    p.add_argument("--strategy", default="random", choices=["closest", "random", "furthest"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--init", default="pnp", help="'pnp' (default) or a BOP results CSV with initial poses")
    p.add_argument("--relative-poses", default="auto", choices=["auto", "extrinsics", "gt"],
                   help="camera motion: scene extrinsics, or the object's ground truth (paper protocol)")
    p.add_argument("--rel-noise-rot", type=_fraction, default=0.0, metavar="DEG", help="relative-pose rotation noise")
    p.add_argument("--rel-noise-trans", type=_fraction, default=0.0, metavar="FRAC",
                   help="relative-pose translation noise, fraction of the diameter")
    p.add_argument("--backend", default="mitsuba", choices=["mitsuba", "softras"],
                   help="renderer: Mitsuba 3 (default) or the PyTorch soft-rasterizer baseline")
    p.add_argument("--iters", type=_positive_int, default=50)
    p.add_argument("--no-joint-init", action="store_true",
                   help="start only from the views' own PnP poses (the paper), not also from the joint multi-view PnP")
    p.add_argument("--group-detect", action="store_true",
                   help="also vote the object's centre from the views' detection heatmaps and offer each view's "
                        "crop around it to the joint PnP (needs the network: --checkpoint)")
    p.add_argument("--checkpoint", type=Path, nargs="+", action=CheckpointPaths, default=None,
                   help="network for --group-detect's crops (default: the bundled one; several: their ensemble)")
    p.add_argument("--lr-rot", type=_fraction, default=0.02)
    p.add_argument("--lr-trans", type=_fraction, default=0.01, help="in diameters per step")
    p.add_argument("--crop-size", type=_positive_int, default=128)
    p.add_argument("-o", "--output", required=True, type=Path, help="results CSV (report beside it as .json)")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_refine)

    p = sub.add_parser("eval", help="score results CSV(s) against a BOP scene: ADD(-S), MSSD, MSPD, VSD, AR")
    p.add_argument("--models", required=True, type=Path, help="models folder whose vertices the errors use")
    p.add_argument("--scene", required=True, type=Path)
    p.add_argument("--results", required=True, type=Path, nargs="+", help="one or more BOP results CSVs")
    p.add_argument("--targets", type=Path, default=None, help="BOP targets JSON (default: all annotated instances)")
    p.add_argument("--errors", type=Path, default=None, help="per-estimate errors CSV")
    p.add_argument("--visib-gt-min", type=float, default=0.1,
                   help="leave out targets less visible than this (scene_gt_info's visib_fract; BOP 2019: 0.1; 0 keeps all)")
    p.add_argument("-o", "--output", type=Path, default=None, help="summary JSON")
    p.add_argument("--plot", type=Path, default=None, help="bar plot PNG of ADD(-S) per object")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("render-gt", help="render NOCS, visible mask and depth of every annotated object")
    p.add_argument("--models", required=True, type=Path)
    p.add_argument("--scene", required=True, type=Path)
    p.add_argument("-o", "--output", required=True, type=Path, help="folder for {im_id:06d}_{obj_id:06d}.npz")
    p.add_argument("--faces", type=_positive_int, default=None, help="decimate meshes to about N faces")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_render_gt)

    p = sub.add_parser("cameras-from-gt", help="new scene folder whose cameras follow one object's ground truth")
    p.add_argument("--scene", required=True, type=Path)
    p.add_argument("--obj-id", required=True, type=int)
    p.add_argument("-o", "--output", required=True, type=Path)
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_cameras_from_gt)

    p = sub.add_parser("synth", help="path-traced synthetic training crops with ground truth (resumable shards)")
    p.add_argument("--models", required=True, type=Path)
    p.add_argument("--obj-id", required=True, type=int)
    p.add_argument("--count", required=True, type=_positive_int, help="number of crops (whole shards)")
    p.add_argument("-o", "--output", required=True, type=Path, help="output folder (shard_XXXXX.npz, synth.json)")
    p.add_argument("--size", type=_positive_int, default=128)
    p.add_argument("--spp", type=_positive_int, default=16)
    p.add_argument("--shard-size", type=_positive_int, default=50)
    p.add_argument("--clutter", type=int, default=3, help="other models placed around the target")
    p.add_argument("--distractors", type=int, default=0, help="photo-textured boxes placed around the target")
    p.add_argument("--backgrounds", type=Path, default=None,
                   help="background bank (.npz from `mirefine backgrounds`) texturing the table and boxes")
    p.add_argument("--smooth-shading", type=int, default=0,
                   help="Laplacian passes smoothing the scans' shading normals and colours (0: as scanned)")
    p.add_argument("--auto-exposure", type=float, nargs=2, default=None, metavar=("LOW", "HIGH"),
                   help="scale each render so its 99th-percentile luminance lands in [LOW, HIGH] (linear)")
    p.add_argument("--table-uv-scale", type=float, default=6.0, help="repeats of the table photograph over the table")
    p.add_argument("--marker-board", type=float, default=0.0,
                   help="share of layouts whose table is a procedural board of ArUco markers (0: photographs only)")
    p.add_argument("--clutter-spread", type=float, default=1.0,
                   help="scale of the clutter's random distance from the target (smaller: tighter, more occlusion)")
    p.add_argument("--on-top", type=float, default=0.0,
                   help="share of layouts in which one neighbour rests on the target's top (0: none)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("backgrounds", help="cut photographs into a background bank (.npz) for `mirefine synth`")
    p.add_argument("--images", required=True, type=Path, nargs="+", help="folders searched for jpg/png/webp images")
    p.add_argument("-o", "--output", required=True, type=Path, help="output .npz")
    p.add_argument("--size", type=_positive_int, default=256, help="patch side in pixels")
    p.add_argument("--per-image", type=_positive_int, default=6, help="random patches cut from each image")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--verbose", action="store_true", help="name every skipped image")
    p.set_defaults(func=cmd_backgrounds)

    p = sub.add_parser("train", help="train the correspondence network on `mirefine synth` shards")
    p.add_argument("--data", required=True, type=Path, nargs="+", help="synth folders (one per object or more)")
    p.add_argument("-o", "--output", required=True, type=Path, help="run folder (checkpoint.pt, model.pt, loss.png)")
    p.add_argument("--steps", type=_positive_int, default=4000)
    p.add_argument("--batch-size", type=_positive_int, default=16)
    p.add_argument("--lr", type=_fraction, default=1e-3)
    p.add_argument("--checkpoint-every", type=_positive_int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--blur-prob", type=_fraction, default=0.3, help="share of crops blurred (augmentation)")
    p.add_argument("--blur-sigma", type=float, nargs=2, default=[0.5, 1.5], metavar=("LOW", "HIGH"),
                   help="range of the blur's sigma in px")
    p.add_argument("--noise-std", type=_fraction, default=0.02, help="std of the added noise (images in [0, 1])")
    p.add_argument("--noise-prob", type=_fraction, default=1.0, help="share of crops that get the noise")
    p.add_argument("--gamma", type=_fraction, default=0.0, help="random gamma amplitude (0: none)")
    p.add_argument("--brightness", type=_fraction, default=0.3, help="brightness jitter amplitude")
    p.add_argument("--contrast", type=_fraction, default=0.3, help="contrast jitter amplitude")
    p.add_argument("--no-pretrained", action="store_true", help="random encoder init instead of ImageNet")
    p.add_argument("--models", type=Path, default=None,
                   help="BOP models folder whose models_info.json gives the symmetries (default: the one synth.json records)")
    p.add_argument("--no-symmetry-aware", action="store_true",
                   help="plain NOCS targets for symmetric objects too (default: the loss takes each crop's nearest symmetric twin)")
    p.add_argument("--init", type=Path, default=None, help="model.pt to fine-tune (keeps its network settings)")
    p.add_argument("--weights", type=_fraction, nargs="+", default=None,
                   help="sampling weight per --data folder (default: every crop equally likely)")
    p.add_argument("--no-resume", action="store_true", help="ignore an existing checkpoint")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("autolabel", help="label real frames by predict + multi-view refinement; fine-tune the network")
    p.add_argument("--models", required=True, type=Path)
    p.add_argument("--scene", required=True, type=Path, help="BOP scene folder with rgb/ and scene_camera.json")
    p.add_argument("--checkpoint", type=Path, default=None, help="model.pt to start from (default: bundled)")
    p.add_argument("-o", "--output", required=True, type=Path, help="new folder (labels/, crops/, train/model.pt)")
    p.add_argument("--obj-id", type=int, nargs="+", default=None, help="objects to label (default: the network's)")
    p.add_argument("--im-ids", type=int, nargs="+", default=None, help="frames to label (default: see --split-fraction)")
    p.add_argument("--split-fraction", type=_fraction, default=1.0,
                   help="label the first F of the sorted frames (the declared split A; default 1 = all)")
    p.add_argument("--synth", type=Path, nargs="+", default=None, help="synthetic crop folders mixed into fine-tuning")
    p.add_argument("--views", type=_positive_int, default=4)
    p.add_argument("--strategy", default="random", choices=["closest", "random", "furthest"])
    p.add_argument("--min-iou", type=_fraction, default=0.5, help="mask IoU a refined view needs to become a label")
    p.add_argument("--min-agreeing-views", type=_positive_int, default=2,
                   help="views of a refinement group that must pass --min-iou for any of them to become a label")
    p.add_argument("--steps", type=_positive_int, default=600, help="fine-tuning steps")
    p.add_argument("--crops-per-instance", type=_positive_int, default=12)
    p.add_argument("--relative-poses", default="auto", choices=["auto", "extrinsics", "gt"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_autolabel)

    for name, help_ in (("predict", "detect and predict NOCS + mask in a scene's RGB images (no ground truth)"),
                        ("pipeline", "predict, then refine (= mirefine predict + mirefine refine)")):
        p = sub.add_parser(name, help=help_)
        p.add_argument("--models", required=True, type=Path)
        p.add_argument("--scene", required=True, type=Path)
        p.add_argument("--obj-id", required=True, type=int)
        p.add_argument("--checkpoint", type=Path, nargs="+", action=CheckpointPaths, default=None,
                       help="model.pt of `mirefine train` (default: bundled; several: their ensemble)")
        p.add_argument("--im-ids", type=int, nargs="+", default=None, help="only these images (default: all)")
        p.add_argument("--overwrite", action="store_true")
        p.add_argument("--quiet", action="store_true")
        if name == "predict":
            p.add_argument("-o", "--output", type=Path, default=None, help="prediction folder (default SCENE/pred)")
            p.set_defaults(func=cmd_predict)
        else:
            p.add_argument("--pred", type=Path, default=None, help="prediction folder (default SCENE/pred)")
            p.add_argument("--views", type=_positive_int, default=4)
            p.add_argument("--strategy", default="random", choices=["closest", "random", "furthest"])
            p.add_argument("--seed", type=int, default=0)
            p.add_argument("--relative-poses", default="auto", choices=["auto", "extrinsics", "gt"])
            p.add_argument("--backend", default="mitsuba", choices=["mitsuba", "softras"])
            p.add_argument("--no-group-detect", action="store_true",
                           help="do not vote the object's centre across the views (multi-view detection)")
            p.add_argument("-o", "--output", required=True, type=Path, help="results CSV")
            p.set_defaults(func=cmd_pipeline, init="pnp", rel_noise_rot=0.0, rel_noise_trans=0.0, iters=50,
                           lr_rot=0.02, lr_trans=0.01, crop_size=128, no_joint_init=False)

    p = sub.add_parser("overlay", help="draw model outlines of results (blue) and ground truth (green) on RGB")
    p.add_argument("--models", required=True, type=Path)
    p.add_argument("--scene", required=True, type=Path)
    p.add_argument("--results", required=True, type=Path)
    p.add_argument("--obj-id", type=int, nargs="*", default=None)
    p.add_argument("-o", "--output", required=True, type=Path)
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_overlay)
    for command in sub.choices.values():            # --threads also after the subcommand (mirefine eval --threads 2)
        command.add_argument("--threads", type=_positive_int, default=argparse.SUPPRESS,
                             help="torch threads (as before the subcommand)")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from mirefine.core.threads import torch_threads

    threads = args.threads
    if threads is None:
        import os

        threads = (os.cpu_count() or 1) if args.command == "train" else 1
    try:
        with torch_threads(threads):
            return args.func(args)
    except MirefineError as exc:
        print(f"mirefine {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:          # the file system refused (permissions, a full disk): say which file
        where = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f)
        print(f"mirefine {args.command}: error: {where + ': ' if where else ''}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
