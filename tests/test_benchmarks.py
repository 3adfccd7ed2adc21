"""The benchmark scripts run as ``python -m benchmarks.NAME``: the autolabel folds' combined JSON, and
a refused ``--work`` folder."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import autolabel_fold, fold_row

REPO = Path(__file__).resolve().parent.parent


def test_the_script_writes_the_combined_json(tmp_path):
    a = autolabel_fold("A", [1, 2], [3, 4], {"1": fold_row(10, 40.0, 50.0, 100.0)}, {"1": fold_row(10, 50.0, 60.0, 100.0)})
    b = autolabel_fold("B", [3, 4], [1, 2], {"1": fold_row(30, 20.0, 10.0, 50.0)}, {"1": fold_row(30, 20.0, 20.0, 50.0)})
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    out = tmp_path / "folds.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks.autolabel_folds", str(tmp_path / "a.json"),
                          str(tmp_path / "b.json"), "--out", str(out)], capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    assert doc["mean_before"]["DR4"] == pytest.approx(20.0)
    assert doc["mean_after"]["DR4"] == pytest.approx((6 + 6) / 40 * 100)
    assert "ape" in res.stdout


def test_autolabel_benchmark_refuses_a_work_folder_labeled_on_the_other_split(lmo_dir, tmp_path):
    """A kept --work run of split A, re-used with --label-split B, would be scored on the very
    frames it fine-tuned on."""
    from mirefine.data.bop import BopScene
    from mirefine.pipelines.autolabel import declared_split

    split_a, _ = declared_split(BopScene(lmo_dir / "test" / "000002").im_ids, 0.5)
    work = tmp_path / "al_A"
    work.mkdir()
    (work / "autolabel.json").write_text(json.dumps({"im_ids": split_a}))
    done = subprocess.run([sys.executable, "-m", "benchmarks.autolabel_lmo", "--lmo", str(lmo_dir),
                           "--checkpoint", str(REPO / "checkpoints" / "lmo.pt"), "--work", str(work),
                           "--label-split", "B", "--out", str(tmp_path / "out.json")],
                          capture_output=True, text=True, timeout=300, cwd=REPO)
    assert done.returncode != 0 and "would score frames it trained on" in done.stderr, done.stderr[-2000:]
    assert not (tmp_path / "out.json").exists()


def _small_lmo(lmo_dir, root, frames=5):
    """An LM-O folder of the first ``frames`` annotated images (metadata copied, images and models linked)."""
    import shutil

    src, dst = lmo_dir / "test" / "000002", root / "test" / "000002"
    dst.mkdir(parents=True)
    keep = sorted(json.loads((src / "scene_gt.json").read_text()), key=int)[:frames]
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        data = json.loads((src / name).read_text())
        (dst / name).write_text(json.dumps({k: data[k] for k in keep}))
    (dst / "rgb").symlink_to(src / "rgb")
    (root / "models").symlink_to(lmo_dir / "models")
    shutil.copy(lmo_dir / "camera.json", root / "camera.json")
    return root


def test_data_scaling_runs_every_step_then_resumes_without_redoing_them(lmo_dir, tmp_path):
    """A tiny curve (one object, 2 crops, one scale): render, subset, train, domain gap, real DR4,
    the table; a rerun reuses every output; a scale that is no whole number of shards is refused."""
    lmo = _small_lmo(lmo_dir, tmp_path / "lmo")
    cmd = [sys.executable, "-m", "benchmarks.data_scaling", "--lmo", str(lmo), "--objects", "1", "--unit", "2",
           "--scales", "1", "--shard-size", "1", "--size", "32", "--synth-args", "--clutter 0 --spp 1",
           "--val-count", "1", "--steps-per-crop", "1", "--batch-size", "2", "--no-pretrained", "--seeds", "0",
           "--work", str(tmp_path / "work"), "--out", str(tmp_path / "scaling.json")]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    doc = json.loads((tmp_path / "scaling.json").read_text())
    row = doc["rows"]["x1"]
    assert row["crops_per_object"] == 2 and row["steps"] == 2
    assert {"synthetic_gt_crops_PnP", "real_gt_crops_PnP", "real_recall", "real_DR4"} <= set(row)
    assert sorted((tmp_path / "work" / "subsets" / "x1" / "obj1").glob("shard_*.npz"))[0].is_symlink()
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "mirefine.cli train" not in again.stdout and "benchmarks.real_lmo" not in again.stdout
    assert json.loads((tmp_path / "scaling.json").read_text())["rows"]["x1"]["real_DR4"] == row["real_DR4"]
    bad = subprocess.run(cmd[:cmd.index("--scales") + 1] + ["0.25"] + cmd[cmd.index("--scales") + 2:],
                         capture_output=True, text=True, cwd=REPO)
    assert bad.returncode == 2 and "must be a positive multiple of --shard-size 1" in bad.stderr


def test_detect_synth_scores_each_scale_setting_and_refuses_bad_arguments(lmo_dir, tmp_path):
    """A tiny run (one object, one layout seen once, 96 px, a tiny random network): the view scored, a row and a mean
    per scale setting in the JSON, the rendered views cached; bad scales and a missing background
    bank are refused by name."""
    from tests.helpers import save_tiny_net

    ckpt = save_tiny_net(tmp_path / "tiny.pt", seed=0, obj_ids=(1,))
    cmd = [sys.executable, "-m", "benchmarks.detect_synth", "--lmo", str(lmo_dir), "--checkpoint", str(ckpt),
           "--objects", "1", "--scenes", "1", "--views", "1", "--size", "96", "--spp", "1", "--backgrounds", "none",
           "--scales", "1", "1,0.5", "--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "det.json")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    doc = json.loads((tmp_path / "det.json").read_text())
    assert set(doc["summary"]) == {"1", "1,0.5"}
    assert [r["scales"] for r in doc["rows"]] == [[1.0], [1.0, 0.5]]
    assert all(0.0 <= r["recall"] <= r["any"] <= 100.0 and r["views"] == 1 for r in doc["rows"])
    assert len(list((tmp_path / "cache").glob("obj_000001_1x1_96_spp1.npz"))) == 1
    bad = subprocess.run(cmd[:cmd.index("--scales") + 1] + ["1,x"], capture_output=True, text=True, cwd=REPO)
    assert bad.returncode == 2 and "--scales: '1,x' is not a comma-separated list of numbers" in bad.stderr
    missing = cmd[:]
    missing[missing.index("none")] = str(tmp_path / "no_bank.npz")
    res = subprocess.run(missing, capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 2 and "no_bank.npz: no such file" in res.stderr


def test_peers_lmo_scores_the_methods_poses_their_consensus_and_the_refinement(lmo_dir, tmp_path):
    """One method, one object, one seed on 8 of the shared frames: every run's success and AR in the
    JSON, the flips counted against the consensus, and the method's own poses as they are."""
    peers = REPO.parent / "shared" / "data" / "peer_estimates"
    if not (peers / "zebrapose.csv").is_file():
        pytest.skip(f"the peers' estimates are not at {peers}")
    lmo = _small_lmo(lmo_dir, tmp_path / "lmo", frames=8)
    out = tmp_path / "peers.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks.peers_lmo", "--lmo", str(lmo), "--peers", str(peers),
                          "--methods", "zebrapose", "--objects", "5", "--seeds", "0", "--variant", "short",
                          "iterations=5", "--out", str(out)], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    doc = json.loads(out.read_text())
    runs = doc["rows"][0]["runs"]
    assert set(runs) == {"own", "consensus", "consensus_fused", "short"}
    assert all(0.0 <= r["success"] <= 100.0 and 0.0 <= r["ar"] <= 1.0 for r in runs.values())
    assert runs["short"]["lost"] <= runs["short"]["consensus_right"] and "rescued" in runs["short"]
    assert doc["summary"]["zebrapose"]["mean"]["short"]["s_per_group"] > 0
    assert "pooled AR" in res.stdout


def test_contour_offsets_measures_the_parts_of_the_contour(lmo_dir, tmp_path):
    lmo = _small_lmo(lmo_dir, tmp_path / "lmo", frames=4)
    out = tmp_path / "offsets.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks.contour_offsets", "--lmo", str(lmo), "--objects", "5",
                          "--out", str(out)], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    can = json.loads(out.read_text())["per_object"]["can"]
    assert can["frames"] >= 1 and set(can["parts"]) == {"base", "top", "side", "occluded"}
    assert sum(p["points"] for p in can["parts"].values()) > 50


@pytest.mark.slow
def test_the_report_benchmark_times_and_sizes_the_page_of_a_batch(tmp_path):
    """``benchmarks.report`` on one scene of 8 frames: its photographs, one batch, the page twice."""
    out = tmp_path / "report.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks.report", "--scenes", "1", "--frames", "8", "--work",
                          str(tmp_path / "work"), "--out", str(out)], capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert [r["attempt"] for r in doc["runs"]] == [1, 2]
    for r in doc["runs"]:
        assert r["groups"] == 2 and r["thumbnails"] == 8 and r["files"] == 10 and 0 < r["size_mb"] < 5
        assert 0 < r["report_s"] <= r["wall_s"]
    assert "thumbs" in res.stdout and len(list((tmp_path / "work").rglob("rgb/*.png"))) == 8


def test_the_synthetic_warp_moves_a_contour_locally_by_the_asked_amount():
    """``benchmarks.peers_synth``'s ``--warp``: a straight edge ends up wavy, each row's edge a few
    pixels off in its own direction with the asked standard deviation, and nowhere torn."""
    import numpy as np

    from benchmarks.peers_synth import warped

    rgb = np.zeros((240, 320, 3), np.uint8)
    rgb[:, 160:] = 255
    edges = []
    for seed in range(4):
        out = warped(rgb, object_px=120.0, amplitude=3.0, rng=np.random.default_rng(seed))
        row_edge = (out[:, :, 0] >= 128).argmax(1).astype(float)          # first bright column per row
        edges.append(row_edge - 160.0)
    d = np.concatenate(edges)
    assert 2.0 < d.std() < 4.0, d.std()
    assert np.abs(np.diff(edges[0])).max() <= 2.0                       # smooth along the edge (40 px correlation)
    same = warped(rgb, object_px=120.0, amplitude=0.0, rng=np.random.default_rng(0))
    assert np.array_equal(same, rgb)


def test_shared_stages_times_both_kernels_on_the_same_groups_and_their_compile(lmo_dir, tmp_path):
    """``benchmarks.shared_stages`` on one object: both kernel kinds per stage, the same poses, and
    the extension's build time from scratch."""
    from mirefine.init import kernels

    if not kernels.COMPILED:
        pytest.skip("the C extension was not built: the benchmark has nothing to compare")
    out = tmp_path / "stages.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks.shared_stages", "--lmo", str(lmo_dir), "--objects", "1",
                          "--trials", "2", "--out", str(out)], capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    row = doc["objects"]["1"]
    assert set(row["numpy"]) == set(row["compiled"]) == {"pnp", "joint_pnp", "reference", "refine", "total"}
    assert row["max_pose_difference_mm"] < 1e-6 and row["max_rotation_difference"] < 1e-9
    assert doc["build"]["build_s"] > 0 and any("_ckernels" in b for b in doc["build"]["built"])
    assert "speed-up" in res.stdout


def test_pnp_search_compares_both_searches_view_by_view_and_group_by_group(lmo_dir, tmp_path):
    """``benchmarks.pnp_search`` on one object: both searches timed and scored per view and per
    group, with the coarse search's settings and the discordant groups recorded."""
    out = tmp_path / "pnp.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks.pnp_search", "--lmo", str(lmo_dir), "--objects", "1",
                          "--trials", "2", "--views", "2", "--coarse-set", "search_points=400", "--out", str(out)],
                         capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    assert set(doc["per_view"]) == set(doc["per_group"]) == {"exhaustive", "coarse"}
    assert doc["coarse"] == {"search_points": 400, "search_error": 5.0, "refine_rounds": 2}
    for s in ("exhaustive", "coarse"):
        assert doc["per_view"][s]["median_ms"] > 0 and 0 <= doc["per_view"][s]["success_10pct"] <= 100
        assert len(doc["group_add"][s]) == 4 and doc["per_group"][s]["time_s"]["shared"] > 0
    assert set(doc["discordant_10pct"]) == {"exhaustive_only", "coarse_only"}
    bad = subprocess.run([sys.executable, "-m", "benchmarks.pnp_search", "--lmo", str(lmo_dir), "--coarse-set",
                          "search_radius=3"], capture_output=True, text=True, cwd=REPO)
    assert bad.returncode != 0 and "--coarse-set search_radius=3: no field 'search_radius' in PnPConfig" in bad.stderr


def test_front_back_scores_every_look_on_the_crops_with_a_visible_target(lmo_dir, tmp_path):
    """``benchmarks.front_back``: each look scored on the same crops, hard negatives (empty masks)
    left out; a look changes the object's pixels only."""
    import numpy as np

    from benchmarks.front_back import LOOKS, looked
    from mirefine.data.bop import BopModels
    from mirefine.data.shards import load_shard, write_shard
    from mirefine.nets.checkpoint import save_model
    from mirefine.nets.dpod import NetConfig, build_network
    from mirefine.synth.config import SynthConfig
    from mirefine.synth.training_crops import synthesize

    synthesize(BopModels(lmo_dir / "models"), 8, 3, tmp_path / "raw", SynthConfig(size=48, spp=1, shard_size=3, clutter=0),
               log=lambda m: None)
    sh = load_shard(tmp_path / "raw" / "shard_00000.npz")
    sh["mask"][0] = False                                     # one crop without its target
    (tmp_path / "val").mkdir()
    write_shard(tmp_path / "val" / "shard_00000.npz", sh["rgb"], sh["nocs"] * sh["mask"][..., None], sh["mask"],
                sh["pose"], sh["K"], 8)
    for name, look in LOOKS.items():
        out = looked(sh["rgb"][1], sh["mask"][1], look, seed=3)
        assert np.array_equal(out[~sh["mask"][1]], sh["rgb"][1][~sh["mask"][1]])
        assert (name == "as rendered") == np.array_equal(out, sh["rgb"][1])
    ckpt = save_model(build_network(NetConfig(obj_ids=(8,), bins=8, decoder_width=16, pretrained=False)), tmp_path / "m.pt")
    out = tmp_path / "fb.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks.front_back", "--lmo", str(lmo_dir), "--checkpoint", str(ckpt),
                          "--val", str(tmp_path / "val"), "--limit", "5", "--out", str(out)],
                         capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    per = doc["objects"]["8"]
    assert set(per) == set(LOOKS) and all(s["crops"] == 2 for s in per.values())
    assert all(0.0 <= s["flip"] <= 100.0 and 0.0 <= s["PnP"] <= 100.0 for s in per.values())
    assert "driller" in res.stdout
