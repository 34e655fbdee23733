"""The biaxial app as a subprocess: outputs, flags and errors."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from taichidem.record import SUMMARY_FIELDS, read_history

ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")


def run_app(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "taichidem.apps.biaxial", *args], capture_output=True,
                          text=True, timeout=timeout, env=ENV)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("biaxial")
    res = run_app("--preset", "tiny", "--edges", "5", "0", "--max-strain", "0.01", "--strain-rate", "2",
                  "--out", str(out), "--quiet")
    return res, out


@pytest.mark.slow
def test_tiny_run_writes_everything(tiny_run):
    """A tiny run (n = 5 and discs) exits 0 and writes summary.json with every DESIGN §7 field,
    a history.csv per sample with monotonic eps_a, and the four figures."""
    res, out = tiny_run
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert [s["id"] for s in summary["samples"]] == ["S-n5", "S-4"]
    for s in summary["samples"]:
        for f in SUMMARY_FIELDS:
            assert f in s, f
        h = read_history(out / s["id"] / "history.csv")
        assert h["eps_a"].size >= 5
        assert np.all(np.diff(h["eps_a"]) > 0)
        assert h["eps_a"][-1] >= 0.01 - 1e-9
    for name in ("fig5a_q_vs_eps_a.png", "fig5b_eps_v_vs_eps_a.png", "fig6a_peak_q.png", "fig6b_peak_phi.png"):
        assert (out / name).stat().st_size > 1000
    assert "peak q" in res.stdout and "summary:" in res.stdout


@pytest.mark.parametrize("args, word", [
    (["--edges", "2"], "--edges"), (["--strain-rate", "-1"], "--strain-rate"),
    (["--max-strain", "2"], "--max-strain"), (["--element-size", "0"], "--element-size"),
    (["--preset", "huge"], "--preset"), (["--bogus"], "unrecognized")])
def test_bad_flags_exit_2(args, word, tmp_path):
    """Bad flags stop before any work with exit code 2 and a message naming the flag; the output
    folder is not touched."""
    res = run_app(*args, "--out", str(tmp_path / "o"), timeout=60)
    assert res.returncode == 2
    assert word in res.stderr
    assert not (tmp_path / "o").exists()


def test_help_explains_flags():
    """--help lists every flag with its explanation."""
    res = run_app("--help", timeout=60)
    assert res.returncode == 0
    for flag in ("--edges", "--preset", "--strain-rate", "--max-strain", "--element-size", "--seed", "--out", "--arch"):
        assert flag in res.stdout
