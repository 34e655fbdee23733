"""The mu(I) test in the periodic cell (docs/shear.md), at one inertial number: the study's
400 discs of friction 0.4 sheared to a strain of 6 at I = 0.1 (its cheapest checked point)
against da Cruz et al.'s mu = 0.26 + 1.1 I within the study's 10 %, held at its pressure; the
app's report and its bad flags. (A cell of 100 discs at I = 0.05 read mu 18 % above the fit: the
small cells are stronger, docs/shear.md.)"""
import json
import math
import subprocess
import sys

import pytest

from taichidem.protocol.shear import ShearSpec, run_shear
from taichidem.studies import shear as study


@pytest.fixture(scope="module")
def small_run():
    return run_shear(ShearSpec(inertial_number=0.1))


def test_mu_at_one_inertial_number_is_da_cruz_within_10_percent(small_run):
    mu = small_run.steady["mu"]["mean"]
    assert mu == pytest.approx(float(study.da_cruz(0.1)), rel=0.10)
    assert small_run.steady["pressure_ratio"]["mean"] == pytest.approx(1.0, abs=0.02)
    assert 0.74 < small_run.steady["phi"]["mean"] < 0.84
    assert small_run.steady["kinetic_share"]["mean"] < 0.05
    # sigma_xx ~ sigma_yy in steady simple shear: the Mohr circle's sin(phi) is close to mu
    assert math.sin(math.radians(small_run.steady["friction_angle"]["mean"])) == pytest.approx(mu, abs=0.05)


def test_groups_deviations_and_fit_of_known_rows():
    """Two seeds per I: the interval over seeds; a fit through da Cruz's own line is exact."""
    rows = []
    for i in (0.01, 0.05, 0.1):
        for d in (-0.01, 0.01):
            mu = float(study.da_cruz(i)) + d
            rows.append(dict(group="S-4", wall_time_s=1.0, summary=dict(
                inertial_number=i, edges=0, mu_mean=mu, phi_mean=0.8, coordination_mean=3.0,
                kinetic_share_mean=0.0, mu_ci95=[mu, mu], phi_ci95=[0.8, 0.8], coordination_ci95=[3, 3],
                kinetic_share_ci95=[0, 0])))
    table = study.groups(rows)
    assert [r["n"] for r in table] == [2, 2, 2]
    f = study.fit(table)
    assert f["mu_min"] == pytest.approx(0.26, abs=1e-9) and f["b"] == pytest.approx(1.1, abs=1e-9)
    assert all(abs(d["deviation"]) < 1e-12 for d in study.deviations(table))
    assert "within" in study.report(table, 0.1)


@pytest.mark.parametrize("flag", [["--inertial", "0"], ["--inertial", "2"], ["--count", "3"],
                                  ["--shapes", "2"], ["--strain", "-1"], ["--bogus"]])
def test_bad_flags_exit_2_with_one_line(flag):
    p = subprocess.run([sys.executable, "-m", "taichidem.apps.shear", *flag], capture_output=True, text=True)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) <= 2


@pytest.mark.slow
def test_app_writes_its_report(tmp_path):
    p = subprocess.run([sys.executable, "-m", "taichidem.apps.shear", "--inertial", "0.2", "--seeds", "1",
                        "--count", "60", "--strain", "0.9", "--workers", "1", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert "S-4" in p.stdout and "fit" not in p.stdout   # one I: no fit
    doc = json.loads((tmp_path / "shear.json").read_text())
    assert doc["groups"][0]["inertial_number"] == 0.2 and (tmp_path / "shear.png").stat().st_size > 0
