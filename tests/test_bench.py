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
def test_compare_fast_math_reports_both_modes_and_their_ratio():
    """Both modes in child processes on the patches the first one kept; the JSON records the
    conditions (CPU, fast math off for the default, precision, threads)."""
    from taichidem.engine.runtime import cpu_info
    doc = _bench("--compare-fast-math", "--rounds", "1", *SMALL)
    cond = doc["conditions"]
    assert doc["rounds"] == 1 and cond["fast_math"] is False and cond["cpu"] == cpu_info()
    assert cond["precision"] == "f64" and cond["threads"] == 1
    (case,) = doc["cases"]
    off, on = case["reproducible_disc_steps_per_s"], case["fast_math_disc_steps_per_s"]
    assert off > 0 and on > 0 and case["ratio"] == pytest.approx(off / on)
    assert case["reproducible_runs"] == [off] and case["fast_math_runs"] == [on]


@pytest.mark.slow
def test_compare_step_checks_reports_both_builds():
    """The step with and without its own checks, side by side: each child says which it ran."""
    doc = _bench("--compare-step-checks", "--rounds", "1", *SMALL)
    assert doc["compared"] == ["checked", "unchecked"]
    (case,) = doc["cases"]
    a, b = case["checked_disc_steps_per_s"], case["unchecked_disc_steps_per_s"]
    assert a > 0 and b > 0 and case["ratio"] == pytest.approx(a / b)
    assert case["checked_runs"] == [a] and case["unchecked_runs"] == [b]


@pytest.mark.slow
def test_no_step_checks_is_said_in_the_json():
    doc = _bench("--no-step-checks", *SMALL)
    assert doc["step_checks"] is False
