"""The network on ground-truth crops, real frames beside held-out synthetic crops: the domain gap.

Detection is taken out of the picture: every real instance is cropped around its ground-truth
visible mask (rendered from the labels, the crop framed as ``mirefine predict`` frames a detected
box), and every synthetic crop is used as rendered. Per crop: the network's mask IoU, its median
NOCS error (mm, on the pixels both masks share; for a symmetric object against the nearest
symmetric twin of the target), whether PnP on the crop succeeds (ADD(-S) below 10% of the
diameter) and whether its rotation is turned over (a **flip**: more than :data:`FLIP_DEG` from the
truth's, and from each of its symmetric twins'; the model axis it turns about is recorded, so that
e.g. the driller's front/back confusion, a half turn about its vertical axis, is a measured
failure). The gap between the domains is the sim-to-real gap; the synthetic figures alone say how
well the network has learned its training distribution (``python -m benchmarks.domain_gap``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: A PnP rotation this far (degrees) from the truth's and its symmetric twins' is a flip.
FLIP_DEG = 120.0
AXES = ("x", "y", "z")


def nocs_twins(info) -> np.ndarray:
    """``(S, 4, 4)`` inverses of the object's symmetry transforms, identity first: a network may
    predict, at a pixel showing model point x, any ``S^-1 x`` (see :mod:`mirefine.nets.symmetry`)."""
    from mirefine.models.symmetry import symmetry_transformations

    return np.linalg.inv(symmetry_transformations(info.symmetries_discrete, info.symmetries_continuous, info.diameter))


def flip_of(R_est, R_gt, twins) -> tuple[float, str]:
    """``(angle, axis)``: the rotation error (degrees, the smallest over the symmetric ``twins``
    ``(S, 4, 4)``) and the model axis (``x``, ``y``, ``z``) nearest to the error rotation's axis."""
    import cv2

    best = None
    for S in twins:
        E = (np.asarray(R_gt, np.float64) @ np.linalg.inv(S)[:3, :3]).T @ np.asarray(R_est, np.float64)
        angle = float(np.degrees(np.arccos(np.clip((np.trace(E) - 1) / 2, -1.0, 1.0))))
        if best is None or angle < best[0]:
            axis = cv2.Rodrigues(E)[0].reshape(3)
            if angle > 170.0:                       # near a half turn Rodrigues is ill-conditioned: E ~ 2aa^T - I
                w, v = np.linalg.eigh(0.5 * (E + E.T))
                axis = v[:, int(np.argmax(w))]
            best = (angle, AXES[int(np.argmax(np.abs(axis)))])
    return best


def score_crop(model, info, predicted, K, gt_mask, gt_nocs, gt_pose, cfg):
    """``(mask IoU, median NOCS error mm or None, PnP success bool, (rotation error degrees, axis)
    or None)`` of the network's ``predicted`` ``(mask probability, NOCS)`` on one crop; ``info``:
    the object's models_info entry. For a symmetric object the NOCS and rotation errors are
    against the nearest of the target's symmetric twins (the crop's median, minimised over the
    twins)."""
    from mirefine.eval.metrics import linemod_correct
    from mirefine.init.pnp import pnp_from_nocs

    prob, nocs = predicted
    mask = prob > cfg.mask_threshold
    union = (mask | gt_mask).sum()
    iou = float((mask & gt_mask).sum() / union) if union else 0.0
    both = mask & gt_mask
    err = None
    twins = nocs_twins(info)
    if both.any():
        pred, truth = model.from_nocs(nocs[both]), model.from_nocs(gt_nocs[both])
        err = min(float(np.median(np.linalg.norm(pred - (truth @ S[:3, :3].T + S[:3, 3]), axis=1))) for S in twins)
    res = pnp_from_nocs(np.clip(nocs, 0.0, 1.0), mask, model, K)
    ok = bool(res.ok and linemod_correct(res.pose[:3, :3], res.pose[:3, 3], gt_pose[:3, :3], gt_pose[:3, 3],
                                         model.vertices, model.diameter, info.is_symmetric))
    turn = flip_of(res.pose[:3, :3], gt_pose[:3, :3], twins) if res.ok else None
    return iou, err, ok, turn


def summarize(rows: list) -> dict:
    """The mean mask IoU, the median NOCS error, the PnP success (%) and the flips (% of the
    crops, and per model axis their count) of :func:`score_crop` rows."""
    errs = [r[1] for r in rows if r[1] is not None]
    turns = [r[3] for r in rows if len(r) > 3 and r[3] is not None]
    flips = [axis for angle, axis in turns if angle > FLIP_DEG]
    return {"crops": len(rows), "mask_iou": float(np.mean([r[0] for r in rows])) if rows else None,
            "nocs_err_mm": float(np.median(errs)) if errs else None,
            "PnP": 100.0 * float(np.mean([r[2] for r in rows])) if rows else None,
            "flip": 100.0 * len(flips) / len(rows) if rows else None,
            "flip_axes": {a: flips.count(a) for a in AXES}}


def real_rows(net, models, scene, obj_id: int, gt_dir: Path, min_visible_px: int, cfg) -> list:
    """:func:`score_crop` of every real instance of ``obj_id`` with at least ``min_visible_px`` visible
    pixels, cropped around its ground-truth visible mask (``gt_dir``: :func:`render_scene_gt`'s files)
    as ``mirefine predict`` frames a detected box."""
    from mirefine.core.crop import crop_around_mask
    from mirefine.nets.inference import predict_crop

    model, info = models.load(obj_id), models.info[obj_id]
    rows = []
    for im_id, g in sorted(scene.gt_of(obj_id).items()):
        truth = np.load(gt_dir / f"{im_id:06d}_{obj_id:06d}.npz")
        if truth["mask"].sum() < min_visible_px:
            continue
        crop = crop_around_mask(truth["mask"], size=cfg.crop_size, margin=cfg.crop_margin)
        rgb = scene.load_rgb(im_id)
        rows.append(score_crop(model, info, predict_crop(net, rgb, crop, obj_id, cfg),
                               crop.intrinsics(scene.cameras[im_id].intrinsics), crop.sample(truth["mask"]),
                               crop.sample(truth["nocs"]), g.model_to_camera, cfg))
    return rows


def synth_crops(models, folder: Path, limit: int, flag: str = "--synth-val") -> tuple[int, list]:
    """``(obj_id, crops)``: up to ``limit`` crops of one ``mirefine synth`` folder (one object per
    folder) with a visible target (hard negatives and hidden targets are skipped), in shard order,
    each ``(model, info, rgb, intrinsics, mask, nocs, pose)``. ``flag`` names the folder's argument
    in the errors."""
    from mirefine.core.errors import InputError
    from mirefine.core.geometry import Intrinsics
    from mirefine.data.shards import load_shard

    shards = sorted(Path(folder).glob("shard_*.npz"))
    if not shards:
        raise InputError(f"{flag} {folder}: no shard_*.npz files (make them with `mirefine synth`)")
    crops, obj_id, loaded = [], None, {}
    for path in shards:
        sh = load_shard(path)                          # NOCS in [0, 1]
        ids = np.unique(sh["obj_id"])
        if len(ids) != 1:
            raise InputError(f"{flag} {path}: holds crops of objects {ids.tolist()}; expected one object per folder")
        obj_id = int(ids[0])
        if obj_id not in loaded:
            loaded[obj_id] = models.load(obj_id)
        size = sh["rgb"].shape[1]
        for i in range(len(sh["rgb"])):
            if len(crops) >= limit:
                return obj_id, crops
            mask = sh["mask"][i].astype(bool)
            if not mask.any():
                continue
            K = sh["K"][i]
            crops.append((loaded[obj_id], models.info[obj_id], sh["rgb"][i],
                          Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], size, size), mask, sh["nocs"][i], sh["pose"][i]))
    return obj_id, crops


def synth_rows(net, models, folder: Path, limit: int, cfg) -> tuple[int, list]:
    """``(obj_id, rows)``: :func:`score_crop` of up to ``limit`` held-out synthetic crops of one
    ``mirefine synth`` folder (:func:`synth_crops`), as stored."""
    from mirefine.nets.inference import run_network

    obj_id, crops = synth_crops(models, folder, limit)
    return obj_id, [score_crop(model, info, run_network(net, rgb, obj_id, cfg.input_noise), K, mask, nocs, pose, cfg)
                    for model, info, rgb, K, mask, nocs, pose in crops]
