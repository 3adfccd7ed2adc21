"""mirefine.report (``mirefine report``, ``--report``) and the run reader it stands on
(mirefine.data.run_record): what a run records for its page, one reader for refine and batch
outputs, older runs, the report folder's rules, and the page itself in a real headless browser
(no console error, nothing fetched from outside the file system, the summary equal to the run's
numbers and to ``mirefine eval``'s, filtering by object, a screenshot that is not blank)."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.core.errors import InputError
from mirefine.data.results import read_results
from mirefine.data.run_record import read_run
from mirefine.report.page import MARKER, default_report_dir, write_report
from tests.report.browser import chromium, not_blank, open_page

pytestmark = pytest.mark.slow

SETTINGS = ["--views", "2", "--iters", "4", "--quiet"]


@pytest.fixture(scope="module")
def rgb_runs(tmp_path_factory, default_model):
    """Two generated 4-view RGB scenes (1 and 2) of obj 1 with predictions; a ``refine --report``
    of scene 1 and a ``batch --report`` of both: ``(models, [scenes], refine csv, batch folder)``."""
    import cv2

    from mirefine.core.io import nocs_to_rgb8
    from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
    from mirefine.synth.tiny_bop import write_bop_dataset

    root = tmp_path_factory.mktemp("report")
    scenes = []
    for scene_id, seed in ((1, 31), (2, 32)):
        sc = make_scenario(default_model, CameraRig(views=4), Corruption(), seed=seed)
        models, scene = write_bop_dataset(root / "ds", default_model, sc, obj_id=1, scene_id=scene_id)
        (scene / "rgb").mkdir()
        for i in range(4):
            cv2.imwrite(str(scene / "rgb" / f"{i:06d}.png"), nocs_to_rgb8(sc.gt_nocs[i], sc.gt_mask[i])[..., ::-1])
        scenes.append(scene)
    csv = root / "run" / "obj1.csv"
    assert main(["refine", "--models", str(models), "--scene", str(scenes[0]), "--obj-id", "1", *SETTINGS,
                 "-o", str(csv), "--report"]) == 0
    batch = root / "batch"
    assert main(["batch", "--models", str(models), "--scenes", *map(str, scenes), "--obj-id", "1", *SETTINGS,
                 "-o", str(batch), "--report"]) == 0
    return models, scenes, csv, batch


@pytest.fixture(scope="module")
def lmo_batch(lmo_dir, tmp_path_factory):
    """A batch of two LM-O objects (ape, can) on 12 shared frames from GDRNPP's poses, ``--loss
    consensus`` (no renders): ``(batch folder, peers csv)``."""
    peers = lmo_dir.parent / "peer_estimates" / "gdrnpp.csv"
    if not peers.is_file():
        pytest.skip(f"the shared peer estimates are not at {peers}")
    out = tmp_path_factory.mktemp("lmo_report") / "batch"
    ims = ["3", "8", "17", "27", "36", "38", "39", "41", "47", "58", "61", "62"]
    assert main(["batch", "--models", str(lmo_dir / "models"), "--scenes", str(lmo_dir / "test" / "000002"),
                 "--obj-id", "1", "5", "--loss", "consensus", "--init", str(peers), "--relative-poses", "gt",
                 "--views", "4", "--im-ids", *ims, "-o", str(out), "--quiet"]) == 0
    return out, peers


def test_a_run_records_the_starts_the_poses_and_the_loss_per_iteration(rgb_runs):
    models, scenes, csv, _ = rgb_runs
    doc = json.loads(csv.with_suffix(".json").read_text())
    assert doc["paths"] == "absolute" and Path(doc["scene"]).is_absolute() and Path(doc["models"]).is_absolute()
    assert doc["resumed"] == 0 and doc["scene_id"] == 1
    rows = {e.im_id: e for e in read_results(csv)}
    for g in doc["groups"]:
        assert len(g["start_poses"]) == len(g["poses"]) == len(g["im_ids"]) == 2
        assert len(g["loss_history"]) == g["iterations"] > 0
        for im, T in zip(g["im_ids"], g["poses"]):
            np.testing.assert_allclose(np.asarray(T)[:3, :3], rows[im].R, atol=1e-6)
            np.testing.assert_allclose(np.asarray(T)[:3, 3], rows[im].t, atol=1e-4)
        assert not np.allclose(g["start_poses"], g["poses"])           # the descent moved it


def test_one_reader_reads_a_refine_run_and_a_batch_alike(rgb_runs):
    _, scenes, csv, batch = rgb_runs
    run = read_run(csv)
    assert run.kind == "refine" and run.missing == [] and len(run.groups) == 2
    assert run.counts == {"groups": 2, "refined": 2, "resumed": 0, "failed": 0, "skipped": 0, "no_start": 0}
    assert run.settings["loss"] == "nocs" and run.settings["views"] == 2 and run.scene_paths == {1: scenes[0].resolve()}
    b = read_run(batch)
    summary = json.loads((batch / "results.json").read_text())["summary"]
    assert b.kind == "batch" and b.missing == [] and b.settings["views"] == 2
    assert (b.counts["groups"], b.counts["refined"], b.counts["failed"]) == (summary["groups"], summary["refined"], 0)
    assert {g.scene_id for g in b.groups} == {1, 2} and b.scene_paths == {1: scenes[0].resolve(), 2: scenes[1].resolve()}
    assert len(b.estimates) == summary["estimates"] == 8


def test_the_reader_names_the_file_and_what_it_expected(rgb_runs, tmp_path):
    _, _, csv, _ = rgb_runs
    with pytest.raises(InputError, match="expected a refine/pipeline results CSV"):
        read_run(csv.with_suffix(".json"))
    lone = tmp_path / "lone.csv"
    shutil.copy(csv, lone)
    with pytest.raises(InputError, match="lone.json is not beside it"):
        read_run(lone)
    lone.with_suffix(".json").write_text("{not json")
    with pytest.raises(InputError, match="lone.json: not a JSON report"):
        read_run(lone)
    lone.with_suffix(".json").write_text('{"groups": 3}')
    with pytest.raises(InputError, match="expected an object with a 'groups' list"):
        read_run(lone)
    with pytest.raises(InputError, match="no results.json in it"):
        read_run(tmp_path)


def test_an_older_run_still_gets_a_page_that_says_what_it_lacks(rgb_runs, tmp_path, monkeypatch):
    """Without start poses, loss histories, poses in results.json, the resumed count and absolute
    paths: the refined outlines come from the CSV and each lack is one line on the page."""
    models, scenes, csv, _ = rgb_runs
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(csv, old / "obj1.csv")
    doc = json.loads(csv.with_suffix(".json").read_text())
    for key in ("paths", "resumed", "scene_id", "command"):
        doc.pop(key)
    for g in doc["groups"]:
        for key in ("start_poses", "poses", "loss_history"):
            g.pop(key)
    shutil.copytree(models, old / "models")
    shutil.copytree(scenes[0], old / "000001")
    doc["models"], doc["scene"] = "models", "000001"                      # relative to the results file
    (old / "obj1.json").write_text(json.dumps(doc))
    monkeypatch.chdir(tmp_path)                                            # not where the paths resolve from
    page = write_report(old / "obj1.csv", log=lambda m: None)
    html = page.read_text()
    assert page == old / "obj1_report" / "index.html"
    for lack in ("start poses", "loss per iteration", "resumed run kept"):
        assert lack in html
    data = json.loads(html.split('id="run-data">')[1].split("</script>")[0])
    assert data["summary"]["views_with_photo"] == 4 and all(v["img"] for g in data["groups"] for v in g["views"])


def test_the_report_folder_is_new_empty_or_an_earlier_report(rgb_runs, tmp_path):
    _, scenes, csv, _ = rgb_runs
    page = default_report_dir(csv) / "index.html"
    assert page.is_file() and (page.parent / MARKER).is_file()            # --report wrote it
    before = page.stat().st_mtime_ns
    assert write_report(csv, log=lambda m: None) == page and page.stat().st_mtime_ns > before   # replaced whole
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    with pytest.raises(InputError, match="is not a mirefine report"):
        write_report(csv, other, log=lambda m: None)
    assert (other / "mine.txt").read_text() == "keep"
    with pytest.raises(InputError, match="input folder"):
        write_report(csv, scenes[0] / "report", log=lambda m: None)
    assert not list(csv.parent.glob(".*tmp*"))                            # no half-written folder left


def test_report_is_not_a_setting_that_resume_compares(rgb_runs):
    from mirefine.cli import build_parser
    from mirefine.cli.batch import _settings as batch_settings
    from mirefine.cli.refine import _settings as refine_settings

    models, scenes, csv, batch = rgb_runs
    args = ["refine", "--models", str(models), "--scene", str(scenes[0]), "--obj-id", "1", "-o", str(csv)]
    parse = build_parser().parse_args
    assert refine_settings(parse(args), scenes[0] / "pred") == refine_settings(parse(args + ["--report"]),
                                                                              scenes[0] / "pred")
    args = ["batch", "--models", str(models), "--scenes", str(scenes[0]), "--obj-id", "1", "-o", str(batch)]
    assert batch_settings(parse(args)) == batch_settings(parse(args + ["--report"]))


def test_the_report_command_names_a_bad_run(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nothing.csv")]) == 2
    assert "results file not found" in capsys.readouterr().err


def test_the_refine_page_in_a_real_browser(rgb_runs, tmp_path):
    chromium()
    _, _, csv, _ = rgb_runs
    index = default_report_dir(csv) / "index.html"
    doc = json.loads(csv.with_suffix(".json").read_text())
    got = open_page(index, tmp_path / "refine.png", lambda page: {
        "groups": page.inner_text("#count-groups"), "cards": page.locator(".card").count(),
        "loss": page.inner_text("#set-loss"), "sparks": page.locator(".card svg.spark").count()})
    assert got["errors"] == []
    assert got["requests"] and all(u.startswith("file://") for u in got["requests"])
    assert got["images"] == (4, 4)
    assert got["result"] == {"groups": str(len(doc["groups"])), "cards": 2, "loss": "nocs", "sparks": 2}
    assert not_blank(got["screenshot"])


def test_the_batch_page_in_a_real_browser_filters_by_object(lmo_batch, lmo_dir, tmp_path, capsys):
    chromium()
    out, _ = lmo_batch
    page = write_report(out, log=lambda m: None)
    doc = json.loads((out / "results.json").read_text())
    ims = sorted({im for g in doc["groups"] for im in g["im_ids"]})
    capsys.readouterr()
    assert main(["eval", "--models", str(lmo_dir / "models"), "--scene", str(lmo_dir / "test" / "000002"),
                 "--results", str(out / "results.csv"), "--im-ids", *map(str, ims), "-o", str(tmp_path / "ev.json")]) == 0
    ev = json.loads((tmp_path / "ev.json").read_text())["results"][str(out / "results.csv")]
    cans = sum(g["obj_id"] == 5 for g in doc["groups"])

    def actions(p):
        seen = {"groups": p.inner_text("#count-groups"), "refined": p.inner_text("#count-refined"),
                "failed": p.inner_text("#count-failed"), "skipped": p.inner_text("#count-skipped"),
                "success": p.inner_text("#metrics-mean .m-success"),
                "ape": p.inner_text('#metrics tr[data-obj="1"] .m-success'), "all": p.locator(".card").count()}
        p.select_option("#f-obj", "5")
        seen["can_cards"] = p.locator(".card").count()
        seen["can_objs"] = sorted(set(p.eval_on_selector_all(".card", "cs => cs.map(c => c.dataset.obj)")))
        return seen

    got = open_page(page, tmp_path / "batch.png", actions)
    s = doc["summary"]
    assert got["errors"] == [] and all(u.startswith("file://") for u in got["requests"])
    assert got["images"][0] == got["images"][1] > 0
    r = got["result"]
    assert (r["groups"], r["refined"], r["failed"], r["skipped"]) == tuple(
        str(s[k]) for k in ("groups", "refined", "failed", "skipped_pairs"))
    assert r["success"] == f"{ev['mean']['add_pct']:.1f}" and r["ape"] == f"{ev['per_object']['1']['add_pct']:.1f}"
    assert r["all"] == len(doc["groups"]) and r["can_cards"] == cans > 0 and r["can_objs"] == ["5"]
    assert not_blank(got["screenshot"])
