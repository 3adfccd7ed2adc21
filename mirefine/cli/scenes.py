"""Commands on meshes and BOP scenes: ``render``, ``render-gt``, ``cameras-from-gt``."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from mirefine.cli.options import (
    MODELS_HELP,
    add_overwrite,
    add_quiet,
    image_size,
    numbers,
    positive_int,
)
from mirefine.core.errors import MirefineError


def _pose_from_arguments(R, t):
    """The model-to-camera pose of ``--R`` and ``--t``. A rotation copied from a dataset file (BOP's
    ``cam_R_m2c``) is accepted as the BOP reader accepts it: within ``FILE_ROTATION_ATOL`` of
    orthonormal, then projected onto the nearest rotation, with a note; beyond it the error says how
    to give one."""
    from mirefine.core.geometry import FILE_ROTATION_ATOL, nearest_rotation, rigid

    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    ortho = float(np.abs(R.T @ R - np.eye(3)).max())
    how = ("give the 9 numbers of a rotation matrix row by row, as BOP's cam_R_m2c (a rotation copied from a "
           f"dataset file is accepted up to {FILE_ROTATION_ATOL:g} and projected onto the nearest rotation)")
    if ortho > FILE_ROTATION_ATOL:
        raise MirefineError(f"--R/--t rotation is not orthonormal: max |R^T R - I| = {ortho:.3g} > {FILE_ROTATION_ATOL:g}; {how}")
    if np.linalg.det(R) <= 0:
        raise MirefineError(f"--R/--t rotation is not a proper rotation: det = {np.linalg.det(R):.4f} (a reflection?); {how}")
    if ortho > 1e-9:
        projected = nearest_rotation(R)
        print(f"note: --R is {ortho:.2g} from orthonormal (as rotations stored in files are); rendering with the nearest "
              f"rotation, {float(np.abs(projected - R).max()):.2g} from it")
        R = projected
    return rigid(R, t, "--R/--t")


def cmd_render(args) -> int:
    from mirefine.core.geometry import Cameras, Intrinsics
    from mirefine.core.io import check_output_path, save_npz
    from mirefine.models import load_model
    from mirefine.render import MitsubaRenderer
    from mirefine.render.renderer import check_image_size

    model_folder = Path(args.model).parent            # a BOP models folder is an input folder; a lone mesh's is not
    inputs = [args.model] + ([model_folder] if (model_folder / "models_info.json").is_file() else [])
    out = check_output_path(args.output, args.overwrite, inputs=inputs, what="--output")
    if out.suffix != ".npz":
        raise MirefineError(f"--output {out}: expected a file name ending in .npz")
    if args.png is not None:
        if args.png.suffix.lower() != ".png":
            raise MirefineError(f"--png {args.png}: expected a file name ending in .png")
        if args.png.resolve() == out.resolve():
            raise MirefineError(f"--png {args.png} is the --output file; give them different names")
        check_output_path(args.png, args.overwrite, inputs=inputs, what="--png")
    width, height = args.size
    try:
        check_image_size(width, height)
    except MirefineError as exc:
        raise MirefineError(f"--size {width}x{height}: {exc}") from None
    fx, fy, cx, cy = args.K
    try:
        intr = Intrinsics(fx, fy, cx, cy, width, height)
    except MirefineError as exc:
        raise MirefineError(f"--K {' '.join(f'{v:g}' for v in args.K)} / --size {width}x{height}: {exc}") from None
    pose = _pose_from_arguments(args.R, args.t)
    model = load_model(args.model, units=args.units, face_count=args.faces)
    renderer = MitsubaRenderer(model, width, height, variant=args.variant)
    t0 = time.perf_counter()
    result = renderer.render(pose, Cameras.single(intr))
    elapsed = time.perf_counter() - t0
    mask = result.mask[0].numpy() > 0.5
    nocs, depth = result.nocs[0].numpy().astype(np.float32), result.depth[0].numpy().astype(np.float32)
    save_npz(out, nocs=nocs, mask=mask, depth=depth)
    visible = int(mask.sum())
    print(f"wrote {out}: {width}x{height}, {visible} object pixels, model {model.name} "
          f"({len(model.faces)} faces, {model.units}), {1e3 * elapsed:.0f} ms")
    if args.png is not None:
        from mirefine.core.io import save_png
        from mirefine.viz.renders import render_sheet

        save_png(args.png, render_sheet(nocs, mask, depth))
        print(f"wrote {args.png}: NOCS | depth")
    if visible == 0:
        print("note: the object is not visible in this view (behind the camera or outside the image)")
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


def cmd_models_info(args) -> int:
    from mirefine.data.models_info import write_models_info

    path, info = write_models_info(args.models, overwrite=args.overwrite)
    print(f"{'obj_id':>6} {'diameter':>10} {'size x':>9} {'size y':>9} {'size z':>9}   (coordinates of the files; BOP: mm)")
    for obj_id, rec in info.items():
        print(f"{obj_id:>6} {rec['diameter']:>10.2f} {rec['size_x']:>9.2f} {rec['size_y']:>9.2f} {rec['size_z']:>9.2f}")
    print(f"wrote {path} ({len(info)} object{'s' if len(info) != 1 else ''}); no symmetries are written: add "
          "symmetries_discrete / symmetries_continuous by hand for a symmetric object (docs/evaluation.md)")
    return 0


def add_models_info(sub) -> None:
    p = sub.add_parser("models-info", help="write models_info.json (diameter, box) for a folder of obj_XXXXXX.ply meshes")
    p.add_argument("models", type=Path, help="folder of BOP-named meshes obj_XXXXXX.ply (mm)")
    add_overwrite(p, "an existing models_info.json")
    p.set_defaults(func=cmd_models_info)


def add_render(sub) -> None:
    p = sub.add_parser("render", help="render NOCS, mask and depth of a mesh at a pose to .npz")
    p.add_argument("model", type=Path, help="mesh file (PLY, OBJ, ...)")
    p.add_argument("--units", default="mm", choices=["mm", "cm", "m"], help="units of the mesh and of --t")
    p.add_argument("--K", required=True, type=numbers(4, "fx fy cx cy in pixels"), help='"fx fy cx cy"')
    p.add_argument("--size", required=True, type=image_size, help="image size WIDTHxHEIGHT")
    p.add_argument("--R", required=True, type=numbers(9, "rotation, row-major"),
                   help='model-to-camera rotation "r11 r12 ... r33" (row-major, BOP cam_R_m2c)')
    p.add_argument("--t", required=True, type=numbers(3, "translation"),
                   help='model-to-camera translation "tx ty tz" in --units (BOP cam_t_m2c)')
    p.add_argument("--faces", type=positive_int, default=None, help="decimate the mesh to about N faces first")
    p.add_argument("-o", "--output", required=True, type=Path, help="output .npz (nocs, mask, depth)")
    p.add_argument("--png", type=Path, default=None, help="also a picture: the NOCS image beside the depth image")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default llvm_ad_rgb)")
    p.set_defaults(func=cmd_render)


def add_render_gt(sub) -> None:
    p = sub.add_parser("render-gt", help="render NOCS, visible mask and depth of every annotated object")
    p.add_argument("--models", required=True, type=Path, help=MODELS_HELP)
    p.add_argument("--scene", required=True, type=Path, help="BOP scene folder with scene_camera.json and scene_gt.json")
    p.add_argument("-o", "--output", required=True, type=Path, help="folder for {im_id:06d}_{obj_id:06d}.npz")
    p.add_argument("--faces", type=positive_int, default=None, help="decimate meshes to about N faces")
    add_overwrite(p, "the output folder")
    add_quiet(p)
    p.set_defaults(func=cmd_render_gt)


def add_cameras_from_gt(sub) -> None:
    p = sub.add_parser("cameras-from-gt", help="new scene folder whose cameras follow one object's ground truth")
    p.add_argument("--scene", required=True, type=Path, help="BOP scene folder with scene_camera.json and scene_gt.json")
    p.add_argument("--obj-id", required=True, type=int, help="the object whose ground truth gives the cameras")
    p.add_argument("-o", "--output", required=True, type=Path, help="new scene folder")
    add_overwrite(p, "the new scene folder")
    p.set_defaults(func=cmd_cameras_from_gt)
