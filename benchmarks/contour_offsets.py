"""Where the photographs put the object's contour at the annotated pose: the signed offset between
the rendered silhouette and the photo's evidence along the rim normals, per object and per part
of the contour, on the real LM-O frames (issue 47, item 5: which part of the image cost's bias is
the model and which the photographs).

    python -m benchmarks.contour_offsets [--objects 1 5 6 8 9 10 11 12] [--out benchmarks/results/contour_offsets.json]

Per annotated instance (visible fraction >= 0.3): the photograph cropped as the image terms crop
it (:class:`mirefine.refine.image_terms.ImageTerms`, 128 px, margin 0.5) around the annotated
pose, the render's rim there (the 1000-face render model), and per rim point

* ``edge``: the signed position (photo px, + outward: the photo's edge lies outside the render)
  of the strongest gray-level step along the rim normal within +-8 crop px, where that step is
  at least a fifth of the crop's 95th-percentile gradient (else the point has no edge);
* ``region``: the region term's target, the colour model's expected contour position along the
  same line (:func:`mirefine.refine.image_terms.line_targets`), converted to photo px.

Rim points are split by part: ``occluded`` (another annotated object's render covers the rim
pixel's neighbourhood in front of the target), else ``base`` (normal pointing down in the image,
towards the table), ``top`` (pointing up) and ``side``. A uniform scale of the silhouette (a depth
bias) shows as offsets proportional to the rim point's radial distance: per object the fit
``offset = a + b q`` (``q``: the rim point's offset from the silhouette's centroid along its
normal, photo px) gives ``b`` (the implied depth bias is ``-b`` times the depth) and the spread
left after it (local mismatch).

``--synthetic`` measures ``benchmarks.image_synth``'s rendered scenes instead (``--cache``, 10
scenes of 4 views per object), with ``benchmarks.peers_synth``'s ``--mismatch`` and ``--warp``
applied as that benchmark applies them: the calibration of the synthetic mismatch against the
real frames' numbers (these scenes have no other annotated objects, so no ``occluded`` part).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, default_lmo, write_json
from mirefine.core.environment import environment

LINE = 8            # half-length of the edge search along the normal, crop px
MIN_VISIBLE = 0.3


def edge_offsets(gray: np.ndarray, pixels: np.ndarray, normals: np.ndarray, ref: float) -> np.ndarray:
    """Signed position (crop px, + outward) of the strongest step of ``gray`` along each normal
    within +-:data:`LINE`; NaN where the strongest is below a fifth of ``ref``."""
    import cv2

    s = np.arange(-LINE, LINE + 1, dtype=np.float64)
    pos = pixels[:, None, :] + s[None, :, None] * normals[:, None, :]
    vals = cv2.remap(gray.astype(np.float32), pos[..., 0].astype(np.float32), pos[..., 1].astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    step = np.abs(np.diff(vals, axis=1))                                     # between samples j and j+1
    j = np.argmax(step, axis=1)
    peak = step[np.arange(len(j)), j]
    left = step[np.arange(len(j)), np.maximum(j - 1, 0)]
    right = step[np.arange(len(j)), np.minimum(j + 1, step.shape[1] - 1)]
    denom = left - 2 * peak + right
    with np.errstate(divide="ignore", invalid="ignore"):
        sub = np.where(np.abs(denom) > 1e-12, 0.5 * (left - right) / denom, 0.0)   # parabola through the peak
    mids = 0.5 * (s[:-1] + s[1:])
    out = mids[j] + np.clip(sub, -0.5, 0.5)
    return np.where(peak >= 0.2 * ref, out, np.nan)


def rim_offsets(view, T, renderer, render_model, size: int, icfg):
    """At pose ``T`` of ``view``: ``(rim, edge, region, px, cams)``, the render's rim in the image
    terms' crop, each rim point's edge and region offsets in photo px (+ outward; the module
    docstring), photo px per crop px and the crop's cameras; None where the rim has < 10 points."""
    import cv2
    import torch

    from mirefine.core.geometry import Cameras
    from mirefine.refine.image_terms import ImageTerms

    terms = ImageTerms.for_views([view], [T], renderer, render_model, size, icfg)
    cams = Cameras(terms.photos.intrinsics, np.eye(4)[None])
    lin = terms.linearize(torch.as_tensor(T), cams)
    if len(lin.rim) < 10:
        return None
    px = terms.photos.crops[0].side / size                          # photo px per crop px
    gray = cv2.cvtColor(terms.photos.rgb[0], cv2.COLOR_RGB2GRAY)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    ref = float(np.percentile(np.hypot(gx, gy), 95)) / 4.0          # Sobel ~ 4x a one-pixel step
    return lin.rim, edge_offsets(gray, lin.rim.pixels, lin.rim.normals, ref) * px, lin.target * px, px, cams


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo())
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--synthetic", action="store_true", help="measure image_synth's scenes (module docstring)")
    ap.add_argument("--mismatch", type=float, default=0.0, help="with --synthetic: peers_synth's --mismatch")
    ap.add_argument("--warp", type=float, default=0.0, help="with --synthetic: peers_synth's --warp (px)")
    ap.add_argument("--cache", type=Path, default=None, help="with --synthetic: the scenes' cache")
    ap.add_argument("--out", type=Path, default=None,
                    help="default benchmarks/results/contour_offsets.json (contour_offsets_synth.json with --synthetic)")
    args = ap.parse_args()
    if args.out is None:
        args.out = RESULTS / ("contour_offsets_synth.json" if args.synthetic else "contour_offsets.json")

    import cv2
    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.refine.config import RefineConfig
    from mirefine.refine.types import View
    from mirefine.render import MitsubaRenderer

    cfg = RefineConfig()
    icfg = cfg.image
    models = BopModels(args.lmo / "models")
    size = cfg.render_size
    render_models = {o: models.load(o).decimated(cfg.faces) for o in NAMES}
    renderers = {o: MitsubaRenderer(m, size, size) for o, m in render_models.items()}
    if not args.synthetic:
        scene = BopScene(args.lmo / "test" / "000002")
        gts = {o: scene.gt_of(o) for o in NAMES}

    def instances(obj_id):
        """``(view, T, occluders)`` per instance measured; ``occluders(cams, own)`` is the crop's
        mask of other objects in front of the target (None: none known)."""
        if args.synthetic:
            from benchmarks.image_synth import load_scenes
            from benchmarks.peers_synth import photographs

            model = models.load(obj_id)
            for k, g in enumerate(load_scenes(models, obj_id, 10, 4, args.cache)):
                rgb = photographs(g, model, args.mismatch, args.warp, 0, obj_id, k)
                for v in range(len(rgb)):
                    T = g.model_to_camera(v)
                    yield View(None, None, g.intrinsics[v], np.eye(4), T, name=(k, v), rgb=rgb[v]), T, None, T[2, 3]
            return
        for im_id, gt in sorted(gts[obj_id].items()):
            if gt.visib_fract is not None and gt.visib_fract < MIN_VISIBLE:
                continue
            T = gt.model_to_camera

            def occluders(cams, own, im_id=im_id):
                depth = own.depth[0].numpy()
                occluder = np.zeros((size, size), bool)
                for other, g in gts.items():
                    if other == obj_id or im_id not in g:
                        continue
                    out = renderers[other].render(torch.as_tensor(g[im_id].model_to_camera), cams)
                    m, d = out.mask[0].numpy() > 0.5, out.depth[0].numpy()
                    front = m & ((depth <= 0) | (d < depth + 0.05 * models.info[obj_id].diameter) |
                                 ~(own.mask[0].numpy() > 0.5))
                    occluder |= front
                return occluder

            view = View(None, None, scene.cameras[im_id].intrinsics, np.eye(4), T, name=im_id,
                        rgb=scene.load_rgb(im_id))
            yield view, T, occluders, T[2, 3]

    t0 = time.perf_counter()
    per_object = {}
    for obj_id in args.objects:
        parts = {k: {"edge": [], "region": []} for k in ("base", "top", "side", "occluded")}
        fit_q, fit_e, frames, scales, depths = [], [], 0, [], []
        for view, T, occluders, z in instances(obj_id):
            measured = rim_offsets(view, T, renderers[obj_id], render_models[obj_id], size, icfg)
            if measured is None:
                continue
            rim, edge, region, px, cams = measured
            frames += 1
            depths.append(float(z))
            with torch.no_grad():
                own = renderers[obj_id].render(torch.as_tensor(T), cams)
                occluder = np.zeros((size, size), bool) if occluders is None else occluders(cams, own)
            near = cv2.dilate(occluder.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
            r, c = rim.pixels[:, 1].astype(int), rim.pixels[:, 0].astype(int)
            occluded = near[r, c]
            ny = rim.normals[:, 1]
            part = np.where(occluded, "occluded", np.where(ny > 0.5, "base", np.where(ny < -0.5, "top", "side")))
            for k in parts:
                sel = part == k
                parts[k]["edge"] += edge[sel].tolist()
                parts[k]["region"] += region[sel].tolist()
            mask = own.mask[0].numpy() > 0.5
            ys, xs = np.nonzero(mask)
            centroid = np.array([xs.mean(), ys.mean()])
            q = ((rim.pixels - centroid) * rim.normals).sum(1) * px
            clean = ~occluded & np.isfinite(edge)
            fit_q += q[clean].tolist()
            fit_e += edge[clean].tolist()
            scales.append(px)
        res = {"frames": frames, "photo_px_per_crop_px": float(np.median(scales)) if scales else None, "parts": {}}
        for k, v in parts.items():
            e = np.array(v["edge"], float)
            g = np.array(v["region"], float)
            ok = np.isfinite(e)
            res["parts"][k] = {"points": int(len(e)), "with_edge": float(ok.mean()) if len(e) else 0.0,
                               "edge_median_px": float(np.median(e[ok])) if ok.any() else None,
                               "edge_mad_px": float(np.median(np.abs(e[ok] - np.median(e[ok])))) if ok.any() else None,
                               "region_median_px": float(np.median(g)) if len(g) else None}
        if len(fit_q) > 20:
            q, e = np.array(fit_q), np.array(fit_e)
            A = np.stack([np.ones_like(q), q], 1)
            w = np.ones_like(q)
            for _ in range(5):                                               # robust (Huber-like) refits
                coef = np.linalg.lstsq(A * w[:, None], e * w, rcond=None)[0]
                resid = e - A @ coef
                scale = 1.4826 * np.median(np.abs(resid)) + 1e-9
                w = np.sqrt(np.minimum(1.0, 1.5 * scale / np.maximum(np.abs(resid), 1e-12)))
            z = float(np.median(depths))
            res["scale_fit"] = {"a_px": float(coef[0]), "b": float(coef[1]),
                                "depth_bias_mm": float(-coef[1] * z),
                                "depth_bias_pct_d": float(-100 * coef[1] * z / models.info[obj_id].diameter),
                                "residual_mad_px": float(np.median(np.abs(resid))),
                                "raw_mad_px": float(np.median(np.abs(e - np.median(e))))}
        per_object[NAMES[obj_id]] = res
        line = "  ".join(f"{k} {p['edge_median_px'] if p['edge_median_px'] is not None else float('nan'):+.2f}/"
                         f"{p['region_median_px'] if p['region_median_px'] is not None else float('nan'):+.2f} px "
                         f"({p['points']})" for k, p in res["parts"].items())
        fit = res.get("scale_fit", {})
        print(f"obj {obj_id:>2} {NAMES[obj_id]:<12} {frames} frames: edge/region median  {line}; scale fit a "
              f"{fit.get('a_px', float('nan')):+.2f} px b {fit.get('b', float('nan')):+.4f} (depth bias "
              f"{fit.get('depth_bias_pct_d', float('nan')):+.1f}% d), MAD {fit.get('raw_mad_px', float('nan')):.2f} -> "
              f"{fit.get('residual_mad_px', float('nan')):.2f} px", flush=True)
    write_json(args.out, {"benchmark": "contour_offsets", "objects": args.objects, "per_object": per_object,
                          "synthetic": args.synthetic, "mismatch": args.mismatch, "warp": args.warp,
                          "line_crop_px": LINE, "min_visible": MIN_VISIBLE, "wall_s": time.perf_counter() - t0,
                          "environment": environment()})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
