"""The run's page at batch scale: ``mirefine report`` on ``benchmarks.batch``'s dataset (a few hundred
groups), its time and its size.

    python -m benchmarks.report [--scenes 8] [--frames 100] [--views 4] [--solver gauss_newton]
                                [--work DIR] [--out benchmarks/results/report.json]

The dataset is ``benchmarks.batch``'s (:func:`benchmarks.batch.build_dataset`: ``scenes x frames /
views`` groups of the bundled default object), given photographs: each frame's object in the NOCS
colours of its prediction over uniform noise of the image's size, which PNG cannot compress
(decoding it costs what a real photograph costs). One ``mirefine batch`` refines it (in this process, ``--solver``; kept in
``--work`` and reused), then ``mirefine report`` runs as a fresh command, twice: the wall time of
each (Python's start and imports included), the report's own time, its size on disk and its files.
Prints a table and writes JSON.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.batch import build_dataset
from benchmarks.common import RESULTS, write_json
from mirefine.core.environment import environment


def add_photographs(scene_dirs: list, seed: int = 0) -> None:
    """``rgb/`` for every scene that has none: each frame's object in its prediction's NOCS colours
    (inside the predicted mask) over uniform noise."""
    import cv2

    from mirefine.core.io import nocs_to_rgb8
    from mirefine.data.bop import BopScene
    from mirefine.data.predictions import prediction_path, read_prediction

    rng = np.random.default_rng(seed)
    for scene_dir in scene_dirs:
        rgb = scene_dir / "rgb"
        if (scene_dir / "rgb.complete").is_file():
            continue
        rgb.mkdir(exist_ok=True)
        scene = BopScene(scene_dir)
        w, h = scene.image_size
        for im_id in sorted(scene.cameras):
            pred = read_prediction(prediction_path(scene.path / "pred", im_id, 1))
            nocs, mask = pred.nocs, pred.mask > 0.5
            img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            obj = nocs_to_rgb8(nocs, mask)
            img[mask] = obj[mask]
            cv2.imwrite(str(rgb / f"{im_id:06d}.png"), img[..., ::-1])
        (scene_dir / "rgb.complete").write_text("ok\n")


def folder_size(path: Path) -> tuple[int, int]:
    files = [p for p in path.rglob("*") if p.is_file()]
    return sum(p.stat().st_size for p in files), len(files)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--solver", default="gauss_newton")
    ap.add_argument("--work", type=Path, default=Path("/tmp/mirefine-bench-batch"))
    ap.add_argument("--out", type=Path, default=RESULTS / "report.json")
    args = ap.parse_args()

    args.work.mkdir(parents=True, exist_ok=True)
    models_dir, scene_dirs = build_dataset(args.work, args.scenes, args.frames)
    add_photographs(scene_dirs)
    run = args.work / f"report_run_{args.solver}_v{args.views}"
    if not (run / "results.json").is_file():
        cmd = [sys.executable, "-m", "mirefine", "batch", "--models", str(models_dir), "--scenes",
               *map(str, scene_dirs), "--obj-id", "1", "--views", str(args.views), "--solver", args.solver,
               "-o", str(run), "--quiet"]
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-4000:]}")
        print(f"batch: {time.perf_counter() - t:.0f} s")
    groups = len(json.loads((run / "results.json").read_text())["groups"])
    rows = []
    for attempt in (1, 2):
        cmd = [sys.executable, "-m", "mirefine", "report", str(run)]
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-4000:]}")
        page = run / "report" / "index.html"
        data = json.loads(page.read_text().split('id="run-data">')[1].split("</script>")[0].replace("<\\/", "</"))
        size, files = folder_size(page.parent)
        rows.append({"attempt": attempt, "groups": groups, "wall_s": wall, "report_s": data["summary"]["report_s"],
                     "size_mb": size / 2 ** 20, "html_mb": page.stat().st_size / 2 ** 20, "files": files,
                     "thumbnails": data["summary"]["views_with_photo"]})
    print(f"\nmirefine report on mirefine batch's output: {args.scenes} scenes x {args.frames} frames, {args.views} "
          f"views per group ({groups} groups)")
    print(f"{'run':>3} {'groups':>6} {'wall s':>7} {'report s':>8} {'size MB':>7} {'html MB':>7} {'files':>5} "
          f"{'thumbs':>6}")
    for r in rows:
        print(f"{r['attempt']:>3} {r['groups']:>6} {r['wall_s']:>7.1f} {r['report_s']:>8.1f} {r['size_mb']:>7.1f} "
              f"{r['html_mb']:>7.2f} {r['files']:>5} {r['thumbnails']:>6}")
    write_json(args.out, {"benchmark": "report", "environment": environment(), "scenes": args.scenes,
                          "frames": args.frames, "views": args.views, "solver": args.solver, "runs": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
