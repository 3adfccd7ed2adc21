"""mirefine.nets.group_detect: the multi-view vote recovers the centre through clutter, its
conventions, crops, image cache and errors."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics
from mirefine.nets.group_detect import (
    GroupDetectConfig,
    GroupDetector,
    axes_spread_deg,
    crop_for_box,
    heatmap_intrinsics,
    vote_center,
    vote_centers,
)

K = Intrinsics(fx=572.4, fy=573.6, cx=325.3, cy=242.0, width=640, height=480)


DIAMETER = 100.0


def project(T, X, intr=K):
    c = T[:3, :3] @ X + T[:3, 3]
    return np.array([intr.fx * c[0] / c[2] + intr.cx, intr.fy * c[1] / c[2] + intr.cy]), c[2]


def disc_heatmap(centres_radii, shape=(240, 320), intr=K):
    """A heatmap at ``shape`` of cones: per (image-pixel centre, image radius, peak value), the
    value falls from the peak at the centre as ``1 - (d / r)^2`` to 0 at the radius."""
    h, w = shape
    Kh = heatmap_intrinsics(intr, shape)
    sx = w / intr.width
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    out = np.zeros(shape, np.float32)
    for (u, v), r, val in centres_radii:
        uh, vh = (u + 0.5) * sx - 0.5, (v + 0.5) * sx - 0.5
        assert np.isclose(uh, Kh[0, 0] / intr.fx * (u - intr.cx) + Kh[0, 2])
        out = np.maximum(out, val * np.clip(1 - ((uu - uh) ** 2 + (vv - vh) ** 2) / (r * sx) ** 2, 0, 1))
    return out


def group(seed: int, views: int = 4):
    rng = np.random.default_rng(seed)
    centre = np.array([30.0, -20.0, 50.0])
    cams = []
    for k in range(views):
        az, el, dist = k * 0.5 + rng.uniform(-0.2, 0.2), rng.uniform(0.3, 1.0), rng.uniform(600, 900)
        eye = centre + dist * np.array([np.sin(az) * np.cos(el), -np.sin(el), -np.cos(az) * np.cos(el)])
        cams.append(look_at(eye, centre + rng.normal(0, 40, 3)))
    return centre, np.stack(cams), rng


def look_at(eye, target):
    """World-to-camera (4, 4) of an OpenCV camera at ``eye`` looking at ``target`` (y down)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, -1.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ eye
    return T


def test_heatmap_intrinsics_follow_the_pixel_centre_convention():
    Kh = heatmap_intrinsics(K, (240, 320))
    X = np.array([[12.0, -30.0, 700.0], [-80.0, 55.0, 900.0]])
    for p in X:
        u, v = K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy
        q = Kh @ p
        assert np.allclose(q[:2] / q[2], [(u + 0.5) * 0.5 - 0.5, (v + 0.5) * 0.5 - 0.5], atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vote_recovers_the_centre_through_stronger_single_view_clutter(seed):
    """Each view marks the object (a cone of radius 0.4 of its projected diameter) and one piece
    of clutter that is larger and brighter than the object in that view but lies at an unrelated
    place in every view: the vote lands on the object (within 15% of the diameter laterally and
    10% in depth; the depth samples are 7% apart) and its boxes frame the object in every view."""
    centre, T, rng = group(seed)
    heats = []
    for k in range(len(T)):
        uv, z = project(T[k], centre)
        d_px = K.fx * DIAMETER / z
        clutter = (rng.uniform(80, 560), rng.uniform(80, 400))
        while np.linalg.norm(np.subtract(clutter, uv)) < 2 * d_px:
            clutter = (rng.uniform(80, 560), rng.uniform(80, 400))
        heats.append(disc_heatmap([(uv, 0.4 * d_px, 0.8), (clutter, 0.9 * d_px, 1.0)]))
    det = vote_center(heats, [K] * len(T), T, DIAMETER)
    assert det is not None
    for k in range(len(T)):
        c_true = T[k, :3, :3] @ centre + T[k, :3, 3]
        c_vote = T[k, :3, :3] @ det.center + T[k, :3, 3]
        lateral = np.linalg.norm(c_vote[:2] / c_vote[2] - c_true[:2] / c_true[2]) * c_true[2]
        assert lateral < 0.15 * DIAMETER and abs(c_vote[2] - c_true[2]) < 0.1 * c_true[2]
        uv, z = project(T[k], centre)
        x0, y0, x1, y1 = det.boxes[k]
        assert abs(0.5 * (x0 + x1) - uv[0]) < 0.15 * K.fx * DIAMETER / z
        assert abs((x1 - x0) / (K.fx * DIAMETER / z) - 1) < 0.12         # the box spans the diameter
    assert det.evidence.shape == (len(T),) and np.all(det.evidence > 0.4) and np.isclose(det.score, det.evidence.sum())
    # one view alone prefers its clutter: the group is what finds the object
    alone = vote_center(heats[:1] + [None], [K] * 2, T[:2], DIAMETER, GroupDetectConfig(min_views=1, min_spread_deg=0))
    uv, _ = project(T[0], alone.center)
    assert np.linalg.norm(uv - project(T[0], centre)[0]) > K.fx * DIAMETER / 900


def test_views_from_nearly_one_direction_do_not_vote(oracle_net):
    """With ``min_spread_deg``, four cameras within a few degrees of each other (which cannot
    triangulate) get no vote, and the detector declines the re-crop too; off by default."""
    centre = np.array([0.0, 0.0, 0.0])
    T = np.stack([look_at(np.array([10.0 * k, -400.0, -600.0]), centre) for k in range(4)])
    uv, z = project(T[0], centre)
    heats = [disc_heatmap([(project(T[k], centre)[0], 0.4 * K.fx * DIAMETER / z, 1.0)]) for k in range(4)]
    cfg = GroupDetectConfig(min_spread_deg=30)
    assert axes_spread_deg(T) < 5
    assert vote_center(heats, [K] * 4, T, DIAMETER, cfg) is None
    assert vote_center(heats, [K] * 4, T, DIAMETER) is not None
    det = GroupDetector(oracle_net(), 1, DIAMETER, lambda name: None, cfg)
    assert not det.spread_ok(T) and det.spread_ok(group(0)[1])
    assert GroupDetector(oracle_net(), 1, DIAMETER, lambda name: None).spread_ok(T)
    assert np.isclose(axes_spread_deg(np.stack([np.eye(4), look_at(np.array([0.0, 0, -1]), np.array([1.0, 0, -1]))])), 90)


def test_views_without_a_heatmap_and_empty_heatmaps():
    centre, T, _ = group(4, views=3)
    heats = [disc_heatmap([(project(T[k], centre)[0], 0.4 * K.fx * DIAMETER / project(T[k], centre)[1], 1.0)])
             for k in range(3)]
    det = vote_center([heats[0], None, heats[2]], [K] * 3, T, DIAMETER)
    assert det.evidence[1] == 0 and det.boxes[1] is not None                 # still framed in the view
    uv, z = project(T[1], centre)
    assert abs(0.5 * (det.boxes[1][0] + det.boxes[1][2]) - uv[0]) < 0.1 * K.fx * DIAMETER / z
    assert vote_center([heats[0], None, None], [K] * 3, T, DIAMETER) is None          # min_views 2
    assert vote_center([np.zeros((240, 320))] * 3, [K] * 3, T, DIAMETER) is None       # nothing seeds


def test_crop_for_box_frames_the_diameter_as_training_crops_do():
    crop = crop_for_box((100.0, 50.0, 160.0, 110.0), 0.6, 128)
    assert crop.size == 128 and np.isclose(crop.side, 100.0)
    assert np.isclose(crop.x0 + crop.side / 2, 130.0) and np.isclose(crop.y0 + crop.side / 2, 80.0)


def test_group_detector_predicts_each_views_crop(oracle_net):
    """With the stand-in network that marks bright pixels, the crops around the voted centre
    hold the object in every view, also in a view whose heatmap is missing."""
    centre, T, _ = group(5, views=3)
    images, heats = [], []
    for k in range(3):
        uv, z = project(T[k], centre)
        r = 0.3 * K.fx * DIAMETER / z
        img = np.zeros((480, 640, 3), np.uint8)
        vv, uu = np.mgrid[0:480, 0:640]
        img[(uu - uv[0]) ** 2 + (vv - uv[1]) ** 2 <= r ** 2] = (200, 100, 50)
        images.append(img)
        heats.append(disc_heatmap([(uv, r, 1.0)]))
    found, crops = GroupDetector(oracle_net(), 1, DIAMETER, lambda name: images[name])(
        [0, 1, 2], [heats[0], heats[1], None], [K] * 3, T)
    assert len(found) == 1 and all(len(c) == 1 for c in crops)
    for k, ((crop, mask, nocs),) in enumerate(crops):
        full = crop.paste(mask, 640, 480, fill=False)
        truth = images[k].mean(-1) > 50
        assert (full & truth).sum() / (full | truth).sum() > 0.9
        assert np.allclose(nocs[mask].mean(0), np.array([200, 100, 50]) / 255, atol=0.05)
    with pytest.raises(InputError, match=r"serves objects \[1\], not obj_id 3"):
        GroupDetector(oracle_net(), 3, DIAMETER, lambda name: images[name])


def test_a_static_neighbour_that_wins_the_vote_leaves_the_object_second():
    """A neighbouring object 2.5 diameters away that every view marks more strongly is static
    too, so it wins the vote; with ``hypotheses=3`` the object is the second centre (within 25%
    of the diameter in 3D: the depth samples are 7% apart), and every kept centre is
    ``separation`` diameters from the better ones."""
    centre, T, _ = group(4)
    neighbour = centre + np.array([250.0, 0.0, 0.0])
    heats = []
    for k in range(len(T)):
        (uv, z), (un, zn) = project(T[k], centre), project(T[k], neighbour)
        heats.append(disc_heatmap([(uv, 0.4 * K.fx * DIAMETER / z, 0.8), (un, 0.4 * K.fx * DIAMETER / zn, 1.0)]))
    assert np.linalg.norm(vote_center(heats, [K] * 4, T, DIAMETER).center - neighbour) < 0.25 * DIAMETER
    found = vote_centers(heats, [K] * 4, T, DIAMETER, GroupDetectConfig(hypotheses=3))
    assert 2 <= len(found) <= 3 and found[0].score >= found[1].score
    assert np.linalg.norm(found[0].center - neighbour) < 0.25 * DIAMETER
    assert np.linalg.norm(found[1].center - centre) < 0.25 * DIAMETER
    for a in range(len(found)):
        for b in range(a):
            assert np.linalg.norm(found[a].center - found[b].center) >= DIAMETER
    assert vote_centers([None] * 4, [K] * 4, T, DIAMETER, GroupDetectConfig(hypotheses=3)) == []


def test_bad_input_is_named():
    centre, T, _ = group(6, views=2)
    heat = np.zeros((240, 320))
    with pytest.raises(InputError, match=r"2 heatmaps need 2 intrinsics"):
        vote_center([heat, heat], [K], T, DIAMETER)
    with pytest.raises(InputError, match="diameter must be > 0"):
        vote_center([heat, heat], [K, K], T, -1.0)
    with pytest.raises(InputError, match="heatmap 1 must be a finite 2D map"):
        vote_center([heat, np.full((240, 320), np.nan)], [K, K], T, DIAMETER)
    with pytest.raises(InputError, match=r"seed_threshold must be in \(0, 1\)"):
        GroupDetectConfig(seed_threshold=1.0)
    with pytest.raises(InputError, match="depths must be a positive integer"):
        GroupDetectConfig(depths=0)
    with pytest.raises(InputError, match="crop_fill must be > 0"):
        GroupDetectConfig(crop_fill=0.0)
    with pytest.raises(InputError, match="hypotheses must be a positive integer"):
        GroupDetectConfig(hypotheses=0)
    with pytest.raises(InputError, match="separation must be > 0"):
        GroupDetectConfig(separation=-1.0)
    with pytest.raises(InputError, match=r"min_spread_deg must be in \[0, 180\]"):
        GroupDetectConfig(min_spread_deg=-1.0)


def test_group_detector_reads_each_image_once_for_its_crops(oracle_net):
    centre, T, _ = group(5, views=3)
    reads = []
    img = np.zeros((480, 640, 3), np.uint8)

    def load(name):
        reads.append(name)
        return img

    det = GroupDetector(oracle_net(), 1, DIAMETER, load)
    for name in (0, 1, 2, 0, 1, 2):                                # the vote's crops, then the re-crops
        det.predict_at(name, K, T[name, :3, :3] @ centre + T[name, :3, 3])
    assert reads == [0, 1, 2]
    for name in range(3, 3 + 8):                                   # older images leave the cache
        det.image(name)
    det.image(0)
    assert reads[-1] == 0 and len(reads) == 3 + 8 + 1
