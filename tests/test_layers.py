"""The package's layers: data flows scene -> sample -> engine -> protocol -> record -> show ->
studies -> apps, and a lower layer never imports a higher one (not even inside a function)."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "taichidem"
# rank of each top-level part of the package; paper.py (the paper's numbers) and presets.py (the
# boxes the apps offer, from the paper's numbers) may be read by all,
# the package root (the public API) and the benchmark entry point sit above everything
LAYERS = {"paper": 0, "presets": 0, "scene": 1, "sample": 2, "engine": 3, "measure": 4, "protocol": 4,
          "record": 5, "show": 6,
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


# ---------------------------------------------------------------------------------------------
# Imports inside functions: only those that defer a heavy library or break a cycle
# ---------------------------------------------------------------------------------------------
#: libraries slow to import (Taichi, matplotlib, scipy) or optional (the extras)
HEAVY = {"taichi", "matplotlib", "scipy", "distributed", "meshio"}


def _lazy_names(tree) -> dict:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "_NAMES" for t in node.targets):
            return ast.literal_eval(node.value)
    return {}


def _is_type_checking(node) -> bool:
    return isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING"


class _Graph:
    """The package's import graph, statically: what importing a module loads."""

    def __init__(self):
        self.files = {_module_name(p): p for p in FILES}
        self.trees = {m: ast.parse(p.read_text(), str(p)) for m, p in self.files.items()}
        self.lazy = {m: _lazy_names(t) for m, t in self.trees.items()}
        self._closure = {}

    def targets(self, module: str, node) -> set:
        """Modules an import statement loads: taichidem modules, or an external package."""
        if isinstance(node, ast.Import):
            out = set()
            for a in node.names:
                parts = a.name.split(".")
                out |= {".".join(parts[:k]) for k in range(1, len(parts) + 1)} if parts[0] == "taichidem" \
                    else {parts[0]}
            return out
        base = node.module or ""
        if node.level:
            parts = (module if self.files[module].name == "__init__.py" else module.rpartition(".")[0]).split(".")
            base = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))
        if not base.startswith("taichidem"):
            return {base.split(".")[0]}
        parts = base.split(".")
        out = {".".join(parts[:k]) for k in range(1, len(parts) + 1)}
        for a in node.names:
            lazy = self.lazy.get(base, {}).get(a.name)
            out.add(f"{base}.{a.name}" if f"{base}.{a.name}" in self.files
                    else (lazy if lazy and lazy.startswith("taichidem") else f"{base}.{lazy}") if lazy else base)
        return {m for m in out if m in self.files or not m.startswith("taichidem")}

    def module_level(self, nodes):
        for node in nodes:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                yield node
            elif isinstance(node, ast.If) and not _is_type_checking(node):
                yield from self.module_level(node.body + node.orelse)
            elif isinstance(node, ast.Try):
                yield from self.module_level(node.body + node.orelse + node.finalbody
                                             + [s for h in node.handlers for s in h.body])

    def closure(self, module: str) -> set:
        if module not in self._closure:
            seen, todo = set(), [module]
            while todo:
                m = todo.pop()
                if m not in seen:
                    seen.add(m)
                    if m in self.files:
                        for node in self.module_level(self.trees[m].body):
                            todo.extend(self.targets(m, node))
            self._closure[module] = seen
        return self._closure[module]

    def inside_functions(self, module: str):
        """Imports in a function body, not under a try (optional or platform modules)."""
        def walk(node, inside):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    if inside:
                        yield child
                elif not (_is_type_checking(child) or isinstance(child, ast.Try)):
                    yield from walk(child, inside or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)))
        yield from walk(self.trees[module], False)


def test_imports_inside_functions_defer_a_heavy_library_or_break_a_cycle():
    """An import inside a function is there for a reason: it loads a heavy or optional library
    (HEAVY) that importing its module does not, or its module imports this one (a cycle);
    any other belongs at the top of the module (docs/contributing.md)."""
    g = _Graph()
    movable = []
    for module in g.files:
        mine = g.closure(module) & HEAVY
        for node in g.inside_functions(module):
            targets = g.targets(module, node)
            brings = set().union(*(g.closure(t) & HEAVY if t in g.files else {t} & HEAVY for t in targets))
            cycle = any(t in g.files and module in g.closure(t) for t in targets)
            if not (brings - mine or cycle):
                movable.append(f"{g.files[module].relative_to(PACKAGE.parent)}:{node.lineno} {ast.unparse(node)}")
    assert not movable, "move to the top of the module:\n" + "\n".join(movable)


def test_the_import_graph_sees_taichi_where_it_is():
    """The rule above rests on the static graph: it finds Taichi behind the step and not behind
    the scene layer or the public package root (which loads its names lazily)."""
    g = _Graph()
    assert "taichi" in g.closure("taichidem.engine.step")
    assert "taichi" in g.closure("taichidem.protocol.biaxial")
    assert not g.closure("taichidem.scene") & HEAVY and not g.closure("taichidem") & HEAVY
