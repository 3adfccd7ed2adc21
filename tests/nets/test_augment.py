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


QUIET = dict(brightness=0.0, contrast=0.0, saturation=0.0, blur_prob=0.0, noise_std=0.0, cutouts=0)


def _object_crops(B=8, S=32, seed=0):
    """Speckled crops whose centre square is the object; mask and NOCS to match."""
    import torch

    g = torch.Generator().manual_seed(seed)
    x = 0.2 + 0.6 * torch.rand(B, 3, S, S, generator=g)
    m = torch.zeros(B, S, S, dtype=torch.bool)
    m[:, 8:24, 8:24] = True
    n = torch.rand(B, S, S, 3, generator=g)
    return x, m, n


def test_object_look_changes_the_object_only_and_keeps_the_rest_of_the_stream():
    """With every object-look setting on, the background pixels are those of the same seeded run
    with them off (their draws come after the rest), the object's pixels change, mask and NOCS stay."""
    import torch

    x, m, n = _object_crops()
    look = dict(object_hue=60.0, object_saturation=1.0, object_gain=0.3, object_blur_prob=0.5,
                object_highlights=2, object_patches=2)
    plain, m0, _ = augment(x, m, n, TrainConfig(**dict(QUIET, noise_std=0.02)), torch.Generator().manual_seed(3))
    looked, m1, n1 = augment(x, m, n, TrainConfig(**dict(QUIET, noise_std=0.02), **look), torch.Generator().manual_seed(3))
    bg = ~m[:, None].expand_as(x)
    assert torch.equal(plain[bg], looked[bg])
    assert float((plain - looked)[~bg].abs().mean()) > 0.05
    assert torch.equal(m1, m) and torch.equal(n1, n) and torch.equal(m0, m)
    assert 0 <= float(looked.min()) and float(looked.max()) <= 1


def test_object_hue_keeps_the_grey_level_and_turns_the_colour():
    import torch

    x, m, n = _object_crops()
    x = 0.35 + 0.3 * x                             # well inside [0, 1]: no clamping after the rotation
    plain, _, _ = augment(x, m, n, TrainConfig(**QUIET), torch.Generator().manual_seed(0))
    out, _, _ = augment(x, m, n, TrainConfig(**QUIET, object_hue=90.0), torch.Generator().manual_seed(0))
    obj = m[:, None].expand_as(x)
    assert torch.allclose(out.mean(1)[m], plain.mean(1)[m], atol=1e-5)      # grey level kept per pixel
    turned = (out - plain).abs()[obj].view(-1)
    assert float(turned.mean()) > 0.01
    # a half turn's worth of hue on a pure colour: red goes towards cyan, grey stays grey
    from mirefine.nets.augment import _hue_rotation

    R = _hue_rotation(torch.tensor([float(torch.pi)]))[0]
    red = R @ torch.tensor([0.8, 0.2, 0.2])
    assert float(red[0]) < float(red[1]) and torch.allclose(red[1], red[2], atol=1e-6)
    assert torch.allclose(R @ torch.full((3,), 0.4), torch.full((3,), 0.4), atol=1e-6)


def test_object_smoothing_removes_speckle_without_the_background_bleeding_in():
    import torch

    x, m, n = _object_crops()
    x[:, :, ~m[0]] = 0.0                              # a black background around a speckled object
    out, _, _ = augment(x, m, n, TrainConfig(**QUIET, object_blur_prob=1.0), torch.Generator().manual_seed(0))
    obj = x[:, :, 8:24, 8:24]
    smooth = out[:, :, 8:24, 8:24]

    def roughness(t):
        return float((t[..., 1:] - t[..., :-1]).abs().mean())

    assert roughness(smooth) < 0.35 * roughness(obj)
    assert abs(float(smooth.mean()) - float(obj.mean())) < 0.01          # no black pulled in at the edges
    assert float(out[:, :, ~m[0]].abs().max()) == 0.0


def test_object_patches_and_highlights_land_on_the_object():
    import torch

    x, m, n = _object_crops(B=16)
    x = torch.full_like(x, 0.3)
    plain, _, _ = augment(x, m, n, TrainConfig(**QUIET), torch.Generator().manual_seed(1))
    spots, _, _ = augment(x, m, n, TrainConfig(**QUIET, object_highlights=3), torch.Generator().manual_seed(1))
    patched, _, _ = augment(x, m, n, TrainConfig(**QUIET, object_patches=3), torch.Generator().manual_seed(1))
    obj = m[:, None].expand_as(x)
    for out in (spots, patched):
        assert float((out - plain)[~obj].abs().max()) == 0.0
        changed = ((out - plain).abs().amax(1) > 0.02)                        # (B, S, S)
        assert int(changed.flatten(1).any(1).sum()) >= 8                  # most crops got one
    assert float(spots[obj].max()) > 0.6                                  # highlights brighten


def test_object_look_settings_are_checked():
    cases = {"object_hue": (200.0, r"object_hue \(--object-hue\) must be in \[0, 180\] degrees"),
             "object_saturation": (-1.0, r"object_saturation \(--object-saturation\) must be in \[0, 4\]"),
             "object_gain": (1.0, r"object_gain \(--object-gain\) must be in \[0, 1\)"),
             "object_blur_prob": (1.5, r"object_blur_prob \(--object-blur-prob\) must be in \[0, 1\]"),
             "object_patches": (1.5, r"object_patches \(--object-patches\) must be a non-negative integer")}
    for name, (value, message) in cases.items():
        with pytest.raises(InputError, match=message):
            TrainConfig(**{name: value})
