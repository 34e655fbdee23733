"""The benchmark's JSON: one document alone on stdout, with the conditions that decide the
bytes; --compare-fast-math times both arithmetic modes on the same packings."""
import json
import os
import subprocess
import sys

import pytest

ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
SMALL = ["--sizes", "300", "--steps", "20", "--repeats", "1", "--no-startup", "--no-clumps",
         "--mode", "serial", "--threads", "1", "--json"]


def _bench(*args):
    proc = subprocess.run([sys.executable, "-m", "taichidem.bench", *args], capture_output=True,
                          text=True, env=ENV, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)  # JSON alone: anything else on stdout fails here


@pytest.mark.slow
def test_json_records_the_conditions(tmp_path):
    from taichidem.engine.runtime import cpu_info
    doc = _bench(*SMALL, "--tiles", str(tmp_path / "tiles"))
    cond = doc["conditions"]
    assert cond["cpu"] == cpu_info() and cond["fast_math"] is False
    assert cond["precision"] == "f64" and cond["threads"] == 1
    assert doc["cases"][0]["disc_steps_per_s"] > 0
    # the patches are kept; a second process takes them instead of making its own
    made = (tmp_path / "tiles").stat().st_mtime_ns
    again = _bench(*SMALL, "--tiles", str(tmp_path / "tiles"), "--fast-math")
    assert again["conditions"]["fast_math"] is True
    assert (tmp_path / "tiles").stat().st_mtime_ns == made


@pytest.mark.slow
def test_compare_fast_math_reports_both_modes_and_their_ratio():
    doc = _bench("--compare-fast-math", "--rounds", "1", *SMALL)
    assert doc["rounds"] == 1 and doc["conditions"]["fast_math"] is False
    (case,) = doc["cases"]
    off, on = case["reproducible_disc_steps_per_s"], case["fast_math_disc_steps_per_s"]
    assert off > 0 and on > 0 and case["ratio"] == pytest.approx(off / on)
    assert case["reproducible_runs"] == [off] and case["fast_math_runs"] == [on]
