"""Batch refinement of many objects through many BOP scenes: the engine of ``mirefine batch``.

The work unit is one view group of one object in one scene (:class:`GroupUnit`). The driver
plans every unit exactly as ``mirefine refine`` plans its groups (:func:`plan_batch`: the same
frames, grouping, seed and relative-pose noise stream per scene and object), so a batch and
per-scene ``refine`` runs give the same groups and the same poses. Workers refine units
(:class:`mirefine.pipelines.batch_workers.GroupEngine`, which keeps per object its refiner,
i.e. its Mitsuba scene and compiled kernels, warm across units) and return the results to the driver, which keeps each finished
group as it arrives (:class:`mirefine.data.group_shards.GroupShards`) and merges them at the end.

Where the workers run: :mod:`mirefine.pipelines.batch_workers`.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from mirefine.core.errors import (
    InputError,
    NothingToRefine,
    OutputExists,
)
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.group_shards import estimate_of
from mirefine.data.results import PoseEstimate, read_results
from mirefine.pipelines.batch_workers import (
    BatchJob,
    GroupUnit,
    new_outcome,
    refine_units,
)
from mirefine.refine.config import START_LOSSES


# ------------------------------------------------------------------------------ the plan
@dataclass
class BatchPlan:
    """The units of a batch and the (scene, object) pairs it skips: ``{"scene_id", "obj_id", "why"}``."""

    units: list
    skipped: list = field(default_factory=list)


def scene_pred_dir(scene: BopScene, pred_root=None) -> Path:
    """A scene's predictions: ``PRED_ROOT/{scene_id:06d}`` with ``pred_root``, else ``SCENE/pred``."""
    return Path(pred_root) / f"{scene.scene_id:06d}" if pred_root is not None else scene.path / "pred"


def plan_batch(models: BopModels, scenes: Iterable, obj_ids: Iterable[int], run=None, pred_root=None, im_ids=None,
               init_csv=None, loss: str = "nocs", log=print) -> BatchPlan:
    """Every view group of every object in every scene, planned as ``mirefine refine`` plans one
    scene's (:func:`mirefine.pipelines.refine_scene.plan_scene`, the noise drawn per scene and
    object in group order).

    A pair with nothing to start from (no prediction of the object in the scene and, for the
    image loss, no starting pose in ``init_csv``) is skipped with a note. ``init_csv`` is one BOP
    results CSV for all scenes; a pair it holds no pose for is started by PnP. ``im_ids`` apply to
    every scene: each scene refines those it has (a note names the others).
    """
    from mirefine.data.starts import starting_poses
    from mirefine.pipelines.refine_scene import (
        SceneRunConfig,
        group_cameras,
        plan_scene,
    )

    run = run or SceneRunConfig()
    obj_ids = list(dict.fromkeys(int(o) for o in obj_ids))
    for obj_id in obj_ids:
        models.info_of(obj_id)                       # an unknown object is an error before any work
    opened, units, skipped, loaded = {}, [], [], {}
    if init_csv is not None:
        if not Path(init_csv).is_file():
            raise InputError(f"--init {init_csv}: expected 'pnp' or an existing BOP results CSV; no such file")
        rows = read_results(init_csv)                  # read once for every scene
    for path in scenes:
        scene = path if isinstance(path, BopScene) else BopScene(path)
        if scene.scene_id in opened:
            raise InputError(f"--scenes: scene {scene.scene_id} is given twice ({opened[scene.scene_id]} and "
                             f"{scene.path}); each scene once")
        opened[scene.scene_id] = scene.path
        pred_dir = scene_pred_dir(scene, pred_root)
        scene_ids = None
        if im_ids is not None:                           # --im-ids applies to every scene: those it has
            scene_ids = [i for i in dict.fromkeys(int(i) for i in im_ids) if i in scene.cameras]
            absent = [int(i) for i in dict.fromkeys(im_ids) if int(i) not in scene.cameras]
            if absent:
                log(f"scene {scene.scene_id}: note: {len(absent)} of the --im-ids are not in this scene: "
                    f"{absent[:10]}{' ...' if len(absent) > 10 else ''}")
            if not scene_ids:
                for obj_id in obj_ids:
                    skipped.append({"scene_id": scene.scene_id, "obj_id": obj_id,
                                    "why": "none of the --im-ids is in this scene"})
                log(f"scene {scene.scene_id}: skipped: none of the --im-ids is in this scene")
                continue
        for obj_id in obj_ids:
            where = f"scene {scene.scene_id}, obj {obj_id}"

            def note(message, where=where):
                log(f"{where}: {message}")

            init = None
            if init_csv is not None:
                try:
                    init = starting_poses(init_csv, models, scene, obj_id, what="--init", log=note, rows=rows)
                except NothingToRefine:
                    init = None
            try:
                if loss in START_LOSSES and not init:
                    raise NothingToRefine(f"--init {init_csv}: no starting pose of obj_id {obj_id} in scene "
                                          f"{scene.scene_id} (the {loss} loss starts only from given poses)")
                plan = plan_scene(scene, obj_id, run, pred_dir, scene_ids, note,
                                  starts=init if loss in START_LOSSES else None)
            except NothingToRefine as exc:
                note(f"skipped: {exc}")
                skipped.append({"scene_id": scene.scene_id, "obj_id": obj_id, "why": str(exc)})
                continue
            if run.noisy and obj_id not in loaded:             # the noise is drawn about the model's centre
                loaded[obj_id] = models.load(obj_id)
            model = loaded.get(obj_id)
            rng = np.random.default_rng(run.seed)
            for k, ids in enumerate(plan.groups):
                cameras = group_cameras(plan, ids, run, model, rng)
                starts = None if init is None else {i: init[i] for i in ids if i in init}
                units.append(GroupUnit(len(units), str(scene.path), scene.scene_id, obj_id, k, tuple(ids), cameras,
                                       str(plan.pred_dir), plan.source, starts))
    return BatchPlan(units, skipped)


# ------------------------------------------------------------------------------ merging
def per_image_times(estimates: list[PoseEstimate]) -> list[PoseEstimate]:
    """The estimates with each image's ``time`` the sum over its objects (BOP: one time per
    image, the whole image's), in the same order."""
    total = {}
    for e in estimates:
        total[(e.scene_id, e.im_id, e.obj_id)] = e.time       # one time per (image, object): its group's share
    per_image = {}
    for (scene_id, im_id, _), t in total.items():
        per_image[(scene_id, im_id)] = per_image.get((scene_id, im_id), 0.0) + t
    return [dataclasses.replace(e, time=per_image[(e.scene_id, e.im_id)]) for e in estimates]


def kept_outcome(record: dict) -> dict:
    """A finished group kept by an interrupted run, as an outcome."""
    return new_outcome(record["index"], record["scene_id"], record["obj_id"], record["im_ids"],
                       estimates=record["estimates"], report=record["report"], resumed=True)


def check_kept(units: list, done: dict) -> None:
    """Refuse kept groups that are not the plan's (the predictions or scenes changed since)."""
    for index, record in done.items():
        if index >= len(units) or not units[index].matches(record):
            want = "no such group" if index >= len(units) else \
                f"scene {units[index].scene_id}, obj {units[index].obj_id}, images {list(units[index].im_ids)}"
            raise OutputExists(f"finished group {index} holds scene {record.get('scene_id')}, obj "
                               f"{record.get('obj_id')}, images {record.get('im_ids')} but the plan's group {index} is "
                               f"{want} (the scenes or predictions changed since the run started)", "to start afresh")


@dataclass
class BatchResult:
    """A finished batch: its estimates (unit order; BOP times per image), the outcome of every unit
    (``resumed`` marks kept ones), the skipped pairs and the wall time."""

    estimates: list
    outcomes: list
    skipped: list
    wall_s: float

    @property
    def failed(self) -> list:
        return [o for o in self.outcomes if o["error"] is not None]


def run_batch(plan: BatchPlan, job: BatchJob, workers: int | None = 0, address: str | None = None,
              cpus_per_worker: int | None = None, shards=None, done: dict | None = None,
              on_outcome: Callable[[dict], None] | None = None, log=print) -> BatchResult:
    """Refine every unit of ``plan`` not in ``done`` (the groups an interrupted run kept, taken as
    they are), keeping each finished one in ``shards`` as it arrives; returns the merged result."""
    t0 = time.perf_counter()
    done = done or {}
    check_kept(plan.units, done)
    outcomes = {i: kept_outcome(r) for i, r in done.items()}
    todo = [u for u in plan.units if u.index not in done]
    running = refine_units(todo, job, workers, address, cpus_per_worker, log) if todo else ()   # all kept: no Ray
    for outcome in running:
        unit = plan.units[outcome["index"]]
        if outcome["error"] is None and shards is not None:
            shards.write(unit.index, unit.scene_id, unit.obj_id, list(unit.im_ids),
                         [estimate_of(r) for r in outcome["estimates"]], outcome["report"])
        outcomes[unit.index] = outcome
        if on_outcome is not None:
            on_outcome(outcome)
    ordered = [outcomes[u.index] for u in plan.units]
    estimates = per_image_times([estimate_of(r) for o in ordered for r in o["estimates"]])
    return BatchResult(estimates, ordered, plan.skipped, time.perf_counter() - t0)
