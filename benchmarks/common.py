"""What the benchmarks share: where the LM-O data is, the ADD(-S) success rate, JSON output."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher"}


def default_lmo() -> Path:
    """``$MIREFINE_LMO`` or ``../shared/data/lmo`` beside the repository."""
    return Path(os.environ.get("MIREFINE_LMO", REPO.parent / "shared" / "data" / "lmo"))


def checkpoint_label(checkpoint):
    """``checkpoint`` (a path or a list of paths) as results JSON records it."""
    return [str(c) for c in checkpoint] if isinstance(checkpoint, (list, tuple)) else str(checkpoint)


def add_lmo_arguments(ap) -> None:
    """The arguments every real-LM-O benchmark takes: ``--lmo``, ``--checkpoint``, ``--objects``."""
    ap.add_argument("--lmo", type=Path, default=default_lmo(), help="the LM-O folder (BOP format)")
    from mirefine.cli import CheckpointPaths

    ap.add_argument("--checkpoint", required=True, type=Path, nargs="+", action=CheckpointPaths,
                    help="network model.pt (several: their ensemble, mirefine.nets.ensemble)")
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))


def add_cached_group_arguments(ap) -> None:
    """The arguments of the benchmarks that work on cached real predictions in view groups:
    ``--lmo``, ``--pred-cache``, ``--objects``, ``--views``, ``--seeds``."""
    ap.add_argument("--lmo", type=Path, default=default_lmo(), help="the LM-O folder (BOP format)")
    ap.add_argument("--pred-cache", type=Path, required=True, help="predictions kept by real_lmo.py --pred-cache")
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])


def add_group_detect_arguments(ap) -> None:
    """``--group-set FIELD=VALUE ...``: :class:`GroupDetectConfig` fields to override;
    :func:`group_detect_config_from` reads them."""
    ap.add_argument("--group-set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="GroupDetectConfig fields to override (e.g. hypotheses=3)")


def group_detect_config_from(args):
    """The :class:`GroupDetectConfig` of :func:`add_group_detect_arguments`' arguments."""
    from dataclasses import asdict

    from mirefine.core.errors import InputError
    from mirefine.nets.group_detect import GroupDetectConfig

    defaults = asdict(GroupDetectConfig())
    over = {}
    for item in args.group_set:
        key, _, value = item.partition("=")
        if key not in defaults or not value:
            raise InputError(f"--group-set {item!r}: expected FIELD=VALUE with FIELD one of {sorted(defaults)}")
        over[key] = type(defaults[key])(float(value))
    return GroupDetectConfig(**over)


def add_predict_arguments(ap) -> None:
    """``--mask-threshold``, ``--input-noise`` and ``--crop-variants``: :class:`PredictConfig` fields a
    benchmark may override (default: the config's own defaults); :func:`predict_config_from` reads them."""
    ap.add_argument("--mask-threshold", type=float, default=None, help="mask probability (default: PredictConfig's)")
    ap.add_argument("--input-noise", type=float, default=None, help="PredictConfig.input_noise (default: its default)")
    ap.add_argument("--crop-variants", nargs="*", default=None, metavar="SCALE,DX,DY",
                    help="PredictConfig.crop_variants, test-time crop variants, e.g. 0.87,0,0 1.15,0,0 (default: none)")


def predict_config_from(args):
    """The :class:`PredictConfig` of :func:`add_predict_arguments`' arguments."""
    from mirefine.core.errors import InputError
    from mirefine.nets.inference import PredictConfig

    over = {k: getattr(args, k) for k in ("mask_threshold", "input_noise") if getattr(args, k, None) is not None}
    if getattr(args, "crop_variants", None) is not None:
        try:
            over["crop_variants"] = tuple(tuple(float(x) for x in v.split(",")) for v in args.crop_variants)
        except ValueError:
            raise InputError(f"--crop-variants takes SCALE,DX,DY triples of numbers, got {args.crop_variants}") from None
    return PredictConfig(**over)


def success_rate(poses: dict, gts: dict, model, symmetric: bool, only=None) -> float:
    """% of the ground-truth instances ``gts`` (im_id -> GtRecord) whose estimate in ``poses``
    (im_id -> 4x4) has ADD (ADD-S if ``symmetric``) < 10% of the diameter; a missing estimate is
    a failure. ``only``: restrict to these im_ids."""
    from mirefine.eval.metrics import add, adi

    err = adi if symmetric else add
    ids = [i for i in gts if only is None or i in only]
    ok = [i in poses and err(poses[i][:3, :3], poses[i][:3, 3], gts[i].model_to_camera[:3, :3],
                             gts[i].model_to_camera[:3, 3], model.vertices) < 0.1 * model.diameter for i in ids]
    return 100.0 * float(np.mean(ok)) if ok else 0.0


def library_versions() -> dict:
    """The versions of the libraries whose arithmetic the real-frame numbers depend on. The
    predictions are deterministic for one machine and these versions, not across them: the ape's
    50-frame predictions made with OpenCV 4.14 and 5.1 on one machine differ (detection recall
    44.7 against 46.8%), so a prediction cache is keyed on them and each result records them."""
    import cv2
    import drjit
    import mitsuba
    import torch

    return {"numpy": np.__version__, "opencv": cv2.__version__, "torch": torch.__version__,
            "mitsuba": mitsuba.__version__, "drjit": drjit.__version__}


def environment() -> dict:
    """Where a benchmark ran: the platform, the CPU count and :func:`library_versions`."""
    import platform

    return {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
            **library_versions()}


def write_json(path: Path, doc: dict) -> Path:
    """Write a benchmark's JSON atomically (creating its folder)."""
    from mirefine.core.io import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1, default=str) + "\n")
    return path


def pnp_poses(scene, pred_dir, obj_id: int, im_ids, model, pnp_config) -> dict:
    """``{im_id: (4, 4)}`` PnP pose of every image in ``im_ids`` whose prediction file gives one."""
    from mirefine.data.predictions import prediction_path, read_prediction
    from mirefine.init.pnp import pnp_from_nocs

    out = {}
    for im in im_ids:
        pred = read_prediction(prediction_path(pred_dir, im, obj_id))
        r = pnp_from_nocs(pred.nocs, pred.mask, model, scene.cameras[im].intrinsics, pnp_config)
        if r.ok:
            out[im] = r.pose
    return out
