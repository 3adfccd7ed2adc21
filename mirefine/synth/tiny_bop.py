"""Tiny BOP datasets written from a synthetic scenario (for tests and examples): models, one scene, its predictions."""
from __future__ import annotations

from mirefine.models import ObjectModel
from mirefine.synth.scenarios import Scenario


def write_bop_dataset(root, model: ObjectModel, scenario: Scenario, obj_id: int = 1, scene_id: int = 1,
                      extrinsics: bool = True, mesh_path=None) -> tuple:
    """Write ``scenario`` as a tiny BOP dataset: ``root/models`` (the mesh, models_info.json),
    ``root/test/{scene_id:06d}`` (scene_camera.json with cam_K and, if ``extrinsics``,
    cam_R_w2c/cam_t_w2c; scene_gt.json) and its ``pred/`` folder with the corrupted predictions.
    Returns ``(models_dir, scene_dir)``. World = the model's frame.
    """
    import json
    from pathlib import Path

    import numpy as np
    import trimesh

    from mirefine.data.predictions import prediction_path, write_prediction

    root = Path(root)
    models_dir = root / "models"
    scene_dir = root / "test" / f"{scene_id:06d}"
    (scene_dir / "pred").mkdir(parents=True, exist_ok=True)
    models_dir.mkdir(parents=True, exist_ok=True)
    colors = None if model.colors is None else np.round(np.asarray(model.colors) * 255).astype(np.uint8)
    trimesh.Trimesh(model.vertices, model.faces, vertex_colors=colors, process=False).export(
        models_dir / f"obj_{obj_id:06d}.ply")                               # a scan's colours, as BOP's meshes have
    info = {str(obj_id): {"diameter": model.diameter,
                          **{f"min_{a}": float(model.bbox_min[i]) for i, a in enumerate("xyz")},
                          **{f"size_{a}": float(model.bbox_size[i]) for i, a in enumerate("xyz")}}}
    (models_dir / "models_info.json").write_text(json.dumps(info, indent=1))
    intr = scenario.cameras.intrinsics[0]
    (root / "camera.json").write_text(json.dumps({"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                                                  "width": intr.width, "height": intr.height, "depth_scale": 1.0}))
    cams, gts = {}, {}
    for i in range(len(scenario.cameras)):
        k = scenario.cameras.intrinsics[i]
        T = scenario.cameras.world_to_camera[i]
        cam = {"cam_K": k.matrix.reshape(-1).tolist(), "depth_scale": 1.0}
        if extrinsics:
            cam.update(cam_R_w2c=T[:3, :3].reshape(-1).tolist(), cam_t_w2c=T[:3, 3].tolist())
        cams[str(i)] = cam
        P = scenario.gt_poses[i]
        gts[str(i)] = [{"cam_R_m2c": P[:3, :3].reshape(-1).tolist(), "cam_t_m2c": P[:3, 3].tolist(), "obj_id": obj_id}]
        write_prediction(prediction_path(scene_dir / "pred", i, obj_id), scenario.pred_nocs[i], scenario.pred_mask[i])
    (scene_dir / "scene_camera.json").write_text(json.dumps(cams, indent=1))
    (scene_dir / "scene_gt.json").write_text(json.dumps(gts, indent=1))
    return models_dir, scene_dir
