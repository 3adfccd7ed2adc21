"""``models_info.json`` for a folder of meshes, so that one's own object becomes a BOP models folder.

BOP's ``models_info.json`` holds per object its diameter and axis-aligned box (``min_x``,
``size_x``, ...; the NOCS box) and, for symmetric objects, ``symmetries_discrete`` /
``symmetries_continuous``. The box and the diameter follow from the mesh; symmetries do not (an
object looks the same under them only up to its texture and the user's judgement), so none are
written: add them by hand for a symmetric object (the refiner and the ADD-S metric use them).
"""
from __future__ import annotations

import json
import re
from pathlib import Path

from mirefine.core.errors import InputError
from mirefine.core.io import atomic_path, check_output_path
from mirefine.models.object_model import load_model

#: BOP's mesh file names: ``obj_000001.ply``.
MESH_NAME = re.compile(r"^obj_(\d{6})\.ply$")


def model_info_of(mesh_path) -> dict:
    """One object's entry of models_info.json from its mesh (coordinates as in the file, BOP: mm)."""
    model = load_model(mesh_path, units="mm")
    lo, size = model.bbox_min, model.bbox_size
    return {"diameter": float(model.diameter),
            **{f"min_{a}": float(v) for a, v in zip("xyz", lo)}, **{f"size_{a}": float(v) for a, v in zip("xyz", size)}}


def write_models_info(models_dir, overwrite: bool = False) -> tuple[Path, dict]:
    """Write ``MODELS_DIR/models_info.json`` for every ``obj_XXXXXX.ply`` in the folder (atomically;
    an existing file is replaced only with ``overwrite``). Returns its path and its content."""
    models_dir = Path(models_dir)
    if not models_dir.is_dir():
        raise InputError(f"models folder not found: {models_dir}")
    meshes = sorted(p for p in models_dir.iterdir() if MESH_NAME.match(p.name))
    if not meshes:
        others = sorted(p.name for p in models_dir.iterdir() if p.suffix.lower() in {".ply", ".obj", ".stl", ".off"})
        hint = f" (found {others[:5]}: rename them obj_000001.ply, ...; BOP wants PLY)" if others else ""
        raise InputError(f"{models_dir}: no mesh named obj_XXXXXX.ply (six digits, the object's id){hint}")
    out = check_output_path(models_dir / "models_info.json", overwrite, inputs=meshes, what="models_info.json")
    info = {str(int(MESH_NAME.match(p.name).group(1))): model_info_of(p) for p in meshes}
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(info, indent=2) + "\n")
    return out, info
