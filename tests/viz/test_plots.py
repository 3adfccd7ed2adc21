"""mirefine.viz.plots: plots written as PNG files, atomically, without global pyplot state."""
import cv2
import numpy as np

from mirefine.viz.plots import plot_bars, plot_lines


def test_line_and_bar_plots_are_png_files(tmp_path):
    lines = plot_lines(tmp_path / "loss.png", {"loss": [3.0, 2.0, 1.5], "residual (mm)": [9.0, 4.0, 2.0]}, "iteration",
                       "a title")
    bars = plot_bars(tmp_path / "bars.png", {"A": {"ape": 50.0, "can": 20.0}, "B": {"ape": 60.0}}, "success (%)", "t")
    for path in (lines, bars):
        img = cv2.imread(str(path))
        assert img is not None and img.shape[0] > 100 and img.std() > 0
    assert img.shape[1] > img.shape[0]                 # the bars: wider than high
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bars.png", "loss.png"]   # no temporary files left


def test_plots_leave_pyplot_alone(tmp_path):
    import matplotlib

    before = matplotlib.get_backend()
    plot_lines(tmp_path / "x.png", {"y": np.arange(3.0)}, "x", "t")
    assert matplotlib.get_backend() == before
