"""The package's layers: data flows scene -> sample -> engine -> protocol -> record -> show ->
studies -> apps, and a lower layer never imports a higher one (not even inside a function)."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "taichidem"
# rank of each top-level part of the package; paper.py (the paper's numbers) and presets.py (the
# boxes the apps offer, from the paper's numbers) may be read by all,
# the package root (the public API) and the benchmark entry point sit above everything
LAYERS = {"paper": 0, "presets": 0, "scene": 1, "sample": 2, "engine": 3, "protocol": 4, "record": 5, "show": 6,
          "studies": 7, "apps": 8, "bench": 9, "": 9}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, *, top_level_only: bool = False):
    """Absolute taichidem module names imported by the file at ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    nodes = tree.body if top_level_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # "from taichidem.x import y" may import the submodule taichidem.x.y; "from taichidem
            # import paper" imports taichidem.paper, not the root's names
            if module != "taichidem":
                yield module, node.lineno
            for alias in node.names:
                yield f"{module}.{alias.name}", node.lineno


def _layer(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "taichidem":
        return None
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else ""


FILES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer():
    """Every file of the package lies in one of the named layers."""
    for path in FILES:
        assert _layer(_module_name(path)) in LAYERS, path


def test_lower_layers_never_import_higher_ones():
    """No import (module level or inside a function) reaches a higher layer."""
    bad = []
    for path in FILES:
        own = _layer(_module_name(path))
        for module, line in _imports(path):
            target = _layer(module)
            if target is None or target == own:
                continue
            if LAYERS[target] > LAYERS[own]:
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line} ({own or 'root'}) imports "
                           f"{module} ({target or 'root'})")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    """The module-level imports between the package's modules form no cycle."""
    modules = {_module_name(p): p for p in FILES}
    graph = {}
    for name, path in modules.items():
        graph[name] = {m for m, _ in _imports(path, top_level_only=True)
                       if m in modules and m != name and not name.startswith(m + ".")}
    state = {}

    def visit(node, trail):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                pytest.fail("import cycle: " + " -> ".join(trail[trail.index(nxt):] + [nxt])
                            if nxt in trail else f"import cycle through {nxt}")
            if nxt not in state:
                visit(nxt, trail + [nxt])
        state[node] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])


def test_modules_are_small_or_say_why():
    """No module over 500 lines without its reason in its docstring ("Over 500 lines because
    ..."), and every app of the package under 300 lines: an app composes library calls."""
    long = []
    for path in FILES:
        lines = path.read_text().count("\n")
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        if lines > 500 and "Over 500 lines because" not in doc:
            long.append(f"{path.relative_to(PACKAGE.parent)}: {lines} lines, no reason in its docstring")
        if path.parent.name == "apps" and lines >= 300:
            long.append(f"{path.relative_to(PACKAGE.parent)}: an app of {lines} lines (under 300)")
    assert not long, "\n".join(long)
