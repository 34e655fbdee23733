"""Golden runs (taichidem.studies.golden): the stored digests of the reference runs are what
this checkout computes, on whatever x86-64 CPU runs the tests (the same bytes on every CPU,
docs/reproducibility.md). A digest that moves fails here with the case, the key, the value and
the stored value; a change that moves them regenerates them on purpose:

    python -m taichidem.studies.golden --write

and says why in its commit. ``TAICHIDEM_GOLDEN_QEMU=SandyBridge-v1`` (a qemu CPU model) also
runs the check under ``qemu-x86_64`` emulating that CPU (slow: tens of minutes)."""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from taichidem.studies import golden


def _check(prefix=(), cases=(), **extra):
    """Run the golden cases in a subprocess compiled as a user's run is (Taichi's default
    optimisation, not the tests' TI_ADVANCED_OPTIMIZATION=0 of conftest.py) unless ``extra``
    sets it."""
    env = {k: v for k, v in os.environ.items() if k != "TI_ADVANCED_OPTIMIZATION"}
    env.update(TI_SKIP_VERSION_CHECK="ON", **extra)
    proc = subprocess.run([*prefix, sys.executable, "-m", "taichidem.studies.golden",
                           *[a for c in cases for a in ("--case", c)]],
                          capture_output=True, text=True, env=env)
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("golden:")]
    return proc.returncode, proc.stdout, lines, proc.stderr


def test_stored_file_has_every_case():
    stored = json.loads(golden.STORED.read_text())
    assert set(stored) == set(golden.CASES)
    for case in stored.values():
        assert case["sha256"] and all(len(h) == 64 for h in case["sha256"].values())


# two halves of about equal time, so that the test workers run them side by side
HALVES = (("app", "biaxial-4", "sincos"), ("biaxial-6", "biaxial-8", "biaxial-0", "clump-steps", "drum"))


def test_the_halves_hold_every_case():
    assert sorted(c for half in HALVES for c in half) == sorted(golden.CASES)


@pytest.mark.slow
@pytest.mark.parametrize("cases", HALVES, ids=["app-and-squares", "the-rest"])
def test_golden_runs_match_the_stored_digests(cases):
    rc, out, lines, err = _check(cases=cases)
    assert rc == 0, "golden runs moved:\n" + "\n".join(lines or [err[-3000:]])
    assert f"golden: {len(cases)} cases, all match" in out


#: cases also run with the tests' compile setting (conftest.py): a clump sample, the drum's
#: segment walls and re-sort, and the kernels' own sin/cos
QUICK_COMPILE = ("clump-steps", "drum", "sincos")


@pytest.mark.slow
def test_golden_runs_match_with_advanced_optimization_off():
    """The tests compile with Taichi's advanced_optimization off (conftest.py); these cases give
    the stored bytes that way too, so the quick tests run the arithmetic users run."""
    rc, out, lines, err = _check(cases=QUICK_COMPILE, TI_ADVANCED_OPTIMIZATION="0")
    assert rc == 0, "golden runs moved with advanced_optimization off:\n" + "\n".join(lines or [err[-3000:]])
    assert f"golden: {len(QUICK_COMPILE)} cases, all match" in out


@pytest.mark.skipif(not os.environ.get("TAICHIDEM_GOLDEN_QEMU") or not shutil.which("qemu-x86_64"),
                    reason="set TAICHIDEM_GOLDEN_QEMU to a qemu CPU model (and install qemu-user)")
def test_golden_runs_match_on_an_emulated_cpu(tmp_path):
    cpu = os.environ["TAICHIDEM_GOLDEN_QEMU"]
    qemu = ("qemu-x86_64", "-cpu", cpu)
    # a cache of its own: the kernels compiled for the emulated CPU are not this CPU's
    rc, _out, lines, err = _check(qemu, TI_OFFLINE_CACHE_FILE_PATH=str(tmp_path / "cache"),
                                 TAICHIDEM_GOLDEN_PREFIX=" ".join(qemu))
    assert rc == 0, f"golden runs differ under qemu -cpu {cpu}:\n" + "\n".join(lines or [err[-3000:]])


def test_digest_sees_every_bit_name_and_shape():
    a = {"x": np.arange(6, dtype=np.float64)}
    base = golden.digest(a)
    flipped = a["x"].copy()
    flipped.view(np.uint64)[3] ^= np.uint64(1)          # the last bit of one value
    assert golden.digest({"x": flipped}) != base
    assert golden.digest({"y": a["x"]}) != base
    assert golden.digest({"x": a["x"].reshape(2, 3)}) != base
    assert golden.digest({"x": a["x"].copy()}) == base


def test_compare_names_case_key_and_both_values():
    stored = {"c": {"sha256": {"state": "aa"}, "values": {"v": "1.0"}}}
    assert golden.compare(stored, stored) == []
    got = {"c": {"sha256": {"state": "bb"}, "values": {"v": "1.0000000000000002"}}, "d": {}}
    assert golden.compare(stored, got) == ["c: state = bb (stored aa)",
                                           "c: v = 1.0000000000000002 (stored 1.0)",
                                           "d: not in the stored file"]


def test_probe_prints_json_and_the_exact_functions_agree():
    """--probe prints JSON alone: the digests of sin + cos by numpy, by Taichi (libm) and by
    taichidem's exact functions, numpy's and the kernel's being the same bytes."""
    proc = subprocess.run([sys.executable, "-m", "taichidem.studies.golden", "--probe"],
                          capture_output=True, text=True, env=dict(os.environ, TI_SKIP_VERSION_CHECK="ON"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout)
    assert set(got) == {"numpy_sin_cos", "taichi_sin_cos", "exact_numpy", "exact_kernel", "fma_fused", "fast_math"}
    assert got["fma_fused"] == 0 and got["fast_math"] is False  # taichidem never fuses: fast math off
    assert got["exact_numpy"] == got["exact_kernel"]
