"""A copy of a BOP scene whose cameras follow one object's ground truth (``mirefine cameras-from-gt``)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError, OutputExists
from mirefine.core.geometry import invert_rigid
from mirefine.core.io import atomic_path, make_dir, read_json
from mirefine.core.rotations import rotation_angle
from mirefine.data.bop import BopScene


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
        raise OutputExists(f"output folder {out_dir} exists and is not empty")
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
        ang = [np.degrees(rotation_angle(R0, R)) for R in rots]
        report["others"][other] = {"images": len(pos), "position_dev_mm_median": float(np.median(dev)),
                                   "position_dev_mm_max": float(dev.max()), "rotation_dev_deg_median": float(np.median(ang)),
                                   "rotation_dev_deg_max": float(np.max(ang))}
    return report
