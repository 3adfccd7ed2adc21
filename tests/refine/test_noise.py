"""mirefine.refine.noise: relative-pose noise has the paper's statistics and leaves the reference
exact."""
import numpy as np
import pytest

from mirefine.core.geometry import look_at
from mirefine.eval.metrics import rotation_error_deg
from mirefine.refine.noise import perturb_extrinsics


def ring(n=12):
    """Cameras on a circle around the origin: frame i at azimuth 30 i degrees."""
    eyes = [500 * np.array([np.cos(a), np.sin(a), 0.3]) for a in np.radians(np.arange(n) * 360.0 / n)]
    return np.stack([look_at(e, np.zeros(3), up=(0, 0, 1)) for e in eyes])


def test_noise_statistics_and_reference_kept():
    rng = np.random.default_rng(0)
    T = np.repeat(ring(1), 2000, axis=0)
    centre = np.zeros(3)
    noisy = perturb_extrinsics(T, 5.0, 0.10, 100.0, centre, rng, keep=(0,))
    np.testing.assert_array_equal(noisy[0], T[0])
    # the object's centre moves by the translation noise only (rotation is about the centre)
    moved = np.array([(n @ np.r_[centre, 1])[:3] - (t @ np.r_[centre, 1])[:3] for n, t in zip(noisy[1:], T[1:])])
    assert moved.std(0) == pytest.approx(np.full(3, 0.10 * 100.0 / 3), rel=0.1)
    angles = np.array([rotation_error_deg(n[:3, :3], t[:3, :3]) for n, t in zip(noisy[1:], T[1:])])
    # three N(0, 5 deg) axis angles: the total angle's RMS is about 5 sqrt(3) deg
    assert np.sqrt((angles ** 2).mean()) == pytest.approx(5.0 * np.sqrt(3), rel=0.1)
