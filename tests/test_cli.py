"""The command-line interface: render and demo, outputs, refusals and messages."""
import json
import subprocess
import sys

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.models.object_model import DEFAULT_OBJECT_DIR

MESH = next(DEFAULT_OBJECT_DIR.glob("*.ply"))
K = "572.41 573.57 325.26 242.05"
R = "1 0 0 0 -1 0 0 0 -1"


def render_args(out, *extra):
    return ["render", str(MESH), "--units", "mm", "--K", K, "--size", "640x480", "--R", R,
            "--t", "10 -5 400", "-o", str(out), *extra]


def test_render_writes_full_size_npz(tmp_path):
    out = tmp_path / "r.npz"
    assert main(render_args(out)) == 0
    data = np.load(out)
    assert data["nocs"].shape == (480, 640, 3) and data["nocs"].dtype == np.float32
    assert data["mask"].shape == (480, 640) and data["mask"].dtype == bool
    assert data["depth"].shape == (480, 640) and data["depth"].dtype == np.float32
    mask = data["mask"]
    assert 1000 < mask.sum() < 640 * 480
    assert np.all(data["nocs"][~mask] == 0) and np.all(data["depth"][~mask] == 0)
    assert data["nocs"][mask].min() >= 0 and data["nocs"][mask].max() <= 1
    assert 350 < data["depth"][mask].min() < data["depth"][mask].max() < 450
    # the object's centre projects near its mask's centroid
    rows, cols = np.nonzero(mask)
    assert abs(cols.mean() - (572.41 * 10 / 400 + 325.26)) < 15
    assert abs(rows.mean() - (573.57 * -5 / 400 + 242.05)) < 15


def test_render_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "r.npz"
    out.write_bytes(b"keep me")
    assert main(render_args(out)) == 2
    assert "already exists; pass --overwrite" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me"
    assert main(render_args(out, "--overwrite")) == 0
    assert "nocs" in np.load(out)


def test_render_decimates_on_request(tmp_path, capsys):
    assert main(render_args(tmp_path / "r.npz", "--faces", "300")) == 0
    assert "faces" in capsys.readouterr().out


@pytest.mark.parametrize("change, message", [
    (("--K", "1 2 3"), "expected 4 numbers"),
    (("--size", "640-480"), "expected WIDTHxHEIGHT"),
    (("--t", "1 2 x"), "expected 3 numbers"),
])
def test_render_argument_errors_name_the_argument(tmp_path, capsys, change, message):
    args = render_args(tmp_path / "r.npz")
    i = args.index(change[0])
    args[i + 1] = change[1]
    with pytest.raises(SystemExit):
        main(args)
    err = capsys.readouterr().err
    assert change[0] in err and message in err


@pytest.mark.parametrize("change, message", [
    (("--R", "1 0 0 0 1 0 0 0 2"), "--R/--t rotation is not orthonormal"),
    (("--K", "0 573 325 242"), "--K 0 573 325 242 / --size 640x480: Intrinsics.fx must be > 0"),
])
def test_render_value_errors_are_reported(tmp_path, capsys, change, message):
    args = render_args(tmp_path / "r.npz")
    i = args.index(change[0])
    args[i + 1] = change[1]
    assert main(args) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "r.npz").exists()


def test_render_missing_model(tmp_path, capsys):
    args = render_args(tmp_path / "r.npz")
    args[1] = str(tmp_path / "missing.ply")
    assert main(args) == 2
    assert "model file not found" in capsys.readouterr().err


def test_render_object_behind_camera(tmp_path, capsys):
    args = render_args(tmp_path / "r.npz")
    args[args.index("--t") + 1] = "0 0 -400"
    assert main(args) == 0
    assert "not visible" in capsys.readouterr().out
    data = np.load(tmp_path / "r.npz")
    assert data["mask"].sum() == 0 and np.isfinite(data["nocs"]).all()


def test_demo_refines_and_writes_pictures(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--iters", "30"]) == 0
    text = capsys.readouterr().out
    assert "ADD < 10% of the diameter" in text and "reference view" in text
    for i in range(4):
        assert (out / f"view{i}_overlay.png").stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == 30 and len(summary["per_view"]) == 4
    assert sum(v["refined"]["add_pct"] < 10 for v in summary["per_view"]) >= 3
    assert main(["demo", "-o", str(out)]) == 2      # refuses to overwrite without --overwrite


def test_refine_cli_on_a_generated_bop_scene(tiny_bop, tmp_path, capsys):
    from mirefine.data.results import read_results
    from mirefine.eval.metrics import add

    models_dir, scene_dir, sc = tiny_bop
    out = tmp_path / "res.csv"
    args = ["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--views", "3",
            "--strategy", "random", "--seed", "0", "-o", str(out), "--quiet"]
    assert main(args) == 0
    rows = read_results(out)
    assert sorted(r.im_id for r in rows) == list(range(6)) and all(r.scene_id == 3 for r in rows)
    report = json.loads(out.with_suffix(".json").read_text())
    assert len(report["groups"]) == 2
    g = report["groups"][0]
    assert set(g) >= {"im_ids", "ref_im_id", "ref_scores", "loss_init", "loss_final", "iterations", "time_s", "views",
                      "start", "start_rank", "kept_start", "agreement_start", "agreement_refined"}
    for g in report["groups"]:          # the start is written exactly when it agreed better than the refined pose
        assert g["kept_start"] == (g["agreement_start"] > g["agreement_refined"])
    assert all((g["start"] == "joint") == isinstance(g["start_rank"], int) for g in report["groups"])
    assert {v["status"] for g in report["groups"] for v in g["views"]} <= {"used", "pnp_failed", "dropped_wrong"}
    good = sum(add(r.R, r.t, sc.gt_poses[r.im_id][:3, :3], sc.gt_poses[r.im_id][:3, 3],
                   sc.model.vertices) < 0.1 * sc.model.diameter for r in rows)
    assert good >= 5
    assert all(0 <= r.score <= 1 for r in rows)
    # one time per image, the group's time shared by its images
    assert len({round(r.time, 6) for r in rows}) <= 2
    assert main(args) == 2 and "already exists" in capsys.readouterr().err
    # the paper's protocol without extrinsics gives the same camera motion here (synthetic truth)
    out2 = tmp_path / "res_gt.csv"
    assert main(args[:-3] + ["-o", str(out2), "--relative-poses", "gt", "--quiet"]) == 0
    assert len(read_results(out2)) == 6
    out3 = tmp_path / "res_some.csv"                      # only some images
    assert main(args[:-3] + ["-o", str(out3), "--im-ids", "1", "4", "5", "4", "--quiet"]) == 0   # each image once
    assert sorted(r.im_id for r in read_results(out3)) == [1, 4, 5]
    assert main(args[:-3] + ["-o", str(tmp_path / "r4.csv"), "--im-ids", "1", "99", "--quiet"]) == 2
    assert "im_id 99 is not in" in capsys.readouterr().err


def test_results_json_says_when_the_safeguard_wrote_the_start(tiny_bop, tmp_path):
    """Started at the truth with a step far too large, the descent leaves it; the safeguard
    writes the start, and results.json says so."""
    from mirefine.data.results import PoseEstimate, read_results, write_results

    models_dir, scene_dir, sc = tiny_bop
    init = write_results(tmp_path / "init.csv", [PoseEstimate(3, i, 1, 1.0, sc.gt_poses[i][:3, :3],
                                                              sc.gt_poses[i][:3, 3], 0.1) for i in range(6)])
    out = tmp_path / "res.csv"
    assert main(["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--views", "3",
                 "--init", str(init), "--no-joint-init", "--lr-trans", "2", "--lr-rot", "2", "--iters", "5",
                 "-o", str(out), "--quiet"]) == 0
    groups = json.loads(out.with_suffix(".json").read_text())["groups"]
    assert all(g["kept_start"] and g["agreement_start"] > g["agreement_refined"] for g in groups)
    for r in read_results(out):                    # the written poses are the starts: the truth here
        np.testing.assert_allclose(r.t, sc.gt_poses[r.im_id][:3, 3], atol=1e-6)


def test_refine_cli_init_from_csv_and_noise(tiny_bop, tmp_path):
    from mirefine.data.results import PoseEstimate, read_results, write_results

    models_dir, scene_dir, sc = tiny_bop
    init = tmp_path / "init.csv"
    write_results(init, [PoseEstimate(3, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3] + [3, -2, 5], 0.1)
                         for i in range(6)])
    out = tmp_path / "res.csv"
    assert main(["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--views", "2",
                 "--init", str(init), "--rel-noise-rot", "2", "--rel-noise-trans", "0.05", "-o", str(out),
                 "--quiet"]) == 0
    assert len(read_results(out)) == 6


def test_refine_cli_errors_name_the_input(tiny_bop, tmp_path, capsys):
    models_dir, scene_dir, _ = tiny_bop
    base = ["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--views", "2", "--quiet"]
    assert main(base + ["--obj-id", "99", "-o", str(tmp_path / "a.csv")]) == 2
    assert "unknown obj_id 99" in capsys.readouterr().err
    assert main(base + ["--obj-id", "1", "--pred", str(tmp_path / "nope"), "-o", str(tmp_path / "b.csv")]) == 2
    assert "prediction folder not found" in capsys.readouterr().err
    assert main(base + ["--obj-id", "1", "-o", str(tmp_path / "c.txt")]) == 2
    assert "expected a .csv" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(base + ["--obj-id", "1", "--backend", "opengl", "-o", str(tmp_path / "d.csv")])
    assert "invalid choice: 'opengl'" in capsys.readouterr().err
    assert main(base + ["--obj-id", "1", "--crop-size", "7", "-o", str(tmp_path / "e.csv")]) == 2
    assert "--crop-size must be an integer >= 8, got 7" in capsys.readouterr().err


def test_console_script_help():
    done = subprocess.run([sys.executable, "-m", "mirefine.cli", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "render" in done.stdout and "demo" in done.stdout


def test_threads_before_or_after_the_subcommand():
    from mirefine.cli import build_parser

    parser = build_parser()
    base = ["eval", "--models", "m", "--scene", "s", "--results", "r.csv"]
    assert parser.parse_args(base).threads is None
    assert parser.parse_args(["--threads", "2", *base]).threads == 2
    assert parser.parse_args([*base, "--threads", "3"]).threads == 3
