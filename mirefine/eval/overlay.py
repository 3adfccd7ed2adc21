"""Outlines of pose estimates (blue) and the ground truth (green) over a scene's RGB images
(``mirefine overlay``), labelled with the image id and each estimate's ADD (ADD-S for symmetric
objects) as a percentage of the object's diameter."""
from __future__ import annotations

from pathlib import Path

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras
from mirefine.core.io import check_output_path, refuse_inputs
from mirefine.data.bop import BopModels, BopScene

CORRECT, WRONG, NEUTRAL = (90, 230, 90), (255, 90, 90), (255, 255, 255)      # caption colours (RGB)


def estimate_caption(estimate, gt, info, points, names: dict) -> tuple[str, tuple]:
    """The caption line of one estimate and its colour: its object and its error against the
    ground truth record ``gt`` (ADD, ADD-S for a symmetric object, in % of the diameter; green
    below the Linemod threshold, red above), or "no ground truth"."""
    from mirefine.eval.metrics import ADD_THRESHOLD, add, adi
    from mirefine.eval.tables import object_label

    label = object_label(estimate.obj_id, names)
    if gt is None:
        return f"{label}: no ground truth", NEUTRAL
    T = gt.model_to_camera
    error = (adi if info.is_symmetric else add)(estimate.R, estimate.t, T[:3, :3], T[:3, 3], points) / info.diameter
    metric = "ADD-S" if info.is_symmetric else "ADD"
    return f"{label}: {metric} {100 * error:.1f}% of diameter", CORRECT if error < ADD_THRESHOLD else WRONG


def overlay_results(models: BopModels, scene: BopScene, estimates, out_dir, obj_ids=None, overwrite: bool = False,
                    face_count: int | None = 2000) -> list[Path]:
    """One PNG per image: model outlines of the ground truth (green) and the estimates (blue)
    on the RGB image, and in its corner the image id and per estimate its object and error
    (ADD, or ADD-S for symmetric objects, in % of the diameter; green below the Linemod 10%,
    red above; errors use the full mesh, as ``mirefine eval``)."""
    import torch

    from mirefine.core.io import save_png
    from mirefine.eval.tables import object_names
    from mirefine.render import MitsubaRenderer
    from mirefine.viz.outlines import BLUE, GREEN, draw_outlines, labelled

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
    points: dict = {}
    names = object_names(models.path)
    written = []
    for im_id in sorted(by_image):
        path = paths[im_id]
        rgb = scene.load_rgb(im_id)
        cams = Cameras.single(scene.cameras[im_id].intrinsics)
        layers, lines, colors = [], [f"image {im_id}"], [NEUTRAL]
        gts = {g.obj_id: g for g in reversed(scene.gt.get(im_id, []))}     # first instance per object
        for e in by_image[im_id]:
            if e.obj_id not in renderers:
                renderers[e.obj_id] = MitsubaRenderer(models.load(e.obj_id, face_count), w, h)
            r = renderers[e.obj_id]
            with torch.no_grad():
                if e.obj_id in gts:
                    layers.append((r.render(gts[e.obj_id].model_to_camera, cams).mask[0].numpy() > 0.5, GREEN))
                layers.append((r.render(e.model_to_camera, cams).mask[0].numpy() > 0.5, BLUE))
            if e.obj_id in gts and e.obj_id not in points:
                points[e.obj_id] = models.load(e.obj_id).vertices
            text, color = estimate_caption(e, gts.get(e.obj_id), models.info[e.obj_id], points.get(e.obj_id), names)
            lines.append(text)
            colors.append(color)
        save_png(path, labelled(draw_outlines(rgb, layers, 2), lines, colors))
        written.append(path)
    return written
