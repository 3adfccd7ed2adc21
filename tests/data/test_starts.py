"""mirefine.data.starts: starting poses from any estimator's BOP results CSV and object masks from
elsewhere."""
import cv2
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.data.starts import object_mask_path, read_object_mask, starting_poses


def test_starting_poses_come_from_a_results_csv_and_bad_ones_are_refused(tiny_bop, tmp_path):
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.results import PoseEstimate, write_results

    models_dir, scene_dir, sc = tiny_bop
    models, scene = BopModels(models_dir), BopScene(scene_dir)
    good = write_results(tmp_path / "good.csv", [PoseEstimate(3, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3])
                                                 for i in range(6)])
    poses = starting_poses(good, models, scene, 1)
    assert sorted(poses) == list(range(6)) and np.allclose(poses[2], sc.gt_poses[2])
    behind = sc.gt_poses[0].copy()
    behind[2, 3] = -behind[2, 3]
    bad = write_results(tmp_path / "bad.csv", [PoseEstimate(3, 0, 1, 1.0, behind[:3, :3], behind[:3, 3])])
    with pytest.raises(InputError, match=r"--init .*bad.csv: 1 of its 1 rows of obj_id 1 are implausible, e.g. the pose of obj_id 1 in image 0 puts the object.s centre"):
        starting_poses(bad, models, scene, 1, what="--init")
    notes = []                            # one implausible row among plausible ones: left out, with a note
    mixed = write_results(tmp_path / "mixed.csv", [PoseEstimate(3, 0, 1, 1.0, behind[:3, :3], behind[:3, 3])] +
                          [PoseEstimate(3, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3]) for i in (1, 2)])
    poses = starting_poses(mixed, models, scene, 1, what="--init", log=notes.append)
    assert sorted(poses) == [1, 2]
    assert len(notes) == 1 and "1 implausible pose(s) of obj_id 1 left out (images [0])" in notes[0]
    many_bad = write_results(tmp_path / "many_bad.csv", [PoseEstimate(3, i, 1, 1.0, behind[:3, :3], behind[:3, 3])
                                                         for i in (0, 1)] +
                             [PoseEstimate(3, 2, 1, 1.0, sc.gt_poses[2][:3, :3], sc.gt_poses[2][:3, 3])])
    with pytest.raises(InputError, match=r"many_bad.csv: 2 of its 3 rows of obj_id 1 are implausible, e.g. the pose"):
        starting_poses(many_bad, models, scene, 1, what="--init")
    with pytest.raises(InputError, match="no pose of obj_id 2 in scene 3"):
        starting_poses(good, models, scene, 2)
    with pytest.raises(InputError, match="expected 'pnp' or an existing BOP results CSV; no such file"):
        starting_poses(tmp_path / "nope.csv", models, scene, 1)


def test_several_rows_for_one_image_keep_the_highest_score_and_say_so(tiny_bop, tmp_path):
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.results import PoseEstimate, write_results

    models_dir, scene_dir, sc = tiny_bop
    models, scene = BopModels(models_dir), BopScene(scene_dir)
    worse = sc.gt_poses[1].copy()
    worse[0, 3] += 30.0
    rows = [PoseEstimate(3, 1, 1, 0.4, worse[:3, :3], worse[:3, 3]),
            PoseEstimate(3, 1, 1, 0.9, sc.gt_poses[1][:3, :3], sc.gt_poses[1][:3, 3]),
            PoseEstimate(3, 1, 1, 0.2, worse[:3, :3], worse[:3, 3]),
            PoseEstimate(3, 2, 1, 0.5, sc.gt_poses[2][:3, :3], sc.gt_poses[2][:3, 3])]
    notes = []
    poses = starting_poses(write_results(tmp_path / "many.csv", rows), models, scene, 1, what="--init", log=notes.append)
    assert sorted(poses) == [1, 2] and np.allclose(poses[1], sc.gt_poses[1])
    assert len(notes) == 1 and "2 more row(s) of obj_id 1" in notes[0] and "highest score" in notes[0]


def test_object_masks_are_read_by_name_and_checked_for_size(tmp_path):
    mask = np.zeros((6, 8), np.uint8)
    mask[2:4, 3:6] = 255
    assert object_mask_path(tmp_path, 12, 5).name == "000012_000005.png"
    cv2.imwrite(str(object_mask_path(tmp_path, 12, 5)), mask)
    got = read_object_mask(tmp_path, 12, 5, (8, 6))
    assert got.dtype == bool and got.sum() == 6
    assert read_object_mask(tmp_path, 13, 5, (8, 6)) is None              # none for that image: no mask
    with pytest.raises(InputError, match=r"000012_000005.png: mask is 8x6 but the scene's images are 640x480"):
        read_object_mask(tmp_path, 12, 5, (640, 480))
    object_mask_path(tmp_path, 14, 5).write_bytes(b"not a png")
    with pytest.raises(InputError, match=r"000014_000005.png: not a readable image"):
        read_object_mask(tmp_path, 14, 5, (8, 6))
