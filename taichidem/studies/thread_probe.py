"""Whether Taichi's CPU thread pool runs the tasks of one parallel loop at the same time
(``python -m taichidem.bench --thread-probe``).

Owns: one probe kernel - a parallel loop of ``tasks`` iterations, one task each
(``block_dim=1``), each a fixed amount of scalar work that records the order in which the tasks
start and end - and its report: per task length, the launches in which a task started before the
one before it had ended (the tasks overlapped), and the time of one launch against the time of
one task times the tasks (1.0: one thread did all of them; 1 / threads: all threads worked).

Why: the parts mode of the step (``taichidem.engine.step.run_parts``) is one such loop, a task
per part. On the 2-core VM of docs/performance.md the probe found no overlap for tasks of 30 us
to 0.3 s (taichi 1.7.4): one thread ran every part, so the parts mode cannot use the second core
there, whatever the step's own code. Tasks of a few microseconds in launches of tens of
milliseconds did overlap. Prints figures; asserts nothing.
"""

import statistics
import time

import taichi as ti

_MAX_TASKS = 64
_order = None
_events = None
_out = None


def _fields():
    global _order, _events, _out
    if _order is None:
        _order = ti.field(ti.i32, ())
        _events = ti.field(ti.i32, 2 * _MAX_TASKS)
        _out = ti.field(ti.f64, _MAX_TASKS)
    return _order, _events, _out


@ti.kernel
def _probe(order: ti.template(), events: ti.template(), out: ti.template(), tasks: ti.i32, work: ti.i32):
    order[None] = 0
    ti.loop_config(block_dim=1)
    for p in range(tasks):
        events[2 * p] = ti.atomic_add(order[None], 1)
        a = 1.0
        for i in range(work):
            a = ti.sqrt(a * 1.0000001 + 1e-9 * ti.cast(i, ti.f64))
        out[p] = a
        events[2 * p + 1] = ti.atomic_add(order[None], 1)


def probe(tasks: int = 2, works=(3_000, 30_000, 300_000, 3_000_000), launches: int = 20) -> dict:
    """For each amount of work per task: the median task length [us] (from one-task launches),
    the launches of ``tasks`` tasks in which tasks overlapped, and the launch time over
    ``tasks`` x the task length (1.0: serial)."""
    if not 2 <= tasks <= _MAX_TASKS:
        raise ValueError(f"tasks={tasks} out of range [2, {_MAX_TASKS}]")
    order, events, out = _fields()
    _probe(order, events, out, tasks, 10)
    rows = []
    for work in works:
        one, many, overlapped = [], [], 0
        for _ in range(launches):
            t0 = time.perf_counter()
            _probe(order, events, out, 1, work)
            one.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            _probe(order, events, out, tasks, work)
            many.append(time.perf_counter() - t0)
            e = events.to_numpy()[:2 * tasks]
            overlapped += int(any(e[2 * p] != 2 * p for p in range(tasks)))
        task_s = statistics.median(one)
        rows.append(dict(work=work, task_us=task_s * 1e6, launches=launches, overlapped_launches=overlapped,
                         launch_over_serial=statistics.median(many) / (tasks * task_s)))
    return dict(tasks=tasks, rows=rows)
