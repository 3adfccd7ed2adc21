"""Inputs of a refinement from other sources than mirefine's own predictions: starting poses from
any estimator's BOP results CSV (:func:`starting_poses`) and object masks from elsewhere
(:func:`read_object_mask`, ``{im_id:06d}_{obj_id:06d}.png``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError, NothingToRefine
from mirefine.core.geometry import project_points, transform_points
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.results import read_results


def starting_poses(path, models: BopModels, scene: BopScene, obj_id: int, what: str = "starting poses",
                   log=print, rows=None) -> dict:
    """``{im_id: (4, 4)}`` model-to-camera poses of ``obj_id`` in ``scene`` from a BOP results CSV
    (another method's estimates; where it holds several rows for one image, the highest score
    wins and ``log`` says so). A pose that puts the object's box centre behind the camera, nearer
    than its diameter or far outside the image is implausible: such rows are left out with a note
    naming their images (a real estimator writes a few), and the file is refused when they are
    the majority of its rows of the object (a pose in another dataset's units, or placeholder
    rows). Errors start with ``what`` and the path. ``rows``: the file's rows already read
    (``read_results(path)``), for callers that take many scenes from one file."""
    if rows is None and not Path(path).is_file():
        raise InputError(f"{what} {path}: expected 'pnp' or an existing BOP results CSV; no such file")
    mine = [e for e in (read_results(path) if rows is None else rows)
            if e.obj_id == obj_id and e.scene_id == scene.scene_id]
    if not mine:
        raise NothingToRefine(f"{what} {path}: no pose of obj_id {obj_id} in scene {scene.scene_id}")
    info = models.info_of(obj_id)
    centre = (info.bbox_min + info.bbox_size / 2)[None]

    def implausible(e) -> str | None:
        """Why the pose of ``e`` cannot be a pose of the object in its image, or None."""
        if e.im_id not in scene.cameras:
            return None
        k = scene.cameras[e.im_id].intrinsics
        T = e.model_to_camera
        c = transform_points(T, centre)[0]
        u, v = project_points(centre, T, k)[0]             # NaN behind the camera
        inside = -k.width <= u <= 2 * k.width and -k.height <= v <= 2 * k.height
        if c[2] >= info.diameter and inside:
            return None
        return (f"the pose of obj_id {obj_id} in image {e.im_id} puts the object's centre at {np.round(c, 1).tolist()} "
                f"mm in the camera frame; expected it at least one diameter ({info.diameter:.0f} mm) in front of the "
                "camera and projecting near the image (translations in mm, as BOP results are)")

    init, best, several, refused, count = {}, {}, 0, [], len(mine)
    for e in mine:
        why = implausible(e)
        if why is not None:
            refused.append((e.im_id, why))
            continue
        if e.im_id in best:
            several += 1
            if e.score <= best[e.im_id]:
                continue
        init[e.im_id], best[e.im_id] = e.model_to_camera, e.score
    if refused and 2 * len(refused) > count:
        raise InputError(f"{what} {path}: {len(refused)} of its {count} rows of obj_id {obj_id} are implausible, e.g. "
                         f"{refused[0][1]}")
    if refused:
        log(f"note: {what} {path}: {len(refused)} implausible pose(s) of obj_id {obj_id} left out (images "
            f"{sorted({i for i, _ in refused})}), e.g. {refused[0][1]}")
    if several:
        log(f"note: {what} {path} holds {several} more row(s) of obj_id {obj_id} for an image already given; per image "
            "the row with the highest score is used")
    if not init:
        raise NothingToRefine(f"{what} {path}: no plausible pose of obj_id {obj_id} in scene {scene.scene_id}")
    return init


def carried_over(rows, estimates, scene_ids, obj_ids) -> list:
    """The rows of a starting-pose CSV (``rows``, :func:`mirefine.data.results.read_results`) of the
    scenes ``scene_ids`` and objects ``obj_ids`` whose (scene, image, object) has no pose in
    ``estimates``, unchanged (per (scene, image, object) its highest-scored row): what a refinement
    writes for the images it could not place in a group, so that its CSV holds every input row's
    ids (a drop-in replacement of the input)."""
    have = {(e.scene_id, e.im_id, e.obj_id) for e in estimates}
    scene_ids, obj_ids = set(scene_ids), set(obj_ids)
    best = {}
    for e in rows:
        key = (e.scene_id, e.im_id, e.obj_id)
        if e.scene_id in scene_ids and e.obj_id in obj_ids and key not in have:
            if key not in best or e.score > best[key].score:
                best[key] = e
    return [best[k] for k in sorted(best)]


def object_mask_path(masks_dir, im_id: int, obj_id: int) -> Path:
    """Where ``--masks`` keeps an object mask from elsewhere: ``{im_id:06d}_{obj_id:06d}.png``."""
    return Path(masks_dir) / f"{im_id:06d}_{obj_id:06d}.png"


def read_object_mask(masks_dir, im_id: int, obj_id: int, image_size) -> np.ndarray | None:
    """The object mask of ``im_id`` in ``masks_dir`` (nonzero = object), None where there is none;
    a mask of another size than the scene's images is refused, naming the file."""
    import cv2

    path = object_mask_path(masks_dir, im_id, obj_id)
    if not path.is_file():
        return None
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: not a readable image (expected a PNG object mask, nonzero = object)")
    if img.ndim == 3:
        img = img.max(axis=2)
    if (img.shape[1], img.shape[0]) != tuple(image_size):
        raise InputError(f"{path}: mask is {img.shape[1]}x{img.shape[0]} but the scene's images are "
                         f"{image_size[0]}x{image_size[1]}")
    return img > 0
