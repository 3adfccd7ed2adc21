"""mirefine.refine.grouping: groups partition the frames, closest groups are tighter than furthest,
seeded and checked."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.core.geometry import look_at
from mirefine.refine.grouping import group_views, viewing_directions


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
