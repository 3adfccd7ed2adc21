"""The notebooks: each ``notebooks/NN_name.py`` (jupytext percent format) is the source of the
``.ipynb`` beside it, which must be current; every code cell of every notebook runs (in order, one
namespace per notebook); each is a valid nbformat 4 file that Jupyter opens without warnings."""
import json
import warnings
from pathlib import Path

import pytest

FOLDER = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(FOLDER.glob("*.ipynb"))
SOURCES = sorted(FOLDER.glob("[0-9]*.py"))


def test_there_are_notebooks():
    assert NOTEBOOKS and [p.stem for p in SOURCES] == [p.stem for p in NOTEBOOKS]


@pytest.mark.parametrize("source", SOURCES, ids=[p.name for p in SOURCES])
def test_notebook_is_current_with_its_source(source):
    jupytext = pytest.importorskip("jupytext")

    expected = jupytext.read(source)
    written = json.loads(source.with_suffix(".ipynb").read_text())
    assert [(c.cell_type, c.source) for c in expected.cells] == \
        [(c["cell_type"], "".join(c["source"])) for c in written["cells"]], \
        f"{source.with_suffix('.ipynb').name} is out of date with {source.name}: run `make notebooks`"
    assert written["metadata"].get("mirefine") == expected.metadata.get("mirefine")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_valid_and_opens_without_warnings(path):
    nbformat = pytest.importorskip("nbformat")

    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # e.g. MissingIDFieldWarning: cells without ids
        notebook = nbformat.read(path, as_version=4)
        nbformat.validate(notebook)
    assert notebook.nbformat == 4 and notebook.nbformat_minor >= 5
    assert all(c.get("outputs", []) == [] for c in notebook.cells)     # committed without outputs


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
