"""A real window under Xvfb for the window tests (tests/test_show.py, tests/test_viewer.py): a
free display, the X server, a process's output line by line, and its window found by name."""
import os
import queue
import shutil
import subprocess
import threading
import time

import pytest

needs_xvfb = pytest.mark.skipif(shutil.which("Xvfb") is None or shutil.which("xdotool") is None,
                                reason="needs Xvfb and xdotool (apt-get install xvfb xdotool) to drive a real window")


def free_display(lo: int, hi: int) -> int:
    """A display number in [lo, hi) no X server uses (each test file its own range, so that
    parallel workers do not meet)."""
    for n in range(lo, hi):
        if not os.path.exists(f"/tmp/.X11-unix/X{n}") and not os.path.exists(f"/tmp/.X{n}-lock"):
            return n
    pytest.skip(f"no free X display number in :{lo}-:{hi - 1}")


def start_xvfb(n: int) -> subprocess.Popen:
    """Xvfb on display ``n``, once its socket is there."""
    xvfb = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(100):
        if os.path.exists(f"/tmp/.X11-unix/X{n}"):
            break
        time.sleep(0.05)
    return xvfb


def pump(app: subprocess.Popen) -> "queue.Queue":
    """The lines ``app`` writes on stdout, in a queue (None at its end)."""
    lines: queue.Queue = queue.Queue()

    def run():
        for line in app.stdout:
            lines.put(line.rstrip("\n"))
        lines.put(None)
    threading.Thread(target=run, daemon=True).start()
    return lines


def lines_until(lines: "queue.Queue", word: str, timeout: float, seen: list) -> str:
    """The first line with ``word`` within ``timeout`` seconds (all lines read go into ``seen``)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        if line is None:
            break
        seen.append(line)
        if word in line:
            return line
    raise AssertionError(f"no line with {word!r} within {timeout} s; output so far: {seen[-20:]}")


def find_window(name: str, env: dict) -> str:
    """The id of the window whose name has ``name`` (it may be mapped a little after it is made)."""
    for _ in range(150):
        found = subprocess.run(["xdotool", "search", "--name", name], env=env, capture_output=True,
                               text=True, timeout=30)
        if found.stdout.split():
            return found.stdout.split()[0]
        time.sleep(0.2)
    raise AssertionError(f"no window named {name!r}")


def stop(app, xvfb) -> None:
    if app is not None and app.poll() is None:
        app.kill()
        app.wait()
    xvfb.terminate()
    xvfb.wait(timeout=30)
