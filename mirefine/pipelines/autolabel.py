"""Autolabeling (``mirefine autolabel``), the paper's step 7: multi-view refined poses label real
images, and the network is fine-tuned on them.

1. **Predict** every object in the frames to label (the network alone; no ground truth).
2. **Refine** in groups of ``views`` with the scene's relative camera transforms (for LM-O, which
   has none, the refined object's own ground truth gives them, as in the paper; nothing else of
   the ground truth is read).
3. **Keep** a view's refined pose as a label when the refiner used the view, its rendered mask
   overlaps the predicted mask by ``min_iou``, and at least ``min_agreeing_views`` views of its
   group (itself included) pass that test: one pose that explains the masks of several views is
   rarely wrong, while one view's mask alone is matched by wrong poses too (with the single-view
   rule, 18 of 21 labels were wrong). A wrong or dropped view labels nothing.
4. **Write** the labels as a BOP scene in a new folder: ``labels/SCENE/scene_gt.json``,
   ``scene_camera.json`` of the labeled frames and ``rgb/`` (links to the images). Existing
   labels are never overwritten.
5. **Render** NOCS and visible masks of the labels (``render_scene_gt``: the labeled objects
   occlude each other) and cut ``crops_per_instance`` jittered crops per label into a
   ``mirefine synth``-format shard (``crops/``).
6. **Fine-tune** the network on those crops, mixed with synthetic crops when given (the
   synthetic share keeps what the network knew), into ``train/model.pt``. A routed checkpoint
   (:mod:`mirefine.nets.routing`) fine-tunes each group's network on its own objects' crops and
   synthetic folders, and ``train/model.pt`` routes them again.

``autolabel.json`` records the frames, the labels kept and dropped per object, and the timings.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mirefine.core.errors import ConfigError, InputError
from mirefine.core.io import atomic_path, make_dir
from mirefine.data.shards import write_shard
from mirefine.pipelines.refine_scene import SceneRunConfig
from mirefine.refine.grouping import STRATEGIES


@dataclass(frozen=True)
class AutolabelConfig:
    """Settings of an autolabeling run.

    Attributes:
        views: views per refinement group.
        strategy: how the groups are drawn (``closest``, ``random``, ``furthest``).
        seed: seeds the groups, the crops and the fine-tuning.
        min_iou: a refined view becomes a label when its rendered mask and the predicted mask
            overlap by at least this IoU ...
        min_agreeing_views: ... and at least this many views of its refinement group (itself
            included) do (1: the view alone decides).
        min_visible_px: labels with fewer visible (rendered) pixels give no crops.
        crops_per_instance: jittered crops cut per label.
        crop_size: side of the crops in pixels.
        crop_margin: a crop's side is the visible box's longer side times 1 + this, times a random
            scale in ``crop_scale``.
        crop_scale: range of that random scale.
        crop_shift: a crop's centre moves by up to this fraction of its side.
        steps: fine-tuning steps.
        lr: fine-tuning learning rate.
        batch_size: fine-tuning crops per step.
        real_share: share of each batch drawn from the autolabeled crops when synthetic crops are
            mixed in.
        group_detect: refine with the multi-view detection vote (:mod:`mirefine.nets.group_detect`).
    """

    views: int = SceneRunConfig.views
    strategy: str = SceneRunConfig.strategy
    seed: int = SceneRunConfig.seed
    min_iou: float = 0.5
    min_agreeing_views: int = 2
    min_visible_px: int = 150
    crops_per_instance: int = 12
    crop_size: int = 128
    crop_margin: float = 0.6
    crop_scale: tuple = (0.8, 1.4)
    crop_shift: float = 0.12
    steps: int = 600
    lr: float = 2e-4
    batch_size: int = 16
    real_share: float = 0.5
    group_detect: bool = True

    def __post_init__(self):
        def fail(name, problem, flag=None):
            raise ConfigError("AutolabelConfig", name, problem, flag=flag or FLAGS.get(name))

        for name in ("views", "min_agreeing_views", "crops_per_instance", "crop_size", "steps", "batch_size"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                fail(name, f"must be a positive integer, got {v!r}")
        if self.strategy not in STRATEGIES:
            fail("strategy", f"must be one of {STRATEGIES}, got {self.strategy!r}")
        if not 0.0 <= self.min_iou <= 1.0:
            fail("min_iou", f"must be in [0, 1], got {self.min_iou}")
        if not 0.0 < self.real_share <= 1.0:
            fail("real_share", f"must be in (0, 1], got {self.real_share}")
        if not (np.isfinite(self.lr) and self.lr > 0):
            fail("lr", f"must be > 0, got {self.lr!r}")
        if self.min_agreeing_views > self.views:
            fail("min_agreeing_views", f"cannot exceed views ({self.views})",
                 flag=f"--min-agreeing-views {self.min_agreeing_views}")


#: The command-line spelling of AutolabelConfig's fields (``mirefine autolabel``), for its error messages.
FLAGS = {name: "--" + name.replace("_", "-") for name in (
    "views", "strategy", "seed", "min_iou", "min_agreeing_views", "steps", "crops_per_instance")}

def declared_split(im_ids, fraction: float = 0.5) -> tuple[list, list]:
    """``(A, B)``: the first ``fraction`` of the sorted image ids and the rest. Contiguous halves
    of a video sequence share fewer near-duplicate frames than an interleaved split."""
    ids = sorted(int(i) for i in im_ids)
    if not 0.0 < fraction <= 1.0:
        raise InputError(f"split fraction must be in (0, 1], got {fraction}")
    k = max(1, int(round(fraction * len(ids))))
    return ids[:k], ids[k:]


def kept_run(work, labeled, split: str = "A", other: str = "B") -> dict | None:
    """The record (``autolabel.json``) of a finished run kept in ``work``, or None when there is
    none; an error when that run labeled other frames than ``labeled`` (split ``split``): scored on
    split ``other`` it would be scored on frames it trained on."""
    path = Path(work) / "autolabel.json"
    if not path.is_file():
        return None
    doc = json.loads(path.read_text())
    if sorted(int(i) for i in doc.get("im_ids", [])) != sorted(int(i) for i in labeled):
        raise InputError(f"{path}: that run labeled frames {sorted(doc.get('im_ids', []))[:6]}..., not split {split}'s "
                         f"{sorted(labeled)[:6]}...; scoring it on split {other} would score frames it trained on. "
                         "Use another --work folder")
    return doc


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.symlink(src.resolve(), dst)
    except OSError:
        shutil.copy2(src, dst)


def write_label_scene(scene, labels: dict, out_scene: Path) -> Path:
    """A BOP scene folder with ``labels`` (``{im_id: [(obj_id, (4, 4) pose), ...]}``) as its
    scene_gt.json, the labeled frames' cameras, and their images linked (copied where links fail)."""
    out_scene = Path(out_scene)
    if (out_scene / "scene_gt.json").exists():
        raise InputError(f"{out_scene / 'scene_gt.json'} exists; autolabel never overwrites labels "
                         "(choose a new output folder)")
    (out_scene / "rgb").mkdir(parents=True, exist_ok=True)
    raw_cams = json.loads((scene.path / "scene_camera.json").read_text())
    gt, cams = {}, {}
    for im_id in sorted(labels):
        gt[str(im_id)] = [{"obj_id": int(o), "cam_R_m2c": [float(x) for x in P[:3, :3].reshape(-1)],
                           "cam_t_m2c": [float(x) for x in P[:3, 3]]} for o, P in labels[im_id]]
        cams[str(im_id)] = raw_cams[str(im_id)]
        src = scene.image_path(im_id, "rgb")
        dst = out_scene / "rgb" / src.name
        if not dst.exists():
            _link_or_copy(src, dst)
    with atomic_path(out_scene / "scene_camera.json") as tmp:
        tmp.write_text(json.dumps(cams, indent=1))
    with atomic_path(out_scene / "scene_gt.json") as tmp:
        tmp.write_text(json.dumps(gt, indent=1))
    return out_scene


def cut_crops(scene, render_dir: Path, config: AutolabelConfig, rng) -> dict:
    """Training crops (``mirefine synth`` arrays) of every rendered label of ``scene``."""
    from mirefine.core.crop import Crop
    from mirefine.data.predictions import prediction_path
    from mirefine.data.shards import NOCS_SCALE

    out = {"rgb": [], "nocs": [], "mask": [], "pose": [], "K": [], "obj": []}
    for im_id in scene.im_ids:
        recs = scene.gt.get(im_id, [])
        if not recs:
            continue
        rgb = scene.load_rgb(im_id)
        K = scene.cameras[im_id].intrinsics
        for rec in recs:
            path = prediction_path(render_dir, im_id, rec.obj_id)
            if not path.is_file():
                continue
            with np.load(path) as d:
                mask, nocs = d["mask"].astype(bool), d["nocs"].astype(np.float32)
            if mask.sum() < config.min_visible_px:
                continue
            rows, cols = np.nonzero(mask)
            c0, c1, r0, r1 = cols.min(), cols.max(), rows.min(), rows.max()
            base = max(c1 - c0 + 1, r1 - r0 + 1) * (1 + config.crop_margin)
            for _ in range(config.crops_per_instance):
                side = base * rng.uniform(*config.crop_scale)
                cx = 0.5 * (c0 + c1) + rng.uniform(-1, 1) * config.crop_shift * side
                cy = 0.5 * (r0 + r1) + rng.uniform(-1, 1) * config.crop_shift * side
                crop = Crop(cx - side / 2, cy - side / 2, side, config.crop_size)
                m = crop.sample(mask, fill=False)
                out["rgb"].append(crop.sample_bilinear(rgb))
                out["mask"].append(m)
                out["nocs"].append(np.round(np.where(m[..., None], crop.sample(nocs), 0.0) * NOCS_SCALE).astype(np.uint16))
                out["pose"].append(rec.model_to_camera)
                out["K"].append(crop.intrinsics(K).matrix)
                out["obj"].append(rec.obj_id)
    return out


def _write_shards(crops: dict, folder: Path) -> list[Path]:
    """One shard per object (``train`` reads a shard's ``obj_id`` as a scalar)."""
    folder.mkdir(parents=True, exist_ok=True)
    obj = np.asarray(crops["obj"])
    paths = []
    for k, o in enumerate(sorted(set(obj.tolist()))):
        sel = np.nonzero(obj == o)[0]
        path = folder / f"shard_{k:05d}.npz"
        write_shard(path, *(np.stack([crops[k][i] for i in sel]) for k in ("rgb", "nocs", "mask", "pose", "K")), o)
        paths.append(path)
    return paths


def folder_objects(folder) -> set[int]:
    """The object ids a crop folder holds (its ``synth.json``, else its shards' ``obj_id``)."""
    folder = Path(folder)
    if (folder / "synth.json").is_file():
        return {int(json.loads((folder / "synth.json").read_text())["obj_id"])}
    found = set()
    for f in folder.glob("shard_*.npz"):
        with np.load(f, allow_pickle=False) as d:
            found.add(int(d["obj_id"]))
    return found


def fine_tune_groups(router, labeled, synth_folders, out_dir: Path, fine_tune, log) -> dict:
    """Fine-tune each network of a routed checkpoint that answers for a labeled object on its own
    objects' crops and synthetic folders (``crops/netK``, ``train/netK``; ``train`` starts from the
    member that answers for them) and route them again as ``train/model.pt``, the networks of
    unlabeled groups as they were; returns the last run's summary."""
    from mirefine.nets.checkpoint import save_model, save_routed

    paths, summary = [], None
    holds = [folder_objects(f) for f in synth_folders]
    for k, member in enumerate(router.members):
        objs = router.served_by(k)
        run_dir = out_dir / "train" / f"net{k}"
        if set(objs) & set(labeled):
            log(f"fine-tuning the network of objects {objs} ({router.member_names[k]})")
            mixed = [Path(f) for f, held in zip(synth_folders, holds) if held and held <= set(objs)]
            summary = fine_tune(out_dir / "crops" / f"net{k}", run_dir, objs, mixed)
        else:
            save_model(member, run_dir / "model.pt")
        paths.append(run_dir / "model.pt")
    save_routed(paths, out_dir / "train" / "model.pt", serves=[router.served_by(k) for k in range(len(paths))])
    return summary


def autolabel(models, scene, checkpoint, out_dir, obj_ids=None, im_ids=None,
              config: AutolabelConfig = AutolabelConfig(), synth_folders=(), relative_poses: str = "auto",
              refine_config=None, train_threads: int | None = None, net=None, progress: bool = False,
              log=print) -> dict:
    """Label ``im_ids`` of ``scene`` (default all) by predict + multi-view refinement, then fine-tune
    the network of ``checkpoint`` on them. Writes into the new folder ``out_dir``:
    ``pred/``, ``labels/SCENE/``, ``render/``, ``crops/``, ``train/model.pt`` and ``autolabel.json``.
    ``train_threads``: torch threads for fine-tuning (prediction and refinement keep the caller's).
    ``net``: a loaded network to predict with instead of the checkpoint's (fine-tuning still starts
    from ``checkpoint``).
    """
    import contextlib

    from mirefine.core.threads import torch_threads
    from mirefine.data.bop import BopScene
    from mirefine.nets.checkpoint import load_network
    from mirefine.nets.group_detect import GroupDetector
    from mirefine.nets.predict import predict_scene
    from mirefine.nets.routing import is_routed
    from mirefine.nets.train import TrainConfig, train
    from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene
    from mirefine.refine.config import RefineConfig
    from mirefine.synth.render_gt import render_scene_gt

    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    if (out_dir / "autolabel.json").exists() or (out_dir / "labels").exists():
        raise InputError(f"{out_dir} already holds an autolabel run; autolabel never overwrites labels "
                         "(choose a new output folder)")
    checkpoint = Path(checkpoint)
    start = load_network(checkpoint)
    net = net or start
    obj_ids = list(start.config.obj_ids) if obj_ids is None else [int(o) for o in obj_ids]
    for o in obj_ids:
        models.info_of(o)
        if o not in start.config.obj_ids:
            raise InputError(f"{checkpoint}: this checkpoint serves objects {list(start.config.obj_ids)}, not obj_id {o}")
    ids = scene.im_ids if im_ids is None else sorted({int(i) for i in im_ids})
    unknown = sorted(set(ids) - set(scene.im_ids))
    if unknown:
        raise InputError(f"im_ids {unknown[:10]} are not in {scene.path / 'scene_camera.json'}")
    for f in synth_folders:
        if not Path(f).is_dir():
            raise InputError(f"synthetic crop folder {f} does not exist")
    refine_config = refine_config or RefineConfig()
    make_dir(out_dir, "autolabel output folder", [*scene.input_paths(), models.path, *synth_folders])
    pred_dir = out_dir / "pred"
    labels: dict = {}
    per_object = {}
    candidates = []          # every view that passed min_iou, kept or not, for the record
    t0 = time.perf_counter()
    for o in obj_ids:
        records = predict_scene(scene, o, out_dir=pred_dir, im_ids=ids, net=net, progress=progress, overwrite=True,
                                model=models.load(o))
        detected = sum(r["box"] is not None for r in records)
        try:
            estimates, reports = refine_scene(models, scene, o, SceneRunConfig(views=config.views, strategy=config.strategy,
                                              seed=config.seed, relative_poses=relative_poses), config=refine_config, pred_dir=pred_dir,
                                              im_ids=ids, log=lambda m: None,
                                              group_detector=GroupDetector(net, o, models.info[o].diameter,
                                                                           scene.load_rgb)
                                              if config.group_detect else None)
        except InputError as exc:          # e.g. no frame of this object has a prediction
            log(f"obj {o}: no labels ({exc})")
            per_object[o] = {"detected": detected, "labeled": 0, "dropped": 0}
            continue
        iou, fits, agreeing = {}, {}, {}            # per view: its IoU, whether it passes, how many of its group do
        for r in reports:
            group = {v["im_id"]: (v.get("iou") or 0.0, v.get("status") == "used") for v in r.views}
            passing = sum(used and i >= config.min_iou for i, used in group.values())
            for im_id, (i, used) in group.items():
                iou[im_id], fits[im_id], agreeing[im_id] = i, used and i >= config.min_iou, passing
        kept = dropped = 0
        for e in estimates:
            if fits.get(e.im_id) and agreeing[e.im_id] >= config.min_agreeing_views:
                labels.setdefault(e.im_id, []).append((o, e.model_to_camera))
                kept += 1
            else:
                dropped += 1
            if fits.get(e.im_id):
                candidates.append({"im_id": int(e.im_id), "obj_id": int(o), "iou": float(iou[e.im_id]),
                                   "agreeing_views": int(agreeing[e.im_id]),
                                   "kept": bool(agreeing[e.im_id] >= config.min_agreeing_views),
                                   "pose": [float(x) for x in np.asarray(e.model_to_camera).reshape(-1)]})
        per_object[o] = {"detected": detected, "labeled": kept, "dropped": dropped}
        log(f"obj {o}: {detected}/{len(ids)} detected, {kept} labels kept, {dropped} dropped")
    t_label = time.perf_counter() - t0
    if not labels:
        raise InputError("autolabel kept no label (nothing detected or every refined view disagreed); "
                         "nothing to fine-tune on")
    label_scene_dir = write_label_scene(scene, labels, out_dir / "labels" / scene.path.name)
    label_scene = BopScene(label_scene_dir, image_size=scene.image_size)
    render_dir = out_dir / "render"
    render_scene_gt(models, label_scene, render_dir, overwrite=True)
    crops = cut_crops(label_scene, render_dir, config, np.random.default_rng(config.seed))
    if not crops["rgb"]:
        raise InputError(f"the labels of {label_scene_dir} have fewer than {config.min_visible_px} visible pixels each; "
                         "nothing to fine-tune on")
    t1 = time.perf_counter()
    train_cfg = TrainConfig(steps=config.steps, lr=config.lr, batch_size=config.batch_size, seed=config.seed,
                            checkpoint_every=max(1, config.steps // 4), val_fraction=0.02)

    def fine_tune(crop_dir, run_dir, objs, mixed):      # the real crops of objs, mixed with synthetic folders
        _write_shards({k: [v for v, o in zip(crops[k], crops["obj"]) if o in objs] for k in crops}, crop_dir)
        weights = None if not mixed else [config.real_share] + [(1 - config.real_share) / len(mixed)] * len(mixed)
        with torch_threads(train_threads) if train_threads else contextlib.nullcontext():
            return train([crop_dir, *mixed], run_dir, train_cfg, progress=progress, log=log, init_checkpoint=checkpoint,
                         folder_weights=weights, models_dir=models.path)

    labeled = sorted({int(o) for o in crops["obj"]})
    if not is_routed(start):
        summary = fine_tune(out_dir / "crops", out_dir / "train", labeled, [Path(f) for f in synth_folders])
    else:                                                   # each group's network on its own objects' labels
        summary = fine_tune_groups(start, labeled, synth_folders, out_dir, fine_tune, log)
    t_train = time.perf_counter() - t1
    doc = {"scene": str(scene.path), "checkpoint": str(checkpoint), "im_ids": ids, "obj_ids": obj_ids,
           "relative_poses": relative_poses, "config": asdict(config),
           "labels": sum(len(v) for v in labels.values()), "per_object": {str(k): v for k, v in per_object.items()},
           "candidates": candidates,
           "crops": len(crops["rgb"]), "synth_folders": [str(f) for f in synth_folders],
           "model": str(out_dir / "train" / "model.pt"), "final_loss": summary["final_loss"],
           "seconds": {"label": t_label, "train": t_train, "total": time.perf_counter() - t_start}}
    with atomic_path(out_dir / "autolabel.json") as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
    log(f"{doc['labels']} labels on {len(labels)} frames, {doc['crops']} crops; fine-tuned model: {doc['model']}")
    return doc
