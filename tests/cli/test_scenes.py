"""``mirefine render`` (mirefine.cli.scenes): full-size renders, decimation, refusals, and errors that
name the argument."""
import numpy as np
import pytest

from mirefine.cli import main
from mirefine.models.object_model import DEFAULT_OBJECT_DIR


def render_args(out, *extra):
    return ["render", str(MESH), "--units", "mm", "--K", K, "--size", "640x480", "--R", R,
            "--t", "10 -5 400", "-o", str(out), *extra]


MESH = next(DEFAULT_OBJECT_DIR.glob("*.ply"))


K = "572.41 573.57 325.26 242.05"


R = "1 0 0 0 -1 0 0 0 -1"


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


def test_render_draws_a_picture_on_request(tmp_path, capsys):
    import cv2

    out, png = tmp_path / "r.npz", tmp_path / "r.png"
    assert main(render_args(out, "--png", str(png))) == 0
    assert f"wrote {png}: NOCS | depth" in capsys.readouterr().out
    picture = cv2.imread(str(png))[..., ::-1]
    mask = np.load(out)["mask"]
    assert picture.shape == (480, 2 * 640 + 4, 3)
    np.testing.assert_array_equal(picture[:, :640].any(-1), mask)          # NOCS: the object, black around it
    np.testing.assert_array_equal(picture[:, 644:].any(-1), mask)          # depth likewise
    assert main(render_args(tmp_path / "s.npz", "--png", str(tmp_path / "s.jpg"))) == 2
    assert "--png" in capsys.readouterr().err and not (tmp_path / "s.npz").exists()


def test_render_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "r.npz"
    out.write_bytes(b"keep me")
    assert main(render_args(out)) == 2
    assert "already exists; add --overwrite to replace it" in capsys.readouterr().err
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


def test_render_accepts_a_rotation_copied_from_the_dataset(lmo_dir, tmp_path, capsys):
    """LM-O's stored rotations are up to 2e-3 from orthonormal (image 110's ape: 2.2e-4): render takes
    them as the BOP reader does, projected onto the nearest rotation, and says so."""
    import json

    rec = next(r for r in json.loads((lmo_dir / "test" / "000002" / "scene_gt.json").read_text())["110"]
               if r["obj_id"] == 1)
    R = np.array(rec["cam_R_m2c"]).reshape(3, 3)
    assert np.abs(R.T @ R - np.eye(3)).max() > 1e-4                       # refused before
    out = tmp_path / "ape.npz"
    assert main(["render", str(lmo_dir / "models" / "obj_000001.ply"), "--K", K, "--size", "640x480",
                 "--R", " ".join(map(str, rec["cam_R_m2c"])), "--t", " ".join(map(str, rec["cam_t_m2c"])),
                 "--faces", "500", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "note: --R is" in text and "nearest rotation" in text
    with np.load(out) as d:
        assert d["mask"].sum() > 500


def test_render_refuses_an_image_too_large_before_any_work(tmp_path, capsys):
    args = render_args(tmp_path / "r.npz")
    args[args.index("--size") + 1] = "100000x100000"
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--size 100000x100000" in err and "too large to render" in err and "Traceback" not in err
    assert not (tmp_path / "r.npz").exists()
