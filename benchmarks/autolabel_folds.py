"""Two-fold autolabeling over every real LM-O frame: the two runs of ``autolabel_lmo.py``, one with
``--label-split A`` and one with ``--label-split B``, combined into figures over all the frames:

    python benchmarks/autolabel_folds.py RESULT_A.json RESULT_B.json [--out OUT.json]

Each frame is evaluated once, by the network fine-tuned on the autolabels of the *other* half
(so no network is scored on a frame whose label it trained on), and the synthetic-only network's
figures on the same groups are combined the same way. A rate over instances (recall, PnP, DR-n)
is the two halves' rates weighted by their ground-truth instances; a detected-only rate is
weighted by the detected instances; the mask IoU by the instances. The groups never mix the two
halves (each half is grouped on its own), so DR4 here is not the same set of groups as
``real_lmo.py``'s over the 50 frames.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from benchmarks.common import NAMES, write_json  # noqa: E402
from benchmarks.real_lmo import KEYS, mean_row  # noqa: E402
from mirefine.core.errors import InputError  # noqa: E402

DETECTED_ONLY = ("PnP_detected", "DR4_detected")
BY_INSTANCES = tuple(k for k in KEYS if k not in DETECTED_ONLY)


def check_folds(first: dict, second: dict, names=("first", "second")) -> None:
    """Raise :class:`InputError` unless the two ``autolabel_lmo.py`` results are the two folds of one
    experiment: opposite halves labeled, complementary frames, the same checkpoint, seeds and columns."""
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


def combine_tables(first: dict, second: dict) -> dict:
    """Per-object rows over both halves (tables keyed by obj_id, as ``real_lmo.evaluate`` returns,
    JSON keys allowed): instance-weighted rates; detected-only rates weighted by detected instances."""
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, nargs=2, help="the two autolabel_lmo.py JSONs (--label-split A and B)")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "autolabel_folds.json")
    args = ap.parse_args()
    docs = []
    for p in args.results:
        try:
            docs.append(json.loads(p.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            ap.error(f"{p}: cannot read it as JSON ({exc})")
    check_folds(*docs, names=[str(p) for p in args.results])
    before = combine_tables(docs[0]["before"], docs[1]["before"])
    after = combine_tables(docs[0]["after"], docs[1]["after"])
    cols = [k for k in ("recall", "mask_iou", "PnP", "DR4", "DR4_detected") if k in mean_row(before)]
    print(f"\nevery frame, each half evaluated by the network fine-tuned on the other half's autolabels "
          f"(seeds {docs[0]['seeds']}): synthetic-only -> fine-tuned")
    print(f"{'object':<14}" + "".join(f"{c:>22}" for c in cols))
    for o in before:
        print(f"{NAMES.get(o, o):<14}" + "".join(f"{before[o][c]:>12.2f} -> {after[o][c]:>6.2f}" for c in cols))
    mb, ma = mean_row(before), mean_row(after)
    print(f"{'mean':<14}" + "".join(f"{mb[c]:>12.2f} -> {ma[c]:>6.2f}" for c in cols))
    out = {"benchmark": "autolabel_folds", "results": [str(p) for p in args.results],
           "checkpoint": docs[0]["checkpoint"], "seeds": docs[0]["seeds"], "runs": docs[0]["runs"],
           "before": before, "after": after, "mean_before": mb, "mean_after": ma,
           "label_quality": {d["label_split"]: d.get("label_quality") for d in docs},
           "seconds": sum(d.get("seconds", 0.0) for d in docs)}
    print(f"wrote {write_json(args.out, out)}")


if __name__ == "__main__":
    main()
