"""The accuracy study (taichidem.studies.accuracy, python -m taichidem.apps.accuracy): the shape-error
measures on shapes with a known answer, the brute-force contact search and the curve
difference, and the whole study as a subprocess on its tiny configuration."""
import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from taichidem.sample import clump_from_polygon, mesh_polygon
from taichidem.sample.clumps import Clump
from taichidem.studies import accuracy
from taichidem.studies.accuracy.report import read_csv

ROOT = Path(__file__).resolve().parents[1]


def regular_polygon(n, r):
    """Regular n-gon inscribed in a circle of radius r [m], counter-clockwise, shape (n, 2)."""
    t = 2 * math.pi * np.arange(n) / n
    return np.column_stack([r * np.cos(t), r * np.sin(t)])


def square_elements(side, k):
    """A side x side square cut into k x k square elements (CCW vertices each)."""
    h = side / k
    return [np.array([[i * h, j * h], [(i + 1) * h, j * h], [(i + 1) * h, (j + 1) * h], [i * h, (j + 1) * h]])
            for j in range(k) for i in range(k)]


# ---- shape-error measures ---------------------------------------------------------------------
def test_square_meshed_by_squares_has_zero_area_error():
    """A square cut into 5 x 5 squares: element areas sum to the square's, no overlap, nothing
    outside, |P xor union| = 0 (to rounding, 1e-12 of the area: a few ulps per element)."""
    side = 0.02
    P = np.array([[0, 0], [side, 0], [side, side], [0, side]], dtype=float)
    e = accuracy.mesh_area_error(square_elements(side, 5), P)
    for key in ("area_sum_error", "overlap", "outside", "area_error"):
        assert abs(e[key]) < 1e-12, (key, e[key])


def test_mesh_area_error_sees_a_gap_and_an_overlap():
    """The measure is not blind: moving one of the 4 x 4 elements by a quarter of its size onto
    its neighbour leaves a gap and an overlap, each 1/4 of an element = 1/64 of the square, so
    |P xor union| = 1/64 exactly (area sum unchanged)."""
    side = 0.02
    P = np.array([[0, 0], [side, 0], [side, side], [0, side]], dtype=float)
    els = square_elements(side, 4)
    els[5] = els[5] + np.array([0.25 * side / 4, 0.0])   # an interior element, pushed right
    e = accuracy.mesh_area_error(els, P)
    assert abs(e["area_sum_error"]) < 1e-12
    assert e["overlap"] == pytest.approx(1 / 64, rel=1e-9)
    assert e["area_error"] == pytest.approx(1 / 64, rel=1e-9)


def test_mesher_tiles_a_square_and_random_polygons_exactly():
    """taichidem's mesher: the elements tile the polygon (area error < 1e-12) for a square and
    for the paper's random 4-, 6-, 8-gons at h = 3 mm."""
    P = np.array([[0, 0], [0.015, 0], [0.015, 0.015], [0, 0.015]], dtype=float)
    polys = [P] + [v for _, _, v in accuracy.shape_polygons(1, seed=3)]
    for Q in polys:
        m = mesh_polygon(Q, 0.003)
        e = accuracy.mesh_area_error(m.element_vertices, Q)
        assert e["area_error"] < 1e-12 and abs(e["overlap"]) < 1e-12 and abs(e["outside"]) < 1e-12


def test_outline_error_of_one_disc_against_inscribed_polygon():
    """One disc of radius r against its inscribed regular 12-gon: area error = (pi r^2 - A)/A,
    Hausdorff = r (1 - cos(pi/12)) (the sagitta), hausdorff_r = that / r (1e-9)."""
    r, n = 0.0075, 12
    P = regular_polygon(n, r)
    area = 0.5 * n * r * r * math.sin(2 * math.pi / n)
    clump = Clump(disc_offset=np.zeros((1, 2)), disc_radius=np.array([r]), area=area,
                  centroid=np.zeros(2), inertia=1.0, polygon=P, edges=n, circle_radius=r)
    e = accuracy.clump_shape_error(clump)
    assert e["area_error"] == pytest.approx((math.pi * r * r - area) / area, rel=1e-9)
    assert e["hausdorff"] == pytest.approx(r * (1 - math.cos(math.pi / n)), rel=1e-9)
    assert e["hausdorff_r"] == pytest.approx(1 - math.cos(math.pi / n), rel=1e-9)


def test_disc_clump_outline_error_falls_with_h():
    """A disc (regular 64-gon, r = 7.5 mm) meshed at h = 6, 3, 1.5 mm: area error and
    Hausdorff / r both fall at every halving of h; a regular hexagon's Hausdorff / r too.
    (The hexagon's area error need not: the gaps between equal-area discs do not vanish with h.)"""
    r = 0.0075
    disc = [accuracy.clump_shape_error(clump_from_polygon(regular_polygon(64, r), h, circle_radius=r))
            for h in (0.006, 0.003, 0.0015)]
    hexagon = [accuracy.clump_shape_error(clump_from_polygon(regular_polygon(6, r), h, circle_radius=r))
               for h in (0.006, 0.003, 0.0015)]
    for a, b in itertools.pairwise(disc):
        assert b["area_error"] < a["area_error"] and b["hausdorff_r"] < a["hausdorff_r"]
        assert b["disc_count"] > a["disc_count"]
    for a, b in itertools.pairwise(hexagon):
        assert b["hausdorff_r"] < a["hausdorff_r"]


def test_shape_error_sweep_rows():
    """The study's shape sweep: one row per h with finite errors, discs per clump rising as h
    falls, and a mesh that tiles every polygon."""
    rows = accuracy.shape_error_sweep((0.006, 0.003), accuracy.shape_polygons(1))
    assert [r["element_size"] for r in rows] == [0.006, 0.003]
    assert rows[1]["discs_per_clump"] > rows[0]["discs_per_clump"]
    assert all(0 < r["area_error"] < 1 and 0 < r["hausdorff_r"] < 1 for r in rows)
    assert all(r["mesh_area_error"] < 1e-12 for r in rows)


# ---- helpers ------------------------------------------------------------------------------------
def test_brute_force_contacts_known_pairs():
    """Four discs: 0-1 overlap, 1-2 overlap but share a body (not a contact), 2-3 just apart."""
    pos = np.array([[0.0, 0.0], [0.019, 0.0], [0.038, 0.0], [0.0585, 0.0]])
    rad = np.full(4, 0.01)
    body = np.array([0, 1, 1, 2])
    codes = accuracy.brute_force_contacts(pos, rad, body)
    assert codes.tolist() == [0 * 4 + 1]


def test_curve_difference_of_shifted_curve():
    """eps_v curves differing by a constant 1e-3 give 1e-3; the same curve gives 0."""
    a = np.linspace(0, 0.05, 51)
    v = 0.01 * np.sin(40 * a)
    assert accuracy.curve_difference(a, v, a, v) == 0.0
    assert accuracy.curve_difference(a, v + 1e-3, a, v) == pytest.approx(1e-3, rel=1e-9)


def test_curve_rms_of_known_differences():
    """A constant offset of 1e-3 has RMS 1e-3; a sine of amplitude 1e-3 over whole periods on
    evenly spaced rows has RMS 1e-3 / sqrt(2) (to 2e-3 relative: 401 rows, both ends); a run that ends
    early is compared over its own range only; the row helper divides q by the peak."""
    from taichidem.studies.accuracy.metrics import curve_rms
    from taichidem.studies.accuracy.rows import curve_errors
    a = np.linspace(0, 0.08, 401)
    v = 0.01 * np.sin(40 * a)
    assert curve_rms(a, v + 1e-3, a, v) == pytest.approx(1e-3, rel=1e-12)
    assert curve_rms(a, v + 1e-3 * np.sin(2 * np.pi * a / 0.02), a, v) == pytest.approx(1e-3 / np.sqrt(2), rel=2e-3)
    assert curve_rms(a[:201], v[:201] + 2e-3, a, v) == pytest.approx(2e-3, rel=1e-12)
    ref = dict(eps_a=a, q=1e6 * (1 + 0 * a), eps_v=v, peak_q=2e6)
    got = curve_errors(dict(eps_a=a, q=1e6 + 1e4 + 0 * a, eps_v=v, dilatancy_deg=3.0), ref)
    assert got["q_rms_rel"] == pytest.approx(1e4 / 2e6, rel=1e-12) and got["eps_v_rms"] == 0.0
    assert got["dilatancy_deg"] == 3.0 and np.isnan(got["anisotropy_end"])   # a record made before it


def test_resolution_against_the_seed_scatter_known_answers():
    """Each knob's paired difference over seeds: h = 6 mm 10 % above h = 3 mm in every seed
    (+-1 %) is resolved, with the Student-t interval of the three paired differences; f32
    within +-0.1 % of f64 is not; one seed gives no interval."""
    from scipy import stats
    study = accuracy.Study(config=accuracy.CONFIGS["tiny"], seeds=(1, 2, 3))
    ref = {1: 1.0e6, 2: 1.2e6, 3: 0.8e6}
    d = [0.11, 0.10, 0.09]
    study.facts["peak_q"] = dict(element_size={0.003: ref, 0.006: {s: ref[s] * (1 + x)
                                                                  for s, x in zip(ref, d)}},
                                 precision={"f64": ref, "f32": {1: 1.001e6, 2: 1.2e6 * 0.999, 3: 0.8e6}},
                                 skin={0.1: {1: 1.0}, 0.2: {1: 2.0}})
    study.facts["q_scatter_rel"] = 0.2
    h, f32, skin = accuracy.resolution(study)
    half = stats.t.ppf(0.975, 2) * 0.01 / math.sqrt(3)
    assert (h["knob"], h["value"], h["reference"], h["seeds"]) == ("element_size", 0.006, 0.003, 3)
    assert h["mean"] == pytest.approx(0.10, rel=1e-9) and h["ci95"] == pytest.approx([0.10 - half, 0.10 + half])
    assert h["resolved"] and h["below_scatter"]
    assert f32["value"] == "f32" and f32["reference"] == "f64" and not f32["resolved"]
    assert skin["seeds"] == 1 and not skin["resolved"] and not math.isfinite(skin["ci95"][0])


# ---- the damped collision ------------------------------------------------------------------------
@pytest.mark.slow
def test_damped_collision_error_at_the_default_step_and_second_order():
    """The study's damped head-on collision, e = 0.5, two start phases: at the engine's default
    step (sqrt((0.12 + 24 zeta^2) / 0.005) = 15.7 steps per contact, the critical step being
    larger) e is within 0.5 % (the issue's bound) and within the engine's expected largest error
    (0.12 + 24 zeta^2) / N^2; at twice the steps the error falls at least 3 x (second order: 4 x)."""
    from taichidem.engine.diagnostics import steps_per_damped_contact
    from taichidem.scene.materials import damping_ratio
    zeta = damping_ratio(0.5)
    n_min = steps_per_damped_contact(zeta)
    sw = accuracy.damped_collision_sweep(0.5, [2 * n_min], phases=2)
    assert sw["zeta"] == pytest.approx(zeta, rel=1e-12)
    assert sw["default_steps"] == pytest.approx(n_min, rel=1e-9)
    base, double = sw["runs"]
    assert base["default"] and double["steps_per_contact"] == pytest.approx(2 * base["steps_per_contact"])
    assert base["pairs_hit"] == double["pairs_hit"] == 2
    assert base["e_error_max"] < 5e-3 and base["e_error_max"] <= base["e_bound"]
    assert base["e_error_max"] >= 3 * double["e_error_max"]
    assert base["e_error_mean"] >= 3 * double["e_error_mean"]


# ---- the study, end to end ----------------------------------------------------------------------
@pytest.mark.slow
def test_quick_study_on_tiny_configuration(tmp_path):
    """``--quick --tiny --workers 1`` (its tasks in the app's process: a worker process would
    compile every kernel again) as a subprocess: exits 0, writes the CSV with all six knobs,
    the Markdown report with the default-justifying sentences and the resolution table, the
    figures (PNG) and study.pkl, each atomically (no temporary file left), and says where each
    task ran."""
    out = tmp_path / "acc"
    p = subprocess.run([sys.executable, "-m", "taichidem.apps.accuracy", "--quick", "--tiny", "--workers", "1",
                        "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert sorted(f.name for f in out.iterdir()) == sorted(
        [".taichidem.lock", "study.pkl", "accuracy.csv", "accuracy.md", "accuracy.png", "accuracy_knobs.png",
         "accuracy_damped.png", "runs"])
    # one record per task: 3 of the representations, 3 of the paper-box check
    assert len(list((out / "runs").glob("*.pkl"))) == 12
    assert "sample-seed1: done on " in p.stderr
    assert "resolution: element size h: h = 6 mm against h = 3 mm, d peak q" in p.stdout
    study = accuracy.load_study(out / "study.pkl")
    assert study.facts["executor"]["kind"] == "in-process" and len(study.facts["tasks"]) == 12
    rows = read_csv(out / "accuracy.csv")
    head = (out / "accuracy.csv").read_text().splitlines()[:4]   # the command, the code and the machine
    assert head[0].startswith("# taichidem accuracy study (tiny): python -m taichidem.apps.accuracy --quick")
    assert "code of the study: taichidem" in head[1] and "at git" in head[1] and head[2].startswith("# machine: ")
    assert set(r["knob"] for r in rows) == set(accuracy.KNOBS) | {"paper_box"}
    for knob in accuracy.KNOBS:
        assert any(r["knob"] == knob and r["default"] == "yes" for r in rows), knob
    skin = [r for r in rows if r["knob"] == "skin"]
    assert all(r["missed_contacts"] == "0" and int(r["contacts_checked"]) > 0 for r in skin)
    md = (out / "accuracy.md").read_text()
    for title in ("Element size h", "Time step", "Strain rate", "Precision f64", "Skin"):
        assert f"**{title}" in md, title
    assert "## Resolved against the seed scatter" in md and "1 seed: not measured" in md
    # the representations: clumps and one disc per particle (discs per particle 1.0), rolling or not
    assert "## Particle representation" in md and "| discs, mu_r = 0.154 | 1.0 |" in md, md[-3000:]
    rep = {r["value"]: r for r in rows if r["knob"] == "representation" and r["seed"] == "all"}
    assert set(rep) == {"clump", "0", "0.154"} and rep["clump"]["default"] == "yes", rep
    assert float(rep["0"]["peak_q"]) < float(rep["0.154"]["peak_q"]), rep   # rolling resistance adds strength
    # the element-size check at the (here smaller) paper's box: the default and the finest h, one seed
    assert "## The element size at the paper's box" in md and "| the paper's, 60 x 120 mm | 1 |" in md
    box = [r for r in rows if r["knob"] == "paper_box" and r["seed"] == "1"]
    assert sorted(float(r["value"]) for r in box) == [0.003, 0.006] and all(float(r["peak_q"]) > 0 for r in box)
    # what the study measured behaves as physics says: a finer mesh follows the polygon more
    # closely, and a smaller time step conserves the collision energy at least as well
    by_h = sorted((float(r["value"]), float(r["area_error"])) for r in rows
                  if r["knob"] == "element_size" and r["area_error"])
    assert len(by_h) >= 2 and by_h[0][1] < by_h[-1][1], by_h
    by_dt = sorted((float(r["value"]), float(r["energy_error"])) for r in rows
                   if r["knob"] == "time_step" and r["energy_error"] and r["test"] == "collision")
    assert len(by_dt) >= 3 and all(a[1] <= b[1] for a, b in itertools.pairwise(by_dt)), by_dt
    damped = [r for r in rows if r["test"] == "damped"]
    assert len(damped) == 3 and sum(r["default"] == "yes" for r in damped) == 1, damped   # N = 8, 16, default
    assert "## 2b. Damped collision" in md and "**Time step with damped contacts**" in md
    from PIL import Image
    for name in ("accuracy.png", "accuracy_knobs.png", "accuracy_damped.png"):
        with Image.open(out / name) as im:   # a picture with something drawn, not a blank page
            assert im.format == "PNG" and min(im.size) >= 300, (name, im.size)
            colours = im.convert("RGB").getcolors(maxcolors=1 << 16)
            assert colours is None or len(colours) > 20, (name, len(colours or []))
    assert "wall time" in p.stdout
    # the same command again runs none of the tasks: every record is read back, the same rows
    again = subprocess.run([sys.executable, "-m", "taichidem.apps.accuracy", "--quick", "--tiny", "--workers", "1",
                            "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "samples at h = 3 mm: 0 tasks (1 done before)" in again.stderr, again.stderr[-3000:]
    rows_again = read_csv(out / "accuracy.csv")
    assert sum(1 for r in rows if r["knob"] == "element_size" and r["peak_q"]) >= 2
    for column in ("peak_q", "peak_phi", "shear_steps"):
        assert [r[column] for r in rows_again if r["knob"] == "element_size"] == \
            [r[column] for r in rows if r["knob"] == "element_size"], column
    # a finished study (of another version, say) gains the representations alone: its 3 tasks run,
    # no other, and the same seeds give the same representation rows; the report names both commands
    tiny = [sys.executable, "-m", "taichidem.apps.accuracy", "--quick", "--tiny", "--workers", "1", "--out", str(out)]
    add = subprocess.run(tiny + ["--add", "representation"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert add.returncode == 0, add.stderr[-3000:]
    assert "representation: clumps and discs with rolling resistance: 3 tasks" in add.stderr, add.stderr[-3000:]
    assert "re-meshed" not in add.stderr and "paper's box" not in add.stderr
    rows_added = read_csv(out / "accuracy.csv")
    for column in ("peak_q", "shear_steps", "coordination_at_peak"):
        assert [r[column] for r in rows_added if r["knob"] == "representation"] == \
            [r[column] for r in rows if r["knob"] == "representation"], column
    md = (out / "accuracy.md").read_text()
    assert ", then python -m taichidem.apps.accuracy --quick --tiny --workers 1 --out" in md
    assert "representation added by taichidem" in (out / "accuracy.csv").read_text().splitlines()[1]
    for bad, says in ((["--add", "representation", "--replot"], "give one"), (["--add", "fabric"], "--add")):
        p = subprocess.run(tiny + bad, cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert p.returncode == 2 and says in p.stderr and "Traceback" not in p.stderr, (bad, p.stderr)


def test_packing_stability_counts_a_run_the_step_stops_as_unstable():
    """A run that the step's own check stops (SimulationError, stood in for here at 20 x the
    critical step) is reported as an unstable fraction instead of stopping the study (the
    quick study's default shear died of it: its stability test ends at 3 x critical); 0.3 x
    critical on the same loaded pair is stable."""
    from taichidem.engine import Simulation
    from taichidem.sample.builder import WorldBuilder
    from taichidem.scene import Material, box_walls
    from taichidem.studies.accuracy.time_step import packing_stability
    b = WorldBuilder(materials=(Material(friction=0.5),), walls=box_walls(0.0199, 0.01))
    for x in (0.005, 0.0149):   # 0.1 mm overlap, held between the side walls: a loaded packing
        b.add_disc(radius=0.005, position=(x, 0.005))
    from taichidem.engine.errors import SimulationError
    sim = Simulation(b.finalize(local_damping=0.7))
    run = sim.run

    def stopped_past_the_limit(steps, **kw):   # what the step's own check does to a large packing
        if sim.dt > 10 * sim.critical_dt():
            raise SimulationError(f"step {sim.step_count}: body 0 has a non-finite pose", step=sim.step_count)
        return run(steps, **kw)

    sim.run = stopped_past_the_limit
    try:
        runs, dtc = packing_stability(sim, (0.3, 20.0), 2000)
    finally:
        sim.destroy()
    assert dtc > 0 and [r["stable"] for r in runs] == [True, False]
    assert math.isinf(runs[1]["kinetic_ratio"]) and math.isinf(runs[1]["overlap_growth"])
