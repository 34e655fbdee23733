"""The example scenes in apps/ run headless as users run them, and their physics checks hold.

Each example runs as a subprocess (``python apps/NAME.py --small --out TMP``). The test reads its
printed ``effects:`` line and its ``check ...: measured=... expected=... tolerance=...`` lines and
re-checks the measured values itself against numbers fixed here (the physics, not the script's
own verdict): a wrong result fails here even if the script called it ok. One run with far too
coarse a time step shows that a wrong result does come out as a failure (exit code 1).
"""
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
APPS = ROOT / "apps"
ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON", ENABLE_TAICHI_HEADER_PRINT="False")
G = 9.81

CHECK = re.compile(r"^check (?P<name>.+?): measured=(?P<measured>\S+) expected=(?P<expected>\S+) "
                   r"tolerance=(?P<tolerance>\S+) \((?P<mode>[a-z-]+)\) -> (?P<verdict>ok|FAILED)$",
                   re.M)


def run_app(name, *args, timeout=180):
    return subprocess.run([sys.executable, str(APPS / f"{name}.py"), *map(str, args)], cwd=ROOT,
                          env=ENV, capture_output=True, text=True, timeout=timeout)


def effects_of(stdout):
    found = re.findall(r"^effects: (.*)$", stdout, re.M)
    assert len(found) == 1, stdout
    return set(found[0].split(", "))


def checks_of(stdout):
    """{name: (measured, expected, tolerance, mode, verdict)} of the printed check lines."""
    return {m["name"]: (float(m["measured"]), float(m["expected"]), float(m["tolerance"]),
                        m["mode"], m["verdict"]) for m in CHECK.finditer(stdout)}


def one_check(stdout, prefix):
    hits = [v for k, v in checks_of(stdout).items() if k.startswith(prefix)]
    assert len(hits) == 1, f"no single check {prefix!r} in:\n{stdout}"
    return hits[0]


def test_deposition_bottom_wall_carries_the_weight(tmp_path):
    out = tmp_path / "deposition.png"
    r = run_app("deposition", "--small", "--out", out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert effects_of(r.stdout) == {"gravity", "friction", "local_damping", "rotation"}
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    mass, weight = map(float, re.search(r"total mass (\S+) kg/m, weight (\S+) N/m", r.stdout).groups())
    # 100 discs of 2650 kg/m^3 with radii in [3.5, 5] mm, per metre of thickness
    assert 100 * 2650 * math.pi * 0.0035 ** 2 < mass < 100 * 2650 * math.pi * 0.005 ** 2
    assert weight == pytest.approx(mass * G, rel=1e-3)
    measured, expected, tolerance, mode, verdict = one_check(r.stdout, "bottom-wall force")
    assert (expected, tolerance, mode, verdict) == (pytest.approx(weight, rel=1e-5), 0.01,
                                                    "relative", "ok")
    assert abs(measured - weight) <= 0.01 * weight
    assert "settled" in r.stdout and "NOT settled" not in r.stdout


@pytest.mark.parametrize("e", [0.3])
def test_restitution_rebound_ratio(tmp_path, e):
    out = tmp_path / "restitution.png"
    r = run_app("restitution", "--small", "--restitution", e, "--out", out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert effects_of(r.stdout) == {"viscous"}      # no friction, rotation, gravity, local damping
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    zeta = float(re.search(r"zeta_n = (\S+) \(from e", r.stdout).group(1))
    assert zeta == pytest.approx(-math.log(e) / math.sqrt(math.pi ** 2 + math.log(e) ** 2), rel=1e-5)
    measured, expected, tolerance, mode, verdict = one_check(r.stdout, "rebound ratio")
    assert (expected, tolerance, verdict) == (e, 0.005, "ok")
    assert abs(measured - e) <= 0.005 * e


def test_restitution_wrong_damping_fails():
    """The damping ratio of the naive formula zeta = -ln e / pi (no sqrt(pi^2 + ln^2 e)) gives a
    rebound about 1.7 % low for e = 0.5: the example must report that as a failure (exit code
    1, the check FAILED), so a wrong contact law cannot pass."""
    r = run_app("restitution", "--small", "--restitution", 0.5,
                "--damping-normal", -math.log(0.5) / math.pi)
    assert r.returncode == 1, r.stdout + r.stderr
    measured, expected, tolerance, mode, verdict = one_check(r.stdout, "rebound ratio")
    assert verdict == "FAILED" and abs(measured - expected) > tolerance * expected


def test_avalanche_energy_and_rest(tmp_path):
    from PIL import Image
    out = tmp_path / "avalanche.gif"
    r = run_app("avalanche", "--small", "--out", out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert effects_of(r.stdout) == {"gravity", "friction", "wall_shear", "clumps", "rotation"}
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 6
    excess = one_check(r.stdout, "max (E - E0)")
    assert excess[1:] == (0.0, 0.01, "at-most", "ok") and excess[0] <= 0.01
    rest = one_check(r.stdout, "kinetic / potential drop")
    assert rest[1:] == (0.0, 0.001, "at-most", "ok") and 0.0 <= rest[0] <= 1e-3
    runout = one_check(r.stdout, "runout past the dam")
    assert runout[1:] == (0.5, 0.0, "at-least", "ok") and runout[0] >= 0.5
    drop = float(re.search(r"potential drop (\S+) J/m", r.stdout).group(1))
    assert drop > 0


@pytest.mark.parametrize("name", ["deposition", "restitution", "avalanche"])
def test_help(name):
    r = run_app(name, "--help", timeout=60)
    assert r.returncode == 0, r.stderr
    for flag in ("--small", "--out"):
        assert flag in r.stdout
    assert "effects:" not in r.stdout           # nothing ran


def test_bad_flag():
    r = run_app("restitution", "--no-such-flag", timeout=60)
    assert r.returncode == 2 and "unrecognized arguments" in r.stderr
    r = run_app("restitution", "--restitution", "1.5", timeout=60)
    assert r.returncode == 2 and "--restitution" in r.stderr
