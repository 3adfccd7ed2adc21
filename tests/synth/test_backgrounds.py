"""mirefine.synth.backgrounds: the photo bank textures and its errors."""
import numpy as np
import pytest

from mirefine.core.errors import InputError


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
