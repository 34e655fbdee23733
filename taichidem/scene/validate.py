"""Validation of user-facing values: one message naming the parameter, its value and the range.

Owns: ``check_range`` (every scalar a user gives goes through it) and ``check_finite_arrays``
(no state with a NaN or an infinity is written to a file or read from one).
"""
from __future__ import annotations

import math

import numpy as np


def check_range(name: str, value, *, low=None, high=None, low_open=False, high_open=False,
                integer=False):
    """Validate one scalar and return it; raise ValueError naming ``name`` and the range."""
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    rng = f"{lo}{'-inf' if low is None else low}, {'inf' if high is None else high}{hi}"
    kind = "an integer" if integer else "a number"
    try:
        ok_type = (isinstance(value, (int, np.integer)) and not isinstance(value, bool)) if integer \
            else (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool))
    except Exception:  # pragma: no cover
        ok_type = False
    if not ok_type or (not integer and not math.isfinite(float(value))):
        raise ValueError(f"{name}={value!r} must be {kind} in {rng}")
    v = float(value)
    bad = (low is not None and (v <= low if low_open else v < low)) or \
          (high is not None and (v >= high if high_open else v > high))
    if bad:
        raise ValueError(f"{name}={value!r} must be in {rng}")
    return int(value) if integer else float(value)


def check_finite_arrays(arrays, what: str) -> None:
    """ValueError naming ``what``, the first array of ``arrays`` (a mapping of name -> numeric
    array) that holds a NaN or an infinity, and the row of its first such value: no writer puts
    a non-finite state into a file, and no reader takes one in."""
    for name, value in arrays.items():
        a = np.asarray(value)
        if a.dtype.kind not in "fc" or a.size == 0:
            continue
        bad = ~np.isfinite(a)
        if bad.any():
            row = int(np.argwhere(bad)[0][0]) if a.ndim else 0
            raise ValueError(f"{what}: {name} holds {int(bad.sum())} non-finite value(s) (the first "
                             f"at row {row}: {a.reshape(a.shape[0], -1)[row].tolist() if a.ndim else a.item()}); "
                             "nothing was written or read")
