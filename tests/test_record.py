"""Run outputs: crash-tolerant history CSV, atomic summary JSON, results folder (no Taichi)."""
import json
import math
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from taichidem.protocol.measure import HISTORY_COLUMNS, History
from taichidem.record.history import HistoryWriter, read_columns, read_history
from taichidem.record.summary import SUMMARY_FIELDS, output_dir, read_summary, validate_summary, write_summary


def make_row(k):
    """A history row with awkward floats (repr round-trip matters for thirds and tiny numbers)."""
    return {"step": k, "time": k * 1e-6 / 3, "eps_a": k / 7.0, "eps_v": -1e-17 * k,
            "sigma_1": 0.8e6 + k / 3, "sigma_3": 0.8e6, "q": k / 3, "phi": math.nan,
            "porosity": 0.17, "coordination": 3.5, "kinetic_energy": np.float32(0.1) * k,
            "lateral_error": 1e-3, "inertial_number": np.float64(8.6e-5)}


def test_history_round_trip(tmp_path):
    """Rows read back bit for bit (repr precision), steps as integers, NaN as NaN (exact)."""
    path = tmp_path / "history.csv"
    rows = [make_row(k) for k in range(5)]
    with HistoryWriter(path, HISTORY_COLUMNS) as writer:
        for row in rows:
            writer.write(row)
    data = read_history(path)
    assert data.row_count == 5
    assert data.step.dtype == np.int64
    np.testing.assert_array_equal(data.step, np.arange(5))
    for name in ("time", "eps_a", "eps_v", "sigma_1", "q", "kinetic_energy"):
        assert getattr(data, name).tolist() == [float(r[name]) for r in rows]
    assert np.all(np.isnan(data.phi))


CHILD = textwrap.dedent("""
    import sys, time
    from taichidem.record.history import HistoryWriter
    path, k = sys.argv[1], int(sys.argv[2])
    writer = HistoryWriter(path, ["step", "time", "q"])
    for i in range(k):
        writer.write({"step": i, "time": i * 1e-3, "q": 1.0 / (i + 1)})
    print("written", flush=True)
    time.sleep(60)   # killed here, writer still open
""")


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX SIGKILL")
def test_killed_writer_keeps_rows(tmp_path):
    """A process SIGKILLed after writing k rows leaves k readable rows (each row is flushed;
    exact row count and values)."""
    path = tmp_path / "history.csv"
    k = 37
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(k)],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "written"
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    data = read_columns(path)
    np.testing.assert_array_equal(data["step"], np.arange(k))
    assert data["q"].tolist() == [1.0 / (i + 1) for i in range(k)]


def test_append_adds_no_header(tmp_path):
    """Appending to an existing history continues it with one header only (exact)."""
    path = tmp_path / "history.csv"
    with HistoryWriter(path, ["step", "q"]) as writer:
        writer.write({"step": 0, "q": 0.5})
    with HistoryWriter(path, ["step", "q"], append=True, fsync_every=1) as writer:
        writer.write({"step": 1, "q": 0.25})
    lines = path.read_text().splitlines()
    assert lines == ["step,q", "0,0.5", "1,0.25"]
    # Appending to a missing file starts it with a header.
    fresh = tmp_path / "fresh.csv"
    with HistoryWriter(fresh, ["step", "q"], append=True) as writer:
        writer.write({"step": 0, "q": 1.0})
    assert fresh.read_text().splitlines() == ["step,q", "0,1.0"]


def test_partial_last_line(tmp_path):
    """A line cut by a crash is ignored by read_columns and dropped before appending (exact)."""
    path = tmp_path / "history.csv"
    path.write_text("step,q\n0,0.5\n1,0.2")  # row 1 was being written when the run died
    assert read_columns(path)["step"].tolist() == [0]
    with HistoryWriter(path, ["step", "q"], append=True) as writer:
        writer.write({"step": 1, "q": 0.25})
    assert path.read_text().splitlines() == ["step,q", "0,0.5", "1,0.25"]


def test_append_header_mismatch(tmp_path):
    """Appending with other columns is refused, naming both headers."""
    path = tmp_path / "history.csv"
    path.write_text("step,q\n0,0.5\n")
    with pytest.raises(ValueError, match="header"):
        HistoryWriter(path, ["step", "phi"], append=True)


def test_header_only_history(tmp_path):
    """A history with no rows yet reads as empty columns (shape (0,))."""
    path = tmp_path / "history.csv"
    HistoryWriter(path, ["step", "q"]).close()
    data = read_columns(path)
    assert data["step"].shape == (0,) and data["q"].shape == (0,)


def make_sample(i):
    """A summary entry with numpy numbers and a NaN, as a real run would produce."""
    return {"id": f"S-{i}", "edges": np.int64(4 + 2 * i), "particles": np.int32(1470),
            "discs": 21000, "alpha": np.float64(0.575), "porosity_generated": 0.17,
            "porosity_consolidated": np.float32(0.165), "peak_q_Pa": 1.6e6, "peak_phi_deg": 30.0,
            "eps_a_at_peak": 0.04, "max_contraction": 0.01, "final_eps_v": -0.02,
            "inertial_number": np.float64(np.nan), "steps": np.int64(250000),
            "wall_time_s": 12.5, "q_curve": np.array([0.0, 1.0, 2.0])}


def test_summary_round_trip(tmp_path):
    """numpy numbers become Python numbers, NaN becomes null where undefined, everything else is kept
    (exact: float64 survives JSON via repr; float32 0.165 reads back as its float64 value)."""
    path = tmp_path / "summary.json"
    samples = [make_sample(1), make_sample(2)]
    meta = {"paper": "shape study", "sigma_0": np.float64(0.8e6), "seed": np.int64(7)}
    write_summary(path, samples, meta)
    json.loads(path.read_text())  # strict JSON
    back = read_summary(path)
    assert back["meta"] == {"paper": "shape study", "sigma_0": 0.8e6, "seed": 7}
    s = back["samples"][1]
    assert s["id"] == "S-2" and s["edges"] == 8 and s["steps"] == 250000
    assert s["alpha"] == 0.575
    assert s["porosity_consolidated"] == float(np.float32(0.165))
    assert s["inertial_number"] is None
    assert s["q_curve"] == [0.0, 1.0, 2.0]
    assert "NaN" not in path.read_text() and "Infinity" not in path.read_text()


@pytest.mark.parametrize("key, value", [("peak_q_Pa", math.nan), ("peak_phi_deg", math.inf),
                                        ("q_curve", np.array([0.0, np.inf])), ("porosity_consolidated", np.nan)])
def test_summary_refuses_values_that_are_not_numbers(tmp_path, key, value):
    """A NaN outside the undefined fields, or any infinity, is refused naming the field, and
    the summary already there is kept as it was."""
    path = tmp_path / "summary.json"
    write_summary(path, [make_sample(1)], {})
    before = path.read_bytes()
    bad = dict(make_sample(1), **{key: value})
    with pytest.raises(ValueError, match=rf"samples\[0\]\.{key}.* is (nan|inf).*nothing was written"):
        write_summary(path, [bad], {})
    with pytest.raises(ValueError, match=r"meta\.sigma_0 is nan"):
        write_summary(path, [make_sample(1)], {"sigma_0": math.nan})
    assert path.read_bytes() == before


def test_validate_summary_names_missing_field():
    """A sample without peak_phi is refused, naming the field and the sample's id."""
    sample = make_sample(3)
    del sample["peak_phi_deg"]
    with pytest.raises(ValueError, match=r"S-3.*peak_phi_deg"):
        validate_summary([make_sample(1), sample])
    validate_summary([make_sample(1)])
    assert set(SUMMARY_FIELDS) <= set(make_sample(1))


def test_write_summary_is_atomic(tmp_path):
    """A failing write leaves the previous summary intact and no temporary files behind; a
    good write leaves exactly summary.json (exact file listing)."""
    path = tmp_path / "summary.json"
    write_summary(path, [make_sample(1)], {"run": 1})
    before = path.read_bytes()
    bad = make_sample(2)
    bad["wall_time_s"] = object()  # does not serialise
    with pytest.raises(ValueError, match="wall_time_s"):
        write_summary(path, [bad], {"run": 2})
    missing = make_sample(2)
    del missing["steps"]
    with pytest.raises(ValueError, match="steps"):
        write_summary(path, [missing], {"run": 2})
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["summary.json"]
    write_summary(path, [make_sample(2)], {"run": 2})
    assert sorted(os.listdir(tmp_path)) == ["summary.json"]
    assert read_summary(path)["meta"] == {"run": 2}


def test_write_summary_failure_during_write_leaves_no_temp(tmp_path, monkeypatch):
    """If os.replace fails (e.g. disk trouble), the temporary file is removed and the old
    summary is untouched (exact file listing)."""
    path = tmp_path / "summary.json"
    write_summary(path, [make_sample(1)], {"run": 1})
    before = path.read_bytes()

    def broken_replace(src, dst):
        raise OSError("simulated failure")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="simulated"):
        write_summary(path, [make_sample(2)], {"run": 2})
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["summary.json"]


def test_output_dir_keeps_files(tmp_path):
    """output_dir creates nested folders and never deletes what is already there."""
    folder = output_dir(tmp_path / "results" / "run1")
    (folder / "history_S-1.csv").write_text("step\n0\n")
    again = output_dir(folder)
    assert again == folder and (folder / "history_S-1.csv").read_text() == "step\n0\n"
    with pytest.raises(FileExistsError):
        output_dir(folder, exist_ok=False)
    with pytest.raises(ValueError, match="not a folder"):
        output_dir(folder / "history_S-1.csv")


@pytest.mark.parametrize("call, name", [
    (lambda p: HistoryWriter(p, []), "columns"),
    (lambda p: HistoryWriter(p, ["a,b"]), "column name"),
    (lambda p: HistoryWriter(p, ["a", "a"]), "duplicate"),
    (lambda p: HistoryWriter(p, ["a"], fsync_every=0), "fsync_every"),
    (lambda p: HistoryWriter(p, ["a"]).write({"b": 1}), "missing columns"),
    (lambda p: HistoryWriter(p, ["a"]).write({"a": "x"}), "not a number"),
    (lambda p: validate_summary({"id": 1}), "list"),
    (lambda p: write_summary(p, [make_sample(1)], meta=[1]), "meta"),
])
def test_bad_input(tmp_path, call, name):
    """Each invalid argument raises ValueError naming what is wrong (message check, exact)."""
    with pytest.raises(ValueError, match=name):
        call(tmp_path / "out.csv")


def test_figures_into_a_new_folder_leave_the_backend_alone(tmp_path):
    """plots writes Fig. 5a/5b/6a/6b as PNG into a folder it creates; importing and using it
    does not change matplotlib's backend (no pyplot, no matplotlib.use at import)."""
    import matplotlib
    before = matplotlib.get_backend()
    from taichidem.show import plots
    entries = [dict(id="S-1", edges=4, peak_q_Pa=2.1e6, peak_phi_deg=34.7),
               dict(id="S-4", edges=0, peak_q_Pa=1.4e6, peak_phi_deg=27.7)]
    eps = np.linspace(0.0, 0.05, 11)
    zeros = {c: np.zeros(eps.size) for c in HISTORY_COLUMNS}
    histories = [History(**dict(zeros, eps_a=eps, q=1e6 * (1 + eps), eps_v=0.01 * eps)),
                 History(**dict(zeros, eps_a=eps, q=0.8e6 * (1 + eps), eps_v=-0.01 * eps))]
    out = tmp_path / "new" / "folder"
    paths = plots.stress_strain_figures(entries, histories, out) + plots.peak_figures(entries, out)
    assert [p.name for p in paths] == ["fig5a_q_vs_eps_a.png", "fig5b_eps_v_vs_eps_a.png",
                                       "fig6a_peak_q.png", "fig6b_peak_phi.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert matplotlib.get_backend() == before


@pytest.mark.parametrize("column, value", [("q", math.nan), ("eps_a", math.inf), ("phi", -math.inf),
                                           ("kinetic_energy", math.nan)])
def test_history_refuses_a_non_finite_state(tmp_path, column, value):
    """A row with a NaN where the quantity is always defined (q, eps_a, ...) or an infinity
    anywhere is refused with a ValueError naming the column and the row, and not written; NaN
    where it means undefined (phi) is written as it is."""
    path = tmp_path / "h.csv"
    with HistoryWriter(path, HISTORY_COLUMNS) as writer:
        writer.write(make_row(0))
        with pytest.raises(ValueError, match=rf"row 2, column '{column}'"):
            writer.write(dict(make_row(1), **{column: value}))
        writer.write(make_row(2))
    assert read_history(path).row_count == 2
