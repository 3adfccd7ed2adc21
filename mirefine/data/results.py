"""BOP results CSV: ``scene_id,im_id,obj_id,score,R,t,time`` as bop_toolkit reads it.

``R`` is the model-to-camera rotation, 9 numbers row-major separated by spaces; ``t`` is 3
numbers in mm; ``time`` is the wall time in seconds spent on the whole image (the same for every
estimate of one image; -1 when unknown); ``score`` is a confidence.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import as_rotation, rotation_from_file
from mirefine.core.io import atomic_path, check_output_path

HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass(frozen=True)
class PoseEstimate:
    """One row: the pose of ``obj_id`` in image ``im_id``'s camera frame (mm)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0

    @property
    def model_to_camera(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T


def _check_times(rows: Iterable[PoseEstimate], where: str) -> None:
    seen: dict = {}
    for r in rows:
        key = (r.scene_id, r.im_id)
        if key in seen and not math.isclose(seen[key], r.time, rel_tol=1e-6, abs_tol=1e-9):
            raise InputError(f"{where}: image {key} has different times ({seen[key]} and {r.time}); BOP "
                             "expects one time per image")
        seen[key] = r.time


def write_results(path, estimates: Iterable[PoseEstimate], overwrite: bool = False) -> Path:
    """Write estimates atomically; refuses an existing file unless ``overwrite``."""
    estimates = list(estimates)
    path = check_output_path(path, overwrite, what="results file")
    for i, e in enumerate(estimates):
        as_rotation(e.R, f"estimate {i} (im_id {e.im_id}, obj_id {e.obj_id}) R", atol=1e-4)
        if not np.all(np.isfinite(e.t)) or not math.isfinite(e.score):
            raise InputError(f"estimate {i} (im_id {e.im_id}, obj_id {e.obj_id}) has non-finite t or score")
    _check_times(estimates, str(path))
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(HEADER)
            for e in estimates:
                w.writerow([e.scene_id, e.im_id, e.obj_id, f"{e.score:.6f}",
                            " ".join(f"{v:.8f}" for v in np.asarray(e.R).reshape(-1)),
                            " ".join(f"{v:.6f}" for v in np.asarray(e.t).reshape(-1)), f"{e.time:.6f}"])
    return path


def read_results(path) -> list[PoseEstimate]:
    """Read a results CSV; errors name the file, the line and the column."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"results file not found: {path}")
    try:
        out = _read_rows(path)
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a text CSV file (byte {exc.start} is not UTF-8)") from None
    _check_times(out, str(path))
    return out


def _read_rows(path: Path) -> list[PoseEstimate]:
    out = []
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise InputError(f"{path}: empty file; expected the header {','.join(HEADER)}") from None
        if [h.strip() for h in header] != HEADER:
            raise InputError(f"{path}, line 1: header is {','.join(header)!r}; expected {','.join(HEADER)!r}")
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            where = f"{path}, line {lineno}"
            if len(row) != len(HEADER):
                raise InputError(f"{where}: {len(row)} columns, expected {len(HEADER)} ({','.join(HEADER)})")
            try:
                scene_id, im_id, obj_id = (int(row[i]) for i in range(3))
            except ValueError:
                raise InputError(f"{where}: scene_id, im_id and obj_id must be integers, got {row[:3]}") from None
            try:
                score, time = float(row[3]), float(row[6])
                R = np.array([float(x) for x in row[4].split()])
                t = np.array([float(x) for x in row[5].split()])
            except ValueError:
                raise InputError(f"{where}: score, R, t and time must be numbers") from None
            if R.size != 9:
                raise InputError(f"{where}, column R: expected 9 numbers (row-major), got {R.size}")
            if t.size != 3:
                raise InputError(f"{where}, column t: expected 3 numbers (mm), got {t.size}")
            if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and math.isfinite(score) and math.isfinite(time)):
                raise InputError(f"{where}: non-finite value (score, R, t and time must be finite numbers)")
            try:
                R = rotation_from_file(R, "R")
            except InputError as exc:
                raise InputError(f"{where}, column R: {exc}") from None
            out.append(PoseEstimate(scene_id, im_id, obj_id, score, R, t, time))
    return out
