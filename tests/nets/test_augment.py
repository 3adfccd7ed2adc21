"""mirefine.nets.augment: cut-outs leave the mask, blur removes pixel speckle, the noise share and
gamma keep the range, settings checked."""
import pytest

from mirefine.core.errors import InputError
from mirefine.nets.augment import augment
from mirefine.nets.train import TrainConfig


def test_augmentation_cuts_the_mask_under_cutouts():
    import torch

    gen = torch.Generator().manual_seed(0)
    x = torch.rand(4, 3, 32, 32)
    m = torch.ones(4, 32, 32, dtype=torch.bool)
    n = torch.rand(4, 32, 32, 3)
    cfg = TrainConfig(cutouts=2, cutout_size=0.5)
    xa, ma, na = augment(x, m, n, cfg, gen)
    assert xa.shape == x.shape and 0 <= float(xa.min()) and float(xa.max()) <= 1
    assert ma.sum() < m.sum() and torch.equal(na, n)
    assert torch.equal(m, torch.ones(4, 32, 32, dtype=torch.bool))       # inputs untouched


def test_blur_removes_pixel_speckle_and_its_settings_are_checked():
    """Full blur must smooth per-pixel speckle (the synthetic crops' tell-tale, see domain_gap)."""
    import torch

    gen = torch.Generator().manual_seed(0)
    speckle = torch.rand(8, 3, 32, 32)
    m = torch.ones(8, 32, 32, dtype=torch.bool)
    n = torch.rand(8, 32, 32, 3)
    quiet = dict(brightness=0.0, contrast=0.0, saturation=0.0, noise_std=0.0, cutouts=0)
    sharp, _, _ = augment(speckle, m, n, TrainConfig(blur_prob=0.0, **quiet), gen)
    soft, _, _ = augment(speckle, m, n, TrainConfig(blur_prob=1.0, blur_sigma=(2.0, 2.0), **quiet), gen)

    def roughness(x):
        return float((x[..., 1:] - x[..., :-1]).abs().mean())

    assert roughness(soft) < 0.2 * roughness(sharp)
    assert abs(float(soft.mean()) - float(speckle.mean())) < 0.02           # blur keeps the mean
    with pytest.raises(InputError, match=r"blur_sigma \(--blur-sigma\) must be \(low, high\)"):
        TrainConfig(blur_sigma=(2.0, 1.0))
    with pytest.raises(InputError, match=r"blur_prob \(--blur-prob\) must be in \[0, 1\]"):
        TrainConfig(blur_prob=1.5)
    with pytest.raises(InputError, match=r"noise_std \(--noise-std\) must be in \[0, 1\]"):
        TrainConfig(noise_std=-0.1)


def test_noise_prob_leaves_clean_crops_clean_and_gamma_keeps_the_range():
    import torch

    gen = torch.Generator().manual_seed(0)
    flat = torch.full((64, 3, 16, 16), 0.5)
    m = torch.ones(64, 16, 16, dtype=torch.bool)
    n = torch.rand(64, 16, 16, 3)
    quiet = dict(brightness=0.0, contrast=0.0, saturation=0.0, blur_prob=0.0, cutouts=0, noise_std=0.05)
    out, _, _ = augment(flat, m, n, TrainConfig(noise_prob=0.5, **quiet), gen)
    rough = (out[..., 1:] - out[..., :-1]).abs().mean((1, 2, 3))
    clean = rough < 1e-6                                                    # constant crops stay constant
    assert 16 < int(clean.sum()) < 48 and float(rough[~clean].min()) > 0.02
    none, _, _ = augment(flat, m, n, TrainConfig(noise_prob=0.0, **quiet), gen)
    assert float((none[..., 1:] - none[..., :-1]).abs().max()) < 1e-6
    ramp = torch.linspace(0, 1, 16).expand(64, 3, 16, 16).contiguous()
    curved, _, _ = augment(ramp, m, n, TrainConfig(gamma=1.0, **dict(quiet, noise_std=0.0)), gen)
    assert 0 <= float(curved.min()) and float(curved.max()) <= 1
    mids = curved[..., 8].mean((1, 2)) / ramp[..., 8].mean((1, 2))            # mid-tones move both ways
    assert float(mids.min()) < 0.8 and float(mids.max()) > 1.2
    with pytest.raises(InputError, match=r"noise_prob \(--noise-prob\) must be in \[0, 1\]"):
        TrainConfig(noise_prob=2.0)
    with pytest.raises(InputError, match=r"gamma \(--gamma\) must be in \[0, 2\]"):
        TrainConfig(gamma=-1.0)
