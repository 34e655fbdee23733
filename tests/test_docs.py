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
