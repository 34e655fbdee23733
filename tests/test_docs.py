"""The Python examples of the README and docs/api.md run as written (in a scratch folder)."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")


def _blocks(name):
    return re.findall(r"```python\n(.*?)```", (ROOT / name).read_text(), re.S)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["README.md", "docs/api.md"])
def test_python_examples_run(name, tmp_path):
    """Every ```python block of the page runs to the end, one after another in one process,
    with exit code 0; the files it says it writes are there."""
    code = "\n".join(_blocks(name))
    assert code, f"{name} has no python example"
    script = tmp_path / "example.py"
    script.write_text(code)
    res = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=ENV, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    for written in re.findall(r'"([\w-]+\.(?:png|npz|gif))"', code):
        assert (tmp_path / written).stat().st_size > 0, written


# ---------------------------------------------------------------------------------------------
# docs/api.md against the docstrings
# ---------------------------------------------------------------------------------------------
REFERENCE_START = "<!-- public names: generated from the docstrings by `python tests/test_docs.py --write` -->"
REFERENCE_END = "<!-- end of public names -->"
GROUPS = [("scene", "A scene as data"), ("sample", "Shapes, clumps, samples"),
          ("engine", "Run: the runtime, the simulation and what it reports"),
          ("measure", "Measures of a state"), ("protocol", "Protocols"),
          ("record", "Files"), ("show", "Pictures"), ("", "The paper")]


def _summary(obj) -> str:
    """The first sentence of an object's own docstring (a value: its type and repr)."""
    import inspect
    if not (inspect.ismodule(obj) or inspect.isclass(obj) or inspect.isroutine(obj)):
        return f"a `{type(obj).__name__}`: `{obj!r}`"
    text = " ".join((inspect.getdoc(obj) or "").split("\n\n")[0].split())
    first = re.split(r"(?<=[a-z\])]\.)\s+(?=[A-Z`])", text, maxsplit=1)[0]
    return first.rstrip(".") + "."


def _public(td, name):
    """The object behind ``td.name``, from the module ``_NAMES`` loads it from (``td.show``
    may resolve to the callable package ``taichidem.show`` once that is imported)."""
    import importlib
    if name == "paper":
        return td.paper
    return getattr(importlib.import_module(td._NAMES[name]), name)


def reference() -> str:
    """The section of docs/api.md that lists every public name with its docstring's summary,
    grouped by the layer that owns it."""
    import taichidem as td
    lines = [REFERENCE_START, ""]
    for layer, title in GROUPS:
        names = [n for n in td.__all__ if n != "__version__"
                 and td._NAMES[n].split(".")[1:2] == ([layer] if layer else [])]
        if names:
            lines += [f"**{title}**", ""]
            lines += [f"- `td.{n}`: {_summary(_public(td, n))}" for n in names]
            lines.append("")
    return "\n".join(lines + [REFERENCE_END])


def test_api_page_lists_every_public_name_as_its_docstring_says():
    """docs/api.md's list of public names is the one the docstrings give (every name of
    ``td.__all__`` once, grouped by layer, with its docstring's first sentence), and every
    ``td.X`` the page's text names is public."""
    import taichidem as td
    page = (ROOT / "docs/api.md").read_text()
    assert REFERENCE_START in page and REFERENCE_END in page, "docs/api.md has no list of public names"
    have = page[page.index(REFERENCE_START):page.index(REFERENCE_END) + len(REFERENCE_END)]
    assert have == reference(), "docs/api.md is out of date: python tests/test_docs.py --write"
    named = set(re.findall(r"\btd\.(\w+)", page))
    assert named <= set(td.__all__), sorted(named - set(td.__all__))


def test_every_public_name_belongs_to_a_group():
    """No public name falls outside the groups of the reference (it would be missing there)."""
    import taichidem as td
    layers = {layer for layer, _ in GROUPS}
    outside = [n for n in td.__all__ if n != "__version__" and
               (td._NAMES[n].split(".")[1] if "." in td._NAMES[n] else "") not in layers]
    assert not outside, outside


if __name__ == "__main__" and "--write" in sys.argv:
    page = (ROOT / "docs/api.md").read_text()
    if REFERENCE_START in page:
        head, rest = page.split(REFERENCE_START, 1)
        page = head + reference() + rest.split(REFERENCE_END, 1)[1]
    else:
        page = page.rstrip("\n") + "\n\n## Every public name\n\n" + reference() + "\n"
    (ROOT / "docs/api.md").write_text(page)
