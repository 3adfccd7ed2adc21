"""Physically based synthetic training crops (``mirefine synth``): path-traced RGB with ground-truth
NOCS, visible mask and pose.

One Mitsuba scene per run, built once (:mod:`mirefine.synth.assets`): the vertex-coloured BOP model
of the target resting on a table, other models of the dataset as clutter and occluders around it,
distractor boxes, optionally real scanned distractor objects that are never targets
(:mod:`mirefine.synth.scans`), a constant environment light and a point light. The table top and the boxes
wear real photographs from a background bank (:mod:`mirefine.synth.backgrounds`; procedural
textures when no bank is given). Per image only cheap parameters change: the camera (a tabletop
prior: random azimuth, elevation and distance, looking at the object with some jitter), the
lights, the target's material (principled BSDF over the scanned vertex colours, random roughness
and specularity) and, every ``relayout_every`` images, the clutter's and the boxes' places and the
textures (moving meshes costs a BVH rebuild, so it is amortized). In a share ``negatives`` of the
layouts the target is put away and another model of the dataset stands in its place: hard negatives,
whose crops have an empty mask. Ground truth: the target's NOCS
from mirefine's own renderer with the same camera; the visible mask cut by one ray cast per pixel
through the path-traced scene (anything hit in front of the target occludes it).

Output: shards (:mod:`mirefine.data.shards`) and ``synth.json`` (the settings). Shard i is
generated from seed ``(seed, obj_id, i)`` alone, so a run is resumable: complete shards are kept
and skipped. The real test images are never used.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras, Intrinsics, look_at
from mirefine.core.io import atomic_path, check_output_dir, make_dir, read_json
from mirefine.data.shards import NOCS_SCALE, shard_is_complete, write_shard
from mirefine.synth.assets import (
    _camera_to_mitsuba,
    _table_texture,
    _yaw,
    box_mesh,
    colored_mesh,
    colored_mesh_from_arrays,
    marker_board_texture,
)
from mirefine.synth.config import SynthConfig
from mirefine.synth.scans import parked, place_touching, scan_distractors


class SynthGenerator:
    """Generates shards for one target object of a BOP models folder (see the module docstring).

    ``backgrounds``: an optional :class:`BackgroundBank` (or its path) whose photographs texture
    the table and the distractor boxes. ``distractor_models``: an optional BOP models folder (or
    its :class:`mirefine.data.bop.BopModels`) of scanned objects that stand in the scenes but are
    never targets (``config.real_distractors``, ``distractor_faces`` and ``centre_piece`` say how).
    """

    TEXTURE = 256          # table texture side (px)
    BOX_TEXTURE = 128      # distractor box texture side (px)

    def __init__(self, models, obj_id: int, config: SynthConfig = SynthConfig(), seed: int = 0, backgrounds=None,
                 distractor_models=None):
        from mirefine.render import MitsubaRenderer, use_variant
        from mirefine.synth.backgrounds import BackgroundBank

        self.mi = use_variant()
        models.info_of(obj_id)
        if backgrounds is not None and not isinstance(backgrounds, BackgroundBank):
            backgrounds = BackgroundBank.load(backgrounds)
        self.models, self.obj_id, self.config, self.seed, self.bank = models, obj_id, config, seed, backgrounds
        self.target = models.load(obj_id)
        # the target rests on the table (z = 0), centred in x, y
        self.table_from_model = np.eye(4)
        self.table_from_model[:3, 3] = [-self.target.center[0], -self.target.center[1], -self.target.bbox_min[2]]
        others = [o for o in sorted(models.info) if o != obj_id]
        self.clutter_ids = [others[i % len(others)] for i in range(config.clutter)] if others else []
        self.clutter_models = [models.load(o) for o in self.clutter_ids]     # the meshes the path tracer sees
        self.scans = scan_distractors(distractor_models, config)
        self._negative_slots = config.negative_slots(self.clutter_ids)
        self.negative = False                       # whether the current layout is a hard negative
        # the target's footprint in the table frame (the centre piece is placed against it)
        self._target_xy = (self.target.vertices @ self.table_from_model[:3, :3].T + self.table_from_model[:3, 3])[:, :2]
        self.truth = MitsubaRenderer(self.target, config.size, config.size)
        self._build_scene()

    def _texture(self, rng, size):
        if self.bank is not None:
            return self.bank.sample(rng, size)
        return _table_texture(rng, size)

    def _build_scene(self):
        mi = self.mi
        cfg = self.config
        T = mi.ScalarTransform4f
        rng0 = np.random.default_rng(0)
        d = {"type": "scene", "integrator": {"type": "path", "max_depth": cfg.max_depth},
             "sensor": {"type": "perspective", "fov": 30.0, "fov_axis": "x",
                        "film": {"type": "hdrfilm", "width": cfg.size, "height": cfg.size, "pixel_format": "rgb",
                                 "rfilter": {"type": "gaussian"}},
                        "sampler": {"type": "independent", "sample_count": cfg.spp}},
             "target": colored_mesh(self.models.model_path(self.obj_id), "target", self.table_from_model,
                                    cfg.smooth_shading),
             "table": {"type": "rectangle", "to_world": T().scale([3000.0, 3000.0, 1.0]),
                       "bsdf": {"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(self._texture(rng0, self.TEXTURE)),
                                                                   "to_uv": T().scale([cfg.table_uv_scale, cfg.table_uv_scale, 1.0])}}},
             "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.3}},
             "light": {"type": "point", "position": [300.0, -200.0, 800.0], "intensity": {"type": "rgb", "value": 3e5}}}
        for k, o in enumerate(self.clutter_ids):
            d[f"clutter_{k}"] = colored_mesh(self.models.model_path(o), f"clutter_{k}", np.eye(4), cfg.smooth_shading)
        scans = self.scans.meshes if self.scans is not None else []
        for k, m in enumerate(scans):
            d[f"scan_{k}"] = colored_mesh_from_arrays(f"scan_{k}", m.vertices, m.faces, m.colors, np.eye(4),
                                                      cfg.smooth_shading)
        for k in range(cfg.distractors):
            d[f"box_{k}"] = box_mesh(f"box_{k}")
            d[f"box_{k}"].set_bsdf(mi.load_dict({"type": "diffuse", "reflectance": {
                "type": "bitmap", "bitmap": mi.Bitmap(self._texture(rng0, self.BOX_TEXTURE))}}))
        # materials: principled BSDFs over the vertex colours (set on the meshes before loading)
        for key in ["target"] + [f"clutter_{k}" for k in range(len(self.clutter_ids))] + \
                [f"scan_{k}" for k in range(len(scans))]:
            d[key].set_bsdf(mi.load_dict({"type": "principled", "roughness": 0.5, "specular": 0.5,
                                          "base_color": {"type": "mesh_attribute", "name": "vertex_color"}}))
        self.scene = mi.load_dict(d)
        self.params = mi.traverse(self.scene)
        # rest vertices (and, smoothed, shading normals, which must move with their mesh: an update of
        # the positions alone would recompute the bumpy ones) of every mesh a layout moves
        self._rest = {key: (np.array(self.params[f"{key}.vertex_positions"]).reshape(-1, 3),
                            np.array(self.params[f"{key}.vertex_normals"]).reshape(-1, 3) if cfg.smooth_shading else None)
                      for key in [f"clutter_{k}" for k in range(len(self.clutter_ids))] +
                      [f"scan_{k}" for k in range(len(scans))] + (["target"] if self._negative_slots else [])}
        self._box_rest = [np.array(self.params[f"box_{k}.vertex_positions"]).reshape(-1, 3)   # the cube [-1, 1]^3
                          for k in range(cfg.distractors)]

    # --------------------------------------------------------------------- per image
    def _place_around(self, rng, radius: float, footprint: float, half_height: float, offset_xy=(0.0, 0.0)):
        """A pose on the table around the target: random yaw, at a random distance, resting at z = 0."""
        ang = rng.uniform(0, 2 * np.pi)
        dist = 0.5 * self.target.diameter + 0.5 * footprint + rng.uniform(0.0, 1.0) * radius * self.config.clutter_spread
        P = _yaw(rng.uniform(0, 2 * np.pi))
        off = P[:2, :2] @ np.asarray(offset_xy, dtype=float)
        P[:3, 3] = [dist * np.cos(ang) - off[0], dist * np.sin(ang) - off[1], half_height]
        return P

    def _place_on_top(self, rng, model):
        """A pose resting ``model`` upright on the target's top (z = its height), at a random yaw, its
        centre within a quarter of the target's footprint of the target's vertical axis."""
        P = _yaw(rng.uniform(0, 2 * np.pi))
        where = rng.uniform(-0.25, 0.25, size=2) * self.target.bbox_size[:2]
        P[:2, 3] = where - P[:2, :2] @ model.center[:2]
        P[2, 3] = self.target.bbox_size[2] - model.bbox_min[2]
        return P

    def _on_top_index(self, rng):
        """Which clutter model rests on the target in this layout (None: all stay on the table)."""
        cfg = self.config
        if not self.clutter_models or cfg.on_top <= 0 or rng.uniform() >= cfg.on_top:
            return None
        sizes = np.array([m.diameter for m in self.clutter_models])
        fitting = np.flatnonzero(sizes <= self.target.diameter)
        return int(rng.choice(fitting)) if len(fitting) else int(np.argmin(sizes))

    def _relayout(self, rng):
        """New places for the clutter and the boxes (on the table, around the target, one neighbour
        on the target's top in a share ``on_top`` of the layouts), new textures."""
        mi = self.mi
        cfg = self.config
        on_top = self._on_top_index(rng)
        for k, m in enumerate(self.clutter_models):
            if k == on_top:
                P = self._place_on_top(rng, m)
            else:
                P = self._place_around(rng, m.diameter, m.diameter, -m.bbox_min[2], m.center[:2])
            self._move(f"clutter_{k}", P)
        for k in range(cfg.distractors):
            half = 0.5 * rng.uniform(*cfg.box_size, size=3) * self.target.diameter
            P = self._place_around(rng, 2 * half.max(), 2 * np.linalg.norm(half[:2]), half[2])
            v = (self._box_rest[k] * half) @ P[:3, :3].T + P[:3, 3]
            self.params[f"box_{k}.vertex_positions"] = mi.Float(v.astype(np.float32).reshape(-1))
            self.params[f"box_{k}.bsdf.reflectance.data"] = mi.TensorXf(self._texture(rng, self.BOX_TEXTURE))
        if cfg.marker_board > 0 and rng.uniform() < cfg.marker_board:
            table = marker_board_texture(rng, self.TEXTURE)
        else:
            table = self._texture(rng, self.TEXTURE)
        self.params["table.bsdf.reflectance.data"] = mi.TensorXf(table)
        if self.scans is not None:              # last, so the rest of a layout is as without them
            self._place_scans(rng)
        if self._negative_slots:                # after everything else, for the same reason
            self._place_negative(rng, on_top)
        self.params.update()

    def _place_negative(self, rng, on_top) -> None:
        """Decide whether this layout is a hard negative; if it is, put the target away under the
        table and stand one of the negative clutter models upright, at a random yaw, where the
        target stood (the neighbour that rested on the target's top, if any, is put away too);
        otherwise the target stands at its place."""
        self.negative = bool(rng.uniform() < self.config.negatives)
        if not self.negative:
            self._move("target", np.eye(4))
            return
        k = int(rng.choice(self._negative_slots))
        m = self.clutter_models[k]
        P = _yaw(rng.uniform(0, 2 * np.pi))
        P[:2, 3] = -P[:2, :2] @ m.center[:2]
        P[2, 3] = -m.bbox_min[2]
        self._move(f"clutter_{k}", P)
        self._move("target", parked())
        if on_top is not None and on_top != k:
            self._move(f"clutter_{on_top}", parked())

    def _move(self, key: str, P: np.ndarray) -> None:
        """Put mesh ``key`` (a clutter model, a distractor scan or, with negatives, the target) at
        table pose ``P`` (the target's rest is its own place on the table)."""
        mi = self.mi
        rest, rest_normals = self._rest[key]
        v = rest @ P[:3, :3].T + P[:3, 3]
        self.params[f"{key}.vertex_positions"] = mi.Float(v.astype(np.float32).reshape(-1))
        if rest_normals is not None:
            self.params[f"{key}.vertex_normals"] = mi.Float((rest_normals @ P[:3, :3].T).astype(np.float32).reshape(-1))

    def _place_scans(self, rng) -> None:
        """This layout's distractor scans: the centre piece touching the target (up to 5% of the
        target's diameter, times ``clutter_spread``, apart), the other chosen ones around it like
        the clutter, the rest parked under the table."""
        chosen = self.scans.chosen(rng)
        for k, m in enumerate(self.scans.meshes):
            if k not in chosen:
                P = parked()
            elif self.scans.obj_ids[k] == self.scans.centre_piece:
                gap = rng.uniform(0.0, 0.05) * self.config.clutter_spread * self.target.diameter
                P, _ = place_touching(rng, self._target_xy, m, gap)
            else:
                P = self._place_around(rng, m.diameter, m.diameter, -float(m.vertices[:, 2].min()), m.center[:2])
            self._move(f"scan_{k}", P)

    def _camera(self, rng):
        cfg = self.config
        elev = np.radians(rng.uniform(*cfg.elevation_deg))
        az = rng.uniform(0, 2 * np.pi)
        dist = rng.uniform(*cfg.distance)
        centre = np.array([0.0, 0.0, 0.5 * self.target.bbox_size[2]])
        eye = centre + dist * np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
        target = centre + rng.normal(size=3) * cfg.look_jitter * self.target.diameter / 2
        w2c = look_at(eye, target, up=(0.0, 0.0, 1.0))
        f = rng.uniform(*cfg.fill) * cfg.size * dist / self.target.diameter
        K = Intrinsics(f, f, (cfg.size - 1) / 2.0, (cfg.size - 1) / 2.0, cfg.size, cfg.size)
        return w2c, K

    def _first_hit_distance(self, w2c: np.ndarray, K: Intrinsics):
        """``(distance, ray_length)`` per pixel: the distance along the pixel-centre ray to the first
        surface of the path-traced scene (inf: none), and the length of that ray's direction at
        z = 1 (z-depth x ray_length = distance)."""
        mi = self.mi
        u, v = np.meshgrid(np.arange(K.width, dtype=np.float64), np.arange(K.height, dtype=np.float64))
        d_cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1).reshape(-1, 3)
        ray_len = np.linalg.norm(d_cam, axis=1, keepdims=True)
        d_cam /= ray_len
        R, t = w2c[:3, :3], w2c[:3, 3]
        d_world = d_cam @ R                                  # R^T d per row
        origin = -R.T @ t
        ray = mi.Ray3f(mi.Point3f(*[mi.Float(np.full(len(d_world), o, dtype=np.float32)) for o in origin]),
                       mi.Vector3f(*[mi.Float(np.ascontiguousarray(d_world[:, i], dtype=np.float32)) for i in range(3)]))
        pi = self.scene.ray_intersect_preliminary(ray)
        dist = np.array(pi.t, dtype=np.float64)
        return dist.reshape(K.height, K.width), ray_len.reshape(K.height, K.width)

    def render_one(self, rng):
        """One crop: ``(rgb uint8, nocs float32, visible mask, model-to-camera pose, K)``."""
        import torch

        mi = self.mi
        cfg = self.config
        w2c, K = self._camera(rng)
        p = self.params
        p["sensor.to_world"] = _camera_to_mitsuba(w2c)
        p["sensor.x_fov"] = float(np.degrees(2 * np.arctan(cfg.size / (2 * K.fx))))
        p["light.position"] = mi.Point3f(*[float(x) for x in rng.normal(size=3) * [600, 600, 200] + [0, 0, 900]])
        p["light.intensity.value"] = mi.Color3f(*[float(x) for x in rng.uniform(*cfg.light_intensity) * rng.uniform(0.8, 1.0, 3)])
        p["env.radiance.value"] = mi.Color3f(*[float(x) for x in rng.uniform(*cfg.env_radiance) * rng.uniform(0.8, 1.0, 3)])
        p["target.bsdf.roughness.value"] = float(rng.uniform(*cfg.roughness))
        p["target.bsdf.specular"] = float(rng.uniform(*cfg.specular))
        p.update()
        img = np.array(mi.render(self.scene, spp=cfg.spp, seed=int(rng.integers(2 ** 31))))
        if cfg.auto_exposure is not None:
            level = float(np.percentile(img.mean(axis=2), 99.0))
            img = img * (rng.uniform(*cfg.auto_exposure) / max(level, 1e-6))
        rgb = (np.clip(img, 0, 1) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8)
        pose = w2c @ self.table_from_model
        if self.negative:                       # the target is away: nothing of it is in the crop
            return rgb, np.zeros((cfg.size, cfg.size, 3), np.float32), np.zeros((cfg.size, cfg.size), bool), pose, K.matrix
        with torch.no_grad():
            out = self.truth.render(pose, Cameras.single(K))
            nocs, mask, depth = out.nocs[0].numpy(), out.mask[0].numpy() > 0.5, out.depth[0].numpy()
        # visible: nothing of the scene in front of the target (ray distance = z-depth x ray length)
        hit, ray_len = self._first_hit_distance(w2c, K)
        tol = 0.01 * self.target.diameter
        mask &= ~(hit < depth * ray_len - tol)
        nocs = np.where(mask[..., None], nocs, 0.0).astype(np.float32)
        return rgb, nocs, mask, pose, K.matrix

    def render_group(self, rng, views: int) -> list:
        """One layout (new clutter places and textures) seen from ``views`` cameras, each with its own
        lighting: a list of :meth:`render_one` outputs (the scene's world frame is the table's, the
        target's pose in it ``table_from_model``)."""
        self._relayout(rng)
        return [self.render_one(rng) for _ in range(views)]

    def write_shard(self, path: Path, index: int) -> int:
        cfg = self.config
        rng = np.random.default_rng([self.seed, self.obj_id, index])
        self._relayout(rng)
        rgbs, nocss, masks, poses, Ks = [], [], [], [], []
        for k in range(cfg.shard_size):
            if k and k % cfg.relayout_every == 0:
                self._relayout(rng)
            rgb, nocs, mask, pose, K = self.render_one(rng)
            rgbs.append(rgb)
            nocss.append(np.round(nocs * NOCS_SCALE).astype(np.uint16))
            masks.append(mask)
            poses.append(pose)
            Ks.append(K)
        write_shard(path, np.stack(rgbs), np.stack(nocss), np.stack(masks), np.stack(poses), np.stack(Ks), self.obj_id)
        return cfg.shard_size


def synthesize(models, obj_id: int, count: int, out_dir, config: SynthConfig = SynthConfig(), seed: int = 0,
               progress: bool = False, log=print, backgrounds=None, distractor_models=None) -> dict:
    """Generate ``count`` crops (rounded up to whole shards) into ``out_dir``; resumable.

    ``distractor_models``: a BOP models folder of objects that stand in the scenes but are never
    targets (see :class:`SynthGenerator`); not the targets' own folder."""
    out_dir = Path(out_dir)
    if int(count) != count or count < 1:
        raise InputError(f"count must be a positive integer, got {count!r}")
    models.info_of(obj_id)
    scans = scan_distractors(distractor_models, config)
    if scans is not None and scans.models.path.resolve() == models.path.resolve():
        raise InputError(f"--distractor-models {scans.models.path} is the targets' own models folder: distractors "
                         "are objects that are never targets (e.g. ../shared/data/lm_distractors/models)")
    inputs = [models.path, backgrounds] + ([scans.models.path] if scans is not None else [])
    check_output_dir(out_dir, "synth output folder", inputs)
    bank = None
    if backgrounds is not None:
        from mirefine.synth.backgrounds import BackgroundBank

        bank = BackgroundBank.load(backgrounds)
    make_dir(out_dir, "synth output folder", inputs)
    manifest = {"obj_id": obj_id, "seed": seed, "config": asdict(config), "models": str(models.path),
                "backgrounds": None if bank is None else {"path": str(bank.path), "patches": len(bank)},
                "distractor_models": None if scans is None else scans.describe()}
    mpath = out_dir / "synth.json"
    if mpath.is_file():
        old = read_json(mpath, "synth.json")
        fresh = json.loads(json.dumps(manifest))              # tuples -> lists, as stored
        if isinstance(old.get("config"), dict):               # a folder made before a setting existed: its default
            old["config"] = {**json.loads(json.dumps(asdict(SynthConfig()))), **old["config"]}
        old_bg = (old.get("backgrounds") or {}).get("patches")
        new_bg = (fresh["backgrounds"] or {}).get("patches")
        old_scans = (old.get("distractor_models") or {}).get("obj_ids")
        new_scans = (fresh["distractor_models"] or {}).get("obj_ids")
        if any(old.get(k) != fresh[k] for k in ("obj_id", "seed", "config")) or old_bg != new_bg \
                or old_scans != new_scans:
            raise InputError(f"{mpath}: this folder holds data made with other settings (obj_id, seed, config, "
                             "backgrounds or distractor models); use another output folder")
    shards = -(-int(count) // config.shard_size)
    todo = [i for i in range(shards) if not shard_is_complete(out_dir / f"shard_{i:05d}.npz", config.shard_size)]
    with atomic_path(mpath) as tmp:
        tmp.write_text(json.dumps({**manifest, "shards": shards}, indent=1))
    if not todo:
        log(f"all {shards} shards already in {out_dir}")
        return {"shards": shards, "written": 0, "seconds": 0.0}
    t0 = time.perf_counter()
    gen = SynthGenerator(models, obj_id, config, seed, backgrounds=bank, distractor_models=scans)
    iterator = todo
    if progress:
        from tqdm import tqdm

        iterator = tqdm(todo, desc=f"synth obj {obj_id}", unit="shard")
    for i in iterator:
        gen.write_shard(out_dir / f"shard_{i:05d}.npz", i)
    dt = time.perf_counter() - t0
    n = len(todo) * config.shard_size
    log(f"wrote {len(todo)} shard(s), {n} crops in {dt:.1f} s ({n / dt:.1f} crops/s); {shards - len(todo)} kept")
    return {"shards": shards, "written": len(todo), "seconds": dt}
