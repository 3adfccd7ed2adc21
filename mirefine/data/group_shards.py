"""The finished groups of a refinement run, one file each, so that an interrupted run keeps its work
and the same command resumes it; the format the batch command reuses.

A run that writes ``RESULTS.csv`` keeps its work in the folder ``RESULTS.parts/`` beside it:

* ``run.json``: ``{"format": 1, "settings": {...}}``, the settings the run was started with (the
  models, scene, object, predictions, starting poses, grouping and refiner settings); a rerun
  resumes only when its own settings are the same, and the mismatch names the first that differs;
* ``group_NNNN.json``, one per finished group, written atomically when the group finishes:
  ``{"format": 1, "index": N, "scene_id", "obj_id", "im_ids": [...], "estimates": [...], "report":
  {...}}``, the group's estimates as BOP results rows (``scene_id, im_id, obj_id, score, R`` (9
  numbers, row-major) ``, t`` (3, mm) ``, time``) and its entry of ``results.json``.

When every group is done the results are merged in group order (the rows of an uninterrupted run,
in its order) and the folder is removed.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError, OutputExists
from mirefine.core.io import atomic_path, check_output_dir, read_json
from mirefine.data.results import PoseEstimate

FORMAT = 1


class SettingsMismatch(OutputExists):
    """A rerun's settings differ from those its run was started with: ``key``, ``started``, ``now``."""

    def __init__(self, path, key: str, started, now):
        self.path, self.key, self.started, self.now = path, key, started, now
        was = f"started with {key} {started!r}" if started is not None else f"started without {key}"
        asks = f"asks for {now!r}" if now is not None else f"does not give {key}"
        super().__init__(f"{path}: this run was {was}; the command now {asks}. Rerun with the same settings to "
                         "resume it", "to start afresh instead")


def estimate_row(e: PoseEstimate) -> dict:
    return {"scene_id": int(e.scene_id), "im_id": int(e.im_id), "obj_id": int(e.obj_id), "score": float(e.score),
            "R": [float(x) for x in np.asarray(e.R).reshape(-1)], "t": [float(x) for x in np.asarray(e.t).reshape(-1)],
            "time": float(e.time)}


def estimate_of(row: dict) -> PoseEstimate:
    return PoseEstimate(row["scene_id"], row["im_id"], row["obj_id"], row["score"], np.array(row["R"]).reshape(3, 3),
                        np.array(row["t"]), row["time"])


def check_same_settings(record, started: dict, settings: dict) -> None:
    """Raise :class:`SettingsMismatch` naming the first setting (in the run's own order) in which
    ``settings`` differ from those the run of ``record`` ``started`` with."""
    for key in [*started, *(k for k in settings if k not in started)]:
        if started.get(key) != settings.get(key):
            raise SettingsMismatch(record, key, started.get(key), settings.get(key))


def json_form(value):
    """``value`` as JSON holds it (tuples become lists), to compare settings."""
    return json.loads(json.dumps(value, default=str))


class GroupShards:
    """The ``.parts`` folder of one run (see the module docstring)."""

    def __init__(self, folder, inputs=()):
        self.folder = check_output_dir(folder, "the run's folder of finished groups", inputs)

    @staticmethod
    def beside(results_path) -> "GroupShards":
        """The folder of the run whose results go to ``results_path`` (``X.csv`` -> ``X.parts``)."""
        return GroupShards(Path(results_path).with_suffix(".parts"))

    def exists(self) -> bool:
        return (self.folder / "run.json").is_file()

    def open(self, settings: dict, overwrite: bool = False) -> dict:
        """Start or resume the run: ``{index: group record}`` of its finished groups (empty for a new
        run). An existing run with other settings raises :class:`SettingsMismatch`; ``overwrite``
        removes it first."""
        settings = json_form(settings)
        if overwrite and self.folder.exists():
            shutil.rmtree(self.folder)
        record = self.folder / "run.json"
        if record.is_file():
            check_same_settings(record, read_json(record, "run record").get("settings", {}), settings)
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            with atomic_path(record) as tmp:
                tmp.write_text(json.dumps({"format": FORMAT, "settings": settings}, indent=1) + "\n")
        done = {}
        for path in sorted(self.folder.glob("group_*.json")):
            doc = read_json(path, "finished group")
            if doc.get("format") != FORMAT or "index" not in doc:
                raise InputError(f"{path}: not a finished-group file of this mirefine (format {doc.get('format')!r})")
            done[int(doc["index"])] = doc
        return done

    def write(self, index: int, scene_id: int, obj_id: int, im_ids: list, estimates: list, report: dict) -> Path:
        """Keep one finished group (atomically)."""
        path = self.folder / f"group_{index:04d}.json"
        doc = {"format": FORMAT, "index": int(index), "scene_id": int(scene_id), "obj_id": int(obj_id),
               "im_ids": [int(i) for i in im_ids], "estimates": [estimate_row(e) for e in estimates], "report": report}
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(doc, indent=1) + "\n")
        return path

    def count(self) -> int:
        return len(list(self.folder.glob("group_*.json")))

    def remove(self) -> None:
        """The results are written: the finished groups are no longer needed."""
        if self.folder.exists():
            shutil.rmtree(self.folder)
