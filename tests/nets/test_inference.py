"""mirefine.nets.inference: seeded input noise, and test-time crop variants that keep an exact network
exact and average out a noisy one."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.data.bop import BopScene


@pytest.fixture
def tiny_scene(tmp_path, default_model, rgb_scene_writer):
    return rgb_scene_writer(tmp_path, default_model, seed=3)


def test_input_noise_is_seeded_and_checked(oracle_net):
    from mirefine.nets.inference import PredictConfig, run_network

    img = np.full((32, 32, 3), 128, np.uint8)
    a = run_network(oracle_net(), img, 1, input_noise=0.03)[1]
    b = run_network(oracle_net(), img, 1, input_noise=0.03)[1]
    clean = run_network(oracle_net(), img, 1)[1]
    assert np.array_equal(a, b)                                               # deterministic
    assert not np.array_equal(a, clean) and np.array_equal(clean, run_network(oracle_net(), img, 1)[1])
    with pytest.raises(InputError, match=r"input_noise must be in \[0, 1\]"):
        PredictConfig(input_noise=-1.0)
    with pytest.raises(InputError, match=r"thresholds must be in \(0, 1\)"):
        PredictConfig(mask_threshold=1.5)


def test_crop_variants_off_is_the_plain_crop_and_on_keeps_an_exact_network_exact(tiny_scene, oracle_net):
    """No variants: exactly :func:`run_network` on the bilinear crop. Variants (scaled and shifted
    crops of the same image) resampled into the crop's pixels: an oracle whose output is a function
    of each pixel's colour gives the same mask and NOCS (up to the bilinear resampling at edges)."""
    from mirefine.core.crop import crop_around_mask
    from mirefine.nets.inference import PredictConfig, predict_crop, run_network

    _, scene_dir, _, sc = tiny_scene
    img = BopScene(scene_dir).load_rgb(0)
    crop = crop_around_mask(sc.gt_mask[0], size=128, margin=0.6)
    plain = predict_crop(oracle_net(), img, crop, 1)
    ref = run_network(oracle_net(), crop.sample_bilinear(img), 1)
    assert np.array_equal(plain[0], ref[0]) and np.array_equal(plain[1], ref[1])
    # the crop itself as its only "variant": resampled onto its own pixel centres, unchanged
    same = predict_crop(oracle_net(), img, crop, 1, PredictConfig(crop_variants=((1.0, 0.0, 0.0),)))
    assert np.allclose(same[0], ref[0], atol=1e-5) and np.abs(same[1] - ref[1])[ref[0] > 0.5].max() < 1e-4
    cfg = PredictConfig(crop_variants=((0.85, 0.0, 0.0), (1.2, 0.0, 0.0), (1.0, 0.08, -0.05)))
    prob, nocs = predict_crop(oracle_net(), img, crop, 1, cfg)
    assert prob.shape == (128, 128) and nocs.shape == (128, 128, 3) and np.isfinite(nocs).all()
    m0, m1 = ref[0] > 0.5, prob > 0.5
    assert (m0 & m1).sum() / (m0 | m1).sum() > 0.97
    both = m0 & m1
    assert np.median(np.abs(nocs[both] - ref[1][both])) < 1.0 / 64            # a quarter of the oracle's 16 bins


def test_crop_variants_average_out_noise_of_the_network(tiny_scene, oracle_net):
    """A network whose NOCS bins are noisy per pixel of its input: averaging 8 variants' bin
    probabilities in the crop's frame brings the NOCS closer to the noiseless oracle's."""
    import torch

    from mirefine.core.crop import crop_around_mask
    from mirefine.nets.inference import PredictConfig, predict_crop, run_network

    class NoisyOracle(oracle_net):
        calls = 0

        def __call__(self, x, obj_ids):
            logits, nocs = super().__call__(x, obj_ids)
            gen = torch.Generator().manual_seed(NoisyOracle.calls)
            NoisyOracle.calls += 1
            return logits, nocs / 20 * 2 + torch.randn(nocs.shape, generator=gen) * 2.0

    _, scene_dir, _, sc = tiny_scene
    img = BopScene(scene_dir).load_rgb(0)
    crop = crop_around_mask(sc.gt_mask[0], size=128, margin=0.6)
    clean_prob, clean = run_network(oracle_net(), crop.sample_bilinear(img), 1)
    inside = clean_prob > 0.5
    single = predict_crop(NoisyOracle(), img, crop, 1)[1]
    cfg = PredictConfig(crop_variants=tuple((s, dx, 0.0) for s in (0.9, 1.0, 1.1) for dx in (-0.03, 0.03))
                        + ((1.0, 0.0, 0.03), (1.0, 0.0, -0.03)))
    averaged = predict_crop(NoisyOracle(), img, crop, 1, cfg)[1]
    err_single = np.abs(single[inside] - clean[inside]).mean()
    err_averaged = np.abs(averaged[inside] - clean[inside]).mean()
    assert err_averaged < 0.6 * err_single, (err_single, err_averaged)


def test_crop_variants_are_checked():
    from mirefine.nets.inference import PredictConfig

    with pytest.raises(InputError, match=r"crop_variants must hold \(scale > 0, dx, dy\) triples"):
        PredictConfig(crop_variants=((0.0, 0.0, 0.0),))
    with pytest.raises(InputError, match=r"crop_variants must hold"):
        PredictConfig(crop_variants=((1.0, 0.0),))
