"""Regenerate scenes/default_object/ from the shared LM-O data (run from the repository root).

    python scripts/make_default_object.py [--lmo ../shared/data/lmo] [--obj-id 1] [--faces 1000]
"""
import argparse
import json
from pathlib import Path

import trimesh

from mirefine.models import load_model
from mirefine.models.object_model import DEFAULT_OBJECT_DIR

NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--lmo", default="../shared/data/lmo")
    ap.add_argument("--obj-id", type=int, default=1)
    ap.add_argument("--faces", type=int, default=1000)
    args = ap.parse_args()
    lmo = Path(args.lmo)
    info = json.loads((lmo / "models" / "models_info.json").read_text())[str(args.obj_id)]
    bbox_min = [info["min_x"], info["min_y"], info["min_z"]]
    bbox_size = [info["size_x"], info["size_y"], info["size_z"]]
    src = lmo / "models" / f"obj_{args.obj_id:06d}.ply"
    full = load_model(src, "mm", bbox_min, bbox_size, info["diameter"])
    small = full.decimated(args.faces)
    out = DEFAULT_OBJECT_DIR
    out.mkdir(parents=True, exist_ok=True)
    mesh_name = f"obj_{args.obj_id:06d}_{len(small.faces)}f.ply"
    colors = None if small.colors is None else (small.colors * 255).round().astype("uint8")   # the scan's colours
    trimesh.Trimesh(small.vertices, small.faces, vertex_colors=colors, process=False).export(out / mesh_name)
    manifest = {
        "name": f"{NAMES.get(args.obj_id, 'obj')} (LM-O obj {args.obj_id}, {len(small.faces)} faces)",
        "dataset": "LM-O (BOP format), see ../shared/data/lmo/README.md for its licence",
        "obj_id": args.obj_id,
        "mesh": mesh_name,
        "units": "mm",
        "bbox_min": bbox_min,
        "bbox_size": bbox_size,
        "diameter": info["diameter"],
        "full_model": {"vertices": len(full.vertices), "faces": len(full.faces)},
        "note": "bbox and diameter are the full model's (models_info.json), so NOCS match the full model",
        "regenerate": "python scripts/make_default_object.py",
    }
    (out / "model.json").write_text(json.dumps(manifest, indent=2) + "\n")
    print(f"wrote {out / mesh_name} ({len(small.faces)} faces) and {out / 'model.json'}")


if __name__ == "__main__":
    main()
