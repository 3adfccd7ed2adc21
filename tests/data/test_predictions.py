"""mirefine.data.predictions: prediction files round-trip and validate, with their detection candidates
and heatmap."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.data.predictions import prediction_path, read_prediction, write_prediction


def test_prediction_files_round_trip_and_validate(tmp_path):
    nocs = np.random.default_rng(0).uniform(0, 1, size=(48, 64, 3)).astype(np.float32)
    mask = np.zeros((48, 64), bool)
    mask[10:20, 10:30] = True
    path = prediction_path(tmp_path, 7, 3)
    assert path.name == "000007_000003.npz"
    write_prediction(path, nocs, mask)
    pred = read_prediction(path, image_size=(64, 48))
    np.testing.assert_array_equal(pred.mask, mask)
    with pytest.raises(InputError, match="prediction is 64x48 but the image is 640x480"):
        read_prediction(path, image_size=(640, 480))
    bad = tmp_path / "bad.npz"
    np.savez(bad, nocs=nocs)
    with pytest.raises(InputError, match="bad.npz: missing array 'mask'"):
        read_prediction(bad)
    np.savez(bad, nocs=nocs * 3, mask=mask)
    with pytest.raises(InputError, match=r"field 'nocs' must lie in \[0, 1\]"):
        read_prediction(bad)
    np.savez(bad, nocs=nocs, mask=mask[:10])
    with pytest.raises(InputError, match="field 'mask' has shape"):
        read_prediction(bad)
    with pytest.raises(InputError, match="prediction file not found"):
        read_prediction(tmp_path / "none.npz")


def test_prediction_files_keep_the_other_detection_candidates(tmp_path):
    from mirefine.core.crop import Crop

    rng = np.random.default_rng(1)
    nocs = np.zeros((48, 64, 3), np.float32)
    mask = np.zeros((48, 64), bool)
    crop = Crop(30.5, 4.0, 16.0, 8)                    # 8x8 crop pixels over a 16 px square
    c_mask = np.zeros((8, 8), bool)
    c_mask[2:6, 1:7] = True
    c_nocs = rng.uniform(0, 1, (8, 8, 3)).astype(np.float32)
    path = write_prediction(tmp_path / "c.npz", nocs, mask, [(crop, c_mask, c_nocs)])
    pred = read_prediction(path, image_size=(64, 48))
    assert len(pred.candidate_crops) == 1 and pred.candidate_crops[0][0] == crop
    (full_nocs, full_mask), = pred.candidates()
    assert full_mask.shape == (48, 64) and full_mask.sum() == c_mask.sum() * 4       # 2x2 image px per crop px
    # pasting is the inverse of the crop's nearest-neighbour sampling (float16 storage: 1e-3)
    np.testing.assert_array_equal(crop.sample(full_mask, fill=False), c_mask)
    np.testing.assert_allclose(crop.sample(full_nocs)[c_mask], c_nocs[c_mask], atol=1e-3)
    assert not full_nocs[~full_mask].any()
    bad = tmp_path / "bad.npz"
    np.savez(bad, nocs=nocs, mask=mask, cand_crop=np.zeros((1, 3)), cand_mask=c_mask[None])
    with pytest.raises(InputError, match=r"bad.npz: candidate arrays come together; missing \['cand_nocs'\]"):
        read_prediction(bad)
    np.savez(bad, nocs=nocs, mask=mask, cand_crop=np.zeros((1, 3)), cand_mask=c_mask[None], cand_nocs=c_nocs[None])
    with pytest.raises(InputError, match="cand_crop' needs finite x0, y0 and a side > 0"):
        read_prediction(bad)


def test_prediction_files_keep_the_detection_heatmap(tmp_path):
    nocs = np.zeros((48, 64, 3), np.float32)
    mask = np.zeros((48, 64), bool)
    heat = np.random.default_rng(2).uniform(0, 1, (24, 32)).astype(np.float32)
    pred = read_prediction(write_prediction(tmp_path / "h.npz", nocs, mask, detect_prob=heat))
    assert pred.detect_prob.dtype == np.float32 and pred.detect_prob.shape == (24, 32)
    np.testing.assert_allclose(pred.detect_prob, heat, atol=1e-3)                 # float16 storage
    assert read_prediction(write_prediction(tmp_path / "n.npz", nocs, mask)).detect_prob is None
    bad = tmp_path / "bad.npz"
    np.savez(bad, nocs=nocs, mask=mask, detect_prob=np.full((24, 32), 1.5, np.float16))
    with pytest.raises(InputError, match=r"bad.npz: field 'detect_prob' must hold probabilities in \[0, 1\]"):
        read_prediction(bad)
    with pytest.raises(InputError, match=r"field 'detect_prob' must be a 2D map \(h, w\), got shape \(4,\)"):
        write_prediction(tmp_path / "b2.npz", nocs, mask, detect_prob=np.zeros(4))
