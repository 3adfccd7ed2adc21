"""``mirefine eval`` (mirefine.cli.evaluate): the truth scores perfectly and a shifted pose does not,
BOP's visibility rule, and the refusals to write over its inputs."""
from __future__ import annotations

import json
import shutil

from mirefine.cli import main
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.results import PoseEstimate, write_results


def test_eval_ground_truth_is_perfect_and_shifted_is_not(lmo_dir, lmo_small, tmp_path, capsys):
    _, scene_dir = lmo_small
    scene = BopScene(scene_dir)
    exact, shifted = [], []
    for im_id, recs in scene.gt.items():
        for g in recs:
            T = g.model_to_camera
            exact.append(PoseEstimate(2, im_id, g.obj_id, 1.0, T[:3, :3], T[:3, 3], 0.1))
            shifted.append(PoseEstimate(2, im_id, g.obj_id, 1.0, T[:3, :3], T[:3, 3] + [0, 0, 30.0], 0.1))
    a, b = write_results(tmp_path / "exact.csv", exact), write_results(tmp_path / "shifted.csv", shifted)
    summary, errors, plot = tmp_path / "s.json", tmp_path / "e.csv", tmp_path / "p.png"
    assert main(["eval", "--models", str(lmo_dir / "models_eval"), "--scene", str(scene_dir), "--results", str(a), str(b),
                 "--errors", str(errors), "-o", str(summary), "--plot", str(plot)]) == 0
    text = capsys.readouterr().out
    assert "no depth images" in text and "AR_MSSD" in text
    doc = json.loads(summary.read_text())
    ex, sh = doc["results"][str(a)]["mean"], doc["results"][str(b)]["mean"]
    assert ex["add_pct"] == 100.0 and ex["ar_mssd"] == 1.0 and ex["ar_mspd"] == 1.0 and ex["ar"] is None
    assert sh["add_pct"] < 60 and sh["ar_mssd"] < 0.7
    rows = (tmp_path / "e_exact.csv").read_text().splitlines()
    assert rows[0] == "scene_id,im_id,obj_id,add,adi,mssd,mspd,re_deg,te_mm" and len(rows) > 10
    assert plot.stat().st_size > 0


def test_targets_below_the_visibility_minimum_are_left_out(lmo_dir, tmp_path, capsys):
    """BOP 2019 leaves out targets less than 10% visible: LM-O image 119's eggbox is 2.5% visible."""
    from mirefine.eval.scores import compute_errors

    scene_dir = lmo_dir / "test" / "000002"
    scene, models = BopScene(scene_dir), BopModels(lmo_dir / "models_eval")
    assert scene.gt_of(10)[119].visib_fract < 0.1 <= scene.gt_of(10)[124].visib_fract
    g = scene.gt_of(10)[124]
    est = [PoseEstimate(2, 124, 10, 1.0, g.model_to_camera[:3, :3], g.model_to_camera[:3, 3])]
    targets = [{"scene_id": 2, "im_id": i, "obj_id": 10, "inst_count": 1} for i in (119, 124)]
    assert [(r.im_id, r.has_estimate) for r in compute_errors(models, scene, est, targets)] == [(124, True)]
    kept = compute_errors(models, scene, est, targets, visib_gt_min=0.0)
    assert [(r.im_id, r.has_estimate) for r in kept] == [(119, False), (124, True)]
    res, tfile = write_results(tmp_path / "r.csv", est), tmp_path / "targets.json"
    tfile.write_text(json.dumps(targets))
    base = ["eval", "--models", str(lmo_dir / "models_eval"), "--scene", str(scene_dir), "--results", str(res),
            "--targets", str(tfile)]
    assert main(base) == 0
    out = capsys.readouterr().out
    assert "1 target(s) less than 0.1 visible" in out and "im 119 obj 10" in out and "1 targets" in out
    assert main(base + ["--visib-gt-min", "0"]) == 0
    assert "2 targets" in capsys.readouterr().out
    assert main(base + ["--visib-gt-min", "1.5"]) == 2
    assert "--visib-gt-min must be in [0, 1]" in capsys.readouterr().err


def test_eval_never_writes_over_its_results_and_says_when_nothing_matches(tiny_bop, tmp_path, capsys):
    from mirefine.data.results import PoseEstimate, write_results

    models_dir, scene_dir, sc = tiny_bop
    res = tmp_path / "res.csv"
    write_results(res, [PoseEstimate(3, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3], 0.1)
                        for i in range(6)])
    kept = res.read_bytes()
    base = ["eval", "--models", str(models_dir), "--scene", str(scene_dir), "--results", str(res), "--overwrite"]
    for flag in ("-o", "--errors", "--plot"):
        assert main(base + [flag, str(res)]) == 2
        assert "is also an input" in capsys.readouterr().err
    assert res.read_bytes() == kept
    other = tmp_path / "other_scene.csv"
    write_results(other, [PoseEstimate(7, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3], 0.1)
                          for i in range(6)])
    assert main(base[:-3] + ["--results", str(other)]) == 0
    out = capsys.readouterr().out
    assert "holds no estimate for any target of scene 3" in out and "scene(s) [7]" in out
    assert "AR_VSD" in out and "0.000" not in out.split("AR_VSD")[1].splitlines()[0]      # n/a without depth
    twin = tmp_path / "twin" / "res.csv"                # same file name: one errors file for both
    twin.parent.mkdir()
    shutil.copy(res, twin)
    assert main(base[:-1] + ["--results", str(res), str(twin), "--errors", str(tmp_path / "e.csv"), "--overwrite"]) == 2
    assert "would share one errors file" in capsys.readouterr().err and not list(tmp_path.glob("e_*.csv"))
    assert main(base[:-1] + ["--results", str(res), str(twin)]) == 0
    header = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("object"))
    assert str(res) in header and str(twin) in header          # the two columns named apart
    header_only = tmp_path / "header.csv"
    header_only.write_text(res.read_text().splitlines()[0] + "\n")
    assert main(base[:-3] + ["--results", str(header_only)]) == 2
    assert "header.csv: no estimate in the results file" in capsys.readouterr().err
    empty = tmp_path / "targets.json"
    empty.write_text("[]")
    assert main(base[:-1] + ["--targets", str(empty)]) == 2
    assert "nothing to evaluate: no target of scene 3 is left" in capsys.readouterr().err


def test_eval_on_a_subset_of_images_says_what_it_scores(tiny_bop, tmp_path, capsys):
    """Estimates of some images only: without --im-ids the others' targets count as failures and the
    note says how many; with --im-ids only those images are scored; an estimate of an image the
    scene does not hold is reported, not silently dropped."""
    models_dir, scene_dir, sc = tiny_bop
    right = [PoseEstimate(3, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3], 0.1) for i in (1, 2)]
    stray = PoseEstimate(3, 77, 1, 1.0, sc.gt_poses[0][:3, :3], sc.gt_poses[0][:3, 3], 0.1)
    res = write_results(tmp_path / "some.csv", right + [stray])
    base = ["eval", "--models", str(models_dir), "--scene", str(scene_dir), "--results", str(res), "--visib-gt-min", "0"]
    assert main(base) == 0
    out = capsys.readouterr().out
    assert "4 of 6 target(s) have no estimate and count as failures" in out and "--im-ids" in out
    assert "not scored: im 77" in out
    assert "33.3" in out                                       # 2 of 6 right
    assert main(base + ["--im-ids", "1", "2"]) == 0
    out = capsys.readouterr().out
    assert "scene 3: 2 targets" in out and "100.0" in out and "have no estimate" not in out
    assert main(base + ["--im-ids", "1", "99"]) == 2
    assert "--im-ids [99]: not in" in capsys.readouterr().err
