"""View grouping and relative-pose noise."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.core.geometry import look_at
from mirefine.eval.metrics import rotation_error_deg
from mirefine.refine.grouping import group_views, viewing_directions
from mirefine.refine.noise import perturb_extrinsics


def ring(n=12):
    """Cameras on a circle around the origin: frame i at azimuth 30 i degrees."""
    eyes = [500 * np.array([np.cos(a), np.sin(a), 0.3]) for a in np.radians(np.arange(n) * 360.0 / n)]
    return np.stack([look_at(e, np.zeros(3), up=(0, 0, 1)) for e in eyes])


def test_groups_partition_the_frames_with_a_smaller_last_group():
    for strategy in ("closest", "random", "furthest"):
        groups = group_views(ring(10), 4, strategy, seed=1)
        assert sorted(i for g in groups for i in g) == list(range(10))
        assert sorted(len(g) for g in groups) == [2, 4, 4]


def test_closest_groups_are_tighter_than_furthest():
    T = ring(12)
    d = viewing_directions(T)
    angle = np.degrees(np.arccos(np.clip(d @ d.T, -1, 1)))

    def spread(groups):
        return np.mean([max(angle[a, b] for a in g for b in g) for g in groups if len(g) > 1])

    close, far = group_views(T, 3, "closest", 0), group_views(T, 3, "furthest", 0)
    assert spread(close) < spread(group_views(T, 3, "random", 0)) <= spread(far) + 1e-9
    first = close[0]                              # the first group: the anchor and its 2 neighbours
    assert max(angle[first[0], i] for i in first) <= 2 * angle[0, 1] + 1e-6


def test_grouping_is_seeded_and_checks_arguments():
    assert group_views(ring(), 2, "random", 5) == group_views(ring(), 2, "random", 5)
    with pytest.raises(InputError, match="strategy must be one of"):
        group_views(ring(), 2, "nearest")
    with pytest.raises(InputError, match="group size must be a positive integer"):
        group_views(ring(), 0)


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
