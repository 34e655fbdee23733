"""The example scenes in apps/ run headless as users run them, and their physics checks hold.

Each example runs as a subprocess (``python apps/NAME.py --small --out TMP``). The test reads its
printed ``effects:`` line and its ``check ...: measured=... expected=... tolerance=...`` lines and
re-checks the measured values itself against numbers fixed here (the physics, not the script's
own verdict): a wrong result fails here even if the script called it ok. One run with far too
coarse a time step shows that a wrong result does come out as a failure (exit code 1).
"""
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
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


@pytest.mark.slow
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


@pytest.mark.slow
@pytest.mark.parametrize("e", [0.3])
def test_restitution_rebound_ratio(tmp_path, e):
    out = tmp_path / "restitution.png"
    r = run_app("restitution", "--small", "--restitution", e, "--out", out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert effects_of(r.stdout) == {"viscous"}      # no friction, rotation, gravity, local damping
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    zeta = float(re.search(r"zeta_n = (\S+) \(from e", r.stdout).group(1))
    assert zeta == pytest.approx(-math.log(e) / math.sqrt(math.pi ** 2 + math.log(e) ** 2), rel=1e-5)
    measured, expected, tolerance, _mode, verdict = one_check(r.stdout, "rebound ratio")
    assert (expected, tolerance, verdict) == (e, 0.005, "ok")
    assert abs(measured - e) <= 0.005 * e


def test_restitution_wrong_damping_fails():
    """The damping ratio of the naive formula zeta = -ln e / pi (no sqrt(pi^2 + ln^2 e)) gives a
    rebound about 1.7 % low for e = 0.5: the example must report that as a failure (exit code
    1, the check FAILED), so a wrong contact law cannot pass."""
    r = run_app("restitution", "--small", "--restitution", 0.5,
                "--damping-normal", -math.log(0.5) / math.pi)
    assert r.returncode == 1, r.stdout + r.stderr
    measured, expected, tolerance, _mode, verdict = one_check(r.stdout, "rebound ratio")
    assert verdict == "FAILED" and abs(measured - expected) > tolerance * expected


@pytest.mark.slow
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


@pytest.mark.slow
def test_drum_dynamic_angle_of_repose(tmp_path):
    """A small drum of discs at Fr = 0.02: a finite dynamic angle of repose between 5 and 60 deg
    (discs without rolling resistance: about 20-25 deg), the drum's torque balancing the bed's
    gravity moment within 10 %, the bed inside the drum, a GIF of 6 frames."""
    from PIL import Image
    out, result = tmp_path / "drum.gif", tmp_path / "drum.json"
    r = run_app("drum", "--small", "--out", out, "--json", result)
    assert r.returncode == 0, r.stdout + r.stderr
    assert effects_of(r.stdout) == {"gravity", "friction", "viscous", "rotation", "wall_shear"}
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 6
    res = json.loads(result.read_text())
    assert res["ok"] and res["shape"] == "discs" and res["drum_radius"] == 0.05
    assert math.isfinite(res["angle_deg"]) and 5.0 < res["angle_deg"] < 60.0
    assert 5.0 < res["axis_angle_deg"] < 60.0   # the cross-check agrees on the range
    printed = float(re.search(r"dynamic angle of repose: (\S+) deg", r.stdout).group(1))
    assert printed == pytest.approx(res["angle_deg"], abs=0.01)
    assert res["froude"] == pytest.approx(res["omega"] ** 2 * 0.05 / G, rel=1e-9)
    assert res["froude"] == pytest.approx(0.02, rel=1e-9)
    assert res["samples"] > 100
    torque = one_check(r.stdout, "mean drum torque")
    assert torque[2:] == (0.1, "relative", "ok")
    assert abs(torque[0] - torque[1]) <= 0.1 * abs(torque[1])
    # the bed is lifted on the rising (right) side: the drum feels a torque against its spin
    assert res["torque"] < 0 and res["gravity_moment"] < 0
    assert one_check(r.stdout, "disc contacts with the box walls")[0] == 0


@pytest.mark.slow
def test_hopper_discharge_and_beverloo_fit(tmp_path):
    """A small silo, two outlet widths (7 and 10 d): the settled bed's weight on the walls, every
    disc accounted for (out + in = total), a positive flow rate growing with D and of the
    Beverloo magnitude, and C, k that reproduce the two rates (recomputed here)."""
    from PIL import Image
    out, result = tmp_path / "hopper.gif", tmp_path / "hopper.json"
    r = run_app("hopper", "--quick", "--out", out, "--json", result)
    assert r.returncode == 0, r.stdout + r.stderr
    assert effects_of(r.stdout) == {"gravity", "friction", "viscous", "local_damping",
                                    "rotation", "wall_shear"}
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 5
    res = json.loads(result.read_text())
    assert res["ok"] and res["settled_by"] == "unbalanced"
    assert res["weight"] == pytest.approx(res["bed_mass"] * G, rel=1e-9)
    carried = one_check(r.stdout, "settled bed: segment walls carry its weight")
    assert abs(carried[0] - res["weight"]) <= 0.01 * res["weight"]
    assert 0.7 < res["phi"] < 0.9   # a random packing of polydisperse frictional discs
    runs = res["outlets"]
    assert [o["outlet_d"] for o in runs] == [7.0, 10.0]
    for o in runs:
        assert o["discs_out"] + o["discs_in"] == o["discs_total"] == res["discs"]
        assert not o["jammed"] and o["fraction_out"] >= 0.55
        assert o["flow_rate"] > 0 and o["flow_rate_error"] < 0.1 * o["flow_rate"]
        # W / (rho_b sqrt(g) D^1.5): the Beverloo C at k = 0, 0.3-1.5 for discs in 2D
        assert 0.3 < o["flow_rate"] / (res["rho_b"] * math.sqrt(G) * o["outlet"] ** 1.5) < 1.5
    assert runs[1]["flow_rate"] > runs[0]["flow_rate"]
    (d1, w1), (d2, w2) = [(o["outlet"], o["flow_rate"]) for o in runs]
    slope = (w2 ** (2 / 3) - w1 ** (2 / 3)) / (d2 - d1)
    C = slope ** 1.5 / (res["rho_b"] * math.sqrt(G))
    k = (d1 - w1 ** (2 / 3) / slope) / res["mean_diameter"]
    assert res["beverloo"]["C"] == pytest.approx(C, rel=1e-6)
    assert res["beverloo"]["k"] == pytest.approx(k, rel=1e-6, abs=1e-9)
    assert 0 < C < 3 and -2 < k < 5
    assert re.search(r"Beverloo 2D fit over 2 outlets: .* C = \S+, k = \S+", r.stdout)


COMPARE = re.compile(r"^compare (?P<name>.+?): measured=(?P<measured>\S+) published=(?P<published>\S+) "
                     r"difference=(?P<difference>\S+) % \((?P<note>.+)\)$", re.M)


@pytest.mark.slow
def test_shear_box_holds_its_stress_and_balances(tmp_path):
    """A small direct shear box: the cap holds 20 kPa within 1 % (mean over the shear), the
    horizontal forces on the frame and the lower half balance within 5 % of the shear force,
    no disc leaves the box; the residual stress ratio of frictional discs (0.4) lies in
    (0.15, 0.6) and is compared (not checked) with da Cruz et al.'s mu(I)."""
    out, result = tmp_path / "box.png", tmp_path / "box.json"
    r = run_app("shear_box", "--small", "--out", out, "--json", result)
    assert r.returncode == 0, r.stdout + r.stderr
    assert effects_of(r.stdout) == {"gravity", "friction", "viscous", "local_damping", "rotation"}
    res = json.loads(result.read_text())
    assert abs(sum(res["cap_stress"]) / len(res["cap_stress"]) / 2e4 - 1) <= 0.01
    balance = one_check(r.stdout, "frame and lower half")
    assert 0 <= balance[0] <= 0.05
    discs = one_check(r.stdout, "discs in the box")
    assert discs[0] == discs[1] == res["discs"]
    assert 0.15 < res["residual_ratio"] < 0.6 and res["peak_ratio"] >= res["residual_ratio"]
    (hit,) = COMPARE.finditer(r.stdout)
    assert float(hit["published"]) == pytest.approx(0.26 + 1.1 * res["inertial_number"], rel=1e-5)
    assert float(hit["difference"]) == pytest.approx(100 * res["difference"], abs=0.06)
    assert out.stat().st_size > 1000


@pytest.mark.slow
def test_chute_momentum_balance_and_flux(tmp_path):
    """A short chute at 22 degrees fed by an inlet: the window's -sigma_xy / sigma_yy equals
    tan(22 deg) within 20 % (steady uniform flow; this short window's ratio scattered 0.339-0.405
    over runs, apps/chute.py), outflow = inflow within 10 %, no disc through
    the base or out of the box,
    and the velocity grows with height through the flow (a sheared layer, not a plug); the bulk
    inertial number is compared (not checked) with da Cruz et al.'s."""
    result = tmp_path / "chute.json"
    r = run_app("chute", "--small", "--json", result)
    assert r.returncode == 0, r.stdout + r.stderr
    assert effects_of(r.stdout) == {"gravity", "friction", "viscous", "rotation", "kinematic"}
    res = json.loads(result.read_text())
    tan = math.tan(math.radians(22.0))
    assert abs(res["stress_ratio"] - tan) <= 0.2 * tan
    assert abs(res["outflow"] - res["inflow"]) <= 0.1 * res["inflow"]
    fell = one_check(r.stdout, "discs through the base")
    assert fell[0] == res["fell"] == 0
    assert res["inserted"] == res["in_chute"] + res["removed"] and res["removed"] > 0
    y, u = map(np.asarray, (res["profile"]["y"], res["profile"]["u"]))
    inside = (y > 0) & (y < 0.8 * res["depth"])
    assert np.all(np.diff(u[inside]) > 0), u[inside]
    assert res["published"] == pytest.approx((tan - 0.26) / 1.1, rel=1e-9)
    assert math.isfinite(res["inertial_number"]) and res["inertial_number"] > 0


@pytest.mark.parametrize("name", ["deposition", "restitution", "avalanche", "drum", "hopper",
                                  "shear_box", "chute"])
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


@pytest.mark.parametrize("name", ["drum", "restitution"])
def test_an_output_that_cannot_be_written_is_refused_before_the_run(name, tmp_path):
    """--out in a folder that does not exist, or naming a folder: one line, exit code 2, before
    any simulation (not after it, with a traceback). (Every example scene calls the same
    _common.check_outputs; two of them are run here.)"""
    for out in (tmp_path / "missing" / "x.gif", tmp_path):
        r = run_app(name, "--out", out, timeout=60)
        assert r.returncode == 2, (name, out, r.stderr[-1500:])
        last = r.stderr.strip().splitlines()[-1]   # argparse's usage lines, then its error line
        assert "error: --out" in last and "Traceback" not in r.stderr, r.stderr
        assert "check " not in r.stdout  # nothing was simulated
