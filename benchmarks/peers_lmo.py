"""Other methods' real poses on the real LM-O frames: each method's own single-view poses, their
renderer-free robust multi-view consensus, and mirefine's refinement of them from the photographs.

    python -m benchmarks.peers_lmo [--methods gdrnpp zebrapose epos] [--objects 1 5 6 8 9 10 11 12]
        [--seeds 0 1 2] [--views 4] [--variant LABEL [FIELD=VALUE ...]] ... [--peers DIR]
        [--out benchmarks/results/peers_lmo.json]

The estimates are ``../shared/data/peer_estimates/{method}.csv`` (BOP results CSVs of GDRNPP,
ZebraPose and EPOS on the 50 shared frames; read in place, never copied). Per method, object and
seed, the frames are split into random groups of ``--views`` (the paper's protocol: relative
cameras from the object's ground truth; every annotated frame is grouped, also those the method
gave no pose, which get the group's pose), then

* ``own``: the method's poses as they are (per image its highest-scored row);
* ``consensus``: ``mirefine refine --loss consensus`` (:mod:`mirefine.init.consensus`);
* each ``--variant`` (default one, ``refined``, at today's defaults): ``mirefine refine --loss
  image`` with the variant's settings (``FIELD=VALUE`` of :class:`RefineConfig` or its
  :class:`ImageTermsConfig`, as ``benchmarks.image_synth``'s ``--set``), all through
  :func:`mirefine.pipelines.refine_scene.refine_scene`.

Per object and run: ADD(-S) < 0.1 d success over all annotated instances (a missing estimate is
a failure, as the peers' README counts), AR = mean of AR_MSSD and AR_MSPD as ``mirefine eval``
computes them (BOP's visibility rule; these frames have no depth, so no VSD), the median ADD(-S)
(% of the diameter) of the instances the consensus has right, the two-way flips against the
consensus (right there and wrong after; wrong there and right after), the largest error of an
instance the consensus has right, and seconds per group (median). Means are over the objects
and seeds; ``ar`` pools every target of the method, as BOP does.

These frames are a report, not a tuning set: decide on synthetic scenes (``benchmarks.image_synth``).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, REPO, RESULTS, default_lmo, write_json
from benchmarks.image_synth import parse_settings
from mirefine.core.environment import environment

METHODS = ("gdrnpp", "zebrapose", "epos")


def default_peers() -> Path:
    return REPO.parent / "shared" / "data" / "peer_estimates"


def instance_errors(estimates, gts: dict, model, symmetric: bool) -> dict:
    """``{im_id: ADD(-S) / diameter}`` of ``estimates`` (:class:`PoseEstimate`, the highest score per
    image) at the annotated instances ``gts``; inf where there is none."""
    from mirefine.eval.metrics import add_or_adi

    best = {}
    for e in estimates:
        if e.im_id in gts and (e.im_id not in best or e.score > best[e.im_id].score):
            best[e.im_id] = e
    out = {}
    for i, g in gts.items():
        e = best.get(i)
        T = g.model_to_camera
        out[i] = float("inf") if e is None else \
            add_or_adi(e.R, e.t, T[:3, :3], T[:3, 3], model.vertices, symmetric) / model.diameter
    return out


def recalls(models, scene, estimates) -> dict:
    """``mirefine eval``'s AR_MSSD and AR_MSPD of ``estimates`` (one object) and their mean."""
    from mirefine.eval.scores import compute_errors, summarize

    ev = summarize(compute_errors(models, scene, estimates, with_vsd=False), models, has_vsd=False)
    m = ev.mean
    return {"ar_mssd": m["ar_mssd"], "ar_mspd": m["ar_mspd"], "ar": 0.5 * (m["ar_mssd"] + m["ar_mspd"]),
            "errors": [(r.im_id, r.mssd, r.mspd) for r in ev.rows]}


def against_consensus(errors: dict, consensus: dict) -> dict:
    """What a run did where the consensus was right and where it was wrong (fractions of the diameter)."""
    right = [i for i, e in consensus.items() if e < 0.1]
    wrong = [i for i, e in consensus.items() if not e < 0.1]
    return {"median_right_pct": 100 * float(np.median([errors[i] for i in right])) if right else None,
            "consensus_median_right_pct": 100 * float(np.median([consensus[i] for i in right])) if right else None,
            "lost": sum(errors[i] >= 0.1 for i in right), "rescued": sum(errors[i] < 0.1 for i in wrong),
            "consensus_right": len(right), "max_right": float(max([errors[i] for i in right], default=0.0)),
            "beyond_03": sum(errors[i] > 0.3 for i in right)}


def pooled_ar(recs: list) -> float:
    """AR over every target of the given per-(object, seed) records at once (BOP's pooled recall)."""
    from mirefine.eval.scores import MSPD_THRESHOLDS, MSSD_THRESHOLDS

    mssd = np.array([e[1] / e[3] for r in recs for e in r])             # (mssd / diameter)
    mspd = np.array([e[2] for r in recs for e in r])
    ar_mssd = np.mean([np.mean(mssd < t) for t in MSSD_THRESHOLDS])
    ar_mspd = np.mean([np.mean(mspd < t) for t in MSPD_THRESHOLDS])
    return float(0.5 * (ar_mssd + ar_mspd))


def add_variant_argument(ap) -> None:
    ap.add_argument("--variant", nargs="+", action="append", metavar=("LABEL", "FIELD=VALUE"),
                    help="a refinement run: its label and settings (repeatable; default: 'refined', today's defaults)")


def run_configs(variant_args) -> tuple[list, dict]:
    """``(variants, configs)``: the ``--variant`` runs as ``[(label, [FIELD=VALUE ...])]`` and every
    run's :class:`RefineConfig` by label: ``consensus`` (the robust consensus averaged, as the
    issue defines it), ``consensus_fused`` (reprojection-fused, ``--loss consensus``'s default)
    and each variant's image loss."""
    from mirefine.refine import RefineConfig
    from mirefine.refine.config import ImageTermsConfig

    variants = [("refined", [])] if not variant_args else [(v[0], v[1:]) for v in variant_args]
    configs = {"consensus": RefineConfig(loss="consensus", image=ImageTermsConfig(fusion="mean")),
               "consensus_fused": RefineConfig(loss="consensus", image=ImageTermsConfig(fusion="reprojection"))}
    for label, pairs in variants:
        top, image = parse_settings(pairs)
        configs[label] = RefineConfig(**{"loss": "image", **top}, image=ImageTermsConfig(**image))
    return variants, configs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo(), help="the LM-O folder (BOP format)")
    ap.add_argument("--peers", type=Path, default=default_peers(), help="the folder of the methods' CSVs")
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--views", type=int, default=4)
    add_variant_argument(ap)
    ap.add_argument("--out", type=Path, default=RESULTS / "peers_lmo.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.results import read_results
    from mirefine.data.starts import starting_poses
    from mirefine.models.symmetry import symmetries_for
    from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene
    from mirefine.refine import MultiViewRefiner, RefineConfig

    variants, configs = run_configs(args.variant)
    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    quiet = dict(log=lambda m: None)
    rows, t0 = [], time.perf_counter()
    for method in args.methods:
        csv = args.peers / f"{method}.csv"
        all_rows = read_results(csv)
        for obj_id in args.objects:
            info, model = models.info[obj_id], models.load(obj_id)
            symmetries = symmetries_for(info, RefineConfig().symmetry_steps)
            refiners = {label: MultiViewRefiner(model, cfg, symmetries=symmetries) for label, cfg in configs.items()}
            gts = scene.gt_of(obj_id)
            starts = starting_poses(csv, models, scene, obj_id, rows=all_rows, **quiet)
            own_est = [e for e in all_rows if e.obj_id == obj_id and e.scene_id == scene.scene_id]
            own_err = instance_errors(own_est, gts, model, info.is_symmetric)
            own_ar = recalls(models, scene, own_est)
            for seed in args.seeds:
                run = SceneRunConfig(args.views, "random", seed, "gt")
                row = {"method": method, "obj_id": obj_id, "name": NAMES[obj_id], "seed": seed, "runs": {}}
                row["runs"]["own"] = {"success": 100 * float(np.mean([e < 0.1 for e in own_err.values()])),
                                      "ar": own_ar["ar"], "ar_mssd": own_ar["ar_mssd"], "ar_mspd": own_ar["ar_mspd"],
                                      "errors": own_err, "recall_errors": own_ar["errors"]}
                cons_err = None
                for label, refiner in refiners.items():
                    t = time.perf_counter()
                    est, reports = refine_scene(models, scene, obj_id, run, refiner=refiner, init_poses=starts,
                                                pred_dir=scene.path, **quiet)
                    err = instance_errors(est, gts, model, info.is_symmetric)
                    ar = recalls(models, scene, est)
                    res = {"success": 100 * float(np.mean([e < 0.1 for e in err.values()])), "ar": ar["ar"],
                           "ar_mssd": ar["ar_mssd"], "ar_mspd": ar["ar_mspd"], "errors": err,
                           "recall_errors": ar["errors"],
                           "s_per_group": float(np.median([r.time_s + r.init_time_s for r in reports])),
                           "groups": [{"im_ids": r.im_ids, "winner": (r.contest or {}).get("winner"),
                                       "consensus": r.consensus, "acceptance": r.acceptance,
                                       "statuses": [v["status"] for v in r.views]} for r in reports],
                           "wall_s": time.perf_counter() - t}
                    if label == "consensus":
                        cons_err = err
                    else:
                        res.update(against_consensus(err, cons_err))
                    row["runs"][label] = res
                rows.append(row)
                print(f"{method:<10} obj {obj_id:>2} {NAMES[obj_id]:<12} seed {seed}: " + "  ".join(
                    f"{k} {v['success']:5.1f}/{v['ar']:.3f}" for k, v in row["runs"].items()) + "  " + "  ".join(
                    f"[{k}: lost {v['lost']} rescued {v['rescued']} med {v['median_right_pct'] or 0:.1f} vs "
                    f"{v['consensus_median_right_pct'] or 0:.1f}% {v['s_per_group']:.2f} s]"
                    for k, v in row["runs"].items() if "lost" in v), flush=True)
    summary = summarize_rows(rows, models, ["own", *configs])
    print_summary(summary, args.methods, ["own", *configs])
    write_json(args.out, {"benchmark": "peers_lmo", "methods": args.methods, "objects": args.objects,
                          "seeds": args.seeds, "views": args.views, "variants": {k: v for k, v in variants},
                          "summary": summary, "rows": slim(rows), "wall_s": time.perf_counter() - t0,
                          "environment": environment()})
    print(f"wrote {args.out}")


def slim(rows: list) -> list:
    """The rows as the JSON keeps them: per-instance ADD(-S) errors to 4 decimals, per group
    ``[im_ids, contest winner, the consensus's cluster sizes, the judge's verdict]``, without the
    per-target MSSD/MSPD lists (the summary holds their recalls)."""
    out = []
    for r in rows:
        runs = {}
        for label, run in r["runs"].items():
            run = {k: v for k, v in run.items() if k != "recall_errors"}
            run["errors"] = {i: (round(e, 4) if e is not None and np.isfinite(e) else None)
                             for i, e in run["errors"].items()}
            run["groups"] = [[g["im_ids"], g["winner"], (g["consensus"] or {}).get("clusters"),
                              None if g["acceptance"] is None else g["acceptance"]["accepted"]]
                             for g in run.get("groups", [])]
            runs[label] = run
        out.append({**r, "runs": runs})
    return out


def summarize_rows(rows: list, models, labels: list) -> dict:
    """Per method: per object (mean over seeds) and over the objects, every run's numbers."""
    out = {}
    keys = ("success", "ar", "ar_mssd", "ar_mspd", "median_right_pct", "consensus_median_right_pct", "lost",
            "rescued", "beyond_03", "s_per_group")
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        per_object = {}
        for name in dict.fromkeys(r["name"] for r in mine):
            sel = [r for r in mine if r["name"] == name]
            per_object[name] = {lab: {k: float(np.mean([r["runs"][lab][k] for r in sel]))
                                      for k in keys if k in sel[0]["runs"][lab] and sel[0]["runs"][lab][k] is not None}
                                for lab in labels}
        mean = {}
        for lab in labels:
            vals = {k: float(np.mean([v[lab][k] for v in per_object.values() if k in v[lab]]))
                    for k in keys if any(k in v[lab] for v in per_object.values())}
            recs = [[(i, ms, mp, models.info[r["obj_id"]].diameter) for i, ms, mp in r["runs"][lab]["recall_errors"]]
                    for r in mine]
            vals["ar_pooled"] = pooled_ar(recs)
            if lab not in ("own", "consensus", "consensus_fused"):
                vals["worst_vs_consensus"] = float(min(v[lab]["success"] - v["consensus"]["success"]
                                                       for v in per_object.values()))
            mean[lab] = vals
        out[method] = {"per_object": per_object, "mean": mean}
    return out


def print_summary(summary: dict, methods: list, labels: list) -> None:
    for method in methods:
        if method not in summary:
            continue
        s = summary[method]
        print(f"\n{method}: ADD(-S) < 0.1 d success % / AR (mean of AR_MSSD, AR_MSPD), mean over seeds")
        print(f"{'object':<13}" + "".join(f"{lab:>22}" for lab in labels) + "   lost/rescued, median right %")
        for name, v in s["per_object"].items():
            extra = "  ".join(f"{lab}: {v[lab].get('lost', 0):.1f}/{v[lab].get('rescued', 0):.1f}, "
                              f"{v[lab].get('median_right_pct', float('nan')):.1f} vs "
                              f"{v[lab].get('consensus_median_right_pct', float('nan')):.1f}"
                              for lab in labels if "lost" in v[lab])
            print(f"{name:<13}" + "".join(f"{v[lab]['success']:>14.1f} / {v[lab]['ar']:.3f}" for lab in labels)
                  + "   " + extra)
        m = s["mean"]
        print(f"{'mean':<13}" + "".join(f"{m[lab]['success']:>14.1f} / {m[lab]['ar']:.3f}" for lab in labels))
        print(f"{'pooled AR':<13}" + "".join(f"{m[lab]['ar_pooled']:>22.3f}" for lab in labels))
        for lab in labels:
            if "worst_vs_consensus" in m[lab]:
                print(f"  {lab}: worst object vs consensus {m[lab]['worst_vs_consensus']:+.1f}; beyond 0.3 d of the "
                      f"right-at-consensus: {m[lab].get('beyond_03', 0):.2f} per object; {m[lab]['s_per_group']:.2f} "
                      "s per group")


if __name__ == "__main__":
    main()
