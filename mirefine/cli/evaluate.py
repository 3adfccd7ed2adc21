"""Commands that score and draw results: ``eval``, ``overlay``."""
from __future__ import annotations

import json
from pathlib import Path

from mirefine.cli.options import MODELS_HELP, add_overwrite
from mirefine.core.errors import MirefineError
from mirefine.eval.scores import VISIB_GT_MIN
from mirefine.eval.tables import object_label, object_names


def _error_paths(args) -> dict:
    """Per results file its ``--errors`` CSV (one name per results file when there are several)."""
    if not args.errors:
        return {}
    paths = {p: Path(args.errors) if len(args.results) == 1 else
             Path(args.errors).with_name(f"{Path(args.errors).stem}_{Path(p).stem}.csv") for p in args.results}
    if len(set(paths.values())) < len(paths):
        raise MirefineError(f"--errors {args.errors}: results files with the same name would share one errors "
                            f"file ({', '.join(str(p) for p in args.results)}); give them different names")
    return paths


def _evaluate_file(path, args, models, scene, targets, error_path):
    from mirefine.data.results import read_results
    from mirefine.eval.scores import (
        compute_errors,
        split_by_visibility,
        summarize,
        targets_for,
        write_errors,
    )

    estimates = read_results(path)
    if not estimates:
        raise MirefineError(f"{path}: no estimate in the results file (only its header)")
    pairs = targets_for(scene, estimates, targets)
    if args.im_ids:
        wanted = set(args.im_ids)
        unknown = sorted(wanted - set(scene.gt))
        if unknown:
            raise MirefineError(f"--im-ids {unknown[:10]}: not in {scene.path / 'scene_gt.json'}")
        pairs = [(i, o) for i, o in pairs if i in wanted]
    kept, dropped = split_by_visibility(scene, pairs, args.visib_gt_min)
    rows = compute_errors(models, scene, estimates, pairs=kept)
    elsewhere = sorted({e.im_id for e in estimates if e.scene_id == scene.scene_id and e.im_id not in scene.gt})
    if elsewhere:
        print(f"warning: {path}: estimates for {len(elsewhere)} image(s) that {scene.path / 'scene_gt.json'} does not "
              f"hold are not scored: im {', '.join(map(str, elsewhere[:10]))}{' ...' if len(elsewhere) > 10 else ''}")
    missing = sum(not r.has_estimate for r in rows)
    if missing and any(r.has_estimate for r in rows):
        print(f"note: {path}: {missing} of {len(rows)} target(s) have no estimate and count as failures"
              + ("" if args.im_ids else "; --im-ids scores only the images you estimated"))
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
    if error_path is not None:
        print(f"wrote {write_errors(error_path, rows, args.overwrite)}")
    return summarize(rows, models, has_vsd=scene.has_depth())


def _print_table(evaluations: dict, names: list, scene, object_names: dict) -> None:
    objs = sorted({o for ev in evaluations.values() for o in ev.per_object})
    results = list(evaluations)
    any_ev = evaluations[results[0]]
    print(f"scene {scene.scene_id}: {len(any_ev.rows)} targets; success = ADD (ADD-S for symmetric objects) "
          "< 10% of the diameter, in %")
    col = max(12, max(len(n) for n in names) + 1)
    first = max([10, *(len(object_label(o, object_names)) + 8 for o in objs)])
    print(f"{'object':<{first}}" + "".join(f"{n:>{col}}" for n in names))
    for o in objs:
        metric = any_ev.per_object.get(o, {}).get("metric", "ADD")
        print(f"{object_label(o, object_names):<{first - 7}} {metric:<6}" + "".join(
            f"{evaluations[p].per_object[o]['add_pct']:>{col}.1f}" if o in evaluations[p].per_object else f"{'-':>{col}}"
            for p in results))
    print(f"{'mean':<{first}}" + "".join(f"{evaluations[p].mean['add_pct']:>{col}.1f}" for p in results))
    for key, label in (("ar_mssd", "AR_MSSD"), ("ar_mspd", "AR_MSPD"), ("ar_vsd", "AR_VSD"), ("ar", "AR")):
        print(f"{label:<{first}}" + "".join(f"{evaluations[p].mean[key]:>{col}.3f}" if evaluations[p].mean.get(key) is not None
                                       else f"{'n/a':>{col}}" for p in results))
    if not any_ev.has_vsd:
        print(f"note: {scene.path} has no depth images, so VSD and AR (= mean of VSD, MSSD, MSPD recalls) cannot be "
              "computed; AR_MSSD and AR_MSPD are reported")


def cmd_eval(args) -> int:
    from mirefine.core.io import atomic_path, check_output_path
    from mirefine.data.bop import BopModels, BopScene, load_targets

    if not 0.0 <= args.visib_gt_min <= 1.0:
        raise MirefineError(f"--visib-gt-min must be in [0, 1] (BOP 2019: 0.1), got {args.visib_gt_min}")
    models = BopModels(args.models)
    scene = BopScene(args.scene)
    targets = load_targets(args.targets) if args.targets else None
    inputs = [*args.results, args.targets, *scene.input_paths(), models.path]
    for path, what in ((args.output, "--output"), (args.plot, "--plot")):
        if path:
            check_output_path(path, args.overwrite, inputs=inputs, what=what)
    error_paths = _error_paths(args)
    for p in error_paths.values():              # all checked before the first is written
        check_output_path(p, args.overwrite, inputs=inputs, what="--errors")
    evaluations = {path: _evaluate_file(path, args, models, scene, targets, error_paths.get(path))
                   for path in args.results}
    names = [Path(p).stem for p in args.results]
    if len(set(names)) < len(names):                # same file names in different folders: tell the columns apart
        names = [str(p) for p in args.results]
    known = object_names(args.models)
    _print_table(evaluations, names, scene, known)
    if args.output:
        doc = {"scene": str(args.scene), "models": str(args.models),
               "results": {str(p): {"per_object": {str(k): v for k, v in ev.per_object.items()}, "mean": ev.mean,
                                    "has_vsd": ev.has_vsd} for p, ev in evaluations.items()}}
        with atomic_path(args.output) as tmp:
            tmp.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.output}")
    if args.plot:
        from mirefine.viz.plots import plot_bars

        plot_bars(args.plot, {n: {object_label(o, known): ev.per_object[o]["add_pct"] for o in sorted(ev.per_object)}
                              for n, ev in zip(names, evaluations.values())},
                  "ADD(-S) success (%)", f"scene {scene.scene_id}")
        print(f"wrote {args.plot}")
    return 0


def cmd_overlay(args) -> int:
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.results import read_results
    from mirefine.eval.overlay import overlay_results

    written = overlay_results(BopModels(args.models), BopScene(args.scene), read_results(args.results), args.output,
                              obj_ids=args.obj_id, overwrite=args.overwrite)
    print(f"wrote {len(written)} overlays to {args.output} (green: ground truth, blue: estimate)")
    return 0


def add_eval(sub) -> None:
    p = sub.add_parser("eval", help="score results CSV(s) against a BOP scene: ADD(-S), MSSD, MSPD, VSD, AR")
    p.add_argument("--models", required=True, type=Path, help="models folder whose vertices the errors use")
    p.add_argument("--scene", required=True, type=Path, help="BOP scene folder with scene_gt.json (and scene_gt_info.json)")
    p.add_argument("--results", required=True, type=Path, nargs="+", help="one or more BOP results CSVs")
    p.add_argument("--targets", type=Path, default=None, help="BOP targets JSON (default: all annotated instances)")
    p.add_argument("--im-ids", type=int, nargs="+", default=None,
                   help="score only the targets in these images (default: every image of the scene)")
    p.add_argument("--errors", type=Path, default=None, help="per-estimate errors CSV")
    p.add_argument("--visib-gt-min", type=float, default=VISIB_GT_MIN,
                   help="leave out targets less visible than this (scene_gt_info's visib_fract; BOP 2019: 0.1; 0 keeps all)")
    p.add_argument("-o", "--output", type=Path, default=None, help="summary JSON")
    p.add_argument("--plot", type=Path, default=None, help="bar plot PNG of ADD(-S) per object")
    add_overwrite(p, "the summary, errors and plot files")
    p.set_defaults(func=cmd_eval)


def add_overlay(sub) -> None:
    p = sub.add_parser("overlay", help="draw model outlines of results (blue) and ground truth (green) on RGB")
    p.add_argument("--models", required=True, type=Path, help=MODELS_HELP)
    p.add_argument("--scene", required=True, type=Path, help="BOP scene folder with rgb/ and scene_gt.json")
    p.add_argument("--results", required=True, type=Path, help="BOP results CSV to draw")
    p.add_argument("--obj-id", type=int, nargs="*", default=None, help="only these objects (default: all)")
    p.add_argument("-o", "--output", required=True, type=Path, help="folder for one PNG per image")
    add_overwrite(p, "the output folder")
    p.set_defaults(func=cmd_overlay)
