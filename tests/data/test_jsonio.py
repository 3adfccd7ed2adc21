"""mirefine.data.jsonio: fields of parsed JSON records, with errors that name where they are."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.data.jsonio import field, numbers, read_json_object


def test_field_and_numbers_return_the_values():
    rec = {"cam_K": [1, 0, 2, 0, 3, 4, 0, 0, 1], "depth_scale": 0.1}
    assert field(rec, "depth_scale", "x") == 0.1
    np.testing.assert_array_equal(numbers(rec["cam_K"], 9, "x"), np.array([1, 0, 2, 0, 3, 4, 0, 0, 1], float))


@pytest.mark.parametrize("call, message", [
    (lambda: field({"a": 1}, "b", "scene_camera.json, image 3"), "scene_camera.json, image 3: missing field 'b'"),
    (lambda: field([1, 2], "b", "scene_gt.json, image 3"), "scene_gt.json, image 3: expected an object with field 'b', got list"),
    (lambda: numbers([1, 2], 3, "field 'cam_t_m2c'"), "field 'cam_t_m2c': expected 3 numbers, got 2"),
    (lambda: numbers("abc", 1, "field 'diameter'"), "field 'diameter': expected 1 number, got 'abc'"),
    (lambda: numbers([1, float("nan")], 2, "field 't'"), "field 't': holds non-finite numbers"),
])
def test_errors_name_where_the_value_is(call, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        call()


def test_the_top_level_must_be_an_object(tmp_path):
    path = tmp_path / "scene_gt.json"
    path.write_text("[1, 2]")
    with pytest.raises(InputError, match="scene_gt.json: expected a JSON object keyed by id, got a list"):
        read_json_object(path, "scene_gt.json")
