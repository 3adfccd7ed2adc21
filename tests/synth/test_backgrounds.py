"""Synthetic training data: path-traced crops consistent with the renderer, resumable shards."""
import numpy as np
import pytest

from mirefine.core.errors import InputError


@pytest.fixture
def bank(tmp_path):
    import cv2

    from mirefine.synth.backgrounds import build_bank, collect_images

    rng = np.random.default_rng(0)
    folder = tmp_path / "photos" / "nested"
    folder.mkdir(parents=True)
    for k in range(2):
        img = cv2.resize(rng.integers(0, 255, (20, 30, 3), dtype=np.uint8), (300, 200), interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(folder / f"p{k}.jpg"), img)
    (folder / "tiny.png").write_bytes(cv2.imencode(".png", np.zeros((10, 10, 3), np.uint8))[1].tobytes())
    images = collect_images([tmp_path / "photos"])
    assert [p.name for p in images] == ["p0.jpg", "p1.jpg", "tiny.png"]
    skipped = []
    n = build_bank(images, tmp_path / "bank.npz", size=64, per_image=3, log=skipped.append)
    assert n == 6 and "tiny.png" in skipped[0] and "6 patches" in skipped[-1]
    return tmp_path / "bank.npz"


def test_background_bank_textures_and_errors(bank, tmp_path):
    from mirefine.synth.backgrounds import BackgroundBank, build_bank

    b = BackgroundBank.load(bank)
    tex = b.sample(np.random.default_rng(1), 32)
    assert len(b) == 6 and tex.shape == (32, 32, 3) and tex.dtype == np.float32 and 0 < tex.min() and tex.max() < 1
    with pytest.raises(InputError, match="does not exist"):
        BackgroundBank.load(tmp_path / "none.npz")
    np.savez(tmp_path / "bad.npz", pictures=np.zeros((1, 4, 4, 3), np.uint8))
    with pytest.raises(InputError, match="missing array 'images'"):
        BackgroundBank.load(tmp_path / "bad.npz")
    with pytest.raises(InputError, match="no usable background images"):
        build_bank([], tmp_path / "empty.npz")
