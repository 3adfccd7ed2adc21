"""Other methods' poses on synthetic multi-view scenes: the validation set on which the refinement
of a peer's poses is decided (``benchmarks.peers_lmo`` reports it on the real frames).

    python -m benchmarks.peers_synth [--objects 1 5 6 8 9 10 11 12] [--scenes 10] [--views 4]
        [--presets strong weak] [--seed 0] [--variant LABEL [FIELD=VALUE ...]] ... [--cache DIR]
        [--out benchmarks/results/peers_synth.json]

Scenes: ``benchmarks.image_synth``'s (path-traced, clutter, per-view lighting; kept in ``--cache``).
Starts: :class:`mirefine.synth.estimator_errors.PeerErrors` per view (right, flipped, wrong,
missing; symmetric objects' right poses in random symmetric frames), drawn from
``default_rng([seed, obj_id, scene, preset])``; presets ``strong`` (70% right, 10% flipped, 10%
wrong) and ``weak`` (45%, 15%, 25%). Runs: ``own`` (the starts; a missing one is a failure),
``consensus`` (``loss="consensus"``, :mod:`mirefine.init.consensus`) and each ``--variant`` of the
image loss (``FIELD=VALUE`` of :class:`RefineConfig` or its :class:`ImageTermsConfig`; default
one, ``refined``, at today's defaults). Per object and preset: ADD(-S) < 0.1 d success, AR (the
mean of AR_MSSD and AR_MSPD as ``mirefine eval`` computes them; MSPD at 640 px width), the median
ADD(-S) (% of the diameter) of the instances the consensus has right, against the consensus's
own there, the flips (right at the consensus and wrong after; wrong and right after), the
instances right at the consensus that end beyond 0.3 d, and seconds per group.

``--mismatch F`` adds the kind of model/photo mismatch that ``benchmarks.contour_offsets``
measures on the real frames (the photo's contour a few pixels off the render's at the annotated
pose, and not by one pose change in all views): each photograph is scaled about the object's
projected centre by ``1 + g + v``, ``g ~ U(-F, F)`` shared by the scene's views and ``v ~
U(-F/3, F/3)`` per view (drawn from ``default_rng([seed, obj_id, scene, 99])``), so the
silhouettes are a few percent larger or smaller than any pose of the model makes them, while the
starts stay centred on the truth (a method that learned the photographs' look).

``--warp PX`` adds the local part of that mismatch, which a scale cannot make: each photograph is
resampled through a smooth random displacement field (each component's standard deviation ``PX``
photo px, correlation length a third of the object's projected diameter; drawn per view from
``default_rng([seed, obj_id, scene, 98])``), so each stretch of the contour lies a few pixels off
the render in its own direction, as the real frames' do around their medians.
``python -m benchmarks.contour_offsets --synthetic --warp PX`` measures the result the way it
measures the real frames (the calibration of ``PX``).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, write_json
from benchmarks.image_synth import load_scenes
from benchmarks.peers_lmo import add_variant_argument, against_consensus, run_configs
from mirefine.core.environment import environment

PRESETS = {"strong": dict(right=0.7, flip=0.1, wrong=0.1), "weak": dict(right=0.45, flip=0.15, wrong=0.25)}


def mismatched(group, model, fraction: float, rng) -> np.ndarray:
    """``(V, H, W, 3)`` the group's photographs, each scaled about the projection of the object's
    centre by ``1 + g + v`` (``--mismatch``; the module docstring)."""
    import cv2

    from mirefine.core.geometry import project_points

    shared = rng.uniform(-fraction, fraction)
    out = np.empty_like(group.rgb)
    for v in range(len(group.rgb)):
        s = 1.0 + shared + rng.uniform(-fraction / 3, fraction / 3)
        cx, cy = project_points(model.center[None], group.model_to_camera(v), group.intrinsics[v])[0]
        A = np.array([[s, 0.0, (1 - s) * cx], [0.0, s, (1 - s) * cy]])
        h, w = group.rgb[v].shape[:2]
        out[v] = cv2.warpAffine(group.rgb[v], A, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out


def warped(rgb: np.ndarray, object_px: float, amplitude: float, rng) -> np.ndarray:
    """``rgb`` (H, W, 3) resampled through a smooth random displacement field whose components have
    standard deviation ``amplitude`` px and a correlation length of ``object_px / 3`` px
    (``--warp``; the module docstring)."""
    import cv2

    h, w = rgb.shape[:2]
    step = max(4.0, object_px / 3.0)
    gh, gw = int(np.ceil(h / step)) + 2, int(np.ceil(w / step)) + 2
    coarse = rng.normal(size=(gh, gw, 2)).astype(np.float32)
    field = cv2.resize(coarse, (int(round(gw * step)), int(round(gh * step))), interpolation=cv2.INTER_CUBIC)[:h, :w]
    field *= amplitude / max(float(field.reshape(-1, 2).std(0).mean()), 1e-9)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    return cv2.remap(rgb, xs + field[..., 0], ys + field[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def photographs(group, model, mismatch: float, warp: float, seed: int, obj_id: int, scene: int) -> np.ndarray:
    """The group's photographs with ``--mismatch`` and ``--warp`` applied (as they are when both are 0)."""
    rgb = group.rgb if not mismatch else mismatched(group, model, mismatch,
                                                    np.random.default_rng([seed, obj_id, scene, 99]))
    if not warp:
        return rgb
    rng = np.random.default_rng([seed, obj_id, scene, 98])
    out = np.empty_like(rgb)
    for v in range(len(rgb)):
        z = float(group.model_to_camera(v)[2, 3])
        out[v] = warped(rgb[v], group.intrinsics[v].fx * model.diameter / z, warp, rng)
    return out


def main() -> None:
    from benchmarks.common import default_lmo

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo(), help="the LM-O folder (its models)")
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    ap.add_argument("--seed", type=int, default=0, help="seeds the starts")
    add_variant_argument(ap)
    ap.add_argument("--mismatch", type=float, default=0.0, metavar="F",
                    help="scale the photographs about the object by up to F (module docstring; 0: none)")
    ap.add_argument("--warp", type=float, default=0.0, metavar="PX",
                    help="displace the photographs' contours locally by about PX px (module docstring; 0: none)")
    ap.add_argument("--right-scale", type=float, default=None, metavar="S",
                    help="the right starts' error scale (PeerErrors.right_scale; default the preset's)")
    ap.add_argument("--cache", type=Path, default=None, help="keep and reuse the rendered scenes here")
    ap.add_argument("--out", type=Path, default=RESULTS / "peers_synth.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels
    from mirefine.eval.metrics import add_or_adi, mspd, mssd
    from mirefine.eval.scores import MSPD_THRESHOLDS, MSSD_THRESHOLDS
    from mirefine.models.symmetry import symmetries_for, symmetry_transformations
    from mirefine.refine import MultiViewRefiner, RefineConfig
    from mirefine.refine.types import View
    from mirefine.synth.estimator_errors import PeerErrors

    variants, configs = run_configs(args.variant)
    models = BopModels(args.lmo / "models")
    rows, t0 = [], time.perf_counter()
    for obj_id in args.objects:
        info, model = models.info[obj_id], models.load(obj_id)
        symmetries = symmetries_for(info, RefineConfig().symmetry_steps)
        scenes = load_scenes(models, obj_id, args.scenes, args.views, args.cache)
        refiners = {label: MultiViewRefiner(model, cfg, symmetries=symmetries) for label, cfg in configs.items()}

        syms = symmetry_transformations(info.symmetries_discrete, info.symmetries_continuous, info.diameter)

        def error(P, T):
            return add_or_adi(P[:3, :3], P[:3, 3], T[:3, :3], T[:3, 3], model.vertices, info.is_symmetric) / \
                model.diameter

        def recall_errors(P, T, K):
            """(MSSD / diameter, MSPD in px at 640 width) of ``P`` against ``T``."""
            e_ssd = mssd(P[:3, :3], P[:3, 3], T[:3, :3], T[:3, 3], model.vertices, syms) / model.diameter
            e_spd = mspd(P[:3, :3], P[:3, 3], T[:3, :3], T[:3, 3], model.vertices, syms, K.matrix) * 640.0 / K.width
            return e_ssd, e_spd

        for p, preset in enumerate(args.presets):
            peers = PeerErrors(**PRESETS[preset], **({} if args.right_scale is None else
                                                     {"right_scale": args.right_scale}))
            errors = {"own": {}, **{label: {} for label in configs}}
            recall = {run: {} for run in errors}
            times = {label: [] for label in configs}
            for k, g in enumerate(scenes):
                truth = {v: g.model_to_camera(v) for v in range(len(g.rgb))}
                rng = np.random.default_rng([args.seed, obj_id, k, p])
                starts, _ = peers.estimates(truth, model.center, model.diameter, rng, symmetries)
                if not starts:                             # no view has a pose: every run fails the scene
                    for run in errors:
                        errors[run].update({(k, v): np.inf for v in truth})
                        recall[run].update({(k, v): (np.inf, np.inf) for v in truth})
                    continue
                rgb = photographs(g, model, args.mismatch, args.warp, args.seed, obj_id, k)
                views = [View(None, None, g.intrinsics[v], g.world_to_camera[v], starts.get(v), name=v, rgb=rgb[v])
                         for v in truth]
                errors["own"].update({(k, v): error(starts[v], truth[v]) if v in starts else np.inf for v in truth})
                recall["own"].update({(k, v): recall_errors(starts[v], truth[v], g.intrinsics[v]) if v in starts
                                      else (np.inf, np.inf) for v in truth})
                for label, refiner in refiners.items():
                    res = refiner.refine(views)
                    times[label].append(res.timings["total"])
                    errors[label].update({(k, v): error(res.poses[v], truth[v]) for v in truth})
                    recall[label].update({(k, v): recall_errors(res.poses[v], truth[v], g.intrinsics[v]) for v in truth})
            row = {"obj_id": obj_id, "name": NAMES.get(obj_id, str(obj_id)), "preset": preset, "runs": {}}
            for run, err in errors.items():
                e_ssd = np.array([r[0] for r in recall[run].values()])
                e_spd = np.array([r[1] for r in recall[run].values()])
                ar = 0.5 * (np.mean([np.mean(e_ssd < t) for t in MSSD_THRESHOLDS]) +
                            np.mean([np.mean(e_spd < t) for t in MSPD_THRESHOLDS]))
                res = {"success": 100 * float(np.mean([e < 0.1 for e in err.values()])), "ar": float(ar)}
                if run in times and times[run]:
                    res["s_per_group"] = float(np.median(times[run]))
                if run not in ("own", "consensus", "consensus_fused"):
                    res.update(against_consensus(err, errors["consensus"]))
                row["runs"][run] = res
            rows.append(row)
            print(f"obj {obj_id:>2} {row['name']:<12} {preset:<6}: " + "  ".join(
                f"{k} {v['success']:5.1f}/{v['ar']:.3f}" for k, v in row["runs"].items()) + "  " + "  ".join(
                f"[{k}: lost {v['lost']} rescued {v['rescued']} >0.3d {v['beyond_03']} med "
                f"{v['median_right_pct'] or 0:.2f} vs {v['consensus_median_right_pct'] or 0:.2f}% "
                f"{v['s_per_group']:.2f} s]" for k, v in row["runs"].items() if "lost" in v), flush=True)
    labels = ["own", *configs]
    summary = {}
    for preset in args.presets:
        sel = [r for r in rows if r["preset"] == preset]
        summary[preset] = {lab: {key: float(np.mean([r["runs"][lab][key] for r in sel]))
                                 for key in sel[0]["runs"][lab] if sel[0]["runs"][lab][key] is not None}
                           for lab in labels}
    print(f"\nmean over {len(args.objects)} objects, {args.scenes} scenes of {args.views} views "
          "(success %; lost / rescued / beyond 0.3 d per object; median error of the right-at-consensus, % d):")
    for preset, s in summary.items():
        print(f"{preset}: " + "  ".join(f"{lab} {s[lab]['success']:.1f}/{s[lab]['ar']:.3f}" for lab in labels))
        for lab in labels:
            if "lost" in s[lab]:
                print(f"    {lab}: lost {s[lab]['lost']:.2f} rescued {s[lab]['rescued']:.2f} beyond 0.3 d "
                      f"{s[lab]['beyond_03']:.2f}; median {s[lab].get('median_right_pct', float('nan')):.2f} vs "
                      f"{s[lab].get('consensus_median_right_pct', float('nan')):.2f}; {s[lab]['s_per_group']:.2f} s/group")
    write_json(args.out, {"benchmark": "peers_synth", "objects": args.objects, "scenes": args.scenes,
                          "views": args.views, "presets": {p: PRESETS[p] for p in args.presets},
                          "mismatch": args.mismatch, "warp": args.warp, "right_scale": args.right_scale,
                          "variants": {k: v for k, v in variants}, "summary": summary, "rows": rows,
                          "wall_s": time.perf_counter() - t0, "environment": environment()})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
