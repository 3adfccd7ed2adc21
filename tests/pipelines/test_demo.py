"""mirefine.pipelines.demo: the demo refines the bundled object and writes its pictures and summary."""
import json

import pytest

from mirefine.core.errors import InputError
from mirefine.pipelines.demo import run_demo
from mirefine.refine import RefineConfig


def test_the_demo_writes_every_output_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "demo"
    summary = run_demo(out, views=2, seed=3, config=RefineConfig(iterations=10), log=lambda m: None)
    names = sorted(p.name for p in out.iterdir())
    assert names == ["loss.png", "predictions.png", "summary.json", "view0_overlay.png", "view1_overlay.png"]
    assert json.loads((out / "summary.json").read_text())["views"] == 2 == summary["views"]
    assert summary["iterations"] <= 10 and len(summary["per_view"]) == 2
    with pytest.raises(InputError, match="already exists"):
        run_demo(out, views=2, seed=3, config=RefineConfig(iterations=10), log=lambda m: None)
