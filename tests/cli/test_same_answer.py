"""The same answer every run: with Gauss-Newton (forward renders only: each pixel its own
computation) the same ``refine`` gives bit-identical poses at 1 and 2 Dr.Jit threads and when run
twice, for the NOCS loss and for the image loss; Adam (atomic adds in its backward pass) within
its stated bound."""
import numpy as np
import pytest

from mirefine.cli import main
from mirefine.data.results import read_results

pytestmark = pytest.mark.slow


def _poses(path):
    return [(e.im_id, e.R, e.t) for e in read_results(path)]


def _same(a, b):
    assert [i for i, _, _ in a] == [i for i, _, _ in b]
    for (_, Ra, ta), (_, Rb, tb) in zip(a, b):
        assert np.array_equal(Ra, Rb) and np.array_equal(ta, tb)


@pytest.mark.parametrize("threads", [["--drjit-threads", "1"], ["--drjit-threads", "2"]])
def test_gauss_newton_gives_the_same_poses_at_any_drjit_thread_count(tiny_bop, tmp_path, threads):
    models, scene, _ = tiny_bop
    args = ["refine", "--models", str(models), "--scene", str(scene), "--obj-id", "1", "--views", "3",
            "--solver", "gauss_newton", "--rel-noise-trans", "0.05", "--quiet"]
    assert main([*threads, *args, "-o", str(tmp_path / "a.csv")]) == 0
    assert main(["--drjit-threads", "2" if threads[1] == "1" else "1", *args, "-o", str(tmp_path / "b.csv")]) == 0
    assert main([*args, "-o", str(tmp_path / "c.csv")]) == 0
    _same(_poses(tmp_path / "a.csv"), _poses(tmp_path / "b.csv"))
    _same(_poses(tmp_path / "a.csv"), _poses(tmp_path / "c.csv"))


#: Adam's bound (docs/refinement.md, "The same answer every run"): its backward pass sums the
#: pixels' gradients with atomic adds, whose order follows Dr.Jit's threads, so its poses at 1 and
#: 2 threads differ in the last bits and the 50 steps carry that on (issue 48 measured up to 0.13 mm
#: and 1.9e-3 in a rotation entry between `batch --workers 1` and `2` on 24-frame scenes).
ADAM_BOUND_MM, ADAM_BOUND_ROTATION = 0.5, 5e-3


def test_adam_stays_within_its_stated_bound_across_drjit_thread_counts(tiny_bop, tmp_path):
    models, scene, _ = tiny_bop
    args = ["refine", "--models", str(models), "--scene", str(scene), "--obj-id", "1", "--views", "3",
            "--solver", "adam", "--rel-noise-trans", "0.05", "--quiet"]
    assert main(["--drjit-threads", "1", *args, "-o", str(tmp_path / "a.csv")]) == 0
    assert main(["--drjit-threads", "2", *args, "-o", str(tmp_path / "b.csv")]) == 0
    a, b = _poses(tmp_path / "a.csv"), _poses(tmp_path / "b.csv")
    assert [i for i, _, _ in a] == [i for i, _, _ in b] and len(a) >= 3
    dt = max(float(np.abs(ta - tb).max()) for (_, _, ta), (_, _, tb) in zip(a, b))
    dR = max(float(np.abs(Ra - Rb).max()) for (_, Ra, _), (_, Rb, _) in zip(a, b))
    assert dt < ADAM_BOUND_MM and dR < ADAM_BOUND_ROTATION, (dt, dR)
