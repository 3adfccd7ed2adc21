"""The real-frame results tables: the LM-O objects' names, the paper's reference figures, the
columns of a real-frame row, their means, and the combination of an autolabel experiment's two
folds."""
from __future__ import annotations

import numpy as np

from mirefine.core.errors import InputError

#: Linemod's objects (LM-O uses the same ids).
LINEMOD_NAMES = {1: "ape", 2: "benchvise", 3: "bowl", 4: "camera", 5: "can", 6: "cat", 7: "cup", 8: "driller",
                 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron", 14: "lamp", 15: "phone"}
#: LM-O's objects.
LMO_NAMES = {k: LINEMOD_NAMES[k] for k in (1, 5, 6, 8, 9, 10, 11, 12)}
#: Object names of the BOP datasets whose names are known, by dataset folder name.
DATASET_NAMES = {"lm": LINEMOD_NAMES, "lmo": LINEMOD_NAMES}


def object_names(models_dir) -> dict[int, str]:
    """``{obj_id: name}`` for a BOP models folder of a dataset whose names are known (its folder
    ``DATASET/models*``: lm, lmo); ``{}`` otherwise (BOP's files carry ids, not names)."""
    from pathlib import Path

    return dict(DATASET_NAMES.get(Path(models_dir).resolve().parent.name.lower(), {}))


def object_label(obj_id: int, names: dict) -> str:
    """``"1 ape"`` where the name is known, else ``"1"``."""
    return f"{obj_id} {names[obj_id]}" if obj_id in names else str(obj_id)

#: The paper's Occlusion table (LM-O, synthetic training, correctly detected objects): mean ADD
#: success of its pipeline without refinement ("PnP"), DR1, and random / closest / furthest groups.
PAPER_LMO = {"PnP": 27.0, "DR1": 28.9, "DR2": 60.41, "DR4": 74.82, "DR4_closest": 65.22, "DR4_furthest": 75.93}
#: The same table per object: (no refinement, DR4 random).
PAPER_LMO_OBJECTS = {1: (26.1, 79.81), 5: (37.8, 88.05), 6: (6.3, 41.82), 8: (43.7, 98.67), 9: (23.4, 87.01),
                     10: (22.7, 43.08), 11: (43.0, 75.57), 12: (12.9, 84.51)}
#: The paper's relative-pose noise table (Linemod, ADD success %) for the LM-O objects: per object,
#: per number of views, the translation noise (5, 10, 15% of the diameter) and rotation noise
#: (5, 7.5, 10 degrees) columns.
PAPER_NOISE = {
    1: {2: {"trans": (95, 79, 58), "rot": (93, 82, 68)}, 4: {"trans": (99, 89, 66), "rot": (98, 89, 73)}},
    5: {2: {"trans": (87, 75, 53), "rot": (86, 73, 63)}, 4: {"trans": (89, 81, 56), "rot": (90, 80, 62)}},
    6: {2: {"trans": (95, 81, 62), "rot": (95, 85, 72)}, 4: {"trans": (99, 89, 63), "rot": (99, 91, 76)}},
    8: {2: {"trans": (95, 83, 61), "rot": (94, 85, 67)}, 4: {"trans": (99, 91, 68), "rot": (99, 91, 75)}},
    9: {2: {"trans": (89, 74, 57), "rot": (91, 78, 60)}, 4: {"trans": (97, 86, 62), "rot": (96, 81, 63)}},
    10: {2: {"trans": (97, 96, 94), "rot": (97, 98, 96)}, 4: {"trans": (99, 98, 98), "rot": (98, 98, 98)}},
    11: {2: {"trans": (94, 93, 86), "rot": (94, 94, 91)}, 4: {"trans": (98, 96, 96), "rot": (97, 99, 97)}},
    12: {2: {"trans": (79, 65, 44), "rot": (73, 63, 51)}, 4: {"trans": (89, 76, 52), "rot": (85, 73, 62)}},
}
#: The noise levels of that table: translation (fraction of the diameter) and rotation (degrees).
NOISE_TRANS = (0.05, 0.10, 0.15)
NOISE_ROT = (5.0, 7.5, 10.0)

#: The columns of a real-frame row.
KEYS = ["recall", "mask_iou", "PnP", "DR1", "DR2", "DR4_start", "DR4", "DR4_closest", "DR4_furthest", "PnP_detected",
        "DR4_detected"]
#: The refinement runs (columns) of a row, each with a ``_detected`` twin.
RUNS = ("DR1", "DR2", "DR4_start", "DR4", "DR4_closest", "DR4_furthest")
DETECTED_ONLY = ("PnP_detected", "DR4_detected")
BY_INSTANCES = tuple(k for k in KEYS if k not in DETECTED_ONLY)


def mean_row(table: dict) -> dict:
    """The mean over the objects of each column that every row has."""
    return {k: float(np.mean([r[k] for r in table.values()])) for k in KEYS
            if table and all(k in r for r in table.values())}


def check_folds(first: dict, second: dict, names=("first", "second")) -> None:
    """Raise :class:`InputError` unless two autolabel results (``python -m benchmarks.autolabel_lmo``) are
    the two folds of one experiment: opposite halves labeled, complementary frames, the same
    checkpoint, seeds and columns."""
    for doc, name in zip((first, second), names):
        missing = [k for k in ("label_split", "labeled_frames", "evaluated_frames", "before", "after") if k not in doc]
        if missing:
            raise InputError(f"{name}: not an autolabel_lmo.py result with a --label-split (missing {missing})")
    if {first["label_split"], second["label_split"]} != {"A", "B"}:
        raise InputError(f"{names[0]} and {names[1]} label splits {first['label_split']} and {second['label_split']}; "
                         "the two folds label A and B")
    if sorted(first["labeled_frames"]) != sorted(second["evaluated_frames"]) or \
            sorted(first["evaluated_frames"]) != sorted(second["labeled_frames"]):
        raise InputError(f"{names[0]} and {names[1]}: the frames one labels must be the frames the other evaluates")
    for key in ("checkpoint", "seeds", "runs"):
        if first.get(key) != second.get(key):
            raise InputError(f"{names[0]} and {names[1]} differ in {key}: {first.get(key)!r} vs {second.get(key)!r}")


def combine_folds(first: dict, second: dict) -> dict:
    """Per-object rows over both halves (tables keyed by obj_id, JSON keys allowed): the rates over
    instances weighted by the halves' instances, the detected-only rates by their detected
    instances. A median (the NOCS error) does not combine and is left out."""
    out = {}
    for o in sorted(set(first) | set(second), key=int):
        rows = [t[o] for t in (first, second) if o in t]
        frames = sum(r["frames"] for r in rows)
        row = {"frames": frames}
        for k in BY_INSTANCES:
            if all(k in r for r in rows):
                row[k] = sum(r[k] * r["frames"] for r in rows) / frames
        detected = [r["recall"] * r["frames"] / 100 for r in rows]
        for k in DETECTED_ONLY:
            if all(k in r for r in rows):
                n = sum(detected)
                row[k] = sum(r[k] * d for r, d in zip(rows, detected)) / n if n else 0.0
        out[int(o)] = row
    return out
