"""Per-image predictions of a correspondence network: ``{im_id:06d}_{obj_id:06d}.npz`` holding

* ``nocs``: ``(H, W, 3)`` float32 in [0, 1], image-sized, normalized by models_info's box;
* ``mask``: ``(H, W)`` bool, the predicted object pixels (empty where nothing was detected);
* optionally the other detection candidates, as the network's crops: ``cand_nocs``
  ``(C, S, S, 3)`` float16, ``cand_mask`` ``(C, S, S)`` bool and ``cand_crop`` ``(C, 3)``, each
  crop's ``x0, y0, side`` in image pixels (:class:`mirefine.core.crop.Crop`). The multi-view
  PnP may pick one of them where it agrees with the other views better than ``mask`` does;
* optionally ``detect_prob``: ``(h, w)`` float16 in [0, 1], the detector's mask probability over
  the whole image at any resolution (pixel centres map as ``u' = (u + 0.5) * w / W - 0.5``), for
  the multi-view detection vote (:mod:`mirefine.nets.group_detect`);
* optionally ``box``: ``(4,)`` the detected box ``x0, y0, x1, y1`` in image pixels (pixel edges), or
  ``(0,)`` when nothing was detected.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.io import load_npz, save_npz


@dataclass(frozen=True)
class Prediction:
    """One image's prediction: image-sized ``nocs`` and ``mask``, ``candidate_crops``, the
    other detection candidates as ``(Crop, mask (S, S), nocs (S, S, 3))``, ``detect_prob``,
    the whole-image detection heatmap (float32) or None, and ``box``, the detected box
    ``(x0, y0, x1, y1)``, None when nothing was detected or the file does not say."""

    nocs: np.ndarray
    mask: np.ndarray
    candidate_crops: tuple = ()
    detect_prob: np.ndarray | None = None
    box: tuple | None = None

    def candidates(self) -> list:
        """The other candidates as image-sized ``(nocs, mask)``, as :attr:`nocs` and :attr:`mask`."""
        h, w = self.mask.shape
        return [crop_to_image(crop, mask, nocs, w, h) for crop, mask, nocs in self.candidate_crops]


def crop_to_image(crop, mask, nocs, width: int, height: int) -> tuple:
    """A crop's prediction ``(Crop, mask (S, S), nocs (S, S, 3))`` as image-sized ``(nocs, mask)``
    (nearest crop pixel; NOCS 0 outside the mask)."""
    m = crop.paste(mask, width, height, fill=False)
    n = crop.paste(np.asarray(nocs, np.float32), width, height, fill=0.0)
    n[~m] = 0.0
    return n, m


def prediction_path(folder, im_id: int, obj_id: int) -> Path:
    return Path(folder) / f"{im_id:06d}_{obj_id:06d}.npz"


def write_prediction(path, nocs, mask, candidates=(), detect_prob=None, box=None) -> Path:
    """Write one prediction file (atomically); ``candidates``: ``(Crop, mask, nocs)`` crops of the
    other detection candidates, all of one crop size; ``detect_prob``: the detection heatmap;
    ``box``: the detected box (an empty array records that nothing was detected)."""
    nocs = np.asarray(nocs, dtype=np.float32)
    mask = np.asarray(mask, dtype=bool)
    _check(nocs, mask, str(path), None)
    arrays = {"nocs": nocs, "mask": mask}
    if len(candidates):
        arrays["cand_crop"] = np.array([[c.x0, c.y0, c.side] for c, _, _ in candidates], dtype=np.float64)
        arrays["cand_mask"] = np.stack([np.asarray(m, bool) for _, m, _ in candidates])
        arrays["cand_nocs"] = np.stack([np.clip(np.asarray(n, np.float32), 0, 1) for _, _, n in candidates]).astype(np.float16)
        _check_candidates(arrays, str(path))
    if detect_prob is not None:
        arrays["detect_prob"] = np.asarray(detect_prob, np.float32).astype(np.float16)
        _check_heatmap(arrays["detect_prob"], str(path))
    if box is not None:
        arrays["box"] = np.asarray(box, np.float64).reshape(-1)
        if arrays["box"].shape not in ((0,), (4,)):
            raise InputError(f"{path}: box must hold x0, y0, x1, y1 (or nothing), got {arrays['box'].shape}")
    return save_npz(path, **arrays)


def read_prediction(path, image_size: tuple[int, int] | None = None) -> Prediction:
    """Load and validate one prediction file (``image_size`` = (width, height) when known)."""
    path = Path(path)
    data = load_npz(path, "prediction file", required=("nocs", "mask"))
    nocs, mask = data["nocs"], data["mask"]
    cand = {k: data[k] for k in ("cand_crop", "cand_mask", "cand_nocs") if k in data}
    heat = data.get("detect_prob")
    box = data.get("box")
    box = None if box is None or box.shape != (4,) else tuple(float(b) for b in box)
    _check(nocs, mask, str(path), image_size)
    crops = ()
    if cand:
        from mirefine.core.crop import Crop

        _check_candidates(cand, str(path))
        size = cand["cand_mask"].shape[1]
        crops = tuple((Crop(float(x0), float(y0), float(side), size), m.astype(bool), n)
                      for (x0, y0, side), m, n in zip(cand["cand_crop"], cand["cand_mask"], cand["cand_nocs"]))
    if heat is not None:
        _check_heatmap(heat, str(path))
        heat = heat.astype(np.float32)
    return Prediction(np.asarray(nocs, dtype=np.float32), np.asarray(mask, dtype=bool), crops, heat, box)


def _check_heatmap(heat: np.ndarray, where: str) -> None:
    if heat.ndim != 2 or min(heat.shape) < 1:
        raise InputError(f"{where}: field 'detect_prob' must be a 2D map (h, w), got shape {heat.shape}")
    if not np.all(np.isfinite(heat)) or heat.min() < 0 or heat.max() > 1:
        raise InputError(f"{where}: field 'detect_prob' must hold probabilities in [0, 1]")


def _check_candidates(arrays: dict, where: str) -> None:
    missing = [k for k in ("cand_crop", "cand_mask", "cand_nocs") if k not in arrays]
    if missing:
        raise InputError(f"{where}: candidate arrays come together; missing {missing}")
    crop, mask, nocs = arrays["cand_crop"], arrays["cand_mask"], arrays["cand_nocs"]
    c = len(crop)
    if crop.shape != (c, 3) or mask.ndim != 3 or mask.shape[0] != c or mask.shape[1] != mask.shape[2] \
            or nocs.shape != mask.shape + (3,):
        raise InputError(f"{where}: candidates must be cand_crop (C, 3), cand_mask (C, S, S) and cand_nocs "
                         f"(C, S, S, 3), got {crop.shape}, {mask.shape}, {nocs.shape}")
    if not np.all(np.isfinite(crop)) or np.any(crop[:, 2] <= 0):
        raise InputError(f"{where}: field 'cand_crop' needs finite x0, y0 and a side > 0")
    if not np.all(np.isfinite(nocs)):
        raise InputError(f"{where}: field 'cand_nocs' holds NaN or inf")


def _check(nocs, mask, where, image_size) -> None:
    if nocs.ndim != 3 or nocs.shape[2] != 3:
        raise InputError(f"{where}: field 'nocs' must have shape (H, W, 3), got {nocs.shape}")
    if mask.shape != nocs.shape[:2]:
        raise InputError(f"{where}: field 'mask' has shape {mask.shape}, expected {nocs.shape[:2]} (as nocs)")
    if mask.dtype != bool and not np.isin(np.unique(mask), [0, 1]).all():
        raise InputError(f"{where}: field 'mask' must be boolean (or 0/1), got values outside {{0, 1}}")
    if image_size is not None and (nocs.shape[1], nocs.shape[0]) != tuple(image_size):
        raise InputError(f"{where}: prediction is {nocs.shape[1]}x{nocs.shape[0]} but the image is "
                         f"{image_size[0]}x{image_size[1]}")
    if not np.issubdtype(nocs.dtype, np.floating):
        raise InputError(f"{where}: field 'nocs' must be floating point, got {nocs.dtype}")
    values = nocs[np.asarray(mask, bool)]
    if values.size and not np.all(np.isfinite(values)):
        raise InputError(f"{where}: field 'nocs' holds NaN or inf inside the mask")
    if values.size and (values.min() < -1e-3 or values.max() > 1 + 1e-3):
        raise InputError(f"{where}: field 'nocs' must lie in [0, 1] inside the mask, got "
                         f"[{values.min():.3f}, {values.max():.3f}]")
