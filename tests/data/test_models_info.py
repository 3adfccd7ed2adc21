"""mirefine.data.models_info and ``mirefine models-info``: the diameter and box of BOP's
models_info.json recomputed from LM-O's meshes; refusals that say what was expected."""
import json
import os

import pytest

from mirefine.cli import main
from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels
from mirefine.data.models_info import model_info_of, write_models_info


def test_the_meshes_give_the_datasets_own_numbers(lmo_dir):
    published = json.loads((lmo_dir / "models" / "models_info.json").read_text())
    for obj_id in (1, 10):
        ours = model_info_of(lmo_dir / "models" / f"obj_{obj_id:06d}.ply")
        for key, value in ours.items():
            assert value == pytest.approx(published[str(obj_id)][key], abs=0.01), (obj_id, key)


def test_a_folder_of_meshes_becomes_a_models_folder(lmo_dir, tmp_path, capsys):
    folder = tmp_path / "models"
    folder.mkdir()
    os.symlink(lmo_dir / "models" / "obj_000001.ply", folder / "obj_000001.ply")
    assert main(["models-info", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "     1     102.10" in out and "no symmetries are written" in out
    models = BopModels(folder)                          # readable as BOP's own
    assert models.info[1].diameter == pytest.approx(102.099, abs=0.01)
    before = (folder / "models_info.json").read_text()
    assert main(["models-info", str(folder)]) == 2
    assert "already exists; add --overwrite to replace it" in capsys.readouterr().err
    assert (folder / "models_info.json").read_text() == before
    assert main(["models-info", str(folder), "--overwrite"]) == 0


def test_meshes_without_bop_names_are_named(tmp_path):
    (tmp_path / "ape.ply").write_text("ply\n")
    with pytest.raises(InputError, match=r"no mesh named obj_XXXXXX.ply .*found \['ape.ply'\]: rename them"):
        write_models_info(tmp_path)
    with pytest.raises(InputError, match="models folder not found"):
        write_models_info(tmp_path / "nowhere")
