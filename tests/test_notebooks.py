"""Every code cell of every notebook runs (in order, one namespace per notebook)."""
import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, request, monkeypatch):
    notebook = json.loads(path.read_text())
    if "lmo" in notebook["metadata"].get("mirefine", {}).get("needs", []):
        monkeypatch.setenv("MIREFINE_LMO", str(request.getfixturevalue("lmo_dir")))   # skips without the data
    cells = notebook["cells"]
    namespace = {"__name__": "__notebook__"}
    for i, cell in enumerate(cells):
        if cell["cell_type"] != "code":
            continue
        source = "".join(cell["source"])
        try:
            exec(compile(source, f"{path.name}[cell {i}]", "exec"), namespace)
        except Exception as exc:  # report which cell failed
            raise AssertionError(f"{path.name}, cell {i} failed: {exc!r}\n{source}") from exc
