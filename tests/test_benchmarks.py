"""The benchmark scripts run as ``python -m benchmarks.NAME``: the autolabel folds' combined JSON, and
a refused ``--work`` folder."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import autolabel_fold, fold_row

REPO = Path(__file__).resolve().parent.parent


def test_the_script_writes_the_combined_json(tmp_path):
    a = autolabel_fold("A", [1, 2], [3, 4], {"1": fold_row(10, 40.0, 50.0, 100.0)}, {"1": fold_row(10, 50.0, 60.0, 100.0)})
    b = autolabel_fold("B", [3, 4], [1, 2], {"1": fold_row(30, 20.0, 10.0, 50.0)}, {"1": fold_row(30, 20.0, 20.0, 50.0)})
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    out = tmp_path / "folds.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks.autolabel_folds", str(tmp_path / "a.json"),
                          str(tmp_path / "b.json"), "--out", str(out)], capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    assert doc["mean_before"]["DR4"] == pytest.approx(20.0)
    assert doc["mean_after"]["DR4"] == pytest.approx((6 + 6) / 40 * 100)
    assert "ape" in res.stdout


def test_autolabel_benchmark_refuses_a_work_folder_labeled_on_the_other_split(lmo_dir, tmp_path):
    """A kept --work run of split A, re-used with --label-split B, would be scored on the very
    frames it fine-tuned on."""
    from mirefine.data.bop import BopScene
    from mirefine.pipelines.autolabel import declared_split

    split_a, _ = declared_split(BopScene(lmo_dir / "test" / "000002").im_ids, 0.5)
    work = tmp_path / "al_A"
    work.mkdir()
    (work / "autolabel.json").write_text(json.dumps({"im_ids": split_a}))
    done = subprocess.run([sys.executable, "-m", "benchmarks.autolabel_lmo", "--lmo", str(lmo_dir),
                           "--checkpoint", str(REPO / "checkpoints" / "lmo.pt"), "--work", str(work),
                           "--label-split", "B", "--out", str(tmp_path / "out.json")],
                          capture_output=True, text=True, timeout=300, cwd=REPO)
    assert done.returncode != 0 and "would score frames it trained on" in done.stderr, done.stderr[-2000:]
    assert not (tmp_path / "out.json").exists()
