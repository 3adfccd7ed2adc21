"""Outlines of pose estimates (blue) and the ground truth (green) over a scene's RGB images (``mirefine overlay``)."""
from __future__ import annotations

from pathlib import Path

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras
from mirefine.core.io import check_output_path, refuse_inputs
from mirefine.data.bop import BopModels, BopScene


def overlay_results(models: BopModels, scene: BopScene, estimates, out_dir, obj_ids=None, overwrite: bool = False,
                    face_count: int | None = 2000) -> list[Path]:
    """One PNG per image: model outlines of the ground truth (green) and the estimates (blue)
    on the RGB image."""
    import torch

    from mirefine.core.io import save_png
    from mirefine.render import MitsubaRenderer
    from mirefine.viz.outlines import BLUE, GREEN, draw_outlines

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
