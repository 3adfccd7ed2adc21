"""mirefine.eval.overlay: outlines of estimates and ground truth over the real LM-O photos, and
each estimate's caption."""
import numpy as np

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
    import cv2

    drawn = cv2.imread(str(tmp_path / "ov" / "000003.png"))[..., ::-1]
    photo = scene.load_rgb(3)
    assert drawn[:8, :100].mean() < 0.6 * photo[:8, :100].mean()          # the caption's dark band
    other = 1 if g.obj_id != 1 else 5                  # nothing of that object to draw: an error, not "wrote 0"
    assert main(["overlay", "--models", str(lmo_dir / "models_eval"), "--scene", str(scene_dir), "--results", str(res),
                 "--obj-id", str(other), "-o", str(tmp_path / "ov2")]) == 2
    err = capsys.readouterr().err
    assert f"no estimate to draw: the results hold none of scene 2 with obj_id in [{other}]" in err
    assert f"(2, {g.obj_id})" in err and not (tmp_path / "ov2").exists()


def test_a_caption_names_the_object_and_its_error(lmo_dir, lmo_small):
    from mirefine.data.bop import BopModels
    from mirefine.eval.overlay import CORRECT, NEUTRAL, WRONG, estimate_caption
    from mirefine.eval.tables import object_names

    _, scene_dir = lmo_small
    models = BopModels(lmo_dir / "models_eval")
    names = object_names(models.path)
    g = next(g for g in BopScene(scene_dir).gt[3] if g.obj_id == 1)           # the ape: not symmetric
    info, points = models.info[1], models.load(1).vertices
    T = g.model_to_camera

    def caption(shift_mm):
        e = PoseEstimate(2, 3, 1, 1.0, T[:3, :3], T[:3, 3] + [shift_mm, 0, 0], 0.1)
        return estimate_caption(e, g, info, points, names)

    small = 0.05 * info.diameter                       # a pure shift: ADD is the shift itself
    assert caption(small) == (f"1 ape: ADD {100 * small / info.diameter:.1f}% of diameter", CORRECT)
    assert caption(0.2 * info.diameter) == ("1 ape: ADD 20.0% of diameter", WRONG)
    assert caption(0.0)[0] == "1 ape: ADD 0.0% of diameter"
    e = PoseEstimate(2, 3, 1, 1.0, np.eye(3), np.zeros(3), 0.1)
    assert estimate_caption(e, None, info, None, names) == ("1 ape: no ground truth", NEUTRAL)
    sym = next(o for o, i in models.info.items() if i.is_symmetric)          # eggbox, glue: ADD-S
    assert "ADD-S" in estimate_caption(PoseEstimate(2, 3, sym, 1.0, T[:3, :3], T[:3, 3], 0.1), g, models.info[sym],
                                       models.load(sym).vertices, names)[0]
