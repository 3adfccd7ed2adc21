"""mirefine.pipelines.real_frames: the prediction cache is keyed on the checkpoint, the predict
settings and the library versions; any other cache is refused."""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from mirefine.core.environment import library_versions
from mirefine.core.errors import InputError
from mirefine.pipelines.real_frames import evaluate_real_frames as evaluate

REPO = Path(__file__).resolve().parents[2]
CHECKPOINT = REPO / "checkpoints" / "lmo.pt"
NO_FRAMES = SimpleNamespace(im_ids=[])            # no object is evaluated: only the cache's stamp is checked


def run(tmp_path, cache):
    return evaluate(None, NO_FRAMES, CHECKPOINT, [], im_ids=[], gt_dir=tmp_path, pred_cache=cache)


def test_a_new_cache_records_the_library_versions_and_is_reused(tmp_path):
    cache = tmp_path / "cache"
    assert run(tmp_path, cache) == {}
    stamp = json.loads((cache / "cache.json").read_text())
    assert stamp["versions"] == library_versions() and set(stamp["versions"]) >= {"opencv", "torch", "numpy"}
    assert run(tmp_path, cache) == {}             # the same settings and versions: accepted


@pytest.mark.parametrize("edit", ["drop", "opencv"])
def test_a_cache_made_with_other_library_versions_is_refused(tmp_path, edit):
    cache = tmp_path / "cache"
    run(tmp_path, cache)
    stamp_path = cache / "cache.json"
    stamp = json.loads(stamp_path.read_text())
    if edit == "drop":                            # a cache from before the versions were recorded
        del stamp["versions"]
    else:
        stamp["versions"]["opencv"] = "4.14.0"
    stamp_path.write_text(json.dumps(stamp))
    with pytest.raises(InputError, match=r"cache\.json: the cached predictions were made with other settings or "
                                         r"library versions; use another --pred-cache folder"):
        run(tmp_path, cache)
    assert json.loads(stamp_path.read_text()) == stamp          # the refused stamp is left as it was


def test_an_ensembles_cache_names_every_checkpoint_and_refuses_one_network(tmp_path):
    cache = tmp_path / "cache"
    pair = [CHECKPOINT, CHECKPOINT]
    assert evaluate(None, NO_FRAMES, pair, [], im_ids=[], gt_dir=tmp_path, pred_cache=cache) == {}
    stamp = json.loads((cache / "cache.json").read_text())
    assert stamp["checkpoint"] == [str(CHECKPOINT)] * 2
    assert stamp["checkpoint_bytes"] == [CHECKPOINT.stat().st_size] * 2
    with pytest.raises(InputError, match=r"cache\.json: the cached predictions were made with other settings"):
        run(tmp_path, cache)                      # one network's run does not take the ensemble's predictions


def test_a_relative_and_an_absolute_path_to_one_checkpoint_key_the_same_cache(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    run(tmp_path, cache)                          # made with the absolute path
    monkeypatch.chdir(REPO)
    relative = CHECKPOINT.relative_to(REPO)
    assert evaluate(None, NO_FRAMES, relative, [], im_ids=[], gt_dir=tmp_path, pred_cache=cache) == {}
    assert json.loads((cache / "cache.json").read_text())["checkpoint"] == str(CHECKPOINT.resolve())
