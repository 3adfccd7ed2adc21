"""``mirefine batch`` (mirefine.cli.batch, mirefine.pipelines.batch): the groups and poses of
per-scene ``refine`` runs, in this process and on a local Ray instance; resumable after ``kill -9``;
failing groups recorded, pairs without inputs skipped, other settings refused by name; no Ray
process left behind."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.data.results import read_results

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def two_scenes(tmp_path_factory, default_model):
    """A tiny BOP dataset with two generated 6-view scenes (3 and 4) of obj 1, predictions in SCENE/pred,
    and the per-scene ``refine`` results of each (2 views, 8 iterations): ``(models, [scenes], [refine csvs])``."""
    from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
    from mirefine.synth.tiny_bop import write_bop_dataset

    root = tmp_path_factory.mktemp("batch")
    scenes = []
    for scene_id, seed in ((3, 21), (4, 22)):
        sc = make_scenario(default_model, CameraRig(views=6), Corruption(), seed=seed)
        models_dir, scene_dir = write_bop_dataset(root / "ds", default_model, sc, obj_id=1, scene_id=scene_id)
        scenes.append(scene_dir)
    refined = []
    for scene_dir in scenes:
        out = root / f"refine_{scene_dir.name}.csv"
        assert main(["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1",
                     *SETTINGS, "-o", str(out), "--quiet"]) == 0
        refined.append(out)
    return models_dir, scenes, refined


SETTINGS = ["--views", "2", "--iters", "8", "--rel-noise-trans", "0.05"]


def _batch(models_dir, scenes, out, *extra):
    return ["batch", "--models", str(models_dir), "--scenes", *map(str, scenes), "--obj-id", "1", *SETTINGS,
            "-o", str(out), "--quiet", *extra]


def _rows(path):
    return [(e.scene_id, e.im_id, e.obj_id) for e in read_results(path)]


def _assert_same_poses(got, want, rot_atol=1e-6, trans_atol=1e-3):
    """The same rows in the same order; rotations equal to 1e-6 and translations to 1e-3 mm (1e-6 of
    the camera distance): the float noise of Dr.Jit's multithreaded reductions, which sum in
    another order at another thread count or kernel launch."""
    assert [(e.scene_id, e.im_id, e.obj_id) for e in got] == [(e.scene_id, e.im_id, e.obj_id) for e in want]
    for a, b in zip(got, want):
        np.testing.assert_allclose(a.R, b.R, rtol=0, atol=rot_atol)
        np.testing.assert_allclose(a.t, b.t, rtol=0, atol=trans_atol)


def _ray_processes() -> dict:
    """``{pid: command line}`` of the Ray processes running on this machine (its GCS server, raylet,
    monitors, agents and actors)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if "ray::" in cmd or "/site-packages/ray/" in cmd:
            found[int(entry.name)] = cmd
    return found


def _stop_new_ray_processes(before: dict, wait_s: float = 15.0) -> dict:
    """Wait up to ``wait_s`` for Ray processes not in ``before`` to exit; stop (SIGKILL) those left.
    Returns the ones that had to be stopped."""
    deadline = time.time() + wait_s
    left = {}
    while time.time() < deadline:
        left = {p: c for p, c in _ray_processes().items() if p not in before}
        if not left:
            return {}
        time.sleep(0.25)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return left


def test_batch_in_process_gives_the_groups_and_poses_of_per_scene_refine(two_scenes, tmp_path):
    models_dir, scenes, refined = two_scenes
    out = tmp_path / "batch"
    assert main(_batch(models_dir, scenes, out, "--workers", "0")) == 0
    want = read_results(refined[0]) + read_results(refined[1])
    _assert_same_poses(read_results(out / "results.csv"), want)
    doc = json.loads((out / "results.json").read_text())
    per_scene = [json.loads(p.with_suffix(".json").read_text())["groups"] for p in refined]
    assert [(g["scene_id"], g["im_ids"]) for g in doc["groups"]] == \
        [(int(s.name), g["im_ids"]) for s, groups in zip(scenes, per_scene) for g in groups]
    assert doc["summary"]["groups"] == 6 and doc["summary"]["refined"] == 6 and doc["summary"]["failed"] == 0
    assert doc["failed"] == [] and doc["skipped"] == []
    assert not (out / "parts").exists()


def test_batch_on_ray_gives_the_same_poses_and_leaves_no_ray_process(two_scenes, tmp_path, capsys):
    pytest.importorskip("ray")
    models_dir, scenes, refined = two_scenes
    before = _ray_processes()
    out = tmp_path / "batch"
    try:
        assert main(_batch(models_dir, scenes, out, "--workers", "2")) == 0
    finally:
        stopped = _stop_new_ray_processes(before, wait_s=10.0)
    assert stopped == {}, f"Ray processes left behind (stopped now): {stopped}"
    want = read_results(refined[0]) + read_results(refined[1])
    _assert_same_poses(read_results(out / "results.csv"), want)     # the actors run Dr.Jit at one thread each
    doc = json.loads((out / "results.json").read_text())
    assert len(doc["workers"]) == 2 and sum(w["groups"] for w in doc["workers"].values()) == 6
    assert "batch: 6 group(s): 6 refined, 0 resumed, 0 failed" in capsys.readouterr().out


def test_kill_9_of_the_whole_run_then_the_same_command_gives_the_same_rows(two_scenes, tmp_path):
    pytest.importorskip("ray")
    models_dir, scenes, refined = two_scenes
    out = tmp_path / "batch"
    command = [sys.executable, "-m", "mirefine", *_batch(models_dir, scenes, out, "--workers", "1")]
    before = _ray_processes()
    proc = subprocess.Popen(command, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline, kept = time.time() + 240, 0
    try:
        while time.time() < deadline and proc.poll() is None:
            kept = len(list((out / "parts").glob("group_*.json")))
            if kept >= 1:
                break
            time.sleep(0.02)
        assert proc.poll() is None, f"the batch ended before it was killed: {proc.communicate()[0].decode()[-2000:]}"
        os.killpg(proc.pid, signal.SIGKILL)                 # the driver's whole process group, Ray's head included
        proc.wait(timeout=30)
    finally:
        _stop_new_ray_processes(before)                     # actors that outlived their raylet
    kept = len(list((out / "parts").glob("group_*.json")))
    assert 1 <= kept < 6 and not (out / "results.csv").exists()
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert _stop_new_ray_processes(before) == {}
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"resuming: {kept} finished group(s)" in done.stderr
    assert f"6 group(s): {6 - kept} refined, {kept} resumed, 0 failed" in done.stdout
    want = read_results(refined[0]) + read_results(refined[1])
    _assert_same_poses(read_results(out / "results.csv"), want)     # none lost, none twice


def test_a_failing_group_is_recorded_and_the_others_finish(two_scenes, tmp_path, capsys):
    models_dir, scenes, refined = two_scenes
    broken = tmp_path / "ds" / "test" / scenes[1].name
    shutil.copytree(scenes[1], broken)
    shutil.copy(scenes[1].parent.parent / "camera.json", broken.parent.parent / "camera.json")
    bad = broken / "pred" / "000002_000001.npz"
    bad.write_bytes(b"not an npz")
    out = tmp_path / "batch"
    assert main(_batch(models_dir, [scenes[0], broken], out)) == 1
    captured = capsys.readouterr()
    assert "batch: 1 group(s) failed; their errors are in" in captured.err
    doc = json.loads((out / "results.json").read_text())
    (failed,) = doc["failed"]
    assert failed["scene_id"] == 4 and 2 in failed["im_ids"] and str(bad) in failed["error"]
    got = read_results(out / "results.csv")
    assert len(got) == 10 and doc["summary"]["refined"] == 5
    want = [e for e in read_results(refined[0]) + read_results(refined[1]) if (e.scene_id, e.im_id) not in
            {(4, i) for i in failed["im_ids"]}]
    _assert_same_poses(got, want)


def test_a_scene_without_predictions_of_the_object_is_skipped_with_a_note(two_scenes, tmp_path, capsys):
    models_dir, scenes, refined = two_scenes
    root = tmp_path / "preds"
    shutil.copytree(scenes[0] / "pred", root / scenes[0].name)     # scene 4 has none under this root
    out = tmp_path / "batch"
    assert main(_batch(models_dir, scenes, out, "--pred-root", str(root))) == 0
    err = capsys.readouterr().err
    assert f"scene 4, obj 1: skipped: prediction folder not found: {root / scenes[1].name}" in err
    doc = json.loads((out / "results.json").read_text())
    assert doc["skipped"] == [{"scene_id": 4, "obj_id": 1, "why": f"prediction folder not found: {root / scenes[1].name}"
                                                                    " (run `mirefine predict` or pass --pred)"}]
    _assert_same_poses(read_results(out / "results.csv"), read_results(refined[0]))


def test_other_settings_are_refused_by_name_and_overwrite_starts_afresh(two_scenes, tmp_path, capsys):
    models_dir, scenes, _ = two_scenes
    out = tmp_path / "batch"
    parts = out / "parts"
    parts.mkdir(parents=True)
    (parts / "run.json").write_text(json.dumps({"format": 1, "settings": {"--models": str(models_dir.resolve()),
                                                                          "--scenes": [str(s) for s in scenes]}}))
    assert main(_batch(models_dir, scenes, out)) == 2
    assert "this run was started without --obj-id; the command now asks for [1]" in capsys.readouterr().err
    (parts / "run.json").write_text(json.dumps({"format": 1, "settings": {"--views": 3}}))
    assert main(_batch(models_dir, scenes, out)) == 2
    err = capsys.readouterr().err
    assert "this run was started with --views 3; the command now asks for 2" in err and "add --overwrite" in err
    assert main(_batch(models_dir, scenes, out, "--overwrite")) == 0
    assert len(read_results(out / "results.csv")) == 12 and not parts.exists()
    assert main(_batch(models_dir, scenes, out)) == 2                  # finished: the results are not replaced
    assert "results.csv" in capsys.readouterr().err


def test_flag_errors_name_what_to_do(two_scenes, tmp_path, capsys, monkeypatch):
    models_dir, scenes, _ = two_scenes
    assert main(_batch(models_dir, scenes, tmp_path / "a", "--workers", "0", "--address", "127.0.0.1:6379")) == 2
    assert "--address joins a Ray cluster; --workers 0 runs in this process" in capsys.readouterr().err
    assert main(_batch(models_dir, [scenes[0], scenes[0]], tmp_path / "b")) == 2
    assert "--scenes: scene 3 is given twice" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)                      # Ray not installed
    assert main(_batch(models_dir, scenes, tmp_path / "c", "--workers", "2")) == 2
    assert "pip install 'mirefine[ray]'" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_run_batch_uses_a_callers_own_ray_session_and_leaves_it_running(two_scenes):
    ray = pytest.importorskip("ray")
    from mirefine.data.bop import BopModels
    from mirefine.pipelines.batch import plan_batch, run_batch
    from mirefine.pipelines.batch_workers import BatchJob
    from mirefine.pipelines.refine_scene import SceneRunConfig
    from mirefine.refine.config import RefineConfig

    models_dir, scenes, refined = two_scenes
    models = BopModels(models_dir)
    plan = plan_batch(models, scenes[:1], [1], SceneRunConfig(views=2, rel_noise_trans=0.05), log=lambda m: None)
    before = _ray_processes()
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        result = run_batch(plan, BatchJob(str(models_dir), RefineConfig(iterations=8)), workers=1)
        assert ray.is_initialized()
        _assert_same_poses(result.estimates, read_results(refined[0]))
        assert [o["error"] for o in result.outcomes] == [None] * 3
    finally:
        ray.shutdown()
        _stop_new_ray_processes(before)


def test_im_ids_apply_to_every_scene_that_has_them(two_scenes, tmp_path, capsys):
    models_dir, scenes, _ = two_scenes
    other = tmp_path / "ds" / "test" / "000005"               # a scene holding only images 0-2
    shutil.copytree(scenes[1], other)
    shutil.copy(scenes[1].parent.parent / "camera.json", other.parent.parent / "camera.json")
    cams = json.loads((other / "scene_camera.json").read_text())
    (other / "scene_camera.json").write_text(json.dumps({k: v for k, v in cams.items() if int(k) <= 2}))
    out = tmp_path / "batch"
    assert main(_batch(models_dir, [scenes[0], other], out, "--im-ids", "1", "2", "4", "5")) == 0
    assert "scene 5: note: 2 of the --im-ids are not in this scene: [4, 5]" in capsys.readouterr().err
    assert sorted((e.scene_id, e.im_id) for e in read_results(out / "results.csv")) == \
        [(3, 1), (3, 2), (3, 4), (3, 5), (5, 1), (5, 2)]


def test_a_run_stopped_after_its_last_group_merges_without_starting_ray(two_scenes, tmp_path, capsys, monkeypatch):
    import mirefine.data.results as results

    models_dir, scenes, refined = two_scenes
    out = tmp_path / "batch"
    real = results.write_results

    def crash(*args, **kwargs):
        raise RuntimeError("the machine went down before the merge")

    monkeypatch.setattr(results, "write_results", crash)
    with pytest.raises(RuntimeError, match="before the merge"):
        main(_batch(models_dir, scenes, out))
    assert len(list((out / "parts").glob("group_*.json"))) == 6 and not (out / "results.csv").exists()
    monkeypatch.setattr(results, "write_results", real)
    before = _ray_processes()
    assert main(_batch(models_dir, scenes, out, "--workers", "2")) == 0
    assert {p: c for p, c in _ray_processes().items() if p not in before} == {}
    captured = capsys.readouterr()
    assert "resuming: 6 finished group(s)" in captured.err and "6 group(s): 0 refined, 6 resumed" in captured.out
    _assert_same_poses(read_results(out / "results.csv"), read_results(refined[0]) + read_results(refined[1]))


def test_batch_joins_a_running_ray_cluster_with_address(two_scenes, tmp_path, capsys):
    """One node started as `ray start --head` would be on a cluster's head; --address without
    --workers: one actor per --cpus-per-worker of the cluster's CPUs."""
    pytest.importorskip("ray")
    import socket

    models_dir, scenes, refined = two_scenes
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ray_bin = Path(sys.executable).parent / "ray"
    before = _ray_processes()
    import tempfile

    short = tempfile.mkdtemp(prefix="rt", dir="/tmp")        # Ray's socket paths must stay under 108 characters
    env = {**os.environ, "RAY_TMPDIR": short}
    subprocess.run([str(ray_bin), "start", "--head", "--port", str(port), "--num-cpus", "2",
                    "--node-ip-address", "127.0.0.1", "--include-dashboard", "false", "--disable-usage-stats"],
                   check=True, capture_output=True, timeout=120, env=env)
    try:
        out = tmp_path / "batch"
        assert main(_batch(models_dir, scenes, out, "--address", f"127.0.0.1:{port}", "--cpus-per-worker", "1")) == 0
        assert f"Ray cluster at 127.0.0.1:{port}: 2 worker(s) of 1 CPU(s)" in capsys.readouterr().err
        _assert_same_poses(read_results(out / "results.csv"), read_results(refined[0]) + read_results(refined[1]))
        assert len(json.loads((out / "results.json").read_text())["workers"]) == 2
    finally:
        subprocess.run([str(ray_bin), "stop", "--force"], capture_output=True, timeout=120, env=env)
        _stop_new_ray_processes(before)
        shutil.rmtree(short, ignore_errors=True)


def test_batch_init_gives_a_drop_in_csv_for_every_image(two_scenes, tmp_path, default_model):
    """``batch --loss consensus --init STARTS.csv`` over two scenes: every image gets the group's
    pose, also those the starts lack; a row of an image no group reaches is written unchanged."""
    from mirefine.data.bop import BopScene
    from mirefine.data.results import PoseEstimate, write_results
    from mirefine.eval.metrics import add

    models_dir, scenes, _ = two_scenes
    rows = []
    for scene_dir in scenes:
        scene = BopScene(scene_dir)
        gts = scene.gt_of(1)
        rows += [PoseEstimate(scene.scene_id, i, 1, 0.5, g.model_to_camera[:3, :3], g.model_to_camera[:3, 3] + 1.0)
                 for i, g in sorted(gts.items())[1:]]                      # the first image of each scene: none
    rows.append(PoseEstimate(3, 999, 1, 0.7, np.eye(3), np.array([0.0, 0.0, 500.0])))
    init = write_results(tmp_path / "starts.csv", rows)
    out = tmp_path / "drop_in"
    assert main(["batch", "--models", str(models_dir), "--scenes", *map(str, scenes), "--obj-id", "1", "--views", "3",
                 "--loss", "consensus", "--init", str(init), "-o", str(out), "--quiet"]) == 0
    got = {(e.scene_id, e.im_id): e for e in read_results(out / "results.csv")}
    want = {(BopScene(s).scene_id, i) for s in scenes for i in BopScene(s).gt_of(1)} | {(3, 999)}
    assert set(got) == want
    for scene_dir in scenes:
        scene = BopScene(scene_dir)
        for i, g in scene.gt_of(1).items():
            e, T = got[(scene.scene_id, i)], g.model_to_camera
            assert add(e.R, e.t, T[:3, :3], T[:3, 3], default_model.vertices) < 0.03 * default_model.diameter
    assert got[(3, 999)].score == pytest.approx(0.7)
    assert json.loads((out / "results.json").read_text())["carried_over"] == [[3, 999, 1]]
