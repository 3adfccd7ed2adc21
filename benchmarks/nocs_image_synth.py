"""The network's NOCS loss with and without the image terms on synthetic multi-view scenes: the
validation set on which ``nocs+image``'s start contest is chosen (the real frames only report).

    python -m benchmarks.nocs_image_synth --checkpoint checkpoints/lmo.pt [--objects ...] [--scenes 10]
        [--views 4] [--agreements 1 0.5 0] [--input-noise 0] [--start-scales 0.5 1 2] [--cache DIR] [--pred-cache DIR]
        [--acceptance off on] [--image-weights 1 3 10] [--nocs-bias FRAC]
        [--safeguards agreement overrule none] [--solvers adam gauss_newton]

Scenes: :func:`mirefine.synth.multiview_scenes.multiview_scenes` (path-traced, clutter, each view
under its own lighting; kept in ``--cache`` as in :mod:`benchmarks.image_synth`). Each view is
predicted by the network alone (``predict_image`` with its detection candidates, native 320 px
detection), exactly as ``mirefine predict`` does on a BOP scene, and kept in ``--pred-cache``
(stamped with the checkpoint and settings like ``benchmarks.real_lmo``'s). The cameras are exact.
Runs: ``nocs`` (the paper's loss and today's start contest) and ``nocs+image`` for each
``ImageTermsConfig.start_agreement`` in ``--agreements`` (1: the agreement's pick, the image terms
only in the descent; lower: the image cost ranks the candidates), at each ``--image-weights``,
with and without the photographs' acceptance test (``--acceptance on off``,
``ImageTermsConfig.accept``). ``--nocs-bias`` moves the predictions of a scene alike in all its
views (a biased network); ``--safeguards`` chooses the nocs+image runs' safeguard: ``agreement``
(``RefineConfig.keep_better`` alone: the start where the predictions agree with it better),
``overrule`` (the default: the same, but the photographs overrule it where the refined pose's image
cost is lower, ``ImageTermsConfig.overrule``) or ``none``; ``--no-keep-better`` turns the safeguard
off in every run. Columns per object and run: the start's ADD(-S) success (how often the contest picks a right start), the refined success
(< 10% of the diameter), the median ADD(-S) in % of the diameter, seconds per group.

``--start-scales``: the convergence basin instead. Each view starts from its ground truth with
:class:`mirefine.synth.estimator_errors.EstimatorErrors` at each scale (as
:mod:`benchmarks.image_synth`'s starts) in place of its PnP pose; the contest is then the paper's
pick among those starts, and ``nocs`` and ``nocs+image`` refine from it.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, write_json
from benchmarks.image_synth import load_scenes
from mirefine.core.environment import environment


def predictions(net, models, obj_id: int, scenes, folder: Path, cfg) -> list:
    """Per scene and view the network's :class:`mirefine.data.predictions.Prediction`, read from
    ``folder`` or made and written there (view ``v`` of scene ``k`` as ``im_id = k * V + v``)."""
    from mirefine.data.predictions import prediction_path, read_prediction, write_prediction
    from mirefine.nets.predict import predict_image

    model = models.load(obj_id)
    out = []
    for k, g in enumerate(scenes):
        V, size = len(g.rgb), (g.rgb.shape[2], g.rgb.shape[1])
        row = []
        for v in range(V):
            path = prediction_path(folder, k * V + v, obj_id)
            if not path.is_file():
                nocs, mask, box, cands = predict_image(net, g.rgb[v], obj_id, cfg, model=model,
                                                       intrinsics=g.intrinsics[v], return_candidates=True)
                write_prediction(path, nocs, mask, cands, box=box)
            row.append(read_prediction(path, size))
        out.append(row)
    return out


def biased(row: list, model, fraction: float, rng) -> list:
    """Per view ``(nocs, mask, candidates)`` of the predictions ``row`` (one scene), every NOCS
    value in a mask moved by ``fraction`` of the diameter along one random direction, the same in
    every view and candidate (``fraction`` 0: as predicted)."""
    d = rng.normal(size=3)
    shift = fraction * model.diameter * d / np.linalg.norm(d) / np.asarray(model.bbox_size, dtype=np.float64)

    def move(nocs, mask):
        return np.where(np.asarray(mask)[..., None] > 0, nocs + shift, nocs).astype(np.float32), mask

    return [(*move(p.nocs, p.mask), tuple(move(n, m) for n, m in p.candidates())) for p in row]


def main() -> None:
    from benchmarks.common import default_lmo

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo(), help="the LM-O folder (its models)")
    ap.add_argument("--checkpoint", type=Path, default=Path("checkpoints/lmo.pt"))
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--agreements", type=float, nargs="+", default=[1.0, 0.5, 0.0],
                    help="ImageTermsConfig.start_agreement values of the nocs+image runs")
    ap.add_argument("--no-nocs", action="store_true", help="leave out the nocs run")
    ap.add_argument("--image-weights", type=float, nargs="+", default=None,
                    help="RefineConfig.image_weight values of the nocs+image runs (default: RefineConfig's; a run's "
                         "label names its weight where it is not 1)")
    ap.add_argument("--no-keep-better", action="store_true",
                    help="RefineConfig.keep_better off in every run (the safeguard that returns the start where the "
                         "predictions agree with it better)")
    ap.add_argument("--solvers", nargs="+", default=["adam"], choices=("adam", "gauss_newton"),
                    help="run every configuration with each of these solvers (RefineConfig.solver); the labels of "
                         "runs other than adam name theirs")
    ap.add_argument("--nocs-bias", type=float, default=0.0, metavar="FRAC",
                    help="shift every predicted NOCS value of a scene by this fraction of the diameter along one random "
                         "direction per scene, alike in all its views (a network biased the same way in every view)")
    ap.add_argument("--acceptance", nargs="+", default=["off"], choices=("on", "off"),
                    help="ImageTermsConfig.accept of the nocs+image runs: 'off' (the default: the descent's pose), 'on' "
                         "(the start where the photographs favour it), or both")
    ap.add_argument("--safeguards", nargs="+", default=["overrule"], choices=("agreement", "overrule", "none"),
                    help="the nocs+image runs' safeguard: 'overrule' (the default: RefineConfig.keep_better, which the "
                         "photographs overrule: ImageTermsConfig.overrule), 'agreement' (keep_better alone), 'none', or "
                         "several")
    ap.add_argument("--detect-width", type=int, default=320, help="PredictConfig.detect_width (the scenes' width)")
    ap.add_argument("--input-noise", type=float, default=0.0, help="PredictConfig.input_noise (harder predictions)")
    ap.add_argument("--start-scales", type=float, nargs="*", default=None,
                    help="start every view from its truth with the estimator error model at these scales (no PnP)")
    ap.add_argument("--cache", type=Path, default=None, help="keep and reuse the rendered scenes here")
    ap.add_argument("--pred-cache", type=Path, default=None, help="keep and reuse the predictions here")
    ap.add_argument("--out", type=Path, default=RESULTS / "nocs_image_synth.json")
    args = ap.parse_args()

    import tempfile

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels
    from mirefine.eval.metrics import add, adi
    from mirefine.models.symmetry import symmetries_for
    from mirefine.nets.checkpoint import checkpoint_label, load_network
    from mirefine.nets.inference import PredictConfig
    from mirefine.pipelines.real_frames import PredictionCache
    from mirefine.refine import MultiViewRefiner, RefineConfig
    from mirefine.refine.config import ImageTermsConfig
    from mirefine.refine.types import View
    from mirefine.synth.estimator_errors import EstimatorErrors

    pcfg = PredictConfig(detect_width=args.detect_width, input_noise=args.input_noise)
    tmp = None
    if args.pred_cache is None:
        tmp = tempfile.TemporaryDirectory()
    pred_dir = PredictionCache(args.pred_cache or tmp.name, args.checkpoint, pcfg).open()
    keep = not args.no_keep_better
    runs = [(label + ("" if solver == "adam" else f" {solver}"), replace(config, solver=solver))
            for solver in args.solvers for label, config in (
                ([("nocs", RefineConfig(loss="nocs", keep_better=keep))] if not args.no_nocs else []) + [
                    (f"nocs+image a={a:g}" + (" accept" if on == "on" else "") + ("" if w == 1 else f" w={w:g}")
                     + ("" if g == "agreement" else f" {g}"),
                     RefineConfig(loss="nocs+image", image_weight=w, keep_better=keep and g != "none",
                                  image=ImageTermsConfig(start_agreement=a, accept=on == "on", overrule=g == "overrule")))
                    for a in args.agreements for on in args.acceptance
                    for w in (args.image_weights or [RefineConfig().image_weight]) for g in args.safeguards])]
    models = BopModels(args.lmo / "models")
    rows, t0 = [], time.perf_counter()
    for obj_id in args.objects:
        info, model = models.info[obj_id], models.load(obj_id)
        f = adi if info.is_symmetric else add
        scenes = load_scenes(models, obj_id, args.scenes, args.views, args.cache)
        net = load_network(args.checkpoint, obj_id)
        preds = predictions(net, models, obj_id, scenes, pred_dir, pcfg)
        preds = [biased(row, model, args.nocs_bias, np.random.default_rng([2, obj_id, k]))   # (nocs, mask, candidates)
                 for k, row in enumerate(preds)]

        def error(P, T):
            return f(P[:3, :3], P[:3, 3], T[:3, :3], T[:3, 3], model.vertices) / model.diameter

        for (label, config), scale in [(r, s) for s in (args.start_scales or [None]) for r in runs]:
            symmetries = symmetries_for(info, config.symmetry_steps)
            refiner = MultiViewRefiner(model, config, symmetries=symmetries)
            start, refined, times, changed, rejected, kept, overruled = [], [], [], 0, 0, 0, 0
            for k, (g, p) in enumerate(zip(scenes, preds)):
                inits = [None] * len(g.rgb)
                if scale is not None:
                    truth = {v: g.model_to_camera(v) for v in range(len(g.rgb))}
                    est = EstimatorErrors(scale=scale).estimates(truth, model.center, model.diameter,
                                                                 np.random.default_rng([0, obj_id, k]))
                    inits = [est[v] for v in range(len(g.rgb))]
                views = [View(p[v][0], p[v][1], g.intrinsics[v], g.world_to_camera[v], inits[v], name=v,
                              candidates=p[v][2], rgb=g.rgb[v]) for v in range(len(g.rgb))]
                res = refiner.refine(views)
                for v in range(len(g.rgb)):
                    truth = g.model_to_camera(v)
                    ok = res.ok and res.poses is not None
                    start.append(error(res.start_poses[v], truth) if ok else np.inf)
                    refined.append(error(res.poses[v], truth) if ok else np.inf)
                times.append(res.timings["total"])
                if res.contest and res.contest.get("winner") != res.contest.get("agreement_winner"):
                    changed += 1
                test = (res.acceptance or {}).get("test")
                rejected += bool(test == "accept" and not res.acceptance["accepted"])
                overruled += bool(test == "overrule" and res.acceptance["accepted"])
                kept += bool(res.kept_initial)
            label_run = label if scale is None else f"{label} x{scale:g}"
            row = {"obj_id": obj_id, "name": NAMES.get(obj_id, str(obj_id)), "run": label_run, "start_scale": scale,
                   "start": 100 * float(np.mean(np.array(start) < 0.1)),
                   "refined": 100 * float(np.mean(np.array(refined) < 0.1)),
                   "median_add_pct": 100 * float(np.median(refined)), "s_per_group": float(np.median(times)),
                   "contest_changed": changed, "acceptance_rejected": rejected, "start_kept": kept,
                   "safeguard_overruled": overruled}
            rows.append(row)
            print(f"obj {obj_id:>2} {row['name']:<12} {label_run:<22} start {row['start']:5.1f}  refined "
                  f"{row['refined']:5.1f}  median ADD {row['median_add_pct']:6.2f}%  {row['s_per_group']:.2f} s/group"
                  f"  image changed the start in {changed}/{len(scenes)}, rejected the descent in {rejected}, start kept in "
                  f"{kept}, safeguard overruled in {overruled}", flush=True)
    labels = list(dict.fromkeys(r["run"] for r in rows))
    summary = {label: {k: float(np.mean([r[k] for r in rows if r["run"] == label]))
                       for k in ("start", "refined", "median_add_pct", "s_per_group")} for label in labels}
    print(f"\nmean over {len(args.objects)} objects, {args.scenes} scenes of {args.views} views:")
    print(f"{'run':<24}{'start':>8}{'refined':>9}{'median ADD %':>14}{'s/group':>9}")
    for label, s in summary.items():
        print(f"{label:<24}{s['start']:>8.1f}{s['refined']:>9.1f}{s['median_add_pct']:>14.2f}{s['s_per_group']:>9.2f}")
    write_json(args.out, {"benchmark": "nocs_image_synth", "checkpoint": checkpoint_label(args.checkpoint),
                          "objects": args.objects, "scenes": args.scenes, "views": args.views,
                          "predict_config": {"detect_width": pcfg.detect_width, "input_noise": pcfg.input_noise},
                          "nocs_bias": args.nocs_bias, "keep_better": keep,
                          "start_scales": args.start_scales,
                          "summary": summary, "rows": rows, "wall_s": time.perf_counter() - t0,
                          "environment": environment()})
    print(f"wrote {args.out}")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
