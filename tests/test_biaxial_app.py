"""The biaxial app as a subprocess: outputs, flags and errors."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from taichidem.protocol.measure import HISTORY_COLUMNS
from taichidem.record.history import read_history
from taichidem.record.summary import SUMMARY_FIELDS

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
    """A tiny run (n = 5 and discs) exits 0 and writes summary.json with every docs/physics.md field,
    a history.csv per sample with monotonic eps_a, and the four figures."""
    res, out = tiny_run
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert [s["id"] for s in summary["samples"]] == ["S-n5", "S-4"]
    for s in summary["samples"]:
        for f in SUMMARY_FIELDS:
            assert f in s, f
        h = read_history(out / s["id"] / "history.csv")
        assert h.row_count >= 5
        assert np.all(np.diff(h.eps_a) > 0)
        assert h.eps_a[-1] >= 0.01 - 1e-9
        # the summary is the history's: peak q is its largest q, exactly
        assert s["peak_q_Pa"] == float(np.max(h.q))
        assert s["eps_a_at_peak"] == float(h.eps_a[np.argmax(h.q)])
    for name in ("fig5a_q_vs_eps_a.png", "fig5b_eps_v_vs_eps_a.png", "fig6a_peak_q.png", "fig6b_peak_phi.png"):
        assert (out / name).stat().st_size > 1000


@pytest.mark.parametrize("args, word", [
    (["--edges", "2"], "--edges"), (["--strain-rate", "-1"], "--strain-rate"),
    (["--max-strain", "2"], "--max-strain"), (["--element-size", "0"], "--element-size"),
    (["--preset", "huge"], "--preset"), (["--bogus"], "unrecognized"),
    (["--edges", "0", "0"], "each edge count once"), (["--seeds", "1-100000000"], "10000"),
    (["--out", ""], "--out"), (["--threads", str(4 * (os.cpu_count() or 1) + 1)], "--threads"),
    (["--vtk", "--workers", "2", "--edges", "4", "6"], "--vtk captures frames inside a run"),
    (["--element-size", "1e-6", "--preset", "tiny"], "element_size")])
def test_bad_flags_exit_2(args, word, tmp_path):
    """Bad flags stop before any work with exit code 2 and a message naming the flag; the output
    folder is not touched."""
    res = run_app("--out", str(tmp_path / "o"), *args, timeout=60)   # a later --out wins
    assert res.returncode == 2
    assert word in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_help_explains_flags():
    """--help lists every flag with its explanation."""
    res = run_app("--help", timeout=60)
    assert res.returncode == 0
    for flag in ("--edges", "--preset", "--strain-rate", "--max-strain", "--element-size", "--seed", "--out", "--arch"):
        assert flag in res.stdout


def _killed_after_rows(args, out, lines):
    """Run the app with ``args`` into ``out``, SIGKILL it once S-1's history has ``lines``
    lines (past a checkpoint), and check it left the sample unfinished."""
    import signal
    import time
    proc = subprocess.Popen([sys.executable, "-m", "taichidem.apps.biaxial", *args, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    hist = out / "S-1" / "history.csv"
    t0 = time.time()
    while time.time() - t0 < 240:
        if hist.exists() and len(hist.read_text().splitlines()) >= lines:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "S-1" / "done.json").exists()
    return hist


@pytest.mark.slow
def test_killed_run_resumes_bitwise(tmp_path):
    """A run killed (SIGKILL) mid-shear and continued with --resume DIR writes the same history,
    bit for bit, as an uninterrupted run; its summary lists the sample once."""
    args = ["--preset", "tiny", "--edges", "4", "--max-strain", "0.02", "--strain-rate", "2", "--quiet"]
    ref = run_app(*args, "--out", str(tmp_path / "a"))
    assert ref.returncode == 0, ref.stderr[-2000:]
    out = tmp_path / "b"
    hist = _killed_after_rows(args, out, 14)  # header + 13 rows: past the first checkpoint
    res = run_app("--resume", str(out))
    assert res.returncode == 0, res.stderr[-2000:]
    assert "resumed from" in res.stdout
    a = read_history(tmp_path / "a" / "S-1" / "history.csv")
    b = read_history(hist)
    for col in HISTORY_COLUMNS:
        np.testing.assert_array_equal(getattr(a, col), getattr(b, col), err_msg=col)
    assert [s["id"] for s in json.loads((out / "summary.json").read_text())["samples"]] == ["S-1"]


def test_resume_needs_a_run_folder(tmp_path):
    """--resume on a folder this app did not write is refused with exit code 2."""
    res = run_app("--resume", str(tmp_path), timeout=60)
    assert res.returncode == 2 and "run.json" in res.stderr


@pytest.mark.slow
def test_workers_give_the_in_process_results_and_resume_runs_only_what_is_missing(tmp_path):
    """A 2-seed study of the disc sample on 2 worker processes: seed 1's summary values equal
    the in-process run's bit for bit, summary.json has the ensemble table of both seeds, and a
    task folder deleted from the finished study is the only task --resume runs again."""
    args = ["--preset", "tiny", "--edges", "0", "--max-strain", "0.002", "--quiet"]
    one = run_app(*args, "--workers", "1", "--out", str(tmp_path / "one"))
    seeds = run_app(*args, "--seeds", "1-2", "--workers", "2", "--out", str(tmp_path / "seeds"))
    assert one.returncode == 0 and seeds.returncode == 0, (one.stderr + seeds.stderr)[-2000:]
    (a,) = json.loads((tmp_path / "one" / "summary.json").read_text())["samples"]
    doc = json.loads((tmp_path / "seeds" / "summary.json").read_text())
    assert sorted((s["id"], s["seed"]) for s in doc["samples"]) == [("S-4", 1), ("S-4", 2)]
    (b,) = [s for s in doc["samples"] if s["seed"] == 1]
    for field in ("peak_q_Pa", "peak_phi_deg", "max_contraction", "final_eps_v", "steps"):
        assert a[field] == b[field], field
    q = doc["meta"]["ensemble"]["shapes"]["S-4"]["peak_q_Pa"]
    assert q["n"] == 2 and q["mean"] == pytest.approx(np.mean([s["peak_q_Pa"] for s in doc["samples"]]),
                                                      rel=1e-12)
    import shutil
    shutil.rmtree(tmp_path / "seeds" / "S-4-seed2")
    again = run_app("--resume", str(tmp_path / "seeds"), "--quiet")
    assert again.returncode == 0, again.stderr[-2000:]
    assert again.stdout.count("finished before, kept") == 1 and "S-4-seed2: done" in again.stdout


def test_unreachable_scheduler_exits_2_naming_it(tmp_path):
    """--scheduler with nothing listening: one line naming the address, exit code 2."""
    env = dict(ENV, TAICHIDEM_CONNECT_TIMEOUT="2")
    res = subprocess.run([sys.executable, "-m", "taichidem.apps.biaxial", "--preset", "tiny", "--edges",
                          "4", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "x"), "--quiet"],
                         capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 2
    assert "tcp://127.0.0.1:9" in res.stderr and len(res.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_run_json_records_the_conditions_and_a_fast_math_run_resumes_only_on_its_cpu(tmp_path):
    """run.json records what decides the bytes (CPU model and instruction-set flags, fast math,
    precision, versions); --fast-math is a setting (its bytes depend on the CPU), so a resume of
    a fast-math run on another CPU is refused in one line (exit 2) and nothing is touched, while
    a default run carries no such condition."""
    from taichidem.engine.runtime import cpu_info
    out = tmp_path / "fast"
    res = run_app("--preset", "tiny", "--edges", "4", "--max-strain", "0.002", "--fast-math",
                  "--workers", "1", "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads((out / "run.json").read_text())
    cond = doc["conditions"]
    assert doc["settings"]["fast_math"] is True and cond["fast_math"] is True
    assert cond["cpu"] == cpu_info() and cond["precision"] == "f64"
    assert {"python", "taichi", "numpy"} <= set(cond) and "python" in doc["code"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["meta"]["conditions"]["fast_math"] is True
    doc["conditions"]["cpu"] = dict(cond["cpu"], model="Another CPU", isa=["sse4_2"])
    (out / "run.json").write_text(json.dumps(doc))
    before = (out / "S-1" / "history.csv").read_bytes()
    res = run_app("--resume", str(out), timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "--fast-math" in res.stderr and "Another CPU" in res.stderr
    assert (out / "S-1" / "history.csv").read_bytes() == before
    # the same folder made without --fast-math resumes wherever it is (the bytes do not depend on the CPU)
    plain = tmp_path / "plain"
    assert run_app("--preset", "tiny", "--edges", "4", "--max-strain", "0.002", "--workers", "1",
                   "--out", str(plain), "--quiet").returncode == 0
    doc = json.loads((plain / "run.json").read_text())
    assert doc["settings"]["fast_math"] is False and doc["conditions"]["fast_math"] is False
    doc["conditions"]["cpu"] = dict(doc["conditions"]["cpu"], model="Another CPU")
    (plain / "run.json").write_text(json.dumps(doc))
    res = run_app("--resume", str(plain), timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]


@pytest.mark.slow
def test_resume_on_workers_reruns_a_truncated_history(tmp_path):
    """A run on workers whose finished sample's history.csv was cut short is not kept by
    --resume: the sample runs again (one line names the file) and its history comes back byte
    for byte; the summary is the uninterrupted run's. (A swapped or edited record:
    tests/test_ensemble.py, the same check.)"""
    args = ["--preset", "tiny", "--edges", "0", "4", "--max-strain", "0.004", "--workers", "2", "--quiet"]
    out = tmp_path / "r"
    assert run_app(*args, "--out", str(out)).returncode == 0
    hist = out / "S-1" / "history.csv"
    good, summary = hist.read_bytes(), (out / "summary.json").read_bytes()
    hist.write_bytes(b"".join(good.splitlines(keepends=True)[:4]))
    res = run_app("--resume", str(out))
    assert res.returncode == 0, res.stderr[-2000:]
    assert "S-1: " in res.stdout and "running it again" in res.stdout, res.stdout
    assert "finished before, kept" not in res.stdout.split("S-1")[1].split("\n")[0]
    assert hist.read_bytes() == good

    def results(text):  # the samples' results, without the run times and where they ran
        return [{k: v for k, v in e.items() if not k.endswith(("_s", "_per_s")) and k not in ("host",)}
                for e in json.loads(text)["samples"]]
    assert results((out / "summary.json").read_bytes()) == results(summary)


@pytest.mark.slow
def test_killed_vtk_run_resumes_its_paraview_series(tmp_path):
    """A --vtk run killed mid-shear and continued with --resume ends with the uninterrupted
    run's ParaView series: the same frame files with the same bytes, the same index (before:
    the series stopped at the kill, exit code 0)."""
    args = ["--preset", "tiny", "--edges", "4", "--max-strain", "0.02", "--strain-rate", "2", "--quiet",
            "--workers", "1", "--vtk", "--frames", "10"]
    ref = run_app(*args, "--out", str(tmp_path / "a"))
    assert ref.returncode == 0, ref.stderr[-2000:]
    out = tmp_path / "b"
    _killed_after_rows(args, out, 20)  # past the first checkpoint
    # a frame from before the checkpoint changed since: it cannot be made again, so the resume
    # is refused in one line naming it, and nothing is touched
    import shutil
    edited = tmp_path / "c"
    shutil.copytree(out, edited)
    first = edited / "S-1" / "vtk" / "S-1_0000.vtu"
    first.write_bytes(first.read_bytes().replace(b"radius", b"RADIUS", 1))
    def files(folder):  # what the sample holds (a temporary file the kill left may be cleaned)
        return {p.name: p.read_bytes() for p in folder.rglob("*") if p.is_file() and not p.name.startswith(".")}
    before = files(edited / "S-1")
    res = run_app("--resume", str(edited))
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert len(res.stderr.strip().splitlines()) == 1 and "S-1_0000.vtu" in res.stderr
    assert files(edited / "S-1") == before
    res = run_app("--resume", str(out))
    assert res.returncode == 0, res.stderr[-2000:]
    a, b = tmp_path / "a" / "S-1" / "vtk", out / "S-1" / "vtk"
    assert (b / "S-1.sha256.json").is_file()
    names = sorted(p.name for p in a.iterdir())
    assert sorted(p.name for p in b.iterdir()) == names and len(names) > 10
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
