"""Tools over BOP scenes: ground-truth rendering with occlusion, camera motion from an object's
ground truth, outline overlays of pose estimates."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import Cameras, invert_rigid
from ..io import atomic_path, check_output_path, make_dir, read_json, refuse_inputs, save_npz
from .bop import BopModels, BopScene
from .predictions import prediction_path

#: Depth tolerance (mm) when deciding which object is in front at a pixel.
OCCLUSION_EPS_MM = 1e-3


def render_scene_gt(models: BopModels, scene: BopScene, out_dir, im_ids=None, face_count: int | None = None,
                    overwrite: bool = False, progress: bool = False) -> list[dict]:
    """Render NOCS, visible mask and depth of every annotated object of every image.

    Occlusion between the scene's objects is resolved per pixel from the rendered depths (the
    nearest object owns the pixel), so the visible masks are right for the objects that have
    models. Clutter without a model (e.g. LM-O scene 2's benchvise) is not rendered: it occludes
    nothing here, so the visible pixel counts exceed BOP's ``px_count_visib`` where it stands in
    front. Writes ``{im_id:06d}_{obj_id:06d}.npz`` (``nocs``, ``mask``, ``depth``) and returns
    one record per instance with both pixel counts.
    """
    import torch

    from ..render import MitsubaRenderer

    out_dir = Path(out_dir)
    inputs = [*scene.input_paths(), models.path]
    ids = scene.im_ids if im_ids is None else list(im_ids)
    paths = {(im_id, g.obj_id): check_output_path(prediction_path(out_dir, im_id, g.obj_id), overwrite, inputs,
                                                  what="render-gt output")
             for im_id in ids for g in scene.gt.get(im_id, []) if g.obj_id in models.info}   # all before any is written
    make_dir(out_dir, "render-gt output folder", inputs)
    w, h = scene.image_size
    renderers: dict = {}
    records = []
    iterator = ids
    if progress:
        from tqdm import tqdm

        iterator = tqdm(ids, desc="render-gt", unit="image")
    for im_id in iterator:
        gts = [g for g in scene.gt.get(im_id, []) if g.obj_id in models.info]
        if not gts:
            continue
        cams = Cameras.single(scene.cameras[im_id].intrinsics)
        layers = []
        for g in gts:
            if g.obj_id not in renderers:
                renderers[g.obj_id] = MitsubaRenderer(models.load(g.obj_id, face_count), w, h)
            with torch.no_grad():
                out = renderers[g.obj_id].render(g.model_to_camera, cams)
            layers.append((out.nocs[0].numpy(), out.mask[0].numpy() > 0.5, out.depth[0].numpy()))
        depth = np.stack([np.where(m, d, np.inf) for _, m, d in layers])
        front = depth.min(0)
        for g, (nocs, mask, d) in zip(gts, layers):
            visible = mask & (d <= front + OCCLUSION_EPS_MM)
            save_npz(paths[(im_id, g.obj_id)], nocs=np.where(visible[..., None], nocs, 0).astype(np.float32), mask=visible,
                     depth=np.where(visible, d, 0).astype(np.float32))
            records.append({"im_id": im_id, "obj_id": g.obj_id, "px_visible": int(visible.sum()),
                            "px_all": int(mask.sum()), "px_count_visib_bop": g.px_count_visib})
    return records


def cameras_from_gt(scene: BopScene, obj_id: int, out_dir, overwrite: bool = False) -> dict:
    """Write a copy of ``scene`` whose scene_camera.json carries the camera motion implied by
    ``obj_id``'s ground truth (world = that object's model frame: ``cam_R_w2c = cam_R_m2c``).

    Image folders are linked (symbolic links), never copied; JSON files are written anew; the
    source scene is not touched. Its ``pred/`` is not linked: predicting into the new scene would
    write through the link into the source's predictions (``refine --pred SOURCE/pred`` reads
    them). Returns how far the *other* objects' ground truths disagree
    with that motion: per object, the spread (median and max over images) of its world position
    around its median position (mm) and of its world rotation (deg).
    """
    out_dir = Path(out_dir)
    if out_dir.resolve() == scene.path.resolve():
        raise InputError(f"output {out_dir} is the input scene; refusing to write into it")
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"output {out_dir} is a file; expected a folder")
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise InputError(f"output folder {out_dir} exists and is not empty; pass --overwrite")
    gt = scene.gt_of(obj_id)
    if not gt:
        raise InputError(f"{scene.path / 'scene_gt.json'}: no ground truth of obj_id {obj_id}")
    missing = [i for i in scene.im_ids if i not in gt]
    for folder in BopScene.INPUT_FOLDERS:             # the image folders (never pred/); links replace only links
        dst = out_dir / folder
        if (scene.path / folder).is_dir() and dst.exists() and not dst.is_symlink():
            raise InputError(f"{dst} exists and is not a link; refusing to replace it")
    make_dir(out_dir, "output folder")
    cams = {}
    raw_cam = read_json(scene.path / "scene_camera.json", "scene_camera.json")
    for im_id in scene.im_ids:
        rec = dict(raw_cam[str(im_id)])
        if im_id in gt:
            T = gt[im_id].model_to_camera
            rec["cam_R_w2c"] = T[:3, :3].reshape(-1).tolist()
            rec["cam_t_w2c"] = T[:3, 3].tolist()
            cams[str(im_id)] = rec
    with atomic_path(out_dir / "scene_camera.json") as tmp:
        tmp.write_text(json.dumps(cams, indent=1))
    keep = {str(i) for i in gt}
    for name in ("scene_gt.json", "scene_gt_info.json"):
        src = scene.path / name
        if src.is_file():
            data = {k: v for k, v in read_json(src).items() if k in keep}
            with atomic_path(out_dir / name) as tmp:
                tmp.write_text(json.dumps(data, indent=1))
    if (out_dir / "pred").is_symlink():              # an older cameras-from-gt linked the source's predictions
        (out_dir / "pred").unlink()
    for folder in BopScene.INPUT_FOLDERS:
        src = scene.path / folder
        dst = out_dir / folder
        if src.is_dir():
            if dst.is_symlink() or dst.exists():
                if not dst.is_symlink():
                    raise InputError(f"{dst} exists and is not a link; refusing to replace it")
                dst.unlink()
            os.symlink(src.resolve(), dst, target_is_directory=True)
    report = {"obj_id": obj_id, "images": len(gt), "images_without_obj": missing, "others": {},
              "source_predictions": str(scene.path / "pred") if (scene.path / "pred").is_dir() else None}
    for other in scene.obj_ids():
        if other == obj_id:
            continue
        pos, rots = [], []
        for im_id, rec in scene.gt_of(other).items():
            if im_id not in gt:
                continue
            P = invert_rigid(gt[im_id].model_to_camera) @ rec.model_to_camera   # other model -> world
            pos.append(P[:3, 3])
            rots.append(P[:3, :3])
        if len(pos) < 2:
            continue
        pos = np.array(pos)
        dev = np.linalg.norm(pos - np.median(pos, axis=0), axis=1)
        R0 = rots[int(np.argmin(dev))]
        ang = [np.degrees(np.arccos(np.clip((np.trace(R0.T @ R) - 1) / 2, -1, 1))) for R in rots]
        report["others"][other] = {"images": len(pos), "position_dev_mm_median": float(np.median(dev)),
                                   "position_dev_mm_max": float(dev.max()), "rotation_dev_deg_median": float(np.median(ang)),
                                   "rotation_dev_deg_max": float(np.max(ang))}
    return report


def overlay_results(models: BopModels, scene: BopScene, estimates, out_dir, obj_ids=None, overwrite: bool = False,
                    face_count: int | None = 2000) -> list[Path]:
    """One PNG per image: model outlines of the ground truth (green) and the estimates (blue)
    on the RGB image."""
    import torch

    from ..io import save_png
    from ..render import MitsubaRenderer
    from ..viz import BLUE, GREEN, draw_outlines

    out_dir = Path(out_dir)
    inputs = [*scene.input_paths(), models.path]
    if out_dir.resolve() == scene.path.resolve():
        raise InputError(f"overlay folder {out_dir} is the input scene; choose a folder of its own")
    refuse_inputs(out_dir, inputs, "overlay folder")
    by_image: dict = {}
    for e in estimates:
        if e.scene_id == scene.scene_id and (obj_ids is None or e.obj_id in obj_ids):
            by_image.setdefault(e.im_id, []).append(e)
    if not by_image:
        present = sorted({(e.scene_id, e.obj_id) for e in estimates})
        raise InputError(f"no estimate to draw: the results hold none of scene {scene.scene_id}"
                         + (f" with obj_id in {sorted(obj_ids)}" if obj_ids is not None else "")
                         + f" (they hold (scene_id, obj_id) {present[:10] or 'none'})")
    for e in (e for group in by_image.values() for e in group):
        if e.obj_id not in models.info:
            raise InputError(f"unknown obj_id {e.obj_id} in the results: {models.path} has {sorted(models.info)}")
    paths = {im_id: check_output_path(out_dir / f"{im_id:06d}.png", overwrite, inputs, what="overlay output")
             for im_id in sorted(by_image)}                 # every one checked before the first is drawn
    w, h = scene.image_size
    renderers: dict = {}
    written = []
    for im_id in sorted(by_image):
        path = paths[im_id]
        rgb = scene.load_rgb(im_id)
        cams = Cameras.single(scene.cameras[im_id].intrinsics)
        layers = []
        gts = {g.obj_id: g for g in reversed(scene.gt.get(im_id, []))}     # first instance per object
        for e in by_image[im_id]:
            if e.obj_id not in renderers:
                renderers[e.obj_id] = MitsubaRenderer(models.load(e.obj_id, face_count), w, h)
            r = renderers[e.obj_id]
            with torch.no_grad():
                if e.obj_id in gts:
                    layers.append((r.render(gts[e.obj_id].model_to_camera, cams).mask[0].numpy() > 0.5, GREEN))
                layers.append((r.render(e.model_to_camera, cams).mask[0].numpy() > 0.5, BLUE))
        save_png(path, draw_outlines(rgb, layers, 2))
        written.append(path)
    return written
