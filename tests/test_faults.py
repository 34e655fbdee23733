"""Faults on the apps and files side: run identity, reused folders, damaged files on --resume,
kill -9 and SIGTERM, full and read-only disks, the GIF limits and the run guard.

Each probe asserts the message (one line ``error: ...`` naming the file or flag), the exit code,
and that nothing written before was lost (files byte for byte, whole history rows, no
temporary file left). The runs are tiny (60 x 120 mm box, hexagons, 0.2 % axial strain: a few
seconds each). In-process probes call an app's ``main(argv)`` with ``--threads 2`` (the test
session's Taichi settings, tests/conftest.py); the others run the app as a subprocess.
"""
import errno
import hashlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from taichidem.apps import biaxial
from taichidem.apps.cli import AppError
from taichidem.engine import checkpoint
from taichidem.protocol.measure import HISTORY_COLUMNS
from taichidem.record.files import LOCK_NAME, FolderLock
from taichidem.record.history import read_columns, read_history

ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
TINY = ["--preset", "tiny", "--edges", "6", "--max-strain", "0.002", "--quiet"]


def app(*args, timeout=240, cwd=None, module="taichidem.apps.biaxial"):
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=ENV, cwd=cwd)


def error_line(stderr: str) -> str:
    """The one line an app printed on stderr; fails when there is not exactly one."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert lines[0].startswith("error: "), lines[0]
    return lines[0]


def listing(folder: Path) -> dict:
    """Every file under ``folder`` (the lock file aside) with the sha256 of its bytes and its
    mtime: equal listings mean nothing was written, changed or removed."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name != LOCK_NAME:
            out[str(p.relative_to(folder))] = (hashlib.sha256(p.read_bytes()).hexdigest(),
                                               p.stat().st_mtime_ns)
    return out


def temps(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*.tmp"))


def run_inprocess(*args) -> int:
    return biaxial.main([*map(str, args), "--threads", "2"])


def git_head() -> str | None:
    res = subprocess.run(["git", "-C", str(Path(biaxial.__file__).parent), "rev-parse", "HEAD"],
                         capture_output=True, text=True)
    return res.stdout.strip() or None


def same_checkout(folder: Path) -> None:
    """A resume compares code versions: skip if the checkout moved to another commit since the
    run in ``folder`` was made (a commit during the test session), which --resume refuses."""
    code = json.loads((folder / "run.json").read_text())["code"]
    if code["git"] is not None and code["git"] != git_head():
        pytest.skip("the checkout moved to another commit during the session")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two finished tiny runs: seed 1 (``a``) and seed 2 (``b``), same settings otherwise."""
    root = tmp_path_factory.mktemp("runs")
    for name, seed in (("a", 1), ("b", 2)):
        assert run_inprocess(*TINY, "--seed", seed, "--out", root / name) == 0
    return root


@pytest.fixture
def run_a(runs, tmp_path):
    """A copy of the finished seed-1 run, to damage."""
    folder = tmp_path / "a"
    shutil.copytree(runs / "a", folder)
    return folder


@pytest.fixture
def unfinished_a(run_a):
    """The seed-1 run as if killed after its consolidation checkpoint: done.json removed (the
    checkpoint holds 1 history row, history.csv all 6)."""
    (run_a / "S-2" / "done.json").unlink()
    return run_a


# ---------------------------------------------------------------------------------------------
# Run identity and reused folders
# ---------------------------------------------------------------------------------------------
def test_every_file_of_a_run_carries_its_fingerprint(runs):
    """run.json holds the settings, the code version and their fingerprint; history.json,
    done.json and the checkpoint's meta carry the same fingerprint and the sample id; the two
    seeds' fingerprints differ."""
    prints = []
    for name in ("a", "b"):
        folder = runs / name
        doc = json.loads((folder / "run.json").read_text())
        fp = doc["fingerprint"]
        assert doc["settings"]["seed"] == (1 if name == "a" else 2)
        assert doc["code"]["taichidem"] and (doc["code"]["git"] or doc["code"]["source"])
        sdir = folder / "S-2"
        assert json.loads((sdir / "history.json").read_text())["fingerprint"] == fp
        assert json.loads((sdir / "done.json").read_text())["fingerprint"] == fp
        meta = checkpoint.meta_of(checkpoint.load(sdir / "checkpoint.npz"))
        assert (meta["fingerprint"], meta["sample_id"]) == (fp, "S-2")
        assert json.loads((folder / "summary.json").read_text())["meta"]["fingerprint"] == fp
        prints.append(fp)
    assert prints[0] != prints[1]


@pytest.mark.slow
def test_default_folder_is_fresh_each_time(tmp_path):
    """The main command with no --out: a complete run folder under ./taichidem-out/biaxial,
    exit code 0; a second run in the same second takes the next name (the folder picker is
    the app's, called directly: a second subprocess run would only repeat the first)."""
    from taichidem.apps.biaxial import DEFAULT_ROOT
    from taichidem.studies.biaxial import RUN_FOLDER
    discs = ["--preset", "tiny", "--edges", "0", "--max-strain", "0.001", "--quiet"]
    res = app(*discs, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "output: taichidem-out/biaxial/run-" in res.stdout
    root = tmp_path / DEFAULT_ROOT
    (first,) = sorted(root.iterdir())
    assert first.name.startswith("run-")
    assert json.loads((first / "summary.json").read_text())["samples"][0]["id"] == "S-4"
    a, b = RUN_FOLDER.fresh(root), RUN_FOLDER.fresh(root)
    assert len({first, a, b}) == 3 and all(p.is_dir() and not any(p.iterdir()) for p in (a, b))


def test_reused_folder_is_refused_and_left_alone(run_a):
    """A new run given the folder of a finished run exits 2 with one line naming the folder and
    the ways out; every file there stays as it was."""
    before = listing(run_a)
    res = app(*TINY, "--seed", "2", "--out", run_a, timeout=60)
    assert res.returncode == 2
    line = error_line(res.stderr)
    assert f"--out {run_a} is not empty" in line and "--overwrite" in line and "--resume" in line
    assert listing(run_a) == before


def test_issue_reproduction_seed_2_never_takes_seed_1s_results(run_a):
    """The issue's case: seed 1 finished in X, then a seed-2 run in X (killed in the issue)
    and --resume X. The seed-2 run is refused before it writes anything, so X stays seed 1's
    and --resume reports seed 1's numbers as seed 1's, bit for bit."""
    same_checkout(run_a)
    summary = json.loads((run_a / "summary.json").read_text())
    proc = subprocess.Popen([sys.executable, "-m", "taichidem.apps.biaxial", *TINY, "--seed", "2",
                             "--out", str(run_a)], stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2 and "not empty" in error_line(err)
    res = app("--resume", run_a)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "S-2: finished before, kept" in res.stdout
    again = json.loads((run_a / "summary.json").read_text())
    assert again["meta"]["seed"] == 1 and again["samples"] == summary["samples"]


@pytest.mark.slow
def test_overwrite_deletes_only_what_the_app_wrote(run_a):
    """--overwrite replaces the earlier run: its files go (run.json, summary, figures, the
    sample's files), a file of the user's in the folder and in the sample folder stays, and
    the new run's files carry the new fingerprint."""
    old = json.loads((run_a / "run.json").read_text())["fingerprint"]
    (run_a / "notes.txt").write_text("mine\n")
    (run_a / "S-2" / "mine.txt").write_text("also mine\n")
    (run_a / "S-1").mkdir()                    # an old sample folder of ours, not in the new run
    (run_a / "S-1" / "history.csv").write_text("step\n0\n")
    res = app(*TINY, "--seed", "2", "--out", run_a, "--overwrite")
    assert res.returncode == 0, res.stderr[-2000:]
    assert (run_a / "notes.txt").read_text() == "mine\n"
    assert (run_a / "S-2" / "mine.txt").read_text() == "also mine\n"
    assert not (run_a / "S-1").exists()
    new = json.loads((run_a / "run.json").read_text())["fingerprint"]
    assert new != old
    assert json.loads((run_a / "S-2" / "done.json").read_text())["fingerprint"] == new
    assert json.loads((run_a / "summary.json").read_text())["meta"]["seed"] == 2


def test_resume_and_overwrite_together_refused(run_a):
    """--resume with --overwrite is refused (one line, exit 2), the folder untouched."""
    before = listing(run_a)
    res = app("--resume", run_a, "--overwrite", timeout=60)
    assert res.returncode == 2 and "choose one" in error_line(res.stderr)
    assert listing(run_a) == before


def test_resume_refuses_other_flags(run_a):
    """--resume takes the run's settings: a result flag given with it is refused, naming it."""
    before = listing(run_a)
    res = app("--resume", run_a, "--seed", "3", timeout=60)
    assert res.returncode == 2 and "drop --seed" in error_line(res.stderr)
    assert listing(run_a) == before


def test_folder_in_use_is_refused(run_a):
    """A folder another process is using (its lock held) is refused for --resume, naming the
    folder; nothing is written."""
    before = listing(run_a)
    with FolderLock(run_a):
        res = app("--resume", run_a, timeout=60)
    assert res.returncode == 2
    line = error_line(res.stderr)
    assert str(run_a) in line and "in use by another running process" in line
    assert listing(run_a) == before


# ---------------------------------------------------------------------------------------------
# --resume of a folder whose files are damaged or from another run: exit 2, one line naming
# the file, before any work (the folder is left byte for byte as it was)
# ---------------------------------------------------------------------------------------------
def _from_b(name):
    def damage(folder, runs):
        shutil.copy(runs / "b" / "S-2" / name, folder / "S-2" / name)
    return damage


def _truncate(rel, keep=0.5):
    def damage(folder, runs):
        p = folder / rel
        data = p.read_bytes()
        p.write_bytes(data[:int(len(data) * keep)])
    return damage


def _write(rel, text):
    def damage(folder, runs):
        (folder / rel).write_text(text)
    return damage


def _delete(rel):
    def damage(folder, runs):
        (folder / rel).unlink()
    return damage


def _history_rows(rel, keep):
    def damage(folder, runs):
        p = folder / rel
        lines = p.read_text().splitlines(keepends=True)
        p.write_text("".join(lines[:1 + keep]))
    return damage


def _edit_run(change):
    def damage(folder, runs):
        p = folder / "run.json"
        doc = json.loads(p.read_text())
        change(doc)
        p.write_text(json.dumps(doc))
    return damage


def _other_code(doc):
    doc["code"] = dict(doc["code"], git="0" * 40, source=None)


def _other_seed(doc):
    doc["settings"]["seed"] = 2


# (id, finished run?, damage, file named, words in the message)
DAMAGED = [
    ("done-from-seed-2", True, _from_b("done.json"), "S-2/done.json", ["belongs to another run"]),
    ("history-sidecar-from-seed-2", True, _from_b("history.json"), "S-2/history.json",
     ["belongs to another run"]),
    ("checkpoint-from-seed-2", False, _from_b("checkpoint.npz"), "S-2/checkpoint.npz",
     ["belongs to another run"]),
    ("run-json-truncated", True, _truncate("run.json"), "run.json", ["damaged", "not JSON"]),
    ("run-json-missing", True, _delete("run.json"), "run.json", ["no run.json"]),
    ("run-json-old-format", True, _write("run.json", '{"argv": []}'), "run.json",
     ["damaged or from an older taichidem"]),
    ("run-json-other-code", True, _edit_run(_other_code), "run.json",
     ["made by taichidem", "bit for bit"]),
    ("run-json-edited-settings", True, _edit_run(_other_seed), "run.json",
     ["does not match its flags and settings"]),
    ("done-json-truncated", True, _truncate("S-2/done.json"), "S-2/done.json", ["is damaged"]),
    ("done-json-not-ours", True, _write("S-2/done.json", '{"entry": 1}'), "S-2/done.json",
     ["is damaged"]),
    ("checkpoint-truncated", False, _truncate("S-2/checkpoint.npz"), "S-2/checkpoint.npz",
     ["is damaged"]),
    ("checkpoint-garbage", False, _write("S-2/checkpoint.npz", "not a zip file\n"),
     "S-2/checkpoint.npz", ["is damaged"]),
    ("history-short-of-done", True, _history_rows("S-2/history.csv", 3), "S-2/history.csv",
     ["has 3 rows", "recorded 6"]),
    ("history-missing-done", True, _delete("S-2/history.csv"), "S-2/history.csv", ["is missing"]),
    ("history-missing-checkpoint", False, _delete("S-2/history.csv"), "S-2/history.csv",
     ["is missing"]),
    ("history-short-of-checkpoint", False, _history_rows("S-2/history.csv", 0), "S-2/history.csv",
     ["do not begin with the 1 rows"]),
    ("history-bad-line", True, _write("S-2/history.csv", "step,q\n1,2\nx,y,z\n"),
     "S-2/history.csv", ["is damaged"]),
    ("history-sidecar-missing", True, _delete("S-2/history.json"), "S-2/history.csv",
     ["is damaged", "history.json is missing"]),
]


@pytest.mark.parametrize("finished, damage, name, words", [c[1:] for c in DAMAGED],
                         ids=[c[0] for c in DAMAGED])
def test_resume_refuses_damaged_or_foreign_file(runs, run_a, finished, damage, name, words):
    """--resume of a folder with one damaged, missing or foreign file exits 2 with one line
    naming the file and what is wrong, before any work: every file stays byte for byte."""
    same_checkout(run_a)
    if not finished:
        (run_a / "S-2" / "done.json").unlink()
    damage(run_a, runs)
    before = listing(run_a)
    res = app("--resume", run_a, timeout=60)
    assert res.returncode == 2, res.stdout[-1000:] + res.stderr[-1000:]
    line = error_line(res.stderr)
    assert str(run_a / name) in line, line
    for w in words:
        assert w in line, (w, line)
    assert listing(run_a) == before


@pytest.mark.slow
def test_resume_of_unfinished_run_continues_bitwise(runs, unfinished_a):
    """The same folder undamaged (killed after its checkpoint): --resume continues from the
    checkpoint and ends with the uninterrupted run's history, bit for bit."""
    same_checkout(unfinished_a)
    res = app("--resume", unfinished_a)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "resumed from" in res.stdout
    a, b = read_history(runs / "a" / "S-2" / "history.csv"), read_history(unfinished_a / "S-2" / "history.csv")
    for col in HISTORY_COLUMNS:
        np.testing.assert_array_equal(getattr(a, col), getattr(b, col), err_msg=col)


# ---------------------------------------------------------------------------------------------
# kill -9, SIGTERM, Ctrl-C: what a killed run leaves, and what the next use of the folder does
# ---------------------------------------------------------------------------------------------
def test_temporaries_of_a_killed_run_are_removed_on_resume(run_a):
    """Temporary files as a kill -9 leaves them (summary, figure, GIF, checkpoint) are deleted
    by the next --resume of the folder; a file of the user's with .tmp stays; exit 0."""
    same_checkout(run_a)
    left = [run_a / ".summary.json.k3j2.tmp", run_a / ".fig5a_q_vs_eps_a.png.x1.tmp",
            run_a / "S-2" / ".S-2.gif.a9.tmp", run_a / "S-2" / "checkpoint.npz.q7.tmp"]
    for p in left:
        p.write_bytes(b"half a file")
    (run_a / "mine.tmp").write_text("not the app's\n")
    res = app("--resume", run_a)
    assert res.returncode == 0, res.stderr[-2000:]
    assert temps(run_a) == ["mine.tmp"]


def _start(out, *extra):
    return subprocess.Popen([sys.executable, "-m", "taichidem.apps.biaxial", "--preset", "tiny",
                             "--edges", "6", "--max-strain", "0.01", "--quiet", "--out", str(out),
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def _wait_rows(hist: Path, rows: int, proc, timeout=180):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if hist.exists() and len(hist.read_text().splitlines()) >= 1 + rows:
            return
        if proc.poll() is not None:
            raise AssertionError(f"the run ended early: {proc.returncode}")
        time.sleep(0.02)
    raise AssertionError("no rows in time")


@pytest.mark.slow
def test_signal_mid_run_keeps_partial_summary(tmp_path, sig=signal.SIGTERM):
    """SIGTERM in the middle of shearing ends the run as Ctrl-C does (the handler raises the
    same KeyboardInterrupt that SIGINT raises): exit code 130, summary.json written with
    meta.interrupted and the sample's rows so far, every history row written before the signal
    still there, no temporary file left; --resume then finishes the run."""
    out = tmp_path / "run"
    proc = _start(out)
    hist = out / "S-2" / "history.csv"
    _wait_rows(hist, 4, proc)
    seen = read_columns(hist)["step"]
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "interrupted: the rows recorded so far are kept" in stdout
    assert "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["meta"]["interrupted"] is True and summary["samples"][0]["id"] == "S-2"
    kept = read_columns(hist)["step"]
    np.testing.assert_array_equal(kept[:len(seen)], seen)
    assert temps(out) == [] and not (out / "S-2" / "done.json").exists()
    same_checkout(out)
    res = app("--resume", out)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads((out / "summary.json").read_text())["meta"]["interrupted"] is False


# ---------------------------------------------------------------------------------------------
# A full disk and a read-only folder (in-process: the writers see OSError as a real disk gives)
# ---------------------------------------------------------------------------------------------
class FullDisk:
    """Files whose name contains ``match`` get ``room`` bytes in all; the write past that writes
    what fits, then raises OSError(ENOSPC) with no file name, as a real full disk does. Covers
    Python file objects (``open``, ``os.fdopen``) and ``os.write`` (Linux: /proc/self/fd)."""

    def __init__(self, monkeypatch, match: str, room: int = 0):
        self.match, self.room, self.hits = match, room, 0
        real_open, real_fdopen, real_write = io.open, os.fdopen, os.write
        disk = self

        class Limited:
            def __init__(self, f):
                self._f = f

            def write(self, data):
                return disk.take(len(data), lambda n: self._f.write(data[:n]))

            def writelines(self, parts):
                for part in parts:
                    self.write(part)

            def __getattr__(self, name):
                return getattr(self._f, name)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self._f.close()

        def wrap(f, name):
            mode = getattr(f, "mode", "")
            writing = any(c in str(mode) for c in "wax+")
            return Limited(f) if writing and self.match in os.path.basename(str(name)) else f

        def fake_open(file, mode="r", *args, **kw):
            return wrap(real_open(file, mode, *args, **kw), file)

        def fake_fdopen(fd, *args, **kw):
            return wrap(real_fdopen(fd, *args, **kw), os.readlink(f"/proc/self/fd/{fd}"))

        def fake_write(fd, data):
            try:
                name = os.readlink(f"/proc/self/fd/{fd}")
            except OSError:
                name = ""
            if self.match in os.path.basename(name):
                return self.take(len(data), lambda n: real_write(fd, bytes(data[:n])))
            return real_write(fd, data)

        monkeypatch.setattr("builtins.open", fake_open)
        monkeypatch.setattr(io, "open", fake_open)
        monkeypatch.setattr(os, "fdopen", fake_fdopen)
        monkeypatch.setattr(os, "write", fake_write)

    def take(self, n, write):
        if n <= self.room:
            self.room -= n
            return write(n)
        if self.room:
            write(self.room)
            self.room = 0
        self.hits += 1
        raise OSError(errno.ENOSPC, "No space left on device")


needs_proc = pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc/self/fd")


@pytest.mark.slow
@needs_proc
@pytest.mark.parametrize("match, room, named", [
    ("run.json", 0, "run.json"),
    ("history.csv", 600, "S-2/history.csv"),
    ("checkpoint.npz", 0, "S-2/checkpoint.npz"),
    ("S-2.gif", 50_000, "S-2/S-2.gif"),
    ("summary.json", 100, "summary.json"),
    ("fig5b", 1000, "fig5b_eps_v_vs_eps_a.png"),
], ids=["run.json", "history", "checkpoint", "gif", "summary", "figure"])
def test_full_disk_is_one_line_and_leaves_no_partial_file(tmp_path, monkeypatch, capsys, match,
                                                          room, named):
    """The disk fills up while one file is written: exit code 2, one line naming that file and
    the fix; no temporary file; that file is absent (atomic ones) or holds whole rows only (the
    history); what was written before it is intact (whole history rows, a loadable checkpoint,
    a complete done.json and summary)."""
    out = tmp_path / "run"
    disk = FullDisk(monkeypatch, match, room)
    code = run_inprocess(*TINY, "--gif", "--frames", "2", "--out", out)
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert code == 2 and disk.hits >= 1
    line = error_line(err)
    assert f"{out / named}: No space left on device [errno 28]; free some disk space" in line, line
    assert temps(out) == []
    sdir = out / "S-2"
    if match == "run.json":
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]
        return
    if match != "history.csv":
        assert not (out / named).exists()
    text = (sdir / "history.csv").read_text()
    assert text.endswith("\n")  # whole rows only, whatever failed
    rows = read_history(sdir / "history.csv").row_count
    assert rows == len(text.splitlines()) - 1
    if match == "history.csv":
        assert len(text.encode()) <= room
    if match == "checkpoint.npz":  # the first checkpoint, at the end of consolidation
        assert rows == 0
    if match == "S-2.gif":  # the GIF fails at its first frames: the row and checkpoint are in
        assert rows == 1
        assert len(checkpoint.meta_of(checkpoint.load(sdir / "checkpoint.npz"))["rows"]) == 1
    if match in ("summary.json", "fig5b"):  # the sample had finished
        assert rows == 6 and json.loads((sdir / "done.json").read_text())["rows"] == 6
    if match == "fig5b":
        assert json.loads((out / "summary.json").read_text())["samples"][0]["id"] == "S-2"
        assert (out / "fig5a_q_vs_eps_a.png").read_bytes()[:4] == b"\x89PNG"


@needs_proc
def test_after_a_full_disk_resume_completes(tmp_path, monkeypatch, capsys):
    """The disk full at the summary, then space freed: --resume keeps the finished sample and
    writes the summary (the run was not lost)."""
    out = tmp_path / "run"
    FullDisk(monkeypatch, "summary.json", 0)
    assert run_inprocess(*TINY, "--out", out) == 2
    monkeypatch.undo()
    capsys.readouterr()
    assert biaxial.main(["--resume", str(out), "--threads", "2"]) == 0
    assert "S-2: finished before, kept" in capsys.readouterr().out
    assert json.loads((out / "summary.json").read_text())["samples"][0]["id"] == "S-2"


def test_read_only_output_folder(tmp_path, monkeypatch, capsys):
    """An output folder nobody may write to: exit code 2, one line naming it and the fix,
    nothing written. (As root, chmod does not stop writes: then the system calls refuse as a
    read-only folder does, through a patched os.open.)"""
    folder = tmp_path / "ro"
    folder.mkdir()
    (folder / "keep.txt").write_text("earlier\n")
    folder.chmod(0o555)
    try:
        if os.access(folder, os.W_OK):  # root
            real = os.open

            real_mkdir = os.mkdir

            def refuse(path, flags, *args, **kw):
                if str(path).startswith(str(folder)) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
                    raise PermissionError(errno.EACCES, "Permission denied", str(path))
                return real(path, flags, *args, **kw)

            def refuse_mkdir(path, *args, **kw):
                if str(path).startswith(str(folder)):
                    raise PermissionError(errno.EACCES, "Permission denied", str(path))
                return real_mkdir(path, *args, **kw)
            monkeypatch.setattr(os, "open", refuse)
            monkeypatch.setattr(os, "mkdir", refuse_mkdir)
        code = run_inprocess(*TINY, "--out", folder / "run")
        monkeypatch.undo()
        line = error_line(capsys.readouterr().err)
    finally:
        folder.chmod(0o755)
    assert code == 2
    assert str(folder / "run") in line and "you may write to" in line, line
    assert sorted(p.name for p in folder.iterdir()) == ["keep.txt"]
    assert (folder / "keep.txt").read_text() == "earlier\n"


def test_out_under_a_file_is_refused_up_front(tmp_path):
    """--out inside a regular file: one line naming it, exit 2, the file untouched."""
    f = tmp_path / "file"
    f.write_text("x")
    res = app(*TINY, "--out", f / "run", timeout=60)
    assert res.returncode == 2 and "is a file, not a folder" in error_line(res.stderr)
    assert f.read_text() == "x"


# ---------------------------------------------------------------------------------------------
# GIF limits, refused before any work
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["--max-strain", "0.005", "--frames", "6"],
     ["--frames 6: more than the 5 history rows", "0.1 % of axial strain", "allowed [1, 5]"]),
    (["--max-strain", "0.5", "--frames", "400"],
     ["about 61 MB", "above the 50 MB cap", "--frames 329 or fewer", "--large-gif"]),
], ids=["frames-above-rows", "size-above-cap"])
def test_gif_limits(tmp_path, args, words):
    """--gif with more frames than history rows, or a GIF estimated above the cap, exits 2 with
    one line giving the reason and the allowed values; no folder is made."""
    res = app("--preset", "tiny", "--edges", "6", "--gif", *args, "--out", tmp_path / "o", timeout=60)
    assert res.returncode == 2
    line = error_line(res.stderr)
    for w in words:
        assert w in line, (w, line)
    assert not (tmp_path / "o").exists()


def test_gif_needs_the_free_disk_space(tmp_path, monkeypatch):
    """--large-gif lifts the size cap, not the free disk space: GIFs estimated above it are
    refused, naming the folder and its free space."""
    from collections import namedtuple

    from taichidem.studies.biaxial import check_gif
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 10**6, 10**6))
    settings = dict(max_strain=0.5, record_strain=0.001, edges=[4, 6])
    with pytest.raises(ValueError, match=r"about 121 MB, .* has 1 MB free"):
        check_gif(settings, tmp_path / "o", frames=400, large=True)


# ---------------------------------------------------------------------------------------------
# The run guard in the app
# ---------------------------------------------------------------------------------------------
def test_blow_up_ends_with_one_line_exit_1_and_keeps_the_summary(tmp_path, monkeypatch, capsys):
    """A body's velocity turned NaN after the third history row: the guard stops the run at the
    next chunk with one line naming step, body and quantity, exit code 1 (not a user error);
    summary.json keeps the sample's rows so far and says why it stopped, the last good state is
    written and loads, the history keeps its rows."""
    from taichidem.protocol.biaxial import BiaxialRun
    real = BiaxialRun._shear_interval

    def shear_then_break(self):
        events = real(self)
        if len(self.rows) == 3:
            self.simulation.world.slot.body_velocity[2] = [np.nan, 0.0]
        return events
    monkeypatch.setattr(BiaxialRun, "_shear_interval", shear_then_break)
    out = tmp_path / "run"
    code = run_inprocess(*TINY, "--out", out)
    captured = capsys.readouterr()
    assert code == 1
    line = error_line(captured.err)
    assert "simulation stopped by the run guard: step" in line and "body 2 has a non-finite velocity" in line
    summary = json.loads((out / "summary.json").read_text())
    assert "non-finite" in summary["meta"]["stopped_by_guard"]
    assert read_history(out / "S-2" / "history.csv").row_count == 3
    good = checkpoint.load(out / "S-2" / "last_good.npz")
    assert np.isfinite(good["state_body_velocity"]).all()
    assert not (out / "S-2" / "done.json").exists()


# ---------------------------------------------------------------------------------------------
# The run guard of sample making
# ---------------------------------------------------------------------------------------------
def _tiny_spec():
    from taichidem.sample.packing import SampleSpec
    # 7 discs, 4 stages of 50 steps: about 0.3 s once compiled
    return SampleSpec(edges=0, width=0.04, height=0.04, growth_stages=4, growth_steps=50,
                      settle_steps_max=1000, seed=1)


def test_sample_that_blows_up_is_one_line_naming_step_body_quantity(monkeypatch, capsys):
    """A growth run past its critical step (the critical step reported 8x too long: dt = 4x the
    true one) diverges in the first stage: make_sample raises SimulationError at the end of
    that stage naming the phase, the step, the body and the quantity, instead of returning a
    sample; through the apps' wrapper it is one line and exit code 1."""
    from taichidem.apps.cli import app_main
    from taichidem.engine.errors import SimulationError
    from taichidem.engine.simulation import Simulation
    from taichidem.protocol.preparation import make_sample
    real = Simulation.critical_dt
    monkeypatch.setattr(Simulation, "critical_dt", lambda self: 8.0 * real(self))
    with pytest.raises(SimulationError) as info:
        make_sample(_tiny_spec())
    err = info.value
    assert err.step == 50 and err.body is not None and err.quantity
    assert str(err).startswith("sample generation, growth stage 1 of 4, step 50: ")
    assert app_main(lambda argv: make_sample(_tiny_spec()) and 0, []) == 1
    line = error_line(capsys.readouterr().err)
    assert "run guard: sample generation, growth stage 1 of 4, step 50" in line


def test_sample_guard_only_reads(monkeypatch):
    """The sample's guard runs after every growth stage and settling chunk and changes no
    number: the guarded sample is bit for bit the sample made with the guard switched off."""
    from taichidem.protocol import preparation
    real, calls = preparation.check_growth, []

    def counted(sim, **kw):
        calls.append(kw["where"])
        real(sim, **kw)
    monkeypatch.setattr(preparation, "check_growth", counted)
    guarded = preparation.make_sample(_tiny_spec())
    assert calls[:4] == [f"growth stage {k} of 4" for k in range(1, 5)] and "settling" in calls
    monkeypatch.setattr(preparation, "check_growth", lambda sim, **kw: None)
    bare = preparation.make_sample(_tiny_spec())
    a, b = guarded.description, bare.description
    for name in ("body_position", "body_angle", "disc_radius", "disc_offset"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert (guarded.settle_ratio, guarded.generation_steps) == (bare.settle_ratio, bare.generation_steps)


# ---------------------------------------------------------------------------------------------
# The writers under a full disk, and the one wrapper of the apps
# ---------------------------------------------------------------------------------------------
def _frame(k):
    return np.full((20, 30, 3), 40 * k, np.uint8)


@needs_proc
def test_gif_full_disk_leaves_no_file(tmp_path, monkeypatch):
    """A GIF whose disk fills up mid-frame: the OSError names the GIF; closing publishes
    nothing, no temporary file; an older GIF at that path is kept as it was."""
    from taichidem.show.gif import GifWriter
    path = tmp_path / "a.gif"
    path.write_bytes(b"GIF89a older")
    FullDisk(monkeypatch, "a.gif", 900)
    gif = GifWriter(path, fps=5)
    with pytest.raises(OSError) as info:
        for k in range(50):
            gif.append(_frame(k % 6))
    gif.close()
    monkeypatch.undo()
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert path.read_bytes() == b"GIF89a older" and temps(tmp_path) == []


def test_gif_error_in_with_block_leaves_no_file_interrupt_keeps_frames(tmp_path):
    """A with block ended by an error leaves no file; one ended by KeyboardInterrupt writes the
    frames so far (a valid GIF); no temporary file either way."""
    from taichidem.show.gif import GifWriter, frame_count_of
    with pytest.raises(RuntimeError), GifWriter(tmp_path / "err.gif") as gif:
        gif.append(_frame(1))
        raise RuntimeError("render failed")
    with pytest.raises(KeyboardInterrupt), GifWriter(tmp_path / "int.gif") as gif:
        gif.append(_frame(1))
        gif.append(_frame(2))
        raise KeyboardInterrupt
    assert not (tmp_path / "err.gif").exists()
    assert frame_count_of(tmp_path / "int.gif") == 2
    assert temps(tmp_path) == []


@needs_proc
@pytest.mark.parametrize("what", ["png", "figure", "json"])
def test_atomic_writers_keep_the_old_file_on_a_full_disk(tmp_path, monkeypatch, what):
    """write_png, save_figure and write_json on a full disk: OSError(ENOSPC) naming the file,
    the earlier file byte for byte, no temporary file."""
    from matplotlib.figure import Figure

    from taichidem.record.files import write_json
    from taichidem.show.gif import write_png
    from taichidem.show.plots import save_figure
    path = tmp_path / f"out.{what}"
    path.write_bytes(b"earlier")
    FullDisk(monkeypatch, path.name, 50)
    with pytest.raises(OSError) as info:
        if what == "png":
            write_png(path, np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8))
        elif what == "figure":
            fig = Figure()
            fig.subplots().plot([0, 1], [1, 0])
            save_figure(fig, path)
        else:
            write_json(path, {"rows": list(range(100))})
    monkeypatch.undo()
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert path.read_bytes() == b"earlier" and temps(tmp_path) == []


@needs_proc
def test_history_full_disk_keeps_whole_rows(tmp_path, monkeypatch):
    """A history row that does not fit: the file is cut back to the rows before it (read back
    exactly), the OSError names the CSV; after space is freed the writer goes on."""
    from taichidem.record.history import HistoryWriter
    path = tmp_path / "history.csv"
    disk = FullDisk(monkeypatch, "history.csv", 60)
    writer = HistoryWriter(path, ["step", "q"], meta={"fingerprint": "f"})
    written = 0
    with pytest.raises(OSError) as info:
        for i in range(100):
            writer.write({"step": i, "q": 1.0 / (i + 1)})
            written += 1
    assert info.value.filename == str(path) and info.value.errno == errno.ENOSPC
    assert written >= 1
    data = read_columns(path)
    assert data["step"].tolist() == list(range(written))
    disk.room = 10**6
    writer.write({"step": written, "q": 0.5})
    writer.close()
    monkeypatch.undo()
    assert read_columns(path)["step"].tolist() == list(range(written + 1))
    assert json.loads((tmp_path / "history.json").read_text())["fingerprint"] == "f"


def _raise(exc):
    def run(argv):
        raise exc
    return run


@pytest.mark.parametrize("exc, code, words", [
    (ValueError("strain_rate=-1 out of range, allowed (0, 100]\nsecond line"), 2,
     ["error: strain_rate=-1 out of range, allowed (0, 100] second line"]),
    (OSError(errno.EROFS, "Read-only file system", "/x/summary.json"), 2,
     ["error: /x/summary.json: Read-only file system [errno 30]", "read-only"]),
    (AppError("--out X is not empty"), 2, ["error: --out X is not empty"]),
], ids=["value-error", "os-error", "app-error"])
def test_app_main_one_line_per_failure(capsys, exc, code, words):
    """app_main turns a user-caused failure into one line on stderr and exit code 2."""
    from taichidem.apps.cli import app_main
    assert app_main(_raise(exc), []) == code
    line = error_line(capsys.readouterr().err)
    for w in words:
        assert w in line, (w, line)


def test_app_main_simulation_failure_is_exit_1(capsys):
    """A run stopped by the guard is a simulation failure: exit code 1, one line."""
    from taichidem.apps.cli import app_main
    from taichidem.record.guard import SimulationError
    err = SimulationError("step 7: body 3 has a non-finite velocity", step=7, body=3, quantity="velocity")
    assert app_main(_raise(err), []) == 1
    assert "run guard: step 7: body 3" in error_line(capsys.readouterr().err)


def test_app_main_sigterm_is_130_and_handler_restored(capsys):
    """SIGTERM during an app raises KeyboardInterrupt in the main thread: the app's own handler
    runs (here: it records that it kept its summary), the code is 130, temporary files are gone
    and the previous SIGTERM handler is back."""
    from taichidem.apps.cli import app_main
    from taichidem.record.files import AtomicFile
    kept = []

    def run(argv):
        temp = AtomicFile(Path(argv[0]) / "x.json")
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
        except KeyboardInterrupt:
            kept.append(temp.temp)
            return 130
        return 0

    import tempfile
    folder = tempfile.mkdtemp()
    before = signal.getsignal(signal.SIGTERM)
    assert app_main(run, [folder]) == 130
    assert kept and not kept[0].exists() and os.listdir(folder) == []
    assert signal.getsignal(signal.SIGTERM) is before
    os.rmdir(folder)


def test_overwrite_refuses_a_folder_this_app_did_not_write(tmp_path):
    """--overwrite on a non-empty folder without this app's run.json (a folder of the user's
    that holds a summary.json of its own) deletes nothing: exit 2, one line naming run.json."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "summary.json").write_text('{"my": "numbers"}')
    (folder / "fig5a_q_vs_eps_a.png").write_bytes(b"my figure")
    before = listing(folder)
    res = app(*TINY, "--out", folder, "--overwrite", timeout=60)
    assert res.returncode == 2
    line = error_line(res.stderr)
    assert str(folder / "run.json") in line and "nothing there is deleted" in line
    assert listing(folder) == before


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_workers_die_with_a_killed_parent(tmp_path):
    """kill -9 of a --workers 2 run's parent takes its worker processes with it (none goes on
    computing, holding the terminal, after the client is gone)."""
    import psutil
    proc = subprocess.Popen([sys.executable, "-m", "taichidem.apps.biaxial", "--preset", "tiny",
                             "--edges", "4", "6", "--max-strain", "0.15", "--workers", "2", "--quiet",
                             "--out", str(tmp_path / "run")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=dict(os.environ, TI_SKIP_VERSION_CHECK="ON"))
    parent = psutil.Process(proc.pid)
    t0 = time.time()
    workers = []
    while time.time() - t0 < 120 and len(workers) < 2:
        workers = [c for c in parent.children(recursive=True) if "spawn_main" in " ".join(c.cmdline())]
        time.sleep(0.2)
    assert len(workers) == 2, "the run did not start its two workers"
    time.sleep(2.0)  # the workers are computing
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    _gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, f"orphan workers {[p.pid for p in alive]}"


@pytest.mark.slow
def test_a_run_on_workers_killed_at_random_moments_resumes_to_the_same_bytes(tmp_path):
    """Crash consistency on workers: a --workers 2 run is SIGKILLed at moments drawn from a
    fixed-seed sequence (after its run.json exists), resumed and killed again, then resumed to
    the end; every sample's history.csv is the uninterrupted run's, byte for byte, and so are
    the summary's results."""
    args = ["--preset", "tiny", "--edges", "0", "4", "--max-strain", "0.004", "--workers", "2", "--quiet"]
    t0 = time.time()
    ref = app(*args, "--out", tmp_path / "ref")
    assert ref.returncode == 0, ref.stderr[-2000:]
    span = time.time() - t0
    out = tmp_path / "run"
    rng = np.random.default_rng(2026)
    command = [*args, "--out", str(out)]
    unfinished = []
    for delay in rng.uniform(0.1, 0.9, size=2) * span:
        proc = subprocess.Popen([sys.executable, "-m", "taichidem.apps.biaxial", *command],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
        t = time.time()
        while not (out / "run.json").exists() and proc.poll() is None and time.time() - t < 60:
            time.sleep(0.01)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        unfinished.append(not (out / "summary.json").exists())
        command = ["--resume", str(out)]
    assert unfinished[0], "the first kill came after the run had finished: it tested nothing"
    res = app("--resume", out)
    assert res.returncode == 0, res.stderr[-2000:]
    for sid in ("S-1", "S-4"):  # discs, squares
        assert (out / sid / "history.csv").read_bytes() == (tmp_path / "ref" / sid / "history.csv").read_bytes(), sid

    def results(path):  # the samples' results, without the run times and where they ran
        return [{k: v for k, v in e.items() if not k.endswith(("_s", "_per_s")) and k != "host"}
                for e in json.loads(path.read_text())["samples"]]
    assert results(out / "summary.json") == results(tmp_path / "ref" / "summary.json")
