"""mirefine.init.correspondence_group: reprojection errors of stacked sub-views, and the MSAC score
that counts each view with its best sub-view, every view alike."""
import numpy as np
import pytest

from mirefine.core.geometry import look_at
from mirefine.init.correspondence_group import CorrespondenceGroup

K = np.array([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]])


def _group(rng, wrong_second_subview=True):
    """Two views; view 1 brings a second sub-view (a candidate) whose 2D points are elsewhere."""
    xyz = rng.uniform(-50, 50, size=(40, 3))
    w2c = [look_at([0, -600, 100], [0, 0, 0], up=(0, 0, 1)), look_at([500, -300, 200], [0, 0, 0], up=(0, 0, 1))]
    pts, uvs, sub = [], [], []
    for s, (T, owner) in enumerate(zip(w2c + [w2c[1]], (0, 1, 1))):
        cam = xyz @ T[:3, :3].T + T[:3, 3]
        uv = np.stack([K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2], K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]], 1)
        if s == 2 and wrong_second_subview:
            uv = uv + 60.0
        pts.append(xyz)
        uvs.append(uv)
        sub.append(np.full(len(xyz), s))
    return CorrespondenceGroup(np.concatenate(pts), np.concatenate(uvs), np.concatenate(sub), np.stack([K] * 3),
                               np.stack(w2c + [w2c[1]]), np.array([0, 1, 1]))


def test_the_true_pose_reprojects_exactly_and_a_moved_one_does_not(rng):
    g = _group(rng)
    e = g.errors(np.eye(4)[None])[0]
    assert np.allclose(e[g.view != 2], 0.0, atol=1e-9) and np.all(e[g.view == 2] > 50)
    moved = np.eye(4)
    moved[:3, 3] = [5.0, 0, 0]
    assert g.errors(moved[None])[0][g.view == 0].min() > 1.0


def test_msac_counts_each_view_with_its_best_sub_view(rng):
    g = _group(rng)
    cost, chosen, support = g.msac(np.stack([np.eye(4)]), thr=8.0)
    assert cost[0] == pytest.approx(0.0, abs=1e-12)
    assert chosen[0].tolist() == [0, 1]                 # view 1 counts with its first (right) sub-view
    np.testing.assert_allclose(support[0], [1.0, 1.0])


def test_a_point_behind_a_camera_is_infinitely_wrong(rng):
    g = _group(rng)
    behind = np.eye(4)
    behind[:3, 3] = [0, -2000.0, 0]                     # the object moved behind the first camera
    e = g.errors(behind[None])[0]
    assert np.isinf(e[g.view == 0]).all()
    per_sub = g.per_subview_mean(((np.minimum(e, 8.0) / 8.0) ** 2)[None])[0]
    assert per_sub[0] == 1.0                             # every point of view 0 costs the cap
    assert g.msac(behind[None], 8.0)[0][0] >= 0.5          # so the two-view mean is at least one half
