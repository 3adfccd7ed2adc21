"""What a batch's workers are sent (:class:`BatchJob`, :class:`GroupUnit`), the worker that refines
the units (:class:`GroupEngine`) and where the workers run (:func:`refine_units`):

* ``workers=0``: in this process, one unit after another;
* ``workers=K``: K Ray actors on this machine (Ray is started and stopped here); each reserves
  ``cpus_per_worker`` cores (default: the machine's cores divided by K, at least 1) and runs Dr.Jit
  with that many threads and torch with one, so that the actors share the cores instead of
  competing for them (:func:`worker_layout`);
* ``address=...``: K actors on an existing Ray cluster (``ray start`` on each node); the dataset
  must be readable at the same paths on every node, the results travel back to the driver.
"""
from __future__ import annotations

import os
import resource
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from mirefine.core.errors import InputError, MirefineError
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.group_shards import estimate_row
from mirefine.refine.config import RefineConfig

RAY_MISSING = ("--workers K (K > 0) and --address run the batch on Ray, which is not installed: "
               "pip install 'mirefine[ray]' (or run in this process with --workers 0)")


# ------------------------------------------------------------------------------ what a worker is sent
@dataclass(frozen=True)
class BatchJob:
    """What every worker needs to refine any unit of a batch (sent once to each worker).

    Attributes:
        models: the BOP models folder.
        config: the refiner's settings.
        group_detect: vote each group's object centre from the views' detection heatmaps
            (``mirefine refine --group-detect``); needs the network.
        checkpoint: the network's checkpoint(s) for ``group_detect`` (None: the bundled one).
        masks_root: object masks from elsewhere, ``ROOT/{scene_id:06d}/{im_id:06d}_{obj_id:06d}.png``.
        measure_kernels: count the Dr.Jit kernels each unit adds to the in-memory kernel cache
            (the JIT launches that missed it, from ``dr.JitFlag.KernelHistory``; the batch
            benchmark's steady-state check).
    """

    models: str
    config: RefineConfig = RefineConfig()
    group_detect: bool = False
    checkpoint: tuple | None = None
    masks_root: str | None = None
    measure_kernels: bool = False


@dataclass(frozen=True)
class GroupUnit:
    """One view group of one object in one scene, as the driver planned it.

    Attributes:
        index: the unit's place in the batch (scenes in the order given, then objects, then groups).
        scene: the scene folder; ``scene_id`` its id.
        obj_id: the object.
        group: the group's place among the object's groups in the scene (``mirefine refine``'s order).
        im_ids: the group's images.
        cameras: ``(V, 4, 4)`` world-to-camera of the views, relative-pose noise included.
        pred_dir: the scene's prediction folder.
        source: the camera motion, ``extrinsics`` or ``gt``.
        init_poses: ``{im_id: (4, 4)}`` starting poses of the group's images, or None.
    """

    index: int
    scene: str
    scene_id: int
    obj_id: int
    group: int
    im_ids: tuple
    cameras: np.ndarray
    pred_dir: str
    source: str
    init_poses: dict | None = None

    def matches(self, record: dict) -> bool:
        """Whether a kept finished group (``GroupShards.open``) is this unit's."""
        kept = (int(record.get("scene_id", -1)), int(record.get("obj_id", -1)), [int(i) for i in record.get("im_ids", [])])
        return kept == (self.scene_id, self.obj_id, list(self.im_ids))


# ------------------------------------------------------------------------------ the worker
def memory_mb() -> tuple[float, float]:
    """``(current, peak)`` resident memory of this process, MB."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    current = pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    return current, max(current, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


class GroupEngine:
    """Refines the units of one :class:`BatchJob`, keeping per object its refiner (its renderer's
    Mitsuba scene and Dr.Jit kernels) and per scene its :class:`BopScene`, so that a worker stays
    warm from one unit to the next. Used in-process (``workers=0``) and inside each Ray actor."""

    def __init__(self, job: BatchJob):
        self.job = job
        self.models = BopModels(job.models)
        self._scenes, self._refiners, self._nets, self._detectors = {}, {}, {}, {}
        if job.measure_kernels:
            import drjit as dr

            dr.set_flag(dr.JitFlag.KernelHistory, True)
            dr.kernel_history()                            # start empty

    def _scene(self, path) -> BopScene:
        if path not in self._scenes:
            self._scenes[path] = BopScene(path)
        return self._scenes[path]

    def _refiner(self, obj_id: int):
        from mirefine.pipelines.refine_scene import object_refiner

        if obj_id not in self._refiners:
            self._refiners[obj_id] = object_refiner(self.models, obj_id, self.job.config)
        return self._refiners[obj_id]

    def _detector(self, scene: BopScene, obj_id: int):
        if not self.job.group_detect:
            return None
        key = (str(scene.path), obj_id)
        if key not in self._detectors:
            from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT, load_network
            from mirefine.nets.group_detect import GroupDetector

            if obj_id not in self._nets:
                self._nets[obj_id] = load_network(list(self.job.checkpoint) if self.job.checkpoint else
                                                  BUNDLED_CHECKPOINT, obj_id=obj_id)
            self._detectors[key] = GroupDetector(self._nets[obj_id], obj_id, self.models.info_of(obj_id).diameter,
                                                 scene.load_rgb)
        return self._detectors[key]

    def refine(self, unit: GroupUnit) -> dict:
        """The outcome of one unit: ``{"index", "scene_id", "obj_id", "im_ids", "estimates"`` (BOP rows)
        ``, "report"`` (the group's results.json entry) ``, "error"`` (None, or the exception's type and
        message; ``"traceback"``) ``, "notes", "seconds", "worker"`` (pid) ``, "rss_mb", "peak_rss_mb",
        "kernels_new"`` (kernels added to Dr.Jit's in-memory cache, when measured; else None) ``}``.
        An exception in the unit is its outcome; the worker goes on with the next."""
        from mirefine.pipelines.refine_scene import ScenePlan, refine_group

        t0, notes = time.perf_counter(), []
        out = new_outcome(unit.index, unit.scene_id, unit.obj_id, unit.im_ids, notes=notes)
        try:
            scene = self._scene(unit.scene)
            refiner, model = self._refiner(unit.obj_id)
            ids = list(unit.im_ids)
            plan = ScenePlan(unit.obj_id, Path(unit.pred_dir), ids, unit.source, {}, {}, [ids])
            masks = None if self.job.masks_root is None else Path(self.job.masks_root) / f"{unit.scene_id:06d}"
            estimates, report = refine_group(refiner, scene, plan, ids, np.asarray(unit.cameras), model,
                                             unit.init_poses, self._detector(scene, unit.obj_id),
                                             lambda m: notes.append(str(m)), masks)
            out["estimates"] = [estimate_row(e) for e in estimates]
            out["report"] = report.to_json()
        except Exception as exc:            # noqa: BLE001  (a failing group is recorded; the batch goes on)
            out["error"] = f"{type(exc).__name__}: {exc}"
            out["traceback"] = traceback.format_exc()
        out["seconds"] = time.perf_counter() - t0
        out["worker"] = os.getpid()
        out["rss_mb"], out["peak_rss_mb"] = memory_mb()
        out["kernels_new"] = self._new_kernels()
        return out

    def _new_kernels(self):
        if not self.job.measure_kernels:
            return None
        import drjit as dr

        # a JIT launch adds a kernel to the in-memory cache when it missed it: compiled afresh
        # (no hit) or loaded from the on-disk cache (a hit there)
        return sum(1 for entry in dr.kernel_history() if entry.get("type") == dr.KernelType.JIT
                   and (not entry.get("cache_hit", False) or entry.get("cache_disk", False)))


class RayGroupWorker:
    """A Ray actor around a :class:`GroupEngine`, with its thread counts set for its share of the cores."""

    def __init__(self, job: BatchJob, drjit_threads: int):
        import drjit as dr
        import torch

        torch.set_num_threads(1)
        dr.set_thread_count(int(drjit_threads))
        self.engine = GroupEngine(job)

    def refine(self, unit: GroupUnit) -> dict:
        return self.engine.refine(unit)


# ------------------------------------------------------------------------------ where units run
def require_ray():
    """The ``ray`` module, or a :class:`MirefineError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise MirefineError(RAY_MISSING) from None
    return ray


def worker_layout(workers: int, cpus_per_worker: int | None = None, cores: int | None = None) -> tuple[int, int]:
    """``(cpus_per_worker, cpus to give a local Ray)`` for ``workers`` actors on ``cores`` cores: each
    actor gets ``cores // workers`` cores (at least one) unless told, and runs Dr.Jit with as many
    threads; a local Ray is offered enough CPUs for every actor to start even when they
    oversubscribe the cores."""
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise InputError(f"--workers must be a positive integer for Ray, got {workers!r}")
    cores = cores or os.cpu_count() or 1
    cpw = int(cpus_per_worker) if cpus_per_worker else max(1, cores // workers)
    if cpw < 1:
        raise InputError(f"--cpus-per-worker must be a positive integer, got {cpus_per_worker!r}")
    return cpw, max(cores, cpw * workers)


def new_outcome(index: int, scene_id: int, obj_id: int, im_ids, **fields) -> dict:
    """A unit's outcome (:meth:`GroupEngine.refine` lists its keys), empty but for ``fields``."""
    out = {"index": int(index), "scene_id": int(scene_id), "obj_id": int(obj_id), "im_ids": [int(i) for i in im_ids],
           "estimates": [], "report": None, "error": None, "traceback": None, "notes": [], "seconds": None,
           "worker": None, "rss_mb": None, "peak_rss_mb": None, "kernels_new": None}
    out.update(fields)
    return out


def _in_process(units, job) -> Iterator[dict]:
    engine = GroupEngine(job)
    for unit in units:
        yield engine.refine(unit)


def _on_ray(units, job, workers, address, cpus_per_worker, log) -> Iterator[dict]:
    import logging

    ray = require_ray()
    from ray.exceptions import RayActorError, RayTaskError

    units = list(units)
    own = not ray.is_initialized()             # a caller's own Ray session is used as it is, and left running
    if own and address is None:                # a local instance of our own
        cpw, offered = worker_layout(workers, cpus_per_worker)
        ray.init(num_cpus=offered, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False,
                 logging_level=logging.WARNING, configure_logging=True)
    else:                                      # a cluster, or the caller's session: sized by its CPUs
        if own:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING, configure_logging=True)
        cpw = int(cpus_per_worker or 1)
        workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1) // cpw))
        log(f"Ray cluster at {address or 'the running session'}: {workers} worker(s) of {cpw} CPU(s)")
    actors = []
    try:
        actor = ray.remote(num_cpus=cpw, max_restarts=-1, max_task_retries=0)(RayGroupWorker)
        actors = [actor.remote(job, cpw) for _ in range(workers)]
        queue, pending, idle = list(reversed(units)), {}, list(actors)
        while queue or pending:
            while idle and queue:                           # one unit in flight per actor
                a, unit = idle.pop(), queue.pop()
                pending[a.refine.remote(unit)] = (a, unit)
            ready, _ = ray.wait(list(pending), num_returns=1)
            a, unit = pending.pop(ready[0])
            idle.append(a)
            try:
                outcome = ray.get(ready[0])
            except (RayActorError, RayTaskError) as exc:    # the worker died (Ray restarts it) or Ray failed the task
                first = str(exc).splitlines()[0] if str(exc) else ""
                outcome = new_outcome(unit.index, unit.scene_id, unit.obj_id, unit.im_ids,
                                      error=f"{type(exc).__name__}: {first}")
            yield outcome
    finally:
        if own:
            ray.shutdown()
        else:
            for a in actors:
                ray.kill(a)


def refine_units(units: Iterable[GroupUnit], job: BatchJob, workers: int = 0, address: str | None = None,
                 cpus_per_worker: int | None = None, log=print) -> Iterator[dict]:
    """The outcomes (:meth:`GroupEngine.refine`) of ``units``, as they finish: in this process for
    ``workers=0`` (in order), else on ``workers`` Ray actors, on this machine or, with
    ``address``, on a Ray cluster (``workers=None`` there: one per ``cpus_per_worker`` CPUs of the
    cluster). A Ray session this function started is shut down when the iteration ends, however it
    ends; one the caller had started (``ray.init`` before) is used and left running."""
    if address is None and not workers:
        return _in_process(units, job)
    return _on_ray(units, job, workers, address, cpus_per_worker, log)
