"""mirefine.eval.overlay: outlines of estimates and ground truth over the real LM-O photos."""


from mirefine.cli import main
from mirefine.data.bop import BopScene
from mirefine.data.results import PoseEstimate, write_results


def test_overlay_on_lmo(lmo_dir, lmo_small, tmp_path, capsys):
    _, scene_dir = lmo_small
    scene = BopScene(scene_dir)
    g = scene.gt[3][0]
    T = g.model_to_camera
    res = write_results(tmp_path / "r.csv", [PoseEstimate(2, 3, g.obj_id, 1.0, T[:3, :3], T[:3, 3] + [5, 0, 0], 0.1)])
    assert main(["overlay", "--models", str(lmo_dir / "models_eval"), "--scene", str(scene_dir), "--results", str(res),
                 "-o", str(tmp_path / "ov")]) == 0
    assert (tmp_path / "ov" / "000003.png").stat().st_size > 10000
    other = 1 if g.obj_id != 1 else 5                  # nothing of that object to draw: an error, not "wrote 0"
    assert main(["overlay", "--models", str(lmo_dir / "models_eval"), "--scene", str(scene_dir), "--results", str(res),
                 "--obj-id", str(other), "-o", str(tmp_path / "ov2")]) == 2
    err = capsys.readouterr().err
    assert f"no estimate to draw: the results hold none of scene 2 with obj_id in [{other}]" in err
    assert f"(2, {g.obj_id})" in err and not (tmp_path / "ov2").exists()
