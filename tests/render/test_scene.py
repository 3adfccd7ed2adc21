"""mirefine.render.scene: the scene template keeps the settings the conventions depend on."""
import pytest

from mirefine.core.errors import InputError


def test_scene_template_keeps_the_conventions(tmp_path):
    import json

    from mirefine.render.scene import TEMPLATE_PATH, load_template

    assert load_template()["sensor"]["type"] == "batch"
    bad = json.loads(TEMPLATE_PATH.read_text())
    bad["sensor"]["film"]["rfilter"]["type"] = "gaussian"
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(InputError, match=r"scene.json: sensor.film.rfilter.type must be 'box'"):
        load_template(path)
