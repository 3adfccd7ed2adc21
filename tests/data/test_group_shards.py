"""mirefine.data.group_shards: the finished groups of a run, kept one file each, resumed only
under the same settings."""
import json

import numpy as np
import pytest

from mirefine.core.errors import InputError, OutputExists
from mirefine.data.group_shards import GroupShards, SettingsMismatch, estimate_of, estimate_row
from mirefine.data.results import PoseEstimate

SETTINGS = {"--views": 4, "--seed": 0, "--obj-id": 1, "--crop-variants": (1.0, 0.0, 0.0)}


def _estimate(im_id):
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return PoseEstimate(2, im_id, 1, 0.75, R, np.array([1.5, -2.0, 700.25]), 0.4)


def test_a_row_survives_json():
    e = _estimate(3)
    back = estimate_of(json.loads(json.dumps(estimate_row(e))))
    assert (back.scene_id, back.im_id, back.obj_id, back.score, back.time) == (2, 3, 1, 0.75, 0.4)
    np.testing.assert_array_equal(back.R, e.R)
    np.testing.assert_array_equal(back.t, e.t)


def test_finished_groups_come_back_under_the_same_settings(tmp_path):
    shards = GroupShards.beside(tmp_path / "res.csv")
    assert shards.folder == tmp_path / "res.parts" and not shards.exists()
    assert shards.open(SETTINGS) == {}
    shards.write(1, 2, 1, [5, 6], [_estimate(5), _estimate(6)], {"im_ids": [5, 6]})
    shards.write(0, 2, 1, [3, 4], [_estimate(3)], {"im_ids": [3, 4]})
    again = GroupShards.beside(tmp_path / "res.csv")
    done = again.open(dict(SETTINGS))                        # tuples compare as the JSON lists they became
    assert sorted(done) == [0, 1] and again.count() == 2
    assert done[1]["im_ids"] == [5, 6] and [r["im_id"] for r in done[1]["estimates"]] == [5, 6]
    again.remove()
    assert not (tmp_path / "res.parts").exists()


def test_other_settings_are_refused_naming_the_first_that_differs(tmp_path):
    shards = GroupShards.beside(tmp_path / "res.csv")
    shards.open(SETTINGS)
    with pytest.raises(SettingsMismatch, match=r"started with --views 4; the command now asks for 2") as info:
        shards.open({**SETTINGS, "--views": 2, "--seed": 5})
    assert isinstance(info.value, OutputExists) and info.value.key == "--views"
    assert "add --overwrite to start afresh instead" in info.value.for_command_line()
    with pytest.raises(SettingsMismatch, match="started without --backend; the command now asks for 'softras'"):
        shards.open({**SETTINGS, "--backend": "softras"})
    shards.write(0, 2, 1, [3], [_estimate(3)], {})
    assert shards.open({**SETTINGS, "--views": 2}, overwrite=True) == {}     # overwrite: afresh
    assert json.loads((shards.folder / "run.json").read_text())["settings"]["--views"] == 2


def test_a_foreign_file_in_the_folder_is_named(tmp_path):
    shards = GroupShards.beside(tmp_path / "res.csv")
    shards.open(SETTINGS)
    (shards.folder / "group_0000.json").write_text(json.dumps({"format": 99}))
    with pytest.raises(InputError, match=r"group_0000.json: not a finished-group file of this mirefine \(format 99\)"):
        shards.open(SETTINGS)
