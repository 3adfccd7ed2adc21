"""Two-fold autolabeling over every real LM-O frame: the two runs of ``autolabel_lmo.py``, one with
``--label-split A`` and one with ``--label-split B``, combined into figures over all the frames:

    python -m benchmarks.autolabel_folds RESULT_A.json RESULT_B.json [--out OUT.json]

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
from pathlib import Path

from benchmarks.common import NAMES, RESULTS, write_json
from mirefine.eval.tables import check_folds, combine_folds, mean_row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, nargs=2, help="the two autolabel_lmo.py JSONs (--label-split A and B)")
    ap.add_argument("--out", type=Path, default=RESULTS / "autolabel_folds.json")
    args = ap.parse_args()
    docs = []
    for p in args.results:
        try:
            docs.append(json.loads(p.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            ap.error(f"{p}: cannot read it as JSON ({exc})")
    check_folds(*docs, names=[str(p) for p in args.results])
    before = combine_folds(docs[0]["before"], docs[1]["before"])
    after = combine_folds(docs[0]["after"], docs[1]["after"])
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
