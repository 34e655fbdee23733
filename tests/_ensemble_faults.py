"""A task function for the fault tests: it kills its own worker process the first time it runs
the task named by TAICHIDEM_FAULT_TASK (a marker file says it did), and records every run it
finishes."""
import os
import signal
from pathlib import Path

from taichidem.studies.ensemble import run_task

MARKS = Path(os.environ.get("TAICHIDEM_FAULT_MARKS", "/tmp"))


def dies_once(task):
    first = MARKS / f"{task.name}.killed"
    if task.name == os.environ.get("TAICHIDEM_FAULT_TASK") and not first.exists():
        first.write_text("")
        os.kill(os.getpid(), signal.SIGKILL)
    result = run_task(task)
    with open(MARKS / f"{task.name}.runs", "a") as f:
        f.write("1")
    return result
