"""``mirefine demo``: the whole refinement on the bundled object, in under half a minute.

Four synthetic views of the bundled object with network-like predictions whose per-pixel NOCS
noise is 8 mm (four times the benchmarks' 2 mm; the other errors as theirs: a smooth 4 mm
distortion, 2 outlier blobs, an occluder over a quarter of the box, eroded or dilated masks), so
that every stage has work to do: each view's own PnP, the start of the refinement (the start
contest's winner, here the joint multi-view PnP) and the refined pose. It prints each stage's
errors per view, and writes an overlay PNG per view (ground-truth outline green, estimate blue:
PnP, start and refined side by side), the predicted NOCS, the refinement's curves (ADD of the
reference view and the median 3D residual per iteration) and a summary JSON with every stage.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from mirefine.core.io import atomic_path, check_output_path, nocs_to_rgb8, save_png
from mirefine.eval.metrics import add, rotation_error_deg, translation_error
from mirefine.models import default_model
from mirefine.refine.config import RefineConfig
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import views_from_arrays
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
from mirefine.viz.outlines import BLUE, GREEN, draw_outlines, full_masks, labelled, zoom
from mirefine.viz.plots import plot_lines

#: The demo's predictions: 8 mm per-pixel NOCS noise, the benchmarks' other errors.
DEMO_CORRUPTION = Corruption(noise=8.0)
STAGES = ("pnp", "start", "refined")


def _errors(P, gt, model):
    """``(rotation deg, translation mm, ADD % of the diameter)`` of pose ``P`` (nan without one)."""
    if P is None:
        return (float("nan"),) * 3
    return (rotation_error_deg(P[:3, :3], gt[:3, :3]), translation_error(P[:3, 3], gt[:3, 3]),
            100.0 * add(P[:3, :3], P[:3, 3], gt[:3, :3], gt[:3, 3], model.vertices) / model.diameter)


def _start_text(rc) -> str:
    if rc.source != "joint":
        return "its own PnP" if rc.index == rc.paper_index else f"its own PnP (the paper's pick: view {rc.paper_index})"
    text = "the joint multi-view PnP" if rc.joint_rank <= 0 else f"the joint multi-view PnP's runner-up {rc.joint_rank}"
    if np.isfinite(rc.agreement_joint):
        text += f", agreement {rc.agreement_joint:.2f} joint vs {rc.agreement_view:.2f} view"
    return text


def run_demo(out_dir, views: int = 4, seed: int = 6, overwrite: bool = False, config: RefineConfig = RefineConfig(),
             corruption: Corruption = DEMO_CORRUPTION, log=print) -> dict:
    """Run the demo into ``out_dir`` (see the module docstring); returns the summary it writes."""
    out_dir = Path(out_dir)
    names = [f"view{i}_overlay.png" for i in range(views)] + ["predictions.png", "loss.png", "summary.json"]
    paths = {n: check_output_path(out_dir / n, overwrite, what="demo output") for n in names}
    t0 = time.perf_counter()
    model = default_model()
    log(f"mirefine demo: {model.name}, {views} synthetic views (LM-O camera, fx != fy), predictions with "
        f"{corruption.noise:g} mm per-pixel NOCS noise, a {corruption.smooth_noise:g} mm smooth distortion, "
        f"{corruption.blobs} outlier blobs and an occluder over {100 * corruption.occlusion:g}% of the box; seed {seed}")
    from mirefine.render import MitsubaRenderer

    rig = CameraRig(views=views)
    full = MitsubaRenderer(model, rig.intrinsics.width, rig.intrinsics.height)   # truth and outlines
    scenario = make_scenario(model, rig, corruption, seed=seed, renderer=full)
    result = MultiViewRefiner(model, config).refine(views_from_arrays(scenario.pred_nocs, scenario.pred_mask,
                                                                       scenario.cameras))
    gts = scenario.gt_poses
    poses = {"pnp": list(result.initial_poses), "start": list(result.start_poses), "refined": list(result.poses)}
    rows = [(i, result.views[i].status, {s: _errors(poses[s][i], gts[i], model) for s in STAGES}) for i in range(views)]
    rc = result.reference_choice
    ref = result.reference
    add_curve = [_errors(P, gts[ref], model)[2] for P in result.pose_history]
    log(f"\nstart: {_start_text(rc)}; reference view {ref}; {result.iterations} iterations, "
        f"{result.timings['total']:.2f} s (initial poses {result.timings['init']:.2f} s)")
    log(f"{'view':>4} {'status':>7} |" + "|".join(f"{s + ': rot':>11} {'trans':>7} {'ADD':>6} " for s in STAGES))
    for i, status, e in rows:
        log(f"{i:>4} {status:>7} |" + "|".join(f"{e[s][0]:>8.2f}deg {e[s][1]:>5.1f}mm {e[s][2]:>5.1f}% " for s in STAGES))
    ok = {s: sum(e[s][2] < 10 for _, _, e in rows) for s in STAGES}
    log(f"ADD < 10% of the diameter: PnP {ok['pnp']}/{views}, start {ok['start']}/{views}, refined "
        f"{ok['refined']}/{views}; median 3D residual {result.residual_history[0]:.2f} -> "
        f"{result.residual_history[-1]:.2f} mm")

    # pictures: PnP | start | refined per view, and the curves of the refinement
    intr = scenario.cameras.intrinsics
    masks = {s: full_masks(model, np.stack([P if P is not None else np.eye(4) for P in poses[s]]), intr, full)
             for s in STAGES}
    for i in range(views):
        background = (0.35 * nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i]) + 40).astype(np.uint8)
        both = scenario.gt_mask[i] | masks["start"][i] | masks["refined"][i]
        panels = []
        for s, label in zip(STAGES, ("PnP", "start", "refined")):
            layers = [(scenario.gt_mask[i], GREEN)] + ([] if poses[s][i] is None else [(masks[s][i], BLUE)])
            text = f"{label}: ADD {rows[i][2][s][2]:.1f}%" if poses[s][i] is not None else f"{label}: none"
            panels.append(labelled(zoom(draw_outlines(background, layers, 1), both), text))
        save_png(paths[f"view{i}_overlay.png"], np.concatenate(panels, 1))
    tiles = [np.concatenate([nocs_to_rgb8(scenario.pred_nocs[i], scenario.pred_mask[i]),
                             nocs_to_rgb8(scenario.gt_nocs[i], scenario.gt_mask[i])], 0) for i in range(views)]
    save_png(paths["predictions.png"], np.concatenate(tiles, 1))
    plot_lines(paths["loss.png"], {f"ADD of view {ref} (% of the diameter)": add_curve,
                                   "median 3D residual e (mm)": result.residual_history}, "iteration",
               f"{views}-view refinement of {model.name} from the start")
    summary = {"model": model.name, "views": views, "seed": seed, "corruption": asdict(corruption),
               "reference": ref, "start": rc.source, "start_rank": rc.joint_rank if rc.source == "joint" else None,
               "reference_scores": [None if not np.isfinite(s) else float(s) for s in rc.scores],
               "iterations": result.iterations, "timings_s": result.timings, "kept_start": result.kept_initial,
               "add_history_pct": add_curve, "residual_history_mm": result.residual_history,
               "loss_history": result.loss_history,
               "per_view": [{"view": i, "status": st, **{s: dict(zip(("rot_deg", "trans_mm", "add_pct"), e[s]))
                                                           for s in STAGES}} for i, st, e in rows],
               "success": ok, "wall_s": time.perf_counter() - t0}
    with atomic_path(paths["summary.json"]) as tmp:
        tmp.write_text(json.dumps(summary, indent=2, default=lambda x: None if x != x else x) + "\n")
    log(f"wrote {out_dir}/: view*_overlay.png (green: truth, blue: PnP | start | refined), predictions.png "
        f"(top: predicted NOCS, bottom: truth), loss.png (ADD and residual per iteration), summary.json  "
        f"[{summary['wall_s']:.1f} s]")
    return summary
