"""mirefine.models.ply: a PLY's body must hold what its header declares; damage is named in words."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.models import load_model
from mirefine.models.object_model import DEFAULT_OBJECT_DIR
from mirefine.models.ply import check_ply

ASCII = """ply
format ascii 1.0
element vertex 4
property float x
property float y
property float z
element face 2
property list uchar int vertex_indices
end_header
0 0 0
10 0 0
0 10 0
0 0 10
3 0 1 2
3 0 1 3
"""


def test_a_whole_file_passes_and_loads(tmp_path):
    path = tmp_path / "t.ply"
    path.write_text(ASCII)
    check_ply(path)
    check_ply(next(DEFAULT_OBJECT_DIR.glob("*.ply")))                      # binary little endian
    assert len(load_model(path).faces) == 2


def test_a_truncated_ascii_ply_is_refused_with_the_counts(tmp_path, lmo_dir):
    """LM-O's ape with 3,000 face lines cut: trimesh alone loads 8,678 of the 11,678 faces."""
    lines = (lmo_dir / "models" / "obj_000001.ply").read_text().splitlines(keepends=True)
    cut = tmp_path / "obj_000001.ply"
    cut.write_text("".join(lines[:-3000]))
    with pytest.raises(InputError, match=r"obj_000001.ply: truncated PLY: the header declares 5841 vertices, 11678 "
                                         r"faces \(17519 data lines\), the file holds 14519 \(3000 missing\)"):
        load_model(cut)


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace("3 0 1 3\n", "3 0 1\n"), r"PLY face 1 \(data line 6\) has 3 numbers, its properties take 4"),
    (lambda s: s.replace("0 0 10\n", "0 0\n"), r"PLY vertex 3 \(data line 4\) has 2 numbers, its properties take 3"),
    (lambda s: s + "3 1 2 3\n", r"PLY with 1 data lines more than its header declares"),
    (lambda s: s.replace("element face 2", "element face two"), r"header line 7: expected 'element NAME COUNT'"),
    (lambda s: s.replace("end_header", "end"), r"PLY header without 'end_header'"),
    (lambda s: "solid\n" + s, r"not a PLY file"),
    (lambda s: s.replace("format ascii 1.0", "format ebcdic 1.0"), r"unknown PLY format 'ebcdic'"),
])
def test_damaged_ascii_files_are_named_in_words(tmp_path, edit, message):
    path = tmp_path / "bad.ply"
    path.write_text(edit(ASCII))
    with pytest.raises(InputError, match=r"bad.ply.*" + message):
        load_model(path)


def test_a_truncated_binary_ply_is_refused(tmp_path):
    data = next(DEFAULT_OBJECT_DIR.glob("*.ply")).read_bytes()
    path = tmp_path / "cut.ply"
    path.write_bytes(data[:-500])
    with pytest.raises(InputError, match=r"cut.ply: truncated PLY: the header declares 502 vertices, 1000 faces; the "
                                         r"file ends at face \d+"):
        check_ply(path)
    path.write_bytes(data + np.arange(40, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match=r"cut.ply: PLY with 40 bytes after the elements its header declares"):
        check_ply(path)
