"""A run's page (``mirefine report``, ``--report``): one offline HTML file with its pictures
beside it, for a ``refine``/``pipeline`` output or a ``batch`` folder
(:func:`mirefine.data.run_record.read_run`).

The page holds a summary (settings; groups refined, resumed, failed, skipped; time per group;
where the scenes have ground truth, ADD(-S) success and BOP's recalls per object for the start and
the refined poses, as ``mirefine eval`` computes them) and one card per group (each view's crop
with the start's, the refined and the true outline, the views' status, the contest, the judge's
verdict, the loss per iteration), sorted and filtered in the browser, a page of cards at a time.
Everything is inlined (a ``file://`` page cannot fetch data) and nothing is loaded from the
network. The folder is written whole beside the old one and swapped in, so a report is never left
half written; a folder that is not a report is never replaced."""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError
from mirefine.data.run_record import RunRecord, read_run

#: The file that marks a folder as a report (and so as one a new report may replace).
MARKER = ".mirefine-report"
#: Cards per page of the browser's list: the DOM stays small for batches of thousands of groups.
PAGE_SIZE = 48
#: Faces of the meshes whose silhouettes outline the thumbnails.
OUTLINE_FACES = 3000
#: Model points of the ADD(-S) distances on the cards (the summary uses the full mesh, as ``eval``).
CARD_POINTS = 1000


def default_report_dir(run_path) -> Path:
    """Where a run's report goes by default: ``run/ape_report/`` for ``run/ape.csv``,
    ``OUT/report/`` for a batch folder ``OUT``."""
    p = Path(run_path)
    return p / "report" if p.is_dir() else p.with_name(p.stem + "_report")


def write_report(run_path, out_dir=None, thumb_size: int = 176, log=print) -> Path:
    """Write the page of the run at ``run_path`` into ``out_dir`` (default
    :func:`default_report_dir`): ``index.html`` and ``img/``; returns the page's path."""
    t0 = time.perf_counter()
    run = read_run(run_path)
    out_dir = Path(out_dir) if out_dir is not None else default_report_dir(run_path)
    _check_out_dir(out_dir, run)
    tmp = out_dir.with_name(f".{out_dir.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "img").mkdir(parents=True)
    try:
        data = page_data(run, tmp / "img", thumb_size)
        data["summary"]["report_s"] = round(time.perf_counter() - t0, 2)
        (tmp / "index.html").write_text(render_page(data), encoding="utf-8")
        (tmp / MARKER).write_text("written by mirefine report; a new report of the run replaces this folder\n")
        _swap_in(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    log(f"report: {len(run.groups)} group(s) in {time.perf_counter() - t0:.1f} s: {out_dir / 'index.html'}")
    return out_dir / "index.html"


def _check_out_dir(out_dir: Path, run: RunRecord) -> None:
    """The report folder may be new, empty or an earlier report (:data:`MARKER`); never one of the
    run's inputs or a folder of anything else."""
    from mirefine.core.io import check_output_dir

    inputs = [run.results_csv, run.results_json, run.models, *run.scene_paths.values()]
    check_output_dir(out_dir, "report folder", [p for p in inputs if p is not None])
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / MARKER).is_file():
        raise InputError(f"report folder {out_dir} holds files and is not a mirefine report (no {MARKER} in it): "
                         "choose a new or empty folder with -o")


def _swap_in(tmp: Path, out_dir: Path) -> None:
    old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
    if out_dir.exists():
        out_dir.rename(old)
    tmp.rename(out_dir)
    shutil.rmtree(old, ignore_errors=True)


# ------------------------------------------------------------------------------------- the data
def page_data(run: RunRecord, img_dir: Path, thumb_size: int = 176) -> dict:
    """Everything the page shows, as JSON-able data; writes the thumbnails into ``img_dir``."""
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.eval.tables import object_label, object_names

    missing = list(run.missing)
    models = BopModels(run.models) if run.models is not None else None
    if models is None:
        missing.append("the models folder was not found: no outlines, no errors")
    names = object_names(models.path) if models is not None else {}
    scenes = {}
    for sid, path in run.scene_paths.items():
        try:
            scenes[sid] = BopScene(path)
        except InputError as exc:
            missing.append(f"scene {sid} cannot be read ({exc}): no photographs for its groups")
    cards = _Cards(run, models, scenes, img_dir, thumb_size)
    groups = [cards.card(g) for g in run.groups]
    cards.draw()
    metrics = scene_metrics(run, models, scenes, cards.start_estimates) if models is not None else None
    times = [g["t"] for g in groups if g["t"] is not None]
    summary = {"kind": run.kind, "command": run.settings.get("command"), "settings": run.settings,
               "counts": run.counts, "results_csv": str(run.results_csv), "results_json": str(run.results_json),
               "time_median_s": float(np.median(times)) if times else None,
               "time_mean_s": float(np.mean(times)) if times else None, "missing": missing,
               "failed": run.failed, "skipped": run.skipped, "views_with_photo": cards.thumbs}
    objects = {str(o): object_label(o, names) for o in sorted({g.obj_id for g in run.groups})}
    return {"summary": summary, "metrics": metrics, "groups": groups, "objects": objects, "page_size": PAGE_SIZE}


class _Cards:
    """Per group the card's data and its views' thumbnails; the start's pose per image as estimates
    (for the summary's start column)."""

    def __init__(self, run, models, scenes, img_dir, thumb_size):
        self.run, self.models, self.scenes, self.img_dir, self.size = run, models, scenes, img_dir, thumb_size
        self.start_estimates, self.thumbs, self.jobs = [], 0, []
        self._points: dict = {}

    def _object(self, obj_id):
        if obj_id not in self._points:
            full = self.models.load(obj_id)
            step = max(1, len(full.vertices) // CARD_POINTS)
            self._points[obj_id] = (full.vertices[::step], self.models.load(obj_id, OUTLINE_FACES), full.vertices)
        return self._points[obj_id]

    def card(self, g) -> dict:
        from mirefine.data.results import PoseEstimate

        r = g.report
        ims = g.im_ids
        refined = _poses(r.get("poses"))
        if refined is None:                     # an older run: the refined poses from the results CSV
            rows = self.run.estimates_of(g.scene_id, g.obj_id)
            refined = [rows[i].model_to_camera if i in rows else None for i in ims]
        start = _poses(r.get("start_poses")) or [None] * len(ims)
        scene = self.scenes.get(g.scene_id)
        info = self.models.info.get(g.obj_id) if self.models is not None else None
        views, errors, start_errors = [], [], []
        for k, im in enumerate(ims):
            status = r["views"][k]["status"] if k < len(r.get("views", [])) else None
            gt = scene.gt_of(g.obj_id).get(im) if scene is not None and info is not None else None
            e = self._error(g.obj_id, refined[k], gt, info)
            e0 = self._error(g.obj_id, start[k], gt, info)
            errors.append(e)
            start_errors.append(e0)
            if start[k] is not None and scene is not None:
                T = start[k]
                self.start_estimates.append(PoseEstimate(g.scene_id, im, g.obj_id, 1.0, T[:3, :3], T[:3, 3]))
            view = {"im": im, "st": status, "img": None, "e": e, "e0": e0}
            if scene is not None and self.models is not None and refined[k] is not None:
                self._object(g.obj_id)
                self.jobs.append((view, g, scene, k, im, {"start": start[k], "refined": refined[k],
                                                         "truth": None if gt is None else gt.model_to_camera}))
            views.append(view)
        known = [e for e in errors if e is not None]
        moved = None
        if info is not None and start[0] is not None and refined[0] is not None:
            moved = _distance(self._object(g.obj_id)[0], start[0], refined[0], info)
        total = None if r.get("time_s") is None else r["time_s"] + (r.get("init_time_s") or 0.0)
        return {"i": g.index, "scene": g.scene_id, "obj": g.obj_id, "ims": ims, "ref": r.get("ref_im_id"),
                "ok": r.get("ref_im_id") is not None, "loss": r.get("loss"), "t": total, "moved": moved,
                "err": max(known) if known else None, "right": sum(e < 10 for e in known), "gt": len(known),
                "e0": max([e for e in start_errors if e is not None], default=None),
                "status": sorted({v["st"] for v in views if v["st"]}), "views": views,
                "contest": _contest(r.get("contest")), "acc": r.get("acceptance"), "kept": bool(r.get("kept_start")),
                "start": r.get("start"), "consensus": r.get("consensus"),
                "hist": [float(f"{v:.4g}") for v in r.get("loss_history", []) if v is not None],
                "iters": r.get("iterations"), "solver": r.get("solver")}

    def _error(self, obj_id, T, gt, info):
        """ADD (ADD-S for a symmetric object) in % of the diameter, None without a pose or truth."""
        if T is None or gt is None or info is None:
            return None
        return _distance(self._object(obj_id)[0], T, gt.model_to_camera, info)

    def draw(self, workers: int | None = None) -> None:
        """The thumbnails of every card's views, on a few threads (OpenCV's decoding, filling and
        encoding run without the GIL); a view whose photograph cannot be read gets none."""
        from concurrent.futures import ThreadPoolExecutor

        workers = workers or min(4, os.cpu_count() or 1)
        with ThreadPoolExecutor(workers) as pool:
            for view, name in zip((j[0] for j in self.jobs), pool.map(lambda j: self._thumbnail(*j[1:]), self.jobs)):
                view["img"] = name
                self.thumbs += name is not None

    def _thumbnail(self, g, scene, k, im, poses) -> str | None:
        import cv2

        from mirefine.report.figures import view_thumbnail

        points, outline_model, _ = self._points[g.obj_id]
        try:
            rgb = scene.load_rgb(im)
        except InputError:
            return None
        K = scene.cameras[im].intrinsics.matrix
        thumb = view_thumbnail(rgb, outline_model.vertices, outline_model.faces, K, poses, self.size, points)
        name = f"g{g.index:05d}_{k}.jpg"
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(thumb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 82])
        (self.img_dir / name).write_bytes(buf.tobytes())
        return f"img/{name}"


def _poses(value) -> list | None:
    if value is None:
        return None
    return [None if T is None else np.asarray(T, np.float64) for T in value]


def _distance(points, A, B, info) -> float:
    from mirefine.eval.metrics import add, adi

    f = adi if info.is_symmetric else add
    return round(100.0 * f(A[:3, :3], A[:3, 3], B[:3, :3], B[:3, 3], points) / info.diameter, 2)


def _contest(c) -> dict | None:
    if not c:
        return None
    costs = [None if x is None or not np.isfinite(x) else round(float(x), 4) for x in c.get("costs", [])]
    return {"candidates": c.get("candidates", []), "costs": costs, "winner": c.get("winner"),
            "moved": c.get("moved"), "from_consensus": c.get("from_consensus")}


# -------------------------------------------------------------------------------- the metrics
def scene_metrics(run: RunRecord, models, scenes: dict, start_estimates: list) -> dict | None:
    """ADD(-S) success and the recalls per object and pooled, of the refined poses (the results
    CSV's rows) and of the starts, on the targets of the images the groups cover, as ``mirefine
    eval`` scores them (a target without an estimate fails); None where no scene has ground truth."""
    from mirefine.eval.scores import compute_errors, split_by_visibility, summarize

    rows = {"refined": [], "start": []}
    covered = {(g.scene_id, g.obj_id, im) for g in run.groups for im in g.im_ids}     # one pass over the groups
    for sid, scene in scenes.items():
        pairs = sorted((im, o) for s, o, im in covered if s == sid and scene.gt_of(o).get(im) is not None)
        kept, _ = split_by_visibility(scene, pairs)
        if not kept:
            continue
        rows["refined"] += compute_errors(models, scene, run.estimates, pairs=kept, every_adi=False)
        if start_estimates:
            rows["start"] += compute_errors(models, scene, start_estimates, pairs=kept, every_adi=False)
    if not rows["refined"]:
        return None
    out = {"start": None}
    for kind, r in rows.items():
        if not r:
            continue
        ev = summarize(r, models, has_vsd=all(s.has_depth() for s in scenes.values()))
        out[kind] = {"per_object": {str(k): v for k, v in ev.per_object.items()}, "mean": ev.mean,
                     "has_vsd": ev.has_vsd}
    return out


# ------------------------------------------------------------------------------------- the page
def render_page(data: dict) -> str:
    """The page's HTML from its data (:func:`page_data`), through the package's Jinja2 template."""
    from importlib.resources import files

    import jinja2

    from mirefine.report.figures import bar_chart

    env = jinja2.Environment(autoescape=jinja2.select_autoescape(default=True), undefined=jinja2.StrictUndefined)
    template = env.from_string(files("mirefine.report").joinpath("templates/report.html.j2").read_text("utf-8"))
    metrics = data["metrics"]
    bars = ""
    if metrics is not None:
        rows = {data["objects"].get(o, o): {k: metrics[k]["per_object"][o]["add_pct"]
                                            for k in ("start", "refined") if metrics.get(k)}
                for o in metrics["refined"]["per_object"]}
        bars = bar_chart(rows)
    payload = json.dumps(_finite(data), separators=(",", ":"), allow_nan=False, default=_json_default)
    payload = payload.replace("</", "<\\/").replace("<!--", "<\\!--")       # safe inside <script>
    return template.render(s=data["summary"], metrics=metrics, objects=data["objects"],
                           bars=jinja2.utils.markupsafe.Markup(bars), payload=jinja2.utils.markupsafe.Markup(payload),
                           legend=[("start", "#ff9600"), ("refined", "#285aff"), ("ground truth", "#00c800")])


def _finite(x):
    """``x`` with every non-finite float as None (JSON has no inf or NaN)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return x


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON: {type(x)}")
