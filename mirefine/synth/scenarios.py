"""Seeded synthetic multi-view scenarios: cameras around an object, rendered ground-truth NOCS
and masks, and predictions corrupted the way a correspondence network errs.

Used by the tests, the demo and the benchmarks. Everything is in the model's units (mm for BOP
models); images are full-size (640x480 with LM-O's intrinsics by default). A scenario holds
arrays; :func:`mirefine.refine.types.views_from_arrays` turns them into the refiner's views.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras, Intrinsics, look_at
from mirefine.core.rotations import random_direction, random_rotation
from mirefine.models import ObjectModel

#: LM-O's intrinsics (fx != fy), 640x480.
LMO_INTRINSICS = Intrinsics(572.4114, 573.57043, 325.2611, 242.04899, 640, 480)


@dataclass(frozen=True)
class CameraRig:
    """Where the cameras are.

    Attributes:
        views: number of cameras.
        distance: ``(min, max)`` camera-to-object distance in model units.
        spread_deg: the viewing directions lie within this angle of a random mean direction
            (a person walking around a table sees the object from a cone of directions).
        elevation_deg: ``(min, max)`` elevation of the mean direction above the object's xy plane.
        look_jitter: the cameras look at a point this far (fraction of the diameter) from the
            object's centre, so the object is not always in the image centre.
        intrinsics: every camera's intrinsics.
    """

    views: int = 4
    distance: tuple = (450.0, 800.0)
    spread_deg: float = 70.0
    elevation_deg: tuple = (10.0, 80.0)
    look_jitter: float = 0.3
    intrinsics: Intrinsics = LMO_INTRINSICS


@dataclass(frozen=True)
class Corruption:
    """How the predictions deviate from the truth (a network's typical errors).

    Attributes:
        noise: per-pixel Gaussian NOCS noise, std in model units.
        smooth_noise: amplitude of a smooth (low-frequency) NOCS distortion, model units.
        blobs: number of outlier blobs (discs of wrong NOCS) per view.
        blob_radius: blob radius as a fraction of the mask's size.
        occlusion: fraction of the mask's box covered by a random occluder (mask pixels removed).
        mask_dilate, mask_erode: max pixels the mask is dilated / eroded by (random per view);
            dilated pixels take the NOCS of the nearest object pixel.
        wrong_views: number of views whose prediction is wholly wrong (rendered at a random
            other pose), at random positions among the views.
    """

    noise: float = 2.0
    smooth_noise: float = 4.0
    blobs: int = 2
    blob_radius: float = 0.12
    occlusion: float = 0.25
    mask_dilate: int = 2
    mask_erode: int = 2
    wrong_views: int = 0

    @classmethod
    def none(cls) -> "Corruption":
        return cls(0.0, 0.0, 0, 0.0, 0.0, 0, 0, 0)


@dataclass
class Scenario:
    """A generated group of views.

    Attributes:
        model: the object.
        cameras: full-image cameras; world frame = the model's frame.
        gt_poses: ``(V, 4, 4)`` true model-to-camera poses.
        gt_nocs, gt_mask: ``(V, H, W, 3)`` / ``(V, H, W)`` rendered truth (full object, no occlusion).
        pred_nocs, pred_mask: the corrupted predictions.
        wrong: indices of wholly wrong views.
    """

    model: ObjectModel
    cameras: Cameras
    gt_poses: np.ndarray
    gt_nocs: np.ndarray
    gt_mask: np.ndarray
    pred_nocs: np.ndarray
    pred_mask: np.ndarray
    wrong: list = field(default_factory=list)


def make_cameras(model: ObjectModel, rig: CameraRig, rng: np.random.Generator) -> Cameras:
    """Cameras around the model (world = model frame) per ``rig``; the object is fully in view."""
    if rig.views < 1:
        raise InputError(f"CameraRig.views must be >= 1, got {rig.views}")
    elev = np.radians(rng.uniform(*rig.elevation_deg))
    az = rng.uniform(0, 2 * np.pi)
    mean = np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
    w2c = []
    for _ in range(rig.views):
        for _attempt in range(100):
            d = _direction_in_cone(mean, np.radians(rig.spread_deg), rng)
            dist = rng.uniform(*rig.distance)
            target = model.center + rng.normal(size=3) * rig.look_jitter * model.diameter / 3
            up = (0.0, 0.0, 1.0) if abs(d[2]) < 0.95 else (0.0, 1.0, 0.0)
            T = look_at(model.center + d * dist, target, up=up)
            if _fully_visible(model, T, rig.intrinsics):
                break
        w2c.append(T)
    return Cameras((rig.intrinsics,) * rig.views, np.stack(w2c))


def _direction_in_cone(mean, half_angle, rng):
    for _ in range(1000):
        d = random_direction(rng)
        if np.arccos(np.clip(d @ mean, -1, 1)) <= half_angle:
            return d
    return mean


def _fully_visible(model, w2c, intr, border=8) -> bool:
    from mirefine.core.geometry import project_points

    corners = model.bbox_min + model.bbox_size * np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    uv = project_points(corners, w2c, intr)
    return bool(np.all(np.isfinite(uv)) and uv[:, 0].min() > border and uv[:, 1].min() > border and
                uv[:, 0].max() < intr.width - border and uv[:, 1].max() < intr.height - border)


def render_truth(model: ObjectModel, cameras: Cameras, renderer=None):
    """``(nocs (V,H,W,3), mask (V,H,W))`` of ``model`` seen by ``cameras`` (world = model frame)."""
    import torch

    from mirefine.render import MitsubaRenderer

    renderer = renderer or MitsubaRenderer(model, cameras.width, cameras.height)
    with torch.no_grad():
        out = renderer.render(np.eye(4), cameras)
    return out.nocs.numpy().astype(np.float32), out.mask.numpy() > 0.5


def corrupt(model: ObjectModel, nocs: np.ndarray, mask: np.ndarray, c: Corruption, rng: np.random.Generator):
    """One view's prediction from its true NOCS and mask (see :class:`Corruption`)."""
    import cv2

    nocs = nocs.astype(np.float64).copy()
    mask = mask.copy()
    if not mask.any():
        return nocs.astype(np.float32), mask
    size = model.bbox_size
    h, w = mask.shape
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = rows.min(), rows.max(), cols.min(), cols.max()
    extent = max(r1 - r0, c1 - c0) + 1
    # smooth distortion: a few random low-frequency waves over the object, per channel
    if c.smooth_noise > 0:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        field_ = np.zeros((h, w, 3))
        for ch in range(3):
            for _ in range(3):
                k = rng.normal(size=2) * (2 * np.pi / extent)
                field_[..., ch] += np.sin(k[0] * xx + k[1] * yy + rng.uniform(0, 2 * np.pi))
        nocs += field_ / 3.0 * c.smooth_noise * rng.uniform(0.5, 1.5) / size
    if c.noise > 0:
        nocs += rng.normal(size=nocs.shape) * c.noise / size
    # outlier blobs: wrong NOCS in discs inside the object
    for _ in range(c.blobs):
        k = rng.integers(len(rows))
        rad = max(2.0, c.blob_radius * extent * rng.uniform(0.5, 1.5))
        yy, xx = np.ogrid[0:h, 0:w]
        disc = ((yy - rows[k]) ** 2 + (xx - cols[k]) ** 2 <= rad ** 2) & mask
        nocs[disc] = rng.uniform(0, 1, size=3) + rng.normal(size=(int(disc.sum()), 3)) * 0.02
    # mask errors: dilate (new pixels take the nearest object pixel's NOCS) or erode
    if c.mask_dilate > 0 and rng.random() < 0.5:
        k = int(rng.integers(1, c.mask_dilate + 1))
        kernel = np.ones((2 * k + 1, 2 * k + 1), np.uint8)
        grown = cv2.dilate(mask.astype(np.uint8), kernel) > 0
        _, labels = cv2.distanceTransformWithLabels((~mask).astype(np.uint8), cv2.DIST_L2, 5,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
        src = np.zeros(labels.max() + 1, dtype=np.int64)
        zero_pixels = np.flatnonzero((~mask).ravel() == 0)          # object pixels, label order
        src[labels.ravel()[zero_pixels]] = zero_pixels
        new = grown & ~mask
        nocs.reshape(-1, 3)[np.flatnonzero(new.ravel())] = nocs.reshape(-1, 3)[src[labels.ravel()[new.ravel()]]]
        mask = grown
    elif c.mask_erode > 0:
        k = int(rng.integers(1, c.mask_erode + 1))
        mask = cv2.erode(mask.astype(np.uint8), np.ones((2 * k + 1, 2 * k + 1), np.uint8)) > 0
    # occluder: a random rectangle over part of the object removes mask pixels
    if c.occlusion > 0:
        side = np.sqrt(c.occlusion) * extent
        ow, oh = side * rng.uniform(0.6, 1.6), side * rng.uniform(0.6, 1.6)
        cx = rng.uniform(c0, c1)
        cy = rng.uniform(r0, r1)
        x0, x1 = int(max(0, cx - ow / 2)), int(min(w, cx + ow / 2))
        y0, y1 = int(max(0, cy - oh / 2)), int(min(h, cy + oh / 2))
        mask[y0:y1, x0:x1] = False
    nocs = np.clip(nocs, 0.0, 1.0)
    nocs[~mask] = 0.0
    return nocs.astype(np.float32), mask


def in_symmetric_frame(model: ObjectModel, nocs: np.ndarray, mask: np.ndarray, symmetry: np.ndarray) -> np.ndarray:
    """NOCS as a network may predict them for a symmetric object in the frame of ``symmetry``
    (4x4, model frame): at a pixel showing model point x it predicts ``symmetry^-1 x``."""
    S = np.linalg.inv(symmetry)
    pts = model.from_nocs(nocs.reshape(-1, 3)) @ S[:3, :3].T + S[:3, 3]
    return np.where(mask[..., None], np.clip(model.to_nocs(pts).reshape(nocs.shape), 0, 1), 0).astype(np.float32)


def make_scenario(model: ObjectModel, rig: CameraRig = CameraRig(), corruption: Corruption = Corruption(),
                  seed: int = 0, renderer=None, symmetries=None, flip_probability: float = 0.5) -> Scenario:
    """Generate a seeded scenario (cameras, truth, corrupted predictions).

    With ``symmetries`` (``(S, 4, 4)``, identity first) each view's prediction is, with
    ``flip_probability``, expressed in a random other symmetric frame, as a network trained on
    a symmetric object may do: at a pixel showing model point x it predicts ``S^-1 x``.
    """
    rng = np.random.default_rng(seed)
    cameras = make_cameras(model, rig, rng)
    gt_nocs, gt_mask = render_truth(model, cameras, renderer)
    pred_nocs = np.zeros_like(gt_nocs)
    pred_mask = np.zeros_like(gt_mask)
    wrong = sorted(rng.choice(rig.views, size=min(corruption.wrong_views, rig.views), replace=False).tolist()) \
        if corruption.wrong_views else []
    for i in range(rig.views):
        nocs, mask = gt_nocs[i], gt_mask[i]
        if i in wrong:   # a wholly wrong prediction: the object seen at a random other pose
            R = random_rotation(rng)
            T = cameras.world_to_camera[i].copy()
            c = model.center
            T_wrong = T @ np.block([[R, (c - R @ c)[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
            one = Cameras((cameras.intrinsics[i],), T_wrong[None])
            n_w, m_w = render_truth(model, one, renderer if renderer is not None and renderer.width == one.width else None)
            nocs, mask = n_w[0], m_w[0]
        if symmetries is not None and len(symmetries) > 1 and rng.random() < flip_probability:
            nocs = in_symmetric_frame(model, nocs, mask, symmetries[int(rng.integers(1, len(symmetries)))])
        pred_nocs[i], pred_mask[i] = corrupt(model, nocs, mask, corruption, rng)
    gt_poses = cameras.world_to_camera.copy()      # world = model frame
    return Scenario(model, cameras, gt_poses, gt_nocs, gt_mask, pred_nocs, pred_mask, wrong)
