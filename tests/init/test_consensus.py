"""mirefine.init.consensus: the robust multi-view consensus of single-view hypotheses (medoid by
agreement, symmetric frames, the average of the inliers), recovered from seeded hypotheses."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.core.rotations import axis_angle_to_matrix, random_direction
from mirefine.eval.metrics import add
from mirefine.init.consensus import distance_points, pose_distances, robust_consensus


def _about_centre(R, centre, shift=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(centre) - R @ np.asarray(centre) + np.asarray(shift)
    return T


def _noisy(rng, T, centre, deg, mm) -> np.ndarray:
    """``T`` moved by ``deg`` degrees about a random axis through the centre and ``mm`` sideways."""
    R = axis_angle_to_matrix(random_direction(rng) * np.deg2rad(deg))
    return T @ _about_centre(R, centre, random_direction(rng) * mm)


def _truth():
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix([0.3, -0.2, 0.5])
    T[:3, 3] = [20.0, -10.0, 800.0]
    return T


def test_distance_is_add_and_is_zero_across_a_symmetry(default_model):
    m = default_model
    rng = np.random.default_rng(0)
    A, B = _truth(), _noisy(rng, _truth(), m.center, 4.0, 3.0)
    pts = distance_points(m.vertices, max_points=10 ** 6)
    d, _ = pose_distances(np.stack([A, B]), pts)
    assert d[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert d[0, 1] == pytest.approx(add(A[:3, :3], A[:3, 3], B[:3, :3], B[:3, 3], m.vertices), rel=1e-9)
    S = np.stack([np.eye(4), _about_centre(axis_angle_to_matrix([0, 0, np.pi]), m.center)])   # 180 deg about z
    d_sym, which = pose_distances(np.stack([A @ S[1], A]), pts, S)
    assert d_sym[0, 1] == pytest.approx(0.0, abs=1e-9) and which[0, 1] == 1
    d_plain, _ = pose_distances(np.stack([A @ S[1], A]), pts)
    assert d_plain[0, 1] > 0.3 * m.diameter                                   # a flip is far without the symmetry


def test_the_right_hypotheses_outvote_a_wrong_one_and_are_averaged(default_model):
    m = default_model
    rng = np.random.default_rng(1)
    truth = _truth()
    right = {k: _noisy(rng, truth, m.center, 2.0, 0.02 * m.diameter) for k in (0, 2, 3)}
    wrong = _noisy(rng, truth, m.center, 60.0, 0.5 * m.diameter)
    hyps = {0: right[0], 1: wrong, 2: right[2], 3: right[3]}
    c = robust_consensus(hyps, m.vertices, m.diameter, centre=m.center)
    assert c.medoid in (0, 2, 3) and set(c.inliers) == {0, 2, 3} and c.support == 3
    assert [cl.members for cl in c.clusters][1] == (1,)                       # the wrong one: a cluster of its own
    err = add(c.pose[:3, :3], c.pose[:3, 3], truth[:3, :3], truth[:3, 3], m.vertices)
    assert err < 0.02 * m.diameter                                            # averaging the right ones
    assert err < min(add(P[:3, :3], P[:3, 3], truth[:3, :3], truth[:3, 3], m.vertices) for P in right.values())
    assert c.record()["clusters"] == [3, 1] and c.record()["hypotheses"] == 4


def test_symmetric_frames_with_view_0_wrong_give_the_right_consensus(default_model):
    # Right hypotheses of a symmetric object in different symmetric frames, the first one wrong:
    # aligned to view 0's frame (the earlier consensus) they averaged to a pose between the frames.
    m = default_model
    rng = np.random.default_rng(2)
    S = np.stack([np.eye(4), _about_centre(axis_angle_to_matrix([0, 0, np.pi]), m.center)])
    truth = _truth()
    hyps = {0: _noisy(rng, truth, m.center, 70.0, 0.4 * m.diameter),
            1: _noisy(rng, truth, m.center, 2.0, 2.0),
            2: _noisy(rng, truth, m.center, 2.0, 2.0) @ S[1],
            3: _noisy(rng, truth, m.center, 2.0, 2.0) @ S[1],
            4: _noisy(rng, truth, m.center, 2.0, 2.0)}
    c = robust_consensus(hyps, m.vertices, m.diameter, symmetries=S, centre=m.center)
    assert set(c.inliers) == {1, 2, 3, 4}
    frame = c.aligned[c.medoid]
    err = min(add((c.pose @ s)[:3, :3], (c.pose @ s)[:3, 3], truth[:3, :3], truth[:3, 3], m.vertices) for s in S)
    assert err < 0.03 * m.diameter
    for k in c.inliers:                                    # every inlier in the medoid's symmetric frame
        assert np.linalg.norm(c.aligned[k][:3, :3] - frame[:3, :3]) < 0.2


def test_no_two_agree_keeps_the_medoid_alone_by_the_smallest_summed_distance(default_model):
    m = default_model
    truth = _truth()
    shifts = [0.0, 0.3, 0.75, 1.5]                   # diameters along x: no pair within 0.1 d
    hyps = [truth @ _about_centre(np.eye(3), m.center, [s * m.diameter, 0, 0]) for s in shifts]
    c = robust_consensus(hyps, m.vertices, m.diameter, centre=m.center)
    assert c.support == 1 and len(c.clusters) == 4
    sums = c.distances.sum(1)
    assert c.medoid == int(np.argmin(sums)) == 1
    np.testing.assert_array_equal(c.pose, hyps[1])                             # the hypothesis itself


def test_a_single_hypothesis_is_its_own_consensus(default_model):
    T = _truth()
    c = robust_consensus({"a": T}, default_model.vertices, default_model.diameter)
    np.testing.assert_array_equal(c.pose, T)
    assert c.medoid == "a" and c.support == 1


def test_bad_hypotheses_are_refused_by_name(default_model):
    m = default_model
    with pytest.raises(InputError, match="no hypotheses"):
        robust_consensus({}, m.vertices, m.diameter)
    bad = _truth()
    bad[0, 3] = np.nan
    with pytest.raises(InputError, match=r"not finite: \[7\]"):
        robust_consensus({3: _truth(), 7: bad}, m.vertices, m.diameter)
    with pytest.raises(InputError, match="threshold must be a fraction of the diameter > 0"):
        robust_consensus([_truth()], m.vertices, m.diameter, threshold=0.0)
    with pytest.raises(InputError, match="diameter must be > 0"):
        robust_consensus([_truth()], m.vertices, float("nan"))


def test_reprojection_fusion_fixes_each_views_depth_by_the_others(default_model):
    # Starts right to a pixel across each camera's line of sight but 10% of the diameter off in
    # depth: their 3D mean keeps part of every depth error, matching their projections removes it.
    from mirefine.core.geometry import Intrinsics, look_at
    from mirefine.init.consensus import reprojection_fusion

    m = default_model
    rng = np.random.default_rng(4)
    K = Intrinsics(572.0, 573.0, 320.0, 240.0, 640, 480)
    truth = np.eye(4)
    truth[:3, 3] = -m.center
    eyes = [[0, -1000, 300], [900, -400, 400], [-800, -600, 350], [200, 900, 500]]
    w2c = {k: look_at(e, (0, 0, 0), up=(0, 0, 1)) for k, e in enumerate(eyes)}
    hyps = {}
    for k, W in w2c.items():
        T = W @ truth
        c = T[:3, :3] @ m.center + T[:3, 3]
        shift = np.array([0.0, 0.0, rng.choice([-1, 1]) * 0.1 * m.diameter])    # along the camera's z
        T = _about_centre(axis_angle_to_matrix(random_direction(rng) * np.deg2rad(0.5)), c, shift) @ T
        hyps[k] = np.linalg.inv(W) @ T
    c = robust_consensus(hyps, m.vertices, m.diameter, centre=m.center, threshold=0.2)
    assert c.support == 4
    fused = reprojection_fusion(c.clusters[0], {k: K.matrix for k in w2c}, w2c, m.vertices, m.center)
    err_mean = add(c.pose[:3, :3], c.pose[:3, 3], truth[:3, :3], truth[:3, 3], m.vertices)
    err_fused = add(fused[:3, :3], fused[:3, 3], truth[:3, :3], truth[:3, 3], m.vertices)
    assert err_mean > 0.02 * m.diameter
    assert err_fused < 0.01 * m.diameter and err_fused < 0.3 * err_mean
    lone = robust_consensus({0: hyps[0]}, m.vertices, m.diameter)
    np.testing.assert_array_equal(reprojection_fusion(lone.clusters[0], {0: K.matrix}, w2c, m.vertices), hyps[0])
