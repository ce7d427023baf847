"""The house rules of the package, checked on its source so that they cannot quietly erode:
imports flow one way between layers, no package imports one that imports it back, no module
grows past a size a reader can hold, and CLI functions stay thin (they parse and print)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "slicemap_cli"

#: Each top-level unit of slicemap_cli and its layer: a unit imports only from its own layer or
#: lower ones (cli -> effects -> voxelize/formats/exchange -> scene/grid/slicemap -> gl/io/errors).
LAYERS = {
    "errors": 0, "io": 0, "timings": 0, "gl": 0, "jit": 0, "bounds": 0, "attribute_names": 0,
    "grid": 1, "slicemap": 1, "scene": 1,
    "voxelize": 2, "formats": 2, "exchange": 2, "sdf": 2,
    "effects": 3, "batch": 3,
    "cli": 4,
}

#: Upward imports that are deliberate, with the reason.
ALLOWED_UPWARD = {
    # Slicemap.read / Slicemap.write: the value type's documented file shortcut, imported when called
    ("slicemap", "formats"),
}

#: Modules read whole by a person; shaders and data are not counted.
MAX_MODULE_LINES = 650
MAX_CLI_FUNCTION_LINES = 80


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _dotted(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every slicemap_cli module this file imports, at any depth of the code."""
    tree = ast.parse(path.read_text(), filename=str(path))
    here = _dotted(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("slicemap_cli"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("slicemap_cli"):
                continue
            for alias in node.names:
                # "from . import x": x is a module of that package, or a name its __init__ holds
                sub = PACKAGE.parent.joinpath(*f"{target}.{alias.name}".split("."))
                is_module = sub.with_suffix(".py").is_file() or (sub / "__init__.py").is_file()
                found.add(f"{target}.{alias.name}" if is_module else target)
    return found


def _unit(dotted: str) -> str | None:
    parts = dotted.split(".")
    return parts[1] if len(parts) > 1 else None


def _unit_edges() -> dict[tuple[str, str], list[str]]:
    edges: dict[tuple[str, str], list[str]] = {}
    for path in _modules():
        source = _unit(_dotted(path))
        if source is None:  # slicemap_cli/__init__.py: the public API gathers from every layer
            continue
        for target in map(_unit, _imports(path)):
            if target is not None and target != source:
                edges.setdefault((source, target), []).append(str(path.relative_to(PACKAGE)))
    return edges


def test_every_unit_has_a_layer() -> None:
    units = {_unit(_dotted(p)) for p in _modules()} - {None}
    assert units <= set(LAYERS), f"give these a layer in LAYERS: {sorted(units - set(LAYERS))}"


def test_imports_flow_down_the_layers() -> None:
    upward = {edge: files for edge, files in _unit_edges().items()
              if LAYERS[edge[1]] > LAYERS[edge[0]] and edge not in ALLOWED_UPWARD}
    assert not upward, "imports against the layers: " + "; ".join(
        f"{a} -> {b} ({', '.join(sorted(set(files)))})" for (a, b), files in sorted(upward.items()))


def test_no_import_cycle_between_units() -> None:
    graph: dict[str, set[str]] = {}
    for (a, b) in _unit_edges():
        if (a, b) not in ALLOWED_UPWARD:
            graph.setdefault(a, set()).add(b)

    def cycle_from(start: str) -> list[str] | None:
        stack = [(start, [start])]
        while stack:
            node, trail = stack.pop()
            for nxt in graph.get(node, ()):
                if nxt == start:
                    return trail + [start]
                if nxt not in trail:
                    stack.append((nxt, trail + [nxt]))
        return None

    cycles = [c for c in map(cycle_from, sorted(graph)) if c]
    assert not cycles, f"import cycles: {cycles}"


def test_the_layer_checker_sees_a_violation(tmp_path: Path) -> None:
    """The checks above parse relative imports correctly (an unseen edge would pass them)."""
    edges = _unit_edges()
    assert ("cli", "effects") in edges and ("effects", "grid") in edges


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_module_size(path: Path) -> None:
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_MODULE_LINES, f"{lines} lines: split it along its concerns"


def test_cli_functions_are_thin() -> None:
    long = []
    for path in sorted((PACKAGE / "cli").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = node.body[0]
                body = node.body[1:] if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) else node.body
                if body:
                    length = body[-1].end_lineno - body[0].lineno + 1
                    if length > MAX_CLI_FUNCTION_LINES:
                        long.append(f"{path.name}:{node.name} ({length} lines)")
    assert not long, "CLI functions should parse and print; move the work into the library: " + ", ".join(long)
