"""``mirefine demo``, ``refine`` and ``pipeline`` (mirefine.cli.refine) on generated BOP scenes:
outputs, results.json, refusals and messages."""
import json
import shutil

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.data.predictions import prediction_path, read_prediction


@pytest.fixture
def tiny_scene(tmp_path, default_model, rgb_scene_writer):
    return rgb_scene_writer(tmp_path, default_model, seed=3)


def test_demo_refines_and_writes_pictures(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--iters", "30"]) == 0
    text = capsys.readouterr().out
    assert "ADD < 10% of the diameter" in text and "reference view" in text and "start:" in text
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


def test_refine_with_the_gauss_newton_solver_matches_adam_and_says_so(tiny_bop, tmp_path, capsys):
    """``--solver gauss_newton`` refines the same groups to the same accuracy as Adam, records the
    solver in results.json and warns that Adam's step sizes do not apply to it."""
    from mirefine.data.results import read_results

    models_dir, scene_dir, sc = tiny_bop
    base = ["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--views", "3",
            "--quiet"]
    poses = {}
    for solver in ("adam", "gauss_newton"):
        out = tmp_path / f"{solver}.csv"
        assert main(base + ["--solver", solver, "-o", str(out)]) == 0
        assert json.loads(out.with_suffix(".json").read_text())["config"]["solver"] == solver
        poses[solver] = {r.im_id: r.t for r in read_results(out)}
    for i, t in poses["adam"].items():
        assert np.linalg.norm(poses["gauss_newton"][i] - t) < 0.02 * sc.model.diameter
    capsys.readouterr()
    assert main(base + ["--solver", "gauss_newton", "--lr-rot", "0.05", "-o", str(tmp_path / "w.csv")]) == 0
    assert "--solver gauss_newton does not use them" in capsys.readouterr().err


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


def test_pipeline_cli_end_to_end_and_errors(tiny_scene, tmp_path, capsys, monkeypatch):
    models_dir, scene_dir, ckpt, _ = tiny_scene
    out = tmp_path / "res.csv"
    rc = main(["pipeline", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--checkpoint",
               str(ckpt), "--pred", str(tmp_path / "p"), "--views", "2", "-o", str(out), "--quiet"])
    report = json.loads(out.with_suffix(".json").read_text())
    assert rc == 0 and out.is_file() and report["groups"] and report["config"]["group_detect"]
    assert all("group_detect" in g for g in report["groups"])
    heat = read_prediction(prediction_path(tmp_path / "p", 0, 1)).detect_prob       # kept for the vote
    assert heat is not None and heat.shape == (240, 320) and 0 <= heat.min() and heat.max() <= 1
    # run again into another results file: the recorded predictions are taken as they are
    again = ["pipeline", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--checkpoint",
             str(ckpt), "--pred", str(tmp_path / "p"), "--views", "2", "-o", str(tmp_path / "res2.csv"), "--quiet"]
    capsys.readouterr()
    assert main(again) == 0
    assert "4 kept from an earlier run" in capsys.readouterr().out
    # predictions no run recorded (an older mirefine, or made by hand): say how to refine them instead of a bare "exists"
    (tmp_path / "p" / "predict_000001.json").unlink()
    again[-2] = str(tmp_path / "res3.csv")
    assert main(again) == 2
    err = capsys.readouterr().err
    assert "already holds predictions of obj_id 1" in err and "(4 images" in err
    assert f"--pred {tmp_path / 'p'} --group-detect --checkpoint {ckpt}" in err
    assert not (tmp_path / "res3.csv").exists()
    again[-2] = str(tmp_path / "res2.csv")
    assert main(again + ["--im-ids", "0", "1", "--overwrite"]) == 0            # anew, for two images only
    assert sorted(json.loads((tmp_path / "res2.json").read_text())["groups"][0]["im_ids"]) == [0, 1]
    # the bundled checkpoint is the default; where it is missing (e.g. a copy without it), a clear message
    import mirefine.nets.predict as predict_module

    assert main(["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "-o",
                 str(tmp_path / "q"), "--quiet"]) == 0
    assert len(list((tmp_path / "q").glob("*_000001.npz"))) == 4
    monkeypatch.setattr(predict_module, "BUNDLED_CHECKPOINT", tmp_path / "gone" / "lmo.pt")
    assert main(["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "-o",
                 str(tmp_path / "q2"), "--quiet"]) == 2
    assert "bundled checkpoint" in capsys.readouterr().err
    import shutil

    shutil.rmtree(scene_dir / "rgb")
    assert main(["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--checkpoint",
                 str(ckpt), "-o", str(tmp_path / "r"), "--quiet"]) == 2
    assert "no rgb/ folder" in capsys.readouterr().err
    assert main(["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "7", "--checkpoint",
                 str(ckpt), "--quiet"]) == 2
    assert "unknown obj_id 7" in capsys.readouterr().err


def test_refine_with_the_image_loss_from_another_estimators_poses(tiny_scene, tmp_path, default_model, capsys):
    """``refine --loss image --init START.csv``: no prediction files, the photographs refine the
    starts (each view's ground truth 5 degrees and 6 mm off) to within 3% of the diameter; the loss
    is printed and recorded in results.json with the start contest."""
    from mirefine.data.results import PoseEstimate, read_results, write_results
    from mirefine.eval.metrics import add
    from tests.helpers import perturbed

    models_dir, scene_dir, _, sc = tiny_scene
    shutil.rmtree(scene_dir / "pred")                     # no predictions at all
    rng = np.random.default_rng(0)
    starts = [perturbed(sc.gt_poses[i], default_model, rng, angle=5.0, shift=6.0) for i in range(4)]
    init = write_results(tmp_path / "starts.csv", [PoseEstimate(1, i, 1, 0.5, T[:3, :3], T[:3, 3])
                                                   for i, T in enumerate(starts)])
    out = tmp_path / "res.csv"
    base = ["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--quiet"]
    assert main([*base, "--loss", "image", "--init", str(init), "-o", str(out)]) == 0
    rows = {r.im_id: r for r in read_results(out)}
    d = default_model.diameter
    for i in range(4):
        gt = sc.gt_poses[i]
        assert add(rows[i].R, rows[i].t, gt[:3, :3], gt[:3, 3], default_model.vertices) < 0.03 * d
    doc = json.loads(out.with_suffix(".json").read_text())
    assert doc["loss"] == "image" and doc["config"]["image"]["edge_weight"] == 1.0
    assert doc["groups"][0]["loss"] == "image" and doc["groups"][0]["contest"]["winner"]
    assert 0 <= doc["groups"][0]["contest"]["moved"] < 0.2 and doc["groups"][0]["consensus"]["support"] == 4
    assert "contest won by consensus" in capsys.readouterr().err
    prior = doc["groups"][0]["contest"]["prior"]                # four agreeing starts: the prior holds
    assert prior["views"] == [0, 1, 2, 3] and prior["weight"] == doc["config"]["image"]["prior_weight"]
    assert prior["spread_px"] > 0 and doc["config"]["image"]["prior_precision"] is False
    assert main([*base, "--loss", "image", "--init", str(init), "--image-prior-precision", "--iters", "5",
                 "-o", str(tmp_path / "precise.csv")]) == 0
    doc = json.loads((tmp_path / "precise.json").read_text())
    prior = doc["groups"][0]["contest"]["prior"]
    assert doc["config"]["image"]["prior_precision"] is True
    w, s = doc["config"]["image"]["prior_weight"], doc["config"]["image"]["prior_scale"]
    assert prior["weight"] == pytest.approx(w * min(1.0, (s / prior["spread_px"]) ** 2))
    assert doc["groups"][0]["contest"]["photometric"] is None           # off by default
    assert main([*base, "--loss", "image", "--init", str(init), "--image-photometric", "1", "--iters", "5",
                 "-o", str(tmp_path / "photo.csv")]) == 0
    doc = json.loads((tmp_path / "photo.json").read_text())
    photo = doc["groups"][0]["contest"]["photometric"]
    assert doc["config"]["image"]["photometric_weight"] == 1.0
    assert photo["views"] == [0, 1, 2, 3] and min(photo["points"]) > 100 and all(c >= 0 for c in photo["cost"])
    import trimesh

    plain = tmp_path / "plain_models"                                  # the same mesh without its colours
    shutil.copytree(models_dir, plain)
    mesh = trimesh.load(plain / "obj_000001.ply", process=False)
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(plain / "obj_000001.ply")
    capsys.readouterr()
    assert main(["refine", "--models", str(plain), *base[3:], "--loss", "image", "--init", str(init),
                 "--image-photometric", "1", "--iters", "2", "-o", str(tmp_path / "plain.csv")]) == 0
    assert "obj_000001.ply has no vertex colours" in capsys.readouterr().err
    assert json.loads((tmp_path / "plain.json").read_text())["groups"][0]["contest"]["photometric"] is None

    capsys.readouterr()
    assert main([*base, "--loss", "image", "-o", str(tmp_path / "x.csv")]) == 2
    assert "--loss image needs starting poses: pass --init START.csv" in capsys.readouterr().err
    (tmp_path / "masks").mkdir()
    assert main([*base, "--masks", str(tmp_path / "masks"), "-o", str(tmp_path / "y.csv")]) == 2
    assert "--masks is used only by the image terms" in capsys.readouterr().err
    assert main([*base, "--loss", "image", "--init", str(init), "--masks", str(tmp_path / "none"),
                 "-o", str(tmp_path / "z.csv")]) == 2
    assert "--masks" in capsys.readouterr().err
    assert main(["pipeline", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--loss",
                 "image", "-o", str(tmp_path / "p.csv")]) == 2
    assert "the image loss runs no network" in capsys.readouterr().err
    assert main([*base, "--loss", "image", "--init", str(init), "--image-edge-weight", "-1",
                 "-o", str(tmp_path / "w.csv")]) == 2
    assert "--image-edge-weight must be >= 0, got -1.0" in capsys.readouterr().err


def test_refine_with_loss_auto_uses_the_photographs_and_says_so(tiny_scene, tmp_path, capsys):
    models_dir, scene_dir, _, _ = tiny_scene
    out = tmp_path / "auto.csv"
    assert main(["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--loss", "auto",
                 "--image-weight", "0.5", "--iters", "10", "--image-accept", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "loss: auto" in err and "loss auto: nocs+image in 1 group" in err
    doc = json.loads(out.with_suffix(".json").read_text())
    assert doc["loss"] == "auto" and doc["loss_per_group"] == {"nocs+image": 1}
    assert doc["config"]["image_weight"] == 0.5 and doc["groups"][0]["loss"] == "nocs+image"
    acceptance = doc["groups"][0]["acceptance"]              # the photographs' verdict on the descent
    assert acceptance["accepted"] == (not acceptance["cost_refined"] > acceptance["cost_start"])
    assert doc["groups"][0]["kept_start"] or acceptance["accepted"]
    out = tmp_path / "free.csv"
    assert main(["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--loss", "auto",
                 "--iters", "10", "--no-image-overrule", "-o", str(out)]) == 0
    doc = json.loads(out.with_suffix(".json").read_text())
    assert doc["config"]["image"]["accept"] is False and doc["config"]["image"]["overrule"] is False
    assert doc["groups"][0]["acceptance"] is None                 # neither test ran


def test_consensus_and_filled_views_give_every_image_the_groups_pose(tiny_scene, tmp_path, default_model, capsys):
    """``refine --loss consensus --init START.csv``: no render; a view the estimator gave no pose
    (image 3) gets the group's pose, a wrong start (image 0) is outvoted, an input row of an image
    no group reaches is written unchanged; ``--no-fill-views`` groups only the images with a start."""
    from mirefine.data.results import PoseEstimate, read_results, write_results
    from mirefine.eval.metrics import add
    from tests.helpers import perturbed

    models_dir, scene_dir, _, sc = tiny_scene
    shutil.rmtree(scene_dir / "pred")
    rng = np.random.default_rng(1)
    d = default_model.diameter
    starts = {i: perturbed(sc.gt_poses[i], default_model, rng, angle=1.0, shift=1.0) for i in (1, 2)}
    starts[0] = perturbed(sc.gt_poses[0], default_model, rng, angle=50.0, shift=0.6 * d)      # wrong
    rows = [PoseEstimate(1, i, 1, 0.0, T[:3, :3], T[:3, 3], 0.5) for i, T in starts.items()]
    rows.append(PoseEstimate(1, 99, 1, 0.3, starts[1][:3, :3], starts[1][:3, 3], 0.5))    # no such image
    init = write_results(tmp_path / "starts.csv", rows)
    base = ["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--quiet",
            "--init", str(init)]
    out = tmp_path / "cons.csv"
    capsys.readouterr()
    assert main([*base, "--loss", "consensus", "-o", str(out)]) == 0
    assert "consensus of 2 of 3 start(s) (medoid image" in capsys.readouterr().err          # what won, per group
    got = {r.im_id: r for r in read_results(out)}
    assert sorted(got) == [0, 1, 2, 3, 99]
    for i in range(4):
        gt = sc.gt_poses[i]
        assert add(got[i].R, got[i].t, gt[:3, :3], gt[:3, 3], default_model.vertices) < 0.03 * d
    assert got[99].score == pytest.approx(0.3) and np.allclose(got[99].t, starts[1][:3, 3])     # unchanged
    assert got[1].score == 1.0 and got[0].score == 0.0             # an inlier of the consensus, or not
    doc = json.loads(out.with_suffix(".json").read_text())
    assert doc["carried_over"] == [99]
    cons = doc["groups"][0]["consensus"]
    assert cons["support"] == 2 and sorted(cons["inliers"]) == [1, 2] and cons["clusters"] == [2, 1]
    assert {v["im_id"]: v["status"] for v in doc["groups"][0]["views"]}[3] == "no_prediction"
    capsys.readouterr()
    only = tmp_path / "only.csv"
    assert main([*base, "--loss", "consensus", "--no-fill-views", "-o", str(only)]) == 0
    assert sorted(r.im_id for r in read_results(only)) == [0, 1, 2, 99]
    assert main([*base.__getitem__(slice(0, 8)), "--loss", "consensus", "-o", str(tmp_path / "x.csv")]) == 2
    assert "--loss consensus needs starting poses" in capsys.readouterr().err
