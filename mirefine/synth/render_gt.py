"""Ground-truth NOCS, visible masks and depth of every annotated object of a BOP scene (``mirefine render-gt``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mirefine.core.geometry import Cameras
from mirefine.core.io import check_output_path, make_dir, save_npz
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.predictions import prediction_path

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

    from mirefine.render import MitsubaRenderer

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
