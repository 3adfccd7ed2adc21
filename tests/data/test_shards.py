"""mirefine.data.shards: the training-crop shard format round-trips, NOCS at 16 bits."""
import numpy as np

from mirefine.data.shards import NOCS_SCALE, load_shard, write_shard


def test_a_shard_round_trips_with_nocs_to_16_bits(tmp_path, rng):
    n, s = 3, 8
    rgb = rng.integers(0, 256, size=(n, s, s, 3), dtype=np.uint8)
    nocs = rng.random((n, s, s, 3)).astype(np.float32)
    mask = rng.random((n, s, s)) > 0.5
    pose = np.stack([np.eye(4)] * n)
    K = np.stack([np.array([[50.0, 0, 3.5], [0, 50.0, 3.5], [0, 0, 1]])] * n)
    path = write_shard(tmp_path / "shard_00000.npz", rgb, nocs, mask, pose, K, obj_id=5)
    back = load_shard(path)
    np.testing.assert_array_equal(back["rgb"], rgb)
    np.testing.assert_array_equal(back["mask"], mask)
    np.testing.assert_allclose(back["nocs"], nocs, atol=0.5 / NOCS_SCALE + 1e-7)
    assert back["nocs"].dtype == np.float32 and int(back["obj_id"]) == 5
    np.testing.assert_array_equal(back["pose"], pose)
    with np.load(path) as raw:                          # stored compact
        assert raw["nocs"].dtype == np.uint16 and raw["rgb"].dtype == np.uint8 and raw["mask"].dtype == bool
    assert not list(tmp_path.glob(".*"))                # no temporary file left beside it


def test_already_scaled_nocs_are_stored_as_given(tmp_path):
    scaled = np.full((1, 2, 2, 3), 1234, np.uint16)
    path = write_shard(tmp_path / "s.npz", np.zeros((1, 2, 2, 3), np.uint8), scaled, np.ones((1, 2, 2), bool),
                       np.eye(4)[None], np.eye(3)[None], 1)
    with np.load(path) as raw:
        np.testing.assert_array_equal(raw["nocs"], scaled)
