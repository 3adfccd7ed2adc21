"""mirefine.synth.config: SynthConfig names a bad field with its command-line flag."""
from __future__ import annotations

import pytest

from mirefine.core.errors import InputError
from mirefine.synth.config import SynthConfig


@pytest.mark.parametrize("field, value, message", [
    ("smooth_shading", -1, r"smooth_shading \(--smooth-shading\) must be a non-negative integer"),
    ("auto_exposure", (0.0, 1.0), r"auto_exposure \(--auto-exposure\) must be None or \(low, high\)"),
    ("auto_exposure", (0.9, 0.5), r"auto_exposure \(--auto-exposure\) must be None or \(low, high\)"),
    ("table_uv_scale", 0.0, r"table_uv_scale \(--table-uv-scale\) must be positive"),
    ("marker_board", 1.5, r"marker_board \(--marker-board\) must be a share in \[0, 1\]"),
    ("clutter_spread", -0.1, r"clutter_spread \(--clutter-spread\) must be non-negative"),
    ("on_top", 1.2, r"on_top \(--on-top\) must be a share in \[0, 1\]"),
])
def test_synth_config_errors(field, value, message):
    with pytest.raises(InputError, match=message):
        SynthConfig(**{field: value})
