"""The rolling-resistance study (taichidem.studies.rolling, python -m taichidem.apps.rolling):
the matched mu_r from a table whose answer is known, bad flags refused in one line, and a
tiny study end to end (its JSON and figure)."""
import json
import os
import subprocess
import sys

import pytest

from taichidem.studies import rolling

ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")


def _group(mean, half, n=5):
    iv = dict(n=n, mean=mean, std=half, ci95=[mean - half, mean + half], values=[mean] * n, median=mean)
    return {k: iv for k, _, _ in rolling.VALUES}


def test_matches_interpolate_the_discs_onto_the_clumps():
    """Disc peak q rising linearly 1 -> 2 MPa over mu_r 0 -> 0.5: a clump group at 1.6 MPa
    (+- 0.1) matches at mu_r = 0.3, its interval at [0.25, 0.35]; one above every disc at
    none (NaN)."""
    mus = (0.0, 0.1, 0.3, 0.5)
    table = {rolling.disc_id(m): _group(1e6 * (1 + 2 * m), 0.0) for m in mus}
    table["S-2"] = _group(1.6e6, 0.1e6)
    table["S-1"] = _group(3e6, 0.1e6)
    got = rolling.matches(table, mus, (4, 6))
    q = got["S-2"]["peak_q_Pa"]
    assert q["mu_r"] == pytest.approx(0.3) and q["range"] == pytest.approx([0.25, 0.35])
    assert got["S-1"]["peak_q_Pa"]["mu_r"] != got["S-1"]["peak_q_Pa"]["mu_r"]   # NaN: never reached
    text = rolling.report(table, got, mus)
    assert "S-2: discs match its peak q at mu_r = 0.3 (its 95 % interval: mu_r in [0.25, 0.35])" in text
    assert "S-1: discs match its peak q at mu_r = none up to 0.5 (its 95 % interval: mu_r in [> 0.5, > 0.5])" in text


def run_app(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "taichidem.apps.rolling", *args], capture_output=True,
                          text=True, timeout=timeout, env=ENV)


@pytest.mark.slow
@pytest.mark.parametrize("args, words", [
    (["--mu-r", "-0.1"], ["--mu-r", "[0.0, 10.0]"]),
    (["--shapes", "0"], ["--shapes", "[3, 12]"]),
    (["--seeds", "x"], ["--seeds"]),
    (["--scheduler", "tcp://127.0.0.1:9"], ["scheduler", "cannot be reached"]),
])
def test_bad_flags_are_one_line_and_exit_2(args, words):
    r = run_app(*args, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and all(w in lines[0] for w in words), r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_a_tiny_study_writes_its_table_and_figure(tmp_path):
    """Two disc groups and S-1 at one seed in the tiny box to 1 % strain: every group's
    intervals, the matching lines, rolling.json and a figure."""
    from PIL import Image
    r = run_app("--preset", "tiny", "--seeds", "1", "--mu-r", "0", "0.3", "--shapes", "4",
                "--max-strain", "0.01", "--workers", "2", "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads((tmp_path / "rolling.json").read_text())
    assert set(doc["groups"]) == {"D-mu0", "D-mu0.3", "S-1"}
    assert all(doc["groups"][g]["peak_q_Pa"]["mean"] > 0 for g in doc["groups"])
    assert "S-1: discs match its peak q at mu_r = " in r.stdout
    with Image.open(tmp_path / "rolling.png") as im:
        assert im.width >= 300 and len(im.getcolors(1 << 16) or ()) > 20
