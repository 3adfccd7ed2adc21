"""mirefine.synth.assets: Laplacian smoothing and marker boards that OpenCV's ArUco detector decodes."""
import numpy as np

from tests.helpers import decoded_markers


def test_laplacian_smooth_keeps_constants_and_removes_vertex_noise():
    from mirefine.synth.assets import laplacian_smooth

    # a ring of 200 vertices: a smooth signal plus per-vertex noise
    n = 200
    edges = np.stack([np.arange(n), (np.arange(n) + 1) % n], 1)
    rng = np.random.default_rng(0)
    smooth = np.sin(np.linspace(0, 2 * np.pi, n, endpoint=False))[:, None]
    noisy = smooth + 0.1 * rng.normal(size=(n, 1))
    out = laplacian_smooth(noisy, edges, 4)
    assert np.abs(out - smooth).std() < 0.5 * np.abs(noisy - smooth).std()
    assert np.allclose(laplacian_smooth(np.full((n, 3), 0.25), edges, 5), 0.25)
    same = laplacian_smooth(noisy, edges, 0)
    assert np.array_equal(same, noisy) and same is not noisy


def test_marker_board_texture_holds_real_markers():
    """The board is a 3 x 3 grid of genuine ArUco markers (OpenCV's detector decodes all 9), dark
    on a light board, seeded."""
    from mirefine.synth.assets import marker_board_texture

    tex = marker_board_texture(np.random.default_rng(4), 256)
    assert tex.shape == (256, 256, 3) and tex.dtype == np.float32 and 0.0 < tex.min() and tex.max() < 1.0
    assert len(decoded_markers(tex)) == 9
    lum = tex.mean(axis=2)
    assert np.quantile(lum, 0.1) < 0.2 and np.quantile(lum, 0.9) > 0.55
    np.testing.assert_array_equal(tex, marker_board_texture(np.random.default_rng(4), 256))
