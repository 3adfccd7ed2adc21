"""The package's shape: one stage per package, imports only from the same or a lower stage, no
import cycle, no module over 400 lines (docs/conventions.md, "Layout")."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "mirefine"
#: The stages, lowest first: a module may import from its own stage and the ones before it.
STAGES = ("core", "models", "render", "viz", "data", "synth", "init", "nets", "refine", "eval", "report", "pipelines", "cli")
MAX_LINES = 400


def _module(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict:
    return {_module(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(path: Path) -> list:
    """``(line, module)`` of every mirefine import of the file, at any depth (lazy ones included)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: relative import; mirefine imports are absolute"
            names = [node.module] if node.module else []
            if node.module in _MODULES and (PACKAGE.parent / node.module.replace(".", "/")).is_dir():
                names += [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in _MODULES]
            out += [(node.lineno, n) for n in names if n and n.split(".")[0] == "mirefine"]
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "mirefine"]
    return out


_MODULES = _modules()


def _stage(module: str) -> str | None:
    if module == "mirefine.__main__":              # ``python -m mirefine``: the command itself
        return "cli"
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def test_every_module_belongs_to_a_stage():
    strays = [m for m in _MODULES if m != "mirefine" and _stage(m) not in STAGES]
    assert not strays, f"modules outside the stages {STAGES}: {strays}"


def test_imports_run_from_higher_stages_to_lower_ones():
    backward = []
    for module, path in _MODULES.items():
        if module == "mirefine":
            continue
        here = STAGES.index(_stage(module))
        for line, target in _imports(path):
            there = _stage(target)
            if there is not None and STAGES.index(there) > here:
                backward.append(f"{path.relative_to(PACKAGE.parent)}:{line} ({_stage(module)}) imports {target} ({there})")
    assert not backward, "imports from a higher stage:\n" + "\n".join(backward)


def test_no_import_cycle():
    graph = {m: sorted({t for _, t in _imports(p) if t in _MODULES and t != m}) for m, p in _MODULES.items()}
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in graph[m]:
            if state.get(t) == "open":
                pytest.fail("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m)


@pytest.mark.parametrize("module", sorted(_MODULES))
def test_module_is_short(module):
    lines = len(_MODULES[module].read_text().splitlines())
    assert lines <= MAX_LINES, f"{_MODULES[module]} has {lines} lines (at most {MAX_LINES}: split it by concept)"


def test_a_backward_import_is_caught(tmp_path):
    """The check itself: a core module importing the refiner is reported."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from mirefine.refine.refiner import MultiViewRefiner\n")
    assert [t for _, t in _imports(bad)] == ["mirefine.refine.refiner"]
    assert STAGES.index(_stage("mirefine.refine.refiner")) > STAGES.index(_stage("mirefine.core.geometry"))
