"""mirefine.data.results: the BOP results CSV round-trips, refuses to overwrite, and names a bad line,
a non-text file or a NaN time."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.core.rotations import random_rotation
from mirefine.data.results import HEADER, PoseEstimate, read_results, write_results


def estimates(n=3):
    rng = np.random.default_rng(0)
    return [PoseEstimate(2, 3 + i // 2, 1 + i, 0.5, random_rotation(rng), rng.normal(size=3) * 100, 0.25 * (i // 2 + 1))
            for i in range(n)]


def test_a_results_csv_that_is_not_text_or_has_a_nan_time_is_named(tmp_path):
    from mirefine.data.results import HEADER, read_results

    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match=r"binary.csv: not a text CSV file \(byte 0 is not UTF-8\)"):
        read_results(binary)
    nan_time = tmp_path / "nan.csv"
    nan_time.write_text(",".join(HEADER) + "\n2,3,1,1.0,1 0 0 0 1 0 0 0 1,0 0 500,nan\n")
    with pytest.raises(InputError, match=r"nan.csv, line 2: non-finite value"):
        read_results(nan_time)


def test_round_trip_in_bop_format(tmp_path):
    path = write_results(tmp_path / "r.csv", estimates())
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(HEADER)
    fields = lines[1].split(",")
    assert len(fields) == 7 and len(fields[4].split()) == 9 and len(fields[5].split()) == 3
    back = read_results(path)
    for a, b in zip(estimates(), back):
        np.testing.assert_allclose(b.R, a.R, atol=1e-8)
        np.testing.assert_allclose(b.t, a.t, atol=1e-6)
        assert (b.scene_id, b.im_id, b.obj_id) == (a.scene_id, a.im_id, a.obj_id)


def test_refuses_to_overwrite(tmp_path):
    path = write_results(tmp_path / "r.csv", estimates())
    with pytest.raises(InputError, match="already exists; pass overwrite=True to replace it"):
        write_results(path, estimates())
    write_results(path, estimates(1), overwrite=True)
    assert len(read_results(path)) == 1


@pytest.mark.parametrize("line, message", [
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,0 0 1", "line 2: 6 columns, expected 7"),
    ("2,x,1,0.5,1 0 0 0 1 0 0 0 1,0 0 1,1", "line 2: scene_id, im_id and obj_id must be integers"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0,0 0 1,1", "line 2, column R: expected 9 numbers"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,0 0,1", "line 2, column t: expected 3 numbers"),
    ("2,3,1,0.5,2 0 0 0 1 0 0 0 1,0 0 1,1", "line 2, column R: R is not orthonormal"),
    ("2,3,1,nan,1 0 0 0 1 0 0 0 1,0 0 1,1", "line 2: non-finite value"),
])
def test_bad_rows_name_the_line(tmp_path, line, message):
    path = tmp_path / "r.csv"
    path.write_text(",".join(HEADER) + "\n" + line + "\n")
    with pytest.raises(InputError, match=message):
        read_results(path)


def test_bad_header_and_inconsistent_times(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("scene_id,im_id,obj_id,R,t\n")
    with pytest.raises(InputError, match="line 1: header is"):
        read_results(path)
    e = estimates(2)
    e[1] = PoseEstimate(e[0].scene_id, e[0].im_id, 9, 0.5, e[0].R, e[0].t, 9.0)
    with pytest.raises(InputError, match="different times"):
        write_results(tmp_path / "t.csv", e)
