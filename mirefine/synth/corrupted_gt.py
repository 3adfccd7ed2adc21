"""Network-like predictions of a real BOP scene made from its ground truth: the visible NOCS and
masks of every annotated object (rendered with the occlusions between the modelled objects,
:func:`mirefine.synth.render_gt.render_scene_gt`), each corrupted as a correspondence network errs
(:func:`mirefine.synth.scenarios.corrupt`; a symmetric object's view also expressed in a random
symmetric frame with probability one half). This measures the refiner on real poses, real camera
motion and real occlusions without a network."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mirefine.data.predictions import prediction_path, write_prediction
from mirefine.models.symmetry import symmetries_for
from mirefine.synth.render_gt import render_scene_gt
from mirefine.synth.scenarios import Corruption, corrupt, in_symmetric_frame


def corrupted_gt_predictions(models, scene, gt_dir, pred_dir, corruption: Corruption = Corruption(occlusion=0.0),
                             seed: int = 0, symmetry_steps: int = 36) -> list[Path]:
    """Render the ground truth of ``scene`` into ``gt_dir`` and write its corrupted predictions into
    ``pred_dir`` (``{im_id:06d}_{obj_id:06d}.npz``; every file from one seeded stream, in the order
    of the file names). The default corruption has no extra occluder: the real ones are there."""
    render_scene_gt(models, scene, gt_dir)
    rng = np.random.default_rng(seed)
    written = []
    for f in sorted(Path(gt_dir).glob("*.npz")):
        im_id, obj_id = (int(x) for x in f.stem.split("_"))
        with np.load(f) as data:
            nocs, mask = data["nocs"], data["mask"]
        syms = symmetries_for(models.info[obj_id], symmetry_steps)
        model = models.load(obj_id)
        if syms is not None and rng.random() < 0.5:
            nocs = in_symmetric_frame(model, nocs, mask, syms[int(rng.integers(1, len(syms)))])
        p_nocs, p_mask = corrupt(model, nocs, mask, corruption, rng)
        written.append(write_prediction(prediction_path(pred_dir, im_id, obj_id), p_nocs, p_mask))
    return written
