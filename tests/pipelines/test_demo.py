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


def test_the_demo_shows_every_stage_and_the_refinement_does_work(tmp_path):
    """Each view's own PnP, the start (the joint PnP here) and the refined pose, each with its errors:
    in the demo's scenario the start fails the 10% criterion in every view and the refinement passes
    it, and the refined pose is nearer the truth than the start in every view."""
    summary = run_demo(tmp_path / "demo", log=lambda m: None)
    views = summary["per_view"]
    assert all(set(v) >= {"pnp", "start", "refined"} for v in views)
    assert summary["start"] == "joint" and not summary["kept_start"]
    assert all(v["start"]["add_pct"] > 10 > v["refined"]["add_pct"] for v in views), views
    assert summary["success"] == {"pnp": 0, "start": 0, "refined": 4}
    curve = summary["add_history_pct"]
    assert len(curve) == summary["iterations"] and curve[-1] < 0.2 * curve[0]
