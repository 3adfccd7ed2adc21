"""``mirefine demo``: the whole refinement on the bundled object, in under a minute.

Four synthetic views of the bundled object with network-like corrupted predictions (seeded),
PnP per view, reference selection, multi-view refinement; prints a before/after table and
writes an overlay PNG per view (ground-truth outline green, estimate blue, as in the paper's
Fig. 2: PnP pose on the left, refined on the right), the predicted NOCS, a loss-curve PNG and a
summary JSON.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from mirefine.core.io import atomic_path, check_output_path, nocs_to_rgb8, save_png
from mirefine.eval.metrics import add, rotation_error_deg, translation_error
from mirefine.models import default_model
from mirefine.refine.config import RefineConfig
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import views_from_arrays
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
from mirefine.viz.outlines import BLUE, GREEN, draw_outlines, full_masks, zoom
from mirefine.viz.plots import plot_lines


def run_demo(out_dir, views: int = 4, seed: int = 3, overwrite: bool = False, config: RefineConfig = RefineConfig(),
             log=print) -> dict:
    out_dir = Path(out_dir)
    names = [f"view{i}_overlay.png" for i in range(views)] + ["predictions.png", "loss.png", "summary.json"]
    paths = {n: check_output_path(out_dir / n, overwrite, what="demo output") for n in names}
    t0 = time.perf_counter()
    model = default_model()
    log(f"mirefine demo: {model.name}, {views} synthetic views (LM-O camera, fx != fy), corrupted predictions, "
        f"seed {seed}")
    from mirefine.render import MitsubaRenderer

    rig = CameraRig(views=views)
    full = MitsubaRenderer(model, rig.intrinsics.width, rig.intrinsics.height)   # truth and outlines
    scenario = make_scenario(model, rig, Corruption(), seed=seed, renderer=full)
    refiner = MultiViewRefiner(model, config)
    refiner.refine(views_from_arrays(scenario.pred_nocs, scenario.pred_mask, scenario.cameras))                      # warm-up: compiles the kernels once
    result = refiner.refine(views_from_arrays(scenario.pred_nocs, scenario.pred_mask, scenario.cameras))             # the timed, steady-state run
    rows = []
    for i in range(views):
        gt = scenario.gt_poses[i]
        before = result.initial_poses[i]
        after = result.poses[i]

        def errors(P):
            if P is None:
                return (float("nan"),) * 3
            return (rotation_error_deg(P[:3, :3], gt[:3, :3]), translation_error(P[:3, 3], gt[:3, 3]),
                    100.0 * add(P[:3, :3], P[:3, 3], gt[:3, :3], gt[:3, 3], model.vertices) / model.diameter)

        rows.append((i, result.views[i].status, errors(before), errors(after)))
    log("")
    rc = result.reference_choice
    start = (("its own PnP" if rc.index == rc.paper_index else f"its own PnP (the paper's pick: view {rc.paper_index})")
             if rc.source != "joint" else "the joint multi-view PnP" if rc.joint_rank <= 0
             else f"the joint multi-view PnP's runner-up {rc.joint_rank}") + \
        (f", agreement {rc.agreement_joint:.2f} joint vs {rc.agreement_view:.2f} view" if np.isfinite(rc.agreement_joint) else "") + \
        (f" (runners-up {', '.join(f'{a:.2f}' for a in rc.agreement_alternatives)})" if rc.agreement_alternatives else "")
    log(f"reference view: {result.reference} (scores {np.round(rc.scores, 1).tolist()}), start: {start}; "
        f"{result.iterations} iterations, {result.timings['total']:.2f} s (PnP {result.timings['init']:.2f} s)")
    log(f"{'view':>4} {'status':>13} | {'PnP: rot':>9} {'trans':>8} {'ADD':>7} | {'refined: rot':>13} {'trans':>8} {'ADD':>7}")
    for i, status, b, a in rows:
        log(f"{i:>4} {status:>13} | {b[0]:>7.2f}deg {b[1]:>6.1f}mm {b[2]:>6.1f}% | {a[0]:>11.2f}deg {a[1]:>6.1f}mm {a[2]:>6.1f}%")
    ok_b = sum(r[2][2] < 10 for r in rows)
    ok_a = sum(r[3][2] < 10 for r in rows)
    log(f"ADD < 10% of the diameter: PnP {ok_b}/{views}, refined {ok_a}/{views}")

    # pictures
    intr = scenario.cameras.intrinsics
    init = np.stack([P if P is not None else np.full((4, 4), np.nan) for P in result.initial_poses])
    gt_masks = scenario.gt_mask
    est_masks = full_masks(model, result.poses, intr, full)
    init_masks = full_masks(model, np.where(np.isnan(init), np.eye(4), init), intr, full)
    for i in range(views):
        background = (0.35 * nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i]) + 40).astype(np.uint8)
        left = draw_outlines(background, [(gt_masks[i], GREEN)] + ([] if np.isnan(init[i]).any() else [(init_masks[i], BLUE)]), 1)
        right = draw_outlines(background, [(gt_masks[i], GREEN), (est_masks[i], BLUE)], 1)
        both = gt_masks[i] | est_masks[i] | init_masks[i]
        save_png(paths[f"view{i}_overlay.png"], np.concatenate([zoom(left, both), zoom(right, both)], 1))
    tiles = [np.concatenate([nocs_to_rgb8(scenario.pred_nocs[i], scenario.pred_mask[i]),
                             nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i])], 0) for i in range(views)]
    save_png(paths["predictions.png"], np.concatenate(tiles, 1))
    plot_lines(paths["loss.png"], {"robust NOCS loss (c = 2 median e)": result.loss_history,
                                   "median 3D residual e (mm)": result.residual_history}, "iteration",
               f"{views}-view refinement of {model.name}")
    summary = {"model": model.name, "views": views, "seed": seed, "reference": result.reference,
               "reference_scores": [None if not np.isfinite(s) else float(s) for s in result.reference_choice.scores],
               "start": result.reference_choice.source,
               "iterations": result.iterations, "timings_s": result.timings, "loss_history": result.loss_history,
               "residual_history_mm": result.residual_history,
               "per_view": [{"view": i, "status": s, "pnp": {"rot_deg": b[0], "trans_mm": b[1], "add_pct": b[2]},
                             "refined": {"rot_deg": a[0], "trans_mm": a[1], "add_pct": a[2]}} for i, s, b, a in rows],
               "wall_s": time.perf_counter() - t0}
    with atomic_path(paths["summary.json"]) as tmp:
        tmp.write_text(json.dumps(summary, indent=2, default=lambda x: None if x != x else x) + "\n")
    log(f"wrote {out_dir}/: view*_overlay.png (green: truth, blue: PnP left / refined right), predictions.png "
        f"(top: predicted NOCS, bottom: truth), loss.png, summary.json  [{summary['wall_s']:.1f} s]")
    return summary
