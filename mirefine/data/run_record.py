"""One reader for what a refinement run wrote (:func:`read_run`): a ``refine`` or ``pipeline``
output (``RUN.csv`` with ``RUN.json`` beside it: top-level settings and ``groups``) or a ``batch``
output folder (``results.csv`` and ``results.json``: ``settings``, ``summary``, ``groups``,
``failed``, ``skipped``), as one :class:`RunRecord` whatever the layout.

Paths in the run's JSON are absolute in runs of today's mirefine (``"paths": "absolute"``); an
older run's relative ones are tried against the working folder, then against the results file's
folder. Fields an older run lacks (the groups' start poses, their loss per iteration) are listed in
:attr:`RunRecord.missing`, so that whoever shows the run can say what it cannot show."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from mirefine.core.errors import InputError
from mirefine.data.results import read_results


@dataclass
class GroupRecord:
    """One group of the run: where it is (``scene_id``, ``obj_id``, the scene folder when known)
    and its results.json entry (:class:`mirefine.pipelines.group_report.GroupReport`'s fields)."""

    index: int
    scene_id: int | None
    obj_id: int
    report: dict
    scene_path: Path | None = None

    @property
    def im_ids(self) -> list:
        return list(self.report["im_ids"])


@dataclass
class RunRecord:
    """What a run wrote, read back (:func:`read_run`).

    Attributes:
        kind: ``refine`` (also ``pipeline``) or ``batch``.
        results_csv, results_json: the run's two files.
        models: the models folder the run used (None when it is not recorded or not found).
        settings: ``loss``, ``solver``, ``views``, ``strategy``, ``init``, ``seed`` (None where not recorded).
        groups: every refined group (:class:`GroupRecord`), in the run's order.
        counts: ``groups`` (planned), ``refined``, ``resumed``, ``failed``, ``skipped`` (pairs of scene
            and object that had nothing to refine), ``no_start`` (groups that got no pose).
        failed, skipped: the batch's records of them (empty for a refine run).
        estimates: the results CSV's rows.
        missing: one line per thing the run did not record (an older run).
    """

    kind: str
    results_csv: Path
    results_json: Path
    models: Path | None
    settings: dict
    groups: list
    counts: dict
    estimates: list
    failed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    missing: list = field(default_factory=list)

    @property
    def scene_paths(self) -> dict:
        """``{scene_id: scene folder}`` of the groups whose scene was found."""
        return {g.scene_id: g.scene_path for g in self.groups if g.scene_path is not None}

    def estimates_of(self, scene_id, obj_id) -> dict:
        """``{im_id: PoseEstimate}`` of the run's rows of one scene and object."""
        return {e.im_id: e for e in self.estimates if e.scene_id == scene_id and e.obj_id == obj_id}


def run_files(path) -> tuple[str, Path, Path]:
    """``(kind, results_csv, results_json)`` of the run at ``path``: a refine/pipeline results CSV
    (its JSON beside it) or a batch output folder."""
    path = Path(path)
    if path.is_dir():
        csv, js = path / "results.csv", path / "results.json"
        if not js.is_file():
            raise InputError(f"{path}: not a batch output folder (no results.json in it); give a batch folder or a "
                             "refine/pipeline results CSV")
        return "batch", csv, js
    if path.suffix != ".csv":
        raise InputError(f"{path}: expected a refine/pipeline results CSV (RUN.csv, with RUN.json beside it) or a "
                         "batch output folder")
    if not path.is_file():
        raise InputError(f"results file not found: {path}")
    js = path.with_suffix(".json")
    if not js.is_file():
        raise InputError(f"{path}: its report {js.name} is not beside it (refine and pipeline write RUN.json next to "
                         "RUN.csv)")
    return "refine", path, js


def read_run(path) -> RunRecord:
    """The run at ``path`` (see the module docstring); errors name the file and what was expected."""
    kind, csv, js = run_files(path)
    try:
        doc = json.loads(js.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{js}: not a JSON report ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("groups"), list):
        raise InputError(f"{js}: not a mirefine run report (expected an object with a 'groups' list)")
    estimates = read_results(csv) if csv.is_file() else []
    missing = [] if csv.is_file() else [f"the results CSV {csv} is not there: no refined poses to show"]
    record = _read_batch(doc, js) if kind == "batch" else _read_refine(doc, js)
    record.update(results_csv=csv, results_json=js, estimates=estimates)
    run = RunRecord(kind=kind, **record)
    run.missing = missing + run.missing + _missing_fields(run.groups)
    return run


def _resolve(value, base: Path) -> Path | None:
    """A recorded path: as it is when it exists (absolute, or relative to the working folder), else
    relative to ``base`` (the results file's folder); None when neither exists."""
    if value is None:
        return None
    p = Path(value)
    for c in (p, base / p):
        if c.exists():
            return c.resolve()
    return None


def _scene_id_of(path: Path | None) -> int | None:
    if path is None:
        return None
    from mirefine.data.bop import BopScene

    try:
        return BopScene(path).scene_id
    except InputError:
        return None


def _read_refine(doc: dict, js: Path) -> dict:
    base = js.parent
    scene_path = _resolve(doc.get("scene"), base)
    scene_id = doc.get("scene_id", _scene_id_of(scene_path))
    missing = [] if scene_path is not None else [f"the scene folder {doc.get('scene')!r} was not found: no photographs"]
    obj_id = int(doc["obj_id"]) if "obj_id" in doc else None
    if obj_id is None:
        raise InputError(f"{js}: no 'obj_id' (a refine or pipeline report names its object)")
    groups = [GroupRecord(k, scene_id, obj_id, g, scene_path) for k, g in enumerate(doc["groups"])]
    config = doc.get("config", {})
    settings = {"loss": doc.get("loss", config.get("loss")), "solver": config.get("solver"), "views": doc.get("views"),
                "strategy": doc.get("strategy"), "init": doc.get("init"), "seed": doc.get("seed"),
                "command": doc.get("command", "refine")}
    no_pose = sum(g.get("ref_im_id") is None for g in doc["groups"])
    counts = {"groups": len(groups), "refined": len(groups) - doc.get("resumed", 0), "resumed": doc.get("resumed", 0),
              "failed": 0, "skipped": 0, "no_start": no_pose}
    if "resumed" not in doc:
        missing.append("how many groups a resumed run kept (every group is counted as refined)")
    return {"models": _resolve(doc.get("models"), base), "settings": settings, "groups": groups, "counts": counts,
            "missing": missing}


def _read_batch(doc: dict, js: Path) -> dict:
    base = js.parent
    s = doc.get("settings", {})
    scenes = {int(k): _resolve(v, base) for k, v in doc.get("scenes", {}).items()}
    missing = []
    if not scenes:                                 # an older batch: the scene ids from the folders themselves
        for p in s.get("--scenes", []):
            path = _resolve(p, base)
            sid = _scene_id_of(path)
            if sid is not None:
                scenes[sid] = path
    groups = []
    for g in doc["groups"]:
        report = {k: v for k, v in g.items() if k not in ("index", "scene_id", "obj_id", "group", "worker")}
        groups.append(GroupRecord(int(g["index"]), int(g["scene_id"]), int(g["obj_id"]), report,
                                  scenes.get(int(g["scene_id"]))))
    lost = sorted({g.scene_id for g in groups if g.scene_path is None})
    if lost:
        missing.append(f"the folders of scene(s) {lost} were not found: no photographs for their groups")
    config = doc.get("config", {})
    summary = doc.get("summary", {})
    settings = {"loss": config.get("loss", s.get("--loss")), "solver": config.get("solver", s.get("--solver")),
                "views": s.get("--views"), "strategy": s.get("--strategy"), "init": s.get("--init"),
                "seed": s.get("--seed"), "command": "batch"}
    counts = {"groups": summary.get("groups", len(groups)), "refined": summary.get("refined", len(groups)),
              "resumed": summary.get("resumed", 0), "failed": summary.get("failed", len(doc.get("failed", []))),
              "skipped": summary.get("skipped_pairs", len(doc.get("skipped", []))),
              "no_start": sum(g.report.get("ref_im_id") is None for g in groups)}
    return {"models": _resolve(s.get("--models"), base), "settings": settings, "groups": groups, "counts": counts,
            "failed": list(doc.get("failed", [])), "skipped": list(doc.get("skipped", [])), "missing": missing}


def _missing_fields(groups: list) -> list:
    out = []
    if groups and not any("start_poses" in g.report for g in groups):
        out.append("the groups' start poses (an older run): no start outlines, no 'moved' sort")
    if groups and not any("loss_history" in g.report for g in groups):
        out.append("the loss per iteration (an older run): no loss plots")
    if groups and not any("poses" in g.report for g in groups):
        out.append("the groups' poses in results.json (an older run): the refined outlines come from the results CSV")
    return out
