"""Interrupted runs keep their finished work and the same command resumes them (mirefine.cli,
mirefine.data.group_shards): Ctrl-C exits with one line and status 130, a rerun with the same
settings gives the rows of an uninterrupted run, other settings are refused by name."""
import functools
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.data.results import read_results

pytestmark = pytest.mark.slow


def _assert_same_rows(path, reference):
    """The same estimates row for row; poses to the float noise of Dr.Jit's multithreaded reductions."""
    got, want = read_results(path), read_results(reference)
    assert [(e.scene_id, e.im_id, e.obj_id) for e in got] == [(e.scene_id, e.im_id, e.obj_id) for e in want]
    for a, b in zip(got, want):
        np.testing.assert_allclose(a.R, b.R, atol=1e-6)
        np.testing.assert_allclose(a.t, b.t, atol=1e-3)      # mm
        assert a.score == pytest.approx(b.score, abs=1e-2)  # an agreement count: one edge pixel may flip


def _refine(models_dir, scene_dir, out, *extra):
    return ["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--views", "2",
            "--iters", "8", "-o", str(out), "--quiet", *extra]


def test_an_interrupted_refine_keeps_its_groups_and_resumes_to_the_same_rows(tiny_bop, tmp_path, capsys, monkeypatch):
    from mirefine.refine.refiner import MultiViewRefiner

    models_dir, scene_dir, _ = tiny_bop
    whole = tmp_path / "whole.csv"
    assert main(_refine(models_dir, scene_dir, whole, "--rel-noise-trans", "0.05")) == 0
    real, calls = MultiViewRefiner.refine, []

    def second_group_interrupted(self, views):
        calls.append(len(views))
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, views)

    monkeypatch.setattr(MultiViewRefiner, "refine", second_group_interrupted)
    out = tmp_path / "res.csv"
    capsys.readouterr()
    assert main(_refine(models_dir, scene_dir, out, "--rel-noise-trans", "0.05")) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mirefine refine: interrupted: 1 finished group(s) are kept in {out.with_suffix('.parts')}; run "
                   "the same command again to resume"]
    assert not out.exists() and len(list(out.with_suffix(".parts").glob("group_*.json"))) == 1
    monkeypatch.setattr(MultiViewRefiner, "refine", real)
    # other settings: refused, naming the flag; the kept work stays
    assert main(_refine(models_dir, scene_dir, out, "--rel-noise-trans", "0.05", "--seed", "3")) == 2
    assert "this run was started with --seed 0; the command now asks for 3" in capsys.readouterr().err
    assert main(_refine(models_dir, scene_dir, out, "--rel-noise-trans", "0.05")) == 0
    assert "resuming: 1 finished group(s)" in capsys.readouterr().err
    _assert_same_rows(out, whole)                       # the noise stream included: the uninterrupted run's rows
    assert not out.with_suffix(".parts").exists()
    groups = json.loads(out.with_suffix(".json").read_text())["groups"]
    assert [g["im_ids"] for g in groups] == [g["im_ids"] for g in json.loads(whole.with_suffix(".json").read_text())["groups"]]


def test_overwrite_starts_afresh(tiny_bop, tmp_path, capsys):
    models_dir, scene_dir, _ = tiny_bop
    out = tmp_path / "res.csv"
    parts = out.with_suffix(".parts")
    parts.mkdir()
    (parts / "run.json").write_text(json.dumps({"format": 1, "settings": {"--views": 3}}))
    assert main(_refine(models_dir, scene_dir, out)) == 2
    assert "started with --views 3" in capsys.readouterr().err
    assert main(_refine(models_dir, scene_dir, out, "--overwrite")) == 0
    assert len(read_results(out)) == 6 and not parts.exists()


def test_ctrl_c_in_a_real_process_prints_one_line_and_exits_130(tiny_bop, tmp_path):
    models_dir, scene_dir, _ = tiny_bop
    out = tmp_path / "res.csv"
    cmd = [sys.executable, "-m", "mirefine.cli", *_refine(models_dir, scene_dir, out)[:-1]]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    parts = out.with_suffix(".parts")
    deadline = time.time() + 240
    while time.time() < deadline and not list(parts.glob("group_*.json")) and proc.poll() is None:
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.skip("the run finished before it could be interrupted")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("mirefine refine: interrupted")
    assert list(parts.glob("group_*.json")) and not out.exists()
    assert main(_refine(models_dir, scene_dir, out)) == 0 and len(read_results(out)) == 6


def test_an_interrupted_predict_keeps_its_files_and_resumes(rgb_scene_writer, default_model, tmp_path, capsys, monkeypatch):
    import mirefine.nets.predict as predict_module
    from mirefine.data.predictions import prediction_path, read_prediction

    models_dir, scene_dir, ckpt, _ = rgb_scene_writer(tmp_path / "ds", default_model, seed=4)
    base = ["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--checkpoint",
            str(ckpt), "--quiet", "-o"]
    assert main(base + [str(tmp_path / "whole")]) == 0
    real, calls = predict_module.predict_image, []

    def third_image_interrupted(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(predict_module, "predict_image", third_image_interrupted)
    capsys.readouterr()
    assert main(base + [str(tmp_path / "p")]) == 130
    assert "interrupted: 2 prediction file(s) of obj_id 1 are in" in capsys.readouterr().err
    monkeypatch.setattr(predict_module, "predict_image", real)
    assert main(base + [str(tmp_path / "p")]) == 0
    assert "2 kept from an earlier run" in capsys.readouterr().out
    for i in range(4):
        a = read_prediction(prediction_path(tmp_path / "p", i, 1))
        b = read_prediction(prediction_path(tmp_path / "whole", i, 1))
        np.testing.assert_array_equal(a.mask, b.mask)
        assert a.box == b.box
    other = tmp_path / "other.pt"
    other.write_bytes(ckpt.read_bytes())
    assert main(base[:-4] + ["--checkpoint", str(other), "--quiet", "-o", str(tmp_path / "p")]) == 2
    assert "started with checkpoint" in capsys.readouterr().err


def test_pipeline_predicts_beside_its_results_not_into_the_dataset(rgb_scene_writer, default_model, tmp_path):
    models_dir, scene_dir, ckpt, _ = rgb_scene_writer(tmp_path / "ds", default_model, seed=5)
    before = sorted((scene_dir / "pred").iterdir())
    stamps = [p.stat().st_mtime_ns for p in before]
    out = tmp_path / "run" / "results.csv"
    assert main(["pipeline", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--checkpoint",
                 str(ckpt), "--views", "2", "--iters", "5", "-o", str(out), "--quiet"]) == 0
    assert len(list((tmp_path / "run" / "pred").glob("*_000001.npz"))) == 4
    assert sorted((scene_dir / "pred").iterdir()) == before and [p.stat().st_mtime_ns for p in before] == stamps
    assert json.loads(out.with_suffix(".json").read_text())["pred"] == str(tmp_path / "run" / "pred")


def test_an_interrupted_synth_or_train_says_what_it_kept(tiny_bop, tmp_path, capsys, monkeypatch):
    import mirefine.nets.train as train_module
    import mirefine.synth.training_crops as synth_module

    def interrupted(function):
        @functools.wraps(function)              # the same signature: the parser reads its defaults
        def stopped(*a, **k):
            raise KeyboardInterrupt
        return stopped

    models_dir, _, _ = tiny_bop
    out = tmp_path / "synth"
    out.mkdir()
    (out / "shard_00000.npz").write_bytes(b"")
    monkeypatch.setattr(synth_module, "synthesize", interrupted(synth_module.synthesize))
    assert main(["synth", "--models", str(models_dir), "--obj-id", "1", "--count", "8", "-o", str(out)]) == 130
    assert capsys.readouterr().err.strip() == (f"mirefine synth: interrupted: 1 finished shard(s) are in {out}; run "
                                               "the same command again to make the rest")
    monkeypatch.setattr(train_module, "train", interrupted(train_module.train))
    run = tmp_path / "run"
    assert main(["train", "--data", str(out), "-o", str(run)]) == 130
    assert capsys.readouterr().err.strip() == "mirefine train: interrupted: no checkpoint was written yet"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(b"")
    assert main(["train", "--data", str(out), "-o", str(run)]) == 130
    assert f"{run / 'checkpoint.pt'} holds the last checkpoint" in capsys.readouterr().err
