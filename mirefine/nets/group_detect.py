"""Multi-view detection: one 3D object centre voted from every view's detection heatmap.

A single view's detector (:func:`mirefine.nets.predict.detect_candidates`) must tell the object
from clutter that the network also marks; on the real LM-O frames its heatmap is often stronger on
a neighbour than on the object. The views of a group see one static object through cameras whose
relative transforms are known, so the object's centre is one 3D point ``c`` that projects onto the
object in every view at the size its depth implies, while clutter that fools one view rarely lines
up in the others. The vote:

1. **Hypotheses**: every heatmap pixel above ``seed_threshold`` (every ``seed_stride``-th) in every
   view, back-projected at ``depths`` depths spaced evenly in log between the depths at which the
   object's diameter would span ``max_diameter_fraction`` of the image's shorter side and
   ``min_diameter_px`` pixels.
2. **Evidence** of ``c`` in view ``v``: the mean heatmap probability in the square centred on
   ``c``'s projection, half-side ``box_fraction`` times the object's projected diameter (the square
   stays inside the object's silhouette, so it asks "is the object's middle here, at this scale?").
   A centre behind a camera or projecting outside its image has no evidence there.
3. **Vote**: the hypothesis with the largest evidence summed over the views; with ``hypotheses``
   > 1 also the next best ones, each ``separation`` diameters from the better ones (a static
   neighbour that the network marks more strongly wins the vote just as the object would).

Each view then gets a crop around each voted centre's projection (side: the projected diameter over
``crop_fill``, the network's training framing) and the network's prediction on it, which the
refiner offers to the joint multi-view PnP as one more candidate of that view
(:mod:`mirefine.init.multiview_pnp` picks, per view, the prediction the group agrees with).
Once the joint PnP has a pose, :meth:`GroupDetector.predict_at` crops each view again where that
pose puts the object (the refiner's re-crop, ``RefineConfig.recrop``), and the joint PnP runs once
more with those crops as further candidates.

The vote adds a candidate rather than replacing the view's own detections, and the joint PnP
decides: on some objects the vote finds the object more often than the single-view detector, on
others less (docs/networks.md, "Multi-view detection").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.core.crop import Crop
from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics


@dataclass(frozen=True)
class GroupDetectConfig:
    """Settings of the multi-view vote (see the module docstring).

    Attributes:
        seed_threshold: heatmap probability above which a pixel seeds hypotheses along its ray.
        seed_stride: every this many heatmap pixels (in rows and columns) seeds.
        depths: depth samples per seeding ray.
        min_diameter_px, max_diameter_fraction: the depth range, as the smallest projected diameter
            in image pixels and the largest as a fraction of the image's shorter side.
        box_fraction: half-side of the evidence square, as a fraction of the projected diameter.
        crop_fill: the crop's side is the projected diameter over this (the synthetic training
            crops span 0.35-0.9 of the crop with the object's diameter).
        min_views: the vote needs heatmaps of at least this many views.
        min_spread_deg: the vote (and the re-crop) need two of those views whose optical axes
            are at least this many degrees apart (0: off, the default). Views from nearly one
            direction cannot triangulate, so there the vote only finds the strongest blob, often
            a neighbouring static object; on the real frames requiring 30 degrees helped some
            objects and hurt others, on balance a loss.
        hypotheses: how many voted centres to keep, best first; each gives every view one more
            crop candidate for the joint PnP, which takes a crop only where the group agrees. A
            static neighbour that the network also marks wins the vote as the object does; more
            centres find the object more often, but the joint PnP then takes a wrong crop more
            often than it gains a right one, so the default is 1.
        separation: a kept centre is at least this many diameters from every better one.
    """

    seed_threshold: float = 0.3
    seed_stride: int = 2
    depths: int = 48
    min_diameter_px: float = 16.0
    max_diameter_fraction: float = 1.0
    box_fraction: float = 0.2
    crop_fill: float = 0.6
    min_views: int = 2
    min_spread_deg: float = 0.0
    hypotheses: int = 1
    separation: float = 1.0

    def __post_init__(self):
        if not 0.0 < self.seed_threshold < 1.0:
            raise InputError(f"GroupDetectConfig.seed_threshold must be in (0, 1), got {self.seed_threshold!r}")
        for name in ("seed_stride", "depths", "min_views", "hypotheses"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise InputError(f"GroupDetectConfig.{name} must be a positive integer, got {v!r}")
        for name in ("min_diameter_px", "max_diameter_fraction", "box_fraction", "crop_fill", "separation"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"GroupDetectConfig.{name} must be > 0, got {v!r}")
        if not (np.isfinite(self.min_spread_deg) and 0.0 <= self.min_spread_deg <= 180.0):
            raise InputError(f"GroupDetectConfig.min_spread_deg must be in [0, 180], got {self.min_spread_deg!r}")


@dataclass(frozen=True)
class GroupDetection:
    """The voted centre: ``center`` (3,) in world coordinates, ``score`` (the summed evidence),
    ``evidence`` (V,) per view, and per view the ``boxes`` ``(x0, y0, x1, y1)`` of the projected
    diameter in image pixels (None where the centre is behind the camera)."""

    center: np.ndarray
    score: float
    evidence: np.ndarray
    boxes: tuple


def heatmap_intrinsics(full: Intrinsics, heat_shape) -> np.ndarray:
    """The 3x3 camera matrix of a heatmap of ``heat_shape`` (h, w) that resamples the image of
    ``full`` (pixel centres map as ``u' = (u + 0.5) * w / W - 0.5``)."""
    h, w = int(heat_shape[0]), int(heat_shape[1])
    sx, sy = w / full.width, h / full.height
    return np.array([[full.fx * sx, 0.0, (full.cx + 0.5) * sx - 0.5],
                     [0.0, full.fy * sy, (full.cy + 0.5) * sy - 0.5],
                     [0.0, 0.0, 1.0]])


def axes_spread_deg(world_to_camera) -> float:
    """The largest angle (degrees) between two cameras' optical axes (0 for one camera)."""
    axes = np.asarray(world_to_camera, np.float64)[:, 2, :3]          # each camera's z axis in world coordinates
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    return float(np.degrees(np.arccos(np.clip((axes @ axes.T).min(), -1.0, 1.0))))


def _integral(prob: np.ndarray) -> np.ndarray:
    out = np.zeros((prob.shape[0] + 1, prob.shape[1] + 1))
    out[1:, 1:] = np.asarray(prob, np.float64).cumsum(0).cumsum(1)
    return out


def _square_mean(integral: np.ndarray, u, v, half) -> np.ndarray:
    """Mean of the heatmap over the squares centred on (u, v) of half-side ``half`` (heatmap px);
    the part of a square outside the heatmap counts as 0."""
    h, w = integral.shape[0] - 1, integral.shape[1] - 1
    r = np.round(half)
    x0 = np.clip(np.round(u - r), 0, w).astype(np.int64)
    x1 = np.clip(np.round(u + r) + 1, 0, w).astype(np.int64)
    y0 = np.clip(np.round(v - r), 0, h).astype(np.int64)
    y1 = np.clip(np.round(v + r) + 1, 0, h).astype(np.int64)
    s = integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]
    return s / (2 * r + 1) ** 2


def vote_center(heatmaps, intrinsics, world_to_camera, diameter: float,
                config: GroupDetectConfig = GroupDetectConfig()) -> GroupDetection | None:
    """The object centre that the views' heatmaps agree on best (the first of :func:`vote_centers`),
    or None."""
    found = vote_centers(heatmaps, intrinsics, world_to_camera, diameter, config)
    return found[0] if found else None


def vote_centers(heatmaps, intrinsics, world_to_camera, diameter: float,
                 config: GroupDetectConfig = GroupDetectConfig()) -> list:
    """Up to ``config.hypotheses`` object centres the views' heatmaps agree on, best first, each
    ``config.separation`` diameters from the better ones (see the module docstring).

    Args:
        heatmaps: per view a ``(h, w)`` detection probability map in [0, 1] (any resolution; it
            spans the whole image), or None for a view without one.
        intrinsics: per view the image's :class:`Intrinsics`.
        world_to_camera: ``(V, 4, 4)`` the views' cameras (units of ``diameter``).
        diameter: the object's diameter.

    Returns a list of :class:`GroupDetection`, empty when fewer than ``min_views`` views have a
    heatmap, when their optical axes span less than ``min_spread_deg``, or when no pixel seeds.
    """
    cfg = config
    V = len(heatmaps)
    w2c = np.asarray(world_to_camera, dtype=np.float64)
    if len(intrinsics) != V or w2c.shape != (V, 4, 4):
        raise InputError(f"vote_center: {V} heatmaps need {V} intrinsics and world_to_camera (V, 4, 4), got "
                         f"{len(intrinsics)} and {w2c.shape}")
    if not (np.isfinite(diameter) and diameter > 0):
        raise InputError(f"vote_center: diameter must be > 0, got {diameter!r}")
    have = [k for k in range(V) if heatmaps[k] is not None]
    for k in have:
        hm = np.asarray(heatmaps[k])
        if hm.ndim != 2 or not np.all(np.isfinite(hm)):
            raise InputError(f"vote_center: heatmap {k} must be a finite 2D map, got shape {hm.shape}")
    if len(have) < cfg.min_views or axes_spread_deg(w2c[have]) < cfg.min_spread_deg:
        return []
    mats, integrals = {}, {}
    for k in have:
        mats[k] = heatmap_intrinsics(intrinsics[k], np.shape(heatmaps[k]))
        integrals[k] = _integral(np.asarray(heatmaps[k]))
    seeds = []
    for k in have:
        hm, K = np.asarray(heatmaps[k], np.float32), mats[k]
        s = cfg.seed_stride
        rows, cols = np.nonzero(hm[::s, ::s] > cfg.seed_threshold)
        if not len(rows):
            continue
        f = intrinsics[k].fx
        z_near = f * diameter / (cfg.max_diameter_fraction * min(intrinsics[k].width, intrinsics[k].height))
        z_far = max(f * diameter / cfg.min_diameter_px, z_near * 1.01)
        zs = np.geomspace(z_near, z_far, cfg.depths)
        pix = np.stack([cols * s, rows * s, np.ones(len(rows))]).astype(np.float64)
        rays = np.linalg.solve(K, pix)                                      # z = 1
        pts = (rays[:, :, None] * zs[None, None, :]).reshape(3, -1)
        c2w = np.linalg.inv(w2c[k])
        seeds.append(c2w[:3, :3] @ pts + c2w[:3, 3:])
    if not seeds:
        return []
    X = np.concatenate(seeds, axis=1)
    per_view = np.zeros((V, X.shape[1]))
    for k in have:
        Xc = w2c[k, :3, :3] @ X + w2c[k, :3, 3:]
        z = Xc[2]
        front = z > 1e-6 * diameter
        zs = np.where(front, z, 1.0)
        uv = mats[k] @ Xc
        u, v = uv[0] / zs, uv[1] / zs
        half = cfg.box_fraction * mats[k][0, 0] * diameter / zs
        per_view[k] = np.where(front, _square_mean(integrals[k], u, v, half), 0.0)
    total = per_view.sum(0)
    open_ = np.ones(X.shape[1], bool)
    found = []
    while len(found) < cfg.hypotheses and open_.any():
        best = int(np.flatnonzero(open_)[np.argmax(total[open_])])
        if found and total[best] <= 0:
            break
        center = X[:, best].copy()
        boxes = tuple(projected_box(intrinsics[k], w2c[k, :3, :3] @ center + w2c[k, :3, 3], diameter) for k in range(V))
        found.append(GroupDetection(center, float(total[best]), per_view[:, best].copy(), boxes))
        open_ &= np.linalg.norm(X - center[:, None], axis=0) >= cfg.separation * diameter
    return found


def projected_box(intrinsics: Intrinsics, point, diameter: float):
    """The square ``(x0, y0, x1, y1)`` (image pixels) of side the projected ``diameter``, centred
    on the projection of ``point`` (camera coordinates); None when the point is not in front."""
    x, y, z = (float(c) for c in point)
    if z <= 1e-6 * diameter:
        return None
    u, v = intrinsics.fx * x / z + intrinsics.cx, intrinsics.fy * y / z + intrinsics.cy
    r = 0.5 * intrinsics.fx * diameter / z
    return (u - r, v - r, u + r, v + r)


def crop_for_box(box, crop_fill: float, size: int) -> Crop:
    """The square crop centred on ``box`` whose side is the box's longer side over ``crop_fill``."""
    x0, y0, x1, y1 = box
    side = max(x1 - x0, y1 - y0) / crop_fill
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return Crop(cx - 0.5 * side, cy - 0.5 * side, side, int(size))


#: Images a :class:`GroupDetector` keeps (two 4-view groups; 0.9 MB each at 640x480).
IMAGE_CACHE = 8


class GroupDetector:
    """The vote plus the network's prediction on each view's crop around the voted centre.

    ``net``: the correspondence network; ``load_rgb(name)``: a view's image (uint8 RGB) from its
    name (the refiner's ``View.name``, e.g. an im_id). Calling it with a group's names, heatmaps,
    intrinsics and cameras returns ``(detections, per view a list of (Crop, mask, nocs))``: the
    voted centres best first (:func:`vote_centers`; empty when there is no vote) and each view's
    crops around them (one per centre that is in front of the camera and leaves a mask).
    """

    def __init__(self, net, obj_id: int, diameter: float, load_rgb, config: GroupDetectConfig = GroupDetectConfig(),
                 predict_config=None):
        from mirefine.nets.inference import PredictConfig

        if int(obj_id) not in net.config.obj_ids:
            raise InputError(f"the network serves objects {list(net.config.obj_ids)}, not obj_id {obj_id}")
        self.net, self.obj_id, self.diameter, self._load_rgb = net, int(obj_id), float(diameter), load_rgb
        self._images: dict = {}           # the last IMAGE_CACHE images: a group's vote crops and re-crops read each once
        self.config = config
        self.predict_config = PredictConfig() if predict_config is None else predict_config

    def spread_ok(self, world_to_camera) -> bool:
        """Whether the group's optical axes span ``min_spread_deg`` (see :class:`GroupDetectConfig`);
        below it neither the vote nor the re-crop is used."""
        return axes_spread_deg(world_to_camera) >= self.config.min_spread_deg

    def __call__(self, names, heatmaps, intrinsics, world_to_camera):
        found = vote_centers(heatmaps, intrinsics, world_to_camera, self.diameter, self.config)
        crops = []
        for k, name in enumerate(names):
            view = [self.predict_box(name, det.boxes[k]) for det in found if det.boxes[k] is not None]
            crops.append([c for c in view if c is not None])
        return found, crops

    def image(self, name) -> np.ndarray:
        """View ``name``'s image, read once while it is among the last ``IMAGE_CACHE`` asked for."""
        if name in self._images:
            self._images[name] = self._images.pop(name)                   # most recent last
        else:
            self._images[name] = self._load_rgb(name)
            while len(self._images) > IMAGE_CACHE:
                self._images.pop(next(iter(self._images)))
        return self._images[name]

    def predict_box(self, name, box):
        """The network's ``(Crop, mask, nocs)`` on the crop framing ``box`` (the object's projected
        diameter) in view ``name``, or None when the mask has under ``min_pixels`` pixels."""
        from mirefine.nets.inference import predict_crop

        pc = self.predict_config
        crop = crop_for_box(box, self.config.crop_fill, pc.crop_size)
        prob, nocs = predict_crop(self.net, self.image(name), crop, self.obj_id, pc)
        mask = prob > pc.mask_threshold
        return (crop, mask, np.clip(nocs, 0.0, 1.0)) if mask.sum() >= pc.min_pixels else None

    def predict_at(self, name, intrinsics: Intrinsics, center_camera):
        """:meth:`predict_box` on the crop that frames an object centred at ``center_camera``
        (camera coordinates), e.g. where the group's joint pose puts it: the refiner's re-crop."""
        box = projected_box(intrinsics, center_camera, self.diameter)
        return None if box is None else self.predict_box(name, box)
