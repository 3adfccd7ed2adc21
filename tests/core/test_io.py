"""mirefine.core.io: output paths that refuse input folders and create nothing when checked, and
damaged ``.npz`` files named in one line."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.core.io import check_output_path, load_npz, make_dir


# ------------------------------------------------------------------------------ io
def test_output_paths_refuse_input_folders_and_create_nothing_when_checked(tmp_path):
    images = tmp_path / "rgb"
    images.mkdir()
    (images / "000000.png").write_bytes(b"a photo")
    with pytest.raises(InputError, match=r"inside the input folder .*rgb; refusing to write among the inputs"):
        check_output_path(images / "000000.png", overwrite=True, inputs=[images], what="--output")
    with pytest.raises(InputError, match=r"--output .*000000.png is also an input"):
        check_output_path(images / "000000.png", overwrite=True, inputs=[images / "000000.png"], what="--output")
    with pytest.raises(InputError, match=r"--output .*x.csv: .*000000.png is a file, not a folder"):
        check_output_path(images / "000000.png" / "x.csv", what="--output")
    with pytest.raises(InputError, match=r"out .*000000.png is a file; expected a folder"):
        make_dir(images / "000000.png", "out")
    deep = tmp_path / "a" / "b" / "c.csv"
    assert check_output_path(deep) == deep and not (tmp_path / "a").exists()      # checking makes no folder
    assert make_dir(tmp_path / "a" / "b").is_dir()
    assert (images / "000000.png").read_bytes() == b"a photo"


def test_damaged_npz_files_get_one_line_errors_naming_them(tmp_path):
    good = tmp_path / "good.npz"
    np.savez(good, nocs=np.zeros((2, 2, 3)), mask=np.zeros((2, 2), bool))
    assert set(load_npz(good, "prediction file", required=("nocs", "mask"))) == {"nocs", "mask"}
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    text = tmp_path / "text.npz"
    text.write_text("not an archive\n")
    bare = tmp_path / "bare.npy"
    np.save(bare, np.zeros(3))
    for path, message in ((truncated, r"truncated.npz: (not a readable prediction file|prediction file is damaged)"),
                          (text, r"text.npz: not a readable prediction file \(expected a .npz archive of arrays\)$"),
                          (bare, r"bare.npy: not a prediction file: a single .npy array"),
                          (tmp_path / "none.npz", r"prediction file not found: .*none.npz")):
        with pytest.raises(InputError, match=message):
            load_npz(path, "prediction file", required=("nocs", "mask"))
    with pytest.raises(InputError, match=r"good.npz: missing array 'cand' \(a prediction file holds nocs, cand"):
        load_npz(good, "prediction file", required=("nocs", "cand"))
